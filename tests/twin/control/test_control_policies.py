"""Zone policies: array blocks against the library's scalar blocks, the air-mode solver against
the exact scalar solver and a brute-force grid, and closed-loop runs on the twin."""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest

from twin.control import (
    CompressorGuard,
    EnergyCoefficients,
    Failsafe,
    InfeasibleVPDError,
    Interlock,
    VelocityPID,
    solve_decomposition,
)
from twin.control.decomposition import energy_coefficients, solve_decomposition_air
from twin.control.equipment import ZoneEquipment
from twin.control.pid import VecVelocityPID
from twin.control.policies import BaselinePolicy, CascadePolicy
from twin.control.protection import VecCompressorGuard, VecFailsafe, VecInterlock
from twin.control.relay import tune_loops
from twin.errors import DomainError
from twin.spec import load_facility

DATA = Path(__file__).resolve().parents[3] / "datasets" / "facilities"


# ------------------------------------------------------------------ array blocks vs scalar ones
def test_vec_pid_matches_velocity_pid_sample_for_sample():
    rng = np.random.default_rng(1)
    n = 5
    kp, ki, kd = rng.uniform(0, 2, n), rng.uniform(0, 0.5, n), rng.uniform(0, 0.3, n)
    dirs = ["direct", "reverse", "direct", "reverse", "direct"]
    vec = VecVelocityPID(kp, ki, kd, dt_s=60.0, n=n, direction=dirs)
    ref = [VelocityPID(kp[i], ki[i], kd[i], dt_s=60.0, u_min=0.0, u_max=1.0, direction=dirs[i])
           for i in range(n)]
    for _ in range(400):  # errors large enough to saturate often
        sp = rng.normal(0, 3, n)
        pv = rng.normal(0, 3, n)
        u = vec.step(sp, pv)
        u_ref = [r.step(float(sp[i]), float(pv[i])) for i, r in enumerate(ref)]
        assert u == pytest.approx(u_ref, abs=1e-12)


def test_vec_pid_rejects_negative_gains():
    with pytest.raises(DomainError):
        VecVelocityPID([-1.0], [0.0], [0.0], dt_s=1.0, n=1)


def test_vec_guard_matches_compressor_guard():
    rng = np.random.default_rng(2)
    n = 6
    vec = VecCompressorGuard(n)
    ref = [CompressorGuard() for _ in range(n)]
    for k in range(2000):
        t = 20.0 * k
        demand = rng.random(n) < 0.5
        on = vec.step(demand, time_s=t)
        assert on.tolist() == [g.step(bool(d), time_s=t) for g, d in zip(ref, demand)]
    assert vec.starts.tolist() == [g.starts for g in ref]


def test_vec_interlock_matches_interlock():
    rng = np.random.default_rng(3)
    n = 8
    vec = VecInterlock(n)
    ref = [Interlock() for _ in range(n)]
    for _ in range(500):
        d = np.where(rng.random((4, n)) < 0.5, 0.0, rng.random((4, n)))
        h, c, m, dh = vec.step(heat=d[0], cool=d[1], humidify=d[2], dehumidify=d[3])
        for i, r in enumerate(ref):
            o = r.step(heat=d[0, i], cool=d[1, i], humidify=d[2, i], dehumidify=d[3, i])
            assert (h[i], c[i], m[i], dh[i]) == (o.heat, o.cool, o.humidify, o.dehumidify)
            assert not (h[i] > 0 and c[i] > 0) and not (m[i] > 0 and dh[i] > 0)
    assert vec.conflicts.tolist() == [r.conflicts for r in ref]


def test_vec_failsafe_matches_failsafe():
    rng = np.random.default_rng(4)
    n = 3
    vec = VecFailsafe(n, safe_default=np.zeros(10))
    names = [f"a{j}" for j in range(10)]
    ref = [Failsafe(sensors=("t_air_c", "rh_pct"), stale_timeout_s=1e9,
                    safe_default=dict.fromkeys(names, 0.0)) for _ in range(n)]
    for k in range(300):
        t = rng.normal(22, 1, n)
        rh = rng.normal(60, 5, n)
        t[rng.random(n) < 0.1] = np.nan
        rh[rng.random(n) < 0.1] = np.inf
        outs = rng.random((n, 10))
        got = vec.step({"t_air_c": t, "rh_pct": rh}, outs)
        for i, f in enumerate(ref):
            o, _ = f.step(time_s=float(k), readings={"t_air_c": (t[i], float(k)),
                                                     "rh_pct": (rh[i], float(k))},
                          outputs=dict(zip(names, outs[i])))
            assert got[i] == pytest.approx([o[nm] for nm in names])
    assert vec.alarms.tolist() == [sum(a.kind != "clear" for a in f.alarms) for f in ref]


