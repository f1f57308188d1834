"""Twin-in-the-loop economic MPC (twin/control/mpc.py): guardrails on every issued setpoint,
the optimiser against known optima, pre-cooling before a price peak, determinism, and the
controller registry."""

from __future__ import annotations

from datetime import datetime, timezone

import numpy as np
import pytest

from twin.control.mpc import MPCPolicy, MPCWeights, cem_minimise, make_mpc_policy
from twin.control.select import CONTROLLERS, make_policy
from twin.control.guardrails import Guardrails
from twin.errors import SpecError
from twin.psychro import saturation_vapour_pressure_kpa
from twin.sim.env import FacilityEnv
from twin.spec import load_facility
from twin.spec.facility import Tariff, TouPeriod
from twin.spec.load import DATA_DIR

SMALL = DATA_DIR / "small-indoor-farm.toml"
CP = 120.0


@pytest.fixture(scope="module")
def small():
    return load_facility(SMALL)


def _env(fac, *, start, days):
    env = FacilityEnv(fac, start_utc=start, days=days, seed=0, control_period_s=CP)
    obs, _ = env.reset(seed=0)
    return env, obs


def test_every_issued_setpoint_within_recipe_bounds_envelope_and_l3(small):
    env, obs = _env(small, start=datetime(2025, 7, 1, tzinfo=timezone.utc), days=0.5)
    pol = make_mpc_policy(env, n_candidates=8, iterations=1, seed=0, record=True)
    applied = []
    for _ in range(env.n_control):
        a = pol.act(obs)
        applied.append((pol.t_sp.copy(), pol.rh_sp.copy(), pol.targets))
        obs, *_ = env.step(a)
    # a solve at the first period at or after each 15 min (every 8th period of 120 s: 960 s), more
    # where the recipe targets change: 360 periods -> at least 45
    assert len(pol.issued) >= 45
    g = Guardrails()
    for e in pol.issued:
        t, rh = e["t_sp"], e["rh_sp"]
        assert np.all(t >= e["t_min"]) and np.all(t <= e["t_max"])
        assert np.all(rh >= e["rh_min"]) and np.all(rh <= e["rh_max"])
        assert np.all((t >= g.t_min_c) & (t <= g.t_max_c))
        assert np.all((rh >= g.rh_min_pct) & (rh <= g.rh_max_pct))
        # L3: T* within 2 K of the cascade's own point; RH* within 5 %RH of the VPD curve
        # RH = 100 (1 - VPD / e_s(T)) (independent of the policy's psychrometrics helper)
        assert np.all(np.abs(t - e["t_ref"]) <= g.l3_t_c + 1e-9)
        # the cascade's setpoint box: the larger of deadband (3 %RH) and swing (2 %RH) inside
        m_rh = max(pol.db_rh_pct, pol.swing_rh_pct)
        curve = np.clip(100.0 * (1.0 - e["vpd"] / saturation_vapour_pressure_kpa(t)),
                        e["rh_min"] + m_rh, e["rh_max"] - m_rh)
        assert np.all(np.abs(rh - curve) <= g.l3_rh_pct + 1e-6)
        co2 = e["co2_sp"]
        assert np.all(np.isnan(co2) | (co2 <= g.co2_max_ppm))
    # what the inner loops tracked is what was issued
    issued = {tuple(e["t_sp"]) for e in pol.issued}
    assert all(tuple(t) in issued for t, _, _ in applied)


def test_check_refuses_a_setpoint_outside_the_recipe(small):
    env, obs = _env(small, start=datetime(2025, 7, 1, tzinfo=timezone.utc), days=0.1)
    pol = make_mpc_policy(env, n_candidates=4, iterations=1)
    pol.act(obs)
    tg = pol.targets
    bad = tg.t_max_c + 0.5
    with pytest.raises(AssertionError, match="outside the guardrails"):
        pol._check(bad, pol.rh_sp, tg, bad, 0.0)


def test_cem_finds_the_minimum_of_a_quadratic_per_zone():
    # f_z(x) = sum_k (x_k - c_kz)^2 per zone; c inside the box for zone 0, beyond it for zone 1
    c = np.array([[0.7, 2.5], [-1.2, -3.0]])  # (knots, zones)
    lo, hi = np.full((2, 2), -2.0), np.full((2, 2), 2.0)

    def f(x):  # x (n, knots, zones)
        return ((x - c[None]) ** 2).sum(axis=1)

    best, cost = cem_minimise(f, lo=lo, hi=hi, mean=np.zeros((2, 2)), sigma=np.ones((2, 2)),
                              n_candidates=64, iterations=8, rng=np.random.default_rng(1))
    np.testing.assert_allclose(best[:, 0], [0.7, -1.2], atol=0.05)
    np.testing.assert_allclose(best[:, 1], [2.0, -2.0], atol=0.05)  # the box corner
    # the minimum value at the corner: (2.5 - 2)^2 + (-3 + 2)^2 = 1.25
    assert cost[1] == pytest.approx(1.25, abs=0.05)


