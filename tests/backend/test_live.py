"""Live ingest over real Zenoh on 127.0.0.1 (in one process: a publisher session and the ingest's
session talk over an explicit loopback endpoint, scouting off) and over a real Mosquitto."""

from __future__ import annotations

import contextlib
import math
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa

from backend.archive import LocalStore
from backend.db.models_ingest import INGEST_TABLES
from backend.ingest import ingest_file
from backend.ingest.live.ingest import LiveIngest, port_open
from backend.ingest.live.stats import LatencyHistogram
from backend.ingest.mqtt_bridge import MqttBridge, MqttBridgeError, parse_hostport
from twin.telemetry.schema import PointInfo, encode_block, make_layout
from twin.telemetry.writer import TelemetryWriter

NS = 1_000_000_000
T0 = 1_780_000_000 * NS
FAC = "live-fac"
ZONES = {"z1": 5, "z2": 40}


def _value(j: int, t_ns: int) -> float:
    """Point j at time t: 20 + j/10 + sin(2π t / 60 s) (exact in float32 to ~1e-6)."""
    return 20.0 + j / 10 + math.sin(2 * math.pi * (t_ns % (60 * NS)) / (60 * NS))


def _msg(zone: str, k: int, *, fac: str = FAC, n: int | None = None) -> bytes:
    n = ZONES[zone] if n is None else n
    t = T0 + k * NS
    lay = make_layout(facility_id=fac, zone_id=zone, n_points=n)
    v = np.array([[_value(j, t) for j in range(n)]], dtype=np.float64)
    return encode_block(lay, t_ns=np.array([t]), sequence=np.array([k]), values=v).tobytes()


def _cat(n: int) -> list[PointInfo]:
    return [PointInfo(index=i, name=f"p_{i}", quantity="x", unit="1") for i in range(n)]


@pytest.fixture
def registered(committed_engine, register_facility) -> None:
    """Facility :data:`FAC` with the zones of :data:`ZONES` and their points."""
    register_facility(committed_engine, FAC, ZONES)


@contextlib.contextmanager
def mqtt_publisher(client_id: str):
    """A connected paho client on the local broker (the test is skipped when none listens)."""
    if not port_open("127.0.0.1", 1883):
        pytest.skip("no MQTT broker listens on 127.0.0.1:1883 (start Mosquitto to run this test)")
    import paho.mqtt.client as mqtt

    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id)
    c.connect("127.0.0.1", 1883)
    c.loop_start()
    try:
        yield c
    finally:
        c.loop_stop()
        c.disconnect()


def _snapshot(engine, store: LocalStore) -> dict:
    with engine.connect() as conn:
        counts = {t: conn.execute(sa.text(f"SELECT count(*) FROM {t}")).scalar()
                  for t in (*INGEST_TABLES, "facilities", "zones", "points")}
        n = conn.execute(sa.text("SELECT coalesce(sum(n), 0), coalesce(sum(vsum), 0) FROM rollup_1m")).one()
    return {"counts": counts, "rollup": tuple(n), "archive": sorted(store.keys())}


def _point_sums(engine, res: str = "1m") -> dict[tuple[str, int], tuple[int, float]]:
    with engine.connect() as conn:
        rows = conn.execute(sa.text(
            f"SELECT z.key, p.index, sum(r.n), sum(r.vsum) FROM rollup_{res} r JOIN points p ON p.id = r.point_id "
            "JOIN zones z ON z.id = p.zone_id GROUP BY z.key, p.index")).all()
    return {(r[0], r[1]): (int(r[2]), float(r[3])) for r in rows}


def _expected_sums(ks: dict[str, list[int]]) -> dict[tuple[str, int], tuple[int, float]]:
    return {(z, j): (len(k), sum(float(np.float32(_value(j, T0 + i * NS))) for i in k))
            for z, k in ks.items() for j in range(ZONES[z])}


def _assert_sums(engine, ks: dict[str, list[int]]) -> None:
    got = _point_sums(engine)
    exp = _expected_sums(ks)
    assert set(got) == set(exp)
    for key, (n, s) in exp.items():
        assert got[key][0] == n, (key, got[key], n)
        assert got[key][1] == pytest.approx(s, rel=1e-9, abs=1e-6), key


def test_latency_histogram_percentiles_against_numpy() -> None:
    rng = np.random.default_rng(1)
    x = rng.lognormal(mean=-3, sigma=1.0, size=20_000)
    h = LatencyHistogram(bins_per_decade=100)
    h.add(x[:7000])
    h.add(x[7000:])
    assert h.count == x.size
    for q in (50, 90, 99):
        ref = np.percentile(x, q)
        got = h.percentile(q)
        assert ref <= got * 1.0001 and got <= ref * 10 ** (1 / 100) * 1.0001, (q, ref, got)
    assert LatencyHistogram().percentile(99) is None


