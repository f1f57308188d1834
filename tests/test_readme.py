"""The README is a test: every command sequence it shows runs verbatim, as a user types it.

Each ``sh`` block of README.md is run line by line with ``bash`` in a fresh folder that holds only
the shipped ``datasets/`` (a symbolic link), on the embedded default database (no ``DATABASE_URL``,
no ``CANOPY_HOME``: the user's first run), with the project's ``canopy`` on ``PATH``. A line that
ends in ``&`` is a server the user starts in the background: it runs as a child process, the test
waits until it answers (the HTTP port of ``canopy serve``, the Zenoh port of ``--listen``), and at
the end it is stopped with Ctrl-C (SIGINT) as the user stops it, and must exit. Every other line
must exit 0. Where a line's output says whether the feature worked, a check below reads it.

The first block (``make demo`` / ``make test``) is the set-up itself: CI runs ``make test``, and
``tests/test_demo.py`` runs ``canopy demo``, the job of ``make demo``; this test checks the
Makefile's recipes are those.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BIN = Path(sys.executable).parent


def sh_blocks(text: str) -> list[list[str]]:
    """The ``sh`` code blocks of a Markdown text, each as its logical lines (backslash
    continuations joined, blank lines and whole-line comments dropped)."""
    blocks = []
    for body in re.findall(r"^```sh\n(.*?)^```", text, flags=re.S | re.M):
        lines, cur = [], ""
        for raw in body.splitlines():
            if raw.rstrip().endswith("\\"):
                cur += raw.rstrip()[:-1] + " "
                continue
            cur += raw
            if cur.strip() and not cur.strip().startswith("#"):
                lines.append(cur.strip())
            cur = ""
        blocks.append(lines)
    return blocks


def _code(line: str) -> str:
    """The line without its trailing comment (for matching; bash runs the whole line)."""
    return shlex.split(line, comments=True) and " ".join(shlex.split(line, comments=True))


def _background(line: str) -> str | None:
    """The command of a line that ends in ``&`` (before any comment), else None."""
    m = re.match(r"^(.*?)\s*&\s*(#.*)?$", line)
    if m and not m.group(1).rstrip().endswith("&"):
        return m.group(1)
    return None


def _wait_ready(cmd: str, proc: subprocess.Popen, timeout: float = 90.0) -> None:
    """Wait until a background server answers: HTTP /healthz for ``canopy serve``, a TCP
    connect for a ``--listen tcp/HOST:PORT`` endpoint."""
    deadline = time.monotonic() + timeout
    words = shlex.split(cmd, comments=True)
    probe = None
    if words[:2] == ["canopy", "serve"]:
        port = int(words[words.index("--port") + 1]) if "--port" in words else 8000
        probe = ("http", f"http://127.0.0.1:{port}/healthz")
    elif words[:2] == ["canopy", "view"]:
        port = int(words[words.index("--port") + 1]) if "--port" in words else 8080
        probe = ("http", f"http://127.0.0.1:{port}/")
    elif "--listen" in words:
        host, port = words[words.index("--listen") + 1].removeprefix("tcp/").rsplit(":", 1)
        probe = ("tcp", (host, int(port)))
    assert probe is not None, f"no way to tell when {cmd!r} is ready"
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"{cmd!r} exited with {proc.returncode} before it was ready:\n{out[-2000:]}\n{err[-2000:]}")
        try:
            if probe[0] == "http":
                if httpx.get(probe[1], timeout=2).status_code == 200:
                    return
            else:
                with socket.create_connection(probe[1], timeout=1):
                    return
        except (httpx.HTTPError, OSError):
            pass
        time.sleep(0.3)
    pytest.fail(f"{cmd!r} did not answer within {timeout:.0f} s")


# What a line's output must show for the feature it demonstrates to have worked. Keyed by a regular
# expression on the line's code; each check gets (stdout, folder) and asserts.
FLEET_IDS = ["demo-fl-lettuce", "demo-mi-greenhouse", "demo-nv-flower", "demo-oh-vertical"]


def _check_ingest(out: str, cwd: Path) -> None:
    # the fleet's facilities are registered by the README's own commands (else: unknown facility)
    assert sorted(p.stem for p in (cwd / "fleet").glob("*.mcap")) == FLEET_IDS
    assert "4 of 4 files ingested or already present, 0 rejected" in out, out[-3000:]
    for fid in FLEET_IDS:
        assert f"ok fleet/{fid}.mcap: " in out, out[-3000:]


def _check_facilities(out: str, cwd: Path) -> None:
    ids = {f["id"] for f in json.loads(out)}
    assert {"nevada-desert-40k", "demo-oh-vertical", "demo-mi-greenhouse", "demo-fl-lettuce",
            "demo-nv-flower"} <= ids, ids


def _check_telemetry(out: str, cwd: Path) -> None:
    body = json.loads(out)
    values = [v for v in body["columns"].get("mean", []) if v is not None]
    assert body["n"] > 0 and values, body
    assert all(5.0 < v < 45.0 for v in values), values  # an air temperature in degC


def _check_coverage(out: str, cwd: Path) -> None:
    zones = json.loads(out)
    assert zones and all(z["intervals"] for z in zones), zones


def _check_simulate(out: str, cwd: Path) -> None:
    assert (cwd / "run.parquet").stat().st_size > 0


def _check_replay(out: str, cwd: Path) -> None:
    """The open-loop replay of the recorded actuator columns on the same weather file reproduces
    the recorded run (the simulate output is replayable)."""
    from twin.sim.runner import read_parquet

    run, _ = read_parquet(cwd / "farm.parquet")
    rep, _ = read_parquet(cwd / "replay.parquet")
    for col in ("t_air_c", "rh_pct", "co2_ppm"):
        assert abs(run[col] - rep[col]).max() < 1e-6, col


def _check_quality(out: str, cwd: Path) -> None:
    events = json.loads(out)
    assert events and all(e["kind"] == "quality" for e in events), events[:3]
    assert {e["code"] for e in events} & {"stuck", "spike", "gap", "out_of_range", "stale"}, events[:3]


def _check_runs(out: str, cwd: Path) -> None:
    runs = json.loads(out)
    assert [r["speed"] for r in runs] == [60.0], runs
    assert runs[0]["n_samples"] > 0, runs


def _check_suggest_map(out: str, cwd: Path) -> None:
    assert '[columns."Afd 1 Kasluchttemp [°C]"]' in out and 'point = "air_t_1"' in out, out[-2000:]


def _check_legacy_import(out: str, cwd: Path) -> None:
    assert "ok 2 CSV files of glass-greenhouse: ingested" in out, out[-3000:]
    assert "1 sentinel values, 3 all-zero rows" in out and "12 rows in a DST repeated hour" in out, out[-3000:]


def _check_sites_rank(out: str, cwd: Path) -> None:
    for fid in FLEET_IDS:
        assert fid in out, out[-3000:]


def _check_anomaly_score(out: str, cwd: Path) -> None:
    lines = (cwd / "scores.csv").read_text().splitlines()
    data = [ln for ln in (cwd / "winter.csv").read_text().splitlines() if not ln.startswith("#")][1:]
    assert lines[0] == "time,score,is_anomaly", lines[0]
    assert [ln.split(",")[0] for ln in lines[1:]] == [ln.split(",")[0] for ln in data]  # one row per input row
    flags = [int(ln.split(",")[2]) for ln in lines[1:]]
    assert set(flags) <= {0, 1} and 0 < sum(flags) < len(flags) / 5, sum(flags)


def _check_cycles(out: str, cwd: Path) -> None:
    assert "small-indoor-farm has 3 documented cycle(s) (L4 needs 3)" in out, out[-2000:]


def _check_propose(out: str, cwd: Path) -> None:
    assert "proposal 1 (draft) on small-indoor-farm:" in out and "stages[1].vpd_day_kpa: 0.9 -> 1.0" in out, out


def _check_simulate_proposal(out: str, cwd: Path) -> None:
    row = next(ln for ln in out.splitlines() if ln.startswith("vpd_mean_kpa "))
    assert float(row.split()[-1]) > 0, row  # a higher VPD target: a higher mean VPD in the proposed arm
    assert "L3 guardrails:" in out and "confidence " in out and "proposal 1: simulated" in out, out[-2000:]


def _check_approve(out: str, cwd: Path) -> None:
    assert "proposal 1 approved" in out, out


def _check_deploy(out: str, cwd: Path) -> None:
    assert "proposal 1 deployed; the edge accepted lettuce-butterhead" in out, out


def _check_audit(out: str, cwd: Path) -> None:
    assert re.search(r"audit chain intact: \d+ entries", out), out


def _check_rerun(out: str, cwd: Path) -> None:
    assert "360 times x 3 zones" in out and (cwd / "oh.rrd").stat().st_size > 10_000, out


def _check_fleet_page(out: str, cwd: Path) -> None:
    html = (cwd / "fleet.html").read_text()
    assert "<title>" in html and "Fleet" in html, html[:500]


CHECKS: list[tuple[str, callable]] = [
    (r"^for i in 1 2 3; do canopy recipe cycle", _check_cycles),
    (r"^canopy recipe propose", _check_propose),
    (r"^canopy approval simulate", _check_simulate_proposal),
    (r"^canopy approval approve", _check_approve),
    (r"canopy approval deploy", _check_deploy),
    (r"^canopy audit verify", _check_audit),
    (r"^canopy export rerun", _check_rerun),
    (r"^curl .*/ui/fleet", _check_fleet_page),
    (r"^canopy ingest --csv .* --suggest-map", _check_suggest_map),
    (r"^canopy ingest --csv .* --map ", _check_legacy_import),
    (r"^canopy sites rank", _check_sites_rank),
    (r"^canopy anomaly score", _check_anomaly_score),
    (r"^canopy ingest fleet/", _check_ingest),
    (r"^canopy twin simulate .*--out run\.parquet", _check_simulate),
    (r"^curl .*/api/v1/facilities'?$", _check_facilities),
    (r"^curl .*/api/v1/telemetry\?", _check_telemetry),
    (r"^curl .*/coverage", _check_coverage),
    (r"^canopy twin simulate .*--controller open-loop --actions farm\.parquet", _check_replay),
    (r"^curl .*/events\?kind=quality", _check_quality),
    (r"^curl .*/facilities/small-indoor-farm/runs", _check_runs),
]


def test_setup_block_is_the_makefile():
    blocks = sh_blocks(README.read_text())
    assert [_code(line) for line in blocks[0]] == ["make demo", "make test"]
    make = (ROOT / "Makefile").read_text()
    assert re.search(r"^demo: \$\(STAMP\)\n\t\$\(BIN\)/canopy demo$", make, flags=re.M)
    assert re.search(r"^test: \$\(STAMP\)\n\t.*-m pytest", make, flags=re.M)


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(900)  # every README step in turn: about 4 min on 2 idle cores, more beside other tests
def test_readme_commands_run_verbatim(tmp_path):
    blocks = sh_blocks(README.read_text())[1:]
    assert blocks, "README shows no command sequence besides the set-up"
    (tmp_path / "datasets").symlink_to(ROOT / "datasets")
    env = {k: v for k, v in os.environ.items() if k not in ("DATABASE_URL", "CANOPY_HOME")}
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    background: list[tuple[str, subprocess.Popen]] = []
    checked = set()
    try:
        for block in blocks:
            for line in block:
                bg = _background(line)
                if bg is not None:
                    proc = subprocess.Popen(["bash", "-c", f"exec {bg}"], cwd=tmp_path, env=env, text=True,
                                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
                    background.append((bg, proc))
                    _wait_ready(bg, proc)
                    continue
                r = subprocess.run(["bash", "-c", line], cwd=tmp_path, env=env, capture_output=True, text=True,
                                   timeout=600)
                assert r.returncode == 0, f"{line!r} exited {r.returncode}:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
                for pattern, check in CHECKS:
                    if re.search(pattern, _code(line)):
                        check(r.stdout, tmp_path)
                        checked.add(pattern)
    finally:
        for cmd, proc in reversed(background):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        stuck = []
        for cmd, proc in reversed(background):
            try:
                proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
                stuck.append(cmd)
    assert not stuck, f"did not stop on Ctrl-C: {stuck}"
    assert checked == {p for p, _ in CHECKS}, f"README lines no check saw: {set(p for p, _ in CHECKS) - checked}"
    # every server the README started stopped with its last holder: no embedded PostgreSQL left running
    assert (tmp_path / ".canopy" / "pg" / "PG_VERSION").exists()
    assert not (tmp_path / ".canopy" / "pg" / "postmaster.pid").exists()
