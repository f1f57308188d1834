"""A low-level MCAP file writer whose messages are written in vectorised blocks.

The mcap library's ``Writer.add_message`` costs ~10 µs per message in pure Python, which made
writing a simulated fleet-day (44.5 M zone messages) take ~20 min. Here a block of ``n``
same-length messages of one channel becomes one numpy structured array holding the ``n``
Message records, so the per-message work is numpy's, not the interpreter's.

Record layouts follow the MCAP specification [1]_ (all integers little-endian):

* Message (opcode 0x05): ``uint64`` length · ``uint16`` channel_id · ``uint32`` sequence ·
  ``uint64`` log_time · ``uint64`` publish_time · data (the rest of the record);
* Chunk (0x06): ``uint64`` message_start_time · ``uint64`` message_end_time · ``uint64``
  uncompressed_size · ``uint32`` uncompressed_crc (CRC-32 of the uncompressed records) ·
  string compression · ``uint64``-prefixed records;
* MessageIndex (0x07), one per channel after each chunk: ``uint16`` channel_id · ``uint32``
  byte length · (``uint64`` log_time, ``uint64`` offset) pairs, the offset counted from the
  start of the chunk's uncompressed records;
* DataEnd (0x0F) with the CRC-32 of every byte before it; the summary (Schema, Channel,
  Statistics, ChunkIndex, AttachmentIndex, MetadataIndex groups, then SummaryOffset records)
  and the Footer, whose CRC covers the summary and the Footer up to the CRC field.

Schemas, channels, metadata and attachments are written in the data section outside chunks as
they are registered (the specification allows both). The small records are serialised with the
mcap library's record classes (``mcap.records``); chunks, message indexes and the data-section
bookkeeping are this module's own; the magic, the opcodes and the Message record layout come from
the project's MCAP layer, :mod:`twin.telemetry.mcap_io`. A chunk is closed as soon as its uncompressed records exceed
``chunk_size`` bytes, the same rule as the mcap library's writer.

References
----------
.. [1] MCAP specification, https://mcap.dev/spec
"""

from __future__ import annotations

import struct
import zlib
from typing import IO, Literal

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from numpy.typing import NDArray

from twin.telemetry import mcap_io as M
from twin.telemetry.errors import TelemetryFormatError

Compression = Literal["zstd", "lz4", ""]



def _message_dtype(data_len: int) -> np.dtype:
    """Packed structured dtype of one Message record with ``data_len`` bytes of data."""
    return np.dtype([
        ("op", "u1"), ("length", "<u8"), ("channel_id", "<u2"), ("sequence", "<u4"),
        ("log_time", "<u8"), ("publish_time", "<u8"), ("data", "u1", (data_len,)),
    ])


class _Pending:
    """Records of the chunk being built, with its message index and time range."""

    __slots__ = ("parts", "size", "n", "t_min", "t_max", "index")

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.size = 0
        self.n = 0
        self.t_min = 0
        self.t_max = 0
        self.index: dict[int, tuple[list[NDArray[np.uint64]], list[NDArray[np.uint64]]]] = {}


