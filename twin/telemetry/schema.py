"""Canopy telemetry message layout: encoding, decoding and the point catalogue.

One message per zone per sample carries all of that zone's points. The message is the protobuf
message ``canopy.ZoneTelemetry`` (``datasets/schemas/canopy_zone_telemetry.proto``), so Foxglove
and any protobuf decoder can open it; this module writes the protobuf wire format by hand
(``protobuf`` is not a dependency) and always emits every field in field-number order, which
makes every message of one zone the same length with the same byte layout::

    offset        bytes  content
    0             1      0x09                      tag: field 1 (t_ns), wire type 1 (fixed64)
    1             8      t_ns        uint64 LE     sample time [ns] since the Unix epoch, UTC
    9             1      0x15                      tag: field 2 (sequence), wire type 5 (fixed32)
    10            4      sequence    uint32 LE
    14            1      0x1A                      tag: field 3 (facility_id), wire type 2
    15            v      len(facility_id)  varint, then the UTF-8 bytes
    ...           1      0x22                      tag: field 4 (zone_id), wire type 2
    ...           v      len(zone_id)      varint, then the UTF-8 bytes
    ...           1      0x2A                      tag: field 5 (values, packed), wire type 2
    ...           v      4*n               varint, then n float32 LE
    ...           1      0x32                      tag: field 6 (quality), wire type 2
    ...           v      n                 varint, then n uint8 flag bytes

Because the layout is fixed per zone, :func:`decode_many` turns a list of messages into a
``(n_samples, n_points)`` float32 array with a handful of numpy operations and no per-value
Python work. Messages written by other protobuf encoders (any field order, omitted defaults,
unpacked floats) are still accepted: they take the general per-message path.

References
----------
.. [1] Protocol Buffers, "Encoding", https://protobuf.dev/programming-guides/encoding/
.. [2] MCAP, "Well-known schema encodings: protobuf", https://mcap.dev/spec/registry
"""

from __future__ import annotations

import json
import re
import struct
from dataclasses import asdict, dataclass, field
from typing import Any, Literal, Sequence, get_args

import numpy as np
from numpy.typing import NDArray

from twin.telemetry.errors import TelemetryFormatError

SCHEMA_NAME = "canopy.ZoneTelemetry"
"""MCAP schema name (the fully qualified protobuf message name)."""
SCHEMA_VERSION = 1
"""Version of the Canopy telemetry layout, stored in channel metadata ``canopy.schema_version``."""
FAULT_SCHEMA_NAME = "canopy.FaultLabel"
"""MCAP schema name of the ``/faults`` channel (JSON Schema, JSON messages)."""

QUALITY_MISSING = 0x01
QUALITY_STALE = 0x02
QUALITY_OUT_OF_RANGE = 0x04
QUALITY_DEVICE_FAULT = 0x08
QUALITY_ESTIMATED = 0x10
QUALITY_RESERVED_MASK = 0xE0

MAX_POINTS_PER_ZONE = 65_536
_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")

AccuracyKind = Literal["absolute", "relative"]
_ACCURACY_KINDS = get_args(AccuracyKind)


def check_id(value: str, *, what: str) -> str:
    """Check a facility or zone identifier (``[A-Za-z0-9_-]``, 1..64 characters).

    Identifiers become MCAP topic segments (``/<facility>/<zone>/telemetry``) and Zenoh key
    segments (``canopy/<facility>/<zone>/telemetry``), so they must not contain ``/``, ``*``,
    ``$``, ``?``, ``#`` or whitespace.
    """
    if not isinstance(value, str) or not _ID_RE.match(value):
        raise TelemetryFormatError(
            f"{what}: expected 1..64 characters from [A-Za-z0-9_-], found {value!r}"
        )
    return value


