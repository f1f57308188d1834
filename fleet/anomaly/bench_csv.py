"""Benchmark of ``canopy anomaly score`` on a synthetic CSV with planted anomalies.

:func:`run_csv_benchmark` writes a ``rows`` x ``cols`` CSV (ISO timestamps, one row a minute)
whose columns are seasonal + AR(1) signals sharing a latent factor, plants six kinds of anomaly
(spikes, a level shift, a slow drift, a stuck sensor, a variance burst and a correlation break
that leaves both columns' marginal distributions unchanged), runs the real CLI as a subprocess
(Python start-up included) and scores the flags at event level.

Event scoring: a planted event ``[a, b)`` is detected when a flagged row falls in
``[a, b + EVENT_TOLERANCE)``; alarms are the runs of flagged rows (runs closer than
``EVENT_TOLERANCE`` rows merged); precision is the share of alarms that touch a planted event's
extended window. The synthetic set is generic (no Canopy data in it); its parameters are stated in
:func:`make_planted` and were not tuned to make the scorer look good.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

EVENT_TOLERANCE = 20
"""Rows after an event's end still credited to it [rows] (the short-window features need up to 10)."""


def make_planted(rows: int = 10_000, cols: int = 8, seed: int = 0) -> tuple[np.ndarray, list[dict]]:
    """Values (rows, cols) and the planted events [{kind, column(s), start, end}].

    Each column: a sinusoid (period 1440 rows, amplitude 1) + AR(1) noise (phi 0.8, innovation sd
    0.5) + 0.8 x a shared AR(1) factor; column 1 (when cols >= 2) is column 0's latent plus small
    noise so the pair is strongly correlated. Events are placed at fixed fractions of the length
    after the first 20 %% (rows before are clean warm-up)."""
    if rows < 2000 or cols < 1:
        raise ValueError(f"the planted set needs rows >= 2000 and cols >= 1, got {rows} x {cols}")
    rng = np.random.default_rng(seed)
    t = np.arange(rows)

    def ar1(phi: float, sd: float, size: int) -> np.ndarray:
        e = rng.normal(0.0, sd, size)
        out = np.empty(size)
        acc = 0.0
        for i in range(size):
            acc = phi * acc + e[i]
            out[i] = acc
        return out

    factor = ar1(0.95, 0.3, rows)
    x = np.empty((rows, cols))
    for j in range(cols):
        x[:, j] = (np.sin(2 * np.pi * t / 1440 + j) + ar1(0.8, 0.5, rows) + 0.8 * factor + 10.0 * (j + 1))
    if cols >= 2:
        x[:, 1] = x[:, 0] - 10.0 + 20.0 + rng.normal(0.0, 0.1, rows)
    sd = x[: rows // 5].std(axis=0)
    ev: list[dict] = []

    def at(frac: float) -> int:
        return int(rows * frac)

    c = lambda k: k % cols  # noqa: E731 - columns wrap for narrow files
    for frac in (0.22, 0.27, 0.31):
        i = at(frac)
        x[i, c(2)] += 6 * sd[c(2)]
        ev.append({"kind": "spike", "columns": [c(2)], "start": i, "end": i + 1})
    a = at(0.36)
    x[a : a + 300, c(3)] += 2.5 * sd[c(3)]
    ev.append({"kind": "level_shift", "columns": [c(3)], "start": a, "end": a + 300})
    a = at(0.45)
    ramp = np.linspace(0.0, 3.0 * sd[c(4)], 600)
    x[a : a + 600, c(4)] += ramp
    ev.append({"kind": "drift", "columns": [c(4)], "start": a, "end": a + 600})
    a = at(0.56)
    x[a : a + 200, c(5)] = x[a - 1, c(5)]
    ev.append({"kind": "stuck", "columns": [c(5)], "start": a, "end": a + 200})
    a = at(0.66)
    m = x[a - 500 : a, c(6)].mean()
    x[a : a + 150, c(6)] = m + 4.0 * (x[a : a + 150, c(6)] - m)
    ev.append({"kind": "variance_burst", "columns": [c(6)], "start": a, "end": a + 150})
    if cols >= 2:
        a = at(0.78)
        # column 1 follows column 0 mirrored about column 0's recent mean: same marginal spread, broken sign
        m0 = x[a - 500 : a, 0].mean()
        x[a : a + 200, 1] = (2 * m0 - x[a : a + 200, 0]) + 10.0 + rng.normal(0.0, 0.1, 200)
        ev.append({"kind": "correlation_break", "columns": [0, 1], "start": a, "end": a + 200})
    return x, ev


def write_planted_csv(path: Path, x: np.ndarray) -> None:
    rows, cols = x.shape
    base = np.datetime64("2024-03-01T00:00:00")
    stamps = (base + np.arange(rows).astype("timedelta64[m]")).astype(str)
    with open(path, "w") as f:
        f.write("timestamp," + ",".join(f"sensor_{j}" for j in range(cols)) + "\n")
        for i in range(rows):
            f.write(stamps[i] + "," + ",".join(f"{v:.5f}" for v in x[i]) + "\n")


def event_metrics(flags: np.ndarray, events: list[dict], warmup: int = 0) -> dict:
    """Event-level recall and precision of 0/1 ``flags`` against ``events`` (see the module docstring)."""
    n = len(flags)
    win = np.zeros(n, bool)
    per_kind: dict[str, list[bool]] = {}
    for e in events:
        a, b = e["start"], min(n, e["end"] + EVENT_TOLERANCE)
        win[a:b] = True
        per_kind.setdefault(e["kind"], []).append(bool(flags[a:b].any()))
    idx = np.nonzero(flags)[0]
    alarms: list[tuple[int, int]] = []
    for i in idx:
        if alarms and i - alarms[-1][1] <= EVENT_TOLERANCE:
            alarms[-1] = (alarms[-1][0], i)
        else:
            alarms.append((i, i))
    true_alarms = sum(1 for a, b in alarms if win[a : b + 1].any())
    hits = [h for v in per_kind.values() for h in v]
    clean = ~win
    clean[:warmup] = False
    return {
        "events": len(hits), "events_detected": int(sum(hits)),
        "event_recall": sum(hits) / len(hits) if hits else 0.0,
        "alarms": len(alarms), "event_precision": true_alarms / len(alarms) if alarms else 1.0,
        "detected_by_kind": {k: f"{sum(v)}/{len(v)}" for k, v in per_kind.items()},
        "clean_row_flag_rate": float(flags[clean].mean()) if clean.any() else 0.0,
    }


def run_csv_benchmark(rows: int = 10_000, cols: int = 8, seed: int = 0, baseline_rows: int | None = None) -> dict:
    """Write the planted CSV, time ``canopy anomaly score`` on it as a subprocess, score the flags.

    Returns ``csv_score_wall_s`` (the subprocess's wall time, start-up included), ``rows``,
    ``cols``, the event-level ``event_recall`` / ``event_precision`` and per-kind detections."""
    x, events = make_planted(rows, cols, seed)
    root = Path(__file__).resolve().parents[2]
    with tempfile.TemporaryDirectory(prefix="canopy-csvbench-") as tmp:
        src, out = Path(tmp) / "planted.csv", Path(tmp) / "scores.csv"
        write_planted_csv(src, x)
        cmd = [sys.executable, "-m", "fleet.anomaly.cli", "score", "--csv", str(src), "--time-column",
               "timestamp", "--out", str(out), "--json"]
        if baseline_rows is not None:
            cmd += ["--baseline-rows", str(baseline_rows)]
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(root)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"canopy anomaly score failed ({proc.returncode}): {proc.stderr.strip()}")
        summary = json.loads(proc.stdout.strip().splitlines()[-1])
        flags = np.loadtxt(out, delimiter=",", skiprows=1, usecols=2, dtype=np.int8)
    warm = baseline_rows if baseline_rows is not None else int(rows * 0.2)
    res = {"csv_score_wall_s": wall, "rows": rows, "cols": cols, "seed": seed,
           "mode": summary["mode"], "threshold": summary["threshold"],
           "false_alarm_rate": summary["false_alarm_rate"], "rows_flagged": summary["anomalies"]}
    res.update(event_metrics(flags, events, warmup=warm))
    return res


if __name__ == "__main__":  # pragma: no cover - manual use
    print(json.dumps(run_csv_benchmark()))
