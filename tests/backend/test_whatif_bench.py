"""``canopy bench whatif`` on the users' path: the what-if and the truth-known calibration
figures the issue names, in one JSON object (short runs: the figures' presence and sense, not
their size, are what a test can assert)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

CANOPY = str(Path(sys.executable).parent / "canopy")


@pytest.mark.slow
def test_bench_whatif_prints_the_whatif_and_calibration_figures(migrated_database, tmp_path):
    env = dict(os.environ, DATABASE_URL=migrated_database(), CANOPY_ARCHIVE_DIR=str(tmp_path / "archive"))
    r = subprocess.run([CANOPY, "bench", "whatif", "--json", "--days", "0.1", "--calibration-days", "2",
                        "--calibration-heldout-days", "0.5"], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    fig = json.loads(r.stdout.strip().splitlines()[-1])
    assert fig["whatif_status"] == "done" and fig["whatif_wall_s"] > 0 and fig["zones"] == 30
    assert fig["calibrate_wall_s"] > 0 and fig["calibration_version"] == 1
    for k in ("rmse_air_t_c", "rmse_rh_pct", "rmse_co2_ppm"):
        assert isinstance(fig[k], float) and math.isfinite(fig[k]) and fig[k] >= 0, k
    rel = {k: v for k, v in fig.items() if k.startswith("relerr_")}
    assert any(k.startswith("relerr_ua_envelope_w_k") for k in rel), sorted(fig)
    assert all(isinstance(v, float) and math.isfinite(v) for v in rel.values()), rel


def test_bench_whatif_without_calibration_has_no_calibration_figures(migrated_database, tmp_path):
    env = dict(os.environ, DATABASE_URL=migrated_database(), CANOPY_ARCHIVE_DIR=str(tmp_path / "archive"))
    r = subprocess.run([CANOPY, "bench", "whatif", "--json", "--days", "0.05", "--no-calibration"], env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    fig = json.loads(r.stdout.strip().splitlines()[-1])
    assert fig["whatif_status"] == "done" and "calibrate_wall_s" not in fig