# --------------------------------------------------------------------------------------------
# Point catalogue
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class PointInfo:
    """One telemetry point of a zone, as listed in the channel's point catalogue.

    Parameters
    ----------
    index : int
        Position of the point in every message's ``values`` array [-], 0-based.
    name : str
        Unique name of the point within the zone, e.g. ``"t_air_c_1"``.
    quantity : str
        Physical quantity, e.g. ``"air_temperature"``, ``"relative_humidity"``, ``"co2"``.
    unit : str
        Unit of the values as written, e.g. ``"degC"``, ``"%"``, ``"ppm"``, ``"W/m2"``.
    sensor : str
        Sensor model / make, e.g. ``"Vaisala HMP110"``.
    interface : str
        Acquisition interface and address, e.g. ``"4-20mA:AI3 0..50 degC"``,
        ``"modbus-rtu:slave=7,reg=30001"``.
    accuracy : float
        Stated accuracy of the sensor (±), absolute in ``unit`` or relative (fraction of the
        reading) according to ``accuracy_kind``; from the sensor's datasheet.
    accuracy_kind : {"absolute", "relative"}
        How ``accuracy`` is expressed.
    """

    index: int
    name: str
    quantity: str
    unit: str
    sensor: str = ""
    interface: str = ""
    accuracy: float = float("nan")
    accuracy_kind: AccuracyKind = "absolute"

    def __post_init__(self) -> None:
        if not isinstance(self.index, int) or self.index < 0:
            raise TelemetryFormatError(
                f"PointInfo.index: expected an int >= 0, found {self.index!r}"
            )
        for attr in ("name", "quantity", "unit", "sensor", "interface"):
            if not isinstance(getattr(self, attr), str):
                raise TelemetryFormatError(
                    f"PointInfo.{attr}: expected str, found {type(getattr(self, attr)).__name__}"
                )
        if not self.name:
            raise TelemetryFormatError("PointInfo.name: expected a non-empty name, found ''")
        if self.accuracy_kind not in _ACCURACY_KINDS:
            raise TelemetryFormatError(
                f"PointInfo.accuracy_kind: expected one of {_ACCURACY_KINDS}, "
                f"found {self.accuracy_kind!r}"
            )
        if not isinstance(self.accuracy, (int, float)) or isinstance(self.accuracy, bool):
            raise TelemetryFormatError(
                f"PointInfo.accuracy: expected a number, found {self.accuracy!r}"
            )

    def to_dict(self) -> dict[str, Any]:
        """Return the JSON-ready dict (NaN accuracy becomes ``null``)."""
        d = asdict(self)
        if d["accuracy"] != d["accuracy"]:
            d["accuracy"] = None
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PointInfo":
        """Build from a dict as produced by :meth:`to_dict`; unknown keys are an error."""
        if not isinstance(d, dict):
            raise TelemetryFormatError(f"point: expected a JSON object, found {type(d).__name__}")
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(d) - known
        if unknown:
            raise TelemetryFormatError(
                f"point {d.get('name')!r}: unknown keys {sorted(unknown)}, expected a subset of "
                f"{sorted(known)}"
            )
        missing = {"index", "name", "quantity", "unit"} - set(d)
        if missing:
            raise TelemetryFormatError(
                f"point {d.get('name')!r}: missing required keys {sorted(missing)}"
            )
        kw = dict(d)
        if kw.get("accuracy") is None:
            kw["accuracy"] = float("nan")
        return cls(**kw)


def check_catalogue(points: Sequence[PointInfo]) -> None:
    """Check that indices are 0..n-1 in order and names are unique.

    Raises
    ------
    TelemetryFormatError
        Naming the first offending point.
    """
    n = len(points)
    if n == 0:
        raise TelemetryFormatError("catalogue: expected at least 1 point, found 0")
    if n > MAX_POINTS_PER_ZONE:
        raise TelemetryFormatError(
            f"catalogue: expected at most {MAX_POINTS_PER_ZONE} points, found {n}"
        )
    seen: set[str] = set()
    for i, p in enumerate(points):
        if not isinstance(p, PointInfo):
            raise TelemetryFormatError(
                f"catalogue[{i}]: expected PointInfo, found {type(p).__name__}"
            )
        if p.index != i:
            raise TelemetryFormatError(
                f"catalogue[{i}] ({p.name!r}): expected index {i}, found {p.index}"
            )
        if p.name in seen:
            raise TelemetryFormatError(f"catalogue[{i}]: duplicate point name {p.name!r}")
        seen.add(p.name)


def catalogue_to_json(points: Sequence[PointInfo]) -> str:
    """Serialise a point catalogue to the JSON string stored in channel metadata ``canopy.points``."""
    check_catalogue(points)
    return json.dumps([p.to_dict() for p in points], separators=(",", ":"), allow_nan=False)


