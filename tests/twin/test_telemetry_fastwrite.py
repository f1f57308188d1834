"""The vectorised MCAP writer path (``twin.telemetry._chunk.McapBlockWriter``).

References, all independent of the block writer: the arrays written; the mcap library's own
``Writer`` fed the same messages one by one (what the file held before the fast path); the mcap
library's reader (``make_reader(...).iter_messages()`` with CRC validation, and its summary);
a byte walk written here from the MCAP specification (https://mcap.dev/spec) for the chunk
size rule and the message indexes; and ``check_file``.
"""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from twin.telemetry._chunk import McapBlockWriter
from twin.telemetry.mcap_io import MESSAGE_HEADER
from twin.telemetry.errors import TelemetryFormatError
from twin.telemetry.reader import open_telemetry
from twin.telemetry.schema import FaultLabel, PointInfo, decode_zone_sample
from twin.telemetry.validate import check_file
from twin.telemetry.writer import TelemetryWriter

T0 = 1_735_689_600_000_000_000  # 2025-01-01T00:00:00Z [ns]
S = 1_000_000_000
MAGIC = b"\x89MCAP0\r\n"


def _points(n: int) -> list[PointInfo]:
    return [
        PointInfo(index=i, name=f"p{i:03d}", quantity="air_temperature", unit="degC",
                  sensor="HMP110", interface=f"modbus-rtu:slave=1,reg={30001 + i}", accuracy=0.2)
        for i in range(n)
    ]


def _make(path: Path, *, compression: str = "zstd", chunk_size: int = 8 * 1024, first_sequence: int = 0,
          blocks: tuple[int, ...] = (1, 7, 60, 333, 1, 98)) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Three zones of different point counts (so different message lengths), written in
    blocks of uneven sizes, some larger than a chunk; returns zone -> (t, sequence, values)."""
    rng = np.random.default_rng(11)
    n = sum(blocks)
    data = {}
    with TelemetryWriter(path, facility_id="fac-1", fleet="demo", seed=5, generator_version="0.1",
                         spec_toml=b'id = "fac-1"\n', chunk_size=chunk_size, compression=compression) as w:
        for z, p in enumerate((3, 17, 40)):
            zid = f"z{z}"
            w.add_zone(zid, _points(p), first_sequence=first_sequence + z)
            t = T0 + np.arange(n, dtype=np.int64) * S + z * 1000
            v = rng.normal(20.0, 3.0, size=(n, p)).astype(np.float32)
            v[rng.random(v.shape) < 0.02] = np.nan
            seq = (first_sequence + z + np.arange(n, dtype=np.int64)) % 2**32
            data[zid] = (t, seq, v)
        a = 0
        for b in blocks:
            for zid, (t, _, v) in data.items():
                w.write_block(zid, t[a : a + b], v[a : a + b])
            a += b
        w.write("z1", int(T0 + n * S + 5), np.full(17, 1.5, dtype=np.float32))
        t1, s1, v1 = data["z1"]
        data["z1"] = (np.append(t1, T0 + n * S + 5), np.append(s1, (first_sequence + 1 + n) % 2**32),
                      np.vstack([v1, np.full((1, 17), 1.5, dtype=np.float32)]))
        w.add_fault(FaultLabel(fault_id="f1", kind="stuck", start_ns=int(T0 + 30 * S), end_ns=int(T0 + 90 * S),
                               zone_id="z2", points=("p004",)))
    return data


def _walk(raw: bytes) -> list[tuple[int, int, dict]]:
    """(opcode, offset, fields) of the data section's top-level records, parsed here."""
    out = []
    pos = len(MAGIC)
    while True:
        op, length = struct.unpack_from("<BQ", raw, pos)
        body = pos + 9
        f: dict = {}
        if op == 0x06:
            f["start"], f["end"], f["usize"], f["crc"], clen = struct.unpack_from("<QQQII", raw, body)
            f["compression"] = raw[body + 32 : body + 32 + clen].decode()
            (rlen,) = struct.unpack_from("<Q", raw, body + 32 + clen)
            f["records"] = raw[body + 40 + clen : body + 40 + clen + rlen]
        elif op == 0x07:
            ch, n = struct.unpack_from("<HI", raw, body)
            f["channel"] = ch
            f["entries"] = [struct.unpack_from("<QQ", raw, body + 6 + i) for i in range(0, n, 16)]
        out.append((op, pos, f))
        if op == 0x0F:
            return out
        pos = body + length


