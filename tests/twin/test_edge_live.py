"""Edge agent over real Zenoh on 127.0.0.1, in separate processes.

The agent runs in a child process (this file run as a script, ``agent`` mode) listening on an
explicit loopback endpoint with scouting off; subscribers are other child processes (``sub``
mode, killed with SIGKILL to simulate an outage) or the test process itself. Every wait is
bounded and every child has its own time limit, so the tests stop by themselves.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
NS = 1_000_000_000
T0 = 1_780_000_000 * NS
FAC = "fac-live"
ZONES = {"z1": 12, "z2": 200}


class SineSource:
    """Deterministic source: point j of a zone is 20 + j/10 + sin(2π t / 60 s)."""

    def __init__(self, zones: dict[str, int]) -> None:
        self.n = zones
        self.applied: list[str] = []

    def next_sample(self, t_ns: int) -> dict[str, np.ndarray]:
        s = math.sin(2 * math.pi * (t_ns % (60 * NS)) / (60 * NS))
        return {z: 20.0 + np.arange(n) / 10 + s for z, n in self.n.items()}

    def apply_recipe(self, recipe: object) -> None:
        self.applied.append(getattr(recipe, "id", "?"))


# ------------------------------------------------------------------ child processes


def _agent_main(port: int, buffer_dir: str, duration_s: float, speed: float, max_bytes: int,
                *, dial: bool = False) -> None:
    import logging

    from twin.edge import EdgeAgent
    from twin.telemetry.keyspace import zenoh_config
    from twin.telemetry.schema import PointInfo

    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(name)s %(levelname)s %(message)s")
    cats = {z: [PointInfo(index=i, name=f"p_{i}", quantity="x", unit="1") for i in range(n)] for z, n in ZONES.items()}
    agent = EdgeAgent(
        FAC, cats, SineSource(ZONES),
        session_config=zenoh_config(**{"connect" if dial else "listen": [f"tcp/127.0.0.1:{port}"]}),
        buffer_dir=buffer_dir, buffer_max_bytes=max_bytes, segment_bytes=max(8192, max_bytes // 8),
        speed=speed, t0_ns=T0,
    )
    agent.start()
    print("READY", flush=True)
    agent.run(duration_s=duration_s)
    agent.close()
    print(f"DONE {agent.samples_taken}", flush=True)


def _sub_main(port: int, out: str, duration_s: float) -> None:
    import zenoh

    from twin.telemetry.keyspace import zenoh_config
    from twin.telemetry.keyspace import parse_attachment
    from twin.telemetry.schema import decode_zone_sample

    f = open(out, "a", buffering=1)

    def on(sample: zenoh.Sample) -> None:
        s = decode_zone_sample(sample.payload.to_bytes())
        a = sample.attachment.to_bytes() if sample.attachment else b""
        # sequence number, publish time, then (a simulated run: speed != 1) the timebase declaration
        att = int.from_bytes(a[:4], "little") if len(a) in (12, 56) else -1
        pub, tb = parse_attachment(a)
        age = (time.time_ns() - pub) / 1e9 if pub >= 0 else -1.0
        f.write(f"{s.zone_id} {s.sequence} {s.t_ns} {att} {age} {tb.speed if tb else 0}\n")

    sess = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    sub = sess.declare_subscriber(f"canopy/{FAC}/*/telemetry", on)
    print("READY", flush=True)
    time.sleep(duration_s)
    sub.undeclare()
    sess.close()


def _spawn(*args: str, log: Path) -> subprocess.Popen[str]:
    """Start a child; its stderr goes to ``log`` (a pipe could fill and block it)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with open(log, "w") as err:
        p = subprocess.Popen([sys.executable, __file__, *args], cwd=ROOT, env=env, text=True,
                             stdout=subprocess.PIPE, stderr=err)
    assert p.stdout is not None
    line = p.stdout.readline()  # bounded: the child exits (EOF) on any start-up error
    if line.strip() != "READY":
        p.kill()
        p.wait(timeout=10)
        raise AssertionError(f"child {args[0]} did not start: {line!r} {log.read_text()}")
    return p


def _stop(p: subprocess.Popen[str]) -> str:
    """Kill the child if it still runs; return the rest of its stdout."""
    if p.poll() is None:
        p.kill()
    try:
        out, _ = p.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        p.kill()
        out, _ = p.communicate(timeout=5)
    return out or ""