def catalogue_from_json(text: str) -> list[PointInfo]:
    """Parse and check a catalogue JSON string (see :func:`catalogue_to_json`)."""
    try:
        raw = json.loads(text)
    except (json.JSONDecodeError, TypeError) as exc:
        raise TelemetryFormatError(f"catalogue: expected a JSON list, found unparseable text ({exc})") from exc
    if not isinstance(raw, list):
        raise TelemetryFormatError(f"catalogue: expected a JSON list, found {type(raw).__name__}")
    points = [PointInfo.from_dict(d) for d in raw]
    check_catalogue(points)
    return points


# --------------------------------------------------------------------------------------------
# Fault labels (ground truth, /faults channel)
# --------------------------------------------------------------------------------------------

FAULT_JSON_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": FAULT_SCHEMA_NAME,
    "description": "Ground-truth label of one injected fault; times in ns since the Unix epoch (UTC).",
    "type": "object",
    "properties": {
        "fault_id": {"type": "string"},
        "kind": {"type": "string"},
        "start_ns": {"type": "integer", "minimum": 0},
        "end_ns": {"type": "integer", "minimum": 0},
        "zone_id": {"type": "string"},
        "points": {"type": "array", "items": {"type": "string"}},
        "params": {"type": "object"},
    },
    "required": ["fault_id", "kind", "start_ns", "end_ns", "zone_id", "points"],
    "additionalProperties": False,
}


@dataclass(frozen=True, slots=True)
class FaultLabel:
    """Ground truth of one injected fault, written on the ``/faults`` channel.

    Parameters
    ----------
    fault_id : str
        Unique id of the fault within the file.
    kind : str
        Fault kind, e.g. ``"drift"``, ``"stuck"``, ``"spike"``, ``"dropout"``.
    start_ns, end_ns : int
        Active interval [ns] since the Unix epoch, ``start_ns <= end_ns``.
    zone_id : str
        Zone the fault affects.
    points : tuple of str
        Names of the affected catalogue points (empty for equipment-level faults).
    params : dict
        Kind-specific parameters, JSON-serialisable, with units in the key names
        (e.g. ``{"rate_k_per_day": 0.5}``).
    """

    fault_id: str
    kind: str
    start_ns: int
    end_ns: int
    zone_id: str
    points: tuple[str, ...] = ()
    params: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.start_ns, int) or not isinstance(self.end_ns, int):
            raise TelemetryFormatError(
                f"fault {self.fault_id!r}: expected integer start_ns/end_ns, found "
                f"{type(self.start_ns).__name__}/{type(self.end_ns).__name__}"
            )
        if not 0 <= self.start_ns <= self.end_ns:
            raise TelemetryFormatError(
                f"fault {self.fault_id!r}: expected 0 <= start_ns <= end_ns, found "
                f"start_ns={self.start_ns}, end_ns={self.end_ns}"
            )
        if not self.kind or not self.fault_id:
            raise TelemetryFormatError(
                f"fault: expected non-empty fault_id and kind, found {self.fault_id!r}, {self.kind!r}"
            )
        object.__setattr__(self, "points", tuple(self.points))

    def to_json(self) -> bytes:
        """Serialise to the UTF-8 JSON bytes of one ``/faults`` message."""
        d = asdict(self)
        d["points"] = list(self.points)
        return json.dumps(d, separators=(",", ":"), allow_nan=False, sort_keys=True).encode()

    @classmethod
    def from_json(cls, data: bytes | str) -> "FaultLabel":
        """Parse one ``/faults`` message."""
        try:
            d = json.loads(data)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise TelemetryFormatError(f"fault label: expected JSON, found unparseable data ({exc})") from exc
        if not isinstance(d, dict):
            raise TelemetryFormatError(f"fault label: expected an object, found {type(d).__name__}")
        allowed = set(FAULT_JSON_SCHEMA["properties"])
        if set(d) - allowed or set(FAULT_JSON_SCHEMA["required"]) - set(d):
            raise TelemetryFormatError(
                f"fault label: expected keys {sorted(allowed)} (required "
                f"{FAULT_JSON_SCHEMA['required']}), found {sorted(d)}"
            )
        d["points"] = tuple(d["points"])
        return cls(**d)


