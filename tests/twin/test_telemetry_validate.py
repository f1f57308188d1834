"""Tests of the MCAP/Canopy file validator (twin.telemetry.validate).

Good inputs: files from our writer and the MCAP format's public conformance files. Bad inputs:
deliberately broken copies, each located with the independent mcap library summary (record
offsets) and patched at byte offsets that follow from the MCAP specification's record layouts.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from twin.telemetry.errors import TelemetryFormatError
from twin.telemetry.reader import open_telemetry
from twin.telemetry.schema import PointInfo, catalogue_to_json, encode_zone_sample, file_descriptor_set
from twin.telemetry.validate import Problem, check_file
from twin.telemetry.writer import TelemetryWriter

CONFORMANCE = Path("/work/shared/conformance/mcap")
T0 = 1_735_689_600_000_000_000
S = 1_000_000_000
FOOTER = 29  # opcode 1 + length 8 + summary_start 8 + summary_offset_start 8 + crc 4


def _pts(n: int) -> list[PointInfo]:
    return [PointInfo(index=i, name=f"p{i}", quantity="q", unit="u", accuracy=0.1) for i in range(n)]


def _good(path: Path, *, compression: str = "zstd") -> Path:
    rng = np.random.default_rng(1)
    with TelemetryWriter(path, facility_id="fac", fleet="demo", seed=1, generator_version="0.1",
                         spec_toml=b"x = 1\n", chunk_size=8 * 1024, compression=compression) as w:
        for z in ("a", "b"):
            w.add_zone(z, _pts(12))
        t = T0 + np.arange(400, dtype=np.int64) * S
        for a in range(0, 400, 50):
            for z in ("a", "b"):
                w.write_block(z, t[a : a + 50], rng.normal(size=(50, 12)))
    return path


def _chunk_indexes(path: Path) -> list:
    with open(path, "rb") as fh:
        s = make_reader(fh).get_summary()
    assert s is not None
    return s.chunk_indexes


def _errors(ps: list[Problem]) -> list[Problem]:
    return [p for p in ps if p.severity == "error"]


def _find(ps: list[Problem], check: str) -> Problem:
    hits = [p for p in ps if p.check == check]
    assert hits, f"expected a {check!r} problem, found {[str(p) for p in ps]}"
    return hits[0]


def _patch(src: Path, dst: Path, at: int, new: bytes) -> Path:
    b = bytearray(src.read_bytes())
    b[at : at + len(new)] = new
    dst.write_bytes(bytes(b))
    return dst


def test_good_file_has_no_problems(tmp_path: Path) -> None:
    assert check_file(_good(tmp_path / "g.mcap"), canopy="require") == []
    assert check_file(_good(tmp_path / "n.mcap", compression="none"), canopy="require") == []
    assert check_file(_good(tmp_path / "l.mcap", compression="lz4"), canopy="require") == []


def test_conformance_files_pass() -> None:
    files = sorted(CONFORMANCE.glob("*/*.mcap"))
    assert len(files) == 416
    for f in files:
        ps = check_file(f)
        assert _errors(ps) == [], f"{f.name}: {[str(p) for p in ps]}"
        # TenMessages really has decreasing log times on one channel: the only warning allowed
        assert all(p.check == "log_time_order" for p in ps), f.name
        assert not ps or f.name.startswith("TenMessages"), f.name
    ten = check_file(CONFORMANCE / "TenMessages" / "TenMessages.mcap")
    assert ten and ten[0].check == "log_time_order" and "channel 1" in ten[0].message


def test_flipped_byte_in_uncompressed_chunk_is_a_crc_problem_at_the_chunk(tmp_path: Path) -> None:
    good = _good(tmp_path / "g.mcap", compression="none")
    ci = _chunk_indexes(good)[3]
    records_at = ci.chunk_start_offset + 9 + 8 + 8 + 8 + 4 + 4 + 0 + 8  # compression "" -> 0 bytes
    b = good.read_bytes()
    at = records_at + 200
    bad = _patch(good, tmp_path / "flip.mcap", at, bytes([b[at] ^ 0x40]))
    p = _find(check_file(bad), "chunk_crc")
    assert p.severity == "error" and p.record == "Chunk" and p.offset == ci.chunk_start_offset
    assert "CRC expected 0x" in p.message and "found 0x" in p.message
    with open_telemetry(bad) as f, pytest.raises(TelemetryFormatError, match=f"Chunk at offset {ci.chunk_start_offset}: CRC mismatch"):
        for z in f.zones:
            f.read_zone(z)


@pytest.mark.parametrize("frac", [0.2, 0.5, 0.8])
def test_flipped_byte_in_zstd_chunk_names_the_chunk(tmp_path: Path, frac: float) -> None:
    good = _good(tmp_path / "g.mcap")
    ci = _chunk_indexes(good)[2]
    records_at = ci.chunk_start_offset + 9 + 8 + 8 + 8 + 4 + 4 + 4 + 8  # compression "zstd"
    at = records_at + int(ci.compressed_size * frac)
    b = good.read_bytes()
    bad = _patch(good, tmp_path / "flip.mcap", at, bytes([b[at] ^ 0x01]))
    ps = [p for p in check_file(bad) if p.record == "Chunk"]
    assert ps and ps[0].offset == ci.chunk_start_offset
    assert ps[0].check in {"chunk_crc", "chunk_decompress", "chunk_size"}


def test_truncated_file(tmp_path: Path) -> None:
    good = _good(tmp_path / "g.mcap")
    raw = good.read_bytes()
    (tmp_path / "t.mcap").write_bytes(raw[: len(raw) * 2 // 3])
    ps = check_file(tmp_path / "t.mcap")
    p = _find(ps, "magic")
    assert "expected trailing magic" in p.message and "truncated" in p.message
    rec = _find(ps, "record")  # the record cut in the middle
    assert "runs past the end" in rec.message or "9-byte record header" in rec.message
    (tmp_path / "e.mcap").write_bytes(b"")
    assert [p.check for p in check_file(tmp_path / "e.mcap")] == ["magic"]


def test_bad_leading_magic(tmp_path: Path) -> None:
    good = _good(tmp_path / "g.mcap")
    ps = check_file(_patch(good, tmp_path / "m.mcap", 1, b"X"))
    assert len(ps) == 1 and ps[0].check == "magic" and ps[0].offset == 0
    assert "expected leading magic" in ps[0].message and "XCAP" in ps[0].message


def test_wrong_summary_start(tmp_path: Path) -> None:
    good = _good(tmp_path / "g.mcap")
    n = good.stat().st_size
    foot = n - 8 - FOOTER
    (ss,) = struct.unpack_from("<Q", good.read_bytes(), foot + 9)
    bad = _patch(good, tmp_path / "s.mcap", foot + 9, struct.pack("<Q", ss + 7))
    p = _find(check_file(bad), "summary_offset")
    assert p.record == "Footer" and p.offset == foot
    assert f"summary_start expected {ss}" in p.message and f"found {ss + 7}" in p.message


def test_wrong_summary_offset_start_and_summary_crc(tmp_path: Path) -> None:
    good = _good(tmp_path / "g.mcap")
    raw = good.read_bytes()
    foot = len(raw) - 8 - FOOTER
    (so,) = struct.unpack_from("<Q", raw, foot + 17)
    bad = _patch(good, tmp_path / "o.mcap", foot + 17, struct.pack("<Q", so - 3))
    ps = check_file(bad)
    assert "summary_offset_start expected" in _find(ps, "summary_offset").message
    assert _find(ps, "summary_crc").offset == foot  # the CRC covers the footer fields too


def test_wrong_chunk_index_offset(tmp_path: Path) -> None:
    good = _good(tmp_path / "g.mcap")
    raw = good.read_bytes()
    ci = _chunk_indexes(good)[1]
    key = struct.pack("<QQQ", ci.message_start_time, ci.message_end_time, ci.chunk_start_offset)
    at = raw.rindex(key)  # the ChunkIndex record in the summary, after the data section
    bad = _patch(good, tmp_path / "c.mcap", at + 16, struct.pack("<Q", ci.chunk_start_offset + 1))
    p = _find(check_file(bad), "chunk_index")
    assert p.record == "ChunkIndex" and p.offset == at - 9
    assert f"chunk_start_offset {ci.chunk_start_offset + 1}: expected a Chunk record there" in p.message


def test_message_index_pointing_nowhere(tmp_path: Path) -> None:
    good = _good(tmp_path / "g.mcap")
    ci = _chunk_indexes(good)[0]
    cid, mi_off = sorted(ci.message_index_offsets.items())[0]
    raw = good.read_bytes()
    assert raw[mi_off] == 0x07
    entry0 = mi_off + 9 + 2 + 4  # first (log_time, offset) pair
    (t, o) = struct.unpack_from("<QQ", raw, entry0)
    bad = _patch(good, tmp_path / "mi.mcap", entry0 + 8, struct.pack("<Q", o + 1))
    p = _find(check_file(bad), "message_index")
    assert p.offset == mi_off and f"entry (log_time {t}, offset {o + 1}) points at no Message" in p.message


def test_statistics_count_mismatch(tmp_path: Path) -> None:
    good = _good(tmp_path / "g.mcap")
    with open(good, "rb") as fh:
        st = make_reader(fh).get_summary().statistics  # type: ignore[union-attr]
    raw = good.read_bytes()
    body_len = 8 + 2 + 4 * 4 + 8 + 8 + 4 + 10 * len(st.channel_message_counts)
    key = b"\x0b" + struct.pack("<QQ", body_len, st.message_count)
    at = raw.index(key)
    bad = _patch(good, tmp_path / "st.mcap", at + 9, struct.pack("<Q", st.message_count + 1))
    p = _find(check_file(bad), "statistics")
    assert p.offset == at and f"message_count: expected {st.message_count}" in p.message


def test_wrong_chunk_uncompressed_size(tmp_path: Path) -> None:
    good = _good(tmp_path / "g.mcap", compression="none")
    ci = _chunk_indexes(good)[0]
    bad = _patch(good, tmp_path / "u.mcap", ci.chunk_start_offset + 9 + 16,
                 struct.pack("<Q", ci.uncompressed_size + 5))
    p = _find(check_file(bad), "chunk_size")
    assert p.offset == ci.chunk_start_offset
    assert f"expected {ci.uncompressed_size + 5} uncompressed bytes, found {ci.uncompressed_size}" in p.message


def _raw_file(path: Path, *, log_times: list[int], n_values: int = 3, metadata_points: str | None = None,
              schema_version: str = "1") -> Path:
    with open(path, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema("canopy.ZoneTelemetry", "protobuf", file_descriptor_set())
        pts = catalogue_to_json(_pts(3)) if metadata_points is None else metadata_points
        cid = w.register_channel("/f/z/telemetry", "protobuf", sid, {
            "canopy.facility_id": "f", "canopy.zone_id": "z", "canopy.schema_version": schema_version,
            "canopy.n_points": "3", "canopy.points": pts})
        for i, t in enumerate(log_times):
            w.add_message(cid, t, encode_zone_sample(facility_id="f", zone_id="z", t_ns=t, sequence=i,
                                                     values=np.ones(n_values)), t, i)
        w.finish()
    return path


def test_non_monotonic_log_times_warn(tmp_path: Path) -> None:
    ps = check_file(_raw_file(tmp_path / "t.mcap", log_times=[10, 30, 20, 40]))
    assert [p.severity for p in ps] == ["warning"]
    assert ps[0].check == "log_time_order" and "log time 20 is before the previous message's 30" in ps[0].message
    assert check_file(_raw_file(tmp_path / "ok.mcap", log_times=[10, 20, 20, 40])) == []  # equal is fine


def test_canopy_value_count_must_match_catalogue(tmp_path: Path) -> None:
    ps = check_file(_raw_file(tmp_path / "v.mcap", log_times=[1, 2], n_values=4))
    p = _find(ps, "canopy_values")
    assert p.record == "Message" and "expected 3 values (catalogue length), found 4" in p.message
    assert check_file(tmp_path / "v.mcap", canopy="off") == []


def test_canopy_catalogue_and_version_checks(tmp_path: Path) -> None:
    ps = check_file(_raw_file(tmp_path / "c.mcap", log_times=[1], metadata_points="[{"))
    assert "unparseable" in _find(ps, "canopy_catalogue").message
    ps = check_file(_raw_file(tmp_path / "s.mcap", log_times=[1], schema_version="9"))
    assert "expected canopy.schema_version '1', found '9'" in _find(ps, "canopy_schema").message
    ps = check_file(CONFORMANCE / "OneMessage" / "OneMessage.mcap", canopy="require")
    assert {p.check for p in ps} == {"canopy_schema", "canopy_metadata"}


def test_data_section_crc_is_checked(tmp_path: Path) -> None:
    """A flipped byte in a Metadata record (outside any chunk) is caught by the DataEnd CRC."""
    good = _good(tmp_path / "g.mcap")
    raw = good.read_bytes()
    at = raw.index(b"demo")  # the fleet name inside the canopy Metadata record
    bad = _patch(good, tmp_path / "d.mcap", at, b"dEmo")
    p = _find(check_file(bad), "data_crc")
    de = raw.rindex(b"\x0f" + struct.pack("<Q", 4))
    assert p.offset == de and f"over bytes [0, {de})" in p.message
    assert zlib.crc32(raw[:de]) == struct.unpack_from("<I", raw, de + 9)[0]  # reference CRC


def test_every_single_bit_flip_is_detected(tmp_path: Path) -> None:
    """Flip one bit at ~200 positions spread over a whole file (and every byte of its tail):
    the validator reports an error every time and never crashes; the reader either raises
    TelemetryFormatError or returns exactly the original samples (never silently wrong data)."""
    path = tmp_path / "g.mcap"
    with TelemetryWriter(path, facility_id="fac", fleet="demo", seed=1, generator_version="0.1",
                         spec_toml=b"x = 1\n", chunk_size=2048) as w:
        for z in ("a", "b"):
            w.add_zone(z, _pts(4))
            w.write_block(z, T0 + np.arange(120, dtype=np.int64) * S, np.arange(480.0).reshape(120, 4) / 7)
    raw = path.read_bytes()
    with open_telemetry(path) as f:
        ref = {z: b.values.copy() for z, b in f.read_zones().items()}
    positions = list(range(0, len(raw), max(1, len(raw) // 200))) + list(range(len(raw) - 90, len(raw)))
    for i, pos in enumerate(positions):
        b = bytearray(raw)
        b[pos] ^= 1 << (i % 8)
        bad = tmp_path / "m.mcap"
        bad.write_bytes(bytes(b))
        errors = _errors(check_file(bad, canopy="require"))
        assert errors, f"bit flip at {pos} went undetected"
        try:
            with open_telemetry(bad) as f:
                got = f.read_zones()
        except TelemetryFormatError:
            continue
        for z, v in ref.items():
            np.testing.assert_array_equal(got[z].values, v, err_msg=f"silent corruption, flip at {pos}")
