"""One streaming, CRC-checked pass over any MCAP file, with byte offsets in every error.

:func:`scan_mcap` reads the file record by record (each record's 9-byte header, then its body
in one read, so every top-level record's byte offset is known) and keeps the running CRC of the
data section for the DataEnd check. Everything below the file reads is the MCAP layer
:mod:`twin.telemetry.mcap_io`, which the telemetry reader and validator share: record bodies
(:func:`~twin.telemetry.mcap_io.read_body`: the mcap library's record readers on a stream bounded
to the record, ``struct`` for Message, Chunk and MessageIndex records), chunk decompression with
its size and CRC checks (:func:`~twin.telemetry.mcap_io.chunk_data`), the walk over a decompressed
chunk (:func:`~twin.telemetry.mcap_io.iter_chunk`: one ``struct`` unpack per message, most of an
ingest's parsing time) and Attachment CRCs. MessageIndex records are not needed for a sequential
pass; their framing (``records_length`` a multiple of 16 within the record) is checked without
decoding every entry. This module maps every failure (``RecordOverrun``, ``ChunkError`` and other
``TelemetryFormatError``, ``McapError`` and subclasses, ``struct.error``, ...) to a
:class:`CorruptFile` or :class:`TruncatedFile` naming the record kind, its index and byte offset,
and the failed check.

Checks beyond the library's: leading and trailing magic, nothing after the trailing magic,
chunk compression known, uncompressed size of each chunk, Attachment CRCs, the summary CRC of
the Footer, Statistics counts and time range equal to what the data section holds, ChunkIndex
records pointing at Chunk records with matching lengths and time ranges, Message records
referring to known channels, channels referring to known schemas, repeated schema/channel
records identical to the first.

The caller sees records through a :class:`ScanHandler`; the pass keeps only per-channel counts
and time ranges, so memory does not grow with the file (at most one chunk is held at a time).
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Iterator
from typing import Any, BinaryIO, Protocol

from mcap import records as MR
from mcap.exceptions import EndOfFile, InvalidMagic, McapError, RecordLengthLimitExceeded
from mcap.stream_reader import CRCValidationError

from twin.telemetry import mcap_io as M
from twin.telemetry.errors import ChunkError, RecordOverrun

from .errors import CorruptFile, EmptyFile, IngestError, TruncatedFile

RECORD_LIMIT = 4 * 2**30
"""Largest record the scanner accepts [bytes] (the mcap library's default limit)."""


def opcode_name(op: int | None) -> str:
    """Record kind of an opcode, e.g. ``Chunk``; ``record (opcode 0x42)`` when unknown."""
    if op is None:
        return "record"
    return M.OPCODE_NAMES.get(op) or f"record (opcode 0x{op:02X})"


class _CountingFile:
    """Read-only wrapper that counts the bytes read and keeps their running CRC-32."""

    def __init__(self, f: BinaryIO) -> None:
        self._f = f
        self.pos = 0
        self.crc = 0

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        self.pos += len(data)
        self.crc = zlib.crc32(data, self.crc)
        return data

    def read_exact(self, n: int) -> bytes:
        data = self.read(n)
        if len(data) != n:
            raise EndOfFile()
        return data


@dataclass
class ChannelStats:
    """What the scan learned about one channel."""

    id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]
    schema_id: int
    schema_name: str | None
    schema_encoding: str | None
    count: int = 0
    start_ns: int | None = None
    end_ns: int | None = None


@dataclass
class ScanResult:
    """Index of a scanned file.

    Attributes
    ----------
    size : int
        File size [bytes].
    channels : dict of int to ChannelStats
    message_count : int
    start_ns, end_ns : int or None
        First and last log time over all messages [ns].
    chunk_count, attachment_count, metadata_count : int
    metadata : list of (name, dict)
        Metadata records of the data section.
    attachments : dict of str to bytes
        Attachments whose name the handler asked to keep (see :attr:`ScanHandler.keep_attachments`).
    """

    size: int
    channels: dict[int, ChannelStats] = field(default_factory=dict)
    schemas: dict[int, Any] = field(default_factory=dict)
    message_count: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    chunk_count: int = 0
    attachment_count: int = 0
    metadata_count: int = 0
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    attachments: dict[str, bytes] = field(default_factory=dict)


