"""Tests of the Canopy telemetry message layout (twin.telemetry.schema).

References are hand-encoded protobuf wire bytes (https://protobuf.dev/programming-guides/encoding/)
and field numbers of google/protobuf/descriptor.proto, not the code's own output.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.telemetry.errors import TelemetryFormatError
from twin.telemetry.schema import (
    QUALITY_MISSING,
    QUALITY_STALE,
    FaultLabel,
    PointInfo,
    catalogue_from_json,
    catalogue_to_json,
    decode_batch,
    decode_known,
    decode_many,
    decode_zone_sample,
    encode_zone_sample,
    file_descriptor_set,
)


def _f32(x: float) -> bytes:
    return struct.pack("<f", x)


def test_encoding_matches_hand_encoded_wire_bytes() -> None:
    msg = encode_zone_sample(
        facility_id="f1", zone_id="z-01", t_ns=123, sequence=7, values=[1.5, math.nan, 3.0],
        quality=[QUALITY_STALE, QUALITY_MISSING, 0],
    )
    expected = (
        b"\x09" + (123).to_bytes(8, "little")  # field 1 fixed64
        + b"\x15" + (7).to_bytes(4, "little")  # field 2 fixed32
        + b"\x1a\x02f1"  # field 3 string
        + b"\x22\x04z-01"  # field 4 string
        + b"\x2a\x0c" + b"\x00\x00\xc0\x3f" + b"\x00\x00\xc0\x7f" + b"\x00\x00\x40\x40"  # packed floats
        + b"\x32\x03\x02\x01\x00"  # quality bytes
    )
    assert msg == expected


def test_nan_sets_missing_flag_and_missing_on_a_value_is_rejected() -> None:
    msg = encode_zone_sample(facility_id="f", zone_id="z", t_ns=0, sequence=0, values=[math.nan, 2.0])
    s = decode_zone_sample(msg)
    assert s.quality.tolist() == [QUALITY_MISSING, 0]
    with pytest.raises(TelemetryFormatError, match="MISSING flag set on a non-NaN value"):
        encode_zone_sample(facility_id="f", zone_id="z", t_ns=0, sequence=0, values=[1.0], quality=[1])
    with pytest.raises(TelemetryFormatError, match="reserved bits"):
        encode_zone_sample(facility_id="f", zone_id="z", t_ns=0, sequence=0, values=[1.0], quality=[0x80])


def test_decoder_accepts_other_protobuf_encodings() -> None:
    """Any field order, unknown fields, unpacked floats and omitted defaults are valid protobuf."""
    msg = (
        b"\x22\x01z"  # zone first
        + b"\x2d" + _f32(2.5)  # unpacked float (field 5, wire type 5)
        + b"\x2d" + _f32(-1.0)
        + b"\x38\x96\x01"  # unknown field 7, varint 150: must be skipped
        + b"\x1a\x03fac"
        + b"\x09" + (10**18).to_bytes(8, "little")
    )  # sequence and quality omitted -> defaults
    s = decode_zone_sample(msg)
    assert (s.t_ns, s.sequence, s.facility_id, s.zone_id) == (10**18, 0, "fac", "z")
    assert s.values.tolist() == [2.5, -1.0]
    assert s.quality.tolist() == [0, 0]
    # decode_many falls back to the general path for such messages
    t, v = decode_many([msg, msg])
    assert t.tolist() == [10**18, 10**18] and v.tolist() == [[2.5, -1.0]] * 2


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (b"\x09\x01\x02", "truncated fixed64"),
        (b"\x2a\x05" + b"\x00" * 5, "multiple of 4"),
        (b"\x1a\x10ab", "expected 16 bytes, found 2"),
        (b"\x0a\x00", "field 1 at byte 0: expected wire type 1, found 2"),
        (b"\x2a\x04" + _f32(1.0) + b"\x32\x02\x00\x00", "expected 1 quality bytes"),
        (b"\x3b", "unsupported wire type 3"),
    ],
)
def test_malformed_messages_are_rejected_precisely(data: bytes, match: str) -> None:
    with pytest.raises(TelemetryFormatError, match=match):
        decode_zone_sample(data)


def test_decode_many_rejects_mixed_zones() -> None:
    a = encode_zone_sample(facility_id="f", zone_id="za", t_ns=1, sequence=0, values=[1.0, 2.0])
    b = encode_zone_sample(facility_id="f", zone_id="zb", t_ns=2, sequence=1, values=[1.0, 2.0])
    with pytest.raises(TelemetryFormatError, match="message 1: expected f/za"):
        decode_many([a, b])
    with pytest.raises(TelemetryFormatError, match="at least 1 message"):
        decode_many([])


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 20),
    p=st.integers(1, 40),
    seed=st.integers(0, 2**32 - 1),
    zone=st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True),
)
def test_batch_decode_equals_per_message_decode(n: int, p: int, seed: int, zone: str) -> None:
    rng = np.random.default_rng(seed)
    values = rng.normal(scale=1e3, size=(n, p)).astype(np.float32)
    values[rng.random((n, p)) < 0.1] = np.nan
    t = np.sort(rng.integers(0, 2**62, size=n))
    msgs = [
        encode_zone_sample(facility_id="fac", zone_id=zone, t_ns=int(t[i]), sequence=i, values=values[i])
        for i in range(n)
    ]
    b = decode_batch(msgs)
    singles = [decode_zone_sample(m) for m in msgs]
    assert b.t_ns.tolist() == [s.t_ns for s in singles] == t.tolist()
    assert b.sequence.tolist() == list(range(n))
    np.testing.assert_array_equal(b.values, values)  # NaN == NaN for assert_array_equal
    np.testing.assert_array_equal(b.values, np.stack([s.values for s in singles]))
    assert np.array_equal(b.quality == QUALITY_MISSING, np.isnan(values))
    assert b.values.dtype == np.float32 and b.values.shape == (n, p)


def _parse(buf: bytes) -> list[tuple[int, int, object]]:
    """Minimal independent protobuf parser: (field, wire type, value)."""
    out, pos = [], 0
    while pos < len(buf):
        tag, pos = _varint(buf, pos)
        f, wt = tag >> 3, tag & 7
        if wt == 0:
            v, pos = _varint(buf, pos)
        elif wt == 2:
            ln, pos = _varint(buf, pos)
            v, pos = buf[pos : pos + ln], pos + ln
        else:
            raise AssertionError(f"unexpected wire type {wt}")
        out.append((f, wt, v))
    return out


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    r, s = 0, 0
    while True:
        b = buf[pos]
        pos += 1
        r |= (b & 0x7F) << s
        s += 7
        if b < 0x80:
            return r, pos


def test_file_descriptor_set_describes_the_proto() -> None:
    (f1, wt, fdp), = _parse(file_descriptor_set())
    assert (f1, wt) == (1, 2)  # FileDescriptorSet.file
    top = _parse(fdp)  # type: ignore[arg-type]
    d = {f: v for f, _, v in top}
    assert d[1] == b"canopy_zone_telemetry.proto" and d[2] == b"canopy" and d[12] == b"proto3"
    msg = _parse(d[4])  # type: ignore[arg-type]
    assert msg[0] == (1, 2, b"ZoneTelemetry")
    fields = {}
    for f, _, v in msg[1:]:
        assert f == 2
        fd = {k: val for k, _, val in _parse(v)}  # type: ignore[arg-type]
        fields[fd[1]] = (fd[3], fd[4], fd[5])
    # (number, label, type) per descriptor.proto: LABEL_OPTIONAL=1, LABEL_REPEATED=3,
    # TYPE_FLOAT=2, TYPE_FIXED64=6, TYPE_FIXED32=7, TYPE_STRING=9, TYPE_BYTES=12
    assert fields == {
        b"t_ns": (1, 1, 6), b"sequence": (2, 1, 7), b"facility_id": (3, 1, 9),
        b"zone_id": (4, 1, 9), b"values": (5, 3, 2), b"quality": (6, 1, 12),
    }


def test_proto_file_declares_the_same_fields() -> None:
    from pathlib import Path

    text = (Path(__file__).parents[2] / "datasets/schemas/canopy_zone_telemetry.proto").read_text()
    for decl in (
        "fixed64 t_ns = 1;", "fixed32 sequence = 2;", "string facility_id = 3;",
        "string zone_id = 4;", "repeated float values = 5 [packed = true];", "bytes quality = 6;",
        "package canopy;", "message ZoneTelemetry",
    ):
        assert decl in text


def test_catalogue_json_round_trip_and_errors() -> None:
    pts = [
        PointInfo(index=0, name="t_air_c", quantity="air_temperature", unit="degC", sensor="HMP110",
                  interface="4-20mA:AI1 -40..60 degC", accuracy=0.2),
        PointInfo(index=1, name="co2_ppm", quantity="co2", unit="ppm", accuracy=0.03, accuracy_kind="relative"),
        PointInfo(index=2, name="par", quantity="ppfd", unit="umol/m2/s"),
    ]
    back = catalogue_from_json(catalogue_to_json(pts))
    assert back[:2] == pts[:2] and math.isnan(back[2].accuracy) and back[2].name == "par"
    with pytest.raises(TelemetryFormatError, match=r"catalogue\[1\] \('b'\): expected index 1, found 2"):
        catalogue_to_json([PointInfo(index=0, name="a", quantity="q", unit="u"),
                           PointInfo(index=2, name="b", quantity="q", unit="u")])
    with pytest.raises(TelemetryFormatError, match="duplicate point name 'a'"):
        catalogue_to_json([PointInfo(index=0, name="a", quantity="q", unit="u"),
                           PointInfo(index=1, name="a", quantity="q", unit="u")])
    with pytest.raises(TelemetryFormatError, match="unparseable"):
        catalogue_from_json("[{")
    with pytest.raises(TelemetryFormatError, match="unknown keys"):
        catalogue_from_json('[{"index":0,"name":"a","quantity":"q","unit":"u","colour":"red"}]')
    with pytest.raises(TelemetryFormatError, match="accuracy_kind"):
        PointInfo(index=0, name="a", quantity="q", unit="u", accuracy_kind="percent")  # type: ignore[arg-type]


def test_fault_label_json_round_trip() -> None:
    f = FaultLabel(fault_id="f-1", kind="drift", start_ns=5, end_ns=9, zone_id="z1",
                   points=("t_air_c",), params={"rate_k_per_day": 0.5})
    assert FaultLabel.from_json(f.to_json()) == f
    with pytest.raises(TelemetryFormatError, match="start_ns <= end_ns"):
        FaultLabel(fault_id="f", kind="k", start_ns=9, end_ns=5, zone_id="z")
    with pytest.raises(TelemetryFormatError, match="expected keys"):
        FaultLabel.from_json(b'{"kind":"x"}')


@pytest.mark.parametrize("bad", ["", "a/b", "a b", "x" * 65, "zone*"])
def test_ids_are_restricted_to_key_safe_characters(bad: str) -> None:
    with pytest.raises(TelemetryFormatError, match="zone_id: expected 1..64 characters"):
        encode_zone_sample(facility_id="f", zone_id=bad, t_ns=0, sequence=0, values=[1.0])


def test_decode_known_equals_decode_batch_and_refuses_other_layouts():
    from twin.telemetry.schema import make_layout

    lay = make_layout(facility_id="gh-1", zone_id="bay-2", n_points=7)
    rng = np.random.default_rng(5)
    v = rng.normal(20, 3, (4, 7)).astype(np.float32)
    v[1, 3] = np.nan
    msgs = [encode_zone_sample(facility_id="gh-1", zone_id="bay-2", t_ns=10**18 + k, sequence=k, values=v[k],
                               quality=np.full(7, 2 * k, np.uint8)) for k in range(4)]
    a, b = decode_batch(msgs), decode_known(msgs, lay)
    for f in ("t_ns", "sequence", "values", "quality"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=f == "values"), f
    assert (b.facility_id, b.zone_id) == ("gh-1", "bay-2")
    other = encode_zone_sample(facility_id="gh-1", zone_id="bay-3", t_ns=1, sequence=0, values=v[0])
    assert decode_known([msgs[0], other], lay) is None  # another zone's ids: same length, other bytes
    assert decode_known([msgs[0][:-1]], lay) is None and decode_known([], lay) is None