def test_parse_hostport() -> None:
    assert parse_hostport("127.0.0.1:1884") == ("127.0.0.1", 1884)
    assert parse_hostport("broker") == ("broker", 1883)
    with pytest.raises(MqttBridgeError, match="expected an integer port, found 'x'"):
        parse_hostport("h:x")


@pytest.fixture
def live_pair(committed_engine, registered, tmp_path: Path, free_port):
    import zenoh

    from twin.telemetry.keyspace import zenoh_config

    port = free_port()
    store = LocalStore(tmp_path / "archive")
    ing = LiveIngest(committed_engine, store, session_config=zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]),
                     flush_interval_s=0.1, segment_seconds=600, spool_dir=tmp_path / "spool", backfill=False)
    ing.start()
    pub = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        yield ing, pub, store
    finally:
        ing.stop()
        pub.close()


def _put_until_received(wait_for, ing: LiveIngest, pub, key: str, payloads: list[bytes], *, expect: int) -> None:
    """Zenoh routes a put only once the subscription has propagated: resend the first message until
    the ingest has seen it, then the rest (duplicates are dropped by the ingest and counted)."""
    import zenoh

    p = pub.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    base = ing.stats.received + len(ing._queue)
    for _ in range(50):
        p.put(payloads[0])
        if wait_for(lambda: ing.stats.received + len(ing._queue) > base, 0.2):
            break
    for m in payloads[1:]:
        p.put(m)
    assert wait_for(lambda: ing.stats.received >= expect, 10), ing.summary()
    p.undeclare()


@pytest.mark.network
def test_live_samples_are_rolled_up_archived_and_not_double_counted_by_upload(live_pair, committed_engine, wait_for,
                                                                              tmp_path: Path) -> None:
    ing, pub, store = live_pair
    ks = {"z1": list(range(0, 90)), "z2": list(range(0, 90))}
    for z, k in ks.items():
        _put_until_received(wait_for, ing, pub, f"canopy/{FAC}/{z}/telemetry", [_msg(z, i) for i in k],
                            expect=sum(len(v) for v in ks.values()) if z == "z2" else len(k))
    assert ing.wait_idle(timeout_s=10)
    assert ing.stats.committed == 180
    _assert_sums(committed_engine, ks)
    with committed_engine.connect() as conn:
        cov = conn.execute(sa.text("SELECT z.key, c.start_ns, c.end_ns, c.n_samples FROM zone_coverage c "
                                   "JOIN zones z ON z.id = c.zone_id ORDER BY z.key")).all()
    assert [(r[0], r[1], r[2], r[3]) for r in cov] == [(z, T0, T0 + 89 * NS, 90) for z in ("z1", "z2")]
    # the same samples in a file uploaded later add nothing to the rollups
    f = tmp_path / "again.mcap"
    with TelemetryWriter(f, facility_id=FAC, fleet="", seed=0, generator_version="t") as w:
        for z in ZONES:
            w.add_zone(z, _cat(ZONES[z]))
            t = T0 + np.arange(100) * NS
            w.write_block(z, t, np.array([[_value(j, int(tt)) for j in range(ZONES[z])] for tt in t]))
    res = ingest_file(f, engine=committed_engine, store=store, source="cli")
    assert res.overlap_samples_skipped == 180  # samples 0..89 of both zones: already live
    ks2 = {z: list(range(100)) for z in ZONES}
    _assert_sums(committed_engine, ks2)  # samples 90..99 counted once, from the file
    # stop closes the segment: archived under its real sha256 with its channel index
    ing.stop()
    with committed_engine.connect() as conn:
        live = conn.execute(sa.text("SELECT sha256, size_bytes, message_count, channel_count, original_name, "
                                    "start_ns, end_ns FROM archive_objects WHERE source = 'live'")).one()
        chans = conn.execute(sa.text("SELECT c.topic, c.message_count FROM archive_channels c JOIN archive_objects o "
                                     "ON o.id = c.object_id WHERE o.source = 'live' ORDER BY topic")).all()
    assert live.message_count == 180 and live.channel_count == 2
    assert live.original_name.startswith(f"live/{FAC}/") and (live.start_ns, live.end_ns) == (T0, T0 + 89 * NS)
    assert store.exists(live.sha256) and store.local_path(live.sha256).stat().st_size == live.size_bytes
    assert [tuple(c) for c in chans] == [(f"/{FAC}/z1/telemetry", 90), (f"/{FAC}/z2/telemetry", 90)]
    from twin.telemetry.reader import open_telemetry

    with open_telemetry(store.local_path(live.sha256)) as tf:
        b = tf.read_zone_batch("z2", T0, T0 + 100 * NS)
    assert b.t_ns.tolist() == [T0 + i * NS for i in range(90)]
    assert b.values[:, 7] == pytest.approx([np.float32(_value(7, T0 + i * NS)) for i in range(90)])


