r"""The numba kernel: lumped per-zone balances stepped at a fixed time step.

Per zone the state is air temperature :math:`T_a`, thermal-mass temperature :math:`T_m`, humidity
ratio :math:`W`, CO2 mole fraction :math:`x`, substrate water volume and salt content; canopy
temperature is quasi-steady (no heat storage in leaves). Each step:

1. Equipment, radiation, transpiration (Penman--Monteith with Stanghellini resistances) and
   photosynthesis (Acock et al. 1978) are evaluated from the state at the start of the step and
   held constant over the step (explicit sources).
2. The two-node sensible-heat balance (air + mass, with envelope, ventilation, infiltration,
   air--mass and mass--ground conductances) is advanced with the trapezoidal (Crank--Nicolson)
   rule: A-stable and second order; partitions between zones use start-of-step temperatures.
   Zones with a glazed cover (``cover_area_m2 > 0``, greenhouses) have a third node, the cover
   (Vanthoor 2011, ch. 8): convection to the air inside and to the wind outside, far-infrared
   exchange with the sky, the canopy and the floor (mass node), and condensation of the air's
   vapour when the cover is below its dew point (latent heat into the cover). Convective and
   radiative conductances are evaluated at the start of the step and the three temperatures
   advanced together with the same trapezoidal rule; opaque zones keep the two-node path.
3. Vapour and CO2 balances, linear in the state with exchange rate :math:`k` [1/s], are advanced
   exactly with the exponential integrator :math:`x_1 = x_0 + r\,\Delta t\,\varphi_1(k\Delta t)`.
4. Every flow is accumulated with the very values used in the update, so storage change equals the
   sum of flows to round-off (the budget tests check this against the state).

See ``docs/physics.md`` for every equation and its source. Indices of parameters, actions, state,
flows and outputs come from :mod:`twin.physics.params` and :mod:`twin.physics.layout`.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from twin.physics.constants import (
    CP_DRY_AIR_J_KG_K,
    EPSILON_MW_RATIO,
    LATENT_HEAT_J_KG,
    M_CO2_KG_MOL,
    MAGNUS_A_PA,
    MAGNUS_B,
    MAGNUS_C_C,
    PAR_FRACTION_SOLAR,
    PAR_UMOL_PER_J_SOLAR,
    R_DRY_AIR_J_KG_K,
    R_UNIVERSAL_J_MOL_K,
    RHO_WATER_KG_M3,
    T_REF_AIR_K,
    T_ZERO_CELSIUS_K,
)
from twin.physics.layout import (
    A_CO2,
    A_COOL,
    A_DEHUM,
    A_FAN,
    A_HEAT,
    A_HUM,
    A_IRR,
    A_LIGHT,
    A_SCREEN,
    A_VENT,
    ACTION_NAMES,
    FLOW_NAMES,
    OUTPUT_NAMES,
    STATE_NAMES,
)
from twin.physics.params import CURVE_TERMS, PARAM_INDEX, PARAM_NAMES

__all__ = [
    "es_pa",
    "humidity_ratio",
    "vapour_pressure_from_w_pa",
    "penman_monteith_w_m2",
    "stanghellini_rs_s_m",
    "acock_canopy_gross_umol_m2_s",
    "phi1",
    "phi2",
    "biquadratic",
    "wet_bulb_c",
    "fir_w",
    "fir_conductance_w_k",
    "lewis_vapour_conductance_kg_s",
    "cover_condensation_kg_s",
    "run_kernel",
]

# Approach temperatures of refrigerant cycles [K] (condenser above sink, evaporator below source);
# typical values, ASHRAE HVAC Systems and Equipment 2020 ch. 9 (heat pumps).
_COND_APPROACH_K = 10.0
_EVAP_APPROACH_K = 5.0
_MIN_LIFT_K = 5.0
# Rating points: heating 8.33 degC, cooling 35 degC outdoor (AHRI 210/240); dehumidifier 26.7 degC,
# 60 % RH (AHAM DH-1).
_HEAT_RATING_T_C = 8.33
_COOL_RATING_T_C = 35.0
_DH_RATING_T_C = 26.7
_DH_RATING_RH = 0.60
# Standard acceleration of gravity [m/s2]; CGPM 1901.
_G_M_S2 = 9.80665
# Operating-envelope bands [K]: LED drivers' thermal foldback takes output from 100 % at
# light_t_max_c to 0 over this span (linear foldback of constant-current drivers, e.g. Mean Well
# HLG derating curves); a dehumidifier's high-pressure cut-out cycles the compressor, whose mean
# duty falls from 1 at dh_t_max_c to 0 over this span.
_LED_FOLDBACK_K = 10.0
_DH_CUTOUT_BAND_K = 5.0
# Stanghellini (1987) radiation response of stomatal resistance [W/m2]; Vanthoor et al. 2011.
_RS_C1_W_M2 = 4.30
_RS_C2_W_M2 = 0.54
# --- greenhouse cover node (zones with cover_area_m2 > 0); Vanthoor, "A model-based greenhouse
# design method", PhD thesis, Wageningen 2011, ch. 8 (the model GreenLight implements):
# inside convection air -> cover h = 1.86 |T_a - T_c|^0.33 [W/(m2 cover K)] (cHecIn, Table 8.4,
# after Stanghellini 1987 and Bot 1983); outside h = 2.8 + 1.2 u_wind [W/(m2 cover K)] (cHecOut1,
# cHecOut2, eq. 8.40 and Table 8.2); each times its calibration multiplier cover_h_in_scale /
# cover_h_out_scale (1: the correlation as published; x * 1.0 is exact, so the defaults leave
# every result bit-identical). The inside one also scales the top compartment -> cover
# convection above a closed screen and, through the Lewis analogy, the condensation.
_C_HEC_IN = 1.86
_C_HEC_IN_EXP = 0.33
_C_HEC_OUT1 = 2.8
_C_HEC_OUT2 = 1.2
# Stefan-Boltzmann constant [W/(m2 K4)]; CODATA 2018.
_SIGMA_W_M2_K4 = 5.670374419e-8
# FIR extinction coefficient of the canopy (kFir, Table 8.1), FIR emissivities of canopy and floor
# (epsCan, epsFlr = 1, Tables 8.1-8.2) and FIR transmission of a closed thermal screen
# (tauThScrFir = 0.15, Table 8.2; a screen at position u passes 1 - u (1 - 0.15), eq. 8.39).
_K_FIR = 0.94
_EPS_CAN = 1.0
_EPS_FLR = 1.0
_TAU_SCR_FIR = 0.15
# Chilton-Colburn (Lewis) analogy between heat and vapour transfer: h / (h_m rho c_p) = Le^(2/3)
# (Incropera & DeWitt, Fundamentals of Heat and Mass Transfer, 6th ed., eq. 6.92); Le = alpha / D
# for water vapour in air at 300 K = 2.25e-5 / 2.6e-5 = 0.865 (Incropera Tables A.4 and A.8).
_LEWIS_23 = 0.865 ** (2.0 / 3.0)
# A closed screen under the cover (Vanthoor 2011 sec. 8.6, Table 8.4): air passes it at
# f = k_ThScr |dT|^0.66 [m3/(m2 s)] (eq. 8.41) and its two faces convect at 1.7 |dT|^0.33
# [W/(m2 K)] each (hAirThScr, hThScrTop); the top compartment above it is taken midway between the
# air and the cover.
_C_HEC_SCR = 1.7
_SCR_F_EXP = 0.66

# --- parameter indices (see twin.physics.params.PARAM_SPECS) --------------------------------
_I = PARAM_INDEX
P_FLOOR = _I["floor_area_m2"]
P_VOL = _I["volume_m3"]
P_CROP = _I["crop_area_m2"]
P_UA = _I["ua_envelope_w_k"]
P_UAG = _I["ua_ground_w_k"]
P_TG = _I["t_ground_c"]
P_CM = _I["c_mass_j_k"]
P_HAM = _I["ha_mass_w_k"]
P_GLZ = _I["glazing_solar_frac"]
P_SCR_TAU = _I["screen_solar_transmissivity"]
P_SCR_UA = _I["screen_ua_reduction"]
P_ACH_INF = _I["ach_infiltration_per_h"]
P_ACH_WIND = _I["ach_infiltration_wind_per_m_s"]
P_VENT_A = _I["vent_area_m2"]
P_VENT_CD = _I["vent_cd"]
P_VENT_CW = _I["vent_cw"]
P_VENT_H = _I["vent_height_m"]
P_FAN_Q = _I["fan_flow_m3_s"]
P_FAN_W = _I["fan_power_w"]
P_PATM = _I["p_atm_pa"]
P_HVACFAN = _I["hvac_fan_power_w"]
P_CIRCFAN = _I["circ_fan_power_w"]
P_CO2_OUT = _I["co2_outdoor_ppm"]
P_HCAP = _I["heat_cap_w"]
P_HKIND = _I["heat_kind"]
P_HETA = _I["heat_eta"]
P_HSLOPE = _I["heat_cap_slope_per_k"]
P_CCAP = _I["cool_cap_w"]
P_CETA = _I["cool_eta"]
P_CSLOPE = _I["cool_cap_slope_per_k"]
P_SHR = _I["cool_shr"]
P_TADP = _I["t_adp_c"]
P_COPMAX = _I["cop_max"]
P_DHCAP = _I["dh_cap_kg_s"]
P_DHW = _I["dh_power_w"]
P_DHT = _I["dh_t_coil_c"]
P_HUMCAP = _I["hum_cap_kg_s"]
P_HUMKIND = _I["hum_kind"]
P_HUMW = _I["hum_power_w"]
P_CO2CAP = _I["co2_cap_kg_s"]
P_LW = _I["light_power_w"]
P_LEFF = _I["light_efficacy_umol_j"]
P_LRAD = _I["light_umol_per_j_radiant"]
P_LUTIL = _I["light_utilisation"]
P_LAI = _I["lai"]
P_KEXT = _I["k_ext"]
P_RHOC = _I["canopy_reflectance"]
P_RB = _I["r_b_s_m"]
P_RSMIN = _I["r_s_min_s_m"]
P_ALPHA = _I["alpha_quantum"]
P_GCO2 = _I["g_co2_m_s"]
P_PMAX = _I["p_max_leaf_umol_m2_s"]
P_GAMMA = _I["gamma_co2_ppm"]
P_RDARK = _I["r_dark_umol_m2_s"]
P_Q10 = _I["q10_resp"]
P_VSUB = _I["sub_volume_m3"]
P_THFC = _I["theta_fc"]
P_THWP = _I["theta_wp"]
P_THCRIT = _I["theta_crit"]
P_IRRQ = _I["irr_flow_m3_s"]
P_IRREC = _I["irr_ec_ds_m"]
P_IRRW = _I["irr_pump_power_w"]
P_HSUP = _I["heat_supply_max_c"]
P_HRISE = _I["heat_supply_rise_k"]
P_CSPAN = _I["cool_coil_span_k"]
P_LTMAX = _I["light_t_max_c"]
P_DHTMAX = _I["dh_t_max_c"]
P_CURVES = _I["hvac_curves"]
P_CCOPR = _I["cool_cop_rated"]
P_HCOPR = _I["heat_cop_rated"]
P_HMINOUT = _I["heat_min_out_c"]
P_COVA = _I["cover_area_m2"]
P_COVC = _I["cover_heat_cap_j_m2k"]
P_COVE = _I["cover_emissivity_fir"]
P_SCRCOV = _I["screen_under_cover"]
P_SCRK = _I["screen_air_exchange"]
P_COVHS = _I["cover_h_out_scale"]
P_COVHI = _I["cover_h_in_scale"]
# each curve: 10 consecutive parameters a, b, c, d, e, f, x_min, x_max, y_min, y_max
P_CC0 = _I["cc_a"]
P_CE0 = _I["ce_a"]
P_HC0 = _I["hc_a"]
P_HE0 = _I["he_a"]
assert [PARAM_NAMES[P_CC0 + k] for k in range(10)] == ["cc_" + t for t in CURVE_TERMS]
assert P_CE0 == P_CC0 + 10 and P_HC0 == P_CE0 + 10 and P_HE0 == P_HC0 + 10
# Smallest EIR modifier accepted (keeps COP = rated / EIR finite if a curve is evaluated far
# outside its fitted range) [-].
_EIR_MIN = 1e-3
# The kernel tracks each zone's wet-bulb: converged at the start of a call, then one Newton
# iteration per step from the previous value. Newton's error after one iteration is
# |r''/(2 r')| e0^2 with |r''/(2 r')| < 0.05 /K, so for a wet-bulb change e0 <= 0.1 K per step the
# error is <= 5e-4 K (1e-5 K at the typical <= 0.02 K per 10 s step).
# Specific heats in the psychrometric (wet-bulb) equation [kJ/(kg K)] and latent heat at 0 degC
# [kJ/kg]; ASHRAE 2017 Fundamentals ch. 1 eq. 33.
_PSY_HG0 = 2501.0
_PSY_CW = 4.186
_PSY_CV = 1.86
_PSY_CA = 1.006
_PSY_DH = 2.326

# --- state, flow and output indices (see twin.physics.layout; action indices are there) ----
assert len(ACTION_NAMES) == 10
S_TA, S_TM, S_W, S_X, S_WAT, S_SALT, S_TL, S_TC = range(8)
assert len(STATE_NAMES) == 8
_F = {n: i for i, n in enumerate(FLOW_NAMES)}
F_HEAT = _F["q_heating_j"]
F_COOLS = _F["q_cooling_sensible_j"]
F_DH = _F["q_dehum_j"]
F_HUM = _F["q_humidifier_j"]
F_LAIR = _F["q_lights_air_j"]
F_FANAIR = _F["q_fans_air_j"]
F_CANS = _F["q_canopy_sensible_j"]
F_VENT = _F["q_vent_j"]
F_INF = _F["q_infiltration_j"]
F_ENV = _F["q_envelope_j"]
F_PART = _F["q_partition_j"]
F_M2A = _F["q_mass_to_air_j"]
F_SURFQ = _F["q_surface_condensation_j"]
F_SURFM = _F["m_surface_condensate_kg"]
F_SOLM = _F["q_solar_mass_j"]
F_GND = _F["q_ground_j"]
F_CRADL = _F["q_canopy_rad_lights_j"]
F_CRADS = _F["q_canopy_rad_solar_j"]
F_CLAT = _F["q_canopy_latent_j"]
F_SOLIN = _F["q_solar_in_j"]
F_COOLL = _F["q_cooling_latent_j"]
F_COOLT = _F["q_cooling_total_j"]
F_ELH = _F["el_heating_j"]
F_FUELH = _F["fuel_heating_j"]
F_ELC = _F["el_cooling_j"]
F_ELDH = _F["el_dehum_j"]
F_ELHUM = _F["el_humidifier_j"]
F_ELL = _F["el_lights_j"]
F_ELF = _F["el_fans_j"]
F_ELP = _F["el_pump_j"]
F_MTR = _F["m_transpiration_kg"]
F_MHUM = _F["m_humidifier_kg"]
F_MCOND = _F["m_condensate_kg"]
F_MDH = _F["m_dehum_kg"]
F_MVENT = _F["m_vent_vapour_kg"]
F_MINF = _F["m_inf_vapour_kg"]
F_MIRR = _F["m_irrigation_kg"]
F_MDRAIN = _F["m_drain_kg"]
F_SIRR = _F["s_irrigation"]
F_SDRAIN = _F["s_drain"]
F_CINJ = _F["c_injected_kg"]
F_CUP = _F["c_uptake_gross_kg"]
F_CRESP = _F["c_respiration_kg"]
F_CVENT = _F["c_vent_kg"]
F_CINF = _F["c_inf_kg"]
F_TIME = _F["sim_s"]
F_LIMH = _F["heat_limited_s"]
F_LIMC = _F["cool_limited_s"]
F_LIML = _F["light_derated_s"]
F_LIMDH = _F["dehum_cutout_s"]
F_BOIL = _F["above_boiling_s"]
F_COVA = _F["q_cover_to_air_j"]
F_COVO = _F["q_cover_outside_j"]
F_COVS = _F["q_cover_sky_j"]
F_COVM = _F["q_cover_fir_mass_j"]
F_COVC = _F["q_cover_fir_canopy_j"]
F_COVQ = _F["q_cover_condensation_j"]
F_MCOV = _F["m_cover_condensate_kg"]
N_FLOWS = len(FLOW_NAMES)
_O = {n: i for i, n in enumerate(OUTPUT_NAMES)}
O_TA = _O["t_air_c"]
O_TM = _O["t_mass_c"]
O_TL = _O["t_leaf_c"]
O_RH = _O["rh_pct"]
O_W = _O["w_kg_kg"]
O_VPDA = _O["vpd_air_kpa"]
O_VPDL = _O["vpd_leaf_kpa"]
O_CO2 = _O["co2_ppm"]
O_PPFD = _O["ppfd_umol_m2_s"]
O_VWC = _O["vwc_m3_m3"]
O_EC = _O["ec_ds_m"]
O_TR = _O["transp_g_m2_h"]
O_ACH = _O["ach_per_h"]
O_EH = _O["e_heating_kwh"]
O_EC_ = _O["e_cooling_kwh"]
O_EDH = _O["e_dehum_kwh"]
O_EHUM = _O["e_humidifier_kwh"]
O_EL = _O["e_lights_kwh"]
O_EF = _O["e_fans_kwh"]
O_EP = _O["e_pump_kwh"]
O_EHVAC = _O["e_hvac_kwh"]
O_WU = _O["water_use_l"]
_J_PER_KWH = 3.6e6
_P_COND_REC = PARAM_INDEX["condensate_recovered"]


# --- jitted helpers (tested against twin.psychro and hand calculations) ---------------------
@nb.njit(cache=True, fastmath=False)
def es_pa(t_c: float) -> float:
    """Saturation vapour pressure [Pa] at ``t_c`` [degC]; paper eq. 1 (Alduchov & Eskridge 1996)."""
    return MAGNUS_A_PA * math.exp(MAGNUS_B * t_c / (t_c + MAGNUS_C_C))


@nb.njit(cache=True)
def humidity_ratio(e_pa: float, p_pa: float) -> float:
    """Humidity ratio [kg/kg] from vapour pressure ``e_pa`` [Pa]; ASHRAE 2017 ch. 1 eq. 20."""
    return EPSILON_MW_RATIO * e_pa / (p_pa - e_pa)


@nb.njit(cache=True)
def vapour_pressure_from_w_pa(w: float, p_pa: float) -> float:
    """Vapour pressure [Pa] from humidity ratio ``w`` [kg/kg]; inverse of ASHRAE eq. 20."""
    return p_pa * w / (EPSILON_MW_RATIO + w)


@nb.njit(cache=True)
def penman_monteith_w_m2(
    rn_w_m2: float,
    vpd_pa: float,
    delta_pa_k: float,
    gamma_pa_k: float,
    rho_cp_j_m3_k: float,
    r_a_s_m: float,
    r_c_s_m: float,
) -> float:
    r"""Latent heat flux of a big-leaf canopy [W/m2], Penman--Monteith (FAO-56 eq. 3).

    .. math:: \lambda E = \frac{\Delta R_n + \rho c_p\,D/r_a}{\Delta + \gamma(1 + r_c/r_a)}

    Parameters: net absorbed radiation ``rn_w_m2`` [W/m2] (soil heat flux 0), vapour pressure
    deficit ``vpd_pa`` [Pa], slope of the saturation curve ``delta_pa_k`` [Pa/K], psychrometric
    constant ``gamma_pa_k`` [Pa/K], volumetric heat capacity of air ``rho_cp_j_m3_k`` [J/(m3 K)],
    aerodynamic/boundary-layer resistance ``r_a_s_m`` and bulk canopy resistance ``r_c_s_m`` [s/m].
    """
    return (delta_pa_k * rn_w_m2 + rho_cp_j_m3_k * vpd_pa / r_a_s_m) / (
        delta_pa_k + gamma_pa_k * (1.0 + r_c_s_m / r_a_s_m)
    )


@nb.njit(cache=True)
def stanghellini_rs_s_m(r_s_min_s_m: float, rn_w_m2: float) -> float:
    r"""Stomatal resistance [s/m] with the radiation response of Stanghellini (1987).

    .. math:: r_s = r_{s,\min}\,\frac{R_n + 4.30}{R_n + 0.54}

    as parameterised in Vanthoor et al. (2011), eq. for :math:`r_s` with :math:`rf(R_{can})`;
    ``rn_w_m2`` is the radiation absorbed by the canopy per m2 of ground [W/m2].
    """
    r = max(rn_w_m2, 0.0)
    return r_s_min_s_m * (r + _RS_C1_W_M2) / (r + _RS_C2_W_M2)


@nb.njit(cache=True)
def acock_canopy_gross_umol_m2_s(
    ppfd: float, p_m: float, alpha: float, k_ext: float, lai: float
) -> float:
    r"""Canopy gross photosynthesis [umol CO2/(m2 ground s)], Acock et al. (1978) with m = 0.

    Leaves follow the rectangular hyperbola :math:`P = \alpha I P_m/(\alpha I + P_m)`; light
    decays as :math:`k I_0 e^{-kL}`; the integral over leaf area is

    .. math:: P_c = \frac{P_m}{k}\ln\frac{\alpha k I_0 + P_m}{\alpha k I_0 e^{-k L} + P_m}

    ``ppfd`` [umol/(m2 s)] above the canopy, ``p_m`` leaf light-saturated rate [umol/(m2 s)],
    ``alpha`` quantum efficiency [mol/mol], ``k_ext`` extinction [-], ``lai`` [m2/m2].
    """
    if lai <= 0.0:
        return 0.0
    return _acock(ppfd, p_m, alpha, k_ext, math.exp(-k_ext * lai))


@nb.njit(cache=True)
def _acock(ppfd: float, p_m: float, alpha: float, k_ext: float, e_kl: float) -> float:
    """Acock et al. (1978) with ``e_kl = exp(-k LAI)`` precomputed."""
    if ppfd <= 0.0 or p_m <= 0.0:
        return 0.0
    a = alpha * k_ext * ppfd
    return p_m / k_ext * math.log((a + p_m) / (a * e_kl + p_m))


@nb.njit(cache=True)
def fir_w(area_m2: float, eps1: float, eps2: float, view: float, t1_c: float, t2_c: float) -> float:
    r"""Far-infrared net exchange [W] from surface 1 to surface 2, Vanthoor (2011) eq. 8.38:

    .. math:: R_{12} = A_1\,arepsilon_1arepsilon_2\,F_{12}\,\sigma\,(T_1^4 - T_2^4)

    ``area_m2`` the emitting area, emissivities ``eps1, eps2`` [-], view factor ``view`` [-],
    temperatures ``t1_c, t2_c`` [degC]."""
    k1 = t1_c + T_ZERO_CELSIUS_K
    k2 = t2_c + T_ZERO_CELSIUS_K
    return area_m2 * eps1 * eps2 * view * _SIGMA_W_M2_K4 * (k1 * k1 * k1 * k1 - k2 * k2 * k2 * k2)


@nb.njit(cache=True)
def fir_conductance_w_k(area_eps_view: float, t1_c: float, t2_c: float) -> float:
    r"""Radiative conductance [W/K] :math:`G = Aarepsilon_1arepsilon_2 F\,\sigma
    (T_1^2 + T_2^2)(T_1 + T_2)`, so that :math:`G (T_1 - T_2)` equals :func:`fir_w` exactly at
    ``t1_c, t2_c`` [degC] (the identity :math:`(T_1^2 + T_2^2)(T_1 + T_2)(T_1 - T_2) = T_1^4 - T_2^4`);
    ``area_eps_view`` = :math:`Aarepsilon_1arepsilon_2 F` [m2]."""
    k1 = t1_c + T_ZERO_CELSIUS_K
    k2 = t2_c + T_ZERO_CELSIUS_K
    return area_eps_view * _SIGMA_W_M2_K4 * (k1 * k1 + k2 * k2) * (k1 + k2)


@nb.njit(cache=True)
def lewis_vapour_conductance_kg_s(h_w_k: float) -> float:
    r"""Mass-transfer conductance [kg/s] (on humidity-ratio differences) of a surface with the
    convective conductance ``h_w_k`` = h A [W/K], Lewis (Chilton--Colburn) analogy:
    :math:`g = h A / (c_p\,Le^{2/3})`."""
    return h_w_k / (CP_DRY_AIR_J_KG_K * _LEWIS_23)


@nb.njit(cache=True)
def cover_condensation_kg_s(g_kg_s: float, w_air: float, t_cover_c: float, p_pa: float) -> float:
    r"""Vapour condensing on a cover [kg/s] from air of humidity ratio ``w_air`` [kg/kg] through
    the vapour conductance ``g_kg_s`` [kg/s] (:func:`lewis_vapour_conductance_kg_s` of the
    air--cover convection), cover temperature ``t_cover_c`` [degC], pressure ``p_pa`` [Pa]:

    .. math:: \dot m = g\,\max(W_a - W_s(T_c), 0)

    With :math:`g = hA/(c_p Le^{2/3})` this is the Lewis-analogy flux that Vanthoor (2011) eqs.
    8.43--8.44 write as 6.4e-9 hA (e_a - e_s(T_c)) with a smooth switch; 0 when the cover is at or
    above the air's dew point, or at or above boiling."""
    e_sc = es_pa(t_cover_c)
    if e_sc >= p_pa or g_kg_s <= 0.0:
        return 0.0
    d = w_air - humidity_ratio(e_sc, p_pa)
    if d <= 0.0:
        return 0.0
    return g_kg_s * d