def test_cem_deterministic_for_a_seed():
    def f(x):
        return np.sin(3 * x).sum(axis=1) + (x ** 2).sum(axis=1)

    kw = dict(lo=-np.ones((3, 4)), hi=np.ones((3, 4)), mean=np.zeros((3, 4)),
              sigma=np.ones((3, 4)), n_candidates=10, iterations=3)
    a = cem_minimise(f, rng=np.random.default_rng(5), **kw)
    b = cem_minimise(f, rng=np.random.default_rng(5), **kw)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def _peak_facility(fac):
    """The small farm with a crafted time-of-use tariff: 0.05 USD/kWh, 0.50 from 13 to 19 h."""
    periods = [TouPeriod(name="off", price_usd_kwh=0.02, start_hour=0, end_hour=13),
               TouPeriod(name="peak", price_usd_kwh=2.0, start_hour=13, end_hour=19),
               TouPeriod(name="late", price_usd_kwh=0.02, start_hour=19, end_hour=24)]
    tariff = Tariff(name="crafted", periods=periods, gas_usd_kwh=fac.tariff.gas_usd_kwh)
    return fac.model_copy(update={"tariff": tariff})


def test_precools_before_a_price_peak_on_a_crafted_storage_cost(small, monkeypatch):
    """A crafted storage cost replaces the rollout: cooling a zone's mass down by 1 K costs
    c = 10 kWh, holding it 1 K below the reference h = 5 kWh per block, and warming up returns
    the stored c. With the crafted tariff (0.02 USD/kWh, 2.0 from 13 to 19 h) and the plan issued
    at 11:00 local (blocks 11-13 h cheap, 13-15 h and 15-17 h at peak) the cost is linear in the
    block setpoints with slopes (hand calculation, per K):
    T0: -0.02 (c + h) + 2.0 c = +19.7, T1: -2.0 (c + h) + 2.0 c = -10, T2: -2.0 (c + h) = -30,
    so the optimum pre-cools to the lowest allowed T* before the peak and floats to the highest
    during it. RH offsets get 2 (dRH - 1.5)^2 USD: optimum 1.5 %RH. This checks the price schedule the
    MPC builds (time zone, tariff periods, blocks), the search and the issued setpoint. (With
    h = 1 kWh block 1's slope is only -2 USD/K and the smoothed cross-entropy spread collapses
    before it reaches the bound in a zone whose reference sits at the lower bound: a flat
    direction is found only approximately.)"""
    import twin.control.mpc as mpc

    c_kwh, h_kwh = 10.0, 5.0

    def crafted(model, *, t_sp, d_rh, sched, loops, weights):
        blk, price = sched["blk"], sched["price"]
        p_b = np.array([price[blk == b].mean() for b in range(t_sp.shape[1])])
        prev = t_ref_box["t_ref"][None, :]
        cost = np.zeros((t_sp.shape[0], t_sp.shape[2]))
        for b in range(t_sp.shape[1]):
            e = c_kwh * (prev - t_sp[:, b]) + h_kwh * (t_ref_box["t_ref"] - t_sp[:, b])
            cost += p_b[b] * e + 2.0 * (d_rh[:, b] - 1.5) ** 2
            prev = t_sp[:, b]
        return cost, cost, cost

    t_ref_box: dict = {}
    real_solve = mpc.MPCPolicy._solve

    def spy(self, obs, tg, t_ref):
        t_ref_box["t_ref"] = t_ref.copy()
        t_ref_box["bounds"] = self._bounds(tg)
        return real_solve(self, obs, tg, t_ref)

    monkeypatch.setattr(mpc, "rollout_costs", crafted)
    monkeypatch.setattr(mpc.MPCPolicy, "_solve", spy)
    fac = _peak_facility(small)
    # Columbus, Ohio in July: EDT = UTC-4, so 11:00 local = 15:00 UTC
    env, obs = _env(fac, start=datetime(2025, 7, 1, 15, tzinfo=timezone.utc), days=0.2)
    assert env.price_usd_kwh() == pytest.approx(0.02)
    pol = make_mpc_policy(env, n_candidates=48, iterations=20, seed=0, record=True)
    pol.act(obs)
    t_ref = t_ref_box["t_ref"]
    t_lo, t_hi = t_ref_box["bounds"][:2]
    lo = np.maximum(t_lo, t_ref - 2.0)  # recipe bound less margin, or the L3 2 K
    hi = np.minimum(t_hi, t_ref + 2.0)
    assert np.all(hi - lo > 0.5)  # a real choice in every zone
    plan_t = t_ref[None, :] + pol._plan[0]  # (blocks, zones)
    np.testing.assert_allclose(plan_t[0], lo, atol=0.15)
    # block 1's slope (-10 USD/K) is the smallest: a looser tolerance
    np.testing.assert_allclose(plan_t[1], hi, atol=0.35)
    np.testing.assert_allclose(plan_t[2], hi, atol=0.15)
    np.testing.assert_allclose(pol._plan[1], 1.5, atol=0.3)
    # the issued setpoint is the first block: lower than the reference before the peak
    np.testing.assert_allclose(pol.issued[0]["t_sp"], lo, atol=0.15)
    room = t_ref > lo + 0.5  # zones whose reference is not already at the lowest allowed T*
    assert room.any() and np.all(pol.t_sp[room] < t_ref[room]) and np.all(pol.t_sp <= t_ref + 1e-9)


