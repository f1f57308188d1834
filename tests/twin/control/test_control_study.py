"""Study metrics on crafted series, pre-cooling load shifting on the twin, and the bench JSON."""

from __future__ import annotations

import json
import math
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest

from twin.control.relay import tune_loops
from twin.control.precool import PreCooling
from twin.sim.frontier import compare_to_frontier, interp_monotone, pareto_frontier
from twin.sim.study import (
    alarm_episodes,
    format_table,
    recovery_minutes,
    run_episode,
    run_study,
    summaries,
    to_json,
)
from twin.errors import DomainError
from twin.spec import load_facility

DATA = Path(__file__).resolve().parents[3] / "datasets" / "facilities"


def test_recovery_of_an_exponential_decay_is_its_closed_form():
    # err = e0 exp(-t/tau) after the disturbance ends at t = 0; band b is entered at
    # t* = tau ln(e0 / b); sampled every 60 s, recovery is the first sample inside the band
    dt, tau, e0, b = 60.0, 900.0, 0.6, 0.15
    t = np.arange(-3600.0, 6 * 3600.0, dt) + dt
    err = np.where(t < 0, e0, e0 * np.exp(-np.clip(t, 0, None) / tau))
    got = recovery_minutes(err, t_rel_s=t, end_s=0.0, band_kpa=b, hold_min=15.0)
    t_star = tau * math.log(e0 / b)
    expect = math.ceil(t_star / dt) * dt / 60.0
    assert got == pytest.approx(expect)


def test_recovery_edge_cases():
    t = np.arange(1, 600) * 60.0
    assert recovery_minutes(np.zeros_like(t), t_rel_s=t, end_s=3600.0) == 0.0
    assert recovery_minutes(np.ones_like(t), t_rel_s=t, end_s=3600.0) == 360.0
    # in band only for 10 min at a time before settling at t = 200 min: the short visits
    # do not count, hold = 15 min
    err = np.ones_like(t)
    err[(t > 90 * 60) & (t <= 100 * 60)] = 0.0
    err[t > 200 * 60] = 0.0
    assert recovery_minutes(err, t_rel_s=t, end_s=3600.0) == pytest.approx(141.0)


def test_alarm_episodes_need_the_delay_and_count_once():
    bad = np.zeros((40, 2), dtype=bool)
    bad[2:6, 0] = True        # 4 samples: below a delay of 5
    bad[10:20, 0] = True      # one episode of 10
    bad[25:30, 0] = True      # exactly 5: an episode
    bad[0:40, 1] = True       # one long episode
    assert alarm_episodes(bad, delay_steps=5) == 3
    assert alarm_episodes(bad, delay_steps=1) == 4


@pytest.fixture(scope="module")
def nevada():
    return load_facility(DATA / "nevada-desert-40k.toml")


def test_precool_plan_follows_tariff_and_forecast(nevada):
    from twin.sim import FacilityEnv

    # Tuesday 1 July 2025; on-peak weekdays 13-19 h local (PDT = UTC-7)
    env = FacilityEnv(nevada, start_utc=datetime(2025, 7, 1, 7, tzinfo=timezone.utc), days=1.5,
                      seed=0)
    env.reset(seed=0)
    pc = PreCooling(nevada.tariff, time_zone=nevada.location.time_zone, hot_c=-50.0)
    base = datetime(2025, 7, 1, 7, tzinfo=timezone.utc).timestamp()
    plan = {h: pc.plan(base + h * 3600.0, forecast=None) for h in range(24)}
    for h, v in plan.items():
        if 9 <= h < 13:     # within lead_h = 4 h before 13:00
            assert v == -1.5, h
        elif 13 <= h < 19:  # on-peak: coast
            assert v == 1.0, h
        else:
            assert v == 0.0, h
    # with the forecast of the real environment and an unreachable threshold: no shifting
    cold = PreCooling(nevada.tariff, time_zone=nevada.location.time_zone, hot_c=80.0)
    assert cold.plan(base + 10 * 3600.0, forecast=env.forecast) == 0.0
    off = PreCooling(nevada.tariff, time_zone=nevada.location.time_zone, enabled=False)
    assert np.all(off.shift_k({"time_s": base + 10 * 3600.0}, n=3) == 0.0)
    with pytest.raises(DomainError):
        PreCooling(nevada.tariff, time_zone="UTC", depth_k=3.0)


def test_precooling_shifts_energy_off_peak(nevada):
    gains = tune_loops(nevada, control_period_s=120.0)
    start = datetime(2025, 7, 1, 7, tzinfo=timezone.utc)  # midnight local, weekday
    runs = {}
    for pc in (False, True):
        r = run_episode(nevada, controller="cascade", gains=gains, start=start, days=1.0,
                        control_period_s=120.0, disturbances=[], precool=pc)
        on = r.price >= 1.5 * r.price.min()
        runs[pc] = (r.hvac_kwh_step[on].sum(), r.hvac_kwh_step[~on].sum(), r.metrics)
    on_off, off_off, m_off = runs[False]
    on_on, off_on, m_on = runs[True]
    assert on_on < on_off * 0.95          # less HVAC energy in the on-peak hours
    assert off_on > off_off                # more before them
    assert m_on.energy_cost < m_off.energy_cost