class ScanHandler(Protocol):
    """Callbacks of :func:`scan_mcap` (all optional in spirit: implement them as no-ops)."""

    keep_attachments: frozenset[str]

    def on_channel(self, ch: ChannelStats, *, offset: int) -> None:
        """A channel was defined (first occurrence only)."""

    def on_message(self, ch: ChannelStats, msg: MR.Message, *, index: int, offset: int) -> None:
        """A message (``index``: 0-based over the file, ``offset``: its record or its chunk)."""

    # Optional: ``on_messages(ch, log_times, datas, *, first_index, offset)``. A handler that has it
    # gets the messages of each channel in a chunk in one call (faster; order across channels
    # within a chunk is not kept); top-level Message records still go to ``on_message``.

    def on_end(self, result: ScanResult) -> None:
        """The pass finished and every check passed."""


@dataclass
class _Where:
    index: int = -1  # index of the current top-level record
    offset: int = len(M.MAGIC)  # byte offset of the current top-level record
    inner: str = ""


def scan_mcap(path: str | os.PathLike[str], handler: ScanHandler) -> ScanResult:
    """Verify and index ``path`` in one streaming pass, calling ``handler`` on the way.

    Raises
    ------
    EmptyFile
        Zero bytes.
    TruncatedFile
        The file ends inside a record or before Footer and trailing magic.
    CorruptFile
        Any other framing, CRC, compression or summary inconsistency.
    backend.ingest.errors.IngestError
        Whatever the handler raises passes through unchanged.
    """
    p = Path(path)
    size = p.stat().st_size
    if size == 0:
        raise EmptyFile(f"{p.name}: file is empty (0 bytes); expected MCAP magic, records, Footer, magic")
    res = ScanResult(size=size)
    where = _Where()
    with open(p, "rb") as raw, open(p, "rb") as side:
        cf = _CountingFile(raw)
        try:
            _run(cf, side, handler, res, where)
        except IngestError:
            raise
        except CRCValidationError as exc:
            kind = type(exc.record).__name__
            what = "data section CRC (DataEnd)" if kind == "DataEnd" else f"{kind} CRC"
            raise CorruptFile(
                f"{kind} record #{where.index} at byte offset {where.offset}{where.inner}: {what} check failed: "
                f"expected 0x{exc.expected:08X}, found 0x{exc.actual:08X}"
            ) from exc
        except InvalidMagic as exc:
            if where.index < 0:
                raise CorruptFile(
                    f"byte offset 0: expected MCAP magic {M.MAGIC.hex(' ')}, found {_peek(side, 0, 8).hex(' ')}"
                ) from exc
            raise CorruptFile(
                f"byte offset {cf.pos - 8}: expected trailing MCAP magic after the Footer, found "
                f"{_peek(side, cf.pos - 8, 8).hex(' ')}"
            ) from exc
        except ChunkError as exc:
            raise _chunk_error(where, exc) from exc
        except (EndOfFile, struct.error, RecordLengthLimitExceeded, RecordOverrun) as exc:
            raise _truncated(side, size, where, exc) from exc
        except (McapError, ValueError, KeyError, IndexError, OverflowError, UnicodeDecodeError,
                MemoryError, zlib.error) as exc:
            raise _corrupt(side, size, where, exc) from exc
    handler.on_end(res)
    return res


def summary_channels(path: str | os.PathLike[str]) -> list[MR.Channel]:
    """The Channel records of the file's summary section, read from its end: a hint, before
    the scan, of the channels the data section defines (unchecked; :func:`scan_mcap` checks
    them). An empty list when the file has no summary or its end is not well formed."""
    try:
        with open(path, "rb") as f:
            size = f.seek(0, os.SEEK_END)
            tail = M.FOOTER_LENGTH + len(M.MAGIC)
            if size < len(M.MAGIC) + tail:
                return []
            f.seek(size - tail)
            end = f.read(tail)
            op, n = M.RECORD_HEAD.unpack_from(end, 0)
            if end[-8:] != M.MAGIC or op != M.OP_FOOTER or n != M.FOOTER_LENGTH - M.RECORD_HEADER:
                return []
            footer = M.read_body(op, end, M.RECORD_HEADER, M.FOOTER_LENGTH)
            summary_start, offset_start = footer.summary_start, footer.summary_offset_start
            stop = offset_start or (size - tail)
            if not len(M.MAGIC) <= summary_start < stop <= size - tail or stop - summary_start > 64 * 2**20:
                return []
            f.seek(summary_start)
            data = f.read(stop - summary_start)
        out, p = [], 0
        h = M.RECORD_HEADER
        while p + h <= len(data):
            op, n = M.RECORD_HEAD.unpack_from(data, p)
            if p + h + n > len(data):
                break
            if op == M.OP_CHANNEL:
                out.append(M.read_body(op, data, p + h, p + h + n))
            p += h + n
        return out
    except (OSError, McapError, EndOfFile, struct.error, UnicodeDecodeError, ValueError):
        return []


