"""Live ingest against a real edge agent, in separate processes, over Zenoh on 127.0.0.1.

The edge agent (``twin.edge.EdgeAgent``) runs in a child process listening on an explicit
loopback endpoint with scouting off; the live ingest runs in other child processes that dial it
(one is SIGKILLed mid-stream, the next one must backfill the gap from the edge's history). The
expected rollups are computed independently from the source's closed form. Every wait is
bounded and every child has its own time limit.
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
import sqlalchemy as sa

ROOT = Path(__file__).resolve().parents[2]
NS = 1_000_000_000
T0 = 1_780_000_000 * NS
FAC = "edge-live"
ZONES = {"z1": 12, "z2": 200}


class SineSource:
    """Point j of every zone: 20 + j/10 + sin(2π (t mod 60 s) / 60 s)."""

    def __init__(self, zones: dict[str, int]) -> None:
        self.n = zones

    def next_sample(self, t_ns: int) -> dict[str, np.ndarray]:
        s = math.sin(2 * math.pi * (t_ns % (60 * NS)) / (60 * NS))
        return {z: 20.0 + np.arange(n) / 10 + s for z, n in self.n.items()}

    def apply_recipe(self, recipe: object) -> None:
        pass


def _cat(n: int):
    from twin.telemetry.schema import PointInfo

    return [PointInfo(index=i, name=f"p_{i}", quantity="x", unit="1") for i in range(n)]


# ------------------------------------------------------------------ child processes


def _watch(path: Path, event, max_s: float) -> None:
    end = time.monotonic() + max_s
    while time.monotonic() < end and not path.exists():
        time.sleep(0.05)
    event.set()


def _agent_main(port: int, buffer_dir: str, stop_file: str, max_s: float, speed: float) -> None:
    import threading

    from twin.edge import EdgeAgent
    from twin.telemetry.keyspace import zenoh_config

    agent = EdgeAgent(FAC, {z: _cat(n) for z, n in ZONES.items()}, SineSource(ZONES),
                      session_config=zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]),
                      buffer_dir=buffer_dir, buffer_max_bytes=64 * 2**20, speed=speed, t0_ns=T0,
                      simulated=False)  # a fast replay of past times, stored as the facility's data
    agent.start()
    print("READY", flush=True)
    stop = threading.Event()
    threading.Thread(target=_watch, args=(Path(stop_file), stop, max_s), daemon=True).start()
    agent.run(stop_event=stop)
    agent.close()
    print(f"DONE {agent.samples_taken}", flush=True)


def _ingest_main(port: int, db_url: str, archive: str, spool: str, go_file: str, stop_file: str, max_s: float) -> None:
    import logging

    from backend.archive import LocalStore
    from backend.db.engine import make_engine
    from backend.ingest.live.ingest import LiveIngest
    from twin.telemetry.keyspace import zenoh_config

    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(name)s %(levelname)s %(message)s")
    eng = make_engine(db_url)
    ing = LiveIngest(eng, LocalStore(archive), session_config=zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]),
                     flush_interval_s=0.2, segment_seconds=600, fold_interval_s=0.5, recover_interval_s=1.0,
                     spool_dir=spool, history_timeout_s=20)
    print("READY", flush=True)  # imports done (slow on a loaded machine); start when told
    end = time.monotonic() + max_s
    while time.monotonic() < end and not Path(go_file).exists():
        time.sleep(0.02)
    ing.start()
    while time.monotonic() < end and not Path(stop_file).exists():
        time.sleep(0.05)
    ing.wait_idle(timeout_s=20)
    ing.stop()
    print("SUMMARY " + json.dumps(ing.summary()), flush=True)
    eng.dispose()


def _start(*args: str, log: Path) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with open(log, "w") as err:
        return subprocess.Popen([sys.executable, __file__, *args], cwd=ROOT, env=env, text=True,
                                stdout=subprocess.PIPE, stderr=err)


def _ready(p: subprocess.Popen[str], log: Path) -> subprocess.Popen[str]:
    assert p.stdout is not None
    args = p.args[2:]
    line = p.stdout.readline()  # bounded: the child exits (EOF) on any start-up error
    if line.strip() != "READY":
        p.kill()
        p.wait(timeout=10)
        raise AssertionError(f"child {args[0]} did not start: {line!r} {log.read_text()}")
    return p


def _stop(p: subprocess.Popen[str], timeout_s: float = 30) -> str:
    try:
        out, _ = p.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        p.kill()
        out, _ = p.communicate(timeout=5)
    return out or ""


def _counts(engine) -> dict[str, int]:
    """Samples rolled up per zone (n of point 0 summed over its 1-minute buckets)."""
    with engine.connect() as conn:
        rows = conn.execute(sa.text(
            "SELECT z.key, coalesce(sum(r.n), 0) FROM zones z JOIN points p ON p.zone_id = z.id AND p.index = 0 "
            "LEFT JOIN rollup_1m r ON r.point_id = p.id GROUP BY z.key")).all()
    return {r[0]: int(r[1]) for r in rows}


pytestmark = pytest.mark.network


@pytest.fixture
def registered(committed_engine, register_facility) -> None:
    register_facility(committed_engine, FAC, ZONES, name="Edge live")


def test_edge_to_rollups_kill_restart_backfills_with_zero_missing(committed_engine, registered, db_url,
                                                                   tmp_path: Path, free_port, wait_for) -> None:
    from backend.archive import LocalStore
    from backend.ingest.query import zone_coverage

    port = free_port()
    stop_agent, go_a, go_b = tmp_path / "stop-agent", tmp_path / "go-a", tmp_path / "go-b"
    args = [str(port), db_url, str(tmp_path / "archive")]
    go_a.touch()
    procs = [_start("agent", str(port), str(tmp_path / "buf"), str(stop_agent), "90", "20", log=tmp_path / "agent.log"),
             _start("ingest", *args, str(tmp_path / "spool-a"), str(go_a), str(tmp_path / "stop-a"), "90",
                    log=tmp_path / "ingest-a.log"),
             _start("ingest", *args, str(tmp_path / "spool-b"), str(go_b), str(tmp_path / "stop-b"), "90",
                    log=tmp_path / "ingest-b.log")]
    try:
        agent, ing_a, ing_b = (_ready(p, tmp_path / n) for p, n in
                               zip(procs, ("agent.log", "ingest-a.log", "ingest-b.log")))
        assert wait_for(lambda: min(_counts(committed_engine).values()) >= 40, 30, 0.1), _counts(committed_engine)
        os.kill(ing_a.pid, signal.SIGKILL)  # the cloud side dies; the edge keeps publishing
        ing_a.wait(timeout=10)
        at_kill = _counts(committed_engine)
        time.sleep(2.0)  # ~40 samples per zone published to nobody
        go_b.touch()  # the restarted ingest (a new process) starts
        assert wait_for(lambda: min(_counts(committed_engine).values()) >= max(at_kill.values()) + 100, 30, 0.1), \
            (at_kill, _counts(committed_engine), (tmp_path / "ingest-b.log").read_text()[-2000:])
        stop_agent.touch()
        out = _stop(agent, timeout_s=30)
        assert "DONE" in out, (tmp_path / "agent.log").read_text()
        n_taken = int(out.split("DONE")[1].split()[0])
        done = wait_for(lambda: _counts(committed_engine) == {z: n_taken for z in ZONES}, 20, 0.1)
        (tmp_path / "stop-b").touch()
        out_b = _stop(ing_b)
        assert "SUMMARY " in out_b, (tmp_path / "ingest-b.log").read_text()[-3000:]
        summary = json.loads(out_b.split("SUMMARY ", 1)[1])
        if not done:
            with committed_engine.connect() as conn:
                cov = conn.execute(sa.text("SELECT zone_id, object_id, (start_ns - :t0) / 1e9, (end_ns - :t0) / 1e9, "
                                           "n_samples FROM zone_coverage ORDER BY zone_id, start_ns"), {"t0": T0}).all()
                b = conn.execute(sa.text("SELECT p.zone_id, r.bucket, r.n FROM rollup_1m r JOIN points p ON "
                                         "p.id = r.point_id WHERE p.index = 0 ORDER BY 1, 2")).all()
            raise AssertionError(f"{_counts(committed_engine)} {n_taken} {summary} {cov} {b}")
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            _stop(p, timeout_s=10)
    assert all(at_kill[z] < n_taken - 20 for z in ZONES)  # the restart had a real gap to fill
    assert summary["backfilled"] >= 2 * 40 and summary["gaps"] >= 2, summary
    # live puts carry the publish time: every live sample the restarted worker committed is timed
    assert summary["publish_latency_count"] > 0 and 0 < summary["publish_latency_p99_s"] < 60, summary
    assert summary["publish_latency_p99_s"] <= summary["age_p99_s"], summary  # published after sampling
    # every sample once: counts and sums per point against the source's closed form
    ts = T0 + np.arange(n_taken, dtype=np.int64) * NS
    s = np.sin(2 * np.pi * (ts % (60 * NS)) / (60 * NS))
    with committed_engine.connect() as conn:
        rows = conn.execute(sa.text(
            "SELECT z.key, p.index, sum(r.n), sum(r.vsum), min(r.vmin), max(r.vmax) FROM rollup_1m r "
            "JOIN points p ON p.id = r.point_id JOIN zones z ON z.id = p.zone_id GROUP BY z.key, p.index")).all()
        assert len(rows) == sum(ZONES.values())
        for z, j, n, vsum, vmin, vmax in rows:
            v = (20.0 + j / 10 + s).astype(np.float32).astype(np.float64)
            assert n == n_taken
            assert vsum == pytest.approx(v.sum(), rel=1e-9), (z, j)
            assert (vmin, vmax) == (pytest.approx(v.min()), pytest.approx(v.max()))
        for z in ZONES:
            zid = conn.execute(sa.text("SELECT id FROM zones WHERE key = :k"), {"k": z}).scalar()
            cov = zone_coverage(conn, zid)
            assert cov["gaps"] == [] and (cov["start_ns"], cov["end_ns"]) == (T0, int(ts[-1])), cov
        objs = conn.execute(sa.text("SELECT original_name, sha256 FROM archive_objects WHERE source = 'live'")).all()
    names = [o[0] for o in objs]
    assert any(n.startswith(f"backfill/{FAC}/") for n in names), names
    # ingest A died with its segment open; B found its owner lock free, archived it from its committed
    # rows, and archived its own segment at stop
    assert sum(n.startswith(f"live/{FAC}/") for n in names) == 2, names
    assert not any(n.startswith("live-open/") for n in names), names
    assert summary["segments_recovered"] == 1 and summary["segments_closed"] == 1, summary
    store = LocalStore(tmp_path / "archive")
    assert all(store.exists(sha) for _, sha in objs)
    with committed_engine.connect() as conn:
        assert conn.execute(sa.text("SELECT count(*) FROM live_samples")).scalar() == 0  # folded and archived
        # the archived segments and backfill files hold every sample exactly once per zone
        raw = conn.execute(sa.text("SELECT sum(c.message_count) FROM archive_channels c JOIN archive_objects o "
                                   "ON o.id = c.object_id WHERE o.source = 'live'")).scalar()
    assert raw >= n_taken * len(ZONES)


if __name__ == "__main__":
    mode = sys.argv[1]
    if mode == "agent":
        _agent_main(int(sys.argv[2]), sys.argv[3], sys.argv[4], float(sys.argv[5]), float(sys.argv[6]))
    elif mode == "ingest":
        _ingest_main(int(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5], sys.argv[6], sys.argv[7],
                     float(sys.argv[8]))
    else:
        raise SystemExit(f"expected mode agent or ingest, found {mode!r}")
