"""The ingest pipeline against a real PostgreSQL server: rollups, idempotency, overlap, bad input."""

from __future__ import annotations

import io
import json
import time
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa
from mcap.writer import CompressionType, Writer
from sqlalchemy.orm import Session

from backend.archive import LocalStore
from backend.db.models import Facility
from backend.db.models_ingest import INGEST_TABLES
from backend.ingest import (
    CatalogueConflict,
    ClockSkew,
    CorruptFile,
    EmptyFile,
    IngestPolicy,
    TruncatedFile,
    UnknownZone,
    WrongSchema,
    ingest_file,
)
from backend.ingest import synth
from backend.errors import UnknownFacility
from backend.ingest.coverage import coverage_intervals, covered
from twin.telemetry.schema import catalogue_to_json, encode_zone_sample, file_descriptor_set

T0 = 1_780_000_000 * 10**9  # 2026-05-28T20:26:40Z [ns]
ZONES = {"bay-1": (500.0, 2500.0), "bay-2": (250.0, 1000.0)}
FAC = "gh-1"


@pytest.fixture
def store(tmp_path) -> LocalStore:
    return LocalStore(tmp_path / "archive")


@pytest.fixture
def facility(committed_engine) -> str:
    with Session(committed_engine) as s:
        s.add(Facility(id=FAC, name="Glass greenhouse", kind="greenhouse", latitude_deg=41.9, longitude_deg=-87.6,
                       elevation_m=180.0, timezone="America/Chicago", climate_zone="continental"))
        s.commit()
    return FAC


def snapshot(engine, store: LocalStore) -> dict:
    """Everything an ingest could change: row counts, partitions, archive listing."""
    with engine.connect() as conn:
        counts = {t: conn.execute(sa.text(f"SELECT count(*) FROM {t}")).scalar()
                  for t in (*INGEST_TABLES, "facilities", "zones", "points")}
        sums = conn.execute(sa.text("SELECT coalesce(sum(n), 0), coalesce(sum(vsum), 0) FROM rollup_1m")).one()
        parts = conn.execute(sa.text(
            "SELECT c.relname FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace "
            "WHERE n.nspname = 'rollup_parts' ORDER BY 1")).scalars().all()
    files = sorted(p.relative_to(store.root).as_posix() for p in store.root.rglob("*") if p.is_file())
    return {"counts": counts, "sums": tuple(sums), "partitions": parts, "files": files}


def rollups(engine, zone: str, point: str, table: str = "rollup_1m") -> list[tuple]:
    with engine.connect() as conn:
        return conn.execute(sa.text(
            f"SELECT extract(epoch FROM r.bucket)::bigint, r.n, r.vmin, r.vmax, r.vsum, r.vsumsq, r.last_value, "
            f"r.last_t_ns FROM {table} r JOIN points p ON p.id = r.point_id JOIN zones z ON z.id = p.zone_id "
            "WHERE z.key = :z AND p.name = :p ORDER BY r.bucket"), {"z": zone, "p": point}).all()


def reference(t_ns: np.ndarray, v: np.ndarray, width_s: int) -> list[tuple]:
    """Per-bucket statistics computed bucket by bucket (independent of the vectorised code)."""
    out = []
    b = t_ns // (width_s * 10**9)
    for key in np.unique(b):
        sel = b == key
        x = v[sel].astype(np.float64)
        tt = t_ns[sel]
        ok = ~np.isnan(x)
        if not ok.any():
            continue
        xs = x[ok]
        out.append((int(key) * width_s, int(ok.sum()), xs.min(), xs.max(), xs.mean(), xs.std(), xs[-1], int(tt[ok][-1])))
    return out


def assert_rollups_equal(got: list[tuple], ref: list[tuple]) -> None:
    assert [g[0] for g in got] == [r[0] for r in ref]
    for g, r in zip(got, ref):
        bucket, n, vmin, vmax, vsum, vsumsq, last, last_t = g
        mean = vsum / n
        std = np.sqrt(max(vsumsq / n - mean * mean, 0.0))
        assert (n, vmin, vmax, last, last_t) == (r[1], r[2], r[3], r[6], r[7])
        assert mean == pytest.approx(r[4], rel=1e-12, abs=1e-9)
        assert std == pytest.approx(r[5], rel=1e-6, abs=1e-6)