class McapBlockWriter:
    """Write an indexed, chunked MCAP file, messages in vectorised blocks.

    Parameters
    ----------
    file : binary file object
        Output stream, positioned where the file starts; not closed by :meth:`finish`.
    chunk_size : int
        A chunk is closed once its uncompressed records exceed this many bytes [bytes].
    compression : {"zstd", "lz4", ""}
        Chunk compression; zstd at the ``zstandard.compress`` default level (3), as the mcap
        library's writer uses.

    Notes
    -----
    Every index is written (chunk, message, attachment, metadata), schemas and channels are
    repeated in the summary, with Statistics, SummaryOffset records and all CRCs (chunk,
    data section, summary, attachment).
    """

    def __init__(self, file: IO[bytes], *, chunk_size: int, compression: Compression) -> None:
        if compression not in ("zstd", "lz4", ""):
            raise TelemetryFormatError(f"compression: expected 'zstd', 'lz4' or '', found {compression!r}")
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
            raise TelemetryFormatError(f"chunk_size: expected an integer >= 1 [bytes], found {chunk_size!r}")
        self._file = file
        try:
            self._pos = int(file.tell())
        except (OSError, AttributeError):
            self._pos = 0
        self._chunk_size = chunk_size
        self._compression: Compression = compression
        self._crc = 0
        self._in_data = True
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._n_messages = 0
        self._t_min = 0
        self._t_max = 0
        self._n_attachments = 0
        self._n_metadata = 0
        self._pending = _Pending()
        self._dtypes: dict[int, np.dtype] = {}
        self._finished = False

    # ------------------------------------------------------------------ raw output

    def _write(self, data: bytes | memoryview) -> None:
        view = memoryview(data)
        done = self._file.write(view)
        while isinstance(done, int) and done < len(view):  # an unbuffered (raw) stream may write less
            view = view[done:]
            done = self._file.write(view)
        if self._in_data:
            self._crc = zlib.crc32(data, self._crc)
        self._pos += len(data)

    def _write_record(self, rec: object) -> int:
        """Serialise one mcap.records record; returns its length [bytes]."""
        b = RecordBuilder()
        rec.write(b)  # type: ignore[attr-defined]
        data = b.end()
        self._write(data)
        return len(data)

    # ------------------------------------------------------------------ data section

    def start(self, *, profile: str, library: str) -> None:
        """Write the magic and the Header record."""
        self._write(M.MAGIC)
        self._write_record(Header(profile=profile, library=library))

    def register_schema(self, *, name: str, encoding: str, data: bytes) -> int:
        """Write a Schema record; returns its id (1, 2, ...)."""
        sid = len(self._schemas) + 1
        s = Schema(id=sid, name=name, encoding=encoding, data=bytes(data))
        self._schemas[sid] = s
        self._write_record(s)
        return sid

    def register_channel(self, *, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str]) -> int:
        """Write a Channel record; returns its id (1, 2, ...)."""
        if schema_id != 0 and schema_id not in self._schemas:
            raise TelemetryFormatError(f"schema_id: expected 0 or one of {sorted(self._schemas)}, found {schema_id}")
        cid = len(self._channels) + 1
        c = Channel(id=cid, topic=topic, message_encoding=message_encoding, schema_id=schema_id, metadata=dict(metadata))
        self._channels[cid] = c
        self._write_record(c)
        return cid

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a Metadata record and remember its index entry."""
        off = self._pos
        n = self._write_record(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=off, length=n, name=name))
        self._n_metadata += 1

    def add_attachment(self, *, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        """Write an Attachment record (with its CRC) and remember its index entry."""
        off = self._pos
        a = Attachment(create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=bytes(data))
        n = self._write_record(a)
        self._attachment_indexes.append(AttachmentIndex(
            offset=off, length=n, create_time=create_time, log_time=log_time, data_size=len(a.data),
            name=name, media_type=media_type,
        ))
        self._n_attachments += 1

    def add_messages(
        self,
        channel_id: int,
        *,
        log_time: NDArray[np.integer],
        sequence: NDArray[np.integer],
        data: NDArray[np.uint8],
    ) -> None:
        """Add ``n`` messages of one channel, all of one data length; publish time = log time.

        Parameters
        ----------
        channel_id : int
            A registered channel.
        log_time : int array, shape (n,)
            Log times [ns], 0 <= t < 2**64.
        sequence : int array, shape (n,)
            Sequence numbers, 0 <= s < 2**32.
        data : uint8 array, shape (n, length)
            Row ``i`` is message ``i``'s data.
        """
        if channel_id not in self._channels:
            raise TelemetryFormatError(f"channel_id: expected one of {sorted(self._channels)}, found {channel_id}")
        d = np.asarray(data)
        if d.ndim != 2 or d.dtype != np.uint8:
            raise TelemetryFormatError(f"data: expected a 2-D uint8 array, found shape {d.shape} dtype {d.dtype}")
        n, length = d.shape
        t = np.asarray(log_time)
        s = np.asarray(sequence)
        if t.shape != (n,) or s.shape != (n,):
            raise TelemetryFormatError(f"log_time, sequence: expected shape ({n},), found {t.shape}, {s.shape}")
        if n == 0:
            return
        if t.dtype.kind not in "iu" or s.dtype.kind not in "iu":
            raise TelemetryFormatError(f"log_time, sequence: expected integers, found {t.dtype}, {s.dtype}")
        if t.dtype.kind == "i" and int(t.min()) < 0:
            raise TelemetryFormatError(f"log_time: expected >= 0 [ns], found {int(t.min())}")
        if int(s.min()) < 0 or int(s.max()) > 0xFFFFFFFF:
            raise TelemetryFormatError(f"sequence: expected 0 <= s < 2**32, found [{int(s.min())}, {int(s.max())}]")
        t = t.astype(np.uint64, copy=False)
        s = s.astype(np.uint32, copy=False)
        dt = self._dtypes.get(length)
        if dt is None:
            dt = self._dtypes[length] = _message_dtype(length)
        r = M.MESSAGE_HEADER + length
        i = 0
        while i < n:
            p = self._pending
            room = (self._chunk_size - p.size) // r + 1  # messages until the chunk exceeds chunk_size
            k = min(room, n - i)
            rec = np.empty(k, dtype=dt)
            rec["op"] = M.OP_MESSAGE
            rec["length"] = r - 9
            rec["channel_id"] = channel_id
            rec["sequence"] = s[i : i + k]
            tk = t[i : i + k]
            rec["log_time"] = tk
            rec["publish_time"] = tk
            rec["data"] = d[i : i + k]
            offs = np.uint64(p.size) + np.arange(k, dtype=np.uint64) * np.uint64(r)
            times, offsets = p.index.setdefault(channel_id, ([], []))
            times.append(tk.copy())
            offsets.append(offs)
            p.parts.append(rec.tobytes())
            p.size += k * r
            lo, hi = int(tk.min()), int(tk.max())
            p.t_min, p.t_max = (lo, hi) if p.n == 0 else (min(p.t_min, lo), max(p.t_max, hi))
            p.n += k
            self._t_min, self._t_max = (lo, hi) if self._n_messages == 0 else (min(self._t_min, lo), max(self._t_max, hi))
            self._n_messages += k
            self._counts[channel_id] = self._counts.get(channel_id, 0) + k
            i += k
            if p.size > self._chunk_size:
                self._finish_chunk()

    def add_message(self, channel_id: int, *, log_time: int, sequence: int, data: bytes) -> None:
        """Add one message (publish time = log time)."""
        row = np.frombuffer(bytes(data), dtype=np.uint8).reshape(1, -1)
        self.add_messages(channel_id, log_time=np.array([log_time], dtype=np.uint64),
                          sequence=np.array([sequence], dtype=np.int64), data=row)

    def _finish_chunk(self) -> None:
        p = self._pending
        if p.n == 0:
            return
        raw = b"".join(p.parts)
        crc = zlib.crc32(raw)
        if self._compression == "zstd":
            import zstandard

            packed = zstandard.compress(raw)
        elif self._compression == "lz4":
            import lz4.frame

            packed = lz4.frame.compress(raw)
        else:
            packed = raw
        name = self._compression.encode()
        body = 8 + 8 + 8 + 4 + 4 + len(name) + 8 + len(packed)
        start = self._pos
        self._write(struct.pack("<BQQQQI", M.OP_CHUNK, body, p.t_min, p.t_max, len(raw), crc)
                    + struct.pack("<I", len(name)) + name + struct.pack("<Q", len(packed)))
        self._write(packed)
        chunk_len = self._pos - start
        mi_start = self._pos
        mi_offsets: dict[int, int] = {}
        for cid, (times, offsets) in p.index.items():
            m = sum(a.size for a in times)
            pairs = np.empty((m, 2), dtype="<u8")
            pairs[:, 0] = np.concatenate(times)
            pairs[:, 1] = np.concatenate(offsets)
            mi_offsets[cid] = self._pos
            self._write(struct.pack("<BQHI", M.OP_MESSAGE_INDEX, 2 + 4 + 16 * m, cid, 16 * m) + pairs.tobytes())
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=p.t_min, message_end_time=p.t_max, chunk_start_offset=start,
            chunk_length=chunk_len, message_index_offsets=mi_offsets,
            message_index_length=self._pos - mi_start, compression=self._compression,
            compressed_size=len(packed), uncompressed_size=len(raw),
        ))
        self._pending = _Pending()

    # ------------------------------------------------------------------ summary

    def finish(self) -> None:
        """Close the open chunk; write DataEnd, the summary, the Footer and the magic."""
        if self._finished:
            return
        self._finish_chunk()
        self._write_record(DataEnd(data_section_crc=self._crc))
        self._in_data = False
        summary_start = self._pos
        b = RecordBuilder()
        groups: list[SummaryOffset] = []

        def group(op: int, records: list[object]) -> None:
            g0 = b.count
            for rec in records:
                rec.write(b)  # type: ignore[attr-defined]
            groups.append(SummaryOffset(group_opcode=op, group_start=summary_start + g0, group_length=b.count - g0))

        group(M.OP_SCHEMA, list(self._schemas.values()))
        group(M.OP_CHANNEL, list(self._channels.values()))
        group(M.OP_STATISTICS, [Statistics(
            message_count=self._n_messages, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=self._n_attachments,
            metadata_count=self._n_metadata, chunk_count=len(self._chunk_indexes),
            message_start_time=self._t_min, message_end_time=self._t_max,
            channel_message_counts=dict(self._counts),
        )])
        group(M.OP_CHUNK_INDEX, list(self._chunk_indexes))
        group(M.OP_ATTACHMENT_INDEX, list(self._attachment_indexes))
        group(M.OP_METADATA_INDEX, list(self._metadata_indexes))
        summary_offset_start = summary_start + b.count
        for g in groups:
            g.write(b)
        summary = b.end()
        foot_prefix = struct.pack("<BQQQ", M.OP_FOOTER, 8 + 8 + 4, summary_start, summary_offset_start)
        summary_crc = zlib.crc32(foot_prefix, zlib.crc32(summary))
        self._write(summary)
        self._write_record(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                  summary_crc=summary_crc))
        self._write(M.MAGIC)
        self._finished = True