# --------------------------------------------------------------------------------------------
# Protobuf descriptor (schema data of the MCAP Schema record)
# --------------------------------------------------------------------------------------------


def _varint(n: int) -> bytes:
    if n < 0:
        raise TelemetryFormatError(f"varint: expected a value >= 0, found {n}")
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _ld(field_no: int, payload: bytes) -> bytes:
    """Length-delimited field (wire type 2)."""
    return _varint(field_no << 3 | 2) + _varint(len(payload)) + payload


def _vi(field_no: int, value: int) -> bytes:
    """Varint field (wire type 0)."""
    return _varint(field_no << 3) + _varint(value)


# google/protobuf/descriptor.proto enum values [1]
_TYPE_FLOAT, _TYPE_FIXED64, _TYPE_FIXED32, _TYPE_STRING, _TYPE_BYTES = 2, 6, 7, 9, 12
_LABEL_OPTIONAL, _LABEL_REPEATED = 1, 3


def _field_descriptor(name: str, number: int, ftype: int, label: int, json_name: str, *, packed: bool = False) -> bytes:
    body = _ld(1, name.encode()) + _vi(3, number) + _vi(4, label) + _vi(5, ftype)
    if packed:
        body += _ld(8, _vi(2, 1))  # FieldOptions.packed = true
    body += _ld(10, json_name.encode())
    return body


def file_descriptor_set() -> bytes:
    """Serialised ``google.protobuf.FileDescriptorSet`` of ``canopy_zone_telemetry.proto``.

    This is the MCAP Schema record's ``data`` for schema encoding ``protobuf`` [2]_: a
    FileDescriptorSet (descriptor.proto fields: FileDescriptorSet.file = 1;
    FileDescriptorProto.name = 1, package = 2, message_type = 4, syntax = 12;
    DescriptorProto.name = 1, field = 2; FieldDescriptorProto.name = 1, number = 3, label = 4,
    type = 5, options = 8, json_name = 10).
    """
    fields = [
        _field_descriptor("t_ns", 1, _TYPE_FIXED64, _LABEL_OPTIONAL, "tNs"),
        _field_descriptor("sequence", 2, _TYPE_FIXED32, _LABEL_OPTIONAL, "sequence"),
        _field_descriptor("facility_id", 3, _TYPE_STRING, _LABEL_OPTIONAL, "facilityId"),
        _field_descriptor("zone_id", 4, _TYPE_STRING, _LABEL_OPTIONAL, "zoneId"),
        _field_descriptor("values", 5, _TYPE_FLOAT, _LABEL_REPEATED, "values", packed=True),
        _field_descriptor("quality", 6, _TYPE_BYTES, _LABEL_OPTIONAL, "quality"),
    ]
    message = _ld(1, b"ZoneTelemetry") + b"".join(_ld(2, f) for f in fields)
    fdp = (
        _ld(1, b"canopy_zone_telemetry.proto")
        + _ld(2, b"canopy")
        + _ld(4, message)
        + _ld(12, b"proto3")
    )
    return _ld(1, fdp)


# --------------------------------------------------------------------------------------------
# Encoding
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Layout:
    """Byte layout shared by every message of one zone (see module docstring).

    Attributes are byte offsets into a message; ``length`` is the message length [bytes].
    """

    facility_id: str
    zone_id: str
    n_points: int
    prefix: bytes  # bytes 14 .. values_offset (ids and the values tag/length)
    values_offset: int
    quality_offset: int
    length: int


def make_layout(*, facility_id: str, zone_id: str, n_points: int) -> Layout:
    """Compute the fixed byte layout of a zone's messages."""
    check_id(facility_id, what="facility_id")
    check_id(zone_id, what="zone_id")
    if not 1 <= n_points <= MAX_POINTS_PER_ZONE:
        raise TelemetryFormatError(
            f"n_points: expected 1..{MAX_POINTS_PER_ZONE}, found {n_points}"
        )
    f, z = facility_id.encode(), zone_id.encode()
    prefix = (
        b"\x1a" + _varint(len(f)) + f + b"\x22" + _varint(len(z)) + z + b"\x2a" + _varint(4 * n_points)
    )
    values_offset = 14 + len(prefix)
    quality_hdr = b"\x32" + _varint(n_points)
    quality_offset = values_offset + 4 * n_points + len(quality_hdr)
    return Layout(
        facility_id=facility_id,
        zone_id=zone_id,
        n_points=n_points,
        prefix=prefix,
        values_offset=values_offset,
        quality_offset=quality_offset,
        length=quality_offset + n_points,
    )


