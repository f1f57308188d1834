"""Writer/reader round trips for Canopy telemetry MCAP files.

References: the written arrays themselves (exact float32 round trip), and the independent
mcap library reader (``mcap.reader.make_reader``) for what is on disk.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from twin.telemetry import mcap_io
from twin.telemetry.errors import TelemetryFormatError
from twin.telemetry.reader import open_telemetry
from twin.telemetry.schema import (
    SCHEMA_NAME,
    FaultLabel,
    PointInfo,
    catalogue_to_json,
    decode_zone_sample,
    encode_zone_sample,
    file_descriptor_set,
)
from twin.telemetry.writer import TelemetryWriter

T0 = 1_735_689_600_000_000_000  # 2025-01-01T00:00:00Z [ns]
S = 1_000_000_000


def _points(n: int) -> list[PointInfo]:
    return [
        PointInfo(index=i, name=f"p{i:03d}", quantity="air_temperature", unit="degC",
                  sensor="HMP110", interface=f"modbus-rtu:slave=1,reg={30001 + i}", accuracy=0.2)
        for i in range(n)
    ]


def _make(path: Path, *, zones: int = 4, samples: int = 900, points: int = 25, chunk_size: int = 64 * 1024,
          compression: str = "zstd", seed: int = 3) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    data = {}
    with TelemetryWriter(path, facility_id="az-phx-01", fleet="demo-fleet", seed=seed,
                         generator_version="0.1.0", spec_toml=b'id = "az-phx-01"\n',
                         chunk_size=chunk_size, compression=compression) as w:
        for z in range(zones):
            zid = f"zone-{z:02d}"
            w.add_zone(zid, _points(points + z))
            t = T0 + np.arange(samples, dtype=np.int64) * S + z
            v = (20 + rng.normal(size=(samples, points + z))).astype(np.float32)
            v[rng.random(v.shape) < 0.01] = np.nan
            data[zid] = (t, v)
        # interleave zones in time as a live run would, in blocks of 60 samples
        for a in range(0, samples, 60):
            for zid, (t, v) in data.items():
                w.write_block(zid, t[a : a + 60], v[a : a + 60])
        w.add_fault(FaultLabel(fault_id="f2", kind="stuck", start_ns=int(T0 + 300 * S), end_ns=int(T0 + 400 * S),
                               zone_id="zone-01", points=("p002",)))
        w.add_fault(FaultLabel(fault_id="f1", kind="drift", start_ns=int(T0 + 10 * S), end_ns=int(T0 + 800 * S),
                               zone_id="zone-00", points=("p000", "p001"), params={"rate_k_per_h": 0.1}))
    return data


def test_round_trip_exact(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    data = _make(path)
    with open_telemetry(path) as f:
        assert f.indexed
        assert f.facility_id == "az-phx-01"
        assert f.zones == sorted(data)
        assert f.metadata == {"facility_id": "az-phx-01", "fleet": "demo-fleet", "generator_version": "0.1.0",
                              "seed": "3", "schema_version": "1"}
        assert f.spec_toml == b'id = "az-phx-01"\n'
        assert [x.fault_id for x in f.faults] == ["f1", "f2"]  # sorted by start time
        assert f.faults[0].params == {"rate_k_per_h": 0.1}
        for zid, (t, v) in data.items():
            assert f.catalogues[zid] == _points(v.shape[1])
            tt, vv = f.read_zone(zid)
            assert tt.dtype == np.int64 and vv.dtype == np.float32
            np.testing.assert_array_equal(tt, t)
            np.testing.assert_array_equal(vv, v)
            b = f.read_zone_batch(zid)
            assert b.sequence.tolist() == list(range(len(t)))


@pytest.mark.parametrize(("a", "b"), [(0, 1), (123, 456), (59, 61), (899, 900), (0, 900), (450, 450)])
def test_seek_by_time_returns_exactly_the_range(tmp_path: Path, a: int, b: int) -> None:
    path = tmp_path / "f.mcap"
    data = _make(path, zones=2)
    t, v = data["zone-01"]
    with open_telemetry(path) as f:
        tt, vv = f.read_zone("zone-01", int(t[0] + a * S), int(t[0] + b * S))
    np.testing.assert_array_equal(tt, t[a:b])
    np.testing.assert_array_equal(vv, v[a:b])


def test_time_seek_reads_only_overlapping_chunks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "f.mcap"
    data = _make(path, zones=2, samples=3000, chunk_size=16 * 1024)
    with open(path, "rb") as fh:
        n_chunks = len(make_reader(fh).get_summary().chunk_indexes)  # type: ignore[union-attr]
    assert n_chunks > 20
    calls: list[int] = []
    real = mcap_io.chunk_records

    def counting(buf, rec, **kw):  # type: ignore[no-untyped-def]
        calls.append(rec.offset)
        return real(buf, rec, **kw)

    monkeypatch.setattr(mcap_io, "chunk_records", counting)
    t, _ = data["zone-00"]
    with open_telemetry(path) as f:
        calls.clear()
        tt, _ = f.read_zone("zone-00", int(t[1000]), int(t[1010]))
    assert tt.size == 10
    assert 1 <= len(calls) <= 2, f"expected 1-2 chunks read for a 10 s window, read {len(calls)} of {n_chunks}"


def test_files_open_in_the_mcap_library_reader(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    data = _make(path, zones=3)
    with open(path, "rb") as fh:
        r = make_reader(fh, validate_crcs=True)
        summary = r.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == sum(len(t) for t, _ in data.values()) + 2
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        schemas = {s.name: s for s in summary.schemas.values()}
        assert schemas[SCHEMA_NAME].encoding == "protobuf"
        assert schemas[SCHEMA_NAME].data == file_descriptor_set()
        assert schemas["canopy.FaultLabel"].encoding == "jsonschema"
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {"/faults"} | {f"/az-phx-01/{z}/telemetry" for z in data}
        ch = topics["/az-phx-01/zone-02/telemetry"]
        assert ch.message_encoding == "protobuf"
        assert json.loads(ch.metadata["canopy.points"])[3]["name"] == "p003"
        got: dict[str, list[int]] = {}
        for _, channel, msg in r.iter_messages(log_time_order=False):
            if channel.topic == "/faults":
                assert json.loads(msg.data)["kind"] in {"drift", "stuck"}
                continue
            s = decode_zone_sample(msg.data)
            assert s.t_ns == msg.log_time == msg.publish_time
            got.setdefault(s.zone_id, []).append(s.t_ns)
        for z, (t, _) in data.items():
            assert sorted(got[z]) == t.tolist()
        (att,) = list(r.iter_attachments())
        assert (att.name, att.media_type, att.data) == ("facility.toml", "application/toml", b'id = "az-phx-01"\n')
        (meta,) = list(r.iter_metadata())
        assert meta.name == "canopy" and meta.metadata["seed"] == "3"


def _foreign(path: Path, **writer_kw: object) -> tuple[np.ndarray, np.ndarray]:
    """A Canopy-format file written directly with the mcap library (not our writer)."""
    t = T0 + np.arange(200, dtype=np.int64) * S
    v = np.arange(200 * 3, dtype=np.float32).reshape(200, 3)
    with open(path, "wb") as fh:
        w = Writer(fh, compression=CompressionType.LZ4, chunk_size=2048, **writer_kw)  # type: ignore[arg-type]
        w.start()
        sid = w.register_schema(SCHEMA_NAME, "protobuf", file_descriptor_set())
        cid = w.register_channel("/fx/zq/telemetry", "protobuf", sid, {
            "canopy.facility_id": "fx", "canopy.zone_id": "zq", "canopy.schema_version": "1",
            "canopy.n_points": "3", "canopy.points": catalogue_to_json(_points(3))})
        for i in range(200):
            w.add_message(cid, int(t[i]), encode_zone_sample(facility_id="fx", zone_id="zq", t_ns=int(t[i]),
                                                             sequence=i, values=v[i]), int(t[i]), i)
        w.finish()
    return t, v


@pytest.mark.parametrize(
    ("kw", "indexed"),
    [
        ({}, True),
        ({"repeat_channels": False, "repeat_schemas": False}, False),  # summary w/o channels
        ({"use_chunking": False}, False),  # no chunk index
        ({"index_types": IndexType.NONE}, False),  # no indexes at all
        ({"use_summary_offsets": False, "use_statistics": False}, True),
    ],
)
def test_streaming_fallback_reads_files_with_sparse_summaries(tmp_path: Path, kw: dict, indexed: bool) -> None:
    path = tmp_path / "foreign.mcap"
    t, v = _foreign(path, **kw)
    with open_telemetry(path) as f:
        assert f.indexed is indexed
        assert f.zones == ["zq"] and f.facility_id == "fx"
        tt, vv = f.read_zone("zq", int(t[50]), int(t[150]))
        np.testing.assert_array_equal(tt, t[50:150])
        np.testing.assert_array_equal(vv, v[50:150])


def test_reader_rejects_corrupt_and_foreign_input(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    _make(path, zones=2, samples=300)
    raw = path.read_bytes()
    (tmp_path / "trunc.mcap").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(TelemetryFormatError, match="expected trailing MCAP magic"):
        open_telemetry(tmp_path / "trunc.mcap")
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(TelemetryFormatError, match="found 0 bytes"):
        open_telemetry(tmp_path / "empty.mcap")
    bad = bytearray(raw)
    bad[0] = 0x00
    (tmp_path / "magic.mcap").write_bytes(bytes(bad))
    with pytest.raises(TelemetryFormatError, match="offset 0: expected MCAP magic"):
        open_telemetry(tmp_path / "magic.mcap")
    with open_telemetry(path) as f:
        with pytest.raises(TelemetryFormatError, match="zone 'nope' not in file"):
            f.read_zone("nope")


def test_writer_rejects_bad_input(tmp_path: Path) -> None:
    with TelemetryWriter(tmp_path / "w.mcap", facility_id="fac", fleet="", seed=0, generator_version="0") as w:
        w.add_zone("z", _points(2))
        with pytest.raises(TelemetryFormatError, match=r"values: expected shape \(n, 2\), found \(1, 3\)"):
            w.write("z", T0, [1.0, 2.0, 3.0])
        w.write("z", T0 + S, [1.0, 2.0])
        with pytest.raises(TelemetryFormatError, match="expected >= previous sample"):
            w.write("z", T0, [1.0, 2.0])
        with pytest.raises(TelemetryFormatError, match="expected non-decreasing times"):
            w.write_block("z", np.array([T0 + 5 * S, T0 + 4 * S]), np.zeros((2, 2)))
        with pytest.raises(TelemetryFormatError, match="not registered"):
            w.write("y", T0, [1.0])
        with pytest.raises(TelemetryFormatError, match="already registered"):
            w.add_zone("z", _points(2))
        with pytest.raises(TelemetryFormatError, match=r"points \['zz'\] are not in zone 'z'"):
            w.add_fault(FaultLabel(fault_id="a", kind="k", start_ns=0, end_ns=1, zone_id="z", points=("zz",)))
    with open_telemetry(tmp_path / "w.mcap") as f:
        assert f.read_zone("z")[0].tolist() == [T0 + S]


def test_same_input_gives_identical_bytes(tmp_path: Path) -> None:
    _make(tmp_path / "a.mcap", zones=2, samples=120)
    _make(tmp_path / "b.mcap", zones=2, samples=120)
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


def test_read_zones_equals_per_zone_reads(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    data = _make(path, zones=3, samples=600)
    t1 = int(data["zone-00"][0][0] + 100 * S)
    t2 = int(data["zone-00"][0][0] + 500 * S)
    with open_telemetry(path) as f:
        allz = f.read_zones(start_ns=t1, end_ns=t2)
        assert sorted(allz) == sorted(data)
        for z, (t, v) in data.items():
            sel = (t >= t1) & (t < t2)
            np.testing.assert_array_equal(allz[z].t_ns, t[sel])
            np.testing.assert_array_equal(allz[z].values, v[sel])
            np.testing.assert_array_equal(allz[z].quality == 1, np.isnan(v[sel]))


def test_benchmark_runs_and_reports_consistent_figures(tmp_path: Path) -> None:
    from twin.telemetry.bench import run_benchmark

    r = run_benchmark(zones=2, points=5, hours=0.05, workdir=tmp_path)  # raises if read-back differs
    assert r["point_values"] == 2 * 5 * 180 and r["messages"] == 2 * 180
    assert r["validate_problems"] == 0
    assert r["bytes_per_point"] == pytest.approx(r["file_bytes"] / r["point_values"])
    assert r["write_points_per_s"] > 0 and r["read_points_per_s"] > 0 and r["mcap_lib_read_points_per_s"] > 0
