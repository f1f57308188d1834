"""The benchmark entry point returns the figures the CLI prints (quick mode, small sizes)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest


def test_quick_benchmark_reports_consistent_figures() -> None:
    # in a process of its own, as `canopy bench twin` runs: peak RSS is the process's lifetime
    # maximum, and the suite's own process has held far more by the time this test runs
    out = subprocess.run([sys.executable, "-c", "import json; from twin.physics.workload import run_benchmark; "
                          "print(json.dumps(run_benchmark(quick=True)))"], capture_output=True, text=True,
                         timeout=600, check=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    for key in ("single_wall_s", "single_sim_s_per_wall_s", "steps_per_s", "batch_wall_s",
                "peak_rss_mib", "compile_s", "single_cpu_s", "batch_cpu_s"):
        assert key in r and math.isfinite(r[key]) and r[key] >= 0.0, key
    n_steps = r["single_days"] * 86400.0 / r["dt_s"]
    assert r["steps_per_s"] == pytest.approx(n_steps / r["single_wall_s"], rel=1e-12)
    assert r["single_sim_s_per_wall_s"] == pytest.approx(r["steps_per_s"] * r["dt_s"], rel=1e-12)
    assert 10.0 < r["peak_rss_mib"] < 1024.0
