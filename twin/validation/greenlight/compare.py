"""Canopy's twin against GreenLight on one case: open loop (GreenLight's actuators replayed) and
closed loop (each model under its own control; Canopy runs :class:`policy.GreenLightRulesPolicy`).

Both models get the same weather (the case's Canopy weather CSV; GreenLight's input is sampled from
the same :class:`~twin.weather.series.WeatherSeries`), the same site and the same initial air state
(GreenLight's at t = 0). The first ``spinup_s`` (default one day) is left out of every figure.

Figures per case and mode (:func:`compare_case`): heating and lamp energy [MJ/m2 floor], transpiration
[kg/m2], mean/min/max of the hourly air T [degC], RH [%] and CO2 [ppm] of both, the hourly air-T RMSE
and bias (Canopy - GreenLight) [K], RH RMSE and bias [%RH], CO2 RMSE [ppm], and the energy errors
100 (Canopy - GreenLight) / GreenLight [%].
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.errors import SpecError
from twin.physics import ACTION_NAMES
from twin.validation.greenlight.mapping import A as FLOOR_M2, greenlight_facility
from twin.validation.greenlight.policy import GreenLightRulesPolicy
from twin.validation.greenlight.reference import GreenLightRun, greenlight_run
from twin.validation.greenlight.weather import CASES, SPINUP_S, Case, read_case_weather

__all__ = ["rmse", "bias", "error_pct", "window_means", "integral", "canopy_run", "compare_case", "MODES",
           "replay_actions", "irrigation_for"]

MODES = ("open-loop", "closed-loop")
_A = {n: i for i, n in enumerate(ACTION_NAMES)}
CONTROL_PERIOD_S = 60.0
RECORD_S = 60.0
#: irrigation supplied as this multiple of GreenLight's transpiration (20 % drain; GreenLight has no substrate)
IRRIGATION_FACTOR = 1.2


def rmse(a: ArrayLike, b: ArrayLike) -> float:
    """Root-mean-square difference of two equal-length series (NaN pairs skipped)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        raise SpecError(f"rmse: expected equal shapes, found {a.shape} and {b.shape}")
    m = np.isfinite(a) & np.isfinite(b)
    if not m.any():
        return float("nan")
    return float(np.sqrt(np.mean((a[m] - b[m]) ** 2)))


def bias(a: ArrayLike, b: ArrayLike) -> float:
    """Mean of ``a - b`` (NaN pairs skipped)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        raise SpecError(f"bias: expected equal shapes, found {a.shape} and {b.shape}")
    m = np.isfinite(a) & np.isfinite(b)
    return float(np.mean(a[m] - b[m])) if m.any() else float("nan")


def error_pct(value: float, reference: float, *, floor: float = 1e-9) -> float | None:
    """100 (value - reference) / reference [%]; None when the reference is (about) zero."""
    if not np.isfinite(value) or not np.isfinite(reference) or abs(reference) < floor:
        return None
    return float(100.0 * (value - reference) / reference)


def _fine(t_s: NDArray, v: NDArray, t0: float, t1: float, step_s: float) -> tuple[NDArray, NDArray]:
    grid = np.arange(t0, t1 + 0.5 * step_s, step_s)
    return grid, np.interp(grid, t_s, v)


def window_means(t_s: ArrayLike, v: ArrayLike, t0: float, n: int, width_s: float = 3600.0,
                 step_s: float = 10.0) -> NDArray:
    """Means of the piecewise-linear ``v(t)`` over ``n`` windows ``[t0 + k w, t0 + (k+1) w)``."""
    t_s, v = np.asarray(t_s, float), np.asarray(v, float)
    per = int(round(width_s / step_s))
    grid = t0 + (np.arange(n * per) + 0.5) * step_s
    return np.interp(grid, t_s, v).reshape(n, per).mean(axis=1)


def integral(t_s: ArrayLike, v: ArrayLike, t0: float, t1: float, step_s: float = 10.0) -> float:
    """Integral of the piecewise-linear ``v(t)`` over ``[t0, t1]`` (trapezoid on a ``step_s`` grid)."""
    grid, y = _fine(np.asarray(t_s, float), np.asarray(v, float), t0, t1, step_s)
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(grid)))


def irrigation_for(gl: GreenLightRun, t0: float, t1: float, irr_flow_m3_s: float) -> float:
    """Irrigation duty replacing GreenLight's transpiration x :data:`IRRIGATION_FACTOR` over [t0, t1)."""
    transp = integral(gl.time_s, gl["mvCanAir"], t0, t1) / max(t1 - t0, 1.0)  # kg/(m2 s)
    return float(np.clip(IRRIGATION_FACTOR * transp * FLOOR_M2 / 1000.0 / irr_flow_m3_s, 0.0, 1.0))