@nb.njit(cache=True)
def phi1(x: float) -> float:
    """(1 - exp(-x)) / x, with its series near 0 [-]."""
    if x < 1e-4:
        return 1.0 - 0.5 * x + x * x / 6.0
    return -math.expm1(-x) / x


@nb.njit(cache=True)
def phi2(x: float) -> float:
    """(x - 1 + exp(-x)) / x**2, with its series near 0 [-]."""
    if x < 1e-3:
        return 0.5 - x / 6.0 + x * x / 24.0
    return (x + math.expm1(-x)) / (x * x)


@nb.njit(cache=True)
def biquadratic(coef, x: float, y: float) -> float:
    """EnergyPlus Curve:Biquadratic: ``coef`` = (a, b, c, d, e, f, x_min, x_max, y_min, y_max);
    a + b x + c x^2 + d y + e y^2 + f x y with x, y clipped to their ranges [-]."""
    xc = min(max(x, coef[6]), coef[7])
    yc = min(max(y, coef[8]), coef[9])
    return (coef[0] + coef[1] * xc + coef[2] * xc * xc + coef[3] * yc + coef[4] * yc * yc
            + coef[5] * xc * yc)


@nb.njit(cache=True)
def _biq(P, v, z, i0, x: float, y: float) -> float:
    """:func:`biquadratic` on the 10 parameters ``P[v, z, i0:i0 + 10]`` (no slice object)."""
    xc = min(max(x, P[v, z, i0 + 6]), P[v, z, i0 + 7])
    yc = min(max(y, P[v, z, i0 + 8]), P[v, z, i0 + 9])
    return (P[v, z, i0] + P[v, z, i0 + 1] * xc + P[v, z, i0 + 2] * xc * xc
            + P[v, z, i0 + 3] * yc + P[v, z, i0 + 4] * yc * yc + P[v, z, i0 + 5] * xc * yc)