def test_study_rows_and_json(tmp_path):
    res = run_study(facilities=("florida",), seasons=("winter",), days=0.4, ablation=None,
                    control_period_s=120.0, recovery_days=0.4, sweep=((1.5, 3.0), (3.0, 6.0)),
                    workers=2)  # the spawn-started pool the bench uses
    rows = res["rows"]
    assert [r["controller"] for r in rows] == ["baseline", "cascade", "cascade-twin-cost"]
    keys = {"facility", "season", "controller", "hvac_kwh", "energy_cost", "water_l",
            "vpd_sigma_kpa", "recovery_min", "alarms_per_month", "conflict_min",
            "in_bounds_pct", "alarms_per_zone_month", "saving_at_equal_vpd_sigma_pct",
            "vpd_sigma_reduction_at_equal_energy_pct", "frontier_note", "disturbances"}
    for r in rows:
        assert keys <= set(r)
        assert r["facility"] == "florida" and r["season"] == "winter"
        assert r["hvac_kwh"] > 0 and r["energy_cost"] > 0 and r["vpd_sigma_kpa"] >= 0
        # energy rows are fault-free
        assert r["disturbances"] == 0
        assert r["alarms_per_zone_month"] == pytest.approx(r["alarms_per_month"] / 8)
    assert len(res["frontier"]) == 2 and all(r["disturbances"] == 0 for r in res["frontier"])
    assert {r["controller"] for r in res["recovery"]} == {"baseline", "cascade",
                                                          "cascade-twin-cost"}
    obj = json.loads(to_json(res))
    assert obj["wall_s"] > 0 and len(obj["rows"]) == 3
    assert obj["settings"]["workers"] == 2 and obj["settings"]["episodes"] == 2 + 2 + 3
    for k in ("cascade_mean_saving_at_equal_vpd_sigma_pct",
              "cascade_mean_vpd_sigma_reduction_at_equal_energy_pct",
              "cascade_twin_cost_mean_saving_at_equal_vpd_sigma_pct",
              "mpc_mean_saving_at_equal_vpd_sigma_pct", "min_in_bounds_pct",
              "max_alarms_per_zone_month"):
        assert k in obj
    assert obj["mpc_mean_saving_at_equal_vpd_sigma_pct"] is None
    assert obj["min_in_bounds_pct"] == pytest.approx(min(r["in_bounds_pct"] for r in rows))
    c = obj["cases"][0]
    assert set(c["controllers"]) == {"cascade", "cascade-twin-cost"}
    table = format_table(res)
    assert "cascade-twin-cost" in table and "save@σ" in table


def test_recovery_runs_are_disturbed_and_energy_runs_are_not(nevada):
    gains = tune_loops(nevada, control_period_s=120.0)
    start = datetime(2025, 7, 1, tzinfo=timezone.utc)
    r = run_episode(nevada, controller="baseline", gains=gains, start=start, days=3.0,
                    control_period_s=120.0)
    assert r.metrics.disturbances == 1 and math.isfinite(r.metrics.recovery_min)
    f = run_episode(nevada, controller="baseline", gains=gains, start=start, days=1.0,
                    control_period_s=120.0, disturbances=[])
    assert f.metrics.disturbances == 0 and math.isnan(f.metrics.recovery_min)


def test_frontier_interpolation_by_hand():
    # sweep points (sigma, kWh); (0.30, 1200) is dominated by (0.25, 1100) and dropped
    pts = [(0.20, 1300.0), (0.25, 1100.0), (0.30, 1200.0), (0.40, 900.0)]
    assert pareto_frontier(pts) == [(0.20, 1300.0), (0.25, 1100.0), (0.40, 900.0)]
    fr = pareto_frontier(pts)
    # cascade at sigma 0.30, 950 kWh: E_f(0.30) = 1100 + (900 - 1100) (0.05 / 0.15) = 1033.33
    # saving = (1033.33 - 950) / 1033.33 = 8.0645 %; sigma_f(950) on the segment
    # (0.25, 1100)-(0.40, 900): 0.25 + 0.15 (1100 - 950) / 200 = 0.3625;
    # reduction = (0.3625 - 0.30) / 0.3625 = 17.241 %
    c = compare_to_frontier({"vpd_sigma_kpa": 0.30, "hvac_kwh": 950.0}, fr)
    assert c["baseline_frontier_kwh_at_sigma"] == pytest.approx(1033.3333333)
    assert c["saving_at_equal_vpd_sigma_pct"] == pytest.approx(8.0645161, rel=1e-6)
    assert c["baseline_frontier_sigma_at_kwh"] == pytest.approx(0.3625)
    assert c["vpd_sigma_reduction_at_equal_energy_pct"] == pytest.approx(17.2413793, rel=1e-6)
    assert c["frontier_note"] == ""


