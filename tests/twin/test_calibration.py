"""Calibration of a facility twin (twin.calibration): replay, fit, identifiability, gaps, errors.

One small truth-known facility (1 zone of the Nevada flower-room template, 1.5 days of 60 s
fault-free telemetry, true infiltration x1.5 / UA x1.3 / capacitance x0.8 / cooling COP x0.8 of
the spec) is generated once per module; the tests fit short windows of it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from twin.calibration import CalibrationError, Observations, calibrate
from twin.calibration.fit import _block_means
from twin.calibration.replay import ClosedLoopReplay, minute_weights
from twin.calibration.truth import (DEFAULT_PERTURBATION, generate_truth_known, generator_weather,
                                    observations_from_file, recovery_errors)
from twin.errors import SpecError

ROOT = Path(__file__).resolve().parents[2]
DAYS = 1.5
TRUTH = {**DEFAULT_PERTURBATION, "cool_cop_rated": 0.8}


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    from twin.spec.fleet import load_fleet

    d = tmp_path_factory.mktemp("calib")
    # the flower room as it was before it was sized to its design loads (3 RTUs and economisers,
    # 3 dehumidifiers; tests/twin/data/pre-sizing/), which this case was built on: with the
    # resized room the true-parameter replay's CO2 error was 6.9 ppm against 3.6 ppm with the
    # spec's infiltration (measured 2026-12-17), so the case would need re-deriving
    tpl = (ROOT / "tests" / "twin" / "data" / "pre-sizing" / "nevada-desert-40k.toml").as_posix()
    (d / "fleet.toml").write_text(f'name = "t"\nseed = 5\nstart_utc = "2025-06-02T00:00:00Z"\n\n[[facilities]]\n'
                                  f'id = "calib-t"\ntemplate = "{tpl}"\nzones = 1\ncrop = "cannabis"\n')
    entry = load_fleet(d / "fleet.toml").entries[0]
    path, truth = generate_truth_known(entry, days=DAYS, out_dir=d / "out", perturbation=TRUTH)
    obs, meta = observations_from_file(path, entry.facility)
    weather = generator_weather(entry.facility, start_s=obs.t_s[0], days=DAYS, seed=int(meta["seed"]))
    return entry, obs, weather, truth


def test_minute_weights():
    assert np.allclose(minute_weights(1.0), np.full(6, 1 / 6))
    assert np.allclose(minute_weights(60.0), [1, 0, 0, 0, 0, 0])
    assert np.allclose(minute_weights(30.0), [0.5, 0, 0, 0.5, 0, 0])
    with pytest.raises(SpecError, match="sample_period_s"):
        minute_weights(0.0)


def test_block_means_mask_gaps():
    x = np.arange(8.0).reshape(8, 1)
    mask = np.ones((8, 1), dtype=bool)
    mask[0:3] = False  # 3 of the first block of 4 missing: block dropped
    mask[5] = False  # 1 of the second block missing: mean of the other three
    mean, ok = _block_means(x, mask, 4, 0, 8)
    assert ok[:, 0].tolist() == [False, True]
    assert mean[1, 0] == pytest.approx((4 + 6 + 7) / 3)


def test_observations_validate():
    t = np.arange(10) * 60.0
    with pytest.raises(SpecError, match="regular 60 s grid"):
        Observations(np.r_[t[:5], t[5:] + 1], ["a"], {})
    with pytest.raises(SpecError, match=r"values\['air_t_c'\]: expected shape \(10, 1\)"):
        Observations(t, ["a"], {"air_t_c": np.zeros((10, 2))})
    with pytest.raises(SpecError, match="unknown channels"):
        Observations(t, ["a"], {"air_temp": np.zeros((10, 1))})
    o = Observations(t, ["a"], {"air_t_c": np.full((10, 1), 500.0)})  # implausible values become gaps
    assert not np.isfinite(o.values["air_t_c"]).any()


@pytest.mark.slow
def test_generator_weather_is_the_runs(tmp_path):
    """The weather the backend regenerates from a file's seed and span is the generator's."""
    from twin.fleetgen.generate import simulate_facility
    from twin.spec.fleet import load_fleet

    entry = load_fleet(ROOT / "datasets" / "fleets" / "demo-fleet.toml").entry("demo-oh-vertical")
    run = simulate_facility(entry, days=0.05, sample_period_s=60)
    w = generator_weather(entry.facility, start_s=run.start_ns / 1e9, days=0.05, seed=entry.seed)
    assert np.array_equal(w.time_s, run.env.weather.time_s)
    assert np.array_equal(w.t_air_c, run.env.weather.t_air_c)


def test_param_overrides_reach_the_physics(case):
    from twin.sim.env import FacilityEnv

    entry = case[0]
    env = FacilityEnv(entry.facility, start_utc=entry.start_utc, days=0.01, seed=1,
                      param_overrides={"ua_envelope_w_k": 321.0})
    assert env._params.ua_envelope_w_k.tolist() == [321.0]
    with pytest.raises(SpecError, match="param_overrides: unknown parameter 'ua_envelope'"):
        FacilityEnv(entry.facility, start_utc=entry.start_utc, days=0.01, seed=1, param_overrides={"ua_envelope": 1})


def test_replay_with_true_parameters_follows_the_record(case):
    """The closed-loop replay of the first 8 h with the true parameters tracks the record's
    15-minute means (the generator ran the same controller on the same building), and the spec's
    infiltration leaves a visibly larger CO2 error."""
    entry, obs, weather, truth = case
    n = 8 * 60
    rp = ClosedLoopReplay(entry.facility, weather=weather, start_s=obs.t_s[0], n_control=n, initial=obs.initial())
    vals = {k: np.stack([v, v / TRUTH[k]]) for k, v in truth.items()}
    res = rp.run(vals, sample_period_s=obs.sample_period_s)
    assert res["air_t_c"].shape == (2, n, 1)
    err = {}
    for ch in ("air_t_c", "co2_ppm"):
        rec = obs.values[ch][:n]
        mask = np.isfinite(rec)
        mm, ok = _block_means(res[ch], mask, 15, 60, n)
        rr, _ = _block_means(np.nan_to_num(rec), mask, 15, 60, n)
        err[ch] = np.sqrt(np.mean((mm - rr)[:, ok] ** 2, axis=-1))
    assert err["air_t_c"][0] < 0.5
    assert err["co2_ppm"][0] < err["co2_ppm"][1]


@pytest.mark.slow
def test_recovers_cooling_cop_and_reports_heldout(case):
    """Recovery on a small case (1 day of training, 0.5 held out): the cooling COP (x0.8 of the
    spec) from the CT power; infiltration, whose CO2 signal over one day is a few ppm (about a
    sensor's bias), is either recovered or reported as not identified."""
    entry, obs, weather, truth = case
    res = calibrate(entry.facility, obs, weather=weather, params=["cool_cop_rated", "ach_infiltration_per_h"],
                    heldout_days=0.5, spinup_h=3.0, max_nfev=8)
    rel = recovery_errors(res.params, truth, res.zone_ids)
    assert abs(rel["cool_cop_rated[flower-a-01]"]) < 0.1, (rel, res.report)
    flagged = {u["param"] for u in res.unidentified}
    assert "cool_cop_rated[flower-a-01]" not in flagged
    assert abs(rel["ach_infiltration_per_h[flower-a-01]"]) < 0.25 or "ach_infiltration_per_h[flower-a-01]" in flagged
    held, spec = res.errors["heldout"], res.errors["heldout_spec"]
    assert held["air_t_c"]["n"] > 0 and held["co2_ppm"]["n"] > 0
    assert abs(held["energy_total"]["error_pct"]) < abs(spec["energy_total"]["error_pct"])
    assert len(res.ensemble) == 16 and all(len(e["cool_cop_rated"]) == 1 for e in res.ensemble)
    cop_spec = truth["cool_cop_rated"][0] / 0.8
    assert all(cop_spec / 4 - 1e-9 <= e["cool_cop_rated"][0] <= cop_spec * 4 + 1e-9 for e in res.ensemble)
    assert len({e["cool_cop_rated"][0] for e in res.ensemble}) > 1  # drawn, not copies
    assert res.report["sd"]["cool_cop_rated[flower-a-01]"] > 0


def test_missing_channel_makes_its_parameters_unidentified(case):
    entry, obs, weather, _ = case
    short = obs.slice(0, 8 * 60)
    short.values["co2_ppm"][:] = np.nan  # no CO2 sensor
    res = calibrate(entry.facility, short, weather=weather, params=["co2_cap_kg_s", "ach_infiltration_per_h"],
                    heldout_days=0, spinup_h=1.0, max_nfev=2)
    why = {u["param"]: u["why"] for u in res.unidentified}
    assert "co2_cap_kg_s[flower-a-01]" in why and "co2_ppm" in why["co2_cap_kg_s[flower-a-01]"]
    assert res.params["ach_infiltration_per_h"][0] > 0  # fitted from T, RH and power
    assert "co2_cap_kg_s" not in res.params
    assert "co2_ppm" not in res.report["channels"]
    with pytest.raises(CalibrationError, match="no parameter can be fitted"):
        calibrate(entry.facility, short, weather=weather, params=["co2_cap_kg_s"], heldout_days=0, spinup_h=1.0)


@pytest.mark.slow
def test_gaps_are_masked(case):
    entry, obs, weather, _ = case
    full = obs.slice(0, 8 * 60)
    gappy = obs.slice(0, 8 * 60)
    rng = np.random.default_rng(3)
    for ch in ("air_t_c", "rh_pct", "co2_ppm", "power_w"):
        gappy.values[ch][rng.random(gappy.n_minutes) < 0.3] = np.nan
    gappy.values["air_t_c"][120:300] = np.nan  # a 3 h outage
    kw = dict(weather=weather, params=["ach_infiltration_per_h"], heldout_days=0, spinup_h=1.0, max_nfev=2)
    a = calibrate(entry.facility, full, **kw)
    b = calibrate(entry.facility, gappy, **kw)
    assert b.report["residuals"] < a.report["residuals"]
    assert np.isfinite(b.params["ach_infiltration_per_h"][0])
    assert b.errors["train"]["air_t_c"]["n"] < a.errors["train"]["air_t_c"]["n"]


def test_bad_requests(case):
    entry, obs, weather, _ = case
    with pytest.raises(CalibrationError, match="params: unknown parameter 'ua'"):
        calibrate(entry.facility, obs, weather=weather, params=["ua"])
    with pytest.raises(CalibrationError, match="did you mean 'ua_envelope_w_k'"):
        calibrate(entry.facility, obs, weather=weather, params=["ua_envelope"])
    with pytest.raises(CalibrationError, match="is not calibratable"):
        calibrate(entry.facility, obs, weather=weather, params=["p_atm_pa"])
    with pytest.raises(CalibrationError, match="at least 4 h of training"):
        calibrate(entry.facility, obs.slice(0, 300), weather=weather, heldout_days=0)
    empty = obs.slice(0, 8 * 60)
    for ch in empty.values:
        empty.values[ch][:] = np.nan
    with pytest.raises(CalibrationError, match="no recorded air T, RH, CO2 or power"):
        calibrate(entry.facility, empty, weather=weather, heldout_days=0, spinup_h=1.0)