def canopy_file(tmp_path: Path, name: str = "a.mcap", **kw) -> tuple[Path, dict]:
    args = dict(facility_id=FAC, zones={"bay-1": 5, "bay-2": 3}, t0_ns=T0, n_samples=7200, period_s=1.0, seed=1,
                spec=synth.spec_toml(ZONES))
    args.update(kw)
    path = tmp_path / name
    return path, synth.write_file(path, **args)


# ------------------------------------------------------------------------------ happy path


def test_canopy_file_is_archived_indexed_and_rolled_up_exactly(committed_engine, store, facility, tmp_path):
    path, data = canopy_file(tmp_path, nan_fraction=0.05, stale_every=100)
    res = ingest_file(path, engine=committed_engine, store=store, source="cli")
    assert res.status == "ingested" and res.kind == "canopy" and res.facility_id == FAC
    assert sorted(res.registered_zones) == ["bay-1", "bay-2"] and res.registered_points == 8
    assert res.message_count == 2 * 7200
    assert store.exists(res.sha256) and list(store.keys()) == [f"sha256/{res.sha256[:2]}/{res.sha256[2:]}.mcap"]
    assert store.local_path(res.sha256).read_bytes() == path.read_bytes()
    d = data["bay-1"]
    for col, name in ((0, "air_te_0"), (2, "co2_2")):
        for table, width in (("rollup_1m", 60), ("rollup_15m", 900), ("rollup_1h", 3600)):
            assert_rollups_equal(rollups(committed_engine, "bay-1", name, table), reference(d.t_ns, d.values[:, col], width))
    with committed_engine.connect() as conn:
        obj = conn.execute(sa.text("SELECT kind, facility_id, source, size_bytes, start_ns, end_ns, message_count "
                                   "FROM archive_objects")).one()
        assert tuple(obj) == ("canopy", FAC, "cli", path.stat().st_size, T0, T0 + 7199 * 10**9, 14400)
        zones = conn.execute(sa.text("SELECT key, floor_area_m2, volume_m3 FROM zones ORDER BY key")).all()
        assert [tuple(z) for z in zones] == [("bay-1", 500.0, 2500.0), ("bay-2", 250.0, 1000.0)]
        cov = conn.execute(sa.text("SELECT start_ns, end_ns, n_samples, period_ns FROM zone_coverage c JOIN zones z "
                                   "ON z.id = c.zone_id WHERE z.key = 'bay-1'")).all()
        assert [tuple(c) for c in cov] == [(T0, T0 + 7199 * 10**9, 7200, 10**9)]
        ev = conn.execute(sa.text("SELECT e.code, e.sample_count, e.start_ns, p.name FROM ingest_events e "
                                  "JOIN points p ON p.id = e.point_id JOIN zones z ON z.id = e.zone_id "
                                  "WHERE z.key = 'bay-1' AND e.detail->>'source' IS NULL")).all()
        assert [tuple(e) for e in ev] == [("stale", 72, T0, "air_te_0")]  # what the sender flagged
        # server-side: a point missing for more than 3 intervals (>= 3 NaN in a row at 1 Hz) is stale
        server = conn.execute(sa.text(
            "SELECT e.code, p.name, e.start_ns, e.end_ns, e.sample_count FROM ingest_events e JOIN points p "
            "ON p.id = e.point_id JOIN zones z ON z.id = e.zone_id WHERE z.key = 'bay-1' "
            "AND e.detail->>'source' = 'server' ORDER BY p.name, e.start_ns")).all()
        want = []
        for col, name in enumerate(p.name for p in synth.catalogue(5)):
            nan = np.isnan(d.values[:, col])
            k = 0
            while k < nan.size:
                if nan[k]:
                    j = k
                    while j + 1 < nan.size and nan[j + 1]:
                        j += 1
                    if j - k + 1 >= 3:
                        want.append(("stale", name, int(d.t_ns[k]), int(d.t_ns[j]), j - k + 1))
                    k = j + 1
                else:
                    k += 1
        assert want and [tuple(e) for e in server] == sorted(want, key=lambda w: (w[1], w[2]))
        chans = conn.execute(sa.text("SELECT topic, schema_name, message_count FROM archive_channels "
                                     "ORDER BY channel_id")).all()
        assert [tuple(c) for c in chans] == [("/faults", "canopy.FaultLabel", 0),
                                             ("/gh-1/bay-1/telemetry", "canopy.ZoneTelemetry", 7200),
                                             ("/gh-1/bay-2/telemetry", "canopy.ZoneTelemetry", 7200)]
        parts = conn.execute(sa.text("SELECT c.relname FROM pg_class c JOIN pg_namespace n ON n.oid=c.relnamespace "
                                     "WHERE n.nspname='rollup_parts' AND c.relkind='r' ORDER BY 1")).scalars().all()
    assert parts == ["rollup_15m_p2026_05", "rollup_1h_p2026_05", "rollup_1m_p2026_05"]
    n_valid = sum(int(np.count_nonzero(~np.isnan(z.values))) for z in data.values())
    assert res.values_rolled_up == n_valid


