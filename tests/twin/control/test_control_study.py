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
from twin.sim.study import (
    alarm_episodes,
    format_table,
    recovery_minutes,
    run_episode,
    run_study,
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
                    control_period_s=120.0)
    rows = res["rows"]
    assert [r["controller"] for r in rows] == ["baseline", "cascade"]
    keys = {"facility", "season", "controller", "hvac_kwh", "energy_cost", "water_l",
            "vpd_sigma_kpa", "recovery_min", "alarms_per_month", "conflict_min"}
    for r in rows:
        assert keys <= set(r)
        assert r["facility"] == "florida" and r["season"] == "winter"
        assert r["hvac_kwh"] > 0 and r["energy_cost"] > 0 and r["vpd_sigma_kpa"] >= 0
    obj = json.loads(to_json(res))
    assert obj["wall_s"] > 0 and len(obj["rows"]) == 2
    assert "cascade" in format_table(res)


def test_json_is_strict():
    s = to_json({"wall_s": 1.5, "rows": [{"recovery_min": float("nan"), "n": np.int64(3),
                                          "x": np.float64(2.5)}]})
    obj = json.loads(s)
    assert obj["rows"][0] == {"recovery_min": None, "n": 3, "x": 2.5}
    assert "NaN" not in s
