"""The MCAP layer: magic, opcodes, record framing, record bodies, chunk decompression and CRC.

Every MCAP reading and writing path of the project builds on this module: the telemetry reader
(:mod:`twin.telemetry.reader`), the validator (:mod:`twin.telemetry.validate`), the block writer
(:mod:`twin.telemetry._chunk`) and the ingest scan (:mod:`backend.ingest.scan`).

Format (MCAP specification, https://mcap.dev/spec): a file is ``MAGIC`` · records · ``MAGIC``;
a record is ``opcode: uint8`` · ``length: uint64`` · ``body[length]``, little-endian throughout.
Strings are ``uint32`` length · UTF-8; byte arrays ``uint32`` (Schema) or ``uint64`` (Chunk
records, Attachment data) length · bytes; maps and arrays ``uint32`` byte length · entries.
Bodies may carry trailing padding after the known fields, which a reader must ignore.

Record bodies come in two kinds:

* the small, rare records (Header, Footer, Schema, Channel, Attachment, AttachmentIndex,
  ChunkIndex, Statistics, Metadata, MetadataIndex, SummaryOffset, DataEnd) are parsed by the mcap
  library's record readers (``mcap.records.*.read``) on a stream bounded to the record, so a field
  that runs past its record is a :class:`~twin.telemetry.errors.RecordOverrun`, not a short read;
* Message, Chunk and MessageIndex records, of which a file holds millions, thousands and
  thousands, are parsed here with ``struct`` (the per-field stream reads of the library's readers
  were most of an ingest's parsing time), and :func:`iter_chunk` walks a decompressed chunk
  without building a record object per message.

Two views of a parsed record: :func:`read_body` returns the library's record object
(``mcap.records.Channel``, ...), :func:`read_record_at` / :func:`iter_records` a :class:`Record`
whose ``fields`` dict also carries byte offsets (where a message's data or a chunk's records
start), for readers that index into a mapped file.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from typing import Any, Iterator

from mcap import records as MR
from mcap.opcode import Opcode

from twin.telemetry.errors import ChunkError, RecordOverrun, TelemetryFormatError

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = int(Opcode.HEADER)
OP_FOOTER = int(Opcode.FOOTER)
OP_SCHEMA = int(Opcode.SCHEMA)
OP_CHANNEL = int(Opcode.CHANNEL)
OP_MESSAGE = int(Opcode.MESSAGE)
OP_CHUNK = int(Opcode.CHUNK)
OP_MESSAGE_INDEX = int(Opcode.MESSAGE_INDEX)
OP_CHUNK_INDEX = int(Opcode.CHUNK_INDEX)
OP_ATTACHMENT = int(Opcode.ATTACHMENT)
OP_ATTACHMENT_INDEX = int(Opcode.ATTACHMENT_INDEX)
OP_STATISTICS = int(Opcode.STATISTICS)
OP_METADATA = int(Opcode.METADATA)
OP_METADATA_INDEX = int(Opcode.METADATA_INDEX)
OP_SUMMARY_OFFSET = int(Opcode.SUMMARY_OFFSET)
OP_DATA_END = int(Opcode.DATA_END)

OPCODE_NAMES = {
    OP_HEADER: "Header", OP_FOOTER: "Footer", OP_SCHEMA: "Schema", OP_CHANNEL: "Channel",
    OP_MESSAGE: "Message", OP_CHUNK: "Chunk", OP_MESSAGE_INDEX: "MessageIndex",
    OP_CHUNK_INDEX: "ChunkIndex", OP_ATTACHMENT: "Attachment",
    OP_ATTACHMENT_INDEX: "AttachmentIndex", OP_STATISTICS: "Statistics",
    OP_METADATA: "Metadata", OP_METADATA_INDEX: "MetadataIndex",
    OP_SUMMARY_OFFSET: "SummaryOffset", OP_DATA_END: "DataEnd",
}

RECORD_HEADER = 9
"""Bytes of a record before its body: opcode, length."""
FOOTER_LENGTH = 1 + 8 + 20  # opcode, length, summary_start u64, summary_offset_start u64, crc u32
SUMMARY_CRC_FOOTER_BYTES = RECORD_HEADER + 16
"""Bytes of the Footer record that its summary CRC covers after the summary: opcode, length,
summary_start, summary_offset_start."""
MESSAGE_FIELDS = 2 + 4 + 8 + 8
"""Bytes of a Message body before its data: channel_id, sequence, log_time, publish_time."""
MESSAGE_HEADER = RECORD_HEADER + MESSAGE_FIELDS
"""Bytes of a Message record before its data: opcode, length, channel, sequence, two times."""
KNOWN_COMPRESSION = ("", "zstd", "lz4")
"""Chunk compressions this layer reads (``""`` = none)."""

RECORD_HEAD = struct.Struct("<BQ")
"""opcode, length."""
MESSAGE_HEAD = struct.Struct("<HIQQ")
"""channel_id, sequence, log_time, publish_time."""
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, uncompressed crc, compression length
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")


def op_name(op: int) -> str:
    """Name of an opcode, or ``"Unknown(0x..)"``."""
    return OPCODE_NAMES.get(op, f"Unknown(0x{op:02X})")


# ---------------------------------------------------------------------------- record bodies


class _Body:
    """One record body ``buf[start:end]`` as the stream the mcap library's record readers take
    (``read``, ``read1`` ... ``read8``, ``read_prefixed_string``, ``count``), reading straight from
    the buffer; a read past ``end`` raises :class:`RecordOverrun`."""

    __slots__ = ("buf", "start", "pos", "end", "what")

    def __init__(self, buf: bytes | memoryview, start: int, end: int, what: str) -> None:
        self.buf, self.start, self.pos, self.end, self.what = buf, start, start, end, what

    @property
    def count(self) -> int:
        return self.pos - self.start

    def _take(self, n: int) -> int:
        p = self.pos
        if p + n > self.end:
            raise RecordOverrun(
                f"{self.what}: a field needs {n} bytes at offset {p}, only {self.end - p} left in the record"
            )
        self.pos = p + n
        return p

    def read(self, n: int) -> bytes:
        p = self._take(n)
        return bytes(self.buf[p : p + n])

    def read1(self) -> int:
        return self.buf[self._take(1)]

    def read2(self) -> int:
        return struct.unpack_from("<H", self.buf, self._take(2))[0]

    def read4(self) -> int:
        return _U32.unpack_from(self.buf, self._take(4))[0]

    def read8(self) -> int:
        return _U64.unpack_from(self.buf, self._take(8))[0]

    def read_prefixed_string(self) -> str:
        data = self.read(self.read4())
        try:
            return data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise TelemetryFormatError(f"{self.what}: a string field is not UTF-8 ({exc})") from exc


_LIBRARY_READERS: dict[int, Any] = {
    OP_HEADER: MR.Header, OP_FOOTER: MR.Footer, OP_SCHEMA: MR.Schema, OP_CHANNEL: MR.Channel,
    OP_ATTACHMENT: MR.Attachment, OP_ATTACHMENT_INDEX: MR.AttachmentIndex,
    OP_CHUNK_INDEX: MR.ChunkIndex, OP_DATA_END: MR.DataEnd, OP_METADATA: MR.Metadata,
    OP_METADATA_INDEX: MR.MetadataIndex, OP_STATISTICS: MR.Statistics,
    OP_SUMMARY_OFFSET: MR.SummaryOffset,
}
_U16_U64_MAPS = {  # body offset of a uint16 -> uint64 map's byte length, the map's name
    OP_CHUNK_INDEX: (32, "message_index_offsets"), OP_STATISTICS: (42, "channel_message_counts"),
}


def _overrun(what: str, field: str, n: int, p: int, end: int) -> RecordOverrun:
    return RecordOverrun(f"{what}: field {field!r} needs {n} bytes at offset {p}, only {end - p} left in the record")


def chunk_head(buf: bytes | memoryview, start: int, end: int, *, what: str = "Chunk record") -> tuple[int, int, int, int, str, int, int]:
    """The fields of a Chunk body ``buf[start:end]``: ``(message_start_time, message_end_time,
    uncompressed_size, uncompressed_crc, compression, records_offset, records_length)``, the
    records being ``buf[records_offset : records_offset + records_length]`` (not copied)."""
    if start + _CHUNK_HEAD.size > end:
        raise _overrun(what, "chunk header", _CHUNK_HEAD.size, start, end)
    t0, t1, usize, ucrc, clen = _CHUNK_HEAD.unpack_from(buf, start)
    p = start + _CHUNK_HEAD.size
    if p + clen + 8 > end:
        raise _overrun(what, "compression", clen + 8, p, end)
    try:
        compression = str(buf[p : p + clen], "utf-8")
    except UnicodeDecodeError as exc:
        raise TelemetryFormatError(f"{what}: field 'compression' is not UTF-8 ({exc})") from exc
    p += clen
    (n,) = _U64.unpack_from(buf, p)
    p += 8
    if p + n > end:
        raise _overrun(what, "records", n, p, end)
    return t0, t1, usize, ucrc, compression, p, n


def message_index_head(buf: bytes | memoryview, start: int, end: int, *, what: str = "MessageIndex record") -> tuple[int, int, int]:
    """``(channel_id, records_offset, records_length)`` of a MessageIndex body ``buf[start:end]``,
    the length checked to be a multiple of 16 within the record; the entries are not decoded."""
    if start + 6 > end:
        raise _overrun(what, "channel_id" if start + 2 > end else "records length", 6, start, end)
    ch, n = struct.unpack_from("<HI", buf, start)
    p = start + 6
    if p + n > end:
        raise _overrun(what, "records", n, p, end)
    if n % 16:
        raise TelemetryFormatError(f"{what}: records: expected a multiple of 16 bytes, found {n}")
    return ch, p, n


def read_body(op: int, buf: bytes | memoryview, start: int, end: int, *, what: str = "", index_entries: bool = True) -> Any:
    """The record of opcode ``op`` whose body is ``buf[start:end]``, as an ``mcap.records``
    object; ``None`` for an unknown opcode (skipped, as the format asks).

    ``index_entries=False`` leaves a MessageIndex's entries undecoded (``records`` empty; the
    framing is still checked): a sequential pass does not need them.
    """
    if op == OP_MESSAGE:
        if start + MESSAGE_FIELDS > end:
            raise _overrun(what or "Message record", "message header", MESSAGE_FIELDS, start, end)
        ch, seq, log_t, pub_t = MESSAGE_HEAD.unpack_from(buf, start)
        return MR.Message(channel_id=ch, sequence=seq, log_time=log_t, publish_time=pub_t,
                          data=bytes(buf[start + MESSAGE_FIELDS : end]))
    if op == OP_CHUNK:
        t0, t1, usize, ucrc, comp, p, n = chunk_head(buf, start, end, what=what or "Chunk record")
        return MR.Chunk(message_start_time=t0, message_end_time=t1, uncompressed_size=usize,
                        uncompressed_crc=ucrc, compression=comp, data=bytes(buf[p : p + n]))
    if op == OP_MESSAGE_INDEX:
        ch, p, n = message_index_head(buf, start, end, what=what or "MessageIndex record")
        entries = [struct.unpack_from("<QQ", buf, p + i) for i in range(0, n, 16)] if index_entries else []
        return MR.MessageIndex(channel_id=ch, records=entries)
    cls = _LIBRARY_READERS.get(op)
    if cls is None:
        return None
    what = what or f"{op_name(op)} record"
    m = _U16_U64_MAPS.get(op)
    if m is not None and start + m[0] + 4 <= end:
        n = _U32.unpack_from(buf, start + m[0])[0]
        if n % 10:  # the library's reader would read on past the map
            raise TelemetryFormatError(f"{what}: field {m[1]!r}: expected a multiple of 10 bytes, found {n}")
    return cls.read(_Body(buf, start, end, what))


def attachment_crc(buf: bytes | memoryview, start: int, end: int, *, what: str = "Attachment record") -> tuple[int, int]:
    """``(stored, computed)`` CRC-32 of the Attachment body ``buf[start:end]`` (the CRC covers
    the body up to the CRC field; a stored 0 means none was written)."""
    crc_at = _attachment_crc_at(buf, start, end, what)
    return _U32.unpack_from(buf, crc_at)[0], zlib.crc32(buf[start:crc_at])


def _attachment_crc_at(buf: bytes | memoryview, start: int, end: int, what: str) -> int:
    """Offset of the CRC field of the Attachment body ``buf[start:end]``."""
    p = start + 16
    for field in ("name", "media_type"):
        if p + 4 > end:
            raise _overrun(what, field, 4, p, end)
        p += 4 + _U32.unpack_from(buf, p)[0]
    if p + 8 > end:
        raise _overrun(what, "data length", 8, p, end)
    p += 8 + _U64.unpack_from(buf, p)[0]
    if p + 4 > end:
        raise _overrun(what, "crc", 4, p, end)
    return p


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
    """The known fields of a record body ``buf[start:end]`` as a dict (padding is ignored).

    The field names are the specification's (those of the ``mcap.records`` classes); a Message
    has ``data_offset`` / ``data_length`` instead of its data, a Chunk ``records_offset`` /
    ``records_length`` instead of its records, a MessageIndex its entries as ``records`` plus
    ``records_offset`` / ``records_length``, an Attachment also its ``crc`` and the end of what the
    CRC covers (``crc_covered_end``). An unknown opcode has no fields.
    """
    what = f"{op_name(op)} record at {where}"
    if op == OP_MESSAGE:
        if start + MESSAGE_FIELDS > end:
            raise _overrun(what, "message header", MESSAGE_FIELDS, start, end)
        ch, seq, log_t, pub_t = MESSAGE_HEAD.unpack_from(buf, start)
        return {"channel_id": ch, "sequence": seq, "log_time": log_t, "publish_time": pub_t,
                "data_offset": start + MESSAGE_FIELDS, "data_length": end - start - MESSAGE_FIELDS}
    if op == OP_CHUNK:
        t0, t1, usize, ucrc, comp, p, n = chunk_head(buf, start, end, what=what)
        return {"message_start_time": t0, "message_end_time": t1, "uncompressed_size": usize,
                "uncompressed_crc": ucrc, "compression": comp, "records_offset": p, "records_length": n}
    if op == OP_MESSAGE_INDEX:
        ch, p, n = message_index_head(buf, start, end, what=what)
        return {"channel_id": ch, "records": [struct.unpack_from("<QQ", buf, p + i) for i in range(0, n, 16)],
                "records_offset": p, "records_length": n}
    rec = read_body(op, buf, start, end, what=what)
    if rec is None:
        return {}
    f = dict(vars(rec))
    if op == OP_ATTACHMENT:
        f["crc_covered_end"] = crc_at = _attachment_crc_at(buf, start, end, what)
        f["crc"] = _U32.unpack_from(buf, crc_at)[0]
    return f


# ---------------------------------------------------------------------------- framing


def read_record_at(buf: bytes | memoryview, offset: int, *, limit: int | None = None, base: int = 0, where: str = "") -> Record:
    """Parse the record whose opcode byte is at ``buf[offset]``.

    ``limit`` bounds the record's end (default ``len(buf)``); ``base`` is added to offsets in
    messages so that records inside a decompressed chunk can be named as
    ``"chunk@<offset>+<inner offset>"`` through ``where``.
    """
    lim = len(buf) if limit is None else limit
    label = where or f"offset {base + offset}"
    if offset + RECORD_HEADER > lim:
        raise RecordOverrun(
            f"record at {label}: expected a 9-byte record header, found {max(lim - offset, 0)} bytes "
            "(file truncated?)"
        )
    op, length = RECORD_HEAD.unpack_from(buf, offset)
    end = offset + RECORD_HEADER + length
    if end > lim:
        raise RecordOverrun(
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


def iter_chunk(data: bytes, *, as_tuples: bool = False, where: str = "chunk") -> Iterator[Any]:
    """The Schema, Channel and Message records in decompressed chunk records ``data``, in order,
    as ``mcap.records`` objects (other records are skipped); with ``as_tuples`` messages come as
    ``(channel_id, sequence, log_time, publish_time, data)``.

    This is the hot loop of a sequential pass: one ``struct`` unpack per message, no record
    object unless asked for. A record running past the chunk raises :class:`RecordOverrun`
    naming its offset inside the chunk (``"<where>+<offset>"``).
    """
    n = len(data)
    pos = 0
    hdr = RECORD_HEAD.unpack_from
    msg = MESSAGE_HEAD.unpack_from
    Message = MR.Message
    while pos < n:
        if pos + 9 > n:
            raise RecordOverrun(f"record at {where}+{pos}: expected a 9-byte record header, found {n - pos} bytes")
        op, length = hdr(data, pos)
        b = pos + 9
        e = b + length
        if e > n:
            raise RecordOverrun(
                f"{op_name(op)} record at {where}+{pos}: length {length} runs past the end of the chunk by {e - n} bytes"
            )
        if op == 0x05:
            if length < 22:
                raise _overrun(f"Message record at {where}+{pos}", "message header", MESSAGE_FIELDS, b, e)
            ch, seq, log_t, pub_t = msg(data, b)
            if as_tuples:
                yield ch, seq, log_t, pub_t, data[b + 22:e]
            else:
                yield Message(channel_id=ch, sequence=seq, log_time=log_t, publish_time=pub_t, data=data[b + 22:e])
        elif op == 0x03 or op == 0x04:
            yield read_body(op, data, b, e, what=f"{op_name(op)} record at {where}+{pos}")
        pos = e


# ---------------------------------------------------------------------------- chunks


def chunk_data(compression: str, data: bytes | memoryview, uncompressed_size: int, uncompressed_crc: int, *,
               where: str, validate_crc: bool = True) -> bytes:
    """Decompress a chunk's records (``""``, ``"zstd"`` or ``"lz4"``) and check their size and,
    when ``validate_crc`` and the stored CRC is not 0, their CRC-32.

    Raises
    ------
    ChunkError
        ``check`` says which step failed: ``"chunk_decompress"`` (unknown compression or a
        decoder error, the decoder's exception as ``__cause__``), ``"chunk_size"`` (output of
        the wrong size) or ``"chunk_crc"``.
    """
    if compression == "":
        out = bytes(data)
    elif compression == "zstd":
        import zstandard

        try:
            out = zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=uncompressed_size)
        except zstandard.ZstdError as exc:
            raise ChunkError(f"Chunk at {where}: zstd data is corrupt ({exc})", check="chunk_decompress") from exc
    elif compression == "lz4":
        import lz4.frame

        try:
            out = lz4.frame.decompress(bytes(data))
        except RuntimeError as exc:
            raise ChunkError(f"Chunk at {where}: lz4 data is corrupt ({exc})", check="chunk_decompress") from exc
    else:
        raise ChunkError(
            f"Chunk at {where}: expected compression '', 'zstd' or 'lz4', found {compression!r}",
            check="chunk_decompress",
        )
    if len(out) != uncompressed_size:
        raise ChunkError(
            f"Chunk at {where}: expected {uncompressed_size} uncompressed bytes, found {len(out)}",
            check="chunk_size", expected=uncompressed_size, found=len(out),
        )
    if validate_crc and uncompressed_crc != 0:
        crc = zlib.crc32(out)
        if crc != uncompressed_crc:
            raise ChunkError(
                f"Chunk at {where}: CRC mismatch: expected 0x{uncompressed_crc:08X} (stored), found "
                f"0x{crc:08X} (computed over the uncompressed records)",
                check="chunk_crc", expected=uncompressed_crc, found=crc,
            )
    return out


def chunk_records(buf: bytes | memoryview, rec: Record, *, validate_crc: bool = True) -> bytes:
    """Return the decompressed, CRC-checked records of a Chunk record parsed from ``buf``.

    ``buf`` offsets are relative to ``rec.offset`` minus the caller's base; the caller passes
    the same buffer it parsed ``rec`` from.
    """
    f = rec.fields
    p = f["records_offset"]
    return chunk_data(f["compression"], buf[p : p + f["records_length"]], f["uncompressed_size"],
                      f["uncompressed_crc"], where=f"offset {rec.offset}", validate_crc=validate_crc)
