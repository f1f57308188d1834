"""``canopy view``: the typer app builds a view from a twin run; bad input names the option."""

from __future__ import annotations

import re

import pytest
from typer.testing import CliRunner

from viewer.cli import app, parse_time_ns

pytestmark = pytest.mark.network

runner = CliRunner()


@pytest.mark.slow  # ~5 s alone: imports the twin physics stack and simulates 15 min
def test_view_twin_days_no_block(tmp_path):
    out = tmp_path / "view.rrd"
    r = runner.invoke(app, ["--facility", "small-indoor-farm", "--twin-days", "0.01", "--port", "0", "--no-block",
                            "--rerun", str(out)])
    assert r.exit_code == 0, r.output
    assert "small-indoor-farm: 3 zones" in r.output and "frames" in r.output
    assert "open http://127.0.0.1:" in r.output
    assert f"wrote {out}" in r.output and out.stat().st_size > 1000
    assert out.read_bytes()[:4] == b"RRF2"  # Rerun's file magic (contents: tests/viewer/test_recording.py)


@pytest.mark.parametrize("args, msg", [
    (["--facility", "small-indoor-farm"], "expected exactly one of --live, --run, --from/--to, --twin-days"),
    (["--facility", "small-indoor-farm", "--live", "--twin-days", "1"], "found ['--live', '--twin-days']"),
    (["--facility", "small-indoor-farm", "--live", "--port", "70000"], "--port: expected an integer in [0, 65535], found 70000"),
    (["--facility", "small-indoor-farm", "--from", "2025-06-01"], "--from/--to: expected both"),
    (["--facility", "small-indoor-farm", "--from", "2025-06-02", "--to", "2025-06-01"], "--to: expected after --from"),
    (["--facility", "small-indoor-farm", "--from", "yesterday", "--to", "2025-06-01"], "--from: expected an ISO 8601 time"),
    (["--facility", "small-indoor-farm", "--twin-days", "40"], "--twin-days: expected in (0, 30] day, found 40"),
    (["--facility", "small-indoor-farm", "--live", "--mode", "router"], "--mode: expected peer or client, found 'router'"),
])
def test_view_bad_input(args, msg):
    r = runner.invoke(app, args)
    assert r.exit_code != 0
    assert msg in " ".join(re.sub(r"[│╭╮╰╯─]", " ", r.output).split()), r.output


def test_view_unknown_facility():
    from twin.errors import SpecError

    r = runner.invoke(app, ["--facility", "atlantis", "--twin-days", "1", "--no-block"])
    assert r.exit_code != 0 and isinstance(r.exception, SpecError)
    assert "found 'atlantis'" in str(r.exception)


def test_parse_time_ns():
    assert parse_time_ns("2025-06-01T00:00Z", what="--from") == 1_748_736_000 * 10**9
    assert parse_time_ns("2025-06-01T02:00+02:00", what="--from") == 1_748_736_000 * 10**9
    assert parse_time_ns("1748736000000000000", what="--to") == 1_748_736_000 * 10**9
