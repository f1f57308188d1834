"""``canopy serve`` on the embedded default stops the embedded PostgreSQL on Ctrl-C and SIGTERM, and
leaves running a server it did not start.

Each test has its own ``CANOPY_HOME`` (a temporary folder), so its own embedded server.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import psutil
import pytest

from backend.db import embedded

CANOPY = shutil.which("canopy", path=str(Path(sys.executable).parent))
ROOT = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.network, pytest.mark.slow]


def _env(home: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("CANOPY_") and k != "DATABASE_URL"}
    env["CANOPY_HOME"] = str(home)
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _postmaster_pid(home: Path) -> int | None:
    f = home / "pg" / "postmaster.pid"
    return int(f.read_text().split()[0]) if f.exists() else None


def _start_serve(home: Path) -> tuple[subprocess.Popen, int]:
    port = _free_port()
    # the server gets SIGHUP's default disposition, as under a terminal: a suite run under nohup
    # would otherwise hand it an ignored SIGHUP, which `canopy serve` keeps ignored by design
    proc = subprocess.Popen([CANOPY, "serve", "--port", str(port)], env=_env(home), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_DFL))
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[0]
        try:
            if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200:
                return proc, port
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    proc.kill()
    pytest.fail(f"canopy serve did not answer /healthz: {proc.communicate()[0][-2000:]}")


def _stop(proc: subprocess.Popen, sig: int) -> str:
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=60)
    return out


@pytest.fixture(scope="module")
def migrated_home(tmp_path_factory):
    """One CANOPY_HOME for the module (initdb and migrations once), its server stopped."""
    home = tmp_path_factory.mktemp("serve-signals") / "home"
    r = subprocess.run([CANOPY, "db", "upgrade"], env=_env(home), cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    return home


@pytest.fixture
def home(migrated_home):
    # `db upgrade` (or the test before) stopped its server
    assert _postmaster_pid(migrated_home) is None, f"server running before the test: {embedded.server_state(migrated_home / 'pg')}"
    yield migrated_home
    pid = _postmaster_pid(migrated_home)  # never leave a server behind, whatever the test did
    if pid is not None and psutil.pid_exists(pid):
        subprocess.run([CANOPY, "db", "stop"], env=_env(migrated_home), capture_output=True, timeout=120)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=["SIGINT", "SIGTERM", "SIGHUP"])
def test_serve_stops_the_embedded_server_on_a_signal(home, sig):
    proc, _ = _start_serve(home)
    pg = _postmaster_pid(home)
    assert pg is not None and psutil.pid_exists(pg)
    out = _stop(proc, sig)
    assert proc.returncode == 0, out
    assert f"stopped by {signal.Signals(sig).name}" in out
    assert f"embedded PostgreSQL (pid {pg}, {home / 'pg'}) stopped" in out
    assert "Traceback" not in out
    assert not (home / "pg" / "postmaster.pid").exists()
    assert not psutil.pid_exists(pg) or psutil.Process(pg).status() == psutil.STATUS_ZOMBIE


def test_serve_leaves_a_server_other_canopy_processes_hold(home):
    embedded.server_uri(home / "pg")  # this test process holds the server, as a second canopy command would
    try:
        pg = _postmaster_pid(home)
        proc, _ = _start_serve(home)
        out = _stop(proc, signal.SIGTERM)
        assert proc.returncode == 0, out
        assert f"embedded PostgreSQL (pid {pg}, {home / 'pg'}) left running: in use by other Canopy processes " \
               f"[{os.getpid()}]" in out
        assert _postmaster_pid(home) == pg and psutil.pid_exists(pg)
    finally:
        embedded.stop_server(home / "pg")  # the last holder stops it
    assert _postmaster_pid(home) is None


def test_serve_detaches_from_a_server_it_did_not_start(home):
    # a holder that dies without its exit handlers (as under SIGKILL) leaves a running server
    # that no live process holds
    code = ("import os, sys; from backend.db import embedded; embedded.server_uri(sys.argv[1]); "
            "sys.stdout.flush(); os._exit(0)")
    r = subprocess.run([sys.executable, "-c", code, str(home / "pg")], env={**_env(home), "PYTHONPATH": str(ROOT)},
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    pg = _postmaster_pid(home)
    assert pg is not None and psutil.pid_exists(pg)
    proc, _ = _start_serve(home)
    out = _stop(proc, signal.SIGINT)
    assert proc.returncode == 0, out
    assert f"embedded PostgreSQL (pid {pg}, {home / 'pg'}) left running: it was running before this command " \
           "started" in out and "`canopy db stop` stops it" in out
    assert _postmaster_pid(home) == pg
    r = subprocess.run([CANOPY, "db", "stop"], env=_env(home), cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"embedded PostgreSQL (pid {pg}, {home / 'pg'}) stopped" in r.stdout
    assert _postmaster_pid(home) is None