def test_frontier_is_null_outside_the_swept_range():
    fr = pareto_frontier([(0.20, 1300.0), (0.40, 900.0)])
    # sigma below the swept range, energy inside: saving null, reduction defined
    c = compare_to_frontier({"vpd_sigma_kpa": 0.10, "hvac_kwh": 1000.0}, fr)
    assert c["saving_at_equal_vpd_sigma_pct"] is None
    assert "outside frontier" in c["frontier_note"] and "below" in c["frontier_note"]
    # sigma_f(1000) = 0.20 + 0.20 * 300 / 400 = 0.35 -> (0.35 - 0.10) / 0.35
    assert c["vpd_sigma_reduction_at_equal_energy_pct"] == pytest.approx(250 / 3.5)
    # energy above the swept range: reduction null
    c = compare_to_frontier({"vpd_sigma_kpa": 0.30, "hvac_kwh": 1500.0}, fr)
    assert c["vpd_sigma_reduction_at_equal_energy_pct"] is None
    assert c["saving_at_equal_vpd_sigma_pct"] == pytest.approx((1100 - 1500) / 1100 * 100)
    assert interp_monotone(0.5, [0.2, 0.4], [1.0, 2.0]) is None
    assert interp_monotone(0.2, [0.2], [7.0]) == 7.0


def test_summaries_handle_other_controllers():
    rows = [
        {"controller": "baseline", "in_bounds_pct": 50.0, "alarms_per_zone_month": 3.0},
        {"controller": "cascade", "in_bounds_pct": 60.0, "alarms_per_zone_month": 2.0,
         "saving_at_equal_vpd_sigma_pct": 10.0, "vpd_sigma_reduction_at_equal_energy_pct": None},
        {"controller": "cascade", "in_bounds_pct": 70.0, "alarms_per_zone_month": 5.0,
         "saving_at_equal_vpd_sigma_pct": 20.0, "vpd_sigma_reduction_at_equal_energy_pct": 4.0},
        {"controller": "mpc", "in_bounds_pct": 40.0, "alarms_per_zone_month": 1.0,
         "saving_at_equal_vpd_sigma_pct": None, "vpd_sigma_reduction_at_equal_energy_pct": 8.0},
    ]
    s = summaries(rows)
    assert s["cascade_mean_saving_at_equal_vpd_sigma_pct"] == 15.0
    assert s["cascade_mean_vpd_sigma_reduction_at_equal_energy_pct"] == 4.0
    assert s["mpc_mean_saving_at_equal_vpd_sigma_pct"] is None
    assert s["mpc_mean_vpd_sigma_reduction_at_equal_energy_pct"] == 8.0
    assert s["min_in_bounds_pct"] == 40.0 and s["max_alarms_per_zone_month"] == 5.0
    assert summaries(rows[:3])["mpc_mean_saving_at_equal_vpd_sigma_pct"] is None


def test_json_is_strict():
    s = to_json({"wall_s": 1.5, "rows": [{"recovery_min": float("nan"), "n": np.int64(3),
                                          "x": np.float64(2.5)}]})
    obj = json.loads(s)
    assert obj["rows"][0] == {"recovery_min": None, "n": 3, "x": 2.5}
    assert "NaN" not in s


def test_an_extra_controller_is_timed_on_its_own_with_its_rows_compared():
    """``canopy bench control --mpc``'s path: the extra controller's episodes (fault-free and
    recovery) run after the study's, ``<label>_wall_s`` times them alone, and its row gets the
    per-case fields (here the MPC on a short Florida case)."""
    from functools import partial

    from twin.sim.mpc_study import study_factory

    short = partial(study_factory, horizon_h=2.0, n_candidates=4, iterations=1)
    res = run_study(facilities=("florida",), seasons=("winter",), days=0.3, ablation=None,
                    control_period_s=120.0, recovery_days=0.3, sweep=((1.5, 3.0),), workers=1,
                    extra_controllers={"mpc": short})
    rows = {r["controller"]: r for r in res["rows"]}
    assert set(rows) == {"baseline", "cascade", "cascade-twin-cost", "mpc"}
    assert rows["mpc"]["disturbances"] == 0 and rows["mpc"]["hvac_kwh"] > 0
    assert "mpc" in {r["controller"] for r in res["recovery"]}
    assert res["mpc_wall_s"] > 0 and res["wall_s"] > 0
    assert "mpc" in res["cases"][0]["controllers"]
    assert res["mpc_cases_inside_frontier"]["cases"] == 1
    assert "mpc_wall_s" in format_table(res)