def _quality_hdr(layout: Layout) -> bytes:
    return b"\x32" + _varint(layout.n_points)


def _prepare_quality(values: NDArray[np.float32], quality: NDArray[Any] | None) -> NDArray[np.uint8]:
    nan = np.isnan(values)
    if quality is None:
        q = np.zeros(values.shape, dtype=np.uint8)
    else:
        q = np.asarray(quality)
        if q.shape != values.shape:
            raise TelemetryFormatError(
                f"quality: expected shape {values.shape} (same as values), found {q.shape}"
            )
        if q.dtype != np.uint8:
            if q.size and (q.min() < 0 or q.max() > 255):
                raise TelemetryFormatError("quality: expected flags in 0..255")
            q = q.astype(np.uint8)
        if np.any(q & QUALITY_RESERVED_MASK):
            raise TelemetryFormatError(
                f"quality: expected reserved bits 0x{QUALITY_RESERVED_MASK:02X} clear, found them set"
            )
        bad = (q & QUALITY_MISSING).astype(bool) & ~nan
        if np.any(bad):
            i = int(np.flatnonzero(bad.ravel())[0])
            raise TelemetryFormatError(
                f"quality: MISSING flag set on a non-NaN value at flat index {i}; expected "
                "MISSING exactly where the value is NaN"
            )
        q = q.copy()
    q[nan] |= QUALITY_MISSING
    return q


def encode_block(
    layout: Layout,
    *,
    t_ns: NDArray[np.integer] | Sequence[int],
    sequence: NDArray[np.integer] | Sequence[int],
    values: NDArray[np.floating],
    quality: NDArray[np.integer] | None = None,
) -> NDArray[np.uint8]:
    """Encode many samples of one zone at once, vectorised.

    Parameters
    ----------
    layout : Layout
        From :func:`make_layout`.
    t_ns : array of int, shape (n,)
        Sample times [ns] since the Unix epoch, >= 0.
    sequence : array of int, shape (n,)
        Sequence numbers, 0 <= s < 2**32.
    values : array of float, shape (n, n_points)
        Values in catalogue units; cast to float32. NaN = missing.
    quality : array of uint8, shape (n, n_points), optional
        Quality flags; MISSING is set automatically where the value is NaN.

    Returns
    -------
    numpy.ndarray of uint8, shape (n, layout.length)
        Row ``i`` is the encoded message of sample ``i``.
    """
    v = np.asarray(values, dtype=np.float32)
    if v.ndim != 2 or v.shape[1] != layout.n_points:
        raise TelemetryFormatError(
            f"values: expected shape (n, {layout.n_points}), found {v.shape}"
        )
    n = v.shape[0]
    t = np.asarray(t_ns)
    s = np.asarray(sequence)
    for name, a in (("t_ns", t), ("sequence", s)):
        if a.shape != (n,):
            raise TelemetryFormatError(f"{name}: expected shape ({n},), found {a.shape}")
        if a.size and not np.issubdtype(a.dtype, np.integer):
            raise TelemetryFormatError(f"{name}: expected integers, found dtype {a.dtype}")
    if n and (t.min() < 0):
        raise TelemetryFormatError(f"t_ns: expected >= 0, found {int(t.min())}")
    if n and (s.min() < 0 or s.max() > 0xFFFFFFFF):
        raise TelemetryFormatError(
            f"sequence: expected 0..{0xFFFFFFFF}, found {int(s.min())}..{int(s.max())}"
        )
    q = _prepare_quality(v, quality)
    out = np.empty((n, layout.length), dtype=np.uint8)
    out[:, 0] = 0x09
    out[:, 1:9] = t.astype("<u8").view(np.uint8).reshape(n, 8)
    out[:, 9] = 0x15
    out[:, 10:14] = s.astype("<u4").view(np.uint8).reshape(n, 4)
    out[:, 14 : layout.values_offset] = np.frombuffer(layout.prefix, dtype=np.uint8)
    vend = layout.values_offset + 4 * layout.n_points
    out[:, layout.values_offset : vend] = v.astype("<f4").view(np.uint8).reshape(n, -1)
    out[:, vend : layout.quality_offset] = np.frombuffer(_quality_hdr(layout), dtype=np.uint8)
    out[:, layout.quality_offset :] = q
    return out