# ------------------------------------------------------------------ air-mode decomposition
def _es(t):
    return 0.61094 * np.exp(17.625 * t / (t + 243.04))


def _instances(rng, n):
    t_min = rng.uniform(15, 24, n)
    t_max = t_min + rng.uniform(0.5, 10, n)
    rh_min = rng.uniform(30, 60, n)
    rh_max = np.minimum(rh_min + rng.uniform(5, 40, n), 99.0)
    return dict(
        vpd_target_kpa=rng.uniform(0.4, 1.8, n), t_cur_c=rng.uniform(12, 32, n),
        rh_cur_pct=rng.uniform(35, 95, n), t_min_c=t_min, t_max_c=t_max, rh_min_pct=rh_min,
        rh_max_pct=rh_max, alpha_heat=rng.uniform(0, 3, n), alpha_cool=rng.uniform(0, 3, n),
        alpha_dehum=rng.uniform(0, 1, n), alpha_hum=rng.uniform(0, 1, n))


def test_air_solver_matches_exact_scalar_solver():
    rng = np.random.default_rng(5)
    inst = _instances(rng, 300)
    res = solve_decomposition_air(**inst)
    n_feasible = 0
    for i in range(300):
        a = EnergyCoefficients(heat=inst["alpha_heat"][i], cool=inst["alpha_cool"][i],
                               dehum=inst["alpha_dehum"][i], hum=inst["alpha_hum"][i])
        kw = {k: float(inst[k][i]) for k in ("vpd_target_kpa", "t_cur_c", "rh_cur_pct",
                                            "t_min_c", "t_max_c", "rh_min_pct", "rh_max_pct")}
        try:
            ref = solve_decomposition(alpha=a, **kw)
        except InfeasibleVPDError:
            assert not res.feasible[i]
            continue
        n_feasible += 1
        assert res.feasible[i]
        assert res.cost[i] == pytest.approx(ref.cost, rel=1e-7, abs=1e-9)
    assert n_feasible > 150


def test_air_solver_against_brute_force_grid():
    rng = np.random.default_rng(6)
    inst = _instances(rng, 120)
    res = solve_decomposition_air(**inst)
    for i in range(120):
        if not res.feasible[i]:
            continue
        g = np.linspace(inst["t_min_c"][i], inst["t_max_c"][i], 20001)
        rh = 100 * (1 - inst["vpd_target_kpa"][i] / _es(g))
        ok = (rh >= inst["rh_min_pct"][i]) & (rh <= inst["rh_max_pct"][i])
        assert ok.any()
        tc, rc = inst["t_cur_c"][i], inst["rh_cur_pct"][i]
        cost = (inst["alpha_heat"][i] * np.maximum(g - tc, 0) + inst["alpha_cool"][i]
                * np.maximum(tc - g, 0) + inst["alpha_dehum"][i] * np.maximum(rc - rh, 0)
                + inst["alpha_hum"][i] * np.maximum(rh - rc, 0))
        assert res.cost[i] <= cost[ok].min() + 1e-9
        # the solution lies on the VPD constraint and inside the bounds
        vpd = _es(res.t_c[i]) * (1 - res.rh_pct[i] / 100)
        assert vpd == pytest.approx(inst["vpd_target_kpa"][i], abs=1e-9)
        assert inst["t_min_c"][i] - 1e-9 <= res.t_c[i] <= inst["t_max_c"][i] + 1e-9
        assert inst["rh_min_pct"][i] - 1e-6 <= res.rh_pct[i] <= inst["rh_max_pct"][i] + 1e-6


# ------------------------------------------------------------------ equipment-derived alphas
@pytest.fixture(scope="module")
def nevada():
    return load_facility(DATA / "nevada-desert-40k.toml")


@pytest.fixture(scope="module")
def florida():
    return load_facility(DATA / "florida-subtropical.toml")


def test_energy_coefficients_by_hand(nevada):
    ids = [z.id for z in nevada.zones]
    eq = ZoneEquipment.from_facility(nevada, ids)
    z = nevada.zone(ids[0])  # flower room: 3 gas RTUs, 3 dehumidifiers
    rtu = next(e for e in z.equipment if e.type == "rooftop_unit")
    dehu = next(e for e in z.equipment if e.type == "dehumidifier")
    env = z.envelope
    p_pa = 101325.0 * (1 - 2.25577e-5 * 664.0) ** 5.25588  # ISA at the site elevation
    rho = p_pa / (287.05 * 298.15)
    g_w_k = (env.wall_area_m2 * env.wall_u_w_m2k + env.roof_area_m2 * env.roof_u_w_m2k
             + env.ground_u_w_m2k * z.floor_area_m2
             + rho * 1006.0 * z.volume_m3 * z.infiltration.ach_per_h / 3600.0)
    price, gas = 0.28, nevada.tariff.gas_usd_kwh
    ah, ac, ad, am = energy_coefficients(eq, price_usd_kwh=price, gas_usd_kwh=gas)
    assert ah[0] == pytest.approx(g_w_k / 1000 * gas / rtu.rated_heating_cop, rel=2e-3)
    assert ac[0] == pytest.approx(g_w_k / 1000 * price / rtu.rated_cooling_cop, rel=2e-3)
    kwh_per_kg = dehu.power_w / (dehu.capacity_l_day / 86400.0) / 3.6e6
    assert ad[0] == pytest.approx(eq.m_rh_kg_s_per_pct[0] * 3600 * price * kwh_per_kg)
    assert am[0] == 0.0  # no humidifier in a flower room
    assert np.all(np.array([ah, ac, ad]) > 0)


