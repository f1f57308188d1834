"""Tests of twin.psychro against independent references.

References used here, none of them computed by the module under test:
- IAPWS-IF97 saturation-pressure equation (region 4, eq. 30), implemented below from the
  published equation and first checked against the IF97 verification table;
- ASHRAE Handbook--Fundamentals 2017 ch. 1, Table 1 (standard atmosphere) and Table 3
  (saturation pressure of water) values;
- tabulated saturated vapour densities and the FAO-56 Annex 2 slope table;
- closed-form hand evaluations with the ``math`` module, round trips and brute force.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from twin import psychro as ps
from twin.errors import DomainError, TwinError

# --------------------------------------------------------------------------------------------
# Independent reference: IAPWS-IF97 region 4 saturation pressure (Wagner et al. 2000, eq. 30)
# --------------------------------------------------------------------------------------------

_IF97_N = (
    0.11670521452767e4,
    -0.72421316598045e6,
    -0.17073846940092e2,
    0.12020824702470e5,
    -0.32325550322333e7,
    0.14915108613530e2,
    -0.48232657361591e4,
    0.40511340542057e6,
    -0.23855557567849,
    0.65017534844798e3,
)


def if97_psat_kpa(t_c: float) -> float:
    """Saturation pressure of water [kPa] from IAPWS-IF97 eq. 30 (valid 0.01-373.9 degC)."""
    n1, n2, n3, n4, n5, n6, n7, n8, n9, n10 = _IF97_N
    t_k = t_c + 273.15
    th = t_k + n9 / (t_k - n10)
    a = th * th + n1 * th + n2
    b = n3 * th * th + n4 * th + n5
    c = n6 * th * th + n7 * th + n8
    return 1000.0 * (2.0 * c / (-b + math.sqrt(b * b - 4.0 * a * c))) ** 4


def magnus_kpa(t_c: float) -> float:
    """Paper eq. 1 evaluated by hand with the math module (closed form, not the module)."""
    return 0.61094 * math.exp(17.625 * t_c / (t_c + 243.04))


@pytest.mark.parametrize(
    ("t_k", "p_mpa"),
    [(300.0, 0.353658941e-2), (500.0, 0.263889776e1), (600.0, 0.123443146e2)],
)
def test_if97_reference_reproduces_its_verification_table(t_k: float, p_mpa: float) -> None:
    # IF97 Table 35: the reference implementation itself must be right before we trust it.
    assert if97_psat_kpa(t_k - 273.15) / 1000.0 == pytest.approx(p_mpa, rel=1e-8)


# --------------------------------------------------------------------------------------------
# Saturation vapour pressure (eq. 1)
# --------------------------------------------------------------------------------------------

# ASHRAE 2017 Fundamentals ch. 1 Table 3, saturation pressure over liquid water [kPa].
ASHRAE_TABLE3_KPA = {
    0.0: 0.6112,
    10.0: 1.2282,
    20.0: 2.3392,
    30.0: 4.2467,
    40.0: 7.3844,
    50.0: 12.3513,
}

# Documented maximum relative error of eq. 1 in 0-50 degC (docstring and docs): 0.25 %
# (measured 0.2533 % near 24 degC against IF97).
DOC_MAX_REL_ERR_0_50 = 0.0026


@pytest.mark.parametrize(("t_c", "p_kpa"), sorted(ASHRAE_TABLE3_KPA.items()))
def test_es_against_ashrae_table(t_c: float, p_kpa: float) -> None:
    got = ps.saturation_vapour_pressure_kpa(t_c)
    assert abs(got / p_kpa - 1.0) <= DOC_MAX_REL_ERR_0_50 + 5e-5  # + table rounding


def test_es_at_0c_close_to_tabulated() -> None:
    # 0.6112 kPa (ASHRAE Table 3 / IF97): eq. 1 is 0.045 % low at the ice point.
    assert ps.saturation_vapour_pressure_kpa(0.0) == pytest.approx(0.6112, rel=6e-4)


def test_es_at_100c_error_is_the_documented_few_percent() -> None:
    # Outside the accepted domain, so only with check=False. Steam tables: 101.418 kPa at
    # 100 degC (ITS-90); 101.325 kPa is the normal boiling pressure (boils at 99.97 degC).
    got = ps.saturation_vapour_pressure_kpa(100.0, check=False)
    assert if97_psat_kpa(100.0) == pytest.approx(101.418, abs=1e-3)
    rel = got / 101.418 - 1.0
    assert 0.025 < rel < 0.027  # documented: +2.6 %
    assert abs(got / 101.325 - 1.0) < 0.03
    with pytest.raises(DomainError):
        ps.saturation_vapour_pressure_kpa(100.0)


def test_es_error_band_against_if97_is_as_documented() -> None:
    t = np.linspace(0.01, 50.0, 501)
    ref = np.array([if97_psat_kpa(x) for x in t])
    rel = ps.saturation_vapour_pressure_kpa(t) / ref - 1.0
    assert np.max(np.abs(rel)) <= DOC_MAX_REL_ERR_0_50
    # The documented figure is tight: the paper's "< 0.01 %" does not hold.
    assert np.min(rel) < -0.0025
    assert ps.saturation_vapour_pressure_kpa(20.0) / if97_psat_kpa(20.0) - 1.0 == pytest.approx(
        -0.0025, abs=1e-4
    )
    # At the upper edge of the accepted domain the error is +0.39 %.
    assert ps.saturation_vapour_pressure_kpa(60.0) / if97_psat_kpa(60.0) - 1.0 == pytest.approx(
        0.0039, abs=1e-4
    )


def test_es_matches_hand_closed_form_on_whole_domain() -> None:
    t = np.linspace(-40.0, 60.0, 201)
    want = np.array([magnus_kpa(x) for x in t])
    np.testing.assert_allclose(ps.saturation_vapour_pressure_kpa(t), want, rtol=1e-14)


def test_es_strictly_increasing() -> None:
    t = np.linspace(-40.0, 60.0, 100_001)
    assert np.all(np.diff(ps.saturation_vapour_pressure_kpa(t)) > 0.0)


@settings(deadline=None)  # shared CI cores: no per-example timing
@given(
    st.floats(-40.0, 60.0, allow_nan=False),
    st.floats(-40.0, 60.0, allow_nan=False),
)
def test_es_monotone_property(a: float, b: float) -> None:
    lo, hi = min(a, b), max(a, b)
    assert ps.saturation_vapour_pressure_kpa(lo) <= ps.saturation_vapour_pressure_kpa(hi)


def test_derivative_against_central_difference() -> None:
    t = np.linspace(-39.0, 59.0, 99)
    h = 1e-4
    fd = (
        ps.saturation_vapour_pressure_kpa(t + h) - ps.saturation_vapour_pressure_kpa(t - h)
    ) / (2.0 * h)
    np.testing.assert_allclose(ps.d_saturation_vapour_pressure_kpa_per_k(t), fd, rtol=1e-7)


def test_derivative_against_fao56_slope_table() -> None:
    # FAO-56 Annex 2 Table 2.4: slope 0.189 kPa/K at 25 degC, 0.145 at 20 degC (own coefficients).
    assert ps.d_saturation_vapour_pressure_kpa_per_k(25.0) == pytest.approx(0.189, abs=1.5e-3)
    assert ps.d_saturation_vapour_pressure_kpa_per_k(20.0) == pytest.approx(0.145, abs=1.5e-3)


def test_vapour_pressure_is_es_times_rh() -> None:
    assert ps.vapour_pressure_kpa(20.0, 100.0) == pytest.approx(magnus_kpa(20.0), rel=1e-14)
    assert ps.vapour_pressure_kpa(20.0, 37.5) == pytest.approx(0.375 * magnus_kpa(20.0), rel=1e-14)
    assert ps.vapour_pressure_kpa(20.0, 0.0) == 0.0


# --------------------------------------------------------------------------------------------
# VPD (paper eqs. 2, 3, 5)
# --------------------------------------------------------------------------------------------


def test_paper_example_point_equations_win_over_text() -> None:
    # Case study 1: 24 degC / 55 % RH versus "25.5 degC with 52 %". Closed form by hand.
    vpd_24 = magnus_kpa(24.0) * (1.0 - 0.55)
    rh_25_5 = 100.0 * (1.0 - vpd_24 / magnus_kpa(25.5))
    assert ps.vpd_air_kpa(24.0, 55.0) == pytest.approx(vpd_24, rel=1e-13)
    assert vpd_24 == pytest.approx(1.340, abs=1e-3)
    assert rh_25_5 == pytest.approx(58.86, abs=0.01)
    assert ps.rh_for_vpd(25.5, vpd_24) == pytest.approx(rh_25_5, rel=1e-12)
    assert ps.vpd_air_kpa(25.5, rh_25_5) == pytest.approx(vpd_24, rel=1e-12)
    # The paper's text (52 %) gives a VPD 0.22 kPa higher, not "the same target VPD".
    assert ps.vpd_air_kpa(25.5, 52.0) - vpd_24 == pytest.approx(0.224, abs=2e-3)


@settings(deadline=None)  # shared CI cores: no per-example timing
@given(
    st.floats(-40.0, 60.0, allow_nan=False),
    st.floats(0.0, 100.0, allow_nan=False),
)
def test_leaf_vpd_equals_air_vpd_at_equal_temperature(t: float, rh: float) -> None:
    assert ps.vpd_leaf_kpa(t, t, rh) == pytest.approx(ps.vpd_air_kpa(t, rh), rel=1e-12, abs=1e-15)


def test_leaf_vpd_zero_at_dew_point_and_negative_below() -> None:
    td = ps.dew_point_c(25.0, 70.0)
    assert ps.vpd_leaf_kpa(td, 25.0, 70.0) == pytest.approx(0.0, abs=1e-12)
    assert ps.vpd_leaf_kpa(td - 1.0, 25.0, 70.0) < 0.0
    # hand: warmer leaf adds e_s(T_leaf) - e_s(T_air)
    want = magnus_kpa(27.0) - magnus_kpa(25.0) * 0.70
    assert ps.vpd_leaf_kpa(27.0, 25.0, 70.0) == pytest.approx(want, rel=1e-13)


def test_canopy_vpd_is_mean_of_point_vpds_brute_force() -> None:
    rng = np.random.default_rng(7)
    t_leaf = rng.uniform(18.0, 30.0, size=(5, 8))
    t_air = rng.uniform(20.0, 28.0, size=(5, 1))
    rh = rng.uniform(40.0, 90.0, size=(5, 1))
    got = ps.vpd_canopy_kpa(t_leaf, t_air, rh)
    assert got.shape == (5,)
    for i in range(5):
        pts = [
            magnus_kpa(float(t_leaf[i, j])) - magnus_kpa(float(t_air[i, 0])) * float(rh[i, 0]) / 100
            for j in range(8)
        ]
        assert got[i] == pytest.approx(sum(pts) / len(pts), rel=1e-12)
    got0 = ps.vpd_canopy_kpa(t_leaf.T, t_air.T, rh.T, axis=0)
    np.testing.assert_allclose(got0, got, rtol=1e-14)


def test_canopy_vpd_not_below_vpd_of_mean_leaf_temperature() -> None:
    # Jensen: e_s is convex, so mean of e_s(T_i) >= e_s(mean T_i).
    t_leaf = np.array([18.0, 22.0, 26.0, 30.0])
    mean_of_vpd = ps.vpd_canopy_kpa(t_leaf, 24.0, 60.0)
    vpd_of_mean = ps.vpd_leaf_kpa(float(np.mean(t_leaf)), 24.0, 60.0)
    assert mean_of_vpd > vpd_of_mean


def test_canopy_vpd_needs_point_axis() -> None:
    with pytest.raises(DomainError, match="canopy-point axis"):
        ps.vpd_canopy_kpa(20.0, 20.0, 50.0)
    with pytest.raises(DomainError, match="found 0"):
        ps.vpd_canopy_kpa(np.zeros((3, 0)), 20.0, 50.0)


@settings(deadline=None)  # shared CI cores: no per-example timing
@given(
    st.floats(-40.0, 60.0, allow_nan=False),
    st.floats(0.0, 1.0, allow_nan=False),
)
def test_rh_for_vpd_solutions_lie_on_vpd_curve(t: float, frac: float) -> None:
    vpd = frac * magnus_kpa(t)
    rh = ps.rh_for_vpd(t, vpd)
    assert 0.0 - 1e-9 <= rh <= 100.0 + 1e-9
    assert ps.vpd_air_kpa(t, min(max(rh, 0.0), 100.0)) == pytest.approx(vpd, rel=1e-9, abs=1e-12)


@settings(deadline=None)  # shared CI cores: no per-example timing
@given(
    st.floats(-40.0, 60.0, allow_nan=False),
    st.floats(0.0, 100.0, allow_nan=False),
)
def test_vpd_air_rh_for_vpd_round_trip(t: float, rh: float) -> None:
    assert ps.rh_for_vpd(t, ps.vpd_air_kpa(t, rh)) == pytest.approx(rh, abs=1e-9)


def test_rh_for_vpd_end_points_and_infeasible() -> None:
    assert ps.rh_for_vpd(20.0, 0.0) == 100.0
    assert ps.rh_for_vpd(20.0, magnus_kpa(20.0)) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(DomainError) as err:
        ps.rh_for_vpd(np.array([20.0, 20.0, 10.0]), np.array([1.0, 2.0, 1.3]))
    msg = str(err.value)
    assert "vpd_kpa" in msg and "e_s" in msg and "1.3" in msg and "index 2" in msg
    msg_neg = r"vpd_kpa must be finite and in \[0, inf\) kPa; found -0.1"
    with pytest.raises(DomainError, match=msg_neg):
        ps.rh_for_vpd(20.0, -0.1)


def test_vpd_sensitivities_against_finite_differences() -> None:
    t = np.array([20.0, 25.0, 30.0])
    rh = np.array([50.0, 60.0, 70.0])
    d_t, d_rh = ps.vpd_air_sensitivities(t, rh)
    h = 1e-4
    fd_t = (ps.vpd_air_kpa(t + h, rh) - ps.vpd_air_kpa(t - h, rh)) / (2 * h)
    fd_rh = (ps.vpd_air_kpa(t, rh + h) - ps.vpd_air_kpa(t, rh - h)) / (2 * h)
    np.testing.assert_allclose(d_t, fd_t, rtol=1e-7)
    np.testing.assert_allclose(d_rh, fd_rh, rtol=1e-7)
    d_t_s, d_rh_s = ps.vpd_air_sensitivities(25.0, np.array([40.0, 60.0]))
    assert d_t_s.shape == d_rh_s.shape == (2,)


def test_paper_sensitivity_claim_holds_only_for_mid_rh() -> None:
    # Ratio |dVPD/dT| / |dVPD/dRH| (per K vs per %RH) = 100 (1 - RH/100) B C / (T + C)^2.
    t = np.linspace(20.0, 30.0, 21)
    for rh, lo, hi in [(60.0, 2.0, 3.0), (80.0, 1.0, 1.3), (40.0, 3.4, 3.8)]:
        d_t, d_rh = ps.vpd_air_sensitivities(t, rh)
        ratio = -d_t / d_rh
        hand = 100.0 * (1.0 - rh / 100.0) * 17.625 * 243.04 / (t + 243.04) ** 2
        np.testing.assert_allclose(ratio, hand, rtol=1e-12)
        assert lo <= ratio.min() and ratio.max() <= hi


# --------------------------------------------------------------------------------------------
# Dew point, humidity ratio, absolute humidity, enthalpy, pressure
# --------------------------------------------------------------------------------------------


@settings(deadline=None)  # shared CI cores: no per-example timing
@given(
    st.floats(-40.0, 60.0, allow_nan=False),
    st.floats(0.5, 100.0, allow_nan=False),
)
def test_dew_point_round_trips_through_es(t: float, rh: float) -> None:
    td = ps.dew_point_c(t, rh)
    assert td <= t + 1e-9
    assert ps.saturation_vapour_pressure_kpa(td, check=False) == pytest.approx(
        magnus_kpa(t) * rh / 100.0, rel=1e-11
    )


def test_dew_point_against_if97() -> None:
    # True dew point: solve p_s,IF97(Td) = RH p_s,IF97(T). Eq. 1's error largely cancels.
    for t, rh in [(20.0, 50.0), (25.0, 80.0), (30.0, 30.0), (10.0, 90.0)]:
        target = rh / 100.0 * if97_psat_kpa(t)
        td_ref = brentq(lambda x, target=target: if97_psat_kpa(x) - target, 0.01, t)
        assert ps.dew_point_c(t, rh) == pytest.approx(td_ref, abs=0.05)
    assert ps.dew_point_c(25.0, 100.0) == pytest.approx(25.0, abs=1e-12)


def test_dew_point_of_dry_air_is_a_domain_error() -> None:
    with pytest.raises(DomainError, match=r"rh_pct must be finite and in \(0, 100\] %; found 0"):
        ps.dew_point_c(20.0, 0.0)


def test_humidity_ratio_hand_point_and_pressure_dependence() -> None:
    # ASHRAE 2017 ch.1 eq. 20 with the Table 3 pressure at 20 degC (2.3392 kPa):
    w_table = 0.621945 * 2.3392 / (101.325 - 2.3392)
    # e_s error (0.25 %) amplified by p/(p - e) = 1.024
    assert ps.humidity_ratio_kg_per_kg(20.0, 100.0) == pytest.approx(w_table, rel=0.003)
    # hand, with eq. 1's own e: 50 % at 25 degC and 84.556 kPa (1500 m)
    e = 0.5 * magnus_kpa(25.0)
    assert ps.humidity_ratio_kg_per_kg(25.0, 50.0, p_kpa=84.556) == pytest.approx(
        0.621945 * e / (84.556 - e), rel=1e-13
    )
    w_sea = ps.humidity_ratio_kg_per_kg(25.0, 50.0)
    assert ps.humidity_ratio_kg_per_kg(25.0, 50.0, p_kpa=84.556) > w_sea
    assert ps.humidity_ratio_kg_per_kg(25.0, 0.0) == 0.0


@settings(deadline=None)  # shared CI cores: no per-example timing
@given(
    st.floats(-40.0, 60.0, allow_nan=False),
    st.floats(0.0, 100.0, allow_nan=False),
    st.floats(60.0, 110.0, allow_nan=False),
)
def test_humidity_ratio_rh_round_trip(t: float, rh: float, p: float) -> None:
    w = ps.humidity_ratio_kg_per_kg(t, rh, p_kpa=p)
    assert ps.rh_from_humidity_ratio(t, w, p_kpa=p) == pytest.approx(rh, abs=1e-9)


def test_rh_from_humidity_ratio_rejects_supersaturation() -> None:
    w_sat = ps.humidity_ratio_kg_per_kg(20.0, 100.0)
    assert ps.rh_from_humidity_ratio(20.0, w_sat) == pytest.approx(100.0, abs=1e-9)
    with pytest.raises(DomainError) as err:
        ps.rh_from_humidity_ratio(np.array([20.0, 20.0]), np.array([0.005, 0.02]))
    msg = str(err.value)
    assert "w_kg_per_kg" in msg and "saturation" in msg and "0.02" in msg and "index 1" in msg
    assert ps.rh_from_humidity_ratio(20.0, 0.02, check=False) > 100.0


def test_humidity_ratio_needs_pressure_above_vapour_pressure() -> None:
    msg_e = r"p_kpa must exceed the vapour pressure e_a; found p_kpa=10 kPa"
    with pytest.raises(DomainError, match=msg_e):
        ps.humidity_ratio_kg_per_kg(50.0, 100.0, p_kpa=10.0)
    with pytest.raises(DomainError, match=r"p_kpa must be finite and in \(0, inf\) kPa; found 0"):
        ps.humidity_ratio_kg_per_kg(20.0, 50.0, p_kpa=0.0)
    with pytest.raises(DomainError, match=r"p_kpa .* found -1 at index 1"):
        ps.rh_from_humidity_ratio(20.0, 0.01, p_kpa=np.array([100.0, -1.0]))


@pytest.mark.parametrize(
    ("t_c", "rho_g_m3"), [(10.0, 9.40), (20.0, 17.30), (30.0, 30.38), (40.0, 51.1)]
)
def test_absolute_humidity_against_saturated_vapour_density_table(
    t_c: float, rho_g_m3: float
) -> None:
    # Saturated water-vapour density [g/m^3] (CRC Handbook / steam-table based tables).
    assert 1000.0 * ps.absolute_humidity_kg_m3(t_c, 100.0) == pytest.approx(rho_g_m3, rel=0.004)


def test_absolute_humidity_hand_point() -> None:
    e_pa = 1000.0 * 0.4 * magnus_kpa(22.0)
    want = e_pa / (461.5 * 295.15)
    assert ps.absolute_humidity_kg_m3(22.0, 40.0) == pytest.approx(want, rel=1e-13)


def test_enthalpy_hand_points() -> None:
    # 1.006*25 + 0.01*(2501 + 1.86*25) = 25.15 + 25.475
    assert ps.enthalpy_moist_air_kj_per_kg(25.0, 0.01) == pytest.approx(50.625, abs=1e-12)
    assert ps.enthalpy_moist_air_kj_per_kg(0.0, 0.0) == 0.0
    # -10 degC, W=0.001: -10.06 + 0.001*(2501 - 18.6) = -7.5776
    assert ps.enthalpy_moist_air_kj_per_kg(-10.0, 0.001) == pytest.approx(-7.5776, abs=1e-12)
    # ASHRAE 2017 Table 2, saturated air at 20 degC: W_s = 0.014758, h_s = 57.555 kJ/kg.
    assert ps.enthalpy_moist_air_kj_per_kg(20.0, 0.014758) == pytest.approx(57.555, rel=1e-3)


@pytest.mark.parametrize(
    ("z_m", "p_kpa"),
    [
        (-500.0, 107.478),
        (0.0, 101.325),
        (1000.0, 89.875),
        (1500.0, 84.556),
        (3000.0, 70.108),
        (5000.0, 54.020),
    ],
)
def test_pressure_against_ashrae_table1(z_m: float, p_kpa: float) -> None:
    assert ps.atmospheric_pressure_kpa(z_m) == pytest.approx(p_kpa, abs=1.5e-3)


def test_pressure_against_isa_first_principles() -> None:
    # ISA troposphere from physical constants: g0 M / (R* L) with g0 = 9.80665 m/s^2,
    # M = 0.0289644 kg/mol, R* = 8.3144598 J/(mol K), L = 0.0065 K/m, T0 = 288.15 K.
    z = np.array([-400.0, 250.0, 2600.0, 8000.0])
    expo = 9.80665 * 0.0289644 / (8.3144598 * 0.0065)
    want = 101.325 * (1.0 - 0.0065 * z / 288.15) ** expo
    # ASHRAE rounds the coefficients to 2.25577e-5 and 5.2559 (first principles: 5.25588).
    np.testing.assert_allclose(ps.atmospheric_pressure_kpa(z), want, rtol=5e-5)


# --------------------------------------------------------------------------------------------
# Domain validation, check=False, types and broadcasting
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("call", "pattern"),
    [
        (
            lambda: ps.saturation_vapour_pressure_kpa(-41.0),
            r"t_c must be finite and in \[-40, 60\] degC.*found -41$",
        ),
        (
            lambda: ps.saturation_vapour_pressure_kpa(np.array([20.0, 61.0, 70.0])),
            r"t_c .*found 61 at index 1$",
        ),
        (
            lambda: ps.d_saturation_vapour_pressure_kpa_per_k(np.array([[1.0, np.nan]])),
            r"t_c .*found nan at index \(0, 1\)$",
        ),
        (
            lambda: ps.vapour_pressure_kpa(20.0, 100.5),
            r"rh_pct must be finite and in \[0, 100\] %; found 100.5$",
        ),
        (lambda: ps.vpd_air_kpa(np.inf, 50.0), r"t_air_c .*found inf$"),
        (lambda: ps.vpd_air_kpa(20.0, [10.0, -1.0]), r"rh_pct .*found -1 at index 1$"),
        (lambda: ps.vpd_leaf_kpa(65.0, 20.0, 50.0), r"t_leaf_c .*\[-40, 60\] degC.*found 65$"),
        (lambda: ps.vpd_leaf_kpa(20.0, -50.0, 50.0), r"t_air_c .*found -50$"),
        (lambda: ps.vpd_leaf_kpa(20.0, 20.0, np.nan), r"rh_pct .*found nan$"),
        (lambda: ps.vpd_canopy_kpa([20.0, 99.0], 20.0, 50.0), r"t_leaf_c .*found 99 at index 1$"),
        (lambda: ps.vpd_air_sensitivities(20.0, 120.0), r"rh_pct .*found 120$"),
        (lambda: ps.rh_for_vpd(np.nan, 1.0), r"t_c .*found nan$"),
        (lambda: ps.dew_point_c(20.0, [50.0, -3.0]), r"rh_pct .*\(0, 100\].*found -3 at index 1$"),
        (lambda: ps.humidity_ratio_kg_per_kg(80.0, 50.0), r"t_c .*found 80$"),
        (
            lambda: ps.rh_from_humidity_ratio(20.0, -0.001),
            r"w_kg_per_kg must be finite and in \[0, inf\) kg/kg; found -0.001$",
        ),
        (lambda: ps.absolute_humidity_kg_m3(20.0, 101.0), r"rh_pct .*found 101$"),
        (lambda: ps.enthalpy_moist_air_kj_per_kg(20.0, np.nan), r"w_kg_per_kg .*found nan$"),
        (
            lambda: ps.atmospheric_pressure_kpa(12000.0),
            r"elevation_m must be finite and in \[-500, 11000\] m; found 12000$",
        ),
        (
            lambda: ps.atmospheric_pressure_kpa(np.array([0.0, -600.0])),
            r"elevation_m .*found -600 at index 1$",
        ),
    ],
)
def test_domain_errors_name_argument_range_and_value(call, pattern: str) -> None:
    with pytest.raises(DomainError, match=pattern) as err:
        call()
    assert isinstance(err.value, TwinError) and isinstance(err.value, ValueError)


def test_check_false_skips_validation() -> None:
    want = 0.5 * magnus_kpa(70.0)
    assert ps.vpd_air_kpa(70.0, 50.0, check=False) == pytest.approx(want, rel=1e-14)
    assert ps.atmospheric_pressure_kpa(12000.0, check=False) < ps.atmospheric_pressure_kpa(11000.0)
    assert ps.rh_for_vpd(20.0, 3.0, check=False) < 0.0


def test_scalar_in_float_out_and_broadcasting() -> None:
    assert type(ps.vpd_air_kpa(20.0, 50.0)) is float
    assert type(ps.vpd_air_kpa(np.float32(20.0), 50)) is float
    out = ps.vpd_air_kpa(np.array([[20.0], [25.0]]), np.array([40.0, 50.0, 60.0]))
    assert isinstance(out, np.ndarray) and out.shape == (2, 3)
    assert out[1, 2] == pytest.approx(magnus_kpa(25.0) * 0.4, rel=1e-14)
    assert ps.saturation_vapour_pressure_kpa(np.array([])).shape == (0,)


def test_validation_scales_to_large_arrays() -> None:
    # One million values validate and evaluate; an offending value deep inside is reported.
    t = np.full(1_000_000, 22.0)
    rh = np.full(1_000_000, 60.0)
    out = ps.vpd_air_kpa(t, rh)
    assert out.shape == (1_000_000,) and out[-1] == pytest.approx(magnus_kpa(22.0) * 0.4, rel=1e-14)
    t[765_432] = 61.5
    with pytest.raises(DomainError, match=r"found 61.5 at index 765432$"):
        ps.vpd_air_kpa(t, rh)


@settings(max_examples=50, deadline=None)
@given(st.floats(-40.0, 60.0, allow_nan=False), st.floats(0.0, 100.0, allow_nan=False))
def test_vpd_air_bounds(t: float, rh: float) -> None:
    v = ps.vpd_air_kpa(t, rh)
    assert 0.0 <= v <= magnus_kpa(t) * (1 + 1e-14)
