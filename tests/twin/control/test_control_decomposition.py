"""Energy-optimal VPD decomposition (eqs. 6-9) against a brute-force grid, and CascadeVPD."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.control.decomposition import (
    CascadeVPD,
    EnergyCoefficients,
    InfeasibleVPDError,
    energy_cost,
    solve_decomposition,
    t_for_rh_star,
)
from twin.errors import DomainError


def es_ref(t: np.ndarray) -> np.ndarray:
    """Paper eq. (1), written out here independently of twin.psychro [kPa]."""
    return 0.61094 * np.exp(17.625 * t / (t + 243.04))


def grid_solve(*, vpd, t_cur, rh_cur, t_min, t_max, rh_min, rh_max, a, offsets=(0.0,), n=50_001):
    t = np.linspace(t_min, t_max, n)
    es_leaf = np.mean([es_ref(t + d) for d in offsets], axis=0)
    rh = 100.0 * (es_leaf - vpd) / es_ref(t)
    ok = (rh >= rh_min) & (rh <= rh_max)
    cost = (a.heat * np.maximum(t - t_cur, 0) + a.cool * np.maximum(t_cur - t, 0)
            + a.dehum * np.maximum(rh_cur - rh, 0) + a.hum * np.maximum(rh - rh_cur, 0))
    if not ok.any():
        return None
    i = int(np.argmin(np.where(ok, cost, np.inf)))
    return t[i], rh[i], cost[i]


def _instance(rng: np.random.Generator) -> dict:
    t_min = rng.uniform(10, 25)
    rh_min = rng.uniform(20, 60)
    alphas = rng.uniform(0, 5, size=4) * (rng.random(4) < 0.85)
    return dict(
        vpd=rng.uniform(0.3, 2.0), t_cur=rng.uniform(8, 38), rh_cur=rng.uniform(25, 98),
        t_min=t_min, t_max=t_min + rng.uniform(0.5, 15), rh_min=rh_min,
        rh_max=rh_min + rng.uniform(5, 40),
        a=EnergyCoefficients(heat=alphas[0], cool=alphas[1], dehum=alphas[2], hum=alphas[3]),
    )


def _solve(inst: dict, offsets=(0.0,)):
    return solve_decomposition(
        vpd_target_kpa=inst["vpd"], t_cur_c=inst["t_cur"], rh_cur_pct=inst["rh_cur"],
        t_min_c=inst["t_min"], t_max_c=inst["t_max"], rh_min_pct=inst["rh_min"],
        rh_max_pct=inst["rh_max"], alpha=inst["a"], leaf_offsets_k=offsets,
    )


def _check_against_grid(inst: dict, offsets=(0.0,)) -> bool:
    ref = grid_solve(**inst, offsets=offsets)
    try:
        res = _solve(inst, offsets)
    except InfeasibleVPDError:
        # the grid must find nothing either (it samples the same interval densely)
        assert ref is None
        return False
    # the solver point is feasible ...
    assert inst["t_min"] - 1e-9 <= res.t_c <= inst["t_max"] + 1e-9
    assert inst["rh_min"] - 1e-6 <= res.rh_pct <= inst["rh_max"] + 1e-6
    es_leaf = float(np.mean([es_ref(np.asarray(res.t_c + d)) for d in offsets]))
    vpd = es_leaf - float(es_ref(np.asarray(res.t_c))) * res.rh_pct / 100.0
    assert vpd == pytest.approx(inst["vpd"], abs=1e-9)
    # ... its cost is what eq. (6) says ...
    assert res.cost == pytest.approx(energy_cost(res.t_c, res.rh_pct, t_cur_c=inst["t_cur"],
                                                 rh_cur_pct=inst["rh_cur"], alpha=inst["a"]))
    # ... and no grid point beats it
    if ref is not None:
        assert res.cost <= ref[2] + 1e-9
        # and the grid comes close to it (the grid spacing bounds the gap)
        # |dE/dT| <= 5 + 5 * 12 %/K here; the nearest grid point is within one spacing
        slope = 5.0 + 5.0 * 12.0
        assert ref[2] - res.cost <= slope * (inst["t_max"] - inst["t_min"]) / 5e4 + 1e-9
    return True


def test_random_instances_air_mode() -> None:
    rng = np.random.default_rng(20261214)
    feasible = sum(_check_against_grid(_instance(rng)) for _ in range(200))
    assert feasible > 100  # the generator produces mostly feasible problems


def test_random_instances_leaf_and_canopy_mode() -> None:
    rng = np.random.default_rng(4)
    feasible = 0
    for i in range(120):
        inst = _instance(rng)
        offs = tuple(rng.uniform(-3.0, 1.0, size=1 if i % 2 else 4))
        feasible += _check_against_grid(inst, offs)
    assert feasible > 50


def test_interior_optimum_of_heat_and_dehumidify_piece() -> None:
    # cold humid zone: heating lowers RH* along the constraint; with alpha_h/alpha_d = 2 %RH/K
    # the optimum is where dRH*/dT = 2, strictly between T_cur and the interval end
    inst = dict(vpd=1.0, t_cur=20.0, rh_cur=80.0, t_min=15.0, t_max=30.0, rh_min=30.0,
                rh_max=90.0, a=EnergyCoefficients(heat=2.0, cool=1.0, dehum=1.0, hum=1.0))
    res = _solve(inst)
    assert 20.5 < res.t_c < 29.5
    # closed form check of the stationarity condition with the independent e_s
    h = 1e-4
    rh = lambda t: 100 * (1 - 1.0 / es_ref(np.asarray(t)))  # noqa: E731
    assert (rh(res.t_c + h) - rh(res.t_c - h)) / (2 * h) == pytest.approx(2.0, rel=1e-5)
    ends = [energy_cost(t, float(rh(t)), t_cur_c=20.0, rh_cur_pct=80.0, alpha=inst["a"])
            for t in (15.0, 20.0, 30.0)]
    assert res.cost < min(ends) - 0.1  # an ends-and-breakpoints-only search would miss it
    _check_against_grid(inst)


def test_paper_nevada_example_direction() -> None:
    # Sec. VI-B: 24 C / 55 % has the same VPD as roughly 25.5 C / 52 %; with cooling costly
    # and a hot zone at 26 C, the optimum drifts up the constraint instead of cooling to 24 C
    vpd = float(es_ref(np.asarray(24.0))) * (1 - 0.55)
    res = solve_decomposition(
        vpd_target_kpa=vpd, t_cur_c=26.0, rh_cur_pct=52.0, t_min_c=20.0, t_max_c=28.0,
        rh_min_pct=40.0, rh_max_pct=75.0,
        alpha=EnergyCoefficients(heat=1.0, cool=3.0, dehum=0.2, hum=0.2))
    assert res.t_c > 25.0
    assert res.rh_pct == pytest.approx(100 * (1 - vpd / float(es_ref(np.asarray(res.t_c)))))


def test_infeasible_raises_with_reason() -> None:
    a = EnergyCoefficients(heat=1, cool=1, dehum=1, hum=1)
    with pytest.raises(InfeasibleVPDError, match="rh_min") as ei:
        solve_decomposition(vpd_target_kpa=3.0, t_cur_c=20, rh_cur_pct=60, t_min_c=18,
                            t_max_c=26, rh_min_pct=40, rh_max_pct=80, alpha=a)
    assert isinstance(ei.value, ValueError)
    with pytest.raises(InfeasibleVPDError, match="rh_max"):
        solve_decomposition(vpd_target_kpa=0.1, t_cur_c=20, rh_cur_pct=60, t_min_c=18,
                            t_max_c=26, rh_min_pct=40, rh_max_pct=80, alpha=a)
    with pytest.raises(DomainError, match="T bounds"):
        solve_decomposition(vpd_target_kpa=1.0, t_cur_c=20, rh_cur_pct=60, t_min_c=26,
                            t_max_c=18, rh_min_pct=40, rh_max_pct=80, alpha=a)
    with pytest.raises(DomainError, match="alpha"):
        EnergyCoefficients(heat=-1, cool=1, dehum=1, hum=1)


def test_inverse_rh_star_root_precision() -> None:
    t = t_for_rh_star(65.0, vpd_kpa=1.1, t_lo_c=10.0, t_hi_c=40.0)
    assert t is not None
    # closed-form inverse of eq. (1): e_s(T) = VPD / (1 - RH/100)
    e = 1.1 / 0.35
    x = math.log(e / 0.61094)
    assert t == pytest.approx(243.04 * x / (17.625 - x), abs=1e-9)
    assert t_for_rh_star(99.0, vpd_kpa=1.1, t_lo_c=10.0, t_hi_c=40.0) is None


def _cascade(**kw) -> CascadeVPD:
    base = dict(t_min_c=18.0, t_max_c=30.0, rh_min_pct=40.0, rh_max_pct=85.0,
                alpha=EnergyCoefficients(heat=1.0, cool=2.0, dehum=0.5, hum=0.3),
                outer_period_s=300.0, inner_period_s=30.0)
    base.update(kw)
    return CascadeVPD(**base)


def test_cascade_bandwidth_separation_is_enforced() -> None:
    with pytest.raises(DomainError, match="bandwidth separation"):
        _cascade(outer_period_s=60.0, inner_period_s=30.0)
    with pytest.raises(DomainError, match="separation"):
        _cascade(separation=2.0)
    _cascade(outer_period_s=90.0, inner_period_s=30.0)  # exactly 3x is allowed


def test_cascade_holds_between_outer_periods_and_meets_vpd() -> None:
    c = _cascade()
    sp0 = c.step(time_s=0.0, t_air_c=27.0, rh_pct=50.0, vpd_target_kpa=1.2)
    t_sp, rh_sp = sp0
    assert float(es_ref(np.asarray(t_sp))) * (1 - rh_sp / 100) == pytest.approx(1.2, abs=1e-9)
    # within the outer period the setpoints are held even if the measurement moves
    assert c.step(time_s=299.0, t_air_c=20.0, rh_pct=80.0, vpd_target_kpa=1.2) == sp0
    sp1 = c.step(time_s=300.0, t_air_c=20.0, rh_pct=80.0, vpd_target_kpa=1.2)
    assert sp1 != sp0


def test_cascade_leaf_mode_meets_leaf_vpd() -> None:
    c = _cascade(mode="leaf")
    t_air, t_leaf = 26.0, 24.5  # leaf 1.5 K cooler (transpiration)
    t_sp, rh_sp = c.step(time_s=0.0, t_air_c=t_air, rh_pct=60.0, vpd_target_kpa=1.0,
                         t_leaf_c=t_leaf)
    # eq. (3) at the new point with the offset held
    vpd_leaf = float(es_ref(np.asarray(t_sp - 1.5))) - float(es_ref(np.asarray(t_sp))) * rh_sp / 100
    assert vpd_leaf == pytest.approx(1.0, abs=1e-9)
    with pytest.raises(DomainError, match="t_leaf_c"):
        c.step(time_s=1e6, t_air_c=t_air, rh_pct=60.0, vpd_target_kpa=1.0)


def test_cascade_canopy_mode_meets_mean_vpd() -> None:
    c = _cascade(mode="canopy")
    pts = [24.0, 25.0, 26.5]
    t_sp, rh_sp = c.step(time_s=0.0, t_air_c=25.5, rh_pct=60.0, vpd_target_kpa=0.9,
                         canopy_t_c=pts)
    e_a = float(es_ref(np.asarray(t_sp))) * rh_sp / 100
    mean_vpd = np.mean([float(es_ref(np.asarray(t_sp + p - 25.5))) - e_a for p in pts])
    assert mean_vpd == pytest.approx(0.9, abs=1e-9)