def _peek(side: BinaryIO, offset: int, n: int) -> bytes:
    side.seek(max(offset, 0))
    return side.read(n)


def _header_at(side: BinaryIO, offset: int) -> tuple[int | None, int | None]:
    h = _peek(side, offset, M.RECORD_HEADER)
    op = h[0] if len(h) >= 1 else None
    length = M.RECORD_HEAD.unpack(h)[1] if len(h) == M.RECORD_HEADER else None
    return op, length


def _truncated(side: BinaryIO, size: int, where: _Where, exc: BaseException) -> CorruptFile:
    op, length = _header_at(side, where.offset)
    if op is None:
        return TruncatedFile(
            f"after record #{where.index - 1}: expected another record (at least a Footer and the "
            f"trailing magic), file ends at byte {size}"
        )
    name = opcode_name(op)
    if length is None:
        return TruncatedFile(
            f"{name} record #{where.index} at byte offset {where.offset}: expected a 9-byte record "
            f"header, file ends at byte {size}"
        )
    end = where.offset + M.RECORD_HEADER + length
    if end > size:
        return TruncatedFile(
            f"{name} record #{where.index} at byte offset {where.offset}: record length {length} "
            f"expects bytes up to {end}, file ends at byte {size}"
        )
    return CorruptFile(
        f"{name} record #{where.index} at byte offset {where.offset}{where.inner}: fields run past the "
        f"record's length {length} ({type(exc).__name__}: {exc})"
    )


def _corrupt(side: BinaryIO, size: int, where: _Where, exc: BaseException) -> CorruptFile:
    op, length = _header_at(side, where.offset)
    if length is not None and where.offset + M.RECORD_HEADER + length > size:
        return TruncatedFile(
            f"{opcode_name(op)} record #{where.index} at byte offset {where.offset}: record length "
            f"{length} expects bytes up to {where.offset + M.RECORD_HEADER + length}, file ends at byte {size}"
        )
    return CorruptFile(
        f"{opcode_name(op)} record #{where.index} at byte offset {where.offset}{where.inner}: "
        f"unparseable ({type(exc).__name__}: {exc})"
    )


def _chunk_error(where: _Where, exc: ChunkError) -> CorruptFile:
    """The ingest message of a chunk that does not decompress to its stated records."""
    at = f"Chunk record #{where.index} at byte offset {where.offset}"
    if exc.check == "chunk_crc":
        return CorruptFile(f"{at}{where.inner}: Chunk CRC check failed: expected 0x{exc.expected:08X}, "
                           f"found 0x{exc.found:08X}")
    if exc.check == "chunk_size":
        return CorruptFile(f"{at}{where.inner}: unparseable (uncompressed_size: expected {exc.found} (the "
                           f"decompressed records), found {exc.expected})")
    cause = exc.__cause__ or exc
    return CorruptFile(f"{at}: decompression failed ({type(cause).__name__}: {cause})")


def _top_records(cf: _CountingFile, size: int, where: _Where) -> Iterator[tuple[int, Any, int, bytes]]:
    """``(byte offset, record or None, CRC of the bytes before it, body of an Attachment)`` of
    each top-level record, leading magic to trailing magic (bodies parsed by :func:`twin.telemetry.mcap_io.read_body`)."""
    where.index = -1
    magic = cf.read(len(M.MAGIC))
    if magic != M.MAGIC:
        raise InvalidMagic(magic)
    where.index = 0
    while True:
        off = cf.pos
        crc = cf.crc
        if off + M.RECORD_HEADER > size:
            raise EndOfFile()
        op, length = M.RECORD_HEAD.unpack(cf.read_exact(M.RECORD_HEADER))
        if length > RECORD_LIMIT:
            raise RecordLengthLimitExceeded(op, length, RECORD_LIMIT)
        if off + M.RECORD_HEADER + length > size:
            raise EndOfFile()
        body = cf.read_exact(length)
        rec = M.read_body(op, body, 0, length, index_entries=False)
        if op != M.OP_ATTACHMENT:
            body = b""  # only an Attachment's body is needed after parsing (its CRC): a Chunk's is
            # not kept alive while the chunk is decompressed
        yield off, rec, crc, body
        if op == M.OP_FOOTER:
            tail = cf.read(len(M.MAGIC))
            if len(tail) < len(M.MAGIC):
                raise EndOfFile()
            if tail != M.MAGIC:
                raise InvalidMagic(tail)
            return