def test_same_file_twice_is_already_ingested_and_changes_nothing(committed_engine, store, facility, tmp_path):
    path, _ = canopy_file(tmp_path)
    first = ingest_file(path, engine=committed_engine, store=store)
    before = snapshot(committed_engine, store)
    again = ingest_file(path, engine=committed_engine, store=store, source="upload")
    assert again.status == "already_ingested" and again.object_id == first.object_id
    assert "already ingested" in again.summary()
    assert snapshot(committed_engine, store) == before


def test_overlapping_files_merge_without_double_counting(committed_engine, store, facility, tmp_path):
    t = T0 + np.arange(7200, dtype=np.int64) * 10**9
    v = synth.signals(n_points=4, t_ns=t, seed=7, nan_fraction=0.02)
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    spec = synth.spec_toml(ZONES)
    synth.write_arrays(a, facility_id=FAC, data={"bay-1": (t[:4000], v[:4000])}, spec=spec)
    synth.write_arrays(b, facility_id=FAC, data={"bay-1": (t[3000:], v[3000:])}, spec=spec)  # 1000 samples overlap
    ra = ingest_file(a, engine=committed_engine, store=store)
    rb = ingest_file(b, engine=committed_engine, store=store)
    assert ra.overlap_samples_skipped == 0 and rb.overlap_samples_skipped == 1000
    for col in range(4):
        name = synth.catalogue(4)[col].name
        for table, width in (("rollup_1m", 60), ("rollup_1h", 3600)):
            assert_rollups_equal(rollups(committed_engine, "bay-1", name, table), reference(t, v[:, col], width))


# ------------------------------------------------------------------------------ bad input


def _assert_rejected(engine, store, path: Path, exc_type, pattern: str, **kw) -> None:
    before = snapshot(engine, store)
    with pytest.raises(exc_type, match=pattern):
        ingest_file(path, engine=engine, store=store, **kw)
    assert snapshot(engine, store) == before


@pytest.fixture
def seeded(committed_engine, store, facility, tmp_path):
    """A database and archive that already hold one file, so 'nothing changed' is meaningful."""
    path, _ = canopy_file(tmp_path, name="seed.mcap", n_samples=600)
    ingest_file(path, engine=committed_engine, store=store)
    return committed_engine


def test_corrupt_byte_in_an_uncompressed_chunk_names_the_chunk_and_the_crc(seeded, store, tmp_path):
    path, _ = canopy_file(tmp_path, compression="none", t0_ns=T0 + 86_400 * 10**9)
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 3] ^= 0x5A
    path.write_bytes(raw)
    _assert_rejected(seeded, store, path, CorruptFile,
                     r"Chunk record #\d+ at byte offset \d+: Chunk CRC check failed: expected 0x[0-9A-F]{8}, found")


def test_corrupt_byte_in_a_zstd_chunk_is_rejected_with_the_chunk_offset(seeded, store, tmp_path):
    path, _ = canopy_file(tmp_path, compression="zstd", t0_ns=T0 + 86_400 * 10**9)
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 3] ^= 0x01
    path.write_bytes(raw)
    _assert_rejected(seeded, store, path, CorruptFile, r"Chunk record #\d+ at byte offset \d+: (Chunk CRC|decompression)")


def test_truncated_file_names_the_record_and_where_the_file_ends(seeded, store, tmp_path):
    path, _ = canopy_file(tmp_path, t0_ns=T0 + 86_400 * 10**9)
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    _assert_rejected(seeded, store, path, TruncatedFile,
                     rf"Chunk record #\d+ at byte offset \d+: record length \d+ expects bytes up to \d+, file ends at "
                     rf"byte {len(raw) // 2}")


def test_file_cut_at_a_record_boundary_is_truncated(seeded, store, tmp_path):
    path, _ = canopy_file(tmp_path, t0_ns=T0 + 86_400 * 10**9)
    raw = path.read_bytes()
    path.write_bytes(raw[:8])  # the magic only
    _assert_rejected(seeded, store, path, TruncatedFile, r"expected another record .*file ends at byte 8")


