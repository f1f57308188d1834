"""One kernel step of a lit canopy against a hand calculation (PM + Stanghellini, Acock)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin import psychro
from twin.physics import ZoneParams, ZoneWeather, initial_state, simulate


def test_first_step_transpiration_and_photosynthesis_by_hand() -> None:
    crop, lai, kx, rho_c = 150.0, 3.0, 0.7, 0.07
    p_led, eff, util, q_rad = 9000.0, 2.7, 0.9, 4.8
    params = ZoneParams(
        1, heat_cap_w=0.0, cool_cap_w=0.0, dh_cap_kg_s=0.0, hum_cap_kg_s=0.0, co2_cap_kg_s=0.0,
        crop_area_m2=crop, lai=lai, k_ext=kx, canopy_reflectance=rho_c, light_power_w=p_led,
        light_efficacy_umol_j=eff, light_utilisation=util, light_umol_per_j_radiant=q_rad,
        r_b_s_m=275.0, r_s_min_s_m=82.0, ach_infiltration_per_h=0.0,
        alpha_quantum=0.05, g_co2_m_s=8e-4, p_max_leaf_umol_m2_s=35.0, gamma_co2_ppm=50.0,
        r_dark_umol_m2_s=1.0, q10_resp=2.0,
    )
    act = np.zeros((1, 10))
    act[0, 5] = 1.0
    w = ZoneWeather.constant(n_steps=1, n_zones=1, t_out_c=20.0, rh_out_pct=50.0)
    ta, rh, x = 24.0, 55.0, 900.0
    res = simulate(params, w, act, state=initial_state(params, t_air_c=ta, rh_pct=rh, co2_ppm=x))

    # hand calculation
    f_abs = (1 - rho_c) * (1 - math.exp(-kx * lai))
    photons = p_led * eff * util  # umol/s on the canopy
    rn = photons / q_rad * f_abs / crop  # W/m2
    r_a = 275.0 / (2 * lai)
    r_s = 82.0 * (rn + 4.30) / (rn + 0.54)
    r_c = r_s / (2 * lai)
    p = 101325.0
    rho_cp = p / (287.042 * 293.15) * 1006.0
    delta = 1000.0 * psychro.d_saturation_vapour_pressure_kpa_per_k(ta)
    vpd = 1000.0 * psychro.vpd_air_kpa(ta, rh)
    gamma = 1006.0 * p / (0.621945 * 2.45e6)
    le = (delta * rn + rho_cp * vpd / r_a) / (delta + gamma * (1 + r_c / r_a))
    e_kg = le * crop / 2.45e6 * 10.0
    assert res.flows["m_transpiration_kg"][0, 0] == pytest.approx(e_kg, rel=1e-6)
    # leaf temperature from the sensible remainder
    t_leaf = ta + (rn - le) * r_a / rho_cp
    assert res["t_leaf_c"][0, 0, 0] == pytest.approx(t_leaf, rel=1e-6)

    # photosynthesis: P_m = g * n * (C - Gamma), capped; Acock canopy integral; minus respiration
    n_mol = p / (8.314462618 * 293.15)
    p_m = min(8e-4 * n_mol * (x - 50.0), 35.0)
    ppfd = photons / crop
    a = 0.05 * kx * ppfd
    p_g = p_m / kx * math.log((a + p_m) / (a * math.exp(-kx * lai) + p_m))
    up = p_g * 1e-6 * crop * 0.044009 * 10.0
    assert res.flows["c_uptake_gross_kg"][0, 0] == pytest.approx(up, rel=1e-9)
    resp = 1.0 * 2.0 ** ((ta - 20.0) / 10.0) * 1e-6 * crop * 0.044009 * 10.0
    assert res.flows["c_respiration_kg"][0, 0] == pytest.approx(resp, rel=1e-9)
    assert res["ppfd_umol_m2_s"][0, 0, 0] == pytest.approx(ppfd)


def test_dry_substrate_stops_transpiration() -> None:
    params = ZoneParams(1, theta_wp=0.1, theta_crit=0.4, theta_fc=0.75)
    act = np.zeros((1, 10))
    act[0, 5] = 1.0
    w = ZoneWeather.constant(n_steps=10, n_zones=1, t_out_c=20.0, rh_out_pct=50.0)
    half = simulate(params, w, act, state=initial_state(params, vwc_m3_m3=0.25))
    full = simulate(params, w, act, state=initial_state(params, vwc_m3_m3=0.6))
    dry = simulate(params, w, act, state=initial_state(params, vwc_m3_m3=0.1))
    assert dry.flows["m_transpiration_kg"][0, 0] == 0.0
    assert 0.0 < half.flows["m_transpiration_kg"][0, 0] < full.flows["m_transpiration_kg"][0, 0]
