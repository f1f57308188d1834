"""Zone parameters: one table of named, unit-carrying, sourced parameters, packed for the kernel.

:data:`PARAM_SPECS` is the single source of truth: every parameter's name (with its unit in the
name), unit, default, allowed range and source. :class:`ZoneParams` holds one numpy array per
parameter over zones (shape ``(n_zones,)``) or over variants and zones (``(n_variants, n_zones)``)
and packs them into the ``(n_variants, n_zones, n_params)`` matrix the kernel reads.

The defaults describe a generic 200 m2, 4 m high indoor grow room with LED lights, a heat pump,
a dehumidifier, a humidifier, CO2 enrichment and drip irrigation of rockwool slabs. They are
sensible starting values, not a calibration: real facilities come from :func:`params_from_facility`.

References
----------
.. [1] ASHRAE, *ASHRAE Handbook---Fundamentals (SI)*, Atlanta, 2017 (ch. 4 heat transfer, ch. 16
   ventilation and infiltration, ch. 26 U-values).
.. [2] C. Stanghellini, "Transpiration of greenhouse crops: an aid to climate management," PhD
   thesis, Agricultural University Wageningen, 1987.
.. [3] B. H. E. Vanthoor, C. Stanghellini, E. J. van Henten, and P. H. B. de Visser, "A
   methodology for model-based greenhouse design: Part 1, a greenhouse climate model for a broad
   range of designs and climates," *Biosyst. Eng.*, vol. 110, no. 4, pp. 363--377, 2011.
.. [4] B. Acock, D. A. Charles-Edwards, D. J. Fitter, D. W. Hand, L. J. Ludwig, J. Warren Wilson,
   and A. C. Withers, "The contribution of leaves from different levels within a tomato crop to
   canopy net photosynthesis," *J. Exp. Bot.*, vol. 29, pp. 815--827, 1978.
.. [5] T. Boulard and A. Baille, "Modelling of air exchange rate in a greenhouse equipped with
   continuous roof vents," *J. Agric. Eng. Res.*, vol. 61, pp. 37--48, 1995.
.. [6] AHAM DH-1-2008, *Dehumidifiers* (rating point 26.7 degC / 60 % RH).
.. [7] AHRI 210/240-2017, *Performance rating of unitary air-conditioning and air-source heat pump
   equipment* (cooling rated at 35 degC outdoor, heating at 8.3 degC outdoor).
.. [8] J. R. Ehleringer and O. Björkman, "Quantum yields for CO2 uptake in C3 and C4 plants,"
   *Plant Physiol.*, vol. 59, pp. 86--90, 1977.
.. [9] Grodan / rockwool slab datasheets: water content at container capacity 0.65-0.80 m3/m3,
   slab volume about 9-12 L per m of slab.
.. [10] DLC (DesignLights Consortium) horticultural lighting qualified products list, 2023:
   LED fixtures 2.3-3.1 umol/J photosynthetic photon efficacy.
.. [11] B. H. E. Vanthoor, "A model-based greenhouse design method," PhD thesis, Wageningen
   University, 2011, ch. 8 (the greenhouse climate model; Tables 8.1-8.4, eqs. 8.18-8.44).
.. [12] D. Katzin, S. van Mourik, F. Kempkes, and E. J. van Henten, "GreenLight - An open source
   model for greenhouses with supplemental lighting: Evaluation of heat requirements under LED and
   HPS lamps," *Biosyst. Eng.*, vol. 194, pp. 61--81, 2020.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.errors import SpecError

__all__ = [
    "ParamSpec",
    "PARAM_SPECS",
    "PARAM_NAMES",
    "PARAM_INDEX",
    "HVAC_CURVES",
    "CURVE_TERMS",
    "HEAT_KIND",
    "HUMIDIFIER_KIND",
    "ZoneParams",
    "Adjacency",
]

#: Codes of ``heat_kind``: how heating power is produced.
HEAT_KIND: dict[str, int] = {"heat_pump": 0, "boiler": 1, "resistance": 2}
#: Codes of ``hum_kind``: adiabatic (fog/ultrasonic: evaporation cools the air) or steam.
HUMIDIFIER_KIND: dict[str, int] = {"adiabatic": 0, "steam": 1}


@dataclass(frozen=True)
class ParamSpec:
    """One zone parameter: name (unit in the name), unit, default, range [lo, hi], source."""

    name: str
    unit: str
    default: float
    lo: float
    hi: float
    source: str
    doc: str


_INF = float("inf")

PARAM_SPECS: tuple[ParamSpec, ...] = (
    # --- geometry and envelope -------------------------------------------------------------
    ParamSpec("floor_area_m2", "m2", 200.0, 1e-3, 1e6, "facility spec", "zone floor area"),
    ParamSpec("volume_m3", "m3", 800.0, 1e-3, 1e7, "facility spec", "zone air volume"),
    ParamSpec("crop_area_m2", "m2", 150.0, 0.0, 1e7, "facility spec",
              "cultivated (canopy) ground area; may exceed floor area in vertical racks"),
    ParamSpec("ua_envelope_w_k", "W/K", 120.0, 0.0, 1e8, "ASHRAE 2017 ch. 26 [1]",
              "envelope conductance to outdoor air, sum of U*A (insulated walls/roof ~0.3 W/m2K)"),
    ParamSpec("ua_ground_w_k", "W/K", 40.0, 0.0, 1e8, "ASHRAE 2017 ch. 18 [1]",
              "conductance from the thermal-mass node to the deep ground"),
    ParamSpec("t_ground_c", "degC", 15.0, -30.0, 40.0, "ASHRAE 2017 ch. 18 [1]",
              "deep ground temperature (about the annual mean air temperature)"),
    ParamSpec("c_mass_j_k", "J/K", 2.0e7, 1.0, 1e13, "ASHRAE 2017 ch. 18 [1]",
              "heat capacity of the thermal-mass node (floor slab, benches, water, structure); "
              "100 mm concrete slab: 0.1 m * 2300 kg/m3 * 880 J/kgK = 2.0e5 J/m2K"),
    ParamSpec("ha_mass_w_k", "W/K", 1500.0, 0.0, 1e9, "ASHRAE 2017 ch. 4 [1]",
              "convective conductance air <-> mass node, h*A with h ~ 2.5-8 W/m2K"),
    ParamSpec("glazing_solar_frac", "-", 1.0, 0.0, 1.0, "facility spec",
              "multiplier on the transmitted-solar input (1 when the scene already applies "
              "the glazing transmissivity)"),
    ParamSpec("screen_solar_transmissivity", "-", 0.25, 0.0, 1.0, "screen datasheet (e.g. "
              "Svensson XLS 10: 0.75-0.85 diffuse transmission; blackout: ~0)",
              "solar transmission of a fully closed screen"),
    ParamSpec("screen_ua_reduction", "-", 0.4, 0.0, 1.0, "screen datasheet (energy saving "
              "40-75 %)", "fraction of envelope UA removed by a fully closed screen"),
    ParamSpec("ach_infiltration_per_h", "1/h", 0.2, 0.0, 100.0, "ASHRAE 2017 ch. 16 [1]",
              "infiltration air changes per hour (tight room 0.1-0.3, glass greenhouse 0.5-1.5)"),
    ParamSpec("ach_infiltration_wind_per_m_s", "1/(h m/s)", 0.0, 0.0, 10.0, "ASHRAE 2017 ch. 16 "
              "[1] (wind term of the LBL infiltration model, linearised)",
              "extra infiltration air changes per hour per m/s of wind"),
    ParamSpec("vent_area_m2", "m2", 0.0, 0.0, 1e6, "facility spec", "roof vent area fully open"),
    ParamSpec("vent_cd", "-", 0.65, 0.0, 1.0, "Boulard & Baille 1995 [5] (0.6-0.7)",
              "vent discharge coefficient C_d"),
    ParamSpec("vent_cw", "-", 0.09, 0.0, 0.5, "Boulard & Baille 1995 [5] (0.05-0.15)",
              "vent wind-effect coefficient C_w"),
    ParamSpec("vent_height_m", "m", 0.8, 0.0, 10.0, "facility spec (vertical extent of the "
              "opening)", "vent opening height H driving the stack effect"),
    ParamSpec("fan_flow_m3_s", "m3/s", 1.0, 0.0, 1e5, "fan datasheet",
              "rated flow of the exhaust/economiser fans"),
    ParamSpec("fan_power_w", "W", 500.0, 0.0, 1e8, "fan datasheet",
              "rated fan electric power; power scales with speed cubed (fan affinity laws)"),
    ParamSpec("hvac_fan_power_w", "W", 0.0, 0.0, 1e8, "HVAC datasheet (indoor fan)",
              "indoor fan power of the HVAC units, drawn in proportion to max(heat, cool) duty; "
              "all of it ends up as heat in the air"),
    ParamSpec("circ_fan_power_w", "W", 0.0, 0.0, 1e8, "fan datasheet (horizontal airflow fans)",
              "circulation fans, always on; their power heats the air"),
    ParamSpec("p_atm_pa", "Pa", 101325.0, 2.0e4, 1.1e5, "ASHRAE 2017 ch. 1 eq. 3 [1]",
              "barometric pressure at the site elevation"),
    ParamSpec("co2_outdoor_ppm", "umol/mol", 420.0, 0.0, 2000.0, "NOAA Mauna Loa annual mean "
              "2023-2024 (~420 ppm)", "outdoor CO2 mole fraction"),
    # --- HVAC ------------------------------------------------------------------------------
    ParamSpec("heat_cap_w", "W", 20000.0, 0.0, 1e9, "AHRI 210/240 [7] / datasheet",
              "heating capacity at the rating point"),
    ParamSpec("heat_kind", "code", 0.0, 0.0, 2.0, "facility spec",
              "0 heat pump (electric, COP), 1 boiler / hot-water pipes (fuel), 2 resistance"),
    ParamSpec("heat_eta", "-", 0.45, 0.01, 1.0, "second-law efficiency of air-source heat "
              "pumps 0.35-0.55 (ASHRAE HVAC Systems & Equipment 2020 ch. 9); boiler 0.85-0.95",
              "heat pump: fraction of the Carnot COP; boiler: thermal efficiency"),
    ParamSpec("heat_cap_slope_per_k", "1/K", 0.02, -0.2, 0.2, "AHRI 210/240 [7] capacity "
              "tables (47 F vs 17 F points)", "relative capacity change per K of outdoor "
              "temperature above the heating rating point (8.3 degC)"),
    ParamSpec("cool_cap_w", "W", 30000.0, 0.0, 1e9, "AHRI 210/240 [7] / datasheet",
              "total (sensible + latent) cooling capacity at the rating point"),
    ParamSpec("cool_eta", "-", 0.40, 0.01, 1.0, "second-law efficiency of unitary AC "
              "0.3-0.5 (ASHRAE HVAC Systems & Equipment 2020 ch. 49)",
              "fraction of the Carnot COP in cooling"),
    ParamSpec("cool_cap_slope_per_k", "1/K", -0.008, -0.2, 0.2, "AHRI 210/240 [7] capacity "
              "tables", "relative capacity change per K of outdoor temperature above 35 degC"),
    ParamSpec("cool_shr", "-", 0.75, 0.3, 1.0, "coil datasheet (typical 0.65-0.85)",
              "sensible heat ratio of the wet coil"),
    ParamSpec("t_adp_c", "degC", 10.0, -5.0, 25.0, "ASHRAE 2017 Fundamentals ch. 1 / HVAC "
              "S&E ch. 23", "coil apparatus dew point; the coil is wet when the air dew point "
              "is above it"),
    ParamSpec("cop_max", "-", 7.0, 1.0, 20.0, "datasheet upper bound", "cap on any COP"),
    # --- dehumidifier, humidifier, CO2 -----------------------------------------------------
    ParamSpec("dh_cap_kg_s", "kg/s", 500.0 / 86400.0, 0.0, 1e3, "AHAM DH-1 [6] (e.g. 500 L/day "
              "unit)", "water removal at the rating point 26.7 degC / 60 % RH"),
    ParamSpec("dh_power_w", "W", 6000.0, 0.0, 1e8, "dehumidifier datasheet (~2.0 L/kWh)",
              "electric power at full output"),
    ParamSpec("dh_t_coil_c", "degC", 5.0, -5.0, 25.0, "dehumidifier datasheet",
              "evaporator coil dew point; removal scales with the vapour pressure above it"),
    ParamSpec("hum_cap_kg_s", "kg/s", 10.0 / 3600.0, 0.0, 1e3, "humidifier datasheet",
              "water added at full output"),
    ParamSpec("hum_kind", "code", 0.0, 0.0, 1.0, "facility spec", "0 adiabatic, 1 steam"),
    ParamSpec("hum_power_w", "W", 300.0, 0.0, 1e8, "humidifier datasheet (steam: ~0.75 kWh/kg)",
              "electric power at full output"),
    ParamSpec("co2_cap_kg_s", "kg/s", 2.0 / 3600.0, 0.0, 1e3, "CO2 injector datasheet",
              "CO2 mass flow at full output"),
    # --- lights ------------------------------------------------------------------------------
    ParamSpec("light_power_w", "W", 9000.0, 0.0, 1e9, "fixture datasheet",
              "electric power of all fixtures at full output"),
    ParamSpec("light_efficacy_umol_j", "umol/J", 2.7, 0.0, 5.0, "DLC QPL 2023 [10]",
              "photosynthetic photon efficacy"),
    ParamSpec("light_umol_per_j_radiant", "umol/J", 4.8, 4.0, 6.0, "Planck relation for "
              "450-660 nm photons (4.6-5.5 umol/J); McCree 1972",
              "photon content of the fixture's radiant PAR output"),
    ParamSpec("light_utilisation", "-", 0.9, 0.0, 1.0, "photometric layout (fixture photons "
              "landing on the canopy area)", "fraction of emitted photons reaching the canopy"),
    # --- crop ----------------------------------------------------------------------------------
    ParamSpec("lai", "m2/m2", 3.0, 0.0, 15.0, "crop spec", "leaf area index"),
    ParamSpec("k_ext", "-", 0.7, 0.1, 1.5, "Acock et al. 1978 [4] (tomato 0.64-0.7)",
              "canopy light extinction coefficient"),
    ParamSpec("canopy_reflectance", "-", 0.07, 0.0, 0.5, "Stanghellini 1987 [2]",
              "canopy reflectance for PAR/solar"),
    ParamSpec("r_b_s_m", "s/m", 275.0, 1.0, 5000.0, "Stanghellini 1987 [2]; Vanthoor 2011 [3]",
              "leaf boundary-layer resistance to heat (per leaf side)"),
    ParamSpec("r_s_min_s_m", "s/m", 82.0, 1.0, 5000.0, "Stanghellini 1987 [2]; Vanthoor 2011 [3]",
              "minimum stomatal resistance"),
    ParamSpec("alpha_quantum", "mol/mol", 0.05, 0.0, 0.125, "Ehleringer & Björkman 1977 [8]",
              "leaf quantum efficiency on incident photons"),
    ParamSpec("g_co2_m_s", "m/s", 8.0e-4, 0.0, 0.1, "Acock et al. 1978 [4] (leaf conductance "
              "to CO2 ~ 1e-3 m/s)", "leaf CO2 conductance setting light-saturated "
              "photosynthesis P_m = g * n * (C - Gamma)"),
    ParamSpec("p_max_leaf_umol_m2_s", "umol/(m2 s)", 35.0, 0.0, 100.0, "C3 leaves 20-40 "
              "umol/m2s (Acock 1978 [4])", "cap on leaf light-saturated photosynthesis"),
    ParamSpec("gamma_co2_ppm", "umol/mol", 50.0, 0.0, 200.0, "C3 compensation point at "
              "20-25 degC (Acock 1978 [4])", "CO2 compensation point"),
    ParamSpec("r_dark_umol_m2_s", "umol/(m2 s)", 1.0, 0.0, 20.0, "Acock 1978 [4]",
              "canopy dark respiration per m2 ground at 20 degC"),
    ParamSpec("q10_resp", "-", 2.0, 1.0, 4.0, "textbook Q10 of respiration",
              "respiration increase per 10 K"),
    # --- substrate and irrigation ----------------------------------------------------------
    ParamSpec("sub_volume_m3", "m3", 2.0, 0.0, 1e6, "rockwool datasheet [9] (~0.013 m3/m2)",
              "substrate volume in the zone"),
    ParamSpec("theta_fc", "m3/m3", 0.75, 0.01, 1.0, "rockwool datasheet [9]",
              "water content at container capacity (excess drains)"),
    ParamSpec("theta_wp", "m3/m3", 0.10, 0.0, 1.0, "rockwool datasheet [9]",
              "water content below which transpiration stops"),
    ParamSpec("theta_crit", "m3/m3", 0.40, 0.0, 1.0, "rockwool datasheet [9]",
              "water content below which stomata start to close"),
    ParamSpec("irr_flow_m3_s", "m3/s", 2.0e-4, 0.0, 1e3, "drip system spec (2 L/h per dripper)",
              "irrigation flow with the valve fully open"),
    ParamSpec("irr_ec_ds_m", "dS/m", 2.5, 0.0, 20.0, "crop recipe", "EC of the irrigation water"),
    ParamSpec("irr_pump_power_w", "W", 750.0, 0.0, 1e8, "pump datasheet",
              "pump electric power with the valve fully open"),
    ParamSpec("condensate_recovered", "0/1", 0.0, 0.0, 1.0, "facility spec",
              "1 when coil and dehumidifier condensate is reused for irrigation"),
    # --- operating envelopes (see docs/physics.md, "Operating envelopes") -------------------
    ParamSpec("heat_supply_max_c", "degC", 55.0, 25.0, 95.0, "heat pumps: condensing limit "
              "~60-65 degC gives supply air <= ~55 degC (ASHRAE HVAC Systems & Equipment 2020 "
              "ch. 9); hot-water coils and pipe rails: the supply water temperature (spec "
              "max_water_c, typically 80-82 degC); furnaces / resistance heaters: high-limit "
              "switch ~80 degC", "highest temperature at which the heating can deliver heat "
              "(supply air or heating water); output falls to 0 as the air approaches it"),
    ParamSpec("heat_supply_rise_k", "K", 15.4, 1.0, 200.0, "AHRI 210/240 [7] nominal airflow "
              "0.054 m3/s per kW (400 cfm/ton): 1 / (rho c_p * 0.054e-3) = 15.4 K; facility: "
              "rated heating / (rho c_p supply_airflow); pipe rails: max_water_c - 20 degC "
              "(EN 442 rating room temperature)", "temperature difference supply - room air "
              "at rated output; the heat-delivery conductance is heat_cap_w / this"),
    ParamSpec("cool_coil_span_k", "K", 15.4, 1.0, 100.0, "AHRI 210/240 [7] nominal airflow "
              "0.054 m3/s per kW (400 cfm/ton); facility: rated cooling / (rho c_p "
              "supply_airflow)", "rated total cooling / heat-capacity flow of the coil air; "
              "coil sensible cooling <= cool_cap_w / this * (T_air - T_ADP) (second law: the "
              "supply air is not colder than the apparatus dew point)"),
    ParamSpec("light_t_max_c", "degC", 40.0, 20.0, 80.0, "horticultural LED fixture datasheets "
              "(rated ambient 35-40 degC, e.g. Fluence SPYDR, Gavita Pro 1700e); drivers with "
              "thermal foldback (e.g. Mean Well HLG series)", "air temperature above which "
              "LED output and power are derated linearly, to 0 at +10 K"),
    ParamSpec("dh_t_max_c", "degC", 40.0, 20.0, 60.0, "refrigerant dehumidifier datasheets "
              "(maximum operating room temperature 35-40 degC)", "air temperature above which "
              "the dehumidifier is derated linearly (high-pressure cut-out cycling), to 0 at "
              "+5 K"),
)

#: The four HVAC performance curves of the spec (``twin.spec.equipment.Biquadratic``, EnergyPlus
#: ``Curve:Biquadratic``): prefix -> (x variable, description). y is the outdoor dry-bulb.
HVAC_CURVES: dict[str, tuple[str, str]] = {
    "cc": ("indoor wet-bulb", "cooling capacity modifier"),
    "ce": ("indoor wet-bulb", "cooling EIR (1/COP) modifier"),
    "hc": ("indoor dry-bulb", "heating capacity modifier"),
    "he": ("indoor dry-bulb", "heating EIR (1/COP) modifier"),
}
#: Coefficient suffixes of a curve, in the kernel's order: f = a + b x + c x^2 + d y + e y^2 + f x y,
#: inputs clipped to [x_min, x_max] x [y_min, y_max].
CURVE_TERMS: tuple[str, ...] = ("a", "b", "c", "d", "e", "f", "x_min_c", "x_max_c", "y_min_c",
                                "y_max_c")


def _curve_specs() -> tuple[ParamSpec, ...]:
    src = ("facility spec (EnergyPlus Curve:Biquadratic coefficients of the unit's datasheet "
           "performance map, twin.spec.equipment.Biquadratic)")
    units = ("-", "1/degC", "1/degC2", "1/degC", "1/degC2", "1/degC2", "degC", "degC", "degC",
             "degC")
    defaults = (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -50.0, 60.0, -40.0, 55.0)
    bounds = ((-100.0, 100.0),) + ((-10.0, 10.0),) * 5 + ((-60.0, 60.0), (-60.0, 80.0),
                                                           (-60.0, 60.0), (-60.0, 80.0))
    out = []
    for pre, (xname, what) in HVAC_CURVES.items():
        for term, unit, d, (lo, hi) in zip(CURVE_TERMS, units, defaults, bounds):
            out.append(ParamSpec(f"{pre}_{term}", unit, d, lo, hi, src,
                                 f"{what}: term {term} (x = {xname}, y = outdoor dry-bulb)"))
    return tuple(out)


PARAM_SPECS = PARAM_SPECS + (
    ParamSpec("hvac_curves", "code", 0.0, 0.0, 1.0, "facility spec",
              "0: capacity derated linearly with outdoor T and COP a Carnot fraction; 1: the "
              "spec's biquadratic capacity and EIR curves (cc_*, ce_*, hc_*, he_*)"),
    ParamSpec("cool_cop_rated", "W/W", 3.5, 1.0, 10.0, "AHRI 210/240 [7] / datasheet",
              "cooling COP at rating conditions (curve mode: COP = rated / EIR modifier)"),
    ParamSpec("heat_cop_rated", "W/W", 3.0, 0.5, 8.0, "AHRI 210/240 [7] / datasheet",
              "heating COP (boiler / hot water: efficiency, resistance: 1) at rating conditions "
              "(curve mode)"),
    ParamSpec("heat_min_out_c", "degC", -60.0, -60.0, 20.0, "datasheet (spec "
              "min_outdoor_heating_c)", "outdoor cut-out of heat-pump heating in curve mode"),
) + _curve_specs() + (
    # --- greenhouse cover node (0 glazed area: no cover node; opaque rooms) ---------------
    ParamSpec("cover_area_m2", "m2", 0.0, 0.0, 1e7, "facility spec (envelope glazing_area_m2)",
              "glazed cover area modelled as its own thermal node (convection inside and "
              "outside, long-wave exchange with sky, canopy and floor, condensation); its "
              "U-value is then not part of ua_envelope_w_k. 0: no cover node"),
    ParamSpec("cover_heat_cap_j_m2k", "J/(m2 K)", 8736.0, 1.0, 1e6, "Vanthoor 2011 [11] Table "
              "8.2: 4 mm float glass, h 4e-3 m * rho 2.6e3 kg/m3 * c_p 840 J/(kg K)",
              "heat capacity of the cover per m2 of glass"),
    ParamSpec("cover_emissivity_fir", "-", 0.85, 0.0, 1.0, "Vanthoor 2011 [11] Table 8.2 and "
              "p. 209: glass FIR transmission 0, reflection 0.15, emissivity 1 - 0 - 0.15",
              "far-infrared emissivity of the cover"),
    ParamSpec("screen_under_cover", "0/1", 0.0, 0.0, 1.0, "facility spec (a thermal/shade "
              "screen in a zone with a cover node)", "1: a closed screen separates the air from "
              "the cover (the cover's inside convection and condensation then pass through the "
              "screen, its FIR is screened); 0: the screen action does not affect the cover"),
    ParamSpec("screen_air_exchange", "m3/(m2 s K^0.66)", 5.0e-4, 0.0, 0.1, "Katzin et al. 2020 [12] "
              "Table 1 (kThScr; Vanthoor 2011 [11] eq. 8.41 after De Zwart 1996 eq. 5.68)",
              "air exchange through a closed screen per m2 floor, f = k |T_below - T_above|^0.66"),
    ParamSpec("cover_h_in_scale", "-", 1.0, 0.3, 3.0, "calibration multiplier; 1 = Vanthoor "
              "2011 [11] Table 8.4 (cHecIn = 1.86, after Stanghellini 1987 and Bot 1983)",
              "multiplier on the air -> cover convection h = 1.86 |T_air - T_cover|^0.33 (and the "
              "top compartment -> cover convection above a closed screen; the cover's condensation "
              "follows by the Lewis analogy): the bottleneck of the glazing's heat loss (inside "
              "~3 W/(m2 K) in series with outside convection + FIR to the sky ~10-15), so the "
              "glazed zone's calibratable heat-loss parameter"),
    ParamSpec("cover_h_out_scale", "-", 1.0, 0.3, 3.0, "calibration multiplier; 1 = Vanthoor "
              "2011 [11] eq. 8.40 with Table 8.2 (cHecOut1 = 2.8, cHecOut2 = 1.2)",
              "multiplier on the cover -> outside air convection h = 2.8 + 1.2 u_wind; stands for "
              "what the correlation leaves out (site exposure, leaks through the glazing bars, "
              "frames); on a clear night it is a heat gain of the sky-cooled cover, so air "
              "temperature records resolve it poorly (not fitted by default)"),
)

PARAM_NAMES: tuple[str, ...] = tuple(s.name for s in PARAM_SPECS)
PARAM_INDEX: dict[str, int] = {n: i for i, n in enumerate(PARAM_NAMES)}
_SPEC_BY_NAME: dict[str, ParamSpec] = {s.name: s for s in PARAM_SPECS}
_INTEGER_CODES = {"heat_kind", "hum_kind", "condensate_recovered", "hvac_curves",
                  "screen_under_cover"}


def _did_you_mean(name: str) -> str:
    import difflib

    close = difflib.get_close_matches(name, PARAM_NAMES, n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


class ZoneParams:
    """Per-zone parameters as arrays over zones (or variants x zones).

    Every parameter of :data:`PARAM_SPECS` is an attribute holding a float64 array of shape
    ``(n_zones,)`` or ``(n_variants, n_zones)``.

    Parameters
    ----------
    n_zones : int
        Number of zones.
    **values : array_like
        Overrides of the defaults, by parameter name; scalars broadcast over zones.

    Raises
    ------
    SpecError
        Unknown name (with a suggestion), wrong shape, value outside its range, or an
        inconsistent substrate (``theta_wp <= theta_crit <= theta_fc`` is required).
    """

    __slots__ = ("n_zones", "_values")

    def __init__(self, n_zones: int, **values: ArrayLike) -> None:
        if int(n_zones) < 1:
            raise SpecError(f"n_zones: expected >= 1, found {n_zones}")
        self.n_zones = int(n_zones)
        self._values: dict[str, NDArray[np.float64]] = {}
        for spec in PARAM_SPECS:
            self._values[spec.name] = np.full(self.n_zones, spec.default, dtype=np.float64)
        for name, val in values.items():
            self.set(name, val)
        self.validate()

    def set(self, name: str, value: ArrayLike) -> None:
        """Set one parameter (scalar, ``(n_zones,)`` or ``(n_variants, n_zones)``)."""
        if name not in _SPEC_BY_NAME:
            raise SpecError(f"unknown zone parameter {name!r}{_did_you_mean(name)}")
        arr = np.asarray(value, dtype=np.float64)
        if arr.ndim == 0:
            arr = np.full(self.n_zones, float(arr))
        if arr.shape[-1] != self.n_zones or arr.ndim > 2:
            raise SpecError(
                f"{name}: expected shape ({self.n_zones},) or (n_variants, {self.n_zones}), "
                f"found {arr.shape}"
            )
        self._values[name] = arr.copy()

    def __getattr__(self, name: str) -> NDArray[np.float64]:
        try:
            return self._values[name]
        except KeyError:
            raise AttributeError(f"ZoneParams has no parameter {name!r}{_did_you_mean(name)}") from None

    def as_dict(self) -> dict[str, NDArray[np.float64]]:
        """Copy of all parameter arrays by name."""
        return {k: v.copy() for k, v in self._values.items()}

    @property
    def n_variants(self) -> int:
        """Number of variants (1 unless some parameter is 2-D)."""
        n = 1
        for name, v in self._values.items():
            if v.ndim == 2:
                if n not in (1, v.shape[0]):
                    raise SpecError(
                        f"{name}: expected {n} variants like the other 2-D parameters, "
                        f"found {v.shape[0]}"
                    )
                n = v.shape[0]
        return n

    def validate(self) -> None:
        """Check every value against its range and the substrate ordering."""
        for spec in PARAM_SPECS:
            v = self._values[spec.name]
            bad = ~np.isfinite(v) | (v < spec.lo) | (v > spec.hi)
            if np.any(bad):
                idx = np.unravel_index(int(np.argmax(bad)), v.shape)
                raise SpecError(
                    f"{spec.name}: expected a value in [{spec.lo:g}, {spec.hi:g}] {spec.unit}, "
                    f"found {v[idx]:g} at index {tuple(int(i) for i in idx)}"
                )
            if spec.name in _INTEGER_CODES and np.any(v != np.round(v)):
                raise SpecError(f"{spec.name}: expected an integer code, found {v}")
        for pre in HVAC_CURVES:
            for ax in ("x", "y"):
                lo, hi = self._values[f"{pre}_{ax}_min_c"], self._values[f"{pre}_{ax}_max_c"]
                if np.any(lo >= hi):
                    raise SpecError(
                        f"{pre}_{ax}_min_c/{pre}_{ax}_max_c: expected min < max, found "
                        f"{lo} and {hi}"
                    )
        wp, crit, fc = self.theta_wp, self.theta_crit, self.theta_fc
        if np.any(wp > crit) or np.any(crit > fc):
            raise SpecError(
                "substrate: expected theta_wp <= theta_crit <= theta_fc, found "
                f"theta_wp={wp}, theta_crit={crit}, theta_fc={fc}"
            )
        self.n_variants  # noqa: B018 - raises on inconsistent variant counts

    def pack(self, n_variants: int | None = None) -> NDArray[np.float64]:
        """Return the kernel matrix of shape ``(n_variants, n_zones, n_params)`` [mixed units]."""
        nv = self.n_variants if n_variants is None else int(n_variants)
        out = np.empty((nv, self.n_zones, len(PARAM_SPECS)), dtype=np.float64)
        for i, spec in enumerate(PARAM_SPECS):
            v = self._values[spec.name]
            if v.ndim == 2 and v.shape[0] != nv:
                raise SpecError(f"{spec.name}: expected {nv} variants, found {v.shape[0]}")
            out[:, :, i] = v
        return out

    @classmethod
    def stack(cls, variants: list["ZoneParams"]) -> "ZoneParams":
        """Stack 1-variant parameter sets of the same facility into one batch."""
        if not variants:
            raise SpecError("stack: expected at least one ZoneParams, found none")
        nz = variants[0].n_zones
        for v in variants:
            if v.n_zones != nz or v.n_variants != 1:
                raise SpecError(
                    f"stack: expected 1-variant sets of {nz} zones, found {v.n_variants} "
                    f"variants of {v.n_zones} zones"
                )
        vals = {
            name: np.stack([np.broadcast_to(v._values[name], (nz,)) for v in variants])
            for name in PARAM_NAMES
        }
        return cls(nz, **vals)

    def __repr__(self) -> str:
        return f"ZoneParams(n_zones={self.n_zones}, n_variants={self.n_variants})"


@dataclass(frozen=True)
class Adjacency:
    """Heat exchange through partitions between zones.

    Attributes
    ----------
    zone_a, zone_b : ndarray of int
        Zone indices of each partition (``zone_a != zone_b``).
    ua_w_k : ndarray
        Partition conductance U*A [W/K], shape ``(n_edges,)`` or ``(n_variants, n_edges)``;
        source: ASHRAE 2017 ch. 26 U-values times the partition area.
    """

    zone_a: NDArray[np.int64]
    zone_b: NDArray[np.int64]
    ua_w_k: NDArray[np.float64]

    @classmethod
    def build(cls, edges: list[tuple[int, int, float]], *, n_zones: int) -> "Adjacency":
        """Build from ``[(a, b, ua_w_k), ...]`` and check the indices against ``n_zones``."""
        a = np.array([int(e[0]) for e in edges], dtype=np.int64)
        b = np.array([int(e[1]) for e in edges], dtype=np.int64)
        ua = np.array([float(e[2]) for e in edges], dtype=np.float64)
        adj = cls(a, b, ua)
        adj.check(n_zones)
        return adj

    @classmethod
    def empty(cls) -> "Adjacency":
        """No partitions."""
        return cls(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float64))

    def check(self, n_zones: int) -> None:
        """Raise :class:`SpecError` on bad indices, self-loops or negative UA."""
        for name, arr in (("zone_a", self.zone_a), ("zone_b", self.zone_b)):
            if arr.size and (arr.min() < 0 or arr.max() >= n_zones):
                raise SpecError(f"adjacency {name}: expected indices in [0, {n_zones - 1}], found {arr}")
        if np.any(self.zone_a == self.zone_b):
            raise SpecError("adjacency: expected distinct zones per partition, found a self-loop")
        if self.ua_w_k.shape[-1] != self.zone_a.size:
            raise SpecError(
                f"adjacency ua_w_k: expected last dimension {self.zone_a.size}, found {self.ua_w_k.shape}"
            )
        if np.any(~np.isfinite(self.ua_w_k)) or np.any(self.ua_w_k < 0):
            raise SpecError(f"adjacency ua_w_k: expected finite values >= 0 W/K, found {self.ua_w_k}")

    def packed_ua(self, n_variants: int) -> NDArray[np.float64]:
        """UA per variant and edge, shape ``(n_variants, n_edges)`` [W/K]."""
        return np.ascontiguousarray(
            np.broadcast_to(self.ua_w_k, (n_variants, self.zone_a.size)), dtype=np.float64
        )


