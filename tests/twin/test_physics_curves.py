"""HVAC capacity and COP from the spec's biquadratic curves, against the spec's own evaluation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from twin.errors import SpecError
from twin.physics import ZoneParams, ZoneWeather, initial_state, simulate
from twin.physics.facility import params_from_facility
from twin.physics.kernel import biquadratic, wet_bulb_c
from twin.physics.params import CURVE_TERMS
from twin.spec import load_facility
from twin.spec.load import DATA_DIR

DT = 10.0
HVAC = ("heat_pump", "rooftop_unit", "split", "chilled_water")
P_ATM = 101325.0


def es_pa(t: float) -> float:
    return 610.94 * np.exp(17.625 * t / (t + 243.04))  # paper eq. 1


def w_of(t: float, rh: float, p: float) -> float:
    e = rh / 100.0 * es_pa(t)
    return 0.621945 * e / (p - e)


def wet_bulb_bisect(t: float, w: float, p: float) -> float:
    """Reference wet-bulb by bisection of ASHRAE 2017 ch. 1 eq. 33 (independent of the kernel)."""
    lo, hi = -40.0, t
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        ws = 0.621945 * es_pa(mid) / (p - es_pa(mid))
        w_mid = (((2501.0 - 2.326 * mid) * ws - 1.006 * (t - mid))
                 / (2501.0 + 1.86 * t - 4.186 * mid))
        if w_mid > w:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def test_kernel_biquadratic_matches_spec_curve_including_clipping() -> None:
    fac = load_facility(Path(DATA_DIR) / "small-indoor-farm.toml")
    unit = next(e for e in fac.zones[1].equipment if e.type in HVAC)
    rng = np.random.default_rng(0)
    for curve in (unit.cooling_capacity_ft, unit.cooling_eir_ft, unit.heating_capacity_ft,
                  unit.heating_eir_ft):
        coef = np.array([float(getattr(curve, t)) for t in CURVE_TERMS])
        for x, y in rng.uniform(-70.0, 90.0, (25, 2)):
            ref = float(curve(x, y))
            assert biquadratic(coef, x, y) == pytest.approx(ref, rel=1e-13, abs=1e-13)


@pytest.mark.parametrize("t,rh", [(26.7, 50.0), (30.0, 20.0), (12.0, 90.0), (35.0, 70.0)])
def test_wet_bulb_solves_the_psychrometric_equation(t: float, rh: float) -> None:
    w = w_of(t, rh, P_ATM)
    assert wet_bulb_c(t, w, P_ATM) == pytest.approx(wet_bulb_bisect(t, w, P_ATM), abs=1e-8)


def test_wet_bulb_reference_points() -> None:
    # saturated air: wet-bulb = dry-bulb
    assert wet_bulb_c(20.0, w_of(20.0, 100.0, P_ATM), P_ATM) == pytest.approx(20.0, abs=1e-7)
    # AHRI 210/240 indoor rating point 26.7 degC db / 19.4 degC wb at sea level has W ~ 0.0111
    # kg/kg (ASHRAE psychrometric chart No. 1); the wet-bulb from that W is 19.4 +- 0.1 degC
    assert wet_bulb_c(26.7, 0.0111, P_ATM) == pytest.approx(19.4, abs=0.1)


def _zone(fp: object, idx: int) -> ZoneParams:
    return ZoneParams(1, **{k: np.asarray(v)[..., idx] for k, v in fp.params.as_dict().items()})


def _one_step(p: ZoneParams, *, t_air: float, rh: float, t_out: float, channel: int) -> dict:
    act = np.zeros((1, 1, 10))
    act[0, 0, channel] = 1.0
    w = ZoneWeather.constant(n_steps=1, n_zones=1, t_out_c=t_out, rh_out_pct=40.0)
    s0 = initial_state(p, t_air_c=t_air, rh_pct=rh)
    return simulate(p, w, act, state=s0).flows


@pytest.mark.parametrize("t_air,rh,t_out", [(26.7, 50.0, 35.0), (26.7, 50.0, 25.0),
                                             (30.0, 60.0, 45.0), (24.0, 70.0, 15.0)])
def test_cooling_capacity_and_cop_follow_the_spec_curves(t_air: float, rh: float,
                                                         t_out: float) -> None:
    fac = load_facility(Path(DATA_DIR) / "small-indoor-farm.toml")
    fp = params_from_facility(fac)
    zi = 1  # grow-a: four split heat pumps
    p = _zone(fp, zi)
    units = [e for e in fac.zones[zi].equipment if e.type in HVAC]
    p_atm = float(p.p_atm_pa[0])
    # the kernel's state humidity comes from twin.psychro; take it back for the reference
    w0 = float(initial_state(p, t_air_c=t_air, rh_pct=rh)[0, 0, 2])
    twb = wet_bulb_bisect(t_air, w0, p_atm)
    cap = sum(float(e.cooling_capacity_w(t_in_wb_c=twb, t_out_c=t_out)) for e in units)
    el = sum(float(e.cooling_capacity_w(t_in_wb_c=twb, t_out_c=t_out))
             / float(e.cooling_cop(t_in_wb_c=twb, t_out_c=t_out)) for e in units)
    f = _one_step(p, t_air=t_air, rh=rh, t_out=t_out, channel=1)
    assert f["cool_limited_s"][0, 0] == 0.0
    assert f["q_cooling_total_j"][0, 0] / DT == pytest.approx(cap, rel=1e-7)
    assert f["el_cooling_j"][0, 0] / DT == pytest.approx(el, rel=1e-7)
    # and the linear model (the former default) gives a different number off the rating point
    lin = _zone(params_from_facility(fac, hvac_model="linear"), zi)
    f_lin = _one_step(lin, t_air=t_air, rh=rh, t_out=t_out, channel=1)
    assert f_lin["el_cooling_j"][0, 0] != pytest.approx(f["el_cooling_j"][0, 0], rel=1e-3)


@pytest.mark.parametrize("t_air,t_out", [(20.0, 8.33), (20.0, -5.0), (15.0, -15.0),
                                         (22.0, 15.0), (20.0, -25.0)])
def test_heat_pump_heating_follows_the_spec_curves_and_cut_out(t_air: float, t_out: float) -> None:
    fac = load_facility(Path(DATA_DIR) / "small-indoor-farm.toml")
    fp = params_from_facility(fac)
    zi = 1
    p = _zone(fp, zi)
    units = [e for e in fac.zones[zi].equipment if e.type in HVAC]
    cap = sum(float(e.heating_capacity_w(t_in_c=t_air, t_out_c=t_out)) for e in units)
    el = sum(float(e.heating_capacity_w(t_in_c=t_air, t_out_c=t_out))
             / float(e.heating_cop(t_in_c=t_air, t_out_c=t_out)) for e in units)
    f = _one_step(p, t_air=t_air, rh=50.0, t_out=t_out, channel=0)
    assert f["heat_limited_s"][0, 0] == 0.0
    assert f["q_heating_j"][0, 0] / DT == pytest.approx(cap, rel=1e-12, abs=1e-9)
    assert f["el_heating_j"][0, 0] / DT == pytest.approx(el, rel=1e-12, abs=1e-9)
    if t_out < min(e.min_outdoor_heating_c for e in units):
        assert cap == 0.0


def test_hot_water_heating_uses_its_efficiency_as_fuel() -> None:
    """Illinois flower rooms: chilled-water AHU with a hot-water coil -> fuel = Q / efficiency."""
    fac = load_facility(Path(DATA_DIR) / "illinois-continental-120k.toml")
    p = _zone(params_from_facility(fac), 0)
    unit = next(e for e in fac.zones[0].equipment if e.type in HVAC)
    f = _one_step(p, t_air=18.0, rh=50.0, t_out=-10.0, channel=0)
    q = float(unit.heating_capacity_w(t_in_c=18.0, t_out_c=-10.0))
    assert f["q_heating_j"][0, 0] / DT == pytest.approx(q, rel=1e-12)
    cop = float(unit.heating_cop(t_in_c=18.0, t_out_c=-10.0))
    assert f["fuel_heating_j"][0, 0] / DT == pytest.approx(q / cop, rel=1e-12)
    assert f["el_heating_j"][0, 0] == 0.0


def test_curve_ranges_and_mode_are_validated() -> None:
    with pytest.raises(SpecError, match="cc_x_min_c"):
        ZoneParams(1, cc_x_min_c=30.0, cc_x_max_c=20.0)
    with pytest.raises(SpecError, match="hvac_curves"):
        ZoneParams(1, hvac_curves=0.5)
    fac = load_facility(Path(DATA_DIR) / "small-indoor-farm.toml")
    with pytest.raises(SpecError, match="hvac_model"):
        params_from_facility(fac, hvac_model="cubic")  # type: ignore[arg-type]


def test_tracked_wet_bulb_keeps_cooling_on_the_curve_over_a_run() -> None:
    """Over 2 h of cooling with humidification and changing weather, the kernel's tracked
    wet-bulb (one Newton iteration per step) gives the spec's capacity at every step: the
    accumulated coil heat equals the sum of the curve at each recorded start-of-step state."""
    fac = load_facility(Path(DATA_DIR) / "small-indoor-farm.toml")
    zi = 1
    p = _zone(params_from_facility(fac), zi)
    units = [e for e in fac.zones[zi].equipment if e.type in HVAC]
    n = 720
    t_out = 30.0 + 8.0 * np.sin(np.arange(n) / 60.0)
    w = ZoneWeather(t_out, np.full(n, 40.0), np.full(n, 2.0), np.zeros((n, 1)))
    act = np.zeros((n // 30, 1, 10))
    act[:, 0, 1] = np.linspace(0.1, 0.4, n // 30)  # cooling
    act[:, 0, 3] = 1.0  # humidifier (moves W and the wet-bulb)
    act[:, 0, 5] = 1.0  # lights (move T)
    s0 = initial_state(p, t_air_c=28.0, rh_pct=55.0)
    res = simulate(p, w, act, state=s0, hold_steps=30)
    assert res.flows["cool_limited_s"][0, 0] == 0.0
    p_atm = float(p.p_atm_pa[0])
    ta = np.concatenate([[s0[0, 0, 0]], res["t_air_c"][0, :-1, 0]])
    wa = np.concatenate([[s0[0, 0, 2]], res["w_kg_kg"][0, :-1, 0]])
    frac = np.repeat(act[:, 0, 1], 30)
    ref = 0.0
    for k in range(n):
        twb = wet_bulb_bisect(float(ta[k]), float(wa[k]), p_atm)
        ref += frac[k] * DT * sum(float(e.cooling_capacity_w(t_in_wb_c=twb, t_out_c=t_out[k]))
                                  for e in units)
    assert np.ptp(ta) > 1.0  # the state did move
    # tracking error <= ~1e-5 K per step here; curve slopes < 0.05 /K -> < 1e-6 relative
    assert res.flows["q_cooling_total_j"][0, 0] == pytest.approx(ref, rel=1e-6)
    # a wrong wet-bulb (the dry-bulb, clipped by the curve's x range) is 500x the tolerance off
    twb_dry = sum(frac[k] * DT * sum(float(e.cooling_capacity_w(t_in_wb_c=ta[k], t_out_c=t_out[k]))
                                     for e in units) for k in range(n))
    assert abs(twb_dry / ref - 1.0) > 1e-4
