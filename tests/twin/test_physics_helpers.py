"""Jitted helpers of the zone kernel against twin.psychro, FAO-56 and brute-force integrals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin import psychro
from twin.physics import kernel as k


@pytest.mark.parametrize("t_c", np.linspace(-20.0, 50.0, 15))
def test_es_matches_psychro(t_c: float) -> None:
    assert k.es_pa(float(t_c)) == pytest.approx(
        1000.0 * psychro.saturation_vapour_pressure_kpa(float(t_c)), rel=1e-12
    )


def test_es_equals_psychro_scalar_and_array_over_0_50() -> None:
    # the kernel's jitted copy of eq. 1 (in Pa) against twin.psychro's scalar and array forms
    t = np.linspace(0.0, 50.0, 5001)
    got = np.array([k.es_pa(float(x)) for x in t])
    np.testing.assert_allclose(got, 1000.0 * psychro.saturation_vapour_pressure_kpa(t), rtol=1e-15)
    np.testing.assert_allclose(
        got, [1000.0 * psychro.saturation_vapour_pressure_kpa(float(x)) for x in t], rtol=1e-15)


def test_es_paper_point() -> None:
    # paper eq. 1 by hand at 24 degC: 0.61094 * exp(17.625*24/267.04) kPa
    assert k.es_pa(24.0) == pytest.approx(610.94 * math.exp(17.625 * 24.0 / 267.04), rel=1e-12)
    # tabulated saturation pressure of water at 25 degC: 3.1699 kPa (IAPWS-95); the AERK Magnus
    # form is 0.26 % low there (not the < 0.01 % the paper states), so the bound is 0.5 %
    assert k.es_pa(25.0) == pytest.approx(3169.9, rel=5e-3)


@pytest.mark.parametrize(
    ("t_c", "rh", "p_kpa"), [(20.0, 50.0, 101.325), (30.0, 80.0, 85.0), (5.0, 95.0, 101.325)]
)
def test_humidity_ratio_matches_psychro(t_c: float, rh: float, p_kpa: float) -> None:
    e = k.es_pa(t_c) * rh / 100.0
    w = k.humidity_ratio(e, p_kpa * 1000.0)
    assert w == pytest.approx(psychro.humidity_ratio_kg_per_kg(t_c, rh, p_kpa=p_kpa), rel=1e-9)
    assert k.vapour_pressure_from_w_pa(w, p_kpa * 1000.0) == pytest.approx(e, rel=1e-12)
    rh_back = psychro.rh_from_humidity_ratio(t_c, w, p_kpa=p_kpa)
    assert rh_back == pytest.approx(rh, rel=1e-9)


def test_penman_monteith_fao56_example_18() -> None:
    """FAO-56 Example 18 (Uccle, 6 July): ET0 = 3.9 mm/day.

    Inputs of the example: Delta = 0.122 kPa/C, gamma = 0.0666 kPa/C, u2 = 2.078 m/s,
    es - ea = 0.589 kPa, Rn = 13.28 MJ/m2/day, G = 0, T = 16.9 C. The reference crop has
    r_s = 70 s/m and r_a = 208/u2 (FAO-56 eqs. 4-5); rho*cp follows FAO-56 eq. 3 notes with
    P = 100.1 kPa (elevation 100 m) and the virtual temperature 1.01 (T + 273).
    """
    delta, gamma = 122.0, 66.6  # Pa/K
    rn = 13.28e6 / 86400.0  # W/m2
    r_a = 208.0 / 2.078
    rho = 100.1e3 / (1.01 * (16.9 + 273.0) * 287.0)
    cp = gamma * 0.622 * 2.45e6 / 100.1e3  # cp consistent with gamma (FAO-56 eq. 8)
    le = k.penman_monteith_w_m2(rn, 589.0, delta, gamma, rho * cp, r_a, 70.0)
    et0_mm_day = le / 2.45e6 * 86400.0
    # hand evaluation of FAO-56 eq. 6 with the same inputs gives 3.88 mm/day
    fao6 = (0.408 * 0.122 * 13.28 + 0.0666 * 900.0 / (16.9 + 273.0) * 2.078 * 0.589) / (
        0.122 + 0.0666 * (1.0 + 0.34 * 2.078)
    )
    assert fao6 == pytest.approx(3.88, abs=0.01)
    assert et0_mm_day == pytest.approx(fao6, rel=0.02)
    assert round(et0_mm_day, 1) == 3.9


def test_stanghellini_limits() -> None:
    # dark: r_min * 4.30/0.54; bright: tends to r_min
    assert k.stanghellini_rs_s_m(82.0, 0.0) == pytest.approx(82.0 * 4.30 / 0.54)
    assert k.stanghellini_rs_s_m(82.0, 1e6) == pytest.approx(82.0, rel=1e-4)
    assert k.stanghellini_rs_s_m(82.0, 100.0) == pytest.approx(82.0 * 104.30 / 100.54)


@pytest.mark.parametrize(("ppfd", "p_m", "lai"), [(500.0, 25.0, 3.0), (1500.0, 35.0, 5.0), (50.0, 10.0, 0.5)])
def test_acock_against_layered_canopy(ppfd: float, p_m: float, lai: float) -> None:
    """Brute force: 20 000 leaf layers, each a rectangular hyperbola at its Beer's-law light."""
    alpha, kx = 0.05, 0.7
    n = 20000
    dl = lai / n
    depth = (np.arange(n) + 0.5) * dl
    i_leaf = kx * ppfd * np.exp(-kx * depth)
    brute = float(np.sum(alpha * i_leaf * p_m / (alpha * i_leaf + p_m)) * dl)
    assert k.acock_canopy_gross_umol_m2_s(ppfd, p_m, alpha, kx, lai) == pytest.approx(brute, rel=1e-6)


def test_acock_zero_cases() -> None:
    assert k.acock_canopy_gross_umol_m2_s(0.0, 30.0, 0.05, 0.7, 3.0) == 0.0
    assert k.acock_canopy_gross_umol_m2_s(500.0, 0.0, 0.05, 0.7, 3.0) == 0.0
    # light-limited limit: alpha*I0*(1 - exp(-kL)) when P_m is huge
    assert k.acock_canopy_gross_umol_m2_s(100.0, 1e9, 0.05, 0.7, 3.0) == pytest.approx(
        0.05 * 100.0 * (1.0 - math.exp(-2.1)), rel=1e-6
    )


@pytest.mark.parametrize("x", [1e-9, 1e-5, 9e-5, 1.1e-4, 5e-4, 0.0011, 0.01, 0.3, 2.0, 40.0])
def test_phi_functions_against_high_precision(x: float) -> None:
    from fractions import Fraction

    # exp(-x) from its Taylor series in exact rationals (x is a binary float)
    fx = Fraction(x)
    term, e = Fraction(1), Fraction(1)
    for n in range(1, 200):
        term = term * (-fx) / n
        e += term
        if n > 5 and abs(term) < Fraction(1, 10**40):
            break
    p1 = float((1 - e) / fx)
    p2 = float((fx - 1 + e) / (fx * fx))
    assert k.phi1(x) == pytest.approx(p1, rel=1e-11)
    assert k.phi2(x) == pytest.approx(p2, rel=1e-9)
