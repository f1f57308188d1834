"""`canopy demo` end to end on the embedded default (a fresh embedded PostgreSQL in a temp folder)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from backend.db import migrate

CANOPY = shutil.which("canopy", path=str(Path(sys.executable).parent))


@pytest.mark.slow
@pytest.mark.timeout(900)  # the whole demo: about 4 min on 2 idle cores, more beside other tests
def test_demo_runs_end_to_end_on_embedded_postgres(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "DATABASE_URL"}
    env["CANOPY_HOME"] = str(tmp_path / "home")
    r = subprocess.run([CANOPY, "demo", "--fleet-hours", "0.5", "--no-serve"], capture_output=True, text=True, env=env,
                       timeout=900, cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = r.stdout
    assert "embedded PostgreSQL under" in out
    assert f"schema (empty) -> {migrate.head_revision()}" in out
    assert "/healthz -> ok" in out
    assert "nevada-desert-40k (16 zones" in out and "-> 9 facilities" in out  # 5 shipped + 4 of the demo fleet
    assert "4 MCAP files in" in out
    assert out.count(" ingested: canopy demo-") == 4  # 3 through the CLI path, 1 uploaded over HTTP
    assert "again: " in out and "already ingested" in out
    assert "(demo-" in out and "upload) -> 201" in out and "upload again) -> 200" in out
    live = [line for line in out.splitlines() if line.startswith("Zenoh: ")]
    assert live, out[-3000:]
    received = int(live[0].split()[1])
    committed = int(live[0].split(" committed")[0].rsplit(" ", 1)[1])
    assert received > 0 and committed >= received, live[0]
    assert f" {received} zone samples of " in live[0], live[0]  # every Zenoh sample folded into the rollups
    assert "MCAP segment(s) archived" in live[0] and not live[0].endswith(" 0 MCAP segment(s) archived")
    assert "resolution=15m -> 2 buckets (degC" in out
    # step 8: fleet learning on the stored rollups, alarms by category, the site ranking
    assert "fleet autoencoder v1: 11 zones x 3 days of stored 1-minute rollups" in out, out[-3000:]
    cats = [line for line in out.splitlines() if line.startswith("L1 anomaly alarms by category: ")]
    assert cats and all(c in cats[0] for c in ("sensor_drift", "equipment_degradation", "environmental",
                                                 "irrigation")), out[-3000:]
    assert " 0 in all;" not in cats[0], cats[0]  # the fleet's injected faults raise alarms
    ranked = [line for line in out.splitlines() if line[:3] in ("1. ", "2. ", "3. ", "4. ")]
    assert sorted(line.split()[1] for line in ranked) == ["demo-fl-lettuce", "demo-mi-greenhouse", "demo-nv-flower",
                                                          "demo-oh-vertical"], ranked
    # step 9: a recipe change through L4 with every real part
    assert "demo user demo-agronomist (agronomist" in out and "demo user demo-approver (approver" in out
    assert "3 completed cycles recorded (demo records)" in out
    assert re.search(r"calibration v1 of demo-oh-vertical's twin on 1 stored day in \d+ s: held-out air T RMSE "
                     r"[0-9.]+ °C", out), out[-3000:]
    assert "proposal 1 by demo-agronomist:   stages[1].vpd_day_kpa: 0.9 -> 1.0" in out
    assert re.search(r"what-if run 1 \(1 day, current vs proposed, calibration v1\) in \d+ s: vpd_mean_kpa \+", out)
    assert "demo-agronomist approving: refused" in out and "proposal 1 approved by demo-approver" in out
    assert "edge agent over Zenoh: ack {'accepted': True, 'reason': 'ok', 'recipe_id': 'lettuce-butterhead'" in out
    assert re.search(r"audit chain intact: \d+ entries, head \d+ anchored as sha256/", out)
    # step 10: the URLs of the pages, the 3D view and the recording (then stopped: --no-serve)
    for page in ("/ui/fleet", "/login", "/ui/alarms", "/ui/recipes", "/ui/approvals", "/docs"):
        assert re.search(rf"http://127\.0\.0\.1:\d+{page}\b", out), page
    assert re.search(r"view3d: http://127\.0\.0\.1:\d+", out)
    rrd = tmp_path / "home" / "demo-oh-vertical.rrd"
    assert f"rerun: {rrd} (" in out and " samples, " in out and rrd.stat().st_size > 10_000
    assert "log in as demo-approver / " in out and "serving until Ctrl-C" not in out
    assert "demo finished" in out
    assert (tmp_path / "home" / "pg" / "PG_VERSION").exists()
    # the embedded server was stopped when the demo exited
    assert not (tmp_path / "home" / "pg" / "postmaster.pid").exists()