@pytest.mark.network
def test_unknown_facility_zone_and_bad_payload_are_rejected_and_change_nothing(live_pair, committed_engine,
                                                                              wait_for) -> None:
    ing, pub, store = live_pair
    before = _snapshot(committed_engine, store)
    _put_until_received(wait_for, ing, pub, "canopy/nobody/z1/telemetry",
                        [_msg("z1", i, fac="nobody") for i in range(5)], expect=5)
    _put_until_received(wait_for, ing, pub, f"canopy/{FAC}/z9/telemetry", [_msg("z9", i, n=3) for i in range(2)],
                        expect=7)
    _put_until_received(wait_for, ing, pub, f"canopy/{FAC}/z1/telemetry", [b"not a protobuf message"], expect=8)
    _put_until_received(wait_for, ing, pub, f"canopy/{FAC}/z1/telemetry", [_msg("z1", 0, n=6)], expect=9)
    assert ing.wait_idle(timeout_s=10)
    s = ing.stats
    assert s.rejected == {"unknown_facility": 5, "unknown_zone": 2, "decode": 1, "catalogue": 1}
    assert s.committed == 0
    assert _snapshot(committed_engine, store) == before


@pytest.mark.network
def test_mqtt_publish_of_the_same_bytes_is_ingested(committed_engine, registered, tmp_path: Path, wait_for) -> None:
    store = LocalStore(tmp_path / "archive")
    ing = LiveIngest(committed_engine, store, zenoh_enabled=False, flush_interval_s=0.1, spool_dir=tmp_path / "sp")
    with mqtt_publisher("canopy-test-pub") as c:
        ing.start()
        bridge = MqttBridge("127.0.0.1", 1883, sink=ing)
        bridge.start()
        try:
            for i in range(30):
                c.publish(f"canopy/{FAC}/z2/telemetry", _msg("z2", i), qos=1).wait_for_publish(5)
            c.publish("canopy/nobody/z2/telemetry", _msg("z2", 0, fac="nobody"), qos=1).wait_for_publish(5)
            assert wait_for(lambda: ing.stats.received >= 31, 10), ing.summary()
            assert ing.wait_idle(timeout_s=10)
        finally:
            bridge.stop()
            ing.stop()
    assert ing.stats.committed == 30 and ing.stats.by_transport == {"mqtt": 31}
    assert ing.stats.rejected == {"unknown_facility": 1}
    got = _point_sums(committed_engine)
    exp = _expected_sums({"z2": list(range(30))})
    assert {k: v[0] for k, v in got.items()} == {k: v[0] for k, v in exp.items()}
    assert all(got[k][1] == pytest.approx(exp[k][1], rel=1e-9) for k in exp)


@pytest.mark.network
def test_sequence_jump_is_backfilled_from_the_history_queryable(committed_engine, registered, tmp_path: Path,
                                                                 free_port, wait_for) -> None:
    """Messages 10..19 of z1 never arrive live; the ingest sees the jump 9 -> 20, asks the
    queryable for (t9, t20) and rolls up what comes back: every sample exactly once."""
    import zenoh

    from twin.telemetry.keyspace import zenoh_config

    port = free_port()
    asked: list[str] = []
    held = {i: _msg("z1", i) for i in range(10, 20)}

    def on_query(q) -> None:
        asked.append(str(q.selector))
        p = q.parameters
        lo, hi = int(p.get("start") or 0), int(p.get("end") or 2**63)
        for i, m in held.items():
            if p.get("zone") == "z1" and lo <= T0 + i * NS < hi:
                q.reply(f"canopy/{FAC}/history", m)
        q.drop()

    edge = zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    qable = edge.declare_queryable(f"canopy/{FAC}/history", on_query)
    ing = LiveIngest(committed_engine, LocalStore(tmp_path / "archive"),
                     session_config=zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]), flush_interval_s=0.1,
                     spool_dir=tmp_path / "spool", history_timeout_s=5)
    ing.start()
    try:
        _put_until_received(wait_for, ing, edge, f"canopy/{FAC}/z1/telemetry", [_msg("z1", i) for i in range(10)],
                            expect=10)
        assert ing.wait_idle(timeout_s=10)
        _put_until_received(wait_for, ing, edge, f"canopy/{FAC}/z1/telemetry",
                            [_msg("z1", i) for i in range(20, 30)], expect=20)
        assert ing.wait_idle(timeout_s=15)
    finally:
        ing.stop()
        qable.undeclare()
        edge.close()
    assert any(f"start={T0 + 9 * NS + 1}" in a and f"end={T0 + 20 * NS}" in a for a in asked), asked
    assert ing.stats.backfilled == 10 and ing.stats.committed == 20
    _assert_sums(committed_engine, {"z1": list(range(30))})
    with committed_engine.connect() as conn:
        gaps = conn.execute(sa.text("SELECT id FROM zones WHERE key = 'z1'")).scalar()
        from backend.ingest.query import zone_coverage

        cov = zone_coverage(conn, gaps)
    assert cov["gaps"] == [] and (cov["start_ns"], cov["end_ns"]) == (T0, T0 + 29 * NS)