def replay_actions(gl: GreenLightRun, *, start_s: float, n_periods: int, period_s: float, heat_cap_w: float,
                   irr_flow_m3_s: float):
    """GreenLight's actuator trajectories as a :class:`twin.control.replay.ActionSeries` (one zone):
    each control period carries the mean of GreenLight's signal over it. heat_frac = hBoilPipe aFlr /
    Canopy's heating capacity; vent_open = uRoof; screen_pos = uThScr; light_frac = uLamp;
    co2_frac = uExtCo2; irrigation_frac from :func:`irrigation_for` per period."""
    from twin.control.replay import ActionSeries
    from twin.validation.greenlight.mapping import ZONE_ID

    acts = np.zeros((n_periods, 1, len(ACTION_NAMES)))
    means = {k: window_means(gl.time_s, gl[k], start_s, n_periods, period_s)
             for k in ("hBoilPipe", "uRoof", "uThScr", "uLamp", "uExtCo2", "mvCanAir")}
    acts[:, 0, _A["heat_frac"]] = means["hBoilPipe"] * FLOOR_M2 / heat_cap_w
    acts[:, 0, _A["vent_open"]] = means["uRoof"]
    acts[:, 0, _A["screen_pos"]] = means["uThScr"]
    acts[:, 0, _A["light_frac"]] = means["uLamp"]
    acts[:, 0, _A["co2_frac"]] = means["uExtCo2"]
    acts[:, 0, _A["irrigation_frac"]] = IRRIGATION_FACTOR * means["mvCanAir"] * FLOOR_M2 / 1000.0 / irr_flow_m3_s
    acts = np.clip(acts, 0.0, 1.0)
    return ActionSeries(start_s + np.arange(n_periods) * period_s, [ZONE_ID], acts)


def _day_rad_sums(series, case: Case, days: float) -> NDArray:
    n_days = int(np.ceil(days))
    t = case.start_s + np.arange(n_days * 288) * 300.0
    ghi = np.maximum(series.at(t, extrapolate=True).ghi_w_m2, 0.0)
    return ghi.reshape(n_days, 288).sum(axis=1) * 300.0 * 1e-6


def canopy_run(case: Case, gl: GreenLightRun, mode: str, *, days: float, spinup_s: float = SPINUP_S) -> dict:
    """Run Canopy's :class:`~twin.sim.env.FacilityEnv` on the case (open or closed loop); results
    of :func:`twin.sim.runner.run_episode` plus ``wall_s`` and ``lai`` (the LAI Canopy held: GreenLight's
    mean LAI from ``spinup_s`` to the end)."""
    from twin.control.replay import OpenLoopPolicy
    from twin.physics.facility import params_from_facility
    from twin.sim.env import FacilityEnv
    from twin.sim.runner import run_episode

    if mode not in MODES:
        raise SpecError(f"mode: expected one of {list(MODES)}, found {mode!r}")
    # LAI: GreenLight's crop grows (cold week 0.12 -> 1.47); Canopy's FacilityEnv reads the crop's LAI
    # once, at the start (params_from_facility(day=0)), so it is held at GreenLight's mean over the
    # compared window
    lai_t0 = case.start_s + spinup_s
    lai = integral(gl.time_s, gl["lai"], lai_t0, case.start_s + days * 86400.0) / (case.start_s + days * 86400.0 - lai_t0)
    facility = greenlight_facility(case, lai_points=[(0.0, float(lai)), (400.0, float(lai))])
    series = read_case_weather(case)
    p = params_from_facility(facility).params.as_dict()
    heat_cap, irr_q = float(p["heat_cap_w"][0]), float(p["irr_flow_m3_s"][0])
    n_periods = int(round(days * 86400.0 / CONTROL_PERIOD_S))
    initial = {"t_air_c": float(gl["tAir"][0]), "rh_pct": float(min(gl["rhIn"][0], 99.0)),
               "co2_ppm": float(gl["co2InPpm"][0])}
    env = FacilityEnv(facility, start_utc=case.start_s, days=days, weather=series, control_period_s=CONTROL_PERIOD_S,
                      record_every_s=RECORD_S, initial=initial)
    if mode == "open-loop":
        policy = OpenLoopPolicy(replay_actions(gl, start_s=case.start_s, n_periods=n_periods, period_s=CONTROL_PERIOD_S,
                                               heat_cap_w=heat_cap, irr_flow_m3_s=irr_q))
    else:
        policy = GreenLightRulesPolicy(start_s=case.start_s, day_rad_sum=_day_rad_sums(series, case, days),
                                       irrigation_frac=irrigation_for(gl, case.start_s, case.start_s + days * 86400.0, irr_q))
    res = run_episode(env, policy, seed=0)
    res["lai"] = float(lai)
    res["flows"] = {k: float(v[0]) for k, v in env.flows().items()}
    return res


