"""Low-level MCAP record parsing (MCAP specification, https://mcap.dev/spec).

Written for this project so that the reader and the validator can name every record by opcode
and byte offset. A file is ``MAGIC`` · records · ``MAGIC``; a record is ``opcode: uint8`` ·
``length: uint64`` · ``body[length]``, little-endian throughout. Strings are ``uint32`` length ·
UTF-8; byte arrays ``uint32`` (Schema) or ``uint64`` (Chunk records, Attachment data) length ·
bytes; maps and arrays ``uint32`` byte length · entries. Bodies may carry trailing padding
after the known fields, which a reader must ignore.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from typing import Any, Iterator

from twin.telemetry.errors import TelemetryFormatError

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

OPCODE_NAMES = {
    OP_HEADER: "Header", OP_FOOTER: "Footer", OP_SCHEMA: "Schema", OP_CHANNEL: "Channel",
    OP_MESSAGE: "Message", OP_CHUNK: "Chunk", OP_MESSAGE_INDEX: "MessageIndex",
    OP_CHUNK_INDEX: "ChunkIndex", OP_ATTACHMENT: "Attachment",
    OP_ATTACHMENT_INDEX: "AttachmentIndex", OP_STATISTICS: "Statistics",
    OP_METADATA: "Metadata", OP_METADATA_INDEX: "MetadataIndex",
    OP_SUMMARY_OFFSET: "SummaryOffset", OP_DATA_END: "DataEnd",
}

FOOTER_LENGTH = 1 + 8 + 20  # opcode, length, summary_start u64, summary_offset_start u64, crc u32
RECORD_HEADER = 9


def op_name(op: int) -> str:
    """Name of an opcode, or ``"Unknown(0x..)"``."""
    return OPCODE_NAMES.get(op, f"Unknown(0x{op:02X})")


class _Cursor:
    """Bounded little-endian field reader over one record body."""

    __slots__ = ("buf", "pos", "end", "what")

    def __init__(self, buf: bytes | memoryview, start: int, end: int, what: str) -> None:
        self.buf, self.pos, self.end, self.what = buf, start, end, what

    def _take(self, n: int, field: str) -> int:
        p = self.pos
        if p + n > self.end:
            raise TelemetryFormatError(
                f"{self.what}: field {field!r} needs {n} bytes at offset {p}, only "
                f"{self.end - p} left in the record"
            )
        self.pos = p + n
        return p

    def u8(self, f: str) -> int:
        return self.buf[self._take(1, f)]

    def u16(self, f: str) -> int:
        return struct.unpack_from("<H", self.buf, self._take(2, f))[0]

    def u32(self, f: str) -> int:
        return struct.unpack_from("<I", self.buf, self._take(4, f))[0]

    def u64(self, f: str) -> int:
        return struct.unpack_from("<Q", self.buf, self._take(8, f))[0]

    def raw(self, n: int, f: str) -> bytes:
        p = self._take(n, f)
        return bytes(self.buf[p : p + n])

    def string(self, f: str) -> str:
        n = self.u32(f)
        data = self.raw(n, f)
        try:
            return data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise TelemetryFormatError(f"{self.what}: field {f!r} is not UTF-8 ({exc})") from exc

    def bytes32(self, f: str) -> bytes:
        return self.raw(self.u32(f), f)

    def str_map(self, f: str) -> dict[str, str]:
        n = self.u32(f)
        sub = _Cursor(self.buf, self._take(n, f), self.pos, f"{self.what} {f}")
        out: dict[str, str] = {}
        while sub.pos < sub.end:
            k = sub.string(f"{f} key")
            out[k] = sub.string(f"{f} value")
        return out

    def u16_u64_map(self, f: str) -> dict[int, int]:
        n = self.u32(f)
        if n % 10:
            raise TelemetryFormatError(
                f"{self.what}: field {f!r}: expected a multiple of 10 bytes, found {n}"
            )
        p = self._take(n, f)
        return {
            struct.unpack_from("<H", self.buf, p + i)[0]: struct.unpack_from("<Q", self.buf, p + i + 2)[0]
            for i in range(0, n, 10)
        }


@dataclass(frozen=True, slots=True)
class Record:
    """A parsed record: its opcode, file offset of its opcode byte, body length and fields."""

    op: int
    offset: int
    length: int
    fields: dict[str, Any]

    @property
    def name(self) -> str:
        return op_name(self.op)

    @property
    def end(self) -> int:
        return self.offset + RECORD_HEADER + self.length


def parse_body(op: int, buf: bytes | memoryview, start: int, end: int, *, where: str) -> dict[str, Any]:
    """Parse the known fields of a record body ``buf[start:end]`` (padding is ignored)."""
    c = _Cursor(buf, start, end, f"{op_name(op)} record at {where}")
    f: dict[str, Any] = {}
    if op == OP_HEADER:
        f["profile"] = c.string("profile")
        f["library"] = c.string("library")
    elif op == OP_FOOTER:
        f["summary_start"] = c.u64("summary_start")
        f["summary_offset_start"] = c.u64("summary_offset_start")
        f["summary_crc"] = c.u32("summary_crc")
    elif op == OP_SCHEMA:
        f["id"] = c.u16("id")
        f["name"] = c.string("name")
        f["encoding"] = c.string("encoding")
        f["data"] = c.bytes32("data")
    elif op == OP_CHANNEL:
        f["id"] = c.u16("id")
        f["schema_id"] = c.u16("schema_id")
        f["topic"] = c.string("topic")
        f["message_encoding"] = c.string("message_encoding")
        f["metadata"] = c.str_map("metadata")
    elif op == OP_MESSAGE:
        f["channel_id"] = c.u16("channel_id")
        f["sequence"] = c.u32("sequence")
        f["log_time"] = c.u64("log_time")
        f["publish_time"] = c.u64("publish_time")
        f["data_offset"] = c.pos
        f["data_length"] = end - c.pos
    elif op == OP_CHUNK:
        f["message_start_time"] = c.u64("message_start_time")
        f["message_end_time"] = c.u64("message_end_time")
        f["uncompressed_size"] = c.u64("uncompressed_size")
        f["uncompressed_crc"] = c.u32("uncompressed_crc")
        f["compression"] = c.string("compression")
        n = c.u64("records length")
        f["records_offset"] = c._take(n, "records")
        f["records_length"] = n
    elif op == OP_MESSAGE_INDEX:
        f["channel_id"] = c.u16("channel_id")
        n = c.u32("records length")
        if n % 16:
            raise TelemetryFormatError(
                f"{c.what}: records: expected a multiple of 16 bytes, found {n}"
            )
        p = c._take(n, "records")
        f["records"] = [struct.unpack_from("<QQ", buf, p + i) for i in range(0, n, 16)]
        f["records_offset"] = p
        f["records_length"] = n
    elif op == OP_CHUNK_INDEX:
        for k in ("message_start_time", "message_end_time", "chunk_start_offset", "chunk_length"):
            f[k] = c.u64(k)
        f["message_index_offsets"] = c.u16_u64_map("message_index_offsets")
        f["message_index_length"] = c.u64("message_index_length")
        f["compression"] = c.string("compression")
        f["compressed_size"] = c.u64("compressed_size")
        f["uncompressed_size"] = c.u64("uncompressed_size")
    elif op == OP_ATTACHMENT:
        f["log_time"] = c.u64("log_time")
        f["create_time"] = c.u64("create_time")
        f["name"] = c.string("name")
        f["media_type"] = c.string("media_type")
        n = c.u64("data length")
        p = c._take(n, "data")
        f["data"] = bytes(buf[p : p + n])
        f["crc_covered_end"] = c.pos
        f["crc"] = c.u32("crc")
    elif op == OP_ATTACHMENT_INDEX:
        for k in ("offset", "length", "log_time", "create_time", "data_size"):
            f[k] = c.u64(k)
        f["name"] = c.string("name")
        f["media_type"] = c.string("media_type")
    elif op == OP_STATISTICS:
        f["message_count"] = c.u64("message_count")
        f["schema_count"] = c.u16("schema_count")
        for k in ("channel_count", "attachment_count", "metadata_count", "chunk_count"):
            f[k] = c.u32(k)
        f["message_start_time"] = c.u64("message_start_time")
        f["message_end_time"] = c.u64("message_end_time")
        f["channel_message_counts"] = c.u16_u64_map("channel_message_counts")
    elif op == OP_METADATA:
        f["name"] = c.string("name")
        f["metadata"] = c.str_map("metadata")
    elif op == OP_METADATA_INDEX:
        f["offset"] = c.u64("offset")
        f["length"] = c.u64("length")
        f["name"] = c.string("name")
    elif op == OP_SUMMARY_OFFSET:
        f["group_opcode"] = c.u8("group_opcode")
        f["group_start"] = c.u64("group_start")
        f["group_length"] = c.u64("group_length")
    elif op == OP_DATA_END:
        f["data_section_crc"] = c.u32("data_section_crc")
    return f


def read_record_at(buf: bytes | memoryview, offset: int, *, limit: int | None = None, base: int = 0, where: str = "") -> Record:
    """Parse the record whose opcode byte is at ``buf[offset]``.

    ``limit`` bounds the record's end (default ``len(buf)``); ``base`` is added to offsets in
    messages so that records inside a decompressed chunk can be named as
    ``"chunk@<offset>+<inner offset>"`` through ``where``.
    """
    lim = len(buf) if limit is None else limit
    label = where or f"offset {base + offset}"
    if offset + RECORD_HEADER > lim:
        raise TelemetryFormatError(
            f"record at {label}: expected a 9-byte record header, found {max(lim - offset, 0)} bytes "
            "(file truncated?)"
        )
    op = buf[offset]
    length = struct.unpack_from("<Q", buf, offset + 1)[0]
    end = offset + RECORD_HEADER + length
    if end > lim:
        raise TelemetryFormatError(
            f"{op_name(op)} record at {label}: length {length} runs past the end of its "
            f"container by {end - lim} bytes (file truncated or length corrupt)"
        )
    fields = parse_body(op, buf, offset + RECORD_HEADER, end, where=label)
    return Record(op=op, offset=base + offset, length=length, fields=fields)


def iter_records(buf: bytes | memoryview, start: int, end: int, *, base: int = 0, where_prefix: str = "") -> Iterator[Record]:
    """Parse consecutive records in ``buf[start:end]``."""
    pos = start
    while pos < end:
        where = f"{where_prefix}{base + pos}" if where_prefix else ""
        rec = read_record_at(buf, pos, limit=end, base=base, where=where)
        yield rec
        pos += RECORD_HEADER + rec.length


def decompress(compression: str, data: bytes | memoryview, uncompressed_size: int, *, where: str) -> bytes:
    """Decompress a chunk's records (``""``, ``"zstd"`` or ``"lz4"``).

    Raises
    ------
    TelemetryFormatError
        Unknown compression, a decoder error, or output of the wrong size.
    """
    if compression == "":
        out = bytes(data)
    elif compression == "zstd":
        import zstandard

        try:
            out = zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=uncompressed_size)
        except zstandard.ZstdError as exc:
            raise TelemetryFormatError(f"Chunk at {where}: zstd data is corrupt ({exc})") from exc
    elif compression == "lz4":
        import lz4.frame

        try:
            out = lz4.frame.decompress(bytes(data))
        except RuntimeError as exc:
            raise TelemetryFormatError(f"Chunk at {where}: lz4 data is corrupt ({exc})") from exc
    else:
        raise TelemetryFormatError(
            f"Chunk at {where}: expected compression '', 'zstd' or 'lz4', found {compression!r}"
        )
    if len(out) != uncompressed_size:
        raise TelemetryFormatError(
            f"Chunk at {where}: expected {uncompressed_size} uncompressed bytes, found {len(out)}"
        )
    return out


def chunk_records(buf: bytes | memoryview, rec: Record, *, validate_crc: bool = True) -> bytes:
    """Return the decompressed, CRC-checked records of a Chunk record parsed from ``buf``.

    ``buf`` offsets are relative to ``rec.offset`` minus the caller's base; the caller passes
    the same buffer it parsed ``rec`` from.
    """
    f = rec.fields
    p = f["records_offset"]
    data = buf[p : p + f["records_length"]]
    out = decompress(f["compression"], data, f["uncompressed_size"], where=f"offset {rec.offset}")
    if validate_crc and f["uncompressed_crc"] != 0:
        crc = zlib.crc32(out)
        if crc != f["uncompressed_crc"]:
            raise TelemetryFormatError(
                f"Chunk at offset {rec.offset}: CRC mismatch: expected 0x{f['uncompressed_crc']:08X} "
                f"(stored), found 0x{crc:08X} (computed over the uncompressed records)"
            )
    return out
