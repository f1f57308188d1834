"""The twin-cost decomposition (cascade-twin-cost) against a brute force on the twin's kernel.

For a zone in a given state, each candidate (T, RH) on the iso-VPD line is held in the physics
kernel itself (:func:`twin.physics.kernel.run_kernel`, one 10 s step from that state with the
thermal mass at its steady temperature): the heating/cooling and dehumidifying/humidifying
actions that make dT/dt = dW/dt = 0 are found by bisection (alternating, to convergence), for
every economiser fan fraction on a grid; the cheapest priced electric + fuel power is the
brute-force optimum. The decomposition must pick a candidate within one grid step of it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from twin.control.twin_cost import TwinCostModel, iso_vpd_candidates, solve_decomposition_twin
from twin.physics import kernel as K
from twin.physics.facility import params_from_facility
from twin.physics.layout import (A_COOL, A_DEHUM, A_FAN, A_HEAT, A_HUM, A_LIGHT, FLOW_NAMES,
                                 OUTPUT_NAMES)
from twin.physics.zone import initial_state
from twin.spec import load_facility

DATA = Path(__file__).resolve().parents[3] / "datasets" / "facilities"
DT = 10.0
FL = {n: i for i, n in enumerate(FLOW_NAMES)}


@pytest.fixture(scope="module")
def nevada():
    return load_facility(DATA / "nevada-desert-40k.toml")


def _one_zone(fp, i):
    from twin.physics.params import ZoneParams

    d = fp.params.as_dict()
    return ZoneParams(1, **{k: np.asarray(v, dtype=float).reshape(-1)[i:i + 1]
                            for k, v in d.items()})


def _step(P, st0, a, t_out, rh_out):
    st = st0.copy()
    acc = np.zeros((1, 1, len(FLOW_NAMES)))
    out = np.zeros((1, 1, 1, len(OUTPUT_NAMES)))
    K.run_kernel(P, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((1, 0)), st, acc,
                 a.reshape(1, 1, 1, 10), 1, np.array([t_out]), np.array([rh_out]),
                 np.zeros(1), np.zeros((1, 1)), np.array([t_out]), DT, 1, 1, 0, out)
    return st, acc


def _hold_brute(P, zp, t_c, rh_pct, *, t_out, rh_out, light, fan, price, gas, sensible=False):
    """Priced power [USD/h] of holding (t_c, rh_pct) in the kernel, or None if unholdable
    (``sensible``: the heating (< 0) / cooling (> 0) action instead)."""
    h, gg, tg = float(zp.ha_mass_w_k[0]), float(zp.ua_ground_w_k[0]), float(zp.t_ground_c[0])
    t_m = (h * t_c + gg * tg) / (h + gg)
    st0 = initial_state(zp, t_air_c=t_c, rh_pct=rh_pct, t_mass_c=t_m)
    w0 = st0[0, 0, 2]

    def res(us, ul):
        a = np.zeros(10)
        a[A_LIGHT], a[A_FAN] = light, fan
        a[A_COOL], a[A_HEAT] = max(us, 0.0), max(-us, 0.0)
        a[A_DEHUM], a[A_HUM] = max(ul, 0.0), max(-ul, 0.0)
        st, acc = _step(P, st0, a, t_out, rh_out)
        return st[0, 0, 0] - t_c, st[0, 0, 2] - w0, acc

    # Newton on the two residuals (piecewise linear in the actions: a few steps), actions
    # kept in [-1, 1]
    x = np.zeros(2)
    for _ in range(30):
        r = np.array(res(*x)[:2])
        if abs(r[0]) < 1e-7 and abs(r[1]) < 1e-10:
            break
        J = np.empty((2, 2))
        for c in range(2):
            d = np.zeros(2)
            d[c] = 1e-4 if x[c] < 0.99 else -1e-4
            J[:, c] = (np.array(res(*(x + d))[:2]) - r) / d[c]
        try:
            x = np.clip(x - np.linalg.solve(J, r), -1.0, 1.0)
        except np.linalg.LinAlgError:
            return None
    us, ul = x
    dT, dW, acc = res(us, ul)
    if abs(dT) > 1e-5 or abs(dW) > 1e-8:
        return None
    if sensible:
        return us
    a = acc[0, 0]
    el = a[FL["el_heating_j"]] + a[FL["el_cooling_j"]] + a[FL["el_dehum_j"]] \
        + a[FL["el_humidifier_j"]] + a[FL["el_fans_j"]]
    return (price * el + gas * a[FL["fuel_heating_j"]]) / DT / 1000.0


CASES = [
    # winter night-time outdoor air, lamps on: the economiser is available
    dict(t_out=4.0, rh_out=40.0, light=1.0, vpd=1.2, bounds=(18.0, 29.0, 40.0, 80.0)),
    # hot desert afternoon, lamps on: coil and dehumidifier, no free cooling
    dict(t_out=38.0, rh_out=12.0, light=1.0, vpd=1.1, bounds=(20.0, 28.0, 45.0, 75.0)),
    # mild, lamps off
    dict(t_out=15.0, rh_out=60.0, light=0.0, vpd=0.9, bounds=(17.0, 26.0, 50.0, 80.0)),
]


@pytest.mark.parametrize("case", CASES, ids=["winter-econ", "summer-hot", "mild-dark"])
def test_twin_cost_picks_the_brute_force_cheapest_within_one_grid_step(nevada, case):
    fp = params_from_facility(nevada)
    zid = "flower-a-03"
    i = fp.zone_ids.index(zid)
    zp = _one_zone(fp, i)
    P = np.ascontiguousarray(zp.pack(1))
    price, gas = 0.12, 0.04
    t0, t1, r0, r1 = case["bounds"]
    n_cand = 21
    model = TwinCostModel(nevada, [zid], has_econ=np.array([True]))
    res = solve_decomposition_twin(
        model, vpd_target_kpa=np.array([case["vpd"]]), t_cur_c=np.array([22.0]),
        t_min_c=np.array([t0]), t_max_c=np.array([t1]), rh_min_pct=np.array([r0]),
        rh_max_pct=np.array([r1]), t_out_c=case["t_out"], rh_out_pct=case["rh_out"],
        light_frac=np.array([case["light"]]), price_usd_kwh=price, gas_usd_kwh=gas,
        n_candidates=n_cand)
    assert res.feasible[0]
    t_grid, rh_grid, _ = iso_vpd_candidates(
        vpd_target_kpa=np.array([case["vpd"]]), t_min_c=np.array([t0]), t_max_c=np.array([t1]),
        rh_min_pct=np.array([r0]), rh_max_pct=np.array([r1]), n_candidates=n_cand)
    econ = case["t_out"] < t0 - 1.0
    fans = list(np.linspace(0.0, 1.0, 21)) if econ else [0.0]
    kw = dict(t_out=case["t_out"], rh_out=case["rh_out"], light=case["light"], price=price,
              gas=gas)
    brute = []
    for t, rh in zip(t_grid[0], rh_grid[0], strict=True):
        fs = list(fans)
        if econ:
            # the cost is piecewise linear in the fan fraction: add its kinks between grid
            # points, the fraction where heating turns into cooling and the edge of the
            # holdable range (where the dehumidifier reaches its capacity)
            us = [_hold_brute(P, zp, t, rh, fan=f, sensible=True, **kw) for f in fans]
            for k in range(len(fans) - 1):
                a_, b_ = us[k], us[k + 1]
                if a_ is not None and b_ is not None and not a_ > 0 > b_:
                    continue
                if a_ is None and b_ is None:
                    continue

                def side(f):  # True on the side of the lower grid point
                    u = _hold_brute(P, zp, t, rh, fan=f, sensible=True, **kw)
                    if a_ is None or b_ is None:
                        return (u is None) == (a_ is None)
                    return u is not None and u > 0

                lo, hi = fans[k], fans[k + 1]
                for _ in range(18):
                    m = 0.5 * (lo + hi)
                    lo, hi = (m, hi) if side(m) else (lo, m)
                fs.extend([lo, hi])
        costs = [c for f in fs if (c := _hold_brute(P, zp, t, rh, fan=f, **kw)) is not None]
        brute.append(min(costs) if costs else np.inf)
    brute = np.array(brute)
    assert np.isfinite(brute).sum() >= 3, brute
    k_best = int(np.argmin(brute))
    k_pick = int(np.argmin(np.abs(t_grid[0] - res.t_c[0])))
    step = t_grid[0, 1] - t_grid[0, 0]
    assert abs(res.t_c[0] - t_grid[0, k_best]) <= step + 1e-9, (k_pick, k_best, brute)
    # the model's priced power agrees with the kernel's where both hold the candidate (the
    # circulation fans, which run anyway, are left out of the model's figure): within 10 % at
    # >= 80 % of the candidates (measured: all but 2 of 18 in winter-econ, where the model's
    # closed-form economiser flow at a kink of the cost and the brute force's bisected one
    # land on different operating points, 11 % and 27 % apart)
    circ = float(zp.circ_fan_power_w[0]) * price / 1000.0
    hc = model.hold_cost(t_grid, rh_grid, t_out_c=case["t_out"], rh_out_pct=case["rh_out"],
                         light_frac=np.array([case["light"]]), price_usd_kwh=price,
                         gas_usd_kwh=gas)
    ok = np.isfinite(brute) & (hc.shortfall_w[0] == 0)
    assert ok.sum() >= 3
    rel = np.abs(hc.cost_usd_h[0][ok] + circ - brute[ok]) / brute[ok]
    assert np.mean(rel <= 0.10) >= 0.8, rel


def test_twin_cost_sees_lamp_heat_and_free_cooling(nevada):
    # hand check of the direction: with lamps on and cold outdoor air, holding the room warmer
    # costs less than holding it cooler (free cooling grows with T - T_out, lamp heat is fixed);
    # the paper's proxy prices only the move from T_cur and prefers staying put
    model = TwinCostModel(nevada, ["flower-a-03"], has_econ=np.array([True]))
    t = np.array([[20.0, 26.0]])
    rh = np.array([[60.0, 70.0]])
    hc = model.hold_cost(t, rh, t_out_c=2.0, rh_out_pct=50.0, light_frac=np.array([1.0]),
                         price_usd_kwh=0.12, gas_usd_kwh=0.04)
    assert hc.econ_m3_s[0, 1] > 0
    assert hc.power_w[0, 1] < hc.power_w[0, 0]


def test_paper_variant_is_unchanged_and_twin_variant_differs(nevada):
    from datetime import datetime, timezone

    from twin.control.policies import CascadePolicy
    from twin.control.relay import tune_loops
    from twin.errors import DomainError
    from twin.sim import FacilityEnv

    gains = tune_loops(nevada, control_period_s=120.0)
    runs = {}
    for cm in (None, "paper", "twin"):
        env = FacilityEnv(nevada, start_utc=datetime(2025, 1, 1, tzinfo=timezone.utc),
                          days=0.3, seed=0, control_period_s=120.0)
        obs, _ = env.reset(seed=0)
        kw = {} if cm is None else {"cost_model": cm}
        pol = CascadePolicy(nevada, gains=gains, zone_ids=env.zone_ids, control_period_s=120.0,
                            **kw)
        acts = []
        for _ in range(env.n_control):
            a = pol.act(obs)
            acts.append(a)
            obs, *_ = env.step(a)
        runs[cm] = (np.array(acts), pol)
    np.testing.assert_array_equal(runs[None][0], runs["paper"][0])
    assert runs["paper"][1].name == "cascade" and runs["twin"][1].name == "cascade-twin-cost"
    assert not np.array_equal(runs["paper"][0], runs["twin"][0])
    with pytest.raises(DomainError, match="cost_model"):
        CascadePolicy(nevada, gains=gains, cost_model="learned")
