"""The ``canopy`` command line, run as a user runs it (a subprocess of the installed script)."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import typer.main

from backend.cli import app
from backend.db import migrate

CANOPY = shutil.which("canopy", path=str(Path(sys.executable).parent))


def run(*args: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    full_env = {**os.environ, **(env or {})}
    return subprocess.run([CANOPY, *args], capture_output=True, text=True, env=full_env, timeout=timeout)


def _all_command_paths() -> list[list[str]]:
    """Every command and group path of the CLI, walked from the click tree."""
    root = typer.main.get_command(app)
    paths: list[list[str]] = [[]]

    def walk(cmd, prefix):
        if not hasattr(cmd, "list_commands"):
            return
        ctx = cmd.context_class(cmd)
        for name in cmd.list_commands(ctx):
            paths.append([*prefix, name])
            walk(cmd.get_command(ctx, name), [*prefix, name])

    walk(root, [])
    return paths


def test_script_is_installed():
    assert CANOPY is not None


@pytest.mark.parametrize("path", _all_command_paths(), ids=lambda p: " ".join(p) or "canopy")
def test_help_everywhere(path):
    r = run(*path, "--help")
    assert r.returncode == 0, r.stderr
    assert "Usage" in r.stdout


def test_each_package_contributes_commands():
    names = {p[0] for p in _all_command_paths() if p}
    assert {"version", "serve", "demo", "db", "twin"} <= names


def test_version():
    r = run("version")
    assert r.returncode == 0 and r.stdout.startswith("canopy ")


def test_db_upgrade_and_status_on_external_url(db_url):
    r = run("db", "upgrade", env={"DATABASE_URL": db_url})
    assert r.returncode == 0, r.stderr
    assert f"already at revision {migrate.head_revision()}" in r.stdout
    r = run("db", "status", env={"DATABASE_URL": db_url})
    assert r.returncode == 0 and f"schema: {migrate.head_revision()}" in r.stdout


def test_bad_database_url_is_a_clear_error():
    r = run("db", "status", env={"DATABASE_URL": "mysql://root@localhost/x"})
    assert r.returncode != 0
    assert "configuration error: DATABASE_URL='mysql://root@localhost/x': must be a PostgreSQL URL" in r.stderr


def test_serve_refuses_unmigrated_database(new_database):
    r = run("serve", "--port", "1", env={"DATABASE_URL": new_database()})
    assert r.returncode == 2
    assert "run `canopy db upgrade` first" in r.stderr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.network
def test_serve_answers_healthz(db_url):
    port = _free_port()
    proc = subprocess.Popen([CANOPY, "serve", "--port", str(port)], env={**os.environ, "DATABASE_URL": db_url},
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        body = None
        for _ in range(150):  # at most ~15 s
            try:
                r = httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1)
                body = r.json()
                break
            except httpx.TransportError:
                time.sleep(0.1)
        assert body is not None, "server did not answer"
        assert body["status"] == "ok" and body["database"]["revision"] == migrate.head_revision()
        assert httpx.get(f"http://127.0.0.1:{port}/docs", timeout=5).status_code == 200
    finally:
        proc.terminate()
        proc.communicate(timeout=10)


def test_twin_vpd_paper_point():
    r = run("twin", "vpd", "--t", "24", "--rh", "55", "--same-vpd-at", "25.5", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    # independent evaluation of eqs. 1-2 and 7 at the paper's example point
    import math

    es = lambda t: 0.61094 * math.exp(17.625 * t / (t + 243.04))  # noqa: E731
    vpd = es(24) * (1 - 0.55)
    assert out["vpd_air_kpa"] == pytest.approx(vpd, rel=1e-9)
    assert out["same_vpd"][0]["rh_pct"] == pytest.approx(100 * (1 - vpd / es(25.5)), rel=1e-9)


def test_twin_vpd_out_of_range_is_one_line_error():
    r = run("twin", "vpd", "--t", "24", "--rh", "130")
    assert r.returncode == 2
    assert "rh" in r.stderr.lower() and "100" in r.stderr
    assert "Traceback" not in r.stderr


def test_plugins_are_imported_only_when_used():
    """`canopy version` must not import the heavy packages (numba kernel, MuJoCo, ingest)."""
    code = ("import sys; from backend.cli import app; import typer.main; "
            "cmd = typer.main.get_command(app); "
            "heavy = [m for m in ('twin.physics.kernel', 'mujoco', 'backend.ingest.pipeline', 'torch') if m in sys.modules]; "
            "print(heavy)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["baseline", "cascade"])
def test_twin_simulate_writes_parquet_with_units(tmp_path, controller):
    from twin.sim.runner import read_parquet

    out = tmp_path / "run.parquet"
    r = run("twin", "simulate", "--facility", "datasets/facilities/small-indoor-farm.toml", "--days", "0.1",
            "--controller", controller, "--out", str(out), timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"wrote {out}" in r.stdout.replace("\n", "")
    cols, md = read_parquet(out)
    assert md["canopy.controller"] == controller and md["canopy.facility_id"] == "small-indoor-farm"
    assert cols["t_air_c"].size == 144 * 3  # 0.1 day at 60 s x 3 zones
    assert 10.0 < cols["t_air_c"].mean() < 35.0  # controlled, not a runaway room


def test_twin_simulate_bad_controller_is_a_clear_error(tmp_path):
    r = run("twin", "simulate", "--facility", "datasets/facilities/small-indoor-farm.toml", "--days", "0.01",
            "--controller", "cascde", "--out", str(tmp_path / "x.parquet"))
    assert r.returncode == 2
    assert "did you mean 'cascade'" in r.stderr and "Traceback" not in r.stderr
