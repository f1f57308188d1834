"""``canopy fleet list|generate`` and ``canopy edge run|launch`` smoke tests."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fleet.cli import app as fleet_app
from twin.edge.cli import app as edge_app
from twin.telemetry import check_file, open_telemetry

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "datasets" / "fleets" / "demo-fleet.toml"
SPEC = ROOT / "datasets" / "facilities" / "small-indoor-farm.toml"
CANOPY = shutil.which("canopy", path=str(Path(sys.executable).parent))
runner = CliRunner()


def test_canopy_fleet_list_json_through_the_installed_script():
    if CANOPY is None:
        pytest.skip("the canopy script is not installed in this environment")
    p = subprocess.run([CANOPY, "fleet", "list", "--fleet", str(DEMO), "--json"], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert d["fleet"] == "demo-fleet"
    assert [f["id"] for f in d["facilities"]] == ["demo-oh-vertical", "demo-mi-greenhouse", "demo-fl-lettuce",
                                                  "demo-nv-flower"]
    assert d["total_points"] == sum(f["points"] for f in d["facilities"])


def test_fleet_list_reports_a_bad_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nstart_utc = "2025-06-01"\n[[facilities]]\nid = "a"\ncrop = "lettuce"\n')
    r = runner.invoke(fleet_app, ["list", "--fleet", str(bad)])
    assert r.exit_code == 2
    assert "facilities[0] (a): expected exactly one of 'spec' or 'template'" in r.output


def test_fleet_generate_one_facility(tmp_path):
    r = runner.invoke(fleet_app, ["generate", "--fleet", str(DEMO), "--days", "0.005", "--out", str(tmp_path),
                                  "--workers", "1", "--facility", "demo-oh-vertical", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output.strip().splitlines()[-1])
    (f,) = d["files"]
    path = Path(f["path"])
    assert path == tmp_path / "demo-oh-vertical.mcap"
    assert [p for p in check_file(path) if p.severity == "error"] == []
    with open_telemetry(path) as t:
        assert t.read_zone_batch("grow-a").t_ns.size == 432  # 0.005 day at 1 Hz
    assert d["point_samples"] == 60 * 432
    assert d["bytes_per_point"] == pytest.approx(path.stat().st_size / (60 * 432))


@pytest.mark.slow
def test_fleet_generate_on_two_worker_processes(tmp_path):
    r = runner.invoke(fleet_app, ["generate", "--fleet", str(DEMO), "--days", "0.002", "--out", str(tmp_path),
                                  "--facility", "demo-oh-vertical", "--facility", "demo-fl-lettuce", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output.strip().splitlines()[-1])
    assert [f["facility_id"] for f in d["files"]] == ["demo-oh-vertical", "demo-fl-lettuce"]
    for f in d["files"]:
        assert [p for p in check_file(f["path"]) if p.severity == "error"] == []


@pytest.mark.network
def test_edge_run_and_launch_buffer_telemetry(tmp_path):
    r = runner.invoke(edge_app, ["run", "--facility", str(SPEC), "--speed", "50", "--duration", "1.0",
                                 "--connect", "tcp/127.0.0.1:9", "--buffer-dir", str(tmp_path / "one"), "--quiet"])
    assert r.exit_code == 0, r.output
    # at 50x the agent is a simulated run: it buffers apart from the real edge's buffer and declares
    # its timebase in each segment's metadata
    assert not list((tmp_path / "one").glob("*.mcap"))
    segs = sorted((tmp_path / "one" / "simulated").glob("*.mcap"))
    assert segs and all(not [p for p in check_file(s) if p.severity == "error"] for s in segs)
    with open_telemetry(segs[0]) as t:
        assert t.facility_id == "small-indoor-farm" and t.read_zone_batch("grow-a").t_ns.size >= 10
    from mcap.reader import make_reader

    with open(segs[0], "rb") as f:
        md = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert md["canopy.timebase"]["speed"] == "50.0" and len(md["canopy.timebase"]["run_id"]) == 32
    r = runner.invoke(edge_app, ["launch", "--fleet", str(DEMO), "--facility", "demo-oh-vertical",
                                 "--facility", "demo-nv-flower", "--speed", "20", "--duration", "1.0",
                                 "--connect", "tcp/127.0.0.1:9", "--buffer-root", str(tmp_path / "many"), "--quiet"])
    assert r.exit_code == 0, r.output
    for fid in ("demo-oh-vertical", "demo-nv-flower"):
        assert list((tmp_path / "many" / fid / "simulated").glob("*.mcap")), fid