def _run(cf: _CountingFile, side: BinaryIO, handler: ScanHandler, res: ScanResult, where: _Where) -> None:
    channels = res.channels
    schemas = res.schemas
    chunks: dict[int, tuple[int, int, int]] = {}  # offset -> (record length, start, end)
    chunk_indexes: list[tuple[int, MR.ChunkIndex]] = []
    stats: tuple[int, MR.Statistics] | None = None
    footer: tuple[int, MR.Footer] | None = None
    data_end_seen = False
    last_end = len(M.MAGIC)
    top = -1
    in_summary = False
    keep = handler.keep_attachments

    def define(rec: Any, off: int) -> None:
        if isinstance(rec, MR.Schema):
            old = schemas.get(rec.id)
            if old is None:
                if rec.id == 0:
                    raise CorruptFile(f"Schema record at byte offset {off}: expected schema id > 0, found 0")
                schemas[rec.id] = rec
            elif (old.name, old.encoding, old.data) != (rec.name, rec.encoding, rec.data):
                raise CorruptFile(
                    f"Schema record at byte offset {off}: schema id {rec.id} repeated with different "
                    f"content (expected name {old.name!r}, found {rec.name!r})"
                )
        else:
            old = channels.get(rec.id)
            if old is None:
                if rec.schema_id != 0 and rec.schema_id not in schemas:
                    raise CorruptFile(
                        f"Channel record at byte offset {off}: channel {rec.id} {rec.topic!r} refers to "
                        f"schema id {rec.schema_id}, expected a Schema record before it, found none"
                    )
                sch = schemas.get(rec.schema_id)
                ch = ChannelStats(
                    id=rec.id, topic=rec.topic, message_encoding=rec.message_encoding,
                    metadata=dict(rec.metadata), schema_id=rec.schema_id,
                    schema_name=None if sch is None else sch.name,
                    schema_encoding=None if sch is None else sch.encoding,
                )
                channels[rec.id] = ch
                if not in_summary:
                    handler.on_channel(ch, offset=off)
            elif (old.topic, old.message_encoding, old.schema_id, old.metadata) != (
                    rec.topic, rec.message_encoding, rec.schema_id, dict(rec.metadata)):
                raise CorruptFile(
                    f"Channel record at byte offset {off}: channel id {rec.id} repeated with different "
                    f"content (expected topic {old.topic!r}, found {rec.topic!r})"
                )

    def message(rec: MR.Message, off: int) -> None:
        ch = channels.get(rec.channel_id)
        if ch is None:
            raise CorruptFile(
                f"Message #{res.message_count} at byte offset {off}{where.inner}: refers to channel id "
                f"{rec.channel_id}, expected a Channel record before it, found none"
            )
        t = rec.log_time
        ch.count += 1
        if ch.start_ns is None or t < ch.start_ns:
            ch.start_ns = t
        if ch.end_ns is None or t > ch.end_ns:
            ch.end_ns = t
        handler.on_message(ch, rec, index=res.message_count, offset=off)
        res.message_count += 1

    batched = callable(getattr(handler, "on_messages", None))

    def chunk_batched(inner: list, off: int) -> tuple[int | None, int | None]:
        """A chunk's records with one ``on_messages`` call per channel (the handler sees each
        channel's messages in file order; the order across channels is not kept)."""
        groups: dict[int, tuple[list[int], list[bytes], int]] = {}
        for j, r in enumerate(inner):
            if isinstance(r, tuple):
                g = groups.get(r[0])
                if g is None:
                    if r[0] not in channels:
                        where.inner = f" (record {j} inside the chunk)"
                        raise CorruptFile(
                            f"Message #{res.message_count} at byte offset {off}{where.inner}: refers to channel id "
                            f"{r[0]}, expected a Channel record before it, found none")
                    g = groups[r[0]] = ([], [], res.message_count)
                g[0].append(r[2])
                g[1].append(r[4])
                res.message_count += 1
            else:
                where.inner = f" (record {j} inside the chunk)"
                define(r, off)
        lo = hi = None
        for cid, (times, datas, idx) in groups.items():
            ch = channels[cid]
            a, b = min(times), max(times)
            ch.count += len(times)
            ch.start_ns = a if ch.start_ns is None else min(ch.start_ns, a)
            ch.end_ns = b if ch.end_ns is None else max(ch.end_ns, b)
            lo = a if lo is None else min(lo, a)
            hi = b if hi is None else max(hi, b)
            handler.on_messages(ch, times, datas, first_index=idx, offset=off)
        return lo, hi

    for off, rec, crc_before, body in _top_records(cf, res.size, where):
        top += 1
        last_end = cf.pos
        where.index, where.offset, where.inner = top, off, ""
        if rec is None:
            where.index, where.offset = top + 1, last_end
            continue
        if isinstance(rec, MR.Chunk):
            if in_summary:
                raise CorruptFile(f"Chunk record #{top} at byte offset {off}: expected no Chunk after DataEnd")
            if rec.compression not in M.KNOWN_COMPRESSION:
                raise CorruptFile(
                    f"Chunk record #{top} at byte offset {off}: compression {rec.compression!r}: expected one "
                    f"of {list(M.KNOWN_COMPRESSION)} ('' = none)"
                )
            # (the decompressed records are not bound to a name: they are freed once walked)
            inner = list(M.iter_chunk(
                M.chunk_data(rec.compression, rec.data, rec.uncompressed_size, rec.uncompressed_crc,
                             where=f"offset {off}"),
                as_tuples=batched, where=f"chunk@{off}"))
            res.chunk_count += 1
            chunks[off] = (last_end - off - M.RECORD_HEADER, rec.message_start_time, rec.message_end_time)
            lo = hi = None
            if batched:
                lo, hi = chunk_batched(inner, off)
            else:
                for j, r in enumerate(inner):
                    where.inner = f" (record {j} inside the chunk)"
                    if isinstance(r, (MR.Schema, MR.Channel)):
                        define(r, off)
                    elif isinstance(r, MR.Message):
                        lo = r.log_time if lo is None else min(lo, r.log_time)
                        hi = r.log_time if hi is None else max(hi, r.log_time)
                        message(r, off)
            if lo is not None and (lo, hi) != (rec.message_start_time, rec.message_end_time):
                raise CorruptFile(
                    f"Chunk record #{top} at byte offset {off}: expected message_start_time/end_time "
                    f"{lo}/{hi} (the messages inside), found {rec.message_start_time}/{rec.message_end_time}"
                )
            where.index, where.offset, where.inner = top + 1, last_end, ""
            continue
        if isinstance(rec, (MR.Schema, MR.Channel)):
            define(rec, off)
        elif isinstance(rec, MR.Message):
            if in_summary:
                raise CorruptFile(f"Message record #{top} at byte offset {off}: expected no Message after DataEnd")
            message(rec, off)
        elif isinstance(rec, MR.Attachment):
            stored, got = M.attachment_crc(body, 0, len(body))
            if stored != 0 and stored != got:
                raise CorruptFile(
                    f"Attachment record #{top} {rec.name!r} at byte offset {off}: Attachment CRC check failed: "
                    f"expected 0x{stored:08X}, found 0x{got:08X}"
                )
            res.attachment_count += 1
            if rec.name in keep:
                res.attachments.setdefault(rec.name, rec.data)
        elif isinstance(rec, MR.Metadata):
            if not in_summary:
                res.metadata_count += 1
                res.metadata.append((rec.name, dict(rec.metadata)))
        elif isinstance(rec, MR.DataEnd):
            if rec.data_section_crc != 0 and rec.data_section_crc != crc_before:
                raise CRCValidationError(expected=rec.data_section_crc, actual=crc_before, record=rec)
            data_end_seen = True
            in_summary = True
        elif isinstance(rec, MR.Statistics):
            stats = (off, rec)
        elif isinstance(rec, MR.ChunkIndex):
            chunk_indexes.append((off, rec))
        elif isinstance(rec, MR.Footer):
            footer = (off, rec)
        where.index, where.offset, where.inner = top + 1, last_end, ""
    where.index, where.offset, where.inner = top + 1, last_end, ""
    if res.message_count:
        res.start_ns, res.end_ns = _min_time(res), _max_time(res)
    # The generator has read the trailing magic after the Footer.
    trailing = res.size - cf.pos
    if trailing:
        raise CorruptFile(
            f"byte offset {cf.pos}: expected the end of the file after the trailing magic, found "
            f"{trailing} more bytes"
        )
    if footer is None:  # pragma: no cover - _top_records stops only at a Footer
        raise TruncatedFile(f"file ends at byte {res.size} before a Footer record")
    _check_summary(side, res, footer, stats, chunks, chunk_indexes, data_end_seen)


