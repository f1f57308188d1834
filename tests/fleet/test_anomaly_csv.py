"""fleet.anomaly.score and ``canopy anomaly score``: no look-ahead, planted anomalies found, the
stated false-alarm rate held on clean data, awkward columns handled, the CLI end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from fleet.anomaly.bench_csv import event_metrics, make_planted, write_planted_csv
from fleet.anomaly.cli import app
from fleet.anomaly.csvio import read_series
from fleet.anomaly.score import ScoreInputError, score_series


def _ar1(rng, n, phi=0.7):
    e = rng.standard_normal(n)
    out = np.empty(n)
    acc = 0.0
    for i in range(n):
        acc = phi * acc + e[i]
        out[i] = acc
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_look_ahead_perturbing_future_rows_never_changes_the_past(seed):
    rng = np.random.default_rng(seed)
    n = 1500
    x = np.column_stack([_ar1(rng, n), rng.standard_normal(n), np.sin(np.arange(n) / 30)])
    base = score_series(x, window=200)
    for t in rng.integers(150, n - 1, size=4):
        y = x.copy()
        y[t + 1:] = rng.standard_normal((n - t - 1, 3)) * 50 + 100  # wild future
        y[t + 1 + rng.integers(0, n - t - 1), 1] = np.nan
        r = score_series(y, window=200)
        np.testing.assert_array_equal(r.score[: t + 1], base.score[: t + 1])
        np.testing.assert_array_equal(r.is_anomaly[: t + 1], base.is_anomaly[: t + 1])
        assert r.is_anomaly[t + 1:].any()  # the future really changed what is flagged


def test_no_look_ahead_after_an_explicit_baseline():
    rng = np.random.default_rng(3)
    x = rng.standard_normal((1200, 2))
    base = score_series(x, baseline_rows=400)
    y = x.copy()
    y[900:] += 30
    r = score_series(y, baseline_rows=400)
    np.testing.assert_array_equal(r.score[:900], base.score[:900])
    assert r.is_anomaly[900:].mean() > 0.9


def test_spike_and_level_shift_are_flagged_univariate():
    rng = np.random.default_rng(4)
    n = 4000
    x = _ar1(rng, n)
    x[2500] += 10 * x.std()
    x[3200:3400] += 3 * x.std()
    for baseline in (None, 1000):
        r = score_series(x, baseline_rows=baseline)
        assert r.is_anomaly[2500] == 1
        assert r.is_anomaly[3200:3215].any()
        assert r.score[2500] > 3 * r.threshold
        clean = r.is_anomaly[1000:2400]
        runs = int(np.sum(np.diff(np.concatenate([[0], clean])) == 1))
        assert clean.mean() < 0.02 and runs <= 3, (clean.mean(), runs)  # windowed features alarm in short runs


def test_correlation_break_no_single_column_shows_is_flagged():
    rng = np.random.default_rng(5)
    n = 4000
    s = _ar1(rng, n, 0.9)
    a = s + 0.1 * rng.standard_normal(n)
    b = s + 0.1 * rng.standard_normal(n)
    b[3000:3200] = -s[3000:3200] + 0.1 * rng.standard_normal(200)  # same marginal spread, sign broken
    x = np.column_stack([a, b])
    uni = [score_series(x[:, j]) for j in range(2)]
    r = score_series(x, keep_components=True)
    assert r.is_anomaly[3000:3005].all()  # at onset
    assert r.is_anomaly[3000:3200].mean() > 0.2
    # the multivariate component carries it: a single column sees much less
    assert max(u.is_anomaly[3000:3200].mean() for u in uni) < r.is_anomaly[3000:3200].mean() / 2
    k = r.components.index("mahalanobis:level")
    assert r.component_scores[3000:3200, k].max() > 10


@pytest.mark.parametrize("baseline", [None, 2000])
def test_clean_stationary_series_false_alarm_rate_near_the_stated_rate(baseline):
    rng = np.random.default_rng(6)
    n = 20000
    x = np.column_stack([_ar1(rng, n), rng.standard_normal(n), rng.standard_t(8, n)])
    for rate in (0.01, 0.002):
        r = score_series(x, baseline_rows=baseline, false_alarm_rate=rate)
        observed = r.is_anomaly[2000:].mean()
        assert rate / 4 < observed < rate * 3, (rate, observed)


def test_planted_set_every_kind_found_online():
    x, events = make_planted(6000, 8, seed=0)
    r = score_series(x)
    m = event_metrics(r.is_anomaly, events, warmup=1200)
    assert m["event_recall"] == 1.0, m
    assert m["clean_row_flag_rate"] < 0.003, m


def test_constant_all_nan_and_gappy_columns_no_traceback():
    rng = np.random.default_rng(7)
    n = 1500
    const = np.full(n, 5.0)
    const[1200] = 5.001  # any departure from the constant is anomalous
    gappy = rng.standard_normal(n)
    gappy[300:700] = np.nan
    gappy[rng.integers(0, n, 100)] = np.nan
    x = np.column_stack([const, np.full(n, np.nan), gappy])
    for baseline in (None, 500):
        r = score_series(x, baseline_rows=baseline, column_names=["c", "empty", "g"])
        assert len(r.score) == n and np.isfinite(r.score).all()
        assert r.used_columns == [0, 2]
        assert any("'empty'" in w for w in r.warnings)
        assert r.is_anomaly[1200] == 1
        assert r.is_anomaly[1000:1199].sum() == 0
    r = score_series(np.full((300, 2), np.nan))
    assert (r.score == 0).all() and r.used_columns == []
    r = score_series(np.arange(10.0))  # shorter than any reference: all scores 0, no error
    assert (r.score == 0).all() and len(r.score) == 10


def test_bad_options_are_specific_errors():
    with pytest.raises(ScoreInputError, match="false_alarm_rate must be in"):
        score_series(np.zeros(100), false_alarm_rate=0.7)
    with pytest.raises(ScoreInputError, match="exceeds the 100 rows"):
        score_series(np.zeros(100), baseline_rows=500)
    with pytest.raises(ScoreInputError, match="at least 64 rows"):
        score_series(np.zeros(100), baseline_rows=10)


def test_cli_end_to_end_rows_in_order_with_json_summary(tmp_path):
    x, events = make_planted(3000, 3, seed=1)
    src = tmp_path / "in.csv"
    write_planted_csv(src, x)
    out = tmp_path / "scores.csv"
    res = CliRunner().invoke(app, ["score", "--csv", str(src), "--time-column", "timestamp", "--out", str(out),
                                   "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["rows"] == 3000 and summary["columns"] == ["sensor_0", "sensor_1", "sensor_2"]
    assert summary["dialect"]["delimiter"] == "," and summary["dialect"]["time_format"] == "ISO 8601"
    lines = out.read_text().splitlines()
    assert lines[0] == "timestamp,score,is_anomaly" and len(lines) == 3001
    src_times = [ln.split(",")[0] for ln in src.read_text().splitlines()[1:]]
    assert [ln.split(",")[0] for ln in lines[1:]] == src_times
    flags = np.array([int(ln.split(",")[2]) for ln in lines[1:]])
    assert summary["anomalies"] == flags.sum() > 0
    direct = score_series(read_series(src, time_column="timestamp").values)  # the CSV's rounded values
    np.testing.assert_allclose([float(ln.split(",")[1]) for ln in lines[1:]], direct.score, rtol=1e-5, atol=1e-6)

    # text summary and the explicit baseline
    res = CliRunner().invoke(app, ["score", "--csv", str(src), "--time-column", "timestamp", "--out", str(out),
                                   "--baseline-until", "2024-03-01T10:00:00", "--false-alarm-rate", "0.01"])
    assert res.exit_code == 0, res.output
    assert "3000 rows" in res.stderr and "baseline first 601 rows" in res.stderr


def test_cli_bad_input_exits_2_with_error(tmp_path):
    src = tmp_path / "in.csv"
    src.write_text("ts;v\n01.01.2024 00:00;1,5\n01.01.2024 00:01;2\n")
    runner = CliRunner()
    cases = [
        (["--time-column", "time"], "no time column 'time'; the columns are: 'ts', 'v'"),
        (["--time-column", "ts", "--value-columns", "w"], "no value column 'w'"),
        (["--time-column", "ts", "--baseline-rows", "5", "--baseline-until", "x"], "not both"),
        (["--time-column", "ts", "--false-alarm-rate", "2"], "--false-alarm-rate must be in (0, 0.5)"),
        (["--time-column", "ts", "--baseline-rows", "2"], "baseline must cover at least 64 rows"),
    ]
    for extra, msg in cases:
        res = runner.invoke(app, ["score", "--csv", str(src), "--out", str(tmp_path / "o.csv"), *extra])
        assert res.exit_code == 2, (extra, res.output)
        assert res.stderr.startswith("error:") and msg in res.stderr, (extra, res.stderr)
    res = runner.invoke(app, ["score", "--csv", str(tmp_path / "missing.csv"), "--out", str(tmp_path / "o.csv")])
    assert res.exit_code == 2 and "missing.csv: no such file" in res.stderr


def test_warm_up_is_the_documented_length_and_short_files_warn(tmp_path):
    from fleet.anomaly.score import _warmup_rows

    x = np.random.default_rng(8).standard_normal((2000, 2))
    r = score_series(x)
    assert int(np.argmax(r.score > 0)) == _warmup_rows(1000) == 250
    assert (r.score[:250] == 0).all() and not r.warnings
    short = score_series(x[:200])
    assert (short.score == 0).all() and any("about 250 rows" in w for w in short.warnings)
    src = tmp_path / "s.csv"
    src.write_text("t,v,empty\n" + "".join(f"{i},{v:.4f},\n" for i, v in enumerate(x[:120, 0])))
    res = CliRunner().invoke(app, ["score", "--csv", str(src), "--time-column", "t", "--out", str(tmp_path / "o.csv")])
    assert res.exit_code == 0, res.output
    assert "warning: column 'empty' has no numeric value; ignored" in res.stderr
    assert "warning: no row had enough history" in res.stderr
    assert len((tmp_path / "o.csv").read_text().splitlines()) == 121
