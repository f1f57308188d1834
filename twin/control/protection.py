"""Equipment protection: compressor anti-short-cycling, actuator interlocks, sensor failsafe.

Paper Sec. II (edge safety systems: "hardware watchdog timers, failsafe modes, and equipment
interlock logic") and Sec. III-E (minimum compressor run time 5 min, minimum off time 3 min,
against short-cycling). These blocks sit between the controllers and the actuators; they never
compute a demand themselves.

Each block has an array twin for the zone policies, element-wise over zones with the same
semantics (tested step-for-step against the scalar block): :class:`VecCompressorGuard`,
:class:`VecInterlock`, :class:`VecFailsafe`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from twin.errors import DomainError
from twin.physics.layout import ACTION_NAMES

__all__ = [
    "AlarmRecord",
    "CompressorGuard",
    "Failsafe",
    "Interlock",
    "InterlockOutput",
    "VecCompressorGuard",
    "VecFailsafe",
    "VecInterlock",
]

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class CompressorGuard:
    """Minimum run / minimum off times for an on/off compressor (paper Sec. III-E).

    Block interface: input ``demand`` (bool); output ``on`` (bool).

    The compressor follows the demand except that, once started, it stays on for at least
    ``min_run_s``, and once stopped, stays off for at least ``min_off_s``. At start-up it is
    off and may start at once (the off time is taken as already elapsed).

    Parameters
    ----------
    min_run_s : float, optional
        Minimum on time [s]; default 300 s (5 min, paper Sec. III-E).
    min_off_s : float, optional
        Minimum off time [s]; default 180 s (3 min, paper Sec. III-E).
    """

    inputs = ("demand",)
    outputs = ("on",)

    def __init__(self, *, min_run_s: float = 300.0, min_off_s: float = 180.0) -> None:
        for name, v in (("min_run_s", min_run_s), ("min_off_s", min_off_s)):
            if not (math.isfinite(v) and v >= 0):
                raise DomainError(f"{name}: expected a finite value >= 0, found {v!r}")
        self.min_run_s = float(min_run_s)
        self.min_off_s = float(min_off_s)
        self.on = False
        self._t_change = -math.inf
        self._t_last: float | None = None
        self.starts = 0

    def step(self, demand: bool, *, time_s: float) -> bool:
        """Return the permitted compressor state at ``time_s`` [s] (non-decreasing times)."""
        if self._t_last is not None and time_s < self._t_last:
            raise DomainError(f"time_s: expected >= previous {self._t_last!r} s, found {time_s!r}")
        self._t_last = time_s
        elapsed = time_s - self._t_change
        if demand and not self.on and elapsed >= self.min_off_s:
            self.on = True
            self._t_change = time_s
            self.starts += 1
        elif not demand and self.on and elapsed >= self.min_run_s:
            self.on = False
            self._t_change = time_s
        return self.on


@dataclass(frozen=True)
class InterlockOutput:
    """Actuator commands after the interlock, each in [0, 1] (fraction of capacity)."""

    heat: float
    cool: float
    humidify: float
    dehumidify: float


class Interlock:
    """No heating and cooling at once, no humidifying and dehumidifying at once, per zone.

    Block interface: inputs ``heat``, ``cool``, ``humidify``, ``dehumidify`` (demands in
    [0, 1]); outputs the same, with at most one of each opposing pair non-zero.

    Priority when both of a pair are demanded (documented choice):

    1. the actuator that is already running keeps running and the newcomer is refused, so a
       conflict never toggles equipment (compressor wear, Sec. III-E);
    2. if neither was running, ``thermal_priority`` (default ``"cool"``: an overheating zone
       harms the crop and lights faster than a cool one) and ``moisture_priority`` (default
       ``"dehumidify"``: high RH is the disease risk) decide.

    Heating *with* dehumidification is not interlocked: it is a legitimate reheat mode, and the
    paper's conflict metric (heating while dehumidifying) is measured elsewhere, not forbidden.

    Parameters
    ----------
    thermal_priority : {"cool", "heat"}
        Winner of a fresh heat/cool conflict.
    moisture_priority : {"dehumidify", "humidify"}
        Winner of a fresh humidify/dehumidify conflict.
    """

    inputs = ("heat", "cool", "humidify", "dehumidify")
    outputs = ("heat", "cool", "humidify", "dehumidify")

    def __init__(
        self,
        *,
        thermal_priority: Literal["cool", "heat"] = "cool",
        moisture_priority: Literal["dehumidify", "humidify"] = "dehumidify",
    ) -> None:
        if thermal_priority not in ("cool", "heat"):
            raise DomainError(
                f"thermal_priority: expected 'cool' or 'heat', found {thermal_priority!r}"
            )
        if moisture_priority not in ("dehumidify", "humidify"):
            raise DomainError(
                "moisture_priority: expected 'dehumidify' or 'humidify', found "
                f"{moisture_priority!r}"
            )
        self.thermal_priority = thermal_priority
        self.moisture_priority = moisture_priority
        self._last = InterlockOutput(0.0, 0.0, 0.0, 0.0)
        self.conflicts = 0

    @staticmethod
    def _demand(name: str, v: float) -> float:
        v = float(v)
        if not (math.isfinite(v) and 0.0 <= v <= 1.0):
            raise DomainError(f"{name}: expected a demand in [0, 1], found {v!r}")
        return v

    def _pair(
        self, a: float, b: float, *, a_was: float, b_was: float, a_wins: bool
    ) -> tuple[float, float]:
        if a > 0 and b > 0:
            self.conflicts += 1
            if a_was > 0 and b_was == 0:
                return a, 0.0
            if b_was > 0 and a_was == 0:
                return 0.0, b
            return (a, 0.0) if a_wins else (0.0, b)
        return a, b

    def step(
        self, *, heat: float, cool: float, humidify: float, dehumidify: float
    ) -> InterlockOutput:
        """Resolve one set of demands [fraction of capacity, 0-1]."""
        h, c, m, d = (self._demand(n, v) for n, v in (
            ("heat", heat), ("cool", cool), ("humidify", humidify), ("dehumidify", dehumidify)))
        last = self._last
        h, c = self._pair(h, c, a_was=last.heat, b_was=last.cool,
                          a_wins=self.thermal_priority == "heat")
        m, d = self._pair(m, d, a_was=last.humidify, b_was=last.dehumidify,
                          a_wins=self.moisture_priority == "humidify")
        self._last = InterlockOutput(heat=h, cool=c, humidify=m, dehumidify=d)
        return self._last


@dataclass(frozen=True)
class AlarmRecord:
    """One failsafe alarm or clear event.

    Attributes
    ----------
    time_s : float
        When it happened [s].
    sensor : str
        Sensor (point) name.
    kind : str
        ``"nan"`` (non-finite reading), ``"stale"`` (no fresh sample within the timeout) or
        ``"clear"`` (the sensor is healthy again).
    message : str
        Human-readable detail, expected vs found.
    """

    time_s: float
    sensor: str
    kind: Literal["nan", "stale", "clear"]
    message: str


class Failsafe:
    """Hold the last safe outputs while any required sensor is lost (paper Sec. II, edge tier).

    Block interface: inputs ``readings`` (name -> (value, sample time [s])) and ``outputs``
    (the controllers' proposed actuator outputs); outputs the outputs to apply and alarm records.

    A sensor is lost when its value is not finite (NaN/inf) or its sample is older than
    ``stale_timeout_s``. While any sensor is lost the block returns the last outputs computed
    while all sensors were healthy (or ``safe_default`` if there were none) and raises one
    alarm per sensor per loss episode; when the sensor recovers a ``"clear"`` record is emitted
    and the controllers' outputs pass through again.

    Parameters
    ----------
    sensors : sequence of str
        Required sensor names.
    stale_timeout_s : float
        Maximum sample age [s], > 0.
    safe_default : mapping of str to float
        Outputs to hold if the sensors are lost before any healthy sample [actuator unit].
    """

    inputs = ("readings", "outputs")
    outputs = ("outputs", "alarms")

    def __init__(
        self,
        *,
        sensors: tuple[str, ...] | list[str],
        stale_timeout_s: float,
        safe_default: Mapping[str, float],
    ) -> None:
        if not sensors:
            raise DomainError("sensors: expected at least one required sensor name, found none")
        if not (math.isfinite(stale_timeout_s) and stale_timeout_s > 0):
            raise DomainError(
                f"stale_timeout_s: expected a finite value > 0, found {stale_timeout_s!r}"
            )
        self.sensors = tuple(sensors)
        self.stale_timeout_s = float(stale_timeout_s)
        self._safe = dict(safe_default)
        self._lost: dict[str, str] = {}
        self.alarms: list[AlarmRecord] = []

    @property
    def active(self) -> bool:
        """True while the failsafe is holding outputs."""
        return bool(self._lost)

    @property
    def held_outputs(self) -> dict[str, float]:
        """The outputs that would be held now."""
        return dict(self._safe)

    def step(
        self,
        *,
        time_s: float,
        readings: Mapping[str, tuple[float, float]],
        outputs: Mapping[str, float],
    ) -> tuple[dict[str, float], list[AlarmRecord]]:
        """Check the sensors and return ``(outputs to apply, new alarm records)``.

        Parameters
        ----------
        time_s : float
            Current time [s].
        readings : mapping of str to (float, float)
            Sensor name -> (value, sample time [s]); a missing required sensor counts as stale.
        outputs : mapping of str to float
            Outputs the controllers propose this period.
        """
        new: list[AlarmRecord] = []
        for name in self.sensors:
            if name not in readings:
                why, kind = f"{name}: expected a reading, found none", "stale"
            else:
                value, t_sample = readings[name]
                if not math.isfinite(value):
                    why, kind = f"{name}: expected a finite value, found {value!r}", "nan"
                elif time_s - t_sample > self.stale_timeout_s:
                    why, kind = (
                        f"{name}: expected a sample newer than {self.stale_timeout_s:g} s, found "
                        f"one {time_s - t_sample:g} s old", "stale")
                else:
                    why, kind = "", ""
            if kind:
                if name not in self._lost:
                    self._lost[name] = kind
                    new.append(AlarmRecord(time_s=time_s, sensor=name, kind=kind,  # type: ignore[arg-type]
                                           message=why))
            elif name in self._lost:
                del self._lost[name]
                new.append(AlarmRecord(time_s=time_s, sensor=name, kind="clear",
                                       message=f"{name}: healthy again"))
        self.alarms.extend(new)
        if self._lost:
            return dict(self._safe), new
        self._safe = dict(outputs)
        return dict(outputs), new


class VecCompressorGuard:
    """:class:`CompressorGuard` on arrays (min run / min off times)."""

    def __init__(self, n: int, *, min_run_s: float = 300.0, min_off_s: float = 180.0) -> None:
        self.min_run_s, self.min_off_s = float(min_run_s), float(min_off_s)
        self.on = np.zeros(n, dtype=bool)
        self._t_change = np.full(n, -np.inf)
        self.starts = np.zeros(n, dtype=np.int64)

    def step(self, demand: BoolArray, *, time_s: float) -> BoolArray:
        """Permitted compressor state at ``time_s`` [s] for each zone."""
        elapsed = time_s - self._t_change
        start = demand & ~self.on & (elapsed >= self.min_off_s)
        stop = ~demand & self.on & (elapsed >= self.min_run_s)
        self.on = (self.on | start) & ~stop
        self._t_change = np.where(start | stop, time_s, self._t_change)
        self.starts += start
        return self.on.copy()


class VecInterlock:
    """:class:`Interlock` on arrays: no heat+cool, no humidify+dehumidify.

    Same priority: the actuator already running keeps running; on a fresh conflict cooling
    beats heating and dehumidifying beats humidifying (the defaults of :class:`Interlock`).
    """

    def __init__(self, n: int) -> None:
        self._last = np.zeros((4, n))  # heat, cool, hum, dehum after the interlock
        self.conflicts = np.zeros(n, dtype=np.int64)

    @staticmethod
    def _pair(a, b, a_was, b_was, a_wins: bool):
        both = (a > 0) & (b > 0)
        keep_a = both & (a_was > 0) & (b_was == 0)
        keep_b = both & (b_was > 0) & (a_was == 0)
        fresh = both & ~keep_a & ~keep_b
        win_a = keep_a | (fresh & a_wins)
        win_b = keep_b | (fresh & (not a_wins))
        return np.where(win_b, 0.0, a), np.where(win_a, 0.0, b), both

    def step(self, *, heat: Array, cool: Array, humidify: Array, dehumidify: Array):
        """Resolve demands in [0, 1]; returns ``(heat, cool, humidify, dehumidify)`` arrays."""
        h, c, b1 = self._pair(heat, cool, self._last[0], self._last[1], a_wins=False)
        m, d, b2 = self._pair(humidify, dehumidify, self._last[2], self._last[3], a_wins=False)
        self.conflicts += b1.astype(np.int64) + b2.astype(np.int64)
        self._last = np.stack([h, c, m, d])
        return h, c, m, d


class VecFailsafe:
    """:class:`Failsafe` per zone on arrays (non-finite readings).

    A zone whose required readings (``t_air_c``, ``rh_pct``) are not finite holds the last
    outputs computed while they were healthy (or ``safe_default``); one alarm per sensor per
    loss episode (:attr:`alarms` counts them per zone). (Sample age is not checked: the
    simulated edge reads every sensor every period.)
    """

    sensors = ("t_air_c", "rh_pct")

    def __init__(self, n: int, *, safe_default: Array) -> None:
        shape = (n, len(ACTION_NAMES))  # one row of action channels per zone
        self._safe = np.broadcast_to(np.asarray(safe_default, dtype=float), shape).copy()
        self.lost = np.zeros(n, dtype=bool)
        self._lost_s = np.zeros((len(self.sensors), n), dtype=bool)
        self.alarms = np.zeros(n, dtype=np.int64)

    def step(self, obs: Mapping[str, object], outputs: Array) -> Array:
        """Outputs to apply: ``outputs`` for healthy zones, the held ones for lost zones."""
        bad_s = np.stack([~np.isfinite(np.asarray(obs[s], dtype=float)) for s in self.sensors])
        self.alarms += (bad_s & ~self._lost_s).sum(axis=0)
        self._lost_s = bad_s
        bad = bad_s.any(axis=0)
        self.lost = bad
        out = np.where(bad[:, None], self._safe, outputs)
        self._safe = np.where(bad[:, None], self._safe, outputs)
        return out

