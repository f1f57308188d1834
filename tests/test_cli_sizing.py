"""``canopy facility sizing``: JSON per zone, exit codes (run as a user runs it)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import tomllib

CANOPY = shutil.which("canopy", path=str(Path(sys.executable).parent))
NEVADA = "datasets/facilities/nevada-desert-40k.toml"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([CANOPY, *args], capture_output=True, text=True, env=dict(os.environ),
                          timeout=180)


def test_sizing_json_has_every_zone():
    r = run("facility", "sizing", NEVADA, "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    zones = [z["id"] for z in tomllib.loads(Path(NEVADA).read_text())["zones"]]
    assert [z["zone"] for z in out["zones"]] == zones
    assert out["status"] == "OK"
    assert out["design"]["station"] == "NV-las-vegas"
    for z in out["zones"]:
        assert z["status"] == "OK"
        for c in z["checks"]:
            assert c["installed"] >= c["required"] >= c["duty"] >= 0.0
            assert c["status"] == "OK"


def test_sizing_table_names_each_zone():
    r = run("facility", "sizing", "datasets/facilities/florida-subtropical.toml")
    assert r.returncode == 0, r.stderr
    for z in ("grow-01", "grow-08"):
        assert z in r.stdout
    assert "every zone covers its design loads" in r.stdout


def test_sizing_missing_file_exits_2(tmp_path):
    r = run("facility", "sizing", str(tmp_path / "nope.toml"))
    assert r.returncode == 2
    assert "no such file" in r.stdout + r.stderr
    assert "Traceback" not in r.stderr


def test_sizing_invalid_spec_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('id = "x"\nkind = "indoor"\n')
    r = run("facility", "sizing", str(bad))
    assert r.returncode == 2
    assert "invalid Facility specification" in r.stderr
    assert "Traceback" not in r.stderr


def test_sizing_undersized_exits_1(tmp_path):
    raw = Path(NEVADA).read_text().replace('id = "dehu"\ncount = 17', 'id = "dehu"\ncount = 3', 1)
    f = tmp_path / "nevada-small-dehu.toml"
    f.write_text(raw)
    r = run("facility", "sizing", str(f), "--json")
    assert r.returncode == 1
    out = json.loads(r.stdout)
    bad = [z["zone"] for z in out["zones"] if z["status"] != "OK"]
    assert bad == ["flower-a-01"]