# ------------------------------------------------------------------ closed loop on the twin
@pytest.fixture(scope="module")
def florida_gains(florida):
    return tune_loops(florida, control_period_s=120.0)


def _run(fac, policy_cls, gains, *, days, seed=0, **kw):
    from twin.sim import FacilityEnv

    env = FacilityEnv(fac, start_utc=datetime(2025, 7, 1, tzinfo=timezone.utc), days=days,
                      seed=seed, control_period_s=120.0)
    obs, _ = env.reset(seed=seed)
    pol = policy_cls(fac, gains=gains, zone_ids=env.zone_ids, control_period_s=120.0, **kw)
    bounds = []
    for _ in range(env.n_control):
        a = pol.act(obs)
        assert a.shape == (env.n_zones, 10) and a.min() >= 0 and a.max() <= 1
        tg = pol.targets
        bounds.append((tg.t_min_c, tg.t_max_c, tg.vpd_kpa))
        obs, *_ = env.step(a)
    return env.results(), bounds, pol


def test_relay_tuning_on_the_twin(florida_gains):
    g = florida_gains
    for loop in ("heat", "cool"):
        assert g.tuned[loop].all(), loop  # every Florida room tunes its T loops
        assert np.all(g.kp[loop] > 0) and np.all(g.ti_s[loop] > 0)
        assert np.all(np.isfinite(g.tu_s[loop]))
        assert np.all(g.tuning_time_s[loop] <= 4 * 3600.0)


@pytest.mark.parametrize("cls", [BaselinePolicy, CascadePolicy])
def test_policies_keep_the_zones_within_bounds(florida, florida_gains, cls):
    res, bounds, _ = _run(florida, cls, florida_gains, days=0.6)
    t = res["t_air_c"]
    t_min = np.array([b[0] for b in bounds])
    t_max = np.array([b[1] for b in bounds])
    warm = slice(90, None)  # after 3 h of start-up from 22 degC / 60 %
    inside = (t[warm] >= t_min[warm] - 0.3) & (t[warm] <= t_max[warm] + 0.3)
    assert inside.mean() > 0.97, inside.mean(axis=0)
    vpd_err = res["vpd_air_kpa"][warm] - np.array([b[2] for b in bounds])[warm]
    assert np.median(np.abs(vpd_err)) < 0.25


def test_cascade_never_heats_and_cools_at_once(nevada):
    gains = tune_loops(nevada, control_period_s=120.0)
    res, _, pol = _run(nevada, CascadePolicy, gains, days=0.3, seed=3)
    a = res["actions"]
    assert not np.any((a[..., 0] > 0) & (a[..., 1] > 0))
    assert not np.any((a[..., 3] > 0) & (a[..., 2] > 0))
    assert pol.solves > 0


def test_policies_are_deterministic(florida, florida_gains):
    for cls in (BaselinePolicy, CascadePolicy):
        r1, _, _ = _run(florida, cls, florida_gains, days=0.15, seed=7)
        r2, _, _ = _run(florida, cls, florida_gains, days=0.15, seed=7)
        for k in ("t_air_c", "rh_pct", "e_hvac_kwh", "actions"):
            assert np.array_equal(r1[k], r2[k]), (cls.__name__, k)


def test_cascade_refuses_a_fast_outer_loop(florida, florida_gains):
    with pytest.raises(DomainError):
        CascadePolicy(florida, gains=florida_gains, control_period_s=120.0, outer_period_s=240.0)


def test_make_policy_by_name(florida, florida_gains):
    from twin.control.policies import make_zone_policy

    b = make_zone_policy("baseline", florida, gains=florida_gains, control_period_s=120.0)
    c = make_zone_policy("cascade", florida, gains=florida_gains, control_period_s=120.0)
    assert isinstance(b, BaselinePolicy) and isinstance(c, CascadePolicy)
    assert c.precool is not None and c.outer_period_s == 900.0
    with pytest.raises(DomainError):
        make_zone_policy("bang-bang", florida, gains=florida_gains)  # type: ignore[arg-type]