@nb.njit(cache=True)
def _wet_bulb_newton(t_c: float, w: float, p_pa: float, guess: float, tol: float) -> float:
    """Newton iterations of :func:`wet_bulb_c` from ``guess`` [degC] to ``tol`` [K]."""
    ts = guess
    for _ in range(50):
        es = es_pa(ts)
        inv = 1.0 / (p_pa - es)
        ws = EPSILON_MW_RATIO * es * inv
        tk = 1.0 / (ts + MAGNUS_C_C)
        des = es * MAGNUS_B * MAGNUS_C_C * tk * tk
        dws = EPSILON_MW_RATIO * p_pa * des * inv * inv
        r = ((_PSY_HG0 - _PSY_DH * ts) * ws - _PSY_CA * (t_c - ts)
             - w * (_PSY_HG0 + _PSY_CV * t_c - _PSY_CW * ts))
        dr = -_PSY_DH * ws + (_PSY_HG0 - _PSY_DH * ts) * dws + _PSY_CA + _PSY_CW * w
        step = r / dr
        ts -= step
        if abs(step) < tol:
            break
    return ts


@nb.njit(cache=True)
def wet_bulb_c(t_c: float, w: float, p_pa: float) -> float:
    r"""Thermodynamic wet-bulb temperature [degC] of air at ``t_c`` [degC], humidity ratio ``w``
    [kg/kg] and pressure ``p_pa`` [Pa].

    Solves the psychrometric equation (ASHRAE 2017 Fundamentals ch. 1 eq. 33, water surface)

    .. math:: W = \frac{(2501 - 2.326 t^*) W_s(t^*) - 1.006 (t - t^*)}{2501 + 1.86 t - 4.186 t^*}

    by Newton's method with the Magnus :math:`e_s` (paper eq. 1), to better than 1e-9 K. Air at
    or above its boiling point has no wet-bulb; ``t_c`` is returned then.
    """
    if es_pa(t_c) >= p_pa:
        return t_c
    # the residual is increasing and convex in t*: Newton from the dry-bulb converges downwards
    return _wet_bulb_newton(t_c, w, p_pa, t_c, 1e-6)


