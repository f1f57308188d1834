"""The benchmark entry point returns the figures the CLI prints (quick mode, small sizes)."""

from __future__ import annotations

import math

import pytest

from twin.physics.workload import run_benchmark


def test_quick_benchmark_reports_consistent_figures() -> None:
    r = run_benchmark(quick=True)
    for key in ("single_wall_s", "single_sim_s_per_wall_s", "steps_per_s", "batch_wall_s",
                "peak_rss_mib", "compile_s", "single_cpu_s", "batch_cpu_s"):
        assert key in r and math.isfinite(r[key]) and r[key] >= 0.0, key
    n_steps = r["single_days"] * 86400.0 / r["dt_s"]
    assert r["steps_per_s"] == pytest.approx(n_steps / r["single_wall_s"], rel=1e-12)
    assert r["single_sim_s_per_wall_s"] == pytest.approx(r["steps_per_s"] * r["dt_s"], rel=1e-12)
    assert 10.0 < r["peak_rss_mib"] < 1024.0