def _enqueue(ing: LiveIngest, zone: str, ks, *, quality: dict[int, int] | None = None) -> None:
    from twin.telemetry.schema import encode_zone_sample

    for k in ks:
        t = T0 + k * NS
        q = np.zeros(ZONES[zone], dtype=np.uint8)
        if quality and k in quality:
            q[1] = quality[k]
        ing.enqueue(f"canopy/{FAC}/{zone}/telemetry", encode_zone_sample(
            facility_id=FAC, zone_id=zone, t_ns=t, sequence=k, values=[_value(j, t) for j in range(ZONES[zone])],
            quality=q))


def test_open_segment_reads_raw_from_committed_rows_then_archives_with_quality_events(
        committed_engine, registered, tmp_path: Path, wait_for) -> None:
    from backend.ingest.query import read_raw, resolve_point
    from twin.telemetry.schema import QUALITY_STALE

    store = LocalStore(tmp_path / "archive")
    ing = LiveIngest(committed_engine, store, zenoh_enabled=False, flush_interval_s=0.05, fold_interval_s=600,
                     spool_dir=tmp_path / "sp")
    ing.start()
    try:
        _enqueue(ing, "z1", range(0, 40), quality={5: QUALITY_STALE, 9: QUALITY_STALE})
        assert wait_for(lambda: ing.stats.committed == 40, 10), ing.summary()
        with committed_engine.connect() as conn:
            # committed, not folded yet (fold interval 600 s): the rollups are empty, the rows are there
            assert conn.execute(sa.text("SELECT count(*) FROM rollup_1m")).scalar() == 0
            assert conn.execute(sa.text("SELECT sum(n_samples) FROM live_samples WHERE NOT folded")).scalar() == 40
            state = conn.execute(sa.text("SELECT state, original_name FROM archive_objects")).one()
            assert state[0] == "open" and state[1].startswith(f"live-open/{FAC}/")
            raw = read_raw(conn, store, resolve_point(conn, f"{FAC}/z1/p_3"), start_ns=T0 + 10 * NS, end_ns=T0 + 20 * NS)
        assert raw["t_ns"].tolist() == [T0 + k * NS for k in range(10, 20)]
        assert raw["value"] == pytest.approx([np.float32(_value(3, T0 + k * NS)) for k in range(10, 20)])
        assert ing.wait_idle(timeout_s=10)  # asks for a fold and waits for it
        _assert_sums(committed_engine, {"z1": list(range(40))})
    finally:
        ing.stop()
    with committed_engine.connect() as conn:
        obj = conn.execute(sa.text("SELECT id, state, message_count, sha256 FROM archive_objects")).one()
        assert obj.state == "closed" and obj.message_count == 40 and store.exists(obj.sha256)
        ev = conn.execute(sa.text("SELECT e.code, e.sample_count, e.start_ns, e.end_ns, p.name FROM ingest_events e "
                                  "JOIN points p ON p.id = e.point_id WHERE e.object_id = :o"), {"o": obj.id}).all()
        assert [tuple(e) for e in ev] == [("stale", 2, T0 + 5 * NS, T0 + 9 * NS, "p_1")]
        assert conn.execute(sa.text("SELECT count(*) FROM live_samples")).scalar() == 0
        raw = read_raw(conn, store, resolve_point(conn, f"{FAC}/z1/p_3"), start_ns=T0, end_ns=T0 + 40 * NS)
    assert raw["t_ns"].size == 40  # now through the archived MCAP file
    _assert_sums(committed_engine, {"z1": list(range(40))})


