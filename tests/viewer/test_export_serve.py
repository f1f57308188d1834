"""``canopy export rerun --serve``: the recording is served in Rerun's web viewer on 127.0.0.1
(the installed rerun-sdk 0.41 CLI bundles it), and Ctrl-C stops the viewer it started."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from viewer.sample_files import write_sample_telemetry

pytestmark = [pytest.mark.network, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[2]
T0 = 1_748_822_400 * 10**9


def test_serve_hosts_the_web_viewer_until_interrupted(tmp_path, free_port, wait_for):
    src = tmp_path / "a.mcap"
    write_sample_telemetry(src, facility_id="fac", zones=["z1"], t0_ns=T0, n=30)
    port = free_port()
    env = {**os.environ, "RERUN_ANALYTICS": "0", "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "viewer.cli_export", "rerun", "--facility", "fac",
                             "--from", "2025-06-02T00:00:00Z", "--to", "2025-06-02T01:00:00Z",
                             "--out", str(tmp_path / "o.rrd"), "--mcap", str(src), "--serve", "--web-port", str(port)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def page() -> bool:
        try:
            return "Rerun" in httpx.get(f"http://127.0.0.1:{port}/", timeout=1).text
        except httpx.HTTPError:
            return False

    try:
        assert wait_for(page, 30.0, 0.2), "no web viewer page within 30 s"
        assert (tmp_path / "o.rrd").is_file()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
    assert "serving the web viewer on http://127.0.0.1:" in out
    assert wait_for(lambda: not page(), 10.0, 0.2), "the web viewer kept running after Ctrl-C"
