"""``canopy ingest-live run`` as a separate process, fed over real Zenoh on 127.0.0.1."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa

from twin.telemetry.schema import encode_block, make_layout

ROOT = Path(__file__).resolve().parents[2]
NS = 1_000_000_000
T0 = 1_780_000_000 * NS
FAC = "cli-fac"

pytestmark = pytest.mark.network


def test_cli_run_ingests_for_its_duration_and_archives_the_segment(committed_engine, db_url, tmp_path: Path,
                                                                   free_port, register_facility) -> None:
    import zenoh

    from twin.telemetry.keyspace import zenoh_config

    register_facility(committed_engine, FAC, {"z1": 3}, name="Cli", latitude_deg=1.0, longitude_deg=1.0,
                      elevation_m=1.0, climate_zone="x", floor_area_m2=10.0, volume_m3=30.0)
    port = free_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT), DATABASE_URL=db_url, CANOPY_ARCHIVE_DIR=str(tmp_path / "archive"))
    p = subprocess.Popen([str(Path(sys.executable).parent / "canopy"), "ingest-live", "run", "--listen",
                          f"tcp/127.0.0.1:{port}", "--duration", "8", "--flush-interval", "0.2", "--json"],
                         cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lay = make_layout(facility_id=FAC, zone_id="z1", n_points=3)
    sess = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    sent = 0
    try:
        pub = sess.declare_publisher(f"canopy/{FAC}/z1/telemetry", congestion_control=zenoh.CongestionControl.BLOCK)
        end = time.monotonic() + 60
        while p.poll() is None and time.monotonic() < end:  # the command stops itself after --duration
            v = np.array([[1.0, 2.0, 3.0]]) * (sent + 1)
            pub.put(encode_block(lay, t_ns=np.array([T0 + sent * NS]), sequence=np.array([sent]), values=v).tobytes())
            sent += 1
            time.sleep(0.05)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate(timeout=10)
        sess.close()
    assert p.returncode == 0, err[-3000:]
    summary = json.loads(out.strip().splitlines()[-1])
    n = summary["committed"]
    assert n > 10 and summary["rejected"] == {} and summary["segments_closed"] == 1, summary
    with committed_engine.connect() as conn:
        cnt, total = conn.execute(sa.text(
            "SELECT sum(r.n), sum(r.vsum) FROM rollup_1m r JOIN points p ON p.id = r.point_id "
            "WHERE p.index = 2")).one()
        obj = conn.execute(sa.text("SELECT sha256, message_count FROM archive_objects WHERE source = 'live'")).one()
        first = conn.execute(sa.text("SELECT min(start_ns) FROM zone_coverage")).scalar()
    k0 = (first - T0) // NS  # the first sample that reached the ingest
    assert cnt == n == obj.message_count
    assert total == pytest.approx(sum(3.0 * (k + 1) for k in range(k0, k0 + n)))  # consecutive, each once
    assert (tmp_path / "archive" / "sha256" / obj.sha256[:2] / f"{obj.sha256[2:]}.mcap").is_file()