#: GreenLight heat fluxes [W/m2 floor] averaged in :func:`compare_case` (``greenlight_fluxes_w_m2``):
#: long-wave to the sky from cover, screen, canopy, pipes, floor and lamps; cover-to-outside
#: convection; ventilation and leakage (air and top compartment); air-floor and floor-soil
#: conduction; pipe convection and radiation; lamp convection and PAR to the canopy; canopy latent;
#: solar absorbed by the construction into the air; latent heat of condensation on the cover and screen.
GL_FLUXES = ("rCovESky", "rThScrSky", "rCanSky", "rPipeSky", "rFlrSky", "rLampSky", "hCovEOut", "hAirOut", "hTopOut",
             "hAirFlr", "hFlrSo1", "hBoilPipe", "hPipeAir", "rPipeCan", "rPipeFlr", "rPipeCovIn", "rPipeThScr", "hLampAir",
             "rParLampCan", "lCanAir", "rGlobSunAir", "lTopCovIn", "lAirThScr")
#: Canopy flow accumulators [J] averaged to W/m2 floor (``canopy_fluxes_w_m2``), sign: into the node.
CANOPY_FLUXES = ("q_heating_j", "q_lights_air_j", "q_canopy_sensible_j", "q_vent_j", "q_infiltration_j", "q_envelope_j",
                 "q_mass_to_air_j", "q_surface_condensation_j", "q_solar_mass_j", "q_ground_j", "q_canopy_rad_lights_j",
                 "q_canopy_rad_solar_j", "q_canopy_latent_j", "q_solar_in_j", "q_cover_to_air_j", "q_cover_outside_j",
                 "q_cover_sky_j", "q_cover_fir_mass_j", "q_cover_fir_canopy_j", "q_cover_condensation_j")


def _gl_fluxes(gl: GreenLightRun, t0: float, t1: float) -> dict[str, float]:
    """Means of :data:`GL_FLUXES` over [t0, t1] [W/m2]; condensation as latent heat (L = 2.45e6 J/kg)."""
    out = {}
    for k in GL_FLUXES:
        src, scale = ({"lTopCovIn": ("mvTopCovIn", 2.45e6), "lAirThScr": ("mvAirThScr", 2.45e6)}).get(k, (k, 1.0))
        if src in gl.cols:
            out[k] = scale * integral(gl.time_s, gl[src], t0, t1) / (t1 - t0)
    return out


def _stats(x: NDArray) -> dict:
    return {"mean": float(np.nanmean(x)), "min": float(np.nanmin(x)), "max": float(np.nanmax(x))}


