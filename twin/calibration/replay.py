"""Closed-loop replay of a recorded window: many parameter sets of one facility in one batch.

The telemetry records no actuator command (no heating/cooling duty, CO2 valve, dehumidifier
stage), so the replay cannot feed recorded actions to the physics. It reconstructs them the
only honest way the data allows: the facility's **own controller runs in the loop**
(:func:`twin.control.select.make_controller`, the controller the fleet generator and the edge
tier run), one independent copy per parameter variant, each seeing its own variant's zone state,
over the recorded weather. The physics of all variants advances in **one batch kernel call per
control period** (:class:`twin.physics.ZoneModel` over the variant axis): the least-squares
Jacobian's columns are variants of the same call.

Consequences (reported with every calibration): (1) the replayed actuators are what the
controller would command in the candidate building, not what it commanded in the real one, so
the phase of on/off cycling can differ from the record (the fit compares 15-minute and hourly
means for that reason, :mod:`twin.calibration.fit`); (2) disturbances the record does not show
(doors opened, equipment trips, manual overrides) are not replayed; (3) greenhouse zones are
refused: their transmitted solar comes from the MuJoCo scene's ray casting and their vent and
screen positions from its mechanisms, neither of which runs batched. A greenhouse whose climate
computer recorded its actuators is replayed open loop instead (:mod:`twin.calibration.openloop`).
"""

from __future__ import annotations

import copy
from typing import Callable, Mapping

import numpy as np
from numpy.typing import NDArray

from twin.errors import SpecError
from twin.physics import OUTPUT_NAMES, PARAM_NAMES, ZoneModel, ZoneParams, initial_state
from twin.weather.series import WeatherSeries

__all__ = ["CONTROL_PERIOD_S", "ClosedLoopReplay", "electric_energy_kwh", "minute_weights"]

CONTROL_PERIOD_S = 60.0
"""Control period of the replay [s]: that of the generated facilities' controllers
(:data:`twin.sim.controlled.CONTROL_PERIOD_S`) and one telemetry minute."""
_O = {n: i for i, n in enumerate(OUTPUT_NAMES)}
_P = {n: i for i, n in enumerate(PARAM_NAMES)}
_ELECTRIC = ("e_cooling_kwh", "e_dehum_kwh", "e_humidifier_kwh", "e_lights_kwh", "e_fans_kwh", "e_pump_kwh")


