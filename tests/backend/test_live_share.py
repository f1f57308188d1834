"""Live-ingest workers that split the key space by facility, behind a Zenoh router (the scale-out
of docs/ingest.md, "How it scales"), and the share's checks on the other entry points."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa

from backend.archive import LocalStore
from backend.ingest.live.ingest import LiveIngest
from backend.ingest.live.records import LiveIngestError
from backend.ingest.mqtt_bridge import MqttBridge

from .test_live import FAC, NS, T0, ZONES, _msg, _value, mqtt_publisher

FAC2 = "live-fac2"


@pytest.fixture
def two_facilities(committed_engine, register_facility) -> None:
    register_facility(committed_engine, FAC, ZONES)
    register_facility(committed_engine, FAC2, ZONES)


def _counts(engine) -> dict[tuple[str, str], int]:
    """Samples in the 1-minute rollups per (facility, zone) (point 0's count)."""
    with engine.connect() as conn:
        rows = conn.execute(sa.text(
            "SELECT z.facility_id, z.key, sum(r.n) FROM rollup_1m r JOIN points p ON p.id = r.point_id "
            "JOIN zones z ON z.id = p.zone_id WHERE p.index = 0 GROUP BY 1, 2")).all()
    return {(f, z): int(n) for f, z, n in rows}


def test_a_share_must_name_valid_facilities(committed_engine, tmp_path: Path) -> None:
    store = LocalStore(tmp_path / "a")
    with pytest.raises(LiveIngestError, match=r"facilities: facility: expected 1\.\.64 characters .* found 'a/b'"):
        LiveIngest(committed_engine, store, zenoh_enabled=False, facilities=["a/b"])
    with pytest.raises(LiveIngestError, match="expected at least one facility id"):
        LiveIngest(committed_engine, store, zenoh_enabled=False, facilities=[])
    ing = LiveIngest(committed_engine, store, zenoh_enabled=False, facilities=["gh-2", "gh-1"], spool_dir=tmp_path / "s1")
    assert ing.key_exprs == ["canopy/gh-1/*/telemetry", "canopy/gh-2/*/telemetry"]
    assert ing.mqtt_topics == ["canopy/gh-1/+/telemetry", "canopy/gh-2/+/telemetry"]
    everyone = LiveIngest(committed_engine, store, zenoh_enabled=False, spool_dir=tmp_path / "s2")
    assert everyone.key_exprs == ["canopy/*/*/telemetry"] and everyone.mqtt_topics == ["canopy/+/+/telemetry"]


def test_a_message_outside_the_share_is_rejected_and_changes_nothing(committed_engine, two_facilities,
                                                                      tmp_path: Path) -> None:
    ing = LiveIngest(committed_engine, LocalStore(tmp_path / "a"), zenoh_enabled=False, facilities=[FAC],
                     flush_interval_s=0.1, spool_dir=tmp_path / "sp")
    with ing:
        ing.enqueue(f"canopy/{FAC2}/z1/telemetry", _msg("z1", 0, fac=FAC2))
        ing.enqueue(f"canopy/{FAC}/z1/telemetry", _msg("z1", 0))
        assert ing.wait_idle(timeout_s=10)
    assert ing.stats.committed == 1 and ing.stats.rejected == {"not_in_share": 1}
    assert _counts(committed_engine) == {(FAC, "z1"): 1}


@pytest.mark.network
def test_two_workers_behind_a_router_split_the_key_space(committed_engine, two_facilities, tmp_path: Path, free_port,
                                                         wait_for) -> None:
    """A router (library router mode, as `canopy ingest-live router` runs it), two workers in client
    mode with disjoint shares, an edge in client mode publishing both facilities: each worker
    receives only its share, and every sample is rolled up exactly once."""
    import zenoh

    from twin.telemetry.keyspace import zenoh_config

    port = free_port()
    router = zenoh.open(zenoh_config(mode="router", listen=[f"tcp/127.0.0.1:{port}"]))
    client = dict(mode="client", connect=[f"tcp/127.0.0.1:{port}"])
    store = LocalStore(tmp_path / "archive")
    workers = {fac: LiveIngest(committed_engine, store, session_config=zenoh_config(**client), facilities=[fac],
                               flush_interval_s=0.1, spool_dir=tmp_path / f"spool-{fac}", backfill=False)
               for fac in (FAC, FAC2)}
    edge = zenoh.open(zenoh_config(**client))
    n = 40
    try:
        for w in workers.values():
            w.start()
        pubs = {fac: edge.declare_publisher(f"canopy/{fac}/z1/telemetry", congestion_control=zenoh.CongestionControl.BLOCK)
                for fac in workers}
        for fac, w in workers.items():  # resend the first sample until the subscription has propagated
            for _ in range(100):
                pubs[fac].put(_msg("z1", 0, fac=fac))
                if wait_for(lambda: w.stats.received + len(w._queue) > 0, 0.1):
                    break
        for k in range(1, n):
            for fac in workers:
                pubs[fac].put(_msg("z1", k, fac=fac))
        for w in workers.values():
            assert wait_for(lambda: w.stats.received >= n, 15), w.summary()
            assert w.wait_idle(timeout_s=15)
    finally:
        for w in workers.values():
            w.stop()
        edge.close()
        router.close()
    for fac, w in workers.items():
        assert w.stats.rejected.get("not_in_share", 0) == 0  # the router never routed the other share here
        assert w.stats.committed == n
    assert _counts(committed_engine) == {(FAC, "z1"): n, (FAC2, "z1"): n}
    with committed_engine.connect() as conn:  # the values too: point 3 of both facilities
        sums = dict(conn.execute(sa.text(
            "SELECT z.facility_id, sum(r.vsum) FROM rollup_1m r JOIN points p ON p.id = r.point_id "
            "JOIN zones z ON z.id = p.zone_id WHERE p.index = 3 GROUP BY 1")).all())
    exp = sum(float(np.float32(_value(3, T0 + i * NS))) for i in range(n))
    assert sums == {FAC: pytest.approx(exp, rel=1e-9), FAC2: pytest.approx(exp, rel=1e-9)}


@pytest.mark.network
def test_mqtt_bridge_of_a_share_subscribes_to_its_facilities_only(committed_engine, two_facilities,
                                                                    tmp_path: Path, wait_for) -> None:
    ing = LiveIngest(committed_engine, LocalStore(tmp_path / "a"), zenoh_enabled=False, facilities=[FAC2],
                     flush_interval_s=0.1, spool_dir=tmp_path / "sp")
    with mqtt_publisher("canopy-test-share-pub") as c:
        ing.start()
        bridge = MqttBridge("127.0.0.1", 1883, sink=ing, topics=ing.mqtt_topics, client_id="canopy-test-share")
        bridge.start()
        try:
            for i in range(10):
                c.publish(f"canopy/{FAC}/z1/telemetry", _msg("z1", i), qos=1).wait_for_publish(5)
                c.publish(f"canopy/{FAC2}/z1/telemetry", _msg("z1", i, fac=FAC2), qos=1).wait_for_publish(5)
            assert wait_for(lambda: ing.stats.received >= 10, 10), ing.summary()
            assert ing.wait_idle(timeout_s=10)
        finally:
            bridge.stop()
            ing.stop()
    assert bridge.received == 10 and ing.stats.rejected == {}  # the broker sent only the share's topic
    assert _counts(committed_engine) == {(FAC2, "z1"): 10}


def test_router_command_runs_and_stops(tmp_path: Path, free_port) -> None:
    port = free_port()
    r = subprocess.run([str(Path(sys.executable).parent / "canopy"), "ingest-live", "router", "--listen",
                        f"tcp/127.0.0.1:{port}", "--duration", "1"], capture_output=True, text=True, timeout=60,
                       cwd=str(Path(__file__).resolve().parents[2]))
    assert r.returncode == 0, r.stderr
    assert f"listening on ['tcp/127.0.0.1:{port}']" in r.stdout