def _check_summary(side: BinaryIO, res: ScanResult, footer: tuple[int, MR.Footer],
                   stats: tuple[int, MR.Statistics] | None, chunks: dict[int, tuple[int, int, int]],
                   chunk_indexes: list[tuple[int, MR.ChunkIndex]], data_end_seen: bool) -> None:
    foff, f = footer
    if f.summary_start:
        if not len(M.MAGIC) <= f.summary_start <= foff:
            raise CorruptFile(
                f"Footer record at byte offset {foff}: summary_start {f.summary_start}: expected an offset "
                f"in [8, {foff}]"
            )
        if f.summary_crc:
            side.seek(f.summary_start)
            covered = side.read(foff + M.SUMMARY_CRC_FOOTER_BYTES - f.summary_start)
            got = zlib.crc32(covered)
            if got != f.summary_crc:
                raise CorruptFile(
                    f"Footer record at byte offset {foff}: summary CRC check failed (summary section from "
                    f"byte {f.summary_start}): expected 0x{f.summary_crc:08X}, found 0x{got:08X}"
                )
    if stats is not None:
        soff, s = stats
        counts = {cid: ch.count for cid, ch in res.channels.items() if ch.count}
        stated = {cid: n for cid, n in s.channel_message_counts.items() if n}
        checks = [
            ("message_count", s.message_count, res.message_count),
            ("channel_count", s.channel_count, len(res.channels)),
            ("schema_count", s.schema_count, len(res.schemas)),
            ("chunk_count", s.chunk_count, res.chunk_count),
            ("attachment_count", s.attachment_count, res.attachment_count),
            ("metadata_count", s.metadata_count, res.metadata_count),
        ]
        if res.message_count:
            checks += [("message_start_time", s.message_start_time, _min_time(res)),
                       ("message_end_time", s.message_end_time, _max_time(res))]
        for name, found, expected in checks:
            if found != expected:
                raise CorruptFile(
                    f"Statistics record at byte offset {soff}: {name}: expected {expected} (what the data "
                    f"section holds), found {found}"
                )
        if s.channel_message_counts and stated != counts:
            raise CorruptFile(
                f"Statistics record at byte offset {soff}: channel_message_counts: expected {counts} (what "
                f"the data section holds), found {stated}"
            )
    for ioff, ci in chunk_indexes:
        c = chunks.get(ci.chunk_start_offset)
        if c is None:
            raise CorruptFile(
                f"ChunkIndex record at byte offset {ioff}: chunk_start_offset {ci.chunk_start_offset}: "
                f"expected the offset of a Chunk record, found none there"
            )
        length, lo, hi = c
        if ci.chunk_length != length + M.RECORD_HEADER or (ci.message_start_time, ci.message_end_time) != (lo, hi):
            raise CorruptFile(
                f"ChunkIndex record at byte offset {ioff}: expected chunk_length {length + M.RECORD_HEADER} and times "
                f"{lo}..{hi} of the Chunk at {ci.chunk_start_offset}, found {ci.chunk_length} and "
                f"{ci.message_start_time}..{ci.message_end_time}"
            )
    if not data_end_seen and f.summary_start:
        raise CorruptFile(f"Footer record at byte offset {foff}: expected a DataEnd record before the summary")


def _min_time(res: ScanResult) -> int:
    return min(ch.start_ns for ch in res.channels.values() if ch.start_ns is not None)


def _max_time(res: ScanResult) -> int:
    return max(ch.end_ns for ch in res.channels.values() if ch.end_ns is not None)
