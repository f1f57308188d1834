"""``python -m backend.web.screenshots`` captures the key pages of a running server as small
PNG files (a subprocess: Playwright's sync API runs once per thread, and the harness holds one)."""

from __future__ import annotations

import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from backend.web.screenshots import MAX_BYTES

pytestmark = [pytest.mark.browser, pytest.mark.network, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]


def _run(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "backend.web.screenshots", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=240)


def test_screenshots_of_every_key_page_are_small_pngs(live_server, tmp_path):
    if shutil.which("chromium") is None:
        pytest.skip("chromium is not installed (apt-get install chromium; `make test` does it when run as root)")
    r = _run("--base-url", live_server, "--out", str(tmp_path / "img"), "--width", "1000", "--height", "700")
    assert r.returncode == 0, r.stderr
    files = sorted(p.name for p in (tmp_path / "img").iterdir())
    assert files == ["alarms.png", "compare.png", "fleet.png", "login.png", "scene.png", "site.png", "zone.png"]
    for p in (tmp_path / "img").iterdir():
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR", p.name
        assert struct.unpack(">II", data[16:24]) == (1000, 700), p.name
        assert 5_000 < len(data) <= MAX_BYTES, (p.name, len(data))
        assert f"{p}" in r.stdout


def test_screenshots_refuse_a_bad_size_and_an_empty_server(live_server, tmp_path):
    r = _run("--base-url", live_server, "--out", str(tmp_path), "--width", "10")
    assert r.returncode == 2 and "--width: expected 320..2000 px, found 10" in r.stderr
    r = _run("--base-url", "http://127.0.0.1:9", "--out", str(tmp_path))  # nothing listens on port 9
    assert r.returncode == 1 and r.stderr.startswith("error: ")
    assert not list(tmp_path.iterdir())