def test_mpc_deterministic_with_a_seed(small):
    def plans(seed):
        env, obs = _env(small, start=datetime(2025, 7, 1, tzinfo=timezone.utc), days=0.1)
        pol = make_mpc_policy(env, n_candidates=6, iterations=2, seed=seed)
        out = []
        for _ in range(10):
            a = pol.act(obs)
            out.append(a.copy())
            obs, *_ = env.step(a)
        return np.array(out), pol._plan.copy()

    a1, p1 = plans(3)
    a2, p2 = plans(3)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(p1, p2)


def test_registry_builds_mpc_and_rejects_unknown_names(small):
    env, obs = _env(small, start=datetime(2025, 1, 1, tzinfo=timezone.utc), days=0.05)
    assert "mpc" in CONTROLLERS
    pol = make_policy("mpc", env)
    assert isinstance(pol, MPCPolicy)
    a = pol.act(obs)
    assert a.shape == (env.n_zones, 10) and np.all((a >= 0) & (a <= 1))
    with pytest.raises(SpecError, match=r"expected one of .*'mpc'.*did you mean 'mpc'"):
        make_policy("mcp", env)


def test_cli_simulate_with_the_mpc(tmp_path):
    from typer.testing import CliRunner

    from backend.cli import app
    from twin.sim.runner import read_parquet

    out = tmp_path / "mpc.parquet"
    res = CliRunner().invoke(app, ["twin", "simulate", "--facility", str(SMALL), "--days", "0.05",
                                   "--controller", "mpc", "--control-period-s", "120",
                                   "--out", str(out)])
    assert res.exit_code == 0, res.output[-1500:]
    cols, md = read_parquet(out)
    assert md["canopy.controller"] == "mpc"
    bad = CliRunner().invoke(app, ["twin", "simulate", "--facility", str(SMALL), "--days", "0.05",
                                   "--controller", "mcp", "--out", str(tmp_path / "x.parquet")])
    assert bad.exit_code != 0
    assert "mpc" in (bad.output + repr(bad.exception))


def test_mpc_study_rows_in_worker_processes():
    """The MPC's study rows (the study's path, ``run_study(extra_controllers=...)``), with a short
    horizon, in two worker processes (the factory is pickled to them)."""
    from functools import partial

    from twin.sim.mpc_study import study_factory
    from twin.sim.study import RunMetrics, run_study

    short = partial(study_factory, horizon_h=2.0, n_candidates=4, iterations=1)
    res = run_study(facilities=("florida",), seasons=("summer", "winter"), days=0.3, ablation=None,
                    control_period_s=CP, recovery_days=0.3, sweep=((1.5, 3.0),), workers=2,
                    extra_controllers={"mpc": short})
    rows = [r for r in res["rows"] if r["controller"] == "mpc"]
    assert [(r["facility"], r["season"]) for r in rows] == [("florida", "summer"),
                                                            ("florida", "winter")]
    fields = set(RunMetrics.__dataclass_fields__)
    assert all(fields <= set(r) for r in rows)
    assert all(r["disturbances"] == 0 for r in rows)  # the energy rows are fault-free
    # 0.3 d (past the 6 h warm-up of the metrics) = 216 periods of 120 s: a solve every 8th
    # period -> 27, plus target changes
    assert all(r["solves"] >= 27 for r in rows)
    assert all(r["model_dt_s"] in (10.0, 20.0, 30.0, 60.0) for r in rows)
    assert res["mpc_wall_s"] > 0
