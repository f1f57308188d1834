r"""Equipment sizing of a facility's zones from design-day loads, with the twin's own models.

A mechanical engineer sizes a grow room's equipment to its design loads. This module does that
for every conditioned zone of a facility spec, with the same physics and the same equipment
models the zone kernel (:mod:`twin.physics.kernel`) runs, so that "OK" here means the twin's
equipment can hold the zone's design setpoints at the site's design conditions.

Design conditions (:func:`design_conditions`)
----------------------------------------------
One year (2025, hourly) of the twin's own weather for the site: the seeded generator
:func:`twin.weather.normals.generate_weather` from the station's monthly normals
(``datasets/climate/normals.csv``), the same generator and seed convention the simulations use.
From the 8760 hours, following ASHRAE Fundamentals 2017 ch. 14 [1]_ (annual percentiles of
hourly values, with mean coincident values):

* cooling: the 0.4 % dry-bulb (exceeded 0.4 % of the hours, i.e. the 99.6th percentile) with
  the mean coincident humidity ratio of the hours at or above it;
* dehumidification: the 0.4 % dew point with the mean coincident dry-bulb;
* heating: the 99.6 % dry-bulb (the 0.4th percentile) with the mean coincident humidity ratio
  of the hours at or below it;
* wind and global horizontal irradiance: the mean coincident values of each design set (the
  solar gain of glazed zones by day uses the coincident irradiance; the 99.6th percentile of
  hourly irradiance is reported as ``ghi_design_w_m2``, not used: with it a 4 K ventilation rise
  would need roof vents over ~40 % of a Venlo floor, beyond the 10-25 % built).

Loads (:func:`size_zone`), per design case
-------------------------------------------
Indoor design point: the controllers' nominal setpoints
(:func:`twin.control.recipe_runtime.nominal_setpoints`: middle of the recipe stage's T band by
day, 2 K lower at night, RH from the stage's VPD target), for every stage of the recipe; zones
held in a ``[setpoints]`` band use its ``t_max_c`` for cooling and ``t_min_c`` for heating.
Sensible gains to the zone air, the kernel's balance (``twin/physics/kernel.py``):

* lamps at full output: all electric power ends as heat in the room; the part absorbed by the
  canopy leaves the air as the latent heat of transpiration, so the air receives
  :math:`P_{el} - \lambda E` as sensible heat and :math:`E` as vapour (canopy energy balance
  :math:`R_n = \lambda E + H`, quasi-steady leaf);
* envelope :math:`UA\,(T_o - T_i)`; infiltration
  :math:`\rho c_p\,V\,(ACH + c_w u)/3600\,(T_o - T_i)` [1]_ ch. 16; ground
  :math:`UA_g (T_i - T_g)` only as a heating load (no credit in cooling);
* HVAC indoor fans at full duty and circulation fans; dehumidifier electric power plus the
  latent heat of the water it condenses; in heating, the evaporation heat of adiabatic
  humidifiers (ultrasonic, fog) at the humidification duty; solar :math:`G\,\tau\,A_{floor}` in glazed zones;
* partitions between conditioned zones are neglected (neighbours at similar temperature).

Latent gain: transpiration :math:`E` of the twin's Penman--Monteith / Stanghellini canopy
(:func:`twin.physics.kernel.penman_monteith_w_m2`, :func:`~twin.physics.kernel.stanghellini_rs_s_m`)
lights at full output by day and off at night, plus the
infiltration vapour exchange :math:`\rho V ACH/3600\,(W_o - W_i)`. The LAI is read from the
crop's LAI curve over each recipe stage's days (recipe day 0 = crop day 0): cooling and
dehumidification are evaluated at both ends of the stage's range (the high end has the most
latent load, the low end the most sensible load and the most over-drying by the coil), heating
and humidification at the low end.

Capacities (:func:`size_zone`)
------------------------------
The kernel's cooling coil removes ``(1 - SHR)`` of its total duty as condensate (when the air's
dew point is above the apparatus dew point) and the rest as sensible heat; a dehumidifier
removes water and returns its latent heat plus its electric power to the air. The design duties
solve the two steady balances together,

.. math:: \mathrm{SHR}\,Q_c = S_0 + D\,h_d, \qquad (1 - \mathrm{SHR})\,Q_c/\lambda + D = L_0

(:math:`S_0`, :math:`L_0` sensible and vapour gains, :math:`D` dehumidifier water removal,
:math:`h_d = \lambda + P_{dh}/\dot m_{dh}` the heat a dehumidifier returns per kg removed); a
negative :math:`D` means the coil alone over-dries the room (the difference is a humidification
load; an adiabatic humidifier's evaporation also cools the air, which lowers the coil duty and
the load to SHR times that difference); a room whose gains cannot balance its losses needs heat and no cooling. Heating design
credits no internal gain (lights off, fans and dehumidifiers not counted) [2]_.

The installed capacities are evaluated at each case's design condition with the datasheet
curves of the units: cooling ``rated x cc(indoor wet-bulb, outdoor)`` limited by the coil's
apparatus-dew-point bound, heating ``rated x hc(indoor, outdoor)`` (0 below a heat pump's
outdoor cut-out), dehumidifiers derated from their AHAM rating point by the vapour-pressure
driving force of the kernel, humidifiers at their rating. Greenhouse zones without mechanical
cooling are checked for ventilation instead: the roof-vent (plus exhaust fan) flow needed to
hold the air ``4 K`` above the design outdoor temperature under the design solar gain
(ASABE EP406 [3]_), vents fully open at the mean coincident wind and a 4 K stack; a greenhouse
dehumidifies by venting, so it gets no dehumidification check, and no humidification check
either (the vapour deficit at the heating design stays in the reported loads).

Design margins (:data:`DEFAULT_MARGINS`): 15 % on cooling and heating, 20 % on dehumidification
and humidification, the range the ASHRAE handbooks describe as common practice for safety
factors on a calculated peak (the plant transpiration estimate is less certain than a
conduction load, hence the larger latent margin) [1]_, [2]_.

References
----------
.. [1] ASHRAE, *Handbook---Fundamentals (SI)*, 2017: ch. 14 "Climatic design information"
   (0.4 %, 99.6 % design conditions, mean coincident values), ch. 16 (infiltration), ch. 18
   "Nonresidential cooling and heating load calculations" (safety factors, no internal-gain
   credit in heating).
.. [2] ASHRAE, *Handbook---HVAC Systems and Equipment (SI)*, 2020: ch. 1 (system selection and
   sizing to the design load), ch. 25 (dehumidifiers), ch. 22 (humidifiers).
.. [3] ASABE EP406.4, "Heating, ventilating and cooling greenhouses" (2003): ventilation design
   for a 4 K rise over outdoor temperature at the design solar gain.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from typing import Any

import numpy as np

from twin import psychro
from twin.errors import SpecError
from twin.physics import kernel as _k
from twin.physics.constants import (
    CP_DRY_AIR_J_KG_K,
    EPSILON_MW_RATIO,
    LATENT_HEAT_J_KG,
    MAGNUS_B,
    MAGNUS_C_C,
    R_DRY_AIR_J_KG_K,
    T_REF_AIR_K,
)
from twin.physics.facility import params_from_facility

__all__ = [
    "DEFAULT_MARGINS",
    "DesignConditions",
    "DesignPoint",
    "Check",
    "ZoneSizing",
    "design_conditions",
    "transpiration_kg_s",
    "size_zone",
    "size_facility",
]

#: Design margins over the calculated duty [-] (module docstring; ASHRAE Fundamentals ch. 18).
DEFAULT_MARGINS: dict[str, float] = {"cooling": 0.15, "heating": 0.15, "dehumidification": 0.20,
                                     "humidification": 0.20, "ventilation": 0.15}
#: Night setpoint drop below the middle of the band [K]; the controllers' nominal setpoints
#: (twin.control.recipe_runtime.nominal_setpoints, night_drop_k=2.0).
NIGHT_DROP_K = 2.0
#: Greenhouse ventilation design rise over outdoor temperature [K]; ASABE EP406 [3].
GH_VENT_RISE_K = 4.0
#: AHAM DH-1 rating point of dehumidifiers: 26.7 degC, 60 % RH (as the kernel).
_DH_RATED_T_C, _DH_RATED_RH = 26.7, 0.60
_G_M_S2 = 9.80665


@dataclass(frozen=True)
class DesignPoint:
    """One outdoor design condition: dry-bulb [degC], humidity ratio [kg/kg], wind [m/s],
    global horizontal irradiance [W/m2]."""

    t_c: float
    w_kg_kg: float
    wind_m_s: float
    ghi_w_m2: float = 0.0

    def dew_point_c(self, p_kpa: float) -> float:
        """Dew point [degC] at pressure ``p_kpa``."""
        e = p_kpa * self.w_kg_kg / (EPSILON_MW_RATIO + self.w_kg_kg)
        rh = min(100.0, 100.0 * e / float(psychro.saturation_vapour_pressure_kpa(self.t_c)))
        return float(psychro.dew_point_c(self.t_c, max(rh, 0.1)))


@dataclass(frozen=True)
class DesignConditions:
    """Design conditions of a site (module docstring): cooling 0.4 %, dehumidification 0.4 %
    dew point, heating 99.6 %; ``source`` says how they were derived."""

    station: str
    p_kpa: float
    cooling: DesignPoint
    dehumidification: DesignPoint
    heating: DesignPoint
    ghi_design_w_m2: float
    source: str


def design_conditions(station: str, *, year: int = 2025, seed: int = 0) -> DesignConditions:
    """Design conditions of ``station`` from one year of the twin's generated hourly weather.

    Parameters
    ----------
    station : str
        Station id of ``datasets/climate/normals.csv`` (the facility's ``weather_station``).
    year : int, default 2025
        Calendar year generated (1 January 00:00 UTC, 365 days, hourly).
    seed : int, default 0
        Generator seed (the study's default seed).

    Returns
    -------
    DesignConditions
        Cooling: 99.6th percentile of hourly dry-bulb with the mean humidity ratio and wind of
        the hours at or above it; dehumidification: 99.6th percentile of hourly dew point with
        the mean dry-bulb and wind of those hours; heating: 0.4th percentile of dry-bulb with the
        mean humidity ratio and wind of the hours at or below it (ASHRAE Fundamentals 2017
        ch. 14 definitions).
    """
    from twin.weather.normals import generate_weather

    ws = generate_weather(station=station, start=datetime(year, 1, 1, tzinfo=timezone.utc),
                          days=365, seed=seed, step_s=3600.0)
    t = np.asarray(ws.t_air_c)
    p = np.asarray(ws.pressure_kpa)
    e = np.asarray(psychro.vapour_pressure_kpa(t, np.asarray(ws.rh_pct), check=False))
    w = EPSILON_MW_RATIO * e / (p - e)
    dew = np.asarray(psychro.dew_point_c(t, np.clip(np.asarray(ws.rh_pct), 0.1, 100.0),
                                         check=False))
    wind = np.asarray(ws.wind_m_s)
    ghi = np.asarray(ws.ghi_w_m2)
    t_cool = float(np.quantile(t, 0.996))
    hot = t >= t_cool
    t_heat = float(np.quantile(t, 0.004))
    cold = t <= t_heat
    dew_d = float(np.quantile(dew, 0.996))
    wet = dew >= dew_d
    return DesignConditions(
        station=station, p_kpa=float(np.mean(p)),
        cooling=DesignPoint(t_cool, float(w[hot].mean()), float(wind[hot].mean()),
                            float(ghi[hot].mean())),
        dehumidification=DesignPoint(float(t[wet].mean()), float(w[wet].mean()),
                                     float(wind[wet].mean()), float(ghi[wet].mean())),
        heating=DesignPoint(t_heat, float(w[cold].mean()), float(wind[cold].mean()), 0.0),
        ghi_design_w_m2=float(np.quantile(ghi, 0.996)),
        source=(f"{year} hourly weather of twin.weather.normals.generate_weather(station="
                f"{station!r}, seed={seed}); 0.4 %/99.6 % annual percentiles with mean "
                "coincident values (ASHRAE Fundamentals 2017 ch. 14)"),
    )


def transpiration_kg_s(*, t_air_c: float, vpd_pa: float, rn_w_m2: float, lai: float,
                       r_b_s_m: float, r_s_min_s_m: float, p_pa: float,
                       crop_area_m2: float) -> float:
    r"""Canopy transpiration [kg/s] of the zone kernel at a steady indoor state.

    Big-leaf Penman--Monteith (FAO-56 eq. 3, :func:`twin.physics.kernel.penman_monteith_w_m2`)
    with the Stanghellini (1987) stomatal resistance
    (:func:`twin.physics.kernel.stanghellini_rs_s_m`), resistances per unit ground
    :math:`r_a = r_b/(2 LAI)`, :math:`r_c = r_s/(2 LAI)`, :math:`\Delta` of the Magnus curve,
    :math:`\gamma = c_p p/(\epsilon\lambda)`, :math:`\rho c_p` at the kernel's reference
    temperature; the kernel's own expressions (``twin/physics/kernel.py``), wet substrate.

    ``t_air_c`` [degC], ``vpd_pa`` [Pa], ``rn_w_m2`` absorbed radiation per m2 ground [W/m2],
    ``lai`` [m2/m2], ``r_b_s_m``, ``r_s_min_s_m`` [s/m], ``p_pa`` [Pa], ``crop_area_m2`` [m2].
    """
    if lai <= 0.0 or crop_area_m2 <= 0.0:
        return 0.0
    e_s = float(_k.es_pa(t_air_c))
    r_a = r_b_s_m / (2.0 * lai)
    r_c = float(_k.stanghellini_rs_s_m(r_s_min_s_m, rn_w_m2)) / (2.0 * lai)
    tk = t_air_c + MAGNUS_C_C
    delta = e_s * MAGNUS_B * MAGNUS_C_C / (tk * tk)
    gamma = CP_DRY_AIR_J_KG_K * p_pa / (EPSILON_MW_RATIO * LATENT_HEAT_J_KG)
    rho_cp = p_pa / (R_DRY_AIR_J_KG_K * T_REF_AIR_K) * CP_DRY_AIR_J_KG_K
    le = float(_k.penman_monteith_w_m2(rn_w_m2, vpd_pa, delta, gamma, rho_cp, r_a, r_c))
    return max(le, 0.0) * crop_area_m2 / LATENT_HEAT_J_KG


@dataclass
class Check:
    """One capacity check: the design duty, the capacity required with the margin, the
    installed capacity at the design condition, and the margin it leaves."""

    name: str
    unit: str
    case: str
    duty: float
    required: float
    installed: float
    design_margin: float
    ok: bool

    @property
    def margin(self) -> float:
        """Installed capacity over the duty, minus 1 [-] (inf when the duty is 0)."""
        return self.installed / self.duty - 1.0 if self.duty > 0 else math.inf


@dataclass
class ZoneSizing:
    """Sizing of one zone: loads per design case, the checks, notes."""

    zone_id: str
    kind: str
    loads: dict[str, dict[str, float]] = field(default_factory=dict)
    checks: list[Check] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when every check passes."""
        return all(c.ok for c in self.checks)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (margins as numbers; inf as None)."""
        checks = []
        for c in self.checks:
            d = asdict(c)
            d["margin"] = None if math.isinf(c.margin) else c.margin
            d["status"] = "OK" if c.ok else "UNDERSIZED"
            checks.append(d)
        return {"zone": self.zone_id, "kind": self.kind, "status": "OK" if self.ok else
                "UNDERSIZED", "loads": self.loads, "checks": checks, "notes": self.notes}


# --- the zone's design points -----------------------------------------------------------------
def _indoor_points(zone: Any, facility: Any) -> list[tuple[str, float, float, bool, tuple]]:
    """(label, T [degC], VPD [kPa], is_day, (LAI low, LAI high) over the stage) of the zone's
    design setpoints; the LAI range is read from the crop's LAI curve over the stage's days."""
    if zone.recipe is not None:
        rec = facility.recipes[zone.recipe]
        out = []
        xs = [p_[0] for p_ in zone.crop.lai_points] if zone.crop else [0.0]
        ys = [p_[1] for p_ in zone.crop.lai_points] if zone.crop else [0.0]
        d0 = 0.0
        for st in rec.stages:
            days = np.linspace(d0, d0 + st.duration_days, 50)
            lai_st = np.interp(days, xs, ys)
            lai_rng = (float(lai_st.min()), float(lai_st.max()))
            d0 += st.duration_days
            mid = 0.5 * (st.t_min_c + st.t_max_c)
            for day, t, vpd in ((True, mid, st.vpd_day_kpa),
                                (False, max(mid - NIGHT_DROP_K, st.t_min_c), st.vpd_night_kpa)):
                rh = float(psychro.rh_for_vpd(t, vpd, check=False))
                rh = min(max(rh, st.rh_min_pct), st.rh_max_pct)
                vpd_c = float(psychro.vpd_air_kpa(t, rh, check=False))
                out.append((f"{st.name}/{'day' if day else 'night'}", t, vpd_c, day, lai_rng))
        return out
    sp = zone.setpoints
    if sp is None:
        return []
    rh = 50.0
    if sp.rh_min_pct is not None and sp.rh_max_pct is not None:
        rh = 0.5 * (sp.rh_min_pct + sp.rh_max_pct)
    elif sp.rh_max_pct is not None:
        rh = min(rh, sp.rh_max_pct)
    elif sp.rh_min_pct is not None:
        rh = max(rh, sp.rh_min_pct)
    return [("band-max", sp.t_max_c, float(psychro.vpd_air_kpa(sp.t_max_c, rh)), True, (0.0, 0.0)),
            ("band-min", sp.t_min_c, float(psychro.vpd_air_kpa(sp.t_min_c, rh)), False, (0.0, 0.0))]


def _p(params: Any, name: str, i: int) -> float:
    return float(np.asarray(getattr(params, name))[..., i].ravel()[0])


def size_zone(facility: Any, zone_id: str, *, design: DesignConditions | None = None,
              margins: dict[str, float] | None = None) -> ZoneSizing:
    """Size one zone (see the module docstring); returns its loads and capacity checks."""
    m = dict(DEFAULT_MARGINS)
    if margins:
        unknown = set(margins) - set(m)
        if unknown:
            raise SpecError(f"margins: expected keys among {sorted(m)}, found {sorted(unknown)}")
        m.update(margins)
    zone = facility.zone(zone_id)
    if design is None:
        if not facility.weather_station:
            raise SpecError(f"facility {facility.id!r}: expected a weather_station for design "
                            "conditions, found none")
        design = design_conditions(facility.weather_station)
    fp = params_from_facility(facility)
    i = fp.zone_ids.index(zone_id)
    P = fp.params
    res = ZoneSizing(zone_id, zone.kind)
    points = _indoor_points(zone, facility)
    if not zone.conditioned or not points:
        res.notes.append("unconditioned zone (no recipe, no setpoints): not sized")
        return res

    p_pa = _p(P, "p_atm_pa", i)
    rho = p_pa / (R_DRY_AIR_J_KG_K * T_REF_AIR_K)
    rho_cp = rho * CP_DRY_AIR_J_KG_K
    vol = _p(P, "volume_m3", i)
    floor = _p(P, "floor_area_m2", i)
    ua = _p(P, "ua_envelope_w_k", i)
    if _p(P, "cover_area_m2", i) > 0:  # the kernel's cover node; a steady design balance uses its U
        ua += zone.envelope.glazing_area_m2 * zone.envelope.glazing_u_w_m2k
    ua_g = _p(P, "ua_ground_w_k", i)
    t_g = _p(P, "t_ground_c", i)
    ach, ach_w = _p(P, "ach_infiltration_per_h", i), _p(P, "ach_infiltration_wind_per_m_s", i)
    crop = _p(P, "crop_area_m2", i)
    r_b, r_smin = _p(P, "r_b_s_m", i), _p(P, "r_s_min_s_m", i)
    k_ext, refl = _p(P, "k_ext", i), _p(P, "canopy_reflectance", i)
    led_w = _p(P, "light_power_w", i)
    photons = led_w * _p(P, "light_efficacy_umol_j", i) * _p(P, "light_utilisation", i)
    fans_w = _p(P, "hvac_fan_power_w", i) + _p(P, "circ_fan_power_w", i)
    t_adp = _p(P, "t_adp_c", i)
    dh_t_coil = _p(P, "dh_t_coil_c", i)
    e_dh = float(_k.es_pa(dh_t_coil))
    e_dh_rated = max(_DH_RATED_RH * float(_k.es_pa(_DH_RATED_T_C)) - e_dh, 1.0)
    glazed = zone.envelope.glazing_area_m2 > 0 and zone.envelope.glazing_transmissivity > 0
    tau = zone.envelope.glazing_transmissivity if glazed else 0.0

    hvac = [e for e in zone.equipment if e.type in ("heat_pump", "rooftop_unit", "split",
                                                      "chilled_water")]
    cool_units = [e for e in hvac if e.rated_cooling_capacity_w > 0]
    heat_units = [e for e in hvac if e.rated_heating_capacity_w > 0]
    pipes = [e for e in zone.equipment if e.type == "boiler_pipe_heating"]
    dehus = [e for e in zone.equipment if e.type == "dehumidifier"]
    hums = [e for e in zone.equipment if e.type == "humidifier"]
    vents = [e for e in zone.equipment if e.type == "roof_vent"]
    exhaust = [e for e in zone.equipment if (e.type == "fan" and e.kind != "circulation")]
    cool_cap_rated = sum(e.count * e.rated_cooling_capacity_w for e in cool_units)
    shr = (sum(e.count * e.rated_cooling_capacity_w * e.sensible_heat_ratio for e in cool_units)
           / cool_cap_rated) if cool_cap_rated > 0 else 0.75
    cspan = _p(P, "cool_coil_span_k", i)
    # dehumidifier: heat returned per kg removed (power / derated removal + latent heat)
    dh_kg_rated = sum(e.count * e.capacity_l_day for e in dehus) / 86400.0
    dh_w = sum(e.count * e.power_w for e in dehus)
    if dh_kg_rated <= 0:  # class values of the 500-pint template for a zone without one
        dh_kg_rated, dh_w = 239.0 / 86400.0, 2770.0
        if zone.kind != "greenhouse":
            res.notes.append("no dehumidifier installed: dehumidifier heat from the dehu-500pt "
                             "class")
    hum_kg = sum(e.count * e.capacity_kg_h for e in hums) / 3600.0
    hum_adiabatic = any(e.adiabatic for e in hums)

    def f_abs(l_: float) -> float:
        return (1.0 - refl) * (1.0 - math.exp(-k_ext * l_)) if l_ > 0 and crop > 0 else 0.0

    worst: dict[str, Check] = {}

    def heat_capacity(t_in: float, t_out: float) -> float:
        """Installed heating at indoor ``t_in`` and outdoor ``t_out`` [W] (kernel's model)."""
        cap = 0.0
        for e in heat_units:
            if e.heating_source == "heat_pump" and t_out < e.min_outdoor_heating_c:
                continue
            cap += e.count * e.rated_heating_capacity_w * max(
                float(e.heating_capacity_ft(t_in, t_out)), 0.0)
        cap += sum(e.count * e.capacity_w for e in pipes)
        hcap = _p(P, "heat_cap_w", i)
        if hcap > 0:  # supply-temperature limit of the delivery
            cap = min(cap, hcap / _p(P, "heat_supply_rise_k", i)
                      * max(_p(P, "heat_supply_max_c", i) - t_in, 0.0))
        return cap

    def check(name: str, unit: str, case: str, duty: float, installed: float, mg: float) -> None:
        if (name == "dehumidification" and skip_dh) or (name == "humidification" and skip_hum):
            return
        req = duty * (1.0 + mg)
        c = Check(name, unit, case, duty, req, installed, mg, installed >= req - 1e-9)
        old = worst.get(name)
        # keep the case with the smallest installed/required ratio
        if old is None or (req > 0 and (old.required <= 0 or
                                         installed / req < old.installed / old.required)):
            worst[name] = c

    banded = zone.recipe is None  # a [setpoints] band: cool to t_max, heat to t_min
    sp = zone.setpoints
    cases = []
    for label, t_in, vpd_kpa, is_day, (lai_lo, lai_hi) in points:
        for dname, out in (("cooling", design.cooling),
                           ("dehumidification", design.dehumidification),
                           ("heating", design.heating)):
            if banded and (dname == "heating") == (label == "band-max"):
                continue
            if dname == "heating" or banded:  # heating / humidification: least transpiration
                cases.append((dname, label, t_in, vpd_kpa, is_day, out, lai_lo))
                continue
            # both ends of the stage's LAI: most latent at the high end, most sensible (and the
            # coil's over-drying) at the low end
            for lai_c in sorted({lai_lo, lai_hi}, reverse=True):
                cases.append((dname, f"{label}, LAI {lai_c:.1f}", t_in, vpd_kpa, is_day, out,
                              lai_c))
    skip_dh = banded and (sp is None or sp.rh_max_pct is None)
    skip_hum = banded and (sp is None or sp.rh_min_pct is None)
    if zone.kind == "greenhouse":
        # humidity of a greenhouse is managed with its vents and screens; its humidification
        # need at the heating design is reported in the loads (vapour_gain_kg_h < 0), not checked
        skip_hum = True
    is_gh = zone.kind == "greenhouse" and not cool_units
    for dname, label, t_in, vpd_kpa, is_day, out, lai_case in cases:
        case = f"{dname}: {label}"
        e_s = float(_k.es_pa(t_in))
        e_a = e_s - vpd_kpa * 1000.0
        w_in = EPSILON_MW_RATIO * e_a / (p_pa - e_a)
        q_inf = (ach + ach_w * out.wind_m_s) * vol / 3600.0  # m3/s
        light = led_w if is_day else 0.0
        solar = (out.ghi_w_m2 * tau * floor) if (glazed and is_day) else 0.0
        rad_can = (photons / _p(P, "light_umol_per_j_radiant", i) if is_day else 0.0) \
            * f_abs(lai_case) + solar * min(crop / floor, 1.0) * f_abs(lai_case)
        rn = rad_can / crop if crop > 0 else 0.0
        e_tr = transpiration_kg_s(t_air_c=t_in, vpd_pa=vpd_kpa * 1000.0, rn_w_m2=rn,
                                  lai=lai_case, r_b_s_m=r_b, r_s_min_s_m=r_smin, p_pa=p_pa,
                                  crop_area_m2=crop)
        q_env = ua * (out.t_c - t_in)
        q_infs = rho_cp * q_inf * (out.t_c - t_in)
        m_infl = rho * q_inf * (out.w_kg_kg - w_in)  # vapour gain by infiltration [kg/s]
        s0 = light + solar + fans_w + q_env + q_infs - e_tr * LATENT_HEAT_J_KG
        l0 = e_tr + m_infl
        res.loads[case] = {
            "t_out_c": out.t_c, "w_out_kg_kg": out.w_kg_kg, "t_in_c": t_in, "vpd_in_kpa": vpd_kpa,
            "lamps_w": light, "solar_w": solar, "fans_w": fans_w, "envelope_w": q_env,
            "infiltration_sensible_w": q_infs, "transpiration_kg_h": e_tr * 3600.0,
            "transpiration_latent_w": e_tr * LATENT_HEAT_J_KG,
            "infiltration_vapour_kg_h": m_infl * 3600.0, "sensible_gain_w": s0,
            "vapour_gain_kg_h": l0 * 3600.0,
        }
        # installed capacities at this design condition
        dh_factor = max(e_a - e_dh, 0.0) / e_dh_rated
        dh_avail = dh_kg_rated * dh_factor if dehus else 0.0
        h_d = LATENT_HEAT_J_KG + (dh_w / (dh_kg_rated * dh_factor) if dh_factor > 0 else 0.0)
        t_wb = float(_k.wet_bulb_c(t_in, w_in, p_pa))
        cap_c = sum(e.count * e.rated_cooling_capacity_w
                    * max(float(e.cooling_capacity_ft(t_wb, out.t_c)), 0.0) for e in cool_units)
        wet_coil = w_in > EPSILON_MW_RATIO * float(_k.es_pa(t_adp)) / (p_pa - float(_k.es_pa(t_adp)))
        shr_eff = shr if wet_coil else 1.0
        sens_max = cool_cap_rated / cspan * max(t_in - t_adp, 0.0) if cool_cap_rated > 0 else 0.0
        cap_sens = min(shr_eff * cap_c, sens_max)

        if dname == "heating":
            # no credit for internal gains: lights, fans and dehumidifier heat not counted
            loss = -(q_env + q_infs) + ua_g * (t_in - t_g)
            if hum_adiabatic:  # adiabatic humidifiers take their evaporation heat from the air
                loss += max(-l0, 0.0) * LATENT_HEAT_J_KG
            cap_h = heat_capacity(t_in, out.t_c)
            check("heating", "W", case, max(loss, 0.0), cap_h, m["heating"])
            # humidification: dry outdoor air, least transpiration, coil off
            check("humidification", "kg/h", case, max(-l0, 0.0) * 3600.0, hum_kg * 3600.0,
                  m["humidification"])
            continue
        if is_gh:
            # ventilation: hold T_out + rise under the design gains (ASABE EP406)
            q_need = max(s0, 0.0) / (rho_cp * GH_VENT_RISE_K)  # sensible gains [m3/s]
            dtk = GH_VENT_RISE_K / (out.t_c + GH_VENT_RISE_K / 2 + 273.15)
            vent_q = 0.0
            for e in vents:
                drive = 2.0 * _G_M_S2 * dtk * _p(P, "vent_height_m", i) / 4.0 \
                    + e.wind_coefficient * out.wind_m_s ** 2
                vent_q += e.count * e.area_m2 * 0.5 * e.discharge_coefficient * math.sqrt(drive)
            vent_q += sum(e.count * e.airflow_m3_s for e in exhaust)
            check("ventilation", "m3/s", case, q_need, vent_q, m["ventilation"])
            continue  # a greenhouse dehumidifies by venting (no dehumidification check)
        # coil + dehumidifier steady balance (module docstring, eq. 1)
        if s0 + max(l0, 0.0) * h_d <= 0.0:
            q_c, d = 0.0, max(l0, 0.0)
            check("heating", "W", case, -(s0 + d * h_d), heat_capacity(t_in, out.t_c),
                  m["heating"])
        else:
            lat = (1.0 - shr_eff) / (shr_eff * LATENT_HEAT_J_KG)
            d = (l0 - lat * s0) / (1.0 + lat * h_d)
            if d < 0.0:
                d = 0.0
            q_c = (s0 + d * h_d) / shr_eff
            m_coil = (1.0 - shr_eff) * q_c / LATENT_HEAT_J_KG
            over_dry = max(m_coil - l0, 0.0)
            if over_dry > 0 and (hum_adiabatic or not hums):
                # an adiabatic humidifier's evaporation cools the air, so the coil runs less:
                # SHR Q = S0 - m_h lambda, (1 - SHR) Q / lambda = L0 + m_h
                # -> m_h = (1 - SHR) S0 / lambda - SHR L0 = SHR x over_dry
                over_dry *= shr_eff
            if over_dry > 0:
                check("humidification", "kg/h", case, over_dry * 3600.0, hum_kg * 3600.0,
                      m["humidification"])
        check("cooling_sensible", "W", case, shr_eff * q_c, cap_sens, m["cooling"])
        check("dehumidification", "kg/h", case, d * 3600.0, dh_avail * 3600.0,
              m["dehumidification"])
        res.loads[case].update({"coil_total_w": q_c, "coil_sensible_w": shr_eff * q_c,
                                "coil_latent_kg_h": (1.0 - shr_eff) * q_c / LATENT_HEAT_J_KG * 3600,
                                "dehumidifier_kg_h": d * 3600.0,
                                "dehumidifier_heat_w": d * h_d,
                                "coil_available_w": cap_c, "coil_sensible_available_w": cap_sens,
                                "dehumidifier_available_kg_h": dh_avail * 3600.0,
                                "indoor_wet_bulb_c": t_wb})
    if hum_adiabatic:
        res.notes.append("adiabatic humidifier: its evaporation heat is a heating load")
    if is_gh:
        res.notes.append("greenhouse without mechanical cooling: cooling checked as ventilation "
                         f"for a {GH_VENT_RISE_K:g} K rise over outdoor (ASABE EP406)")
    res.checks = [worst[k] for k in ("cooling_sensible", "ventilation", "heating",
                                     "dehumidification", "humidification") if k in worst]
    return res


def size_facility(facility: Any, *, design: DesignConditions | None = None,
                  margins: dict[str, float] | None = None) -> dict[str, Any]:
    """Size every zone of ``facility``; returns ``{"facility", "design", "zones": [ZoneSizing]}``."""
    if design is None:
        if not facility.weather_station:
            raise SpecError(f"facility {facility.id!r}: expected a weather_station for design "
                            "conditions, found none")
        design = design_conditions(facility.weather_station)
    zones = [size_zone(facility, z.id, design=design, margins=margins) for z in facility.zones]
    return {"facility": facility.id, "design": design, "zones": zones}