def encode_zone_sample(
    *,
    facility_id: str,
    zone_id: str,
    t_ns: int,
    sequence: int,
    values: NDArray[np.floating] | Sequence[float],
    quality: NDArray[np.integer] | Sequence[int] | None = None,
) -> bytes:
    """Encode one zone sample as a ``canopy.ZoneTelemetry`` protobuf message.

    See :func:`encode_block` for the meaning and units of the arguments.
    """
    v = np.asarray(values, dtype=np.float32).reshape(1, -1)
    layout = make_layout(facility_id=facility_id, zone_id=zone_id, n_points=v.shape[1])
    q = None if quality is None else np.asarray(quality).reshape(1, -1)
    return encode_block(
        layout, t_ns=np.array([int(t_ns)], dtype=np.int64), sequence=np.array([int(sequence)]),
        values=v, quality=q,
    ).tobytes()


# --------------------------------------------------------------------------------------------
# Decoding
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ZoneSample:
    """One decoded zone sample (see the .proto for field meanings)."""

    t_ns: int
    sequence: int
    facility_id: str
    zone_id: str
    values: NDArray[np.float32]
    quality: NDArray[np.uint8]


@dataclass(frozen=True, slots=True)
class ZoneBatch:
    """Many decoded samples of one zone, as arrays.

    Attributes
    ----------
    t_ns : int64 array, shape (n,)
        Sample times [ns] since the Unix epoch.
    sequence : int64 array, shape (n,)
    values : float32 array, shape (n, n_points)
    quality : uint8 array, shape (n, n_points)
    """

    facility_id: str
    zone_id: str
    t_ns: NDArray[np.int64]
    sequence: NDArray[np.int64]
    values: NDArray[np.float32]
    quality: NDArray[np.uint8]


def _read_varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = 0
    shift = 0
    while True:
        if pos >= len(buf):
            raise TelemetryFormatError(f"message: truncated varint at byte {pos}")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise TelemetryFormatError(f"message: varint longer than 10 bytes at byte {pos}")