@nb.njit(cache=True)
def _variant(
    v, P, edge_a, edge_b, edge_ua, state, acc, actions, hold, t_out, rh_out, wind, solar, t_sky,
    dt, n_steps, rec_every, rec_start, out,
):
    nz = P.shape[1]
    nva = actions.shape[1]
    va = v if nva > 1 else 0
    n_edges = edge_a.shape[0]
    # per-zone constants
    m_air = np.empty(nz)
    c_air = np.empty(nz)
    n_air = np.empty(nz)
    rho_cp = np.empty(nz)
    f_abs = np.empty(nz)
    w_adp = np.empty(nz)
    w_dh = np.empty(nz)
    e_dh = np.empty(nz)
    e_dh_rated = np.empty(nz)
    q_part = np.zeros(nz)
    e_kl = np.empty(nz)
    t_wb_prev = np.empty(nz)  # last wet-bulb per zone: Newton's starting point [degC]
    ln_q10 = np.empty(nz)
    c_cov = np.empty(nz)  # cover heat capacity [J/K]
    f_can_fir = np.empty(nz)  # floor fraction whose FIR view to the cover is the canopy's [-]
    for z in range(nz):
        c_cov[z] = P[v, z, P_COVA] * P[v, z, P_COVC]
        f_can_fir[z] = 0.0
        if P[v, z, P_LAI] > 0.0 and P[v, z, P_CROP] > 0.0 and P[v, z, P_FLOOR] > 0.0:
            f_can_fir[z] = (min(P[v, z, P_CROP] / P[v, z, P_FLOOR], 1.0)
                            * (1.0 - math.exp(-_K_FIR * P[v, z, P_LAI])))
        p = P[v, z, P_PATM]
        rho = p / (R_DRY_AIR_J_KG_K * T_REF_AIR_K)
        m_air[z] = rho * P[v, z, P_VOL]
        c_air[z] = m_air[z] * CP_DRY_AIR_J_KG_K
        rho_cp[z] = rho * CP_DRY_AIR_J_KG_K
        n_air[z] = p / (R_UNIVERSAL_J_MOL_K * T_REF_AIR_K) * P[v, z, P_VOL]
        lai = P[v, z, P_LAI]
        if lai > 0.0 and P[v, z, P_CROP] > 0.0:
            f_abs[z] = (1.0 - P[v, z, P_RHOC]) * (1.0 - math.exp(-P[v, z, P_KEXT] * lai))
        else:
            f_abs[z] = 0.0
        e_kl[z] = math.exp(-P[v, z, P_KEXT] * lai)
        ln_q10[z] = math.log(P[v, z, P_Q10])
        ta0 = state[v, z, S_TA]
        t_wb_prev[z] = ta0
        if P[v, z, P_CURVES] == 1.0 and es_pa(ta0) < P[v, z, P_PATM]:
            t_wb_prev[z] = _wet_bulb_newton(ta0, state[v, z, S_W], P[v, z, P_PATM], ta0, 1e-9)
        w_adp[z] = humidity_ratio(es_pa(P[v, z, P_TADP]), p)
        e_dh[z] = es_pa(P[v, z, P_DHT])
        w_dh[z] = humidity_ratio(e_dh[z], p)
        e_dh_rated[z] = max(_DH_RATING_RH * es_pa(_DH_RATING_T_C) - e_dh[z], 1.0)

    for s in range(n_steps):
        to = t_out[s]
        tsky = t_sky[s]
        u = max(wind[s], 0.0)
        c = s // hold
        e_out = es_pa(to) * rh_out[s] * 0.01
        record = (s + 1) % rec_every == 0
        # partition heat from start-of-step temperatures (antisymmetric: conserves energy)
        for z in range(nz):
            q_part[z] = 0.0
        for e in range(n_edges):
            za = edge_a[e]
            zb = edge_b[e]
            q = edge_ua[v, e] * (state[v, zb, S_TA] - state[v, za, S_TA])
            q_part[za] += q
            q_part[zb] -= q
        for z in range(nz):
            ta = state[v, z, S_TA]
            tm = state[v, z, S_TM]
            w0 = state[v, z, S_W]
            x0 = state[v, z, S_X]
            wat = state[v, z, S_WAT]
            salt = state[v, z, S_SALT]
            p_atm = P[v, z, P_PATM]
            vol = P[v, z, P_VOL]
            floor = P[v, z, P_FLOOR]
            crop = P[v, z, P_CROP]
            lai = P[v, z, P_LAI]
            vsub = P[v, z, P_VSUB]
            w_o = humidity_ratio(e_out, p_atm)

            a_heat = actions[c, va, z, A_HEAT]
            a_cool = actions[c, va, z, A_COOL]
            a_dh = actions[c, va, z, A_DEHUM]
            a_hum = actions[c, va, z, A_HUM]
            a_co2 = actions[c, va, z, A_CO2]
            a_light = actions[c, va, z, A_LIGHT]
            a_vent = actions[c, va, z, A_VENT]
            a_scr = actions[c, va, z, A_SCREEN]
            a_fan = actions[c, va, z, A_FAN]
            a_irr = actions[c, va, z, A_IRR]

            # --- air exchange [m3/s]
            # roof vents, wind + stack effect (Boulard & Baille 1995), start-of-step dT
            q_vent = a_fan * P[v, z, P_FAN_Q]
            if a_vent > 0.0:
                dtk = abs(ta - to) / (0.5 * (ta + to) + T_ZERO_CELSIUS_K)
                drive = 2.0 * _G_M_S2 * dtk * P[v, z, P_VENT_H] / 4.0 + P[v, z, P_VENT_CW] * u * u
                q_vent += a_vent * P[v, z, P_VENT_A] * 0.5 * P[v, z, P_VENT_CD] * math.sqrt(drive)
            q_inf = (P[v, z, P_ACH_INF] + P[v, z, P_ACH_WIND] * u) * vol / 3600.0
            q_ex = q_vent + q_inf
            k_ex = q_ex / vol

            # --- radiation [W]
            scr = 1.0 - a_scr * (1.0 - P[v, z, P_SCR_TAU])
            sol_m2 = solar[s, z] * P[v, z, P_GLZ] * scr
            sol_in = sol_m2 * floor
            crop_frac = min(crop / floor, 1.0) if floor > 0.0 else 0.0
            sol_can = sol_in * crop_frac * f_abs[z]
            sol_mass = sol_in - sol_can
            # LED thermal foldback above light_t_max_c (start-of-step air temperature)
            lim_l = 0.0
            f_led = 1.0
            if ta > P[v, z, P_LTMAX]:
                f_led = max(1.0 - (ta - P[v, z, P_LTMAX]) / _LED_FOLDBACK_K, 0.0)
                if a_light > 0.0:
                    lim_l = dt
            el_light = a_light * f_led * P[v, z, P_LW]
            photons = el_light * P[v, z, P_LEFF] * P[v, z, P_LUTIL]  # umol/s on the canopy
            rad_led = photons / P[v, z, P_LRAD] * f_abs[z]  # W absorbed by the canopy
            q_light_air = el_light - rad_led
            ppfd = sol_m2 * (PAR_FRACTION_SOLAR * PAR_UMOL_PER_J_SOLAR)
            if crop > 0.0:
                ppfd += photons / crop

            # --- canopy: transpiration (PM + Stanghellini), leaf temperature, photosynthesis
            e_s = es_pa(ta)
            e_a = vapour_pressure_from_w_pa(w0, p_atm)
            theta = wat / vsub if vsub > 0.0 else 0.0
            e_tr = 0.0  # kg/s
            h_can = 0.0  # W
            t_leaf = ta
            # greenhouse cover node: FIR screen factor (eq. 8.39) and canopy -> cover FIR from
            # the start-of-step leaf and cover temperatures (explicit, like the other sources)
            a_cov = P[v, z, P_COVA]
            tc = state[v, z, S_TC]
            s_cov = a_scr * P[v, z, P_SCRCOV]  # closed fraction of a screen under the cover
            tau_fir = 1.0 - s_cov * (1.0 - _TAU_SCR_FIR)
            r_lc = 0.0
            if a_cov > 0.0 and f_abs[z] > 0.0:
                r_lc = fir_w(floor * f_can_fir[z], _EPS_CAN, P[v, z, P_COVE], tau_fir,
                             state[v, z, S_TL], tc)
            p_gross = 0.0  # umol/(m2 s)
            resp = 0.0
            f_w = 0.0
            if f_abs[z] > 0.0:
                thwp = P[v, z, P_THWP]
                thcrit = P[v, z, P_THCRIT]
                if thcrit > thwp:
                    f_w = min(max((theta - thwp) / (thcrit - thwp), 0.0), 1.0)
                else:
                    f_w = 1.0 if theta > thwp else 0.0
                rn = (sol_can + rad_led) / crop  # W/m2 ground, short-wave (stomata respond to it)
                rn_net = rn - r_lc / crop  # less the canopy's net FIR to the cover
                r_a = P[v, z, P_RB] / (2.0 * lai)
                le = 0.0
                if f_w > 1e-9:
                    r_c = stanghellini_rs_s_m(P[v, z, P_RSMIN], rn) / (2.0 * lai) / f_w
                    tk = ta + MAGNUS_C_C
                    delta = e_s * MAGNUS_B * MAGNUS_C_C / (tk * tk)
                    gamma = CP_DRY_AIR_J_KG_K * p_atm / (EPSILON_MW_RATIO * LATENT_HEAT_J_KG)
                    le = penman_monteith_w_m2(rn_net, e_s - e_a, delta, gamma, rho_cp[z], r_a, r_c)
                    le = max(le, 0.0)
                e_tr = le * crop / LATENT_HEAT_J_KG
                avail = max(wat - P[v, z, P_THWP] * vsub, 0.0) * RHO_WATER_KG_M3 / dt
                if e_tr > avail:
                    e_tr = avail
                le = e_tr * LATENT_HEAT_J_KG / crop
                h_can = (rn_net - le) * crop
                t_leaf = ta + (rn_net - le) * r_a / rho_cp[z]
                # photosynthesis, Acock et al. 1978; stomatal closure scales it with f_w
                p_m = min(P[v, z, P_GCO2] * (n_air[z] / vol) * max(x0 - P[v, z, P_GAMMA], 0.0),
                          P[v, z, P_PMAX])
                p_gross = f_w * _acock(ppfd, p_m, P[v, z, P_ALPHA], P[v, z, P_KEXT], e_kl[z])
                resp = P[v, z, P_RDARK] * math.exp(ln_q10[z] * (ta - 20.0) * 0.1)

            # --- heating
            curves = P[v, z, P_CURVES] == 1.0
            kind = P[v, z, P_HKIND]
            if curves:  # spec biquadratic f(indoor dry-bulb, outdoor), heat-pump outdoor cut-out
                cap_h = 0.0
                if a_heat > 0.0 and not (kind == 0.0 and to < P[v, z, P_HMINOUT]):
                    cap_h = P[v, z, P_HCAP] * max(_biq(P, v, z, P_HC0, ta, to), 0.0)
            else:
                cap_h = P[v, z, P_HCAP] * min(max(1.0 + P[v, z, P_HSLOPE]
                                                  * (to - _HEAT_RATING_T_C), 0.1), 1.5)
            q_heat = a_heat * cap_h
            # supply-temperature limit: delivery conductance cap/rise times (T_sup,max - T_a)
            lim_h = 0.0
            q_heat_max = P[v, z, P_HCAP] / P[v, z, P_HRISE] * max(P[v, z, P_HSUP] - ta, 0.0)
            if q_heat > q_heat_max:
                q_heat = q_heat_max
                lim_h = dt
            el_heat = 0.0
            fuel_heat = 0.0
            if curves:  # COP (efficiency) = rated / EIR modifier
                if q_heat > 0.0:
                    eir_h = max(_biq(P, v, z, P_HE0, ta, to), _EIR_MIN)
                    if kind == 1.0:
                        fuel_heat = q_heat * eir_h / P[v, z, P_HCOPR]
                    else:
                        el_heat = q_heat * eir_h / P[v, z, P_HCOPR]
            elif kind == 0.0:
                t_sink = ta + _COND_APPROACH_K
                lift = max(t_sink - (to - _EVAP_APPROACH_K), _MIN_LIFT_K)
                cop = min(max(P[v, z, P_HETA] * (t_sink + T_ZERO_CELSIUS_K) / lift, 1.0),
                          P[v, z, P_COPMAX])
                el_heat = q_heat / cop
            elif kind == 1.0:
                fuel_heat = q_heat / P[v, z, P_HETA]
            else:
                el_heat = q_heat

            # --- cooling coil: sensible + latent (SHR) when wet, limited to the ADP
            t_wb = 0.0
            cap_c = 0.0
            if curves:  # spec biquadratic f(indoor wet-bulb, outdoor)
                if a_cool > 0.0:
                    if e_s < p_atm:  # one Newton iteration from the last wet-bulb
                        t_wb = _wet_bulb_newton(ta, w0, p_atm, min(t_wb_prev[z], ta), 1e9)
                        t_wb_prev[z] = t_wb
                    else:
                        t_wb = ta
                    cap_c = P[v, z, P_CCAP] * max(_biq(P, v, z, P_CC0, t_wb, to), 0.0)
            else:
                cap_c = P[v, z, P_CCAP] * min(max(1.0 + P[v, z, P_CSLOPE]
                                                  * (to - _COOL_RATING_T_C), 0.1), 1.5)
            q_cool = a_cool * cap_c
            m_cond = 0.0
            if q_cool > 0.0 and w0 > w_adp[z]:
                m_cond = (1.0 - P[v, z, P_SHR]) * q_cool / LATENT_HEAT_J_KG
                m_cond = min(m_cond, m_air[z] * (w0 - w_adp[z]) / dt)
            q_cool_lat = m_cond * LATENT_HEAT_J_KG
            q_cool_sens = q_cool - q_cool_lat
            # second law on the coil: supply air not colder than the apparatus dew point
            lim_c = 0.0
            q_sens_max = P[v, z, P_CCAP] / P[v, z, P_CSPAN] * max(ta - P[v, z, P_TADP], 0.0)
            if q_cool_sens > q_sens_max:
                q_cool_sens = q_sens_max
                q_cool = q_cool_sens + q_cool_lat
                lim_c = dt
            if curves:
                el_cool = 0.0
                if q_cool > 0.0:
                    eir_c = max(_biq(P, v, z, P_CE0, t_wb, to), _EIR_MIN)
                    el_cool = q_cool * eir_c / P[v, z, P_CCOPR]
            else:
                t_evap = P[v, z, P_TADP] - _EVAP_APPROACH_K
                lift_c = max(to + _COND_APPROACH_K - t_evap, _MIN_LIFT_K)
                cop_c = min(max(P[v, z, P_CETA] * (t_evap + T_ZERO_CELSIUS_K) / lift_c, 1.0),
                            P[v, z, P_COPMAX])
                el_cool = q_cool / cop_c

            # --- dehumidifier (AHAM rating point), heat rejected to the room
            # high-pressure cut-out above dh_t_max_c: mean compressor duty falls to 0
            lim_dh = 0.0
            if ta > P[v, z, P_DHTMAX] and a_dh > 0.0:
                a_dh = a_dh * max(1.0 - (ta - P[v, z, P_DHTMAX]) / _DH_CUTOUT_BAND_K, 0.0)
                lim_dh = dt
            m_dh = 0.0
            if a_dh > 0.0 and e_a > e_dh[z]:
                m_dh = a_dh * P[v, z, P_DHCAP] * (e_a - e_dh[z]) / e_dh_rated[z]
                m_dh = min(m_dh, m_air[z] * (w0 - w_dh[z]) / dt)
            el_dh = a_dh * P[v, z, P_DHW]
            q_dh = m_dh * LATENT_HEAT_J_KG + el_dh

            # --- humidifier
            m_hum = a_hum * P[v, z, P_HUMCAP]
            el_hum = a_hum * P[v, z, P_HUMW]
            q_hum = -m_hum * LATENT_HEAT_J_KG if P[v, z, P_HUMKIND] == 0.0 else 0.0

            # --- CO2, fans, irrigation
            m_co2 = a_co2 * P[v, z, P_CO2CAP]
            q_fan_air = P[v, z, P_HVACFAN] * max(a_heat, a_cool) + P[v, z, P_CIRCFAN]
            el_fan = P[v, z, P_FAN_W] * a_fan * a_fan * a_fan + q_fan_air
            q_irr = a_irr * P[v, z, P_IRRQ]
            el_pump = a_irr * P[v, z, P_IRRW]

            # --- supersaturation from the previous step condenses on surfaces (explicit)
            # at or above the boiling point (e_s >= p) air cannot saturate: W_sat is unbounded
            # (ASHRAE eq. 20 has its pole at e = p), so nothing condenses
            m_surf = 0.0
            boil = 0.0
            if e_s < p_atm:
                w_sat = humidity_ratio(e_s, p_atm)
                if w0 > w_sat:
                    m_surf = m_air[z] * (w0 - w_sat) / dt
            else:
                boil = dt
            q_surf = m_surf * LATENT_HEAT_J_KG

            # --- two-node sensible heat, trapezoidal rule
            ua = P[v, z, P_UA] * (1.0 - a_scr * P[v, z, P_SCR_UA])
            g_vent = rho_cp[z] * q_vent
            g_inf = rho_cp[z] * q_inf
            g_ao = ua + g_vent + g_inf
            h = P[v, z, P_HAM]
            gg = P[v, z, P_UAG]
            tg = P[v, z, P_TG]
            s_air = (q_heat - q_cool_sens + q_dh + q_hum + q_light_air + q_fan_air + h_can
                     + q_part[z] + q_surf)
            cm = P[v, z, P_CM]
            a11 = 2.0 * c_air[z] / dt + g_ao + h
            a22 = 2.0 * cm / dt + h + gg
            b1 = s_air + g_ao * to + 2.0 * c_air[z] * ta / dt
            b2 = sol_mass + gg * tg + 2.0 * cm * tm / dt
            g_ac = 0.0
            g_co = 0.0
            g_cs = 0.0
            g_mc = 0.0
            m_cov = 0.0
            q_cov_lat = 0.0
            zc = 0.0
            tc1 = tc
            if a_cov > 0.0:
                # cover node: air -> cover convection, cover -> outside air convection (wind),
                # cover -> sky and mass -> cover FIR as conductances at the start-of-step
                # temperatures; condensation on the cover (Lewis analogy) removes vapour from
                # the air, its latent heat warms the cover
                d_ac = abs(ta - tc)
                g_ac = _C_HEC_IN * d_ac ** _C_HEC_IN_EXP * P[v, z, P_COVHI] * a_cov
                g_v = lewis_vapour_conductance_kg_s(g_ac)
                if s_cov > 0.0:
                    # through a closed screen: air -> top compartment (air passing the screen,
                    # and convection onto and off the screen in series) in series with the top
                    # compartment -> cover convection
                    d_s = 0.5 * d_ac
                    f_scr = P[v, z, P_SCRK] * d_s ** _SCR_F_EXP * floor  # m3/s
                    g_thr = rho_cp[z] * f_scr + 0.5 * _C_HEC_SCR * d_s ** _C_HEC_IN_EXP * floor
                    h_top = _C_HEC_IN * d_s ** _C_HEC_IN_EXP * P[v, z, P_COVHI] * a_cov
                    g_sh = g_thr * h_top / (g_thr + h_top) if g_thr + h_top > 0.0 else 0.0
                    gv_thr = rho_cp[z] / CP_DRY_AIR_J_KG_K * f_scr
                    gv_top = lewis_vapour_conductance_kg_s(h_top)
                    gv_sh = gv_thr * gv_top / (gv_thr + gv_top) if gv_thr + gv_top > 0.0 else 0.0
                    g_ac = (1.0 - s_cov) * g_ac + s_cov * g_sh
                    g_v = (1.0 - s_cov) * g_v + s_cov * gv_sh
                g_co = (_C_HEC_OUT1 + _C_HEC_OUT2 * u) * P[v, z, P_COVHS] * a_cov
                eps_c = P[v, z, P_COVE]
                g_cs = fir_conductance_w_k(floor * eps_c, tc, tsky)
                g_mc = fir_conductance_w_k(floor * (1.0 - f_can_fir[z]) * _EPS_FLR * eps_c * tau_fir,
                                           tm, tc)
                if e_s < p_atm:
                    m_cov = cover_condensation_kg_s(g_v, w0, tc, p_atm)
                    if m_cov > 0.0:
                        m_cov = min(m_cov, m_air[z] * (w0 - humidity_ratio(es_pa(tc), p_atm)) / dt)
                q_cov_lat = m_cov * LATENT_HEAT_J_KG
                # trapezoidal rule on three nodes: eliminate the cover, then the 2 x 2 solve
                a33 = 2.0 * c_cov[z] / dt + g_ac + g_co + g_cs + g_mc
                b3 = r_lc + q_cov_lat + g_co * to + g_cs * tsky + 2.0 * c_cov[z] * tc / dt
                a11 += g_ac - g_ac * g_ac / a33
                a22 += g_mc - g_mc * g_mc / a33
                h12 = h + g_ac * g_mc / a33
                b1 += g_ac * b3 / a33
                b2 += g_mc * b3 / a33
                det = a11 * a22 - h12 * h12
                xm = (b1 * a22 + h12 * b2) / det
                ym = (a11 * b2 + h12 * b1) / det
                zc = (b3 + g_ac * xm + g_mc * ym) / a33
                tc1 = 2.0 * zc - tc
            else:
                det = a11 * a22 - h * h
                xm = (b1 * a22 + h * b2) / det
                ym = (a11 * b2 + h * b1) / det
            ta1 = 2.0 * xm - ta
            tm1 = 2.0 * ym - tm
            if a_cov <= 0.0:
                tc1 = ta1

            # --- vapour, exponential integrator
            kdt = k_ex * dt
            f1 = dt * phi1(kdt)
            f2 = dt * dt * phi2(kdt)
            s_w = e_tr + m_hum - m_cond - m_dh - m_surf - m_cov
            r_w = s_w / m_air[z] + k_ex * (w_o - w0)
            w1 = w0 + r_w * f1
            int_w = w0 * dt + r_w * f2
            ex_w = m_air[z] * k_ex * (w_o * dt - int_w)

            # --- CO2 [ppm], exponential integrator
            x_o = P[v, z, P_CO2_OUT]
            mol_net = m_co2 / M_CO2_KG_MOL - (p_gross - resp) * 1e-6 * crop
            r_x = mol_net / n_air[z] * 1e6 + k_ex * (x_o - x0)
            x1 = x0 + r_x * f1
            int_x = x0 * dt + r_x * f2
            ex_c = n_air[z] * 1e-6 * M_CO2_KG_MOL * k_ex * (x_o * dt - int_x)

            # --- substrate water and salt
            wat1 = wat + q_irr * dt - e_tr * dt / RHO_WATER_KG_M3
            salt1 = salt + q_irr * dt * P[v, z, P_IRREC]
            drain = 0.0
            s_drain = 0.0
            if vsub > 0.0:
                drain = max(wat1 - P[v, z, P_THFC] * vsub, 0.0)
                if drain > 0.0:
                    s_drain = salt1 * drain / wat1
            else:
                drain = q_irr * dt
                s_drain = q_irr * dt * P[v, z, P_IRREC]
            wat1 -= drain
            salt1 -= s_drain

            # --- write state
            state[v, z, S_TA] = ta1
            state[v, z, S_TM] = tm1
            state[v, z, S_W] = w1
            state[v, z, S_X] = x1
            state[v, z, S_WAT] = wat1
            state[v, z, S_SALT] = salt1
            state[v, z, S_TL] = t_leaf
            state[v, z, S_TC] = tc1

            # --- accumulate flows with the values used above
            share_v = q_vent / q_ex if q_ex > 0.0 else 0.0
            a = acc[v, z]
            a[F_HEAT] += q_heat * dt
            a[F_COOLS] -= q_cool_sens * dt
            a[F_DH] += q_dh * dt
            a[F_HUM] += q_hum * dt
            a[F_LAIR] += q_light_air * dt
            a[F_FANAIR] += q_fan_air * dt
            a[F_CANS] += h_can * dt
            a[F_VENT] += g_vent * (to - xm) * dt
            a[F_INF] += g_inf * (to - xm) * dt
            a[F_ENV] += ua * (to - xm) * dt
            a[F_PART] += q_part[z] * dt
            a[F_M2A] += h * (ym - xm) * dt
            a[F_SURFQ] += q_surf * dt
            a[F_SURFM] += m_surf * dt
            a[F_SOLM] += sol_mass * dt
            a[F_GND] += gg * (tg - ym) * dt
            a[F_CRADL] += rad_led * dt
            a[F_CRADS] += sol_can * dt
            a[F_CLAT] += e_tr * LATENT_HEAT_J_KG * dt
            a[F_SOLIN] += sol_in * dt
            a[F_COOLL] += q_cool_lat * dt
            a[F_COOLT] += q_cool * dt
            a[F_ELH] += el_heat * dt
            a[F_FUELH] += fuel_heat * dt
            a[F_ELC] += el_cool * dt
            a[F_ELDH] += el_dh * dt
            a[F_ELHUM] += el_hum * dt
            a[F_ELL] += el_light * dt
            a[F_ELF] += el_fan * dt
            a[F_ELP] += el_pump * dt
            a[F_MTR] += e_tr * dt
            a[F_MHUM] += m_hum * dt
            a[F_MCOND] += m_cond * dt
            a[F_MDH] += m_dh * dt
            a[F_MVENT] += ex_w * share_v
            a[F_MINF] += ex_w * (1.0 - share_v)
            a[F_MIRR] += q_irr * dt * RHO_WATER_KG_M3
            a[F_MDRAIN] += drain * RHO_WATER_KG_M3
            a[F_SIRR] += q_irr * dt * P[v, z, P_IRREC]
            a[F_SDRAIN] += s_drain
            a[F_CINJ] += m_co2 * dt
            a[F_CUP] += p_gross * 1e-6 * crop * M_CO2_KG_MOL * dt
            a[F_CRESP] += resp * 1e-6 * crop * M_CO2_KG_MOL * dt
            a[F_CVENT] += ex_c * share_v
            a[F_CINF] += ex_c * (1.0 - share_v)
            a[F_TIME] += dt
            a[F_LIMH] += lim_h
            a[F_LIMC] += lim_c
            a[F_LIML] += lim_l
            a[F_LIMDH] += lim_dh
            a[F_BOIL] += boil
            if a_cov > 0.0:
                a[F_COVA] += g_ac * (zc - xm) * dt
                a[F_COVO] += g_co * (to - zc) * dt
                a[F_COVS] += g_cs * (tsky - zc) * dt
                a[F_COVM] += g_mc * (ym - zc) * dt
                a[F_COVC] += r_lc * dt
                a[F_COVQ] += q_cov_lat * dt
                a[F_MCOV] += m_cov * dt

            # --- record
            if record:
                k = rec_start + (s + 1) // rec_every - 1
                o = out[v, k, z]
                es1 = es_pa(ta1)
                ea1 = vapour_pressure_from_w_pa(w1, p_atm)
                o[O_TA] = ta1
                o[O_TM] = tm1
                o[O_TL] = t_leaf
                o[O_RH] = 100.0 * ea1 / es1
                o[O_W] = w1
                o[O_VPDA] = (es1 - ea1) * 1e-3
                o[O_VPDL] = (es_pa(t_leaf) - ea1) * 1e-3
                o[O_CO2] = x1
                o[O_PPFD] = ppfd
                o[O_VWC] = wat1 / vsub if vsub > 0.0 else 0.0
                o[O_EC] = salt1 / wat1 if wat1 > 0.0 else 0.0
                o[O_TR] = e_tr / crop * 3.6e6 if crop > 0.0 else 0.0
                o[O_ACH] = k_ex * 3600.0
                o[O_EH] = (a[F_ELH] + a[F_FUELH]) / _J_PER_KWH
                o[O_EC_] = a[F_ELC] / _J_PER_KWH
                o[O_EDH] = a[F_ELDH] / _J_PER_KWH
                o[O_EHUM] = a[F_ELHUM] / _J_PER_KWH
                o[O_EL] = a[F_ELL] / _J_PER_KWH
                o[O_EF] = a[F_ELF] / _J_PER_KWH
                o[O_EP] = a[F_ELP] / _J_PER_KWH
                o[O_EHVAC] = (a[F_ELH] + a[F_FUELH] + a[F_ELC] + a[F_ELDH] + a[F_ELHUM]
                              + a[F_ELF]) / _J_PER_KWH
                rec = P[v, z, _P_COND_REC]
                o[O_WU] = (a[F_MIRR] + a[F_MHUM] - rec * (a[F_MCOND] + a[F_MDH])) \
                    / RHO_WATER_KG_M3 * 1000.0