def _read(path: Path) -> dict[str, list[tuple[int, int, int]]]:
    got: dict[str, list[tuple[int, int, int]]] = {}
    if not path.exists():
        return got
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) == 6:  # a line cut by SIGKILL is ignored
            got.setdefault(parts[0], []).append((int(parts[1]), int(parts[2]), int(parts[3])))
            assert 0 <= float(parts[4]) < 30, line  # the publish time in the attachment: a moment ago
            assert float(parts[5]) > 1, line  # every agent here runs faster than real time: a declared run
    return got


# ------------------------------------------------------------------ tests

pytestmark = pytest.mark.network


def test_subscriber_process_receives_consecutive_sequences_and_buffer_rolls(tmp_path: Path, free_port,
                                                                            wait_for) -> None:
    port = free_port()
    agent = _spawn("agent", str(port), str(tmp_path / "buf"), "4", "20", str(64 * 1024), log=tmp_path / "agent.log")
    sub = None
    try:
        sub = _spawn("sub", str(port), str(tmp_path / "s.txt"), "2", log=tmp_path / "sub.log")
        assert wait_for(lambda: sub.poll() is not None, 20)
        got = _read(tmp_path / "s.txt")
        assert set(got) == set(ZONES)
        for z, rows in got.items():
            seqs = [r[0] for r in rows]
            assert len(seqs) >= 20, (z, len(seqs))
            assert np.all(np.diff(seqs) == 1), f"{z}: gaps or reordering in {seqs}"
            assert all(att == seq for seq, _, att in rows)  # attachment: the sequence number, then the publish time
            assert all(t == T0 + seq * NS for seq, t, _ in rows)
        assert wait_for(lambda: agent.poll() is not None, 20)
        out = _stop(agent)
        err = (tmp_path / "agent.log").read_text()
        assert "DONE" in out
        # 200 points at 20 samples/s overflow a 64 KiB buffer: the oldest segment goes, logged
        assert "dropped oldest buffer segment fac-live_00000000.mcap" in err
        assert not (tmp_path / "buf" / "fac-live_00000000.mcap").exists()
    finally:
        if sub is not None:
            _stop(sub)
        _stop(agent)


def test_outage_and_backfill_leave_zero_missing_sequence_numbers(tmp_path: Path, free_port, wait_for) -> None:
    import zenoh

    from twin.telemetry.keyspace import zenoh_config
    from twin.telemetry.schema import decode_zone_sample

    port = free_port()
    agent = _spawn("agent", str(port), str(tmp_path / "buf"), "20", "20", str(64 * 1024 * 1024),
                   log=tmp_path / "agent.log")
    subs: list[subprocess.Popen[str]] = []
    try:
        first = tmp_path / "a.txt"
        subs.append(_spawn("sub", str(port), str(first), "30", log=tmp_path / "sub-a.log"))
        assert wait_for(lambda: sum(len(v) for v in _read(first).values()) >= 40, 15)
        os.kill(subs[0].pid, signal.SIGKILL)  # the cloud side dies; the agent keeps publishing
        subs[0].wait(timeout=10)
        time.sleep(1.5)  # ~30 samples per zone published to nobody
        second = tmp_path / "b.txt"
        subs.append(_spawn("sub", str(port), str(second), "30", log=tmp_path / "sub-b.log"))
        assert wait_for(lambda: all(len(_read(second).get(z, [])) >= 10 for z in ZONES), 15)
        a, b = _read(first), _read(second)
        sess = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
        try:
            for z in ZONES:
                last_a = max(t for _, t, _ in a[z])
                first_b = min(t for _, t, _ in b[z])
                assert first_b - last_a > 10 * NS, "expected an outage of many samples"
                sel = f"canopy/{FAC}/history?zone={z};start={last_a + 1};end={first_b}"
                replies = list(sess.get(sel, timeout=10.0, consolidation=zenoh.ConsolidationMode.NONE))
                assert all(r.ok is not None for r in replies), [str(r.err.payload.to_string()) for r in replies if r.err]
                hist = [decode_zone_sample(r.ok.payload.to_bytes()) for r in replies]
                assert all(h.zone_id == z and last_a < h.t_ns < first_b for h in hist)
                seen = {s for s, _, _ in a[z]} | {h.sequence for h in hist} | {s for s, _, _ in b[z]}
                lo, hi = min(seen), max(seen)
                missing = sorted(set(range(lo, hi + 1)) - seen)
                assert missing == [], f"{z}: missing sequence numbers {missing[:20]}"
                assert len(hist) == (first_b - last_a) // NS - 1
            # a bad selector gets an error reply that says what was expected
            bad = list(sess.get(f"canopy/{FAC}/history?zone=nope", timeout=5.0))
            assert len(bad) == 1 and bad[0].err is not None
            assert "expected one of" in bad[0].err.payload.to_string()
        finally:
            sess.close()
    finally:
        for s in subs:
            _stop(s)
        _stop(agent)