def electric_energy_kwh(out: NDArray[np.float64], heat_electric: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Cumulative electric energy [kWh] of recorded outputs ``(..., n_zones, n_outputs)``: every
    electric class, plus heating where it is electric (``heat_kind`` != 1; boiler fuel is on no
    CT clamp)."""
    e = sum(out[..., _O[n]] for n in _ELECTRIC)
    return e + np.where(heat_electric, out[..., _O["e_heating_kwh"]], 0.0)


class ClosedLoopReplay:
    """A window of ``n_control`` minutes from ``start_s`` of ``facility`` under its controller.

    Parameters
    ----------
    facility : twin.spec.Facility
        Indoor zones only (module docstring).
    weather : WeatherSeries
        Outdoor conditions covering the window (the record's weather).
    start_s : float
        Window start [s since the Unix epoch], a minute start.
    n_control : int
        Minutes (control periods) to replay.
    initial : dict
        Per-zone initial state: ``air_t_c``, ``rh_pct``, ``co2_ppm``, ``t_mass_c`` and
        ``vwc_m3_m3`` (NaN: the spec's field capacity), from
        :meth:`twin.calibration.observations.Observations.initial`.
    """

    def __init__(self, facility, *, weather: WeatherSeries, start_s: float, n_control: int,
                 initial: Mapping[str, NDArray[np.float64]]) -> None:
        from twin.control.select import make_controller
        from twin.physics.facility import params_from_facility
        from twin.sim.env import FacilityEnv

        gh = [z.id for z in facility.zones if z.kind == "greenhouse"]
        if gh:
            raise SpecError(f"facility {facility.id!r}: calibration replays indoor zones only; greenhouse zones "
                            f"{gh} need the MuJoCo scene (solar ray casting, vent/screen mechanisms)")
        if int(n_control) < 2:
            raise SpecError(f"n_control: expected at least 2 minutes, found {n_control}")
        self.facility = facility
        self.n_control = int(n_control)
        days = (self.n_control - 1e-6) * CONTROL_PERIOD_S / 86_400.0
        self.env = env = FacilityEnv(facility, start_utc=float(start_s), days=days, seed=0, weather=weather,
                                     control_period_s=CONTROL_PERIOD_S, scene=False)
        if env.n_control != self.n_control:
            raise SpecError(f"n_control: expected {self.n_control} control periods, the environment has {env.n_control}")
        self.initial = {k: np.asarray(v, dtype=float) for k, v in initial.items()}
        env.reset(options={"initial": {"t_air_c": self.initial["air_t_c"], "rh_pct": self.initial["rh_pct"],
                                       "co2_ppm": self.initial["co2_ppm"]}})
        self._obs0 = env._observe(env._initial_outputs())
        pol = make_controller(env)
        if hasattr(pol, "reset"):
            pol.reset(env, self._obs0)
        self._controller = pol
        fp = params_from_facility(facility)
        self.base = fp.params
        self.adjacency = fp.adjacency
        self.zone_ids = list(fp.zone_ids)
        self.n_zones = len(self.zone_ids)
        self.heat_electric = np.asarray(self.base.heat_kind) != 1.0
        # site-wide observation scalars per control period (the same for every variant)
        self._site = []
        for k in range(self.n_control + 1):
            env._k = min(k, self.n_control)
            o = env._observe(env._initial_outputs())
            self._site.append({kk: v for kk, v in o.items() if not isinstance(v, np.ndarray)})
        env._k = 0
        from twin.sim import env as _envmod

        self._obs_names = _envmod._OBS
        self._obs_idx = _envmod._OBS_IDX

    def params_for(self, values: Mapping[str, NDArray[np.float64]]) -> ZoneParams:
        """The spec's parameters with ``values[name]`` of shape (n_variants, n_zones) replacing them."""
        d = self.base.as_dict()
        nv = None
        for name, v in values.items():
            if name not in d:
                raise SpecError(f"parameter {name!r}: not a zone parameter (twin.physics.PARAM_NAMES)")
            a = np.asarray(v, dtype=float)
            if a.ndim != 2 or a.shape[1] != self.n_zones or (nv is not None and a.shape[0] != nv):
                raise SpecError(f"parameter {name!r}: expected shape (n_variants, {self.n_zones}), found {a.shape}")
            nv = a.shape[0]
            d[name] = a
        p = ZoneParams(self.n_zones, **{k: v for k, v in d.items() if np.ndim(v) == 1})
        for name, v in values.items():
            p.set(name, d[name])
        p.validate()
        return p

    def run(self, values: Mapping[str, NDArray[np.float64]], *, sample_period_s: float = 1.0,
            feed: Mapping[str, NDArray[np.float64]] | None = None,
            progress: Callable[[int, int], None] | None = None) -> dict[str, NDArray[np.float64]]:
        """Replay every variant; ``values`` maps parameter names to (n_variants, n_zones).

        Returns, per telemetry minute ``[t_i, t_i + 60 s)``, arrays (n_variants, n_control,
        n_zones) of ``air_t_c``, ``rh_pct``, ``co2_ppm`` and ``power_w`` (electric power of the
        10 s physics steps) as the minute's record sees them: telemetry sampled every
        ``sample_period_s`` [s] holds the latest 10 s physics sample at or before each sample
        time (:func:`twin.sensors.truth.hold`), so minute ``i`` averages the physics steps ending
        at ``t_i + 10 j`` (j = 0..5) with the share of the minute's samples that hold each (1 s
        telemetry: 1/6 each; 60 s telemetry: the step ending at ``t_i``, the last one of the
        previous control period)."""
        params = self.params_for(values)
        nv, nz = params.n_variants, self.n_zones
        ini = self.initial
        vwc = ini.get("vwc_m3_m3")
        vwc = None if vwc is None or not np.all(np.isfinite(vwc)) else np.clip(vwc, 0.05, 1.0)
        st = initial_state(params, t_air_c=ini["air_t_c"], rh_pct=ini["rh_pct"], co2_ppm=ini["co2_ppm"],
                           t_mass_c=ini["t_mass_c"], vwc_m3_m3=vwc)
        model = ZoneModel(params, adjacency=self.adjacency, dt_s=self.env.dt_s, state=st)
        env = self.env
        spc = env.steps_per_control
        dt = env.dt_s
        w = minute_weights(sample_period_s, dt_s=dt, steps=spc)
        ctrls = [copy.deepcopy(self._controller) for _ in range(nv)]
        acts = np.empty((1, nv, nz, 10))
        keys = ("air_t_c", "rh_pct", "co2_ppm")
        cols = [_O[k] for k in ("t_air_c", "rh_pct", "co2_ppm")]
        res = {k: np.empty((nv, self.n_control, nz)) for k in (*keys, "power_w")}
        # the observation of the window start (the same initial air state for every variant)
        last = np.repeat(env._initial_outputs()[None], nv, axis=0)
        prev_state = last[:, :, cols]  # step "ending at t_0": the initial state
        prev_power = None
        e_prev = np.zeros((nv, nz))
        co2_out = env._co2_out
        i_co2 = _P["co2_outdoor_ppm"]
        for k in range(self.n_control):
            site = self._site[k]
            for v in range(nv):
                obs = dict(site)
                obs.update(zip(self._obs_names, np.ascontiguousarray(last[v][:, self._obs_idx].T)))
                if feed is not None:
                    for name, rec in feed.items():
                        x = rec[k]
                        obs[name] = np.where(np.isfinite(x), x, obs[name])
                acts[0, v] = ctrls[v].act(obs)
            if co2_out is not None:
                model._P[:, :, i_co2] = co2_out[k]
            i0 = k * spc
            out = model.advance_checked(acts, env._t_out[i0:i0 + spc], env._rh_out[i0:i0 + spc],
                                        env._wind[i0:i0 + spc], env._no_solar, n_steps=spc, record_every=1,
                                        t_sky_c=env._t_sky[i0:i0 + spc])
            e = electric_energy_kwh(out, self.heat_electric[None, None])  # (nv, spc, nz)
            p = np.diff(np.concatenate([e_prev[:, None], e], axis=1), axis=1) * 3.6e6 / dt
            e_prev = e[:, -1]
            if prev_power is None:
                prev_power = p[:, 0]
            states = out[:, :, :, cols]
            # minute k: the step ending at t_k (previous period's last) and this period's first ones
            cur = w[0] * prev_state + np.einsum("j,vjzc->vzc", w[1:], states[:, :spc - 1])
            cur_p = w[0] * prev_power + np.einsum("j,vjz->vz", w[1:], p[:, :spc - 1])
            for c, key in enumerate(keys):
                res[key][:, k] = cur[:, :, c]
            res["power_w"][:, k] = cur_p
            prev_state = states[:, -1]
            prev_power = p[:, -1]
            last = out[:, -1]
            if progress is not None and (k % 1440 == 0 or k == self.n_control - 1):
                progress(k + 1, self.n_control)
        return res


def minute_weights(sample_period_s: float, *, dt_s: float = 10.0, steps: int = 6) -> NDArray[np.float64]:
    """Share of a minute's telemetry samples (every ``sample_period_s`` from the minute start)
    holding the physics step that ends at ``minute start + j dt_s``, j = 0 .. steps - 1."""
    p = float(sample_period_s)
    if not (p >= 1.0):
        raise SpecError(f"sample_period_s: expected >= 1 s, found {sample_period_s!r}")
    offsets = np.arange(0.0, CONTROL_PERIOD_S, p) if p < CONTROL_PERIOD_S else np.zeros(1)
    j = np.minimum((offsets // dt_s).astype(int), steps - 1)
    return np.bincount(j, minlength=steps).astype(float) / offsets.size