@nb.njit(cache=True)
def run_kernel(
    P, edge_a, edge_b, edge_ua, state, acc, actions, hold, t_out, rh_out, wind, solar, t_sky,
    dt, n_steps, rec_every, rec_start, out,
):
    """Advance every variant ``n_steps`` steps in place (serial over variants).

    Shapes: ``P (nv, nz, n_params)``, ``edge_a/edge_b (ne,)`` int64, ``edge_ua (nv, ne)`` [W/K],
    ``state (nv, nz, n_state)``, ``acc (nv, nz, n_flows)``, ``actions (n_ctrl, 1|nv, nz, 10)``
    held ``hold`` steps each, weather ``t_out/rh_out/wind (n_steps,)`` [degC, %, m/s],
    ``solar (n_steps, nz)`` [W/m2], sky temperature ``t_sky (n_steps,)`` [degC] (read by zones
    with a cover node only), ``out (nv, n_samples, nz, n_outputs)`` written at samples
    ``rec_start + (s+1)//rec_every - 1``. Python wrappers validate everything first.
    """
    for v in range(P.shape[0]):
        _variant(v, P, edge_a, edge_b, edge_ua, state, acc, actions, hold, t_out, rh_out,
                 wind, solar, t_sky, dt, n_steps, rec_every, rec_start, out)


@nb.njit(cache=True, parallel=True)
def run_kernel_parallel(
    P, edge_a, edge_b, edge_ua, state, acc, actions, hold, t_out, rh_out, wind, solar, t_sky,
    dt, n_steps, rec_every, rec_start, out,
):
    """Same as :func:`run_kernel`, variants spread over threads (results are identical)."""
    for v in nb.prange(P.shape[0]):
        _variant(np.int64(v), P, edge_a, edge_b, edge_ua, state, acc, actions, hold, t_out, rh_out,
                 wind, solar, t_sky, dt, n_steps, rec_every, rec_start, out)