def test_empty_file(seeded, store, tmp_path):
    path = tmp_path / "empty.mcap"
    path.write_bytes(b"")
    _assert_rejected(seeded, store, path, EmptyFile, r"empty.mcap: file is empty \(0 bytes\)")


def test_not_mcap_at_all(seeded, store, tmp_path):
    path = tmp_path / "x.mcap"
    path.write_bytes(b"PK\x03\x04" + bytes(100))
    _assert_rejected(seeded, store, path, CorruptFile, r"byte offset 0: expected MCAP magic 89 4d 43 41 50 30 0d 0a, found 50 4b")


def _manual_canopy(path: Path, *, schema_name="canopy.ZoneTelemetry", message_encoding="protobuf",
                   times=None, n_points=3, n_values=3, facility=FAC, zone="bay-1", points_json=None) -> None:
    """A Canopy-looking file written with the mcap library directly (so it can break the rules)."""
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema(name=schema_name, encoding="protobuf", data=file_descriptor_set())
        cat = points_json if points_json is not None else catalogue_to_json(synth.catalogue(n_points))
        cid = w.register_channel(topic=f"/{facility}/{zone}/telemetry", message_encoding=message_encoding,
                                 schema_id=sid, metadata={"canopy.facility_id": facility, "canopy.zone_id": zone,
                                                          "canopy.schema_version": "1", "canopy.n_points": str(n_points),
                                                          "canopy.points": cat})
        w.add_attachment(create_time=0, log_time=0, name="facility.toml", media_type="application/toml",
                         data=synth.spec_toml(ZONES))
        for i, t in enumerate(times if times is not None else [T0 + k * 10**9 for k in range(10)]):
            w.add_message(cid, t, encode_zone_sample(facility_id=facility, zone_id=zone, t_ns=t, sequence=i,
                                                     values=np.arange(n_values, dtype=np.float32)), t, i)
        w.finish()


def test_wrong_schema_name(seeded, store, tmp_path):
    path = tmp_path / "w.mcap"
    _manual_canopy(path, schema_name="foo.Bar")
    _assert_rejected(seeded, store, path, WrongSchema,
                     r"Channel \d+ '/gh-1/bay-1/telemetry' at byte offset \d+: schema name: expected "
                     r"'canopy.ZoneTelemetry', found 'foo.Bar'")


def test_messages_that_do_not_match_the_catalogue(seeded, store, tmp_path):
    path = tmp_path / "w.mcap"
    _manual_canopy(path, n_points=3, n_values=4)
    _assert_rejected(seeded, store, path, WrongSchema, r"messages #\d+\.\.: expected 3 values per message \(the catalogue\), found 4")


def test_unparseable_catalogue(seeded, store, tmp_path):
    path = tmp_path / "w.mcap"
    _manual_canopy(path, points_json="[{\"index\": 0}]")
    _assert_rejected(seeded, store, path, WrongSchema, r"point catalogue / ids: .*missing required keys")


def test_unknown_facility(seeded, store, tmp_path):
    path, _ = canopy_file(tmp_path, facility_id="atlantis")
    _assert_rejected(seeded, store, path, UnknownFacility,
                     r"Channel \d+ '/atlantis/bay-1/telemetry' at byte offset \d+: facility 'atlantis' is not in the "
                     r"catalogue; expected a registered facility \(known: \['gh-1'\]\)")


def test_unknown_zone_without_spec(seeded, store, tmp_path):
    path, _ = canopy_file(tmp_path, zones={"cellar": 2}, spec=None)
    _assert_rejected(seeded, store, path, UnknownZone, r"zone 'cellar' of facility 'gh-1' is not registered")


def test_catalogue_conflict_with_registered_points(seeded, store, tmp_path):
    path = tmp_path / "c.mcap"
    pts = synth.catalogue(5)
    pts = [pts[1].__class__(index=0, name=pts[1].name, quantity=pts[1].quantity, unit=pts[1].unit)] + [
        pts[0].__class__(index=1, name=pts[0].name, quantity=pts[0].quantity, unit=pts[0].unit)] + pts[2:]
    _manual_canopy(path, n_points=5, n_values=5, points_json=catalogue_to_json(pts), times=[T0 + 10**12])
    _assert_rejected(seeded, store, path, CatalogueConflict, r"point 'relati_1': expected index/unit/quantity 1/")