def decode_zone_sample(data: bytes | bytearray | memoryview) -> ZoneSample:
    """Decode one ``canopy.ZoneTelemetry`` message (any valid protobuf encoding of it).

    Unknown fields are skipped, as protobuf requires; omitted fields take their proto3
    defaults (0, empty). ``values`` may be packed or not.

    Raises
    ------
    TelemetryFormatError
        On malformed wire data, a wrong wire type for a known field, invalid UTF-8 ids or a
        quality array whose length differs from the values array.
    """
    buf = bytes(data)
    pos = 0
    t_ns = 0
    seq = 0
    fac = b""
    zone = b""
    value_parts: list[NDArray[np.float32]] = []
    quality = b""
    expect = {1: 1, 2: 5, 3: 2, 4: 2, 6: 2}
    while pos < len(buf):
        tag_pos = pos
        tag, pos = _read_varint(buf, pos)
        fno, wt = tag >> 3, tag & 7
        if fno == 5 and wt == 5:
            if pos + 4 > len(buf):
                raise TelemetryFormatError(f"message: truncated float at byte {pos}")
            value_parts.append(np.frombuffer(buf, dtype="<f4", count=1, offset=pos))
            pos += 4
            continue
        if fno in expect and wt != expect[fno] or fno == 5 and wt != 2:
            raise TelemetryFormatError(
                f"message: field {fno} at byte {tag_pos}: expected wire type "
                f"{expect.get(fno, 2)}, found {wt}"
            )
        if wt == 0:
            _, pos = _read_varint(buf, pos)
        elif wt == 1:
            if pos + 8 > len(buf):
                raise TelemetryFormatError(f"message: truncated fixed64 at byte {pos}")
            if fno == 1:
                t_ns = struct.unpack_from("<Q", buf, pos)[0]
            pos += 8
        elif wt == 5:
            if pos + 4 > len(buf):
                raise TelemetryFormatError(f"message: truncated fixed32 at byte {pos}")
            if fno == 2:
                seq = struct.unpack_from("<I", buf, pos)[0]
            pos += 4
        elif wt == 2:
            ln, pos = _read_varint(buf, pos)
            if pos + ln > len(buf):
                raise TelemetryFormatError(
                    f"message: field {fno} at byte {tag_pos}: expected {ln} bytes, found "
                    f"{len(buf) - pos}"
                )
            chunk = buf[pos : pos + ln]
            pos += ln
            if fno == 3:
                fac = chunk
            elif fno == 4:
                zone = chunk
            elif fno == 5:
                if ln % 4:
                    raise TelemetryFormatError(
                        f"message: packed values at byte {tag_pos}: expected a multiple of 4 "
                        f"bytes, found {ln}"
                    )
                value_parts.append(np.frombuffer(chunk, dtype="<f4"))
            elif fno == 6:
                quality = chunk
        else:
            raise TelemetryFormatError(
                f"message: unsupported wire type {wt} at byte {tag_pos} (groups are not allowed)"
            )
    values = (
        np.concatenate(value_parts).astype(np.float32) if value_parts else np.zeros(0, np.float32)
    )
    q = np.frombuffer(quality, dtype=np.uint8).copy()
    if q.size == 0 and values.size:
        q = np.where(np.isnan(values), QUALITY_MISSING, 0).astype(np.uint8)
    if q.size != values.size:
        raise TelemetryFormatError(
            f"message: expected {values.size} quality bytes (one per value), found {q.size}"
        )
    try:
        fac_s, zone_s = fac.decode("utf-8"), zone.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise TelemetryFormatError(f"message: facility/zone id is not UTF-8 ({exc})") from exc
    return ZoneSample(
        t_ns=t_ns, sequence=seq, facility_id=fac_s, zone_id=zone_s, values=values, quality=q
    )


def _batch_from_samples(samples: list[ZoneSample]) -> ZoneBatch:
    first = samples[0]
    for i, s in enumerate(samples):
        if (s.facility_id, s.zone_id, s.values.size) != (first.facility_id, first.zone_id, first.values.size):
            raise TelemetryFormatError(
                f"decode_many: message {i}: expected {first.facility_id}/{first.zone_id} with "
                f"{first.values.size} points, found {s.facility_id}/{s.zone_id} with {s.values.size}"
            )
    return ZoneBatch(
        facility_id=first.facility_id,
        zone_id=first.zone_id,
        t_ns=np.array([s.t_ns for s in samples], dtype=np.int64),
        sequence=np.array([s.sequence for s in samples], dtype=np.int64),
        values=np.stack([s.values for s in samples]).astype(np.float32, copy=False),
        quality=np.stack([s.quality for s in samples]),
    )


def _layout_of(first: bytes) -> Layout | None:
    """Infer the canonical layout from one message, or None if it is not canonical."""
    try:
        if len(first) < 16 or first[0] != 0x09 or first[9] != 0x15 or first[14] != 0x1A:
            return None
        flen, pos = _read_varint(first, 15)
        fac = first[pos : pos + flen]
        pos += flen
        if pos >= len(first) or first[pos] != 0x22:
            return None
        zlen, pos = _read_varint(first, pos + 1)
        zone = first[pos : pos + zlen]
        pos += zlen
        if pos >= len(first) or first[pos] != 0x2A:
            return None
        vlen, _ = _read_varint(first, pos + 1)
        if vlen % 4 or vlen == 0:
            return None
        layout = make_layout(
            facility_id=fac.decode("utf-8"), zone_id=zone.decode("utf-8"), n_points=vlen // 4
        )
    except (TelemetryFormatError, UnicodeDecodeError):
        return None
    return layout if layout.length == len(first) else None