def test_two_folders_roll_each_committed_sample_up_once(committed_engine, registered, tmp_path: Path, wait_for) -> None:
    import threading

    store = LocalStore(tmp_path / "archive")
    ing = LiveIngest(committed_engine, store, zenoh_enabled=False, flush_interval_s=0.05, fold_interval_s=600,
                     spool_dir=tmp_path / "sp")
    other = LiveIngest(committed_engine, store, zenoh_enabled=False, fold_interval_s=600, spool_dir=tmp_path / "sp2")
    ing.start()
    try:
        _enqueue(ing, "z2", range(0, 300))
        assert wait_for(lambda: ing.stats.committed == 300, 20), ing.summary()
        folded = []
        ths = [threading.Thread(target=lambda f=f: folded.append(f.fold(max_rows=3))) for f in (ing, other)]
        for th in ths:
            th.start()
        for th in ths:
            th.join(60)
        assert sum(folded) == 300
        _assert_sums(committed_engine, {"z2": list(range(300))})
    finally:
        ing.stop()
    _assert_sums(committed_engine, {"z2": list(range(300))})


def test_first_sample_after_start_up_requests_every_coverage_gap_in_the_horizon(
        committed_engine, registered, tmp_path: Path, wait_for) -> None:
    store = LocalStore(tmp_path / "archive")
    # stored coverage of z1: samples 0..99 and 200..299 (a hole 100..199 left by an earlier outage)
    for name, ks in (("a.mcap", range(0, 100)), ("b.mcap", range(200, 300))):
        f = tmp_path / name
        t = T0 + np.array(list(ks), dtype=np.int64) * NS
        with TelemetryWriter(f, facility_id=FAC, fleet="", seed=0, generator_version="t") as w:
            w.add_zone("z1", _cat(5), first_sequence=int(ks[0]))
            w.write_block("z1", t, np.array([[_value(j, int(tt)) for j in range(5)] for tt in t]))
        ingest_file(f, engine=committed_engine, store=store)
    ing = LiveIngest(committed_engine, store, zenoh_enabled=False, flush_interval_s=0.05, spool_dir=tmp_path / "sp",
                     backfill_horizon_s=3600)
    ing.start()  # no Zenoh: gaps are found and recorded, not queried
    try:
        _enqueue(ing, "z1", range(400, 405))
        _enqueue(ing, "z2", range(400, 405))
        assert wait_for(lambda: ing.stats.committed == 10, 10), ing.summary()
        reqs = sorted(ing.recent_gaps)
    finally:
        ing.stop()
    assert (FAC, "z1", T0 + 99 * NS, T0 + 200 * NS) in reqs  # the old hole
    assert (FAC, "z1", T0 + 299 * NS, T0 + 400 * NS) in reqs  # since the last coverage
    assert (FAC, "z2", 0, T0 + 400 * NS) in reqs  # never covered: everything the edge buffers


def test_segments_rotate_by_wall_time_and_raw_reads_span_them(committed_engine, registered, tmp_path: Path,
                                                              wait_for) -> None:
    from backend.ingest.query import read_raw, resolve_point

    store = LocalStore(tmp_path / "archive")
    ing = LiveIngest(committed_engine, store, zenoh_enabled=False, flush_interval_s=0.05, segment_seconds=0.5,
                     fold_interval_s=0.2, spool_dir=tmp_path / "sp")
    ing.start()
    try:
        _enqueue(ing, "z1", range(0, 20))
        _enqueue(ing, "z2", range(0, 20))
        assert wait_for(lambda: ing.stats.segments_closed >= 1, 10), ing.summary()
        _enqueue(ing, "z1", range(20, 40))
        assert wait_for(lambda: ing.stats.committed == 60, 10), ing.summary()
        assert ing.wait_idle(timeout_s=10)
    finally:
        ing.stop()
    with committed_engine.connect() as conn:
        objs = conn.execute(sa.text("SELECT state, message_count FROM archive_objects WHERE source = 'live' "
                                    "ORDER BY id")).all()
        raw = read_raw(conn, store, resolve_point(conn, f"{FAC}/z1/p_2"), start_ns=T0, end_ns=T0 + 40 * NS)
        left = conn.execute(sa.text("SELECT count(*) FROM live_samples")).scalar()
    assert len(objs) >= 2 and all(o.state == "closed" for o in objs) and sum(o.message_count for o in objs) == 60
    assert raw["t_ns"].tolist() == [T0 + k * NS for k in range(40)] and left == 0
    _assert_sums(committed_engine, {"z1": list(range(40)), "z2": list(range(20))})