def _messages_in(records: bytes) -> list[tuple[int, int, int, int, int, bytes]]:
    """(offset, channel, sequence, log_time, publish_time, data) of each Message in a chunk."""
    out = []
    pos = 0
    while pos < len(records):
        op, length = struct.unpack_from("<BQ", records, pos)
        if op == 0x05:
            ch, seq, lt, pt = struct.unpack_from("<HIQQ", records, pos + 9)
            out.append((pos, ch, seq, lt, pt, records[pos + 9 + 22 : pos + 9 + length]))
        pos += 9 + length
    return out


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_fast_path_reads_back_exactly_in_both_readers(tmp_path: Path, compression: str) -> None:
    path = tmp_path / "f.mcap"
    data = _make(path, compression=compression)
    assert check_file(path, canopy="require") == []
    with open_telemetry(path) as f:
        got = f.read_zones()
        assert [fl.fault_id for fl in f.faults] == ["f1"]
    for zid, (t, seq, v) in data.items():
        np.testing.assert_array_equal(got[zid].t_ns, t)
        np.testing.assert_array_equal(got[zid].sequence, seq)
        np.testing.assert_array_equal(got[zid].values, v)  # NaN == NaN here
    lib: dict[str, list] = {}
    with open(path, "rb") as fh:
        for _, ch, msg in make_reader(fh, validate_crcs=True).iter_messages():
            if ch.topic == "/faults":
                continue
            s = decode_zone_sample(msg.data)
            assert f"/fac-1/{s.zone_id}/telemetry" == ch.topic
            assert msg.log_time == msg.publish_time == s.t_ns and msg.sequence == s.sequence
            lib.setdefault(s.zone_id, []).append((msg.log_time, msg.sequence, s.values))
    for zid, (t, seq, v) in data.items():
        assert [x[0] for x in lib[zid]] == t.tolist()
        assert [x[1] for x in lib[zid]] == seq.tolist()
        np.testing.assert_array_equal(np.vstack([x[2] for x in lib[zid]]), v)