def decode_rows(rows: NDArray[np.uint8], layout: Layout) -> ZoneBatch | None:
    """Decode an ``(n, layout.length)`` uint8 array of canonical messages, vectorised.

    Returns None when any row's constant bytes (tags, ids, lengths) differ from ``layout``,
    so the caller can fall back to :func:`decode_zone_sample`.
    """
    n = rows.shape[0]
    if rows.ndim != 2 or rows.shape[1] != layout.length or n == 0:
        return None
    vend = layout.values_offset + 4 * layout.n_points
    prefix = np.frombuffer(layout.prefix, dtype=np.uint8)
    qhdr = np.frombuffer(_quality_hdr(layout), dtype=np.uint8)
    if not (
        np.all(rows[:, 0] == 0x09)
        and np.all(rows[:, 9] == 0x15)
        and np.array_equal(rows[:, 14 : layout.values_offset], np.broadcast_to(prefix, (n, prefix.size)))
        and np.array_equal(rows[:, vend : layout.quality_offset], np.broadcast_to(qhdr, (n, qhdr.size)))
    ):
        return None
    return _rows_batch(rows, layout)


def _rows_batch(rows: NDArray[np.uint8], layout: Layout) -> ZoneBatch:
    """The arrays of ``(n, layout.length)`` canonical messages whose constant bytes are checked."""
    n = rows.shape[0]
    vend = layout.values_offset + 4 * layout.n_points
    return ZoneBatch(
        facility_id=layout.facility_id, zone_id=layout.zone_id,
        t_ns=np.ascontiguousarray(rows[:, 1:9]).view("<u8").reshape(n).astype(np.int64),
        sequence=np.ascontiguousarray(rows[:, 10:14]).view("<u4").reshape(n).astype(np.int64),
        values=np.ascontiguousarray(rows[:, layout.values_offset : vend]).view("<f4").reshape(n, layout.n_points),
        quality=np.array(rows[:, layout.quality_offset :]),
    )


def decode_known(messages: Sequence[bytes], layout: Layout) -> ZoneBatch | None:
    """:func:`decode_batch` for a caller that knows the zone's layout (the live ingest, many
    small batches): no layout inference, and the constant bytes of each message (tags, ids,
    lengths) compared as bytes, which is cheaper than numpy's row checks for a few messages.

    Returns None when any message deviates from ``layout`` (call :func:`decode_batch`, which
    names the deviation) or there are none.
    """
    n = len(messages)
    if n == 0:
        return None
    vo, qo, length = layout.values_offset, layout.quality_offset, layout.length
    vend = vo + 4 * layout.n_points
    prefix, qhdr = layout.prefix, _quality_hdr(layout)
    for m in messages:
        if len(m) != length or m[0] != 0x09 or m[9] != 0x15 or m[14:vo] != prefix or m[vend:qo] != qhdr:
            return None
    return _rows_batch(np.frombuffer(b"".join(messages), dtype=np.uint8).reshape(n, length), layout)


def decode_batch(messages: Sequence[bytes]) -> ZoneBatch:
    """Decode many messages of one zone into arrays, vectorised.

    When every message has the canonical Canopy layout (always true for files this package
    writes) the work is: one ``bytes.join``, one reshape and a few column slices, verified by
    comparing each row's constant bytes with the first row's. No per-value and no per-message
    Python code runs. Otherwise each message is decoded by :func:`decode_zone_sample`.

    Raises
    ------
    TelemetryFormatError
        On malformed messages or messages of different zones / point counts.
    """
    n = len(messages)
    if n == 0:
        raise TelemetryFormatError("decode_many: expected at least 1 message, found 0")
    first = bytes(messages[0])
    layout = _layout_of(first)
    if layout is not None:
        blob = b"".join(messages)
        if len(blob) == n * layout.length:
            rows = np.frombuffer(blob, dtype=np.uint8).reshape(n, layout.length)
            batch = decode_rows(rows, layout)
            if batch is not None:
                return batch
    return _batch_from_samples([decode_zone_sample(m) for m in messages])


def decode_many(messages: Sequence[bytes]) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
    """Decode many messages of one zone: ``(t_ns, values)``, shapes (n,) and (n, n_points).

    See :func:`decode_batch` (which also returns sequence numbers and quality flags).
    """
    b = decode_batch(messages)
    return b.t_ns, b.values
