"""GreenLight's default climate control (Katzin 2021) as a Canopy policy.

The rules are those of ``extension_greenhouse_katzin_2021_vanthoor_2011.json`` ("Greenhouse climate
control", GreenLight 2.0.5), evaluated on the observation each control period instead of inside the
ODE right-hand side. Every switch is GreenLight's smooth proportional controller

    P(x, sp, band, lo, hi) = lo + (hi - lo) / (1 + exp(-2 / band * ln(100) * (x - sp - band / 2)))

(so ``P`` goes from 1 % to 99 % of its range as ``x`` crosses ``sp .. sp + band``). Setpoints
[unit] (GreenLight's names): heating tSpDay 19.5 / tSpNight 18.5 degC, band -1 K; vents for heat above
heat setpoint + 5 K (band 4 K), for humidity above rhMax 87 % (band 50 %), closed when colder than heat
setpoint - 1 K; thermal screen closed when outdoor is below 5 degC (day) / 10 degC (night), opened for
humidity above 85 % (band 10 %) or heat above setpoint + 4 K; lamps 00:00-18:00 local while the sun
is below 400 W/m2 and the day's radiation sum below 10 MJ/m2; CO2 to 1000 ppm while "day inside"
(sun or lamps), band -100 ppm. ``isDay`` = global radiation > 20 W/m2 (as GreenLight's input files).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from twin.physics import ACTION_NAMES

__all__ = ["proportional", "GreenLightRulesPolicy", "greenlight_rules"]

_A = {n: i for i, n in enumerate(ACTION_NAMES)}
_LN100 = math.log(100.0)


def proportional(x, sp, band, lo, hi):
    """GreenLight's ``proportionalControl`` [-]."""
    z = np.clip(-2.0 / band * _LN100 * (np.asarray(x, float) - sp - band / 2.0), -700.0, 700.0)
    return lo + (hi - lo) / (1.0 + np.exp(z))


def greenlight_rules(*, t_air_c, rh_pct, co2_ppm, t_out_c: float, ghi_w_m2: float, hour: float,
                     day_rad_sum_mj_m2: float) -> dict[str, NDArray]:
    """GreenLight's control signals (uBoil, uRoof, uThScr, uLamp, uExtCo2, heatSetPoint) [-, degC]."""
    is_day = 1.0 if ghi_w_m2 > 20.0 else 0.0
    lamp_window = 1.0 if 0.0 < hour < 18.0 else 0.0
    dark_day = 1.0 if day_rad_sum_mj_m2 < 10.0 else 0.0
    lamp_no_cons = (1.0 if ghi_w_m2 < 400.0 else 0.0) * dark_day * lamp_window
    smooth_lamp = min(max(0.0, min(1.0, hour + 1.0)), max(0.0, min(1.0, 18.0 - hour + 1.0))) * dark_day
    day_inside = max(smooth_lamp, is_day)
    hsp = day_inside * 19.5 + (1.0 - day_inside) * 18.5
    u_boil = proportional(t_air_c, hsp, -1.0, 0.0, 1.0)
    heat_max = hsp + 5.0
    vent_heat = proportional(t_air_c, heat_max, 4.0, 0.0, 1.0)
    vent_rh = proportional(rh_pct, 87.0, 50.0, 0.0, 1.0)
    vent_cold = proportional(t_air_c, hsp - 1.0, -1.0, 1.0, 0.0)
    u_roof = np.minimum(vent_cold, np.maximum(vent_heat, vent_rh))
    scr_sp = is_day * 5.0 + (1.0 - is_day) * 10.0
    scr_cold = proportional(t_out_c, scr_sp, -1.0, 0.0, 1.0)
    scr_rh = np.maximum(proportional(rh_pct, 85.0, 10.0, 1.0, 0.0), 1.0 - vent_cold)
    scr_heat = proportional(t_air_c, hsp + 4.0, 1.0, 1.0, 0.0)
    u_scr = np.minimum(scr_cold, np.minimum(scr_heat, scr_rh))
    u_lamp = lamp_no_cons * proportional(t_air_c, heat_max + 100.0, -0.5, 0.0, 1.0) * (
        is_day + (1.0 - is_day) * np.maximum(proportional(rh_pct, 187.0, -0.5, 0.0, 1.0), 1.0 - vent_cold))
    u_co2 = proportional(co2_ppm, day_inside * 1000.0, -100.0, 0.0, 1.0)
    return {"uBoil": u_boil, "uRoof": u_roof, "uThScr": u_scr, "uLamp": u_lamp, "uExtCo2": u_co2,
            "heatSetPoint": np.full_like(np.asarray(t_air_c, float), hsp)}


class GreenLightRulesPolicy:
    """Canopy policy (``act(obs) -> (n_zones, 10)``) running :func:`greenlight_rules`.

    ``day_rad_sum`` maps a local calendar day (``(time_s - start_s) // 86400`` from the run's local
    midnight start) to that day's global radiation sum [MJ/m2] (GreenLight's ``dayRadSum`` input, the
    whole day's total as in its weather files). ``irrigation_frac`` is held (GreenLight has no
    substrate; Canopy's must not dry out)."""

    def __init__(self, *, start_s: float, day_rad_sum: NDArray, irrigation_frac: float = 0.0) -> None:
        self.start_s = float(start_s)
        self.day_rad_sum = np.asarray(day_rad_sum, float)
        self.irrigation_frac = float(irrigation_frac)

    def act(self, obs: dict) -> NDArray:
        rel = obs["time_s"] - self.start_s
        day = int(min(max(rel // 86400.0, 0), self.day_rad_sum.size - 1))
        hour = (rel % 86400.0) / 3600.0
        u = greenlight_rules(t_air_c=obs["t_air_c"], rh_pct=obs["rh_pct"], co2_ppm=obs["co2_ppm"],
                             t_out_c=float(obs["t_out_c"]), ghi_w_m2=float(obs["ghi_w_m2"]), hour=hour,
                             day_rad_sum_mj_m2=float(self.day_rad_sum[day]))
        n = np.asarray(obs["t_air_c"]).size
        a = np.zeros((n, len(ACTION_NAMES)))
        a[:, _A["heat_frac"]] = u["uBoil"]
        a[:, _A["vent_open"]] = u["uRoof"]
        a[:, _A["screen_pos"]] = u["uThScr"]
        a[:, _A["light_frac"]] = u["uLamp"]
        a[:, _A["co2_frac"]] = u["uExtCo2"]
        a[:, _A["irrigation_frac"]] = self.irrigation_frac
        return np.clip(a, 0.0, 1.0)