def test_clock_skew_future(seeded, store, tmp_path):
    future = time.time_ns() + 3600 * 10**9
    path, _ = canopy_file(tmp_path, t0_ns=future, n_samples=100)
    _assert_rejected(seeded, store, path, ClockSkew, r"s after the server clock; expected at most 300 s \(future-time check\)")


def test_clock_skew_backwards(seeded, store, tmp_path):
    path = tmp_path / "b.mcap"
    times = [T0 + 10**12 + k * 10**9 for k in range(10)]
    times[6] -= 20 * 10**9
    _manual_canopy(path, times=times)
    _assert_rejected(seeded, store, path, ClockSkew,
                     r"message 6 of the batch: log time \d+ ns steps back 19.000 s behind an earlier message; expected "
                     r"at most 1 s \(monotonic-time check\)")


def test_small_backward_jitter_is_accepted_and_sorted(committed_engine, store, facility, tmp_path):
    path = tmp_path / "j.mcap"
    times = [T0 + k * 10**9 for k in range(10)]
    times[5], times[6] = times[6], times[5]  # 1 s back: inside the tolerance
    _manual_canopy(path, times=times)
    res = ingest_file(path, engine=committed_engine, store=store)
    got = rollups(committed_engine, "bay-1", synth.catalogue(3)[1].name)
    assert res.status == "ingested" and sum(g[1] for g in got) == 10
    assert got[-1][6] == 1.0 and got[-1][7] == max(times)


@pytest.mark.parametrize("stage", ["staged", "indexed", "merged", "stored"])
def test_failure_mid_ingest_leaves_nothing(seeded, store, tmp_path, stage):
    path, _ = canopy_file(tmp_path, t0_ns=T0 + 40 * 86_400 * 10**9, n_samples=300)  # a new month: new partitions

    def boom(s: str) -> None:
        if s == stage:
            raise RuntimeError(f"injected failure at {s}")

    _assert_rejected(seeded, store, path, RuntimeError, f"injected failure at {stage}", on_stage=boom)
    assert ingest_file(path, engine=seeded, store=store).status == "ingested"  # clean retry


# ------------------------------------------------------------------------------ foreign data


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.LZ4, CompressionType.ZSTD])
def test_foreign_file_is_archived_and_indexed_without_rollups(committed_engine, store, tmp_path, compression):
    path = tmp_path / "robot.mcap"
    with open(path, "wb") as f:
        w = Writer(f, compression=compression, chunk_size=256)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(name="std_msgs/String", encoding="ros2msg", data=b"string data")
        c1 = w.register_channel(topic="/chatter", message_encoding="cdr", schema_id=sid)
        c2 = w.register_channel(topic="/raw", message_encoding="json", schema_id=0)  # schemaless
        for i in range(50):
            w.add_message(c1, 1000 + i, b"hello %d" % i, 1000 + i, i)
            w.add_message(c2, 500 - i, json.dumps({"i": i}).encode(), 0, i)  # out of order log times
        w.finish()
    res = ingest_file(path, engine=committed_engine, store=store, source="upload")
    assert (res.kind, res.facility_id, res.message_count, res.values_rolled_up) == ("foreign", None, 100, 0)
    with committed_engine.connect() as conn:
        chans = conn.execute(sa.text("SELECT topic, schema_name, message_encoding, message_count, start_ns, end_ns "
                                     "FROM archive_channels ORDER BY channel_id")).all()
        assert conn.execute(sa.text("SELECT count(*) FROM rollup_1m")).scalar() == 0
        assert conn.execute(sa.text("SELECT start_ns, end_ns FROM archive_objects")).one() == (451, 1049)
    assert [tuple(c) for c in chans] == [("/chatter", "std_msgs/String", "cdr", 50, 1000, 1049),
                                         ("/raw", None, "json", 50, 451, 500)]


def test_statistics_that_disagree_with_the_data_are_rejected(committed_engine, store, tmp_path):
    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.NONE)
    w.start()
    c = w.register_channel(topic="/x", message_encoding="json", schema_id=0)
    w.add_message(c, 1, b"{}", 1, 0)
    w.finish()
    raw = bytearray(buf.getvalue())
    # Statistics body starts with message_count (u64 = 1): make it 2; the summary CRC is cleared by
    # the footer check only when non-zero, so also zero the footer's summary_crc.
    i = raw.index(bytes([0x0B]) + (56).to_bytes(8, "little"))
    raw[i + 9] = 2
    raw[-8 - 4 : -8] = b"\0\0\0\0"
    path = tmp_path / "stats.mcap"
    path.write_bytes(raw)
    _assert_rejected(committed_engine, store, path, CorruptFile,
                     r"Statistics record at byte offset \d+: message_count: expected 1 \(what the data section holds\), found 2")