def compare_case(name: str, *, modes: tuple[str, ...] = MODES, days: float | None = None,
                 spinup_s: float = SPINUP_S, fresh: bool = False, gl: GreenLightRun | None = None) -> list[dict]:
    """One row per mode for case ``name`` (:data:`weather.CASES`); see the module docstring."""
    if name not in CASES:
        raise SpecError(f"case: expected one of {sorted(CASES)}, found {name!r}")
    case = CASES[name]
    days = case.days if days is None else float(days)
    if not (0 <= spinup_s < days * 86400.0):
        raise SpecError(f"spinup_s: expected in [0, {days * 86400.0:g}) s for {days:g} days, found {spinup_s}")
    t_gl = time.perf_counter()
    gl = gl or greenlight_run(case, days=days, fresh=fresh)
    gl_wall = time.perf_counter() - t_gl
    t0 = case.start_s + spinup_s
    t1 = case.start_s + days * 86400.0
    n_h = int((t1 - t0) // 3600.0)
    ref = {"t_air_c": window_means(gl.time_s, gl["tAir"], t0, n_h),
           "rh_pct": window_means(gl.time_s, gl["rhIn"], t0, n_h),
           "co2_ppm": window_means(gl.time_s, gl["co2InPpm"], t0, n_h)}
    ref_heat = integral(gl.time_s, gl["hBoilPipe"], t0, t1) * 1e-6
    ref_lamp = integral(gl.time_s, gl["qLampIn"], t0, t1) * 1e-6
    ref_transp = integral(gl.time_s, gl["mvCanAir"], t0, t1)
    rows = []
    for mode in modes:
        w0 = time.perf_counter()
        res = canopy_run(case, gl, mode, days=days, spinup_s=spinup_s)
        c_wall = time.perf_counter() - w0
        ts = np.concatenate([[case.start_s], res["time_s"]])

        def series(k, first):
            return np.concatenate([[first], res[k][:, 0]])
        can = {k: window_means(ts, series(k, ref[k][0]), t0, n_h) for k in ref}

        def meter(k):  # cumulative kWh -> MJ/m2 over [t0, t1]
            v = series(k, 0.0)
            return float((np.interp(t1, ts, v) - np.interp(t0, ts, v)) * 3.6 / FLOOR_M2)
        heat, lamp = meter("e_heating_kwh"), meter("e_lights_kwh")
        transp = integral(ts, series("transp_g_m2_h", 0.0), t0, t1) / 3600.0 / 1000.0
        row = {"case": name, "mode": mode, "days_compared": (t1 - t0) / 86400.0, "hours": n_h, "lai": res["lai"],
               "heating_mj_m2": {"canopy": heat, "greenlight": ref_heat, "err_pct": error_pct(heat, ref_heat)},
               "lamp_mj_m2": {"canopy": lamp, "greenlight": ref_lamp, "err_pct": error_pct(lamp, ref_lamp)},
               "transpiration_kg_m2": {"canopy": transp, "greenlight": ref_transp,
                                       "err_pct": error_pct(transp, ref_transp)},
               "air_t_c": {"canopy": _stats(can["t_air_c"]), "greenlight": _stats(ref["t_air_c"]),
                           "rmse": rmse(can["t_air_c"], ref["t_air_c"]), "bias": bias(can["t_air_c"], ref["t_air_c"])},
               "rh_pct": {"canopy": _stats(can["rh_pct"]), "greenlight": _stats(ref["rh_pct"]),
                          "rmse": rmse(can["rh_pct"], ref["rh_pct"]), "bias": bias(can["rh_pct"], ref["rh_pct"])},
               "co2_ppm": {"canopy": _stats(can["co2_ppm"]), "greenlight": _stats(ref["co2_ppm"]),
                           "rmse": rmse(can["co2_ppm"], ref["co2_ppm"]), "bias": bias(can["co2_ppm"], ref["co2_ppm"])},
               # whole run (spin-up included) means [W/m2 floor]: the process breakdown of docs/validation.md
               "greenlight_fluxes_w_m2": _gl_fluxes(gl, case.start_s, t1),
               "canopy_fluxes_w_m2": {k: res["flows"][k] / (t1 - case.start_s) / FLOOR_M2 for k in CANOPY_FLUXES
                                      if k in res["flows"]},
               "canopy_wall_s": c_wall, "greenlight_wall_s": float(gl.meta.get("wall_s", gl_wall)),
               "greenlight_cached": gl_wall < 0.5 * float(gl.meta.get("wall_s", 0.0))}
        rows.append(row)
    return rows
