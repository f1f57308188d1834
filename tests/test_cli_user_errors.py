"""User errors and "nothing was done" through the installed ``canopy`` script.

Each case runs the console script as a user does and checks the exit status, that the message is
one short line naming the setting, the value and what is allowed, and that no traceback shows.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import sqlalchemy as sa

from backend.db import migrate
from backend.db.engine import make_engine

CANOPY = shutil.which("canopy", path=str(Path(sys.executable).parent))
ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "datasets" / "fleets" / "demo-fleet.toml"


def run(*args: str, env: dict | None = None, cwd: Path | None = None, timeout: float = 180) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if not k.startswith("CANOPY_") and k != "DATABASE_URL"}
    full.update(env or {})
    return subprocess.run([CANOPY, *args], capture_output=True, text=True, env=full, cwd=cwd or ROOT, timeout=timeout)


def _migrated(new_database) -> str:
    url = new_database()
    eng = make_engine(url)
    migrate.upgrade(eng)
    eng.dispose()
    return url


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ------------------------------------------------------------------ configuration (item 6)

@pytest.mark.parametrize("var, value, expected", [
    ("DATABASE_URL", "sqlite://", "DATABASE_URL='sqlite://': must be a PostgreSQL URL (postgresql://"),
    ("CANOPY_ZENOH_MODE", "bogus", "CANOPY_ZENOH_MODE='bogus': expected 'peer' or 'client'"),
    ("CANOPY_ZENOH_LISTEN", "tcp/0.0.0.0:7447", "CANOPY_ZENOH_LISTEN='tcp/0.0.0.0:7447': expected a JSON list"),
    ("CANOPY_S3_CACHE_MAX_GB", "-1", "CANOPY_S3_CACHE_MAX_GB='-1': expected a number > 0"),
])
@pytest.mark.parametrize("command", [["db", "status"], ["serve", "--port", "1"], ["demo"]], ids=["db status", "serve", "demo"])
def test_bad_setting_is_one_line_naming_variable_value_and_allowed(tmp_path, var, value, expected, command):
    r = run(*command, env={"CANOPY_HOME": str(tmp_path / "home"), var: value})
    assert r.returncode == 2, r.stdout + r.stderr
    assert "Traceback" not in r.stderr and "pydantic" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("configuration error: ") and expected in lines[0], lines[0]
    assert not (tmp_path / "home").exists()  # nothing was started or created


def test_database_url_password_is_not_echoed():
    r = run("db", "status", env={"DATABASE_URL": "mysql://root:hunter2@db.example/x"})
    assert r.returncode == 2
    assert "hunter2" not in r.stderr and "mysql://root:***@db.example/x" in r.stderr


def test_db_status_on_an_unreachable_server_fails_in_one_line():
    port = _free_port()  # nothing listens there
    r = run("db", "status", env={"DATABASE_URL": f"postgresql://canopy@127.0.0.1:{port}/canopy"})
    assert r.returncode != 0
    assert "Traceback" not in r.stderr + r.stdout
    (line,) = [ln for ln in r.stdout.splitlines() if ln.startswith("unreachable:")]
    assert str(port) in line and "refused" in line.lower()


def test_embedded_home_that_cannot_be_created_is_one_line(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    r = run("db", "status", env={"CANOPY_HOME": str(blocker / "home")})
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "CANOPY_HOME=" in lines[0] and "writable folder" in lines[0], r.stderr


# ------------------------------------------------------------------ ingest with nothing to do (item 6)

def test_ingest_a_folder_without_mcap_files_fails(tmp_path, db_url):
    (tmp_path / "empty" / "sub").mkdir(parents=True)
    (tmp_path / "empty" / "notes.txt").write_text("no telemetry here")
    r = run("ingest", str(tmp_path / "empty"), env={"DATABASE_URL": db_url,
                                                     "CANOPY_ARCHIVE_DIR": str(tmp_path / "archive")})
    assert r.returncode == 2
    assert "expected a folder holding *.mcap files" in r.stdout and "nothing ingested" in r.stdout
    assert "Traceback" not in r.stderr


# ------------------------------------------------------------------ facility register (items 2 and 6)

def test_register_the_whole_facilities_folder_skips_the_libraries(new_database):
    url = _migrated(new_database)
    files = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "datasets" / "facilities").glob("*.toml"))
    r = run("facility", "register", *files, env={"DATABASE_URL": url})  # the shell's datasets/facilities/*.toml
    assert r.returncode == 0, r.stdout + r.stderr
    assert "equipment-templates.toml: skipped: the equipment template library, not a facility spec" in r.stdout
    assert "recipes.toml: skipped: the recipe library, not a facility spec" in r.stdout
    specs = [f for f in files if not f.endswith(("equipment-templates.toml", "recipes.toml"))]
    eng = make_engine(url)
    with eng.connect() as c:
        ids = c.execute(sa.text("SELECT id FROM facilities ORDER BY id")).scalars().all()
    eng.dispose()
    assert ids == sorted(Path(f).stem for f in specs)


def test_register_only_library_files_is_an_error(new_database):
    url = _migrated(new_database)
    r = run("facility", "register", "datasets/facilities/recipes.toml", env={"DATABASE_URL": url})
    assert r.returncode == 1
    assert "no facility spec among the files named; nothing registered" in r.stdout
    r = run("facility", "register", env={"DATABASE_URL": url})
    assert r.returncode == 2 and "--fleet" in r.stdout


def test_register_fleet_registers_each_facility_once(new_database):
    url = _migrated(new_database)
    r = run("facility", "register", "--fleet", "datasets/fleets/demo-fleet.toml", env={"DATABASE_URL": url})
    assert r.returncode == 0, r.stdout + r.stderr
    ids = ["demo-oh-vertical", "demo-mi-greenhouse", "demo-fl-lettuce", "demo-nv-flower"]
    for fid in ids:
        assert f"registered {fid} (" in r.stdout
    eng = make_engine(url)
    with eng.connect() as c:
        zones = dict(c.execute(sa.text("SELECT facility_id, count(*) FROM zones GROUP BY facility_id")).all())
    eng.dispose()
    assert zones == {"demo-oh-vertical": 3, "demo-mi-greenhouse": 3, "demo-fl-lettuce": 3, "demo-nv-flower": 2}
    again = run("facility", "register", "--fleet", "datasets/fleets/demo-fleet.toml", env={"DATABASE_URL": url})
    assert again.returncode == 0
    assert again.stdout.count("already registered") == 4


def test_ingest_register_uses_the_attached_spec(new_database, tmp_path):
    url = _migrated(new_database)
    env = {"DATABASE_URL": url, "CANOPY_ARCHIVE_DIR": str(tmp_path / "archive")}
    out = tmp_path / "fleet"
    r = run("fleet", "generate", "--fleet", str(DEMO), "--days", "0.005", "--out", str(out), "--workers", "1",
            "--facility", "demo-oh-vertical", env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    # without --register: rejected, and the message says how to register
    r = run("ingest", str(out), env=env)
    assert r.returncode == 2
    assert "'demo-oh-vertical' is not in the catalogue" in r.stdout
    assert "canopy ingest --register" in r.stdout and "canopy facility register --fleet" in r.stdout
    # with it: registered from the facility.toml attachment, then ingested
    r = run("ingest", "--register", str(out), env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "registered demo-oh-vertical (3 zones, 60 points) from its facility.toml" in r.stdout
    assert "1 of 1 files ingested" in r.stdout
    # the attachment and the fleet file give the same spec: registering the fleet now is a no-op
    r = run("facility", "register", "--fleet", str(DEMO), env=env)
    assert r.returncode == 0 and "already registered demo-oh-vertical" in r.stdout


def test_ingest_register_without_an_attached_spec_is_rejected_with_the_reason(db_url, tmp_path):
    from backend.ingest import synth

    f = tmp_path / "nospec.mcap"
    synth.write_file(f, facility_id="nospec-farm", zones={"bay-1": 2}, t0_ns=1_780_000_000 * 10**9, n_samples=30,
                     spec=None)
    r = run("ingest", "--register", str(f), env={"DATABASE_URL": db_url, "CANOPY_ARCHIVE_DIR": str(tmp_path / "a")})
    assert r.returncode == 2
    assert "carries no facility.toml attachment" in r.stdout and "'nospec-farm'" in r.stdout
    assert "0 of 1 files ingested" in r.stdout and "Traceback" not in r.stderr