# ------------------------------------------------------------------------------ helpers


def test_coverage_intervals_split_at_gaps_and_covered_mask():
    t = np.array([0, 10, 20, 30, 100, 110, 120], dtype=np.int64)
    assert coverage_intervals(t, gap_factor=3.0) == [(0, 30, 4, 10), (100, 120, 3, 10)]
    s, e = np.array([0, 100]), np.array([30, 120])
    assert covered(np.array([-1, 0, 30, 31, 99, 100, 121]), s, e).tolist() == [False, True, True, False, False, True, False]


def test_policy_tolerances_are_configurable(committed_engine, store, facility, tmp_path):
    path = tmp_path / "b.mcap"
    times = [T0 + k * 10**9 for k in range(10)]
    times[6] -= 5 * 10**9
    _manual_canopy(path, times=times)
    res = ingest_file(path, engine=committed_engine, store=store, policy=IngestPolicy(backstep_tolerance_s=10.0))
    assert res.status == "ingested"


def test_fault_labels_become_events(committed_engine, store, facility, tmp_path):
    from twin.telemetry.schema import FaultLabel
    from twin.telemetry.writer import TelemetryWriter

    path = tmp_path / "f.mcap"
    with TelemetryWriter(path, facility_id=FAC, fleet="", seed=0, generator_version="t",
                         spec_toml=synth.spec_toml(ZONES)) as w:
        w.add_zone("bay-1", synth.catalogue(2))
        w.write_block("bay-1", T0 + np.arange(5) * 10**9, np.ones((5, 2), np.float32))
        w.add_fault(FaultLabel(fault_id="f1", kind="drift", start_ns=T0 + 10**9, end_ns=T0 + 3 * 10**9,
                               zone_id="bay-1", points=("air_te_0",), params={"rate_k_per_day": 0.5}))
    res = ingest_file(path, engine=committed_engine, store=store)
    assert res.events == 1
    with committed_engine.connect() as conn:
        ev = conn.execute(sa.text("SELECT e.kind, e.code, e.start_ns, e.end_ns, z.key, e.detail FROM ingest_events e "
                                  "JOIN zones z ON z.id = e.zone_id")).one()
    assert ev[:5] == ("fault", "drift", T0 + 10**9, T0 + 3 * 10**9, "bay-1")
    assert ev[5] == {"fault_id": "f1", "zone": "bay-1", "points": ["air_te_0"], "params": {"rate_k_per_day": 0.5}}