def test_messages_equal_those_of_the_mcap_library_writer(tmp_path: Path) -> None:
    """Same messages in, same messages out: the library's per-message Writer is the reference."""
    path = tmp_path / "fast.mcap"
    _make(path)
    ref = io.BytesIO()
    w = Writer(ref, chunk_size=8 * 1024, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
    w.start()
    ids: dict[str, int] = {}
    with open(path, "rb") as fh:
        r = make_reader(fh)
        summ = r.get_summary()
        assert summ is not None
        for sc in summ.schemas.values():
            assert w.register_schema(sc.name, sc.encoding, sc.data) == sc.id
        for c in summ.channels.values():
            ids[c.topic] = w.register_channel(c.topic, c.message_encoding, c.schema_id, c.metadata)
            assert ids[c.topic] == c.id
        fast = [(ch.topic, m.sequence, m.log_time, m.publish_time, m.data) for _, ch, m in r.iter_messages(log_time_order=False)]
    for topic, seq, lt, pt, d in fast:
        w.add_message(ids[topic], lt, d, pt, seq)
    w.finish()
    ref.seek(0)
    r2 = make_reader(ref, validate_crcs=True)
    lib = [(ch.topic, m.sequence, m.log_time, m.publish_time, m.data) for _, ch, m in r2.iter_messages(log_time_order=False)]
    assert lib == fast
    st_ref, st = r2.get_summary().statistics, summ.statistics  # type: ignore[union-attr]
    assert st is not None and st_ref is not None
    for k in ("message_count", "message_start_time", "message_end_time", "channel_count", "schema_count"):
        assert getattr(st, k) == getattr(st_ref, k), k
    assert dict(st.channel_message_counts) == dict(st_ref.channel_message_counts)


def test_chunks_message_indexes_and_statistics_by_byte_walk(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    chunk_size = 8 * 1024
    data = _make(path, compression="none", chunk_size=chunk_size)
    raw = path.read_bytes()
    recs = _walk(raw)
    de_op, de_off, _ = recs[-1]
    assert zlib.crc32(raw[:de_off]) == struct.unpack_from("<I", raw, de_off + 9)[0]
    chunks = [(i, f) for i, (op, _, f) in enumerate(recs) if op == 0x06]
    assert len(chunks) > 20
    seen: dict[int, list[tuple[int, int]]] = {}
    for k, (i, f) in enumerate(chunks):
        msgs = _messages_in(f["records"])
        assert len(f["records"]) == f["usize"] and zlib.crc32(f["records"]) == f["crc"]
        assert (f["start"], f["end"]) == (min(m[3] for m in msgs), max(m[3] for m in msgs))
        # the mcap library's rule: close a chunk once its records exceed chunk_size
        last_len = len(f["records"]) - msgs[-1][0]
        assert len(f["records"]) - last_len <= chunk_size
        if k < len(chunks) - 1:
            assert len(f["records"]) > chunk_size
        # the MessageIndex records right after the chunk list exactly its messages
        mi = {}
        j = i + 1
        while recs[j][0] == 0x07:
            mi[recs[j][2]["channel"]] = recs[j][2]["entries"]
            j += 1
        expect: dict[int, list[tuple[int, int]]] = {}
        for off, ch, _, lt, _, _ in msgs:
            expect.setdefault(ch, []).append((lt, off))
        assert mi == expect
        for ch, e in expect.items():
            seen.setdefault(ch, []).extend(e)
    with open(path, "rb") as fh:
        summ = make_reader(fh).get_summary()
    assert summ is not None and summ.statistics is not None
    st = summ.statistics
    n_tel = sum(len(t) for t, _, _ in data.values())
    assert st.message_count == n_tel + 1 == sum(len(v) for v in seen.values())
    assert st.chunk_count == len(chunks) == len(summ.chunk_indexes)
    assert st.message_start_time == T0 and st.message_end_time == max(int(t[-1]) for t, _, _ in data.values())
    topics = {c.id: c.topic for c in summ.channels.values()}
    for ch, cnt in st.channel_message_counts.items():
        assert cnt == (1 if topics[ch] == "/faults" else len(data[topics[ch].split("/")[2]][0]))
    for ci, (_, f) in zip(summ.chunk_indexes, chunks):
        assert ci.uncompressed_size == f["usize"] and ci.compression == ""
        assert raw[ci.chunk_start_offset] == 0x06
        for ch, off in ci.message_index_offsets.items():
            assert raw[off] == 0x07 and struct.unpack_from("<H", raw, off + 9)[0] == ch


def test_sequence_numbers_wrap_modulo_2_32(tmp_path: Path) -> None:
    path = tmp_path / "w.mcap"
    data = _make(path, first_sequence=2**32 - 50, blocks=(30, 40))
    assert check_file(path, canopy="require") == []
    with open_telemetry(path) as f:
        b = f.read_zone_batch("z0")
    assert b.sequence[0] == 2**32 - 50 and b.sequence[50] == 0
    np.testing.assert_array_equal(b.sequence, data["z0"][1])


def test_writing_to_a_file_object_gives_the_same_bytes(tmp_path: Path) -> None:
    path = tmp_path / "p.mcap"
    with TelemetryWriter(path, facility_id="f", fleet="", seed=0, generator_version="0") as w:
        w.add_zone("a", _points(2))
        w.write_block("a", T0 + np.arange(500) * S, np.ones((500, 2)))
    buf = io.BytesIO()
    with TelemetryWriter(buf, facility_id="f", fleet="", seed=0, generator_version="0") as w:
        w.add_zone("a", _points(2))
        w.write_block("a", T0 + np.arange(500) * S, np.ones((500, 2)))
    assert buf.getvalue() == path.read_bytes()
    with open(tmp_path / "raw.mcap", "wb", buffering=0) as raw:  # unbuffered io.FileIO
        with TelemetryWriter(raw, facility_id="f", fleet="", seed=0, generator_version="0") as w:
            w.add_zone("a", _points(2))
            w.write_block("a", T0 + np.arange(500) * S, np.ones((500, 2)))
    assert (tmp_path / "raw.mcap").read_bytes() == path.read_bytes()


def test_empty_file_is_valid(tmp_path: Path) -> None:
    path = tmp_path / "e.mcap"
    with TelemetryWriter(path, facility_id="f", fleet="", seed=0, generator_version="0") as w:
        w.add_zone("a", _points(2))
    assert [p for p in check_file(path) if p.severity == "error"] == []
    with open(path, "rb") as fh:
        summ = make_reader(fh, validate_crcs=True).get_summary()
    assert summ is not None and summ.statistics is not None
    assert summ.statistics.message_count == 0 and summ.chunk_indexes == []


def test_block_writer_rejects_bad_records() -> None:
    w = McapBlockWriter(io.BytesIO(), chunk_size=1024, compression="zstd")
    w.start(profile="", library="test")
    sid = w.register_schema(name="s", encoding="", data=b"")
    cid = w.register_channel(topic="/t", message_encoding="raw", schema_id=sid, metadata={})
    row = np.zeros((1, 4), dtype=np.uint8)
    with pytest.raises(TelemetryFormatError, match=r"channel_id: expected one of \[1\], found 9"):
        w.add_messages(9, log_time=np.array([0]), sequence=np.array([0]), data=row)
    with pytest.raises(TelemetryFormatError, match=r"log_time: expected >= 0 \[ns\], found -1"):
        w.add_messages(cid, log_time=np.array([-1]), sequence=np.array([0]), data=row)
    with pytest.raises(TelemetryFormatError, match=r"sequence: expected 0 <= s < 2\*\*32"):
        w.add_messages(cid, log_time=np.array([0]), sequence=np.array([2**32]), data=row)
    with pytest.raises(TelemetryFormatError, match="expected a 2-D uint8 array"):
        w.add_messages(cid, log_time=np.array([0]), sequence=np.array([0]), data=np.zeros((1, 4)))
    with pytest.raises(TelemetryFormatError, match=r"schema_id: expected 0 or one of \[1\], found 3"):
        w.register_channel(topic="/u", message_encoding="raw", schema_id=3, metadata={})
    with pytest.raises(TelemetryFormatError, match="compression"):
        McapBlockWriter(io.BytesIO(), chunk_size=1024, compression="gzip")  # type: ignore[arg-type]


def test_message_record_layout_is_the_spec_layout() -> None:
    """One message: opcode 0x05, uint64 length, uint16 channel, uint32 sequence, two uint64
    times, data (MCAP spec), checked against a struct.pack reference."""
    buf = io.BytesIO()
    w = McapBlockWriter(buf, chunk_size=1 << 20, compression="")
    w.start(profile="", library="x")
    cid = w.register_channel(topic="/t", message_encoding="raw", schema_id=0, metadata={})
    before = buf.tell()
    w.add_messages(cid, log_time=np.array([7, 2**63 + 5], dtype=np.uint64), sequence=np.array([3, 2**32 - 1]),
                   data=np.array([[1, 2, 3], [4, 5, 6]], dtype=np.uint8))
    assert buf.tell() == before  # still buffered in the open chunk
    w.finish()
    raw = buf.getvalue()
    recs = _walk(raw)
    (chunk,) = [f for op, _, f in recs if op == 0x06]
    ref = (struct.pack("<BQHIQQ", 5, 2 + 4 + 8 + 8 + 3, cid, 3, 7, 7) + bytes([1, 2, 3])
           + struct.pack("<BQHIQQ", 5, 2 + 4 + 8 + 8 + 3, cid, 2**32 - 1, 2**63 + 5, 2**63 + 5) + bytes([4, 5, 6]))
    assert chunk["records"] == ref and MESSAGE_HEADER == 31
    (mi,) = [f for op, _, f in recs if op == 0x07]
    assert mi["entries"] == [(7, 0), (2**63 + 5, 34)]
