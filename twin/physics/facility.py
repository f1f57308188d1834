"""Adapter from the facility specification (:mod:`twin.spec`) to the kernel's :class:`ZoneParams`.

Written against ``twin.spec`` as it stood on 2026-12-14 (``Facility``, ``Zone``, equipment models).
Where the spec has no field for a kernel parameter the default of :data:`PARAM_SPECS` is kept and
listed in :attr:`FacilityParams.notes`; the mapping rules are in ``docs/physics.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from twin import psychro
from twin.errors import SpecError
from twin.physics.constants import CP_DRY_AIR_J_KG_K, R_DRY_AIR_J_KG_K, T_REF_AIR_K
from twin.physics.params import CURVE_TERMS, HVAC_CURVES, PARAM_SPECS, Adjacency, ZoneParams

__all__ = ["FacilityParams", "params_from_facility", "leaf_boundary_resistance_s_m"]

# Substrate volume per m2 of canopy [m3/m2] when the spec has none: rockwool slab of
# 1.0 x 0.15 x 0.075 m per 0.9 m2 (Grodan datasheets) ~ 0.0125 m3/m2.
_SUBSTRATE_M3_PER_M2 = 0.0125
# Indoor air speed over the canopy [m/s] and leaf-air temperature difference [K] used to
# evaluate the boundary-layer resistance (Stanghellini 1987: 0.1-0.3 m/s in greenhouses).
_AIR_SPEED_M_S = 0.1
_LEAF_DT_K = 1.0
_DEFAULTS = {s.name: s.default for s in PARAM_SPECS}
# Highest delivery temperature of each heating source [degC] (see PARAM_SPECS
# ``heat_supply_max_c``): heat-pump condensing limit (supply air ~55 degC, ASHRAE HVAC Systems &
# Equipment 2020 ch. 9), hot-water coil at the usual 80-82 degC supply water, furnace and
# electric-resistance high-limit switches ~80 degC.
_HEAT_SUPPLY_MAX_C = {"heat_pump": 55.0, "gas_furnace": 80.0, "hot_water": 80.0,
                      "electric_resistance": 80.0}
# Room temperature at which pipe-rail output is rated [degC]; EN 442-2.
_PIPE_RATING_ROOM_C = 20.0


def leaf_boundary_resistance_s_m(leaf_width_m: float, *, air_speed_m_s: float = _AIR_SPEED_M_S,
                                 leaf_dt_k: float = _LEAF_DT_K) -> float:
    r"""Leaf boundary-layer resistance to heat [s/m], Stanghellini (1987) mixed convection.

    .. math:: r_b = \frac{1174\,\sqrt{l}}{\left(l\,|T_l - T_a| + 207\,u^2\right)^{1/4}}

    ``leaf_width_m`` l [m], ``air_speed_m_s`` u [m/s], ``leaf_dt_k`` |T_l - T_a| [K].
    """
    return 1174.0 * math.sqrt(leaf_width_m) / (leaf_width_m * leaf_dt_k + 207.0 * air_speed_m_s**2) ** 0.25


@dataclass
class FacilityParams:
    """Kernel inputs for one facility: zone ids (kernel order), parameters, partitions, notes."""

    zone_ids: list[str]
    params: ZoneParams
    adjacency: Adjacency
    notes: list[str] = field(default_factory=list)


def _curve_slope_per_k(curve: Any, *, x_c: float, y_c: float) -> float:
    """Relative slope of a biquadratic modifier in outdoor temperature at the rating point [1/K]."""
    f0 = float(curve(x_c, y_c))
    if f0 <= 0:
        return 0.0
    df = float(curve(x_c, y_c + 5.0)) - float(curve(x_c, y_c - 5.0))
    return float(np.clip(df / 10.0 / f0, -0.2, 0.2))


def _curve_row(curve: Any) -> np.ndarray:
    """A ``Biquadratic`` as the kernel's 10 numbers (a..f, x_min, x_max, y_min, y_max)."""
    return np.array([float(getattr(curve, t)) for t in CURVE_TERMS])


class _CurveMix:
    """Capacity-weighted mix of the biquadratic curves of a zone's units.

    Coefficients are weighted by capacity (exact for the total capacity when the units share
    their clip ranges); ranges are those of the largest unit, and a note records a mismatch.
    """

    def __init__(self) -> None:
        self.sum = np.zeros(6)
        self.w = 0.0
        self.big: tuple[float, np.ndarray] | None = None
        self.ranges: set[tuple[float, ...]] = set()

    def add(self, row: np.ndarray, weight: float) -> None:
        if weight <= 0:
            return
        self.sum += weight * row[:6]
        self.w += weight
        self.ranges.add(tuple(row[6:]))
        if self.big is None or weight > self.big[0]:
            self.big = (weight, row)

    def row(self) -> np.ndarray | None:
        if self.big is None:
            return None
        return np.concatenate([self.sum / self.w, self.big[1][6:]])