def test_concurrent_ingests_of_the_same_file_store_it_once(committed_engine, store, facility, tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    path, _ = canopy_file(tmp_path, n_samples=600)
    with ThreadPoolExecutor(3) as ex:
        results = list(ex.map(lambda _: ingest_file(path, engine=committed_engine, store=store), range(3)))
    assert sorted(r.status for r in results) == ["already_ingested", "already_ingested", "ingested"]
    assert len({r.object_id for r in results}) == 1
    with committed_engine.connect() as conn:
        assert conn.execute(sa.text("SELECT count(*) FROM archive_objects")).scalar() == 1
        assert conn.execute(sa.text("SELECT sum(n) FROM rollup_1h")).scalar() == 600 * 8


@pytest.mark.parametrize(("messages_per_batch", "max_tail"), [(500, 0), (500, None), (4000, None)])
def test_rollups_are_exact_across_batches(committed_engine, store, facility, tmp_path, messages_per_batch, max_tail,
                                          monkeypatch):
    """Batches smaller than an hour with no carried tail (rows merged with GROUP BY), with the open
    hour carried over, and larger than an hour (cut at hour boundaries)."""
    from backend.ingest import pipeline

    if max_tail is not None:
        monkeypatch.setattr(pipeline, "_MAX_TAIL_VALUES", max_tail)
    calls = []
    real = pipeline.RollupStage.merge
    monkeypatch.setattr(pipeline.RollupStage, "merge", lambda self, unique=False: calls.append(unique) or real(self, unique=unique))
    # small chunks: the scan hands the messages over chunk by chunk, so batches really are small
    path, data = canopy_file(tmp_path, zones={"bay-1": 5}, nan_fraction=0.1, chunk_size=8192)
    res = ingest_file(path, engine=committed_engine, store=store,
                      policy=IngestPolicy(batch_values=5 * messages_per_batch))
    assert res.values_rolled_up == int(np.count_nonzero(~np.isnan(data["bay-1"].values)))
    assert calls == [max_tail != 0]  # grouping merge only when the open hour could not be carried
    d = data["bay-1"]
    for table, width in (("rollup_1m", 60), ("rollup_15m", 900), ("rollup_1h", 3600)):
        assert_rollups_equal(rollups(committed_engine, "bay-1", "co2_2", table), reference(d.t_ns, d.values[:, 2], width))


# ------------------------------------------------------------------------------ direct COPY path


@pytest.mark.parametrize("direct", [True, False])
def test_registered_zone_files_roll_up_exactly_on_both_paths(committed_engine, store, facility, tmp_path, direct):
    """Three files of one registered zone: disjoint, touching a bucket at the edge, overlapping."""
    t = T0 + np.arange(9000, dtype=np.int64) * 10**9
    v = synth.signals(n_points=4, t_ns=t, seed=11, nan_fraction=0.03)
    spec = synth.spec_toml(ZONES)
    cuts = [(0, 2000), (2030, 5000), (4500, 9000)]  # 2030: same minute as sample 1999; 4500..4999 overlap
    policy = IngestPolicy(direct_copy=direct, batch_values=4 * 1500)  # several batches per file
    results = []
    for i, (a, b) in enumerate(cuts):
        p = tmp_path / f"f{i}.mcap"
        synth.write_arrays(p, facility_id=FAC, data={"bay-1": (t[a:b], v[a:b])}, spec=spec)
        results.append(ingest_file(p, engine=committed_engine, store=store, policy=policy))
    assert [r.overlap_samples_skipped for r in results] == [0, 0, 500]
    # the first file registers the zone (staged path); the later ones stream 1-minute rows directly
    assert results[0].direct_rows == 0
    assert all((r.direct_rows > 0) == direct for r in results[1:])
    keep = np.ones(t.size, dtype=bool)
    keep[2000:2030] = False
    for col in range(4):
        name = synth.catalogue(4)[col].name
        for table, width in (("rollup_1m", 60), ("rollup_15m", 900), ("rollup_1h", 3600)):
            assert_rollups_equal(rollups(committed_engine, "bay-1", name, table),
                                 reference(t[keep], v[keep, col], width))


def test_a_direct_row_meeting_an_existing_key_falls_back_to_the_upsert(committed_engine, store, facility, tmp_path,
                                                                       caplog):
    """A rollup row without coverage (written outside the ingest's rules) is merged, not lost."""
    t = T0 + np.arange(3600, dtype=np.int64) * 10**9
    v = synth.signals(n_points=4, t_ns=t, seed=12)
    spec = synth.spec_toml(ZONES)
    first = tmp_path / "first.mcap"
    synth.write_arrays(first, facility_id=FAC, data={"bay-1": (t[:600] - 86_400 * 10**9, v[:600])}, spec=spec)
    ingest_file(first, engine=committed_engine, store=store)  # registers the zone and its points
    bucket = (int(t[1200]) // 60_000_000_000) * 60
    with committed_engine.begin() as conn:
        pid = conn.execute(sa.text("SELECT p.id FROM points p JOIN zones z ON z.id = p.zone_id "
                                   "WHERE z.key = 'bay-1' AND p.name = :n"), {"n": synth.catalogue(4)[0].name}).scalar()
        conn.execute(sa.text("INSERT INTO rollup_1m VALUES (:p, to_timestamp(:b), 1, -100, -100, -100, 10000, "
                             "-100, 0)"), {"p": pid, "b": bucket})
    p = tmp_path / "second.mcap"
    synth.write_arrays(p, facility_id=FAC, data={"bay-1": (t, v)}, spec=spec)
    res = ingest_file(p, engine=committed_engine, store=store)
    assert res.status == "ingested" and res.direct_rows == 0
    assert "retrying with every row staged" in caplog.text
    got = {row[0]: row for row in rollups(committed_engine, "bay-1", synth.catalogue(4)[0].name)}
    sel = (t // 10**9 // 60 * 60) == bucket
    assert got[bucket][1] == 1 + int(sel.sum())
    assert got[bucket][2] == -100.0
    assert got[bucket][4] == pytest.approx(-100.0 + float(v[sel, 0].astype(np.float64).sum()))
    # every other bucket is exactly the file's
    ref = {r[0]: r for r in reference(t, v[:, 0], 60)}
    assert_rollups_equal([got[k] for k in sorted(ref) if k != bucket], [ref[k] for k in sorted(ref) if k != bucket])


def _later_file(tmp_path, name, days, **kw):
    return canopy_file(tmp_path, name=name, t0_ns=T0 + days * 86_400 * 10**9, **kw)


@pytest.mark.parametrize("hint", [True, False])
def test_summary_prefetch_lets_the_scan_run_without_queries(seeded, store, tmp_path, monkeypatch, hint):
    """With the summary's channels read first, the scan of registered zones runs no statement
    (the direct COPY is never paused); without a summary hint the same rollups come out."""
    from backend.ingest import pipeline

    if not hint:
        monkeypatch.setattr(pipeline, "summary_channels", lambda path: [])
    path, data = _later_file(tmp_path, "later.mcap", 3)
    during = []
    scanning = [False]
    real_scan = pipeline.scan_mcap

    def scan(*a, **k):
        scanning[0] = True
        try:
            return real_scan(*a, **k)
        finally:
            scanning[0] = False

    def count(conn, cursor, statement, *rest):
        if scanning[0]:
            during.append(statement)

    monkeypatch.setattr(pipeline, "scan_mcap", scan)
    sa.event.listen(seeded, "before_cursor_execute", count)
    try:
        res = ingest_file(path, engine=seeded, store=store)
    finally:
        sa.event.remove(seeded, "before_cursor_execute", count)
    assert res.status == "ingested" and res.direct_rows > 0
    assert (len(during) == 0) == hint, during
    d = data["bay-2"]
    for table, width in (("rollup_1m", 60), ("rollup_15m", 900), ("rollup_1h", 3600)):
        got = [g for g in rollups(seeded, "bay-2", "relati_1", table) if g[0] * 10**9 >= int(d.t_ns[0]) // 10**9 // width * width * 10**9]
        assert_rollups_equal(got, reference(d.t_ns, d.values[:, 1], width))


def test_every_resolution_of_fresh_buckets_takes_the_direct_path(seeded, store, tmp_path):
    path, _ = _later_file(tmp_path, "fresh.mcap", 5)
    res = ingest_file(path, engine=seeded, store=store)
    assert res.direct_rows == sum(res.rollup_rows.values()) > 0  # nothing staged: no stored coverage nearby
    with seeded.connect() as conn:
        counts = [conn.execute(sa.text(f"SELECT count(*) FROM {t} WHERE bucket >= to_timestamp(:s)"),
                               {"s": (T0 + 5 * 86_400 * 10**9) // 10**9 // 3600 * 3600}).scalar()
                  for t in ("rollup_1m", "rollup_15m", "rollup_1h")]
    assert counts == [res.rollup_rows["rollup_1m"], res.rollup_rows["rollup_15m"], res.rollup_rows["rollup_1h"]]
    assert counts[0] == 8 * 121  # 2 h from 20:26:40: 121 minutes touched, 8 points


def test_an_error_after_direct_rows_were_streamed_leaves_nothing(seeded, store, tmp_path, monkeypatch):
    """A corrupt byte late in the file, found after direct rows went to the server: the COPY is
    cancelled, the error names the record, nothing stored changes, and the connection is usable."""
    from backend.ingest import rollup as rollup_mod

    path, _ = _later_file(tmp_path, "bad.mcap", 7, compression="none", chunk_size=16384)
    raw = bytearray(path.read_bytes())
    raw[int(len(raw) * 0.8)] ^= 0x5A
    path.write_bytes(raw)
    writes = []
    real_write = rollup_mod._CopyPipe.write
    monkeypatch.setattr(rollup_mod._CopyPipe, "write", lambda self, data: writes.append(len(data)) or real_write(self, data))
    _assert_rejected(seeded, store, path, CorruptFile,
                     r"(Chunk|DataEnd) record #\d+ at byte offset \d+: .*CRC.* check failed",
                     policy=IngestPolicy(batch_values=800))
    assert len(writes) > 2  # the header and several batches of rows were streamed before the error
    good, _ = _later_file(tmp_path, "good.mcap", 7)
    assert ingest_file(good, engine=seeded, store=store, policy=IngestPolicy(batch_values=800)).status == "ingested"