def test_recipe_accepted_and_rejected_acks_with_reasons(tmp_path: Path, free_port, wait_for) -> None:
    import zenoh

    from twin.telemetry.keyspace import zenoh_config

    port = free_port()
    agent = _spawn("agent", str(port), str(tmp_path / "buf"), "20", "5", str(16 * 1024 * 1024),
                   log=tmp_path / "agent.log")
    acks: list[dict] = []
    try:
        sess = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
        try:
            sess.declare_subscriber(f"canopy/{FAC}/ack", lambda s: acks.append(json.loads(s.payload.to_bytes())))
            stage = {
                "name": "grow", "duration_days": 30, "vpd_day_kpa": 0.9, "vpd_night_kpa": 0.6,
                "t_min_c": 20.0, "t_max_c": 24.0, "rh_min_pct": 55.0, "rh_max_pct": 80.0,
                "photoperiod_h": 16.0, "ppfd_umol_m2_s": 250.0, "co2_ppm": 900.0, "ec_ms_cm": 1.6,
                "irrigation": {"events_per_day": 6, "volume_l_m2": 1.0},
            }
            good = {"id": "good-1", "crop": "lettuce", "stages": [stage]}
            bad = {"id": "bad-1", "crop": "lettuce", "stages": [stage | {"co2_ppm": 1900.0}]}

            def send_until_ack(recipe: dict) -> dict:
                for _ in range(5):  # the first put can race the subscription's propagation
                    sess.put(f"canopy/{FAC}/recipe", json.dumps(recipe).encode())
                    if wait_for(lambda: any(a["recipe_id"] == recipe["id"] for a in acks), 2.0):
                        return next(a for a in acks if a["recipe_id"] == recipe["id"])
                raise AssertionError(f"no ack for {recipe['id']}; acks {acks}")

            ok = send_until_ack(good)
            assert ok["accepted"] is True and ok["reason"] == "ok" and ok["facility_id"] == FAC
            no = send_until_ack(bad)
            assert no["accepted"] is False
            assert "co2_ppm expected <= 1500.0 ppm (guardrail), found 1900.0" in no["reason"]
        finally:
            sess.close()
        cached = json.loads((tmp_path / "buf" / "recipe.json").read_text())
        assert cached["id"] == "good-1"  # the accepted one is cached, the rejected one is not
    finally:
        _stop(agent)


if __name__ == "__main__":
    mode = sys.argv[1]
    if mode in ("agent", "agent-dial"):
        _agent_main(int(sys.argv[2]), sys.argv[3], float(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6]),
                    dial=mode == "agent-dial")
    elif mode == "sub":
        _sub_main(int(sys.argv[2]), sys.argv[3], float(sys.argv[4]))
    else:
        raise SystemExit(f"expected mode agent or sub, found {mode!r}")


def test_edge_first_agent_runs_without_cloud_and_backfills_when_it_appears(tmp_path: Path, free_port, wait_for) -> None:
    """The agent dials a cloud endpoint where nobody listens yet; it samples and buffers anyway.
    When the cloud starts listening, the agent's connection retry finds it and the whole period
    without cloud is served from the buffer."""
    import zenoh

    from twin.telemetry.keyspace import zenoh_config
    from twin.telemetry.schema import decode_zone_sample

    port = free_port()
    agent = _spawn("agent-dial", str(port), str(tmp_path / "buf"), "30", "20", str(64 * 1024 * 1024),
                   log=tmp_path / "agent.log")
    try:
        time.sleep(2.0)  # ~40 samples per zone with no cloud
        live: list[int] = []
        sess = zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
        try:
            sess.declare_subscriber(f"canopy/{FAC}/z1/telemetry",
                                    lambda s: live.append(decode_zone_sample(s.payload.to_bytes()).sequence))
            assert wait_for(lambda: len(live) >= 5, 20), "the agent never reached the cloud endpoint"
            first_live = min(live)
            assert first_live >= 30, "expected the agent to have sampled while the cloud was away"
            replies = list(sess.get(f"canopy/{FAC}/history?zone=z1;end={T0 + first_live * NS}", timeout=10.0,
                                    consolidation=zenoh.ConsolidationMode.NONE))
            hist = [decode_zone_sample(r.ok.payload.to_bytes()).sequence for r in replies if r.ok is not None]
            assert hist == list(range(first_live))  # nothing lost while the buffer held it
        finally:
            sess.close()
    finally:
        _stop(agent)
