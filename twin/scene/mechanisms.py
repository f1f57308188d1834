"""Actuated mechanisms (roof vents, screens) stepped in MuJoCo with real travel times.

Each mechanism is a position servo (see :mod:`twin.scene.mjcf`). :class:`Mechanisms` holds a
commanded position per mechanism, normalised 0..1, and ramps the servo setpoint toward it at
``full_travel / travel_time_s`` so a full stroke takes the spec's travel time; the servo
follows the ramp with a lag of about ``2 zeta / omega`` (0.4 s with the defaults).

Normalised positions: a vent's is ``angle / max_angle`` (0 closed, 1 fully open); a screen's is
the fraction of the zone it covers (0 stowed, 1 closed). They feed the physics: vent opening
sets the ventilation rate, screen position the transmitted light (through
:mod:`twin.scene.light`, which traces the same ``MjData``) and the screen's insulation.
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping

import mujoco
import numpy as np

from twin.errors import DomainError
from twin.scene.mjcf import Scene

#: Interval at which the servo setpoints are ramped [s]; ``advance`` steps MuJoCo this long
#: (``mj_step`` with ``nstep``) between setpoint updates.
CONTROL_INTERVAL_S = 0.2
#: Position error below which a mechanism at its target is at rest (fraction of full travel).
REST_TOLERANCE = 1e-5

Command = float | Mapping[str, float] | None


class Mechanisms:
    """The vents and screens of a scene, commanded and advanced in time.

    Parameters
    ----------
    scene : Scene
        The compiled scene.
    data : mujoco.MjData or None
        State to drive; a new one when None. Share it with
        :class:`twin.scene.light.LightModel` so light sees the current positions.
    """

    def __init__(self, scene: Scene, data: mujoco.MjData | None = None) -> None:
        self.scene = scene
        self.model = scene.model
        self.data = mujoco.MjData(self.model) if data is None else data
        specs = scene.mechanisms
        self.names = [s.name for s in specs]
        self.kinds = np.array([s.kind for s in specs])
        self.zone_index = np.array([s.zone_index for s in specs], dtype=np.int64)
        self._full = np.array([s.full_travel for s in specs], dtype=float)
        self._rate = self._full / np.array([s.travel_time_s for s in specs], dtype=float)
        m = self.model
        jids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, s.joint_name) for s in specs]
        self._qadr = np.array([m.jnt_qposadr[j] for j in jids], dtype=np.int64)
        self._vadr = np.array([m.jnt_dofadr[j] for j in jids], dtype=np.int64)
        self._act = np.array(
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, s.actuator_name) for s in specs],
            dtype=np.int64,
        )
        self._target = np.zeros(len(specs))  # joint units
        self._setpoint = self.data.qpos[self._qadr].copy() if specs else np.zeros(0)
        self._steps = int(round(CONTROL_INTERVAL_S / m.opt.timestep))
        weights = []
        for s in specs:
            zone = scene.layout.zones[s.zone_index]
            if s.kind == "vent":
                v = next(v for v in zone.vents if f"{zone.name}/vent/{v.name}" == s.name)
                weights.append(v.length_m * v.width_m)
            else:
                weights.append(1.0)
        self._weight = np.array(weights, dtype=float)

    # ------------------------------------------------------------------ commands
    def _apply(self, kind: str, value: Command) -> None:
        if value is None:
            return
        sel = self.kinds == kind
        if isinstance(value, Mapping):
            zone_names = [z.name for z in self.scene.layout.zones]
            for key, v in value.items():
                if key in self.names and self.kinds[self.names.index(key)] == kind:
                    idx = np.array([self.names.index(key)])
                elif key in zone_names:
                    idx = np.flatnonzero(sel & (self.zone_index == zone_names.index(key)))
                else:
                    known = [n for n, k in zip(self.names, self.kinds) if k == kind]
                    hint = difflib.get_close_matches(key, known + zone_names, n=1)
                    raise DomainError(
                        f"{kind} command: key expected a {kind} name or zone name, found {key!r}"
                        + (f" (did you mean {hint[0]!r}?)" if hint else "")
                    )
                self._set(kind, idx, v)
        else:
            self._set(kind, np.flatnonzero(sel), value)

    def _set(self, kind: str, idx: np.ndarray, value: float) -> None:
        v = float(value)
        if not 0.0 <= v <= 1.0:
            raise DomainError(f"{kind} command expected in [0, 1], found {value!r}")
        self._target[idx] = v * self._full[idx]

    def command(self, *, vent: Command = None, screen: Command = None) -> None:
        """Set target positions, normalised 0..1.

        Parameters
        ----------
        vent, screen : float, mapping or None
            A float applies to every vent (screen); a mapping keys a mechanism name
            (``"zone/vent/name"``) or a zone name (all of that kind in the zone) to a
            position; None leaves the targets unchanged.

        Raises
        ------
        twin.errors.DomainError
            A position outside [0, 1] or an unknown name.
        """
        self._apply("vent", vent)
        self._apply("screen", screen)

    # ------------------------------------------------------------------ time
    def at_rest(self) -> bool:
        """True when every mechanism has reached its target and stopped."""
        if not self.names:
            return True
        if not np.array_equal(self._setpoint, self._target):  # still ramping (checked first:
            return False                                     # it is the cheap test)
        d = self.data
        err = np.abs(d.qpos[self._qadr] - self._target) / self._full
        return bool(
            np.all(err < REST_TOLERANCE)
            and np.all(np.abs(d.qvel[self._vadr]) / self._full < REST_TOLERANCE)
        )

    def advance(self, dt_s: float) -> float:
        """Advance the mechanisms by ``dt_s``.

        Steps MuJoCo (``mj_step`` with ``nstep``) in control intervals of
        :data:`CONTROL_INTERVAL_S`, ramping each servo setpoint by at most
        ``rate * interval`` per interval. When every mechanism is at rest the remaining
        time passes without stepping (the positions cannot change).

        Parameters
        ----------
        dt_s : float
            Time to advance [s], >= 0.

        Returns
        -------
        float
            Simulated time stepped in MuJoCo [s] (0 when everything was at rest).
        """
        if dt_s < 0:
            raise DomainError(f"advance: dt_s expected >= 0 s, found {dt_s!r}")
        m, d = self.model, self.data
        h = m.opt.timestep
        remaining = float(dt_s)
        stepped = 0.0
        while remaining > 0.5 * h and not self.at_rest():
            n = min(self._steps, max(1, int(round(remaining / h))))
            chunk = n * h
            step = np.clip(self._target - self._setpoint, -self._rate * chunk, self._rate * chunk)
            self._setpoint = self._setpoint + step
            d.ctrl[self._act] = self._setpoint
            mujoco.mj_step(m, d, nstep=n)
            remaining -= chunk
            stepped += chunk
        mujoco.mj_kinematics(m, d)
        return stepped

    # ------------------------------------------------------------------ outputs
    def positions(self) -> dict[str, float]:
        """Normalised position of every mechanism, keyed by name [-]."""
        pos = np.clip(self.data.qpos[self._qadr] / self._full, 0.0, 1.0)
        return dict(zip(self.names, pos.tolist()))

    def zone_positions(self, kind: str) -> np.ndarray:
        """Per-zone position of one mechanism kind, shape ``(n_zones,)`` [-].

        Vents: opening-area-weighted mean of the zone's vent openings. Screens: mean over the
        zone's screens (use :meth:`positions` when a zone has several kinds of screen).
        Zones without such a mechanism report 0.
        """
        if kind not in ("vent", "screen"):
            raise DomainError(f"zone_positions: kind expected 'vent' or 'screen', found {kind!r}")
        nz = len(self.scene.layout.zones)
        out = np.zeros(nz)
        if not self.names:
            return out
        sel = self.kinds == kind
        pos = np.clip(self.data.qpos[self._qadr] / self._full, 0.0, 1.0)
        w = np.where(sel, self._weight, 0.0)
        num = np.bincount(self.zone_index, weights=w * pos, minlength=nz)
        den = np.bincount(self.zone_index, weights=w, minlength=nz)
        np.divide(num, den, out=out, where=den > 0)
        return out