def params_from_facility(
    facility: Any,
    *,
    day: float = 0.0,
    solar_input: Literal["transmitted", "horizontal"] = "transmitted",
    hvac_model: Literal["curves", "linear"] = "curves",
) -> FacilityParams:
    """Build :class:`ZoneParams` and :class:`Adjacency` from a ``twin.spec.Facility``.

    Parameters
    ----------
    facility : twin.spec.Facility
        A validated facility specification.
    day : float, default 0
        Day since simulation start at which the crop's LAI curve is read [day].
    solar_input : {"transmitted", "horizontal"}
        "transmitted": the solar weather input is already transmitted into each zone (the MuJoCo
        scene's output), so the glazing factor is 1. "horizontal": the input is outdoor global
        horizontal irradiance and the zone's ``glazing_transmissivity`` is applied.
    hvac_model : {"curves", "linear"}
        "curves": HVAC capacity and COP from the spec's biquadratic curves (indoor wet-bulb or
        dry-bulb and outdoor dry-bulb), heat-pump heating cut out below
        ``min_outdoor_heating_c``. "linear": capacity derated linearly in outdoor temperature
        (slope of the curve at the rating point) and COP a Carnot fraction.

    Returns
    -------
    FacilityParams
    """
    if hvac_model not in ("curves", "linear"):
        raise SpecError(f"hvac_model: expected 'curves' or 'linear', found {hvac_model!r}")
    if solar_input not in ("transmitted", "horizontal"):
        raise SpecError(f"solar_input: expected 'transmitted' or 'horizontal', found {solar_input!r}")
    zones = list(facility.zones)
    nz = len(zones)
    cols: dict[str, list[float]] = {s.name: [] for s in PARAM_SPECS}
    notes: list[str] = ["t_ground_c, t_adp_c, co2_outdoor_ppm, photosynthesis and substrate "
                        "hydraulics use PARAM_SPECS defaults (no spec field)"]
    p_atm = float(psychro.atmospheric_pressure_kpa(facility.location.elevation_m)) * 1000.0
    for z in zones:
        v = dict(_DEFAULTS)
        v["floor_area_m2"] = z.floor_area_m2
        v["volume_m3"] = z.volume_m3
        v["p_atm_pa"] = p_atm
        env = z.envelope
        ua = env.ua_outdoor_w_k()
        # a glazed cover is a node of its own (kernel: convection, FIR to the sky, condensation);
        # its U-value then leaves the envelope conductance, which keeps walls and opaque roof
        if env.glazing_area_m2 > 0:
            v["cover_area_m2"] = env.glazing_area_m2
            ua = env.wall_area_m2 * env.wall_u_w_m2k + env.roof_area_m2 * env.roof_u_w_m2k
        v["ua_envelope_w_k"] = ua
        v["ua_ground_w_k"] = env.ground_u_w_m2k * z.floor_area_m2
        v["c_mass_j_k"] = z.thermal_mass.heat_capacity_j_k
        v["ha_mass_w_k"] = z.thermal_mass.ua_air_w_k
        v["ach_infiltration_per_h"] = z.infiltration.ach_per_h
        v["ach_infiltration_wind_per_m_s"] = z.infiltration.wind_coefficient_per_h_m_s
        v["glazing_solar_frac"] = 1.0 if solar_input == "transmitted" else env.glazing_transmissivity
        # crop
        tiers = z.geometry.tiers
        if z.crop is not None:
            crop_area = z.floor_area_m2 * z.crop.planted_fraction * tiers
            v["crop_area_m2"] = crop_area
            v["lai"] = float(z.crop.lai_at(day))
            v["k_ext"] = z.crop.extinction_coefficient
            v["r_s_min_s_m"] = z.crop.r_s_min_s_m
            v["r_b_s_m"] = leaf_boundary_resistance_s_m(z.crop.leaf_width_m)
            v["sub_volume_m3"] = crop_area * _SUBSTRATE_M3_PER_M2
        else:
            v["crop_area_m2"] = 0.0
            v["lai"] = 0.0
            v["sub_volume_m3"] = 0.0
        # equipment (sums over units; capacity-weighted mixes)
        heat_w = {0: 0.0, 1: 0.0, 2: 0.0}
        heat_eta_w = {0: 0.0, 1: 0.0, 2: 0.0}
        cool_w = cool_cop_w = cool_shr_w = cool_slope_w = heat_slope_w = 0.0
        # heat-capacity flows [W/K]: coil air of cooling units, heat delivery of heaters
        rho_cp = p_atm / (R_DRY_AIR_J_KG_K * T_REF_AIR_K) * CP_DRY_AIR_J_KG_K
        g_cool = g_heat = g_heat_tsup = 0.0
        mix = {pre: _CurveMix() for pre in HVAC_CURVES}
        hp_cut_w = hp_w = 0.0
        dh_kg = dh_w = hum_kg = hum_w = hum_steam = co2 = led_w = led_ppf = 0.0
        fan_q = fan_w = vent_a = vent_cd = vent_cw = irr_q = irr_w = hvac_fan = circ_fan = 0.0
        scr_tau, scr_save = 1.0, 0.0
        has_screen = False
        for e in z.equipment:
            t = e.type
            n = e.count
            if t in ("heat_pump", "rooftop_unit", "split", "chilled_water"):
                qc = n * e.rated_cooling_capacity_w
                hvac_fan += n * e.fan_power_w
                cool_w += qc
                cool_cop_w += qc * e.rated_cooling_cop
                cool_shr_w += qc * e.sensible_heat_ratio
                cool_slope_w += qc * _curve_slope_per_k(e.cooling_capacity_ft, x_c=19.4, y_c=35.0)
                g_air = rho_cp * n * e.supply_airflow_m3_s
                mix["cc"].add(_curve_row(e.cooling_capacity_ft), qc)
                mix["ce"].add(_curve_row(e.cooling_eir_ft), qc)
                if qc > 0:
                    g_cool += g_air
                qh = n * e.rated_heating_capacity_w
                if qh > 0:
                    kind = {"heat_pump": 0, "gas_furnace": 1, "hot_water": 1,
                            "electric_resistance": 2}[e.heating_source]
                    heat_w[kind] += qh
                    heat_eta_w[kind] += qh * e.rated_heating_cop
                    heat_slope_w += qh * _curve_slope_per_k(e.heating_capacity_ft, x_c=21.1, y_c=8.33)
                    g_heat += g_air
                    g_heat_tsup += g_air * _HEAT_SUPPLY_MAX_C[e.heating_source]
                    mix["hc"].add(_curve_row(e.heating_capacity_ft), qh)
                    mix["he"].add(_curve_row(e.heating_eir_ft), qh)
                    if kind == 0:
                        hp_cut_w += qh * e.min_outdoor_heating_c
                        hp_w += qh
            elif t == "boiler_pipe_heating":
                qh = n * e.capacity_w
                heat_w[1] += qh
                heat_eta_w[1] += qh * e.efficiency
                g_pipe = qh / max(e.max_water_c - _PIPE_RATING_ROOM_C, 1.0)
                g_heat += g_pipe
                g_heat_tsup += g_pipe * e.max_water_c
                flat = np.array([1.0, 0, 0, 0, 0, 0, -50.0, 60.0, -40.0, 55.0])  # constant curve
                mix["hc"].add(flat, qh)
                mix["he"].add(flat, qh)
            elif t == "dehumidifier":
                dh_kg += n * e.capacity_l_day / 86400.0
                dh_w += n * e.power_w
            elif t == "humidifier":
                hum_kg += n * e.capacity_kg_h / 3600.0
                hum_w += n * e.power_w
                hum_steam += n * e.capacity_kg_h * (0.0 if e.adiabatic else 1.0) / 3600.0
            elif t == "co2_injector":
                co2 += n * e.max_rate_kg_h / 3600.0
            elif t == "led":
                led_w += n * e.power_w
                led_ppf += n * e.power_w * e.efficacy_umol_j
            elif t == "fan":
                if e.kind != "circulation":
                    fan_q += n * e.airflow_m3_s
                    fan_w += n * e.power_w
                else:
                    circ_fan += n * e.power_w
            elif t == "economiser":
                fan_q += n * e.max_outdoor_airflow_m3_s
                fan_w += n * e.power_w
            elif t == "roof_vent":
                a = n * e.area_m2
                vent_a += a
                vent_cd += a * e.discharge_coefficient
                vent_cw += a * e.wind_coefficient
            elif t == "screen":
                has_screen = True
                scr_tau = min(scr_tau, e.par_transmissivity)
                scr_save = max(scr_save, e.energy_saving_fraction)
            elif t == "irrigation":
                irr_q += n * e.valves * e.flow_l_min_per_valve / 60000.0
                irr_w += n * e.pump_power_w
        total_heat = sum(heat_w.values())
        v["heat_cap_w"] = total_heat
        if total_heat > 0:
            kind = max(heat_w, key=lambda k: heat_w[k])
            v["heat_kind"] = float(kind)
            eff = heat_eta_w[kind] / heat_w[kind]
            v["heat_cop_rated"] = float(np.clip(eff, 0.5, 8.0))
            if kind == 0:
                # Carnot fraction reproducing the rated COP at 21.1 degC in / 8.3 degC out
                t_sink = 21.1 + 10.0
                eff = eff * (t_sink - (8.33 - 5.0)) / (t_sink + 273.15)
            elif kind == 2:
                eff = 1.0
            v["heat_eta"] = float(np.clip(eff, 0.01, 1.0))
            v["heat_cap_slope_per_k"] = heat_slope_w / total_heat
            if g_heat > 0:
                v["heat_supply_max_c"] = g_heat_tsup / g_heat
                v["heat_supply_rise_k"] = float(np.clip(total_heat / g_heat, 1.0, 200.0))
            if len([k for k in heat_w if heat_w[k] > 0]) > 1:
                notes.append(f"zone {z.id}: mixed heating sources lumped as kind {kind}")
        v["cool_cap_w"] = cool_w
        if cool_w > 0:
            cop = cool_cop_w / cool_w
            v["cool_cop_rated"] = float(np.clip(cop, 1.0, 10.0))
            t_evap = v["t_adp_c"] - 5.0
            v["cool_eta"] = float(np.clip(cop * (35.0 + 10.0 - t_evap) / (t_evap + 273.15), 0.01, 1.0))
            v["cool_shr"] = float(np.clip(cool_shr_w / cool_w, 0.3, 1.0))
            v["cool_cap_slope_per_k"] = cool_slope_w / cool_w
            if g_cool > 0:
                v["cool_coil_span_k"] = float(np.clip(cool_w / g_cool, 1.0, 100.0))
        v["dh_cap_kg_s"] = dh_kg
        v["dh_power_w"] = dh_w
        v["hum_cap_kg_s"] = hum_kg
        v["hum_power_w"] = hum_w
        v["hum_kind"] = 1.0 if hum_kg > 0 and hum_steam > 0.5 * hum_kg else 0.0
        v["co2_cap_kg_s"] = co2
        v["light_power_w"] = led_w
        if led_w > 0:
            v["light_efficacy_umol_j"] = led_ppf / led_w
        v["fan_flow_m3_s"] = fan_q
        v["fan_power_w"] = fan_w
        v["hvac_fan_power_w"] = hvac_fan
        v["circ_fan_power_w"] = circ_fan
        v["vent_area_m2"] = vent_a
        if vent_a > 0:
            v["vent_cd"] = vent_cd / vent_a
            v["vent_cw"] = vent_cw / vent_a
        if has_screen:
            v["screen_solar_transmissivity"] = scr_tau
            if env.glazing_area_m2 > 0:  # the screen shields the cover node and the opaque roof
                roof_ua = env.roof_area_m2 * env.roof_u_w_m2k
                v["screen_under_cover"] = 1.0
            else:
                roof_ua = env.roof_area_m2 * env.roof_u_w_m2k + env.glazing_area_m2 * env.glazing_u_w_m2k
            v["screen_ua_reduction"] = scr_save * (roof_ua / ua if ua > 0 else 0.0)
        else:
            v["screen_solar_transmissivity"] = 1.0
            v["screen_ua_reduction"] = 0.0
        if hvac_model == "curves":
            v["hvac_curves"] = 1.0
            for pre, m in mix.items():
                row = m.row()
                if row is None:
                    continue
                for t, val in zip(CURVE_TERMS, row):
                    v[f"{pre}_{t}"] = float(val)
                if len(m.ranges) > 1:
                    notes.append(f"zone {z.id}: units' {pre} curves have different clip ranges; "
                                 "the largest unit's range is used")
            if hp_w > 0:
                v["heat_min_out_c"] = hp_cut_w / hp_w
        v["irr_flow_m3_s"] = irr_q
        v["irr_pump_power_w"] = irr_w
        for k, val in v.items():
            cols[k].append(float(val))
    params = ZoneParams(nz, **{k: np.array(c) for k, c in cols.items()})
    index = {z.id: i for i, z in enumerate(zones)}
    edges = [(index[a.zone_a], index[a.zone_b], a.area_m2 * a.u_w_m2k) for a in facility.adjacency]
    if any(a.open_area_m2 > 0 for a in facility.adjacency):
        notes.append("adjacency open_area_m2 (air exchange through doors) is not modelled")
    adj = Adjacency.build(edges, n_zones=nz) if edges else Adjacency.empty()
    return FacilityParams([z.id for z in zones], params, adj, notes)
