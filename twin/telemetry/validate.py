"""Validate MCAP files: the checks of ``mcap doctor`` plus Canopy's own.

:func:`check_file` walks the raw record structure itself (see :mod:`twin.telemetry.mcap_io`)
so that each :class:`Problem` names the record kind and its byte offset. MCAP checks:

* leading and trailing magic; Header first; Footer last, DataEnd before the summary;
* every record's length fits in the file (truncation);
* Chunk: compression known, decompresses to ``uncompressed_size``, CRC matches, its records
  parse, ``message_start_time``/``message_end_time`` equal the min/max log time inside;
* MessageIndex after each chunk: every entry points at a Message record of that channel with
  that log time, and the entries cover exactly the chunk's messages of that channel;
* DataEnd ``data_section_crc`` (when non-zero);
* Footer ``summary_start`` / ``summary_offset_start`` point at the summary and summary-offset
  sections; summary CRC; each SummaryOffset group spans only records of its opcode;
* ChunkIndex, AttachmentIndex, MetadataIndex point at matching records with matching fields;
* Statistics counts equal what the data section holds;
* schema ids referenced by channels and channel ids referenced by messages exist; a repeated
  id has identical content;
* log times per channel do not decrease (warning: MCAP allows it, seeking readers dislike it);
* Attachment CRCs.

Canopy checks (for channels whose schema is ``canopy.ZoneTelemetry``): schema encoding
``protobuf`` and message encoding ``protobuf``; channel metadata ``canopy.schema_version``
equals :data:`~twin.telemetry.schema.SCHEMA_VERSION`; the catalogue ``canopy.points`` is
present and parses; ``canopy.n_points`` matches it; every message decodes, carries the
channel's facility and zone ids and exactly one value and one quality byte per catalogue
point, with ``t_ns`` equal to the log time; ``/faults`` messages parse; the ``canopy``
metadata record exists (``canopy="require"``).

References
----------
.. [1] MCAP specification, https://mcap.dev/spec
.. [2] ``mcap doctor`` (MCAP CLI), https://mcap.dev/guides/cli
"""

from __future__ import annotations

import mmap
import os
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from twin.telemetry import mcap_io as R
from twin.telemetry.errors import ChunkError, TelemetryFormatError
from twin.telemetry.schema import (
    FAULT_SCHEMA_NAME,
    QUALITY_MISSING,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    FaultLabel,
    catalogue_from_json,
    decode_batch,
    decode_zone_sample,
)
from twin.telemetry.writer import FAULTS_TOPIC, METADATA_NAME

Severity = Literal["error", "warning"]
CanopyMode = Literal["auto", "require", "off"]


@dataclass(frozen=True, slots=True)
class Problem:
    """One finding of :func:`check_file`.

    Attributes
    ----------
    severity : {"error", "warning"}
    check : str
        Short name of the failed check, e.g. ``"chunk_crc"``, ``"summary_offset"``.
    record : str
        Kind of the record concerned (``"Chunk"``, ``"Footer"``, ``"file"``, ...).
    offset : int or None
        Byte offset of that record's opcode in the file; for records inside a chunk, the
        chunk's offset (the message says the inner offset).
    message : str
        What was expected and what was found.
    """

    severity: Severity
    check: str
    record: str
    offset: int | None
    message: str

    def __str__(self) -> str:
        at = "" if self.offset is None else f" at offset {self.offset}"
        return f"{self.severity}: [{self.check}] {self.record}{at}: {self.message}"


class _Ctx:
    def __init__(self) -> None:
        self.problems: list[Problem] = []

    def err(self, check: str, record: str, offset: int | None, msg: str) -> None:
        self.problems.append(Problem("error", check, record, offset, msg))

    def warn(self, check: str, record: str, offset: int | None, msg: str) -> None:
        self.problems.append(Problem("warning", check, record, offset, msg))


def _same(a: dict[str, Any], b: dict[str, Any], keys: tuple[str, ...]) -> bool:
    return all(a.get(k) == b.get(k) for k in keys)


_SCHEMA_KEYS = ("id", "name", "encoding", "data")
_CHANNEL_KEYS = ("id", "schema_id", "topic", "message_encoding", "metadata")


def check_file(path: str | os.PathLike[str], *, canopy: CanopyMode = "auto") -> list[Problem]:
    """Check an MCAP file; return every problem found (empty list: the file is valid).

    Parameters
    ----------
    path : path-like
    canopy : {"auto", "require", "off"}
        ``"auto"`` applies the Canopy checks to Canopy channels; ``"require"`` also demands
        at least one Canopy telemetry channel and the ``canopy`` metadata record; ``"off"``
        runs only the MCAP checks.
    """
    if canopy not in ("auto", "require", "off"):
        raise ValueError(f"canopy: expected 'auto', 'require' or 'off', found {canopy!r}")
    p = Path(path)
    ctx = _Ctx()
    size = p.stat().st_size
    if size == 0:
        ctx.err("magic", "file", 0, "file is empty; expected MCAP magic, records, magic")
        return ctx.problems
    with open(p, "rb") as fh:
        mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            _check(mm, ctx, canopy)
        finally:
            mm.close()
    return ctx.problems


def _check(mm: Any, ctx: _Ctx, canopy: CanopyMode) -> None:  # noqa: C901 - one linear walk
    n = len(mm)
    M = len(R.MAGIC)
    if n < M or mm[:M] != R.MAGIC:
        ctx.err("magic", "file", 0, f"expected leading magic {R.MAGIC!r}, found {bytes(mm[:M])!r}")
        return
    trailing_ok = n >= 2 * M and mm[n - M :] == R.MAGIC
    if not trailing_ok:
        ctx.err(
            "magic", "file", max(n - M, 0),
            f"expected trailing magic {R.MAGIC!r}, found {bytes(mm[max(n - M, 0):])!r} "
            "(file truncated or not closed)",
        )
    end = n - M if trailing_ok else n

    schemas: dict[int, dict[str, Any]] = {}
    channels: dict[int, dict[str, Any]] = {}
    chunks: dict[int, dict[str, Any]] = {}  # offset -> info
    attachments: dict[int, dict[str, Any]] = {}
    metadata: dict[int, dict[str, Any]] = {}
    msg_count: dict[int, int] = {}
    last_time: dict[int, int] = {}
    trange: list[int] = []  # [min, max] log time over all messages
    canopy_msgs: dict[int, list[tuple[int, bytes, int]]] = {}  # channel -> (log_time, data, where)
    fault_msgs: list[tuple[bytes, int]] = []

    def define(kind: str, table: dict[int, dict[str, Any]], f: dict[str, Any], off: int, where: str) -> None:
        keys = _SCHEMA_KEYS if kind == "Schema" else _CHANNEL_KEYS
        if kind == "Schema" and f["id"] == 0:
            ctx.err("schema_ref", kind, off, f"{where}: schema id 0 is reserved; expected id >= 1")
            return
        old = table.get(f["id"])
        if old is not None and not _same(old, f, keys):
            ctx.err("duplicate_id", kind, off, f"{where}: {kind.lower()} id {f['id']} redefined with different content")
        table.setdefault(f["id"], f)
        if kind == "Channel" and f["schema_id"] != 0 and f["schema_id"] not in schemas:
            ctx.err(
                "schema_ref", kind, off,
                f"{where}: channel {f['id']} ({f['topic']!r}) references schema {f['schema_id']}, "
                f"expected a Schema record with that id before it; found ids {sorted(schemas)}",
            )

    def message(f: dict[str, Any], buf: Any, off: int, where: str) -> None:
        cid = f["channel_id"]
        if cid not in channels:
            ctx.err(
                "channel_ref", "Message", off,
                f"{where}: message references channel {cid}, expected a Channel record with that "
                f"id before it; found ids {sorted(channels)}",
            )
        t = f["log_time"]
        prev = last_time.get(cid)
        if prev is not None and t < prev:
            ctx.warn(
                "log_time_order", "Message", off,
                f"{where}: channel {cid}: log time {t} is before the previous message's {prev}",
            )
        last_time[cid] = t if prev is None else max(t, prev)
        msg_count[cid] = msg_count.get(cid, 0) + 1
        if trange:
            trange[0], trange[1] = min(trange[0], t), max(trange[1], t)
        else:
            trange.extend((t, t))
        ch = channels.get(cid)
        if ch is not None and canopy != "off":
            sch = schemas.get(ch["schema_id"])
            q = f["data_offset"]
            if sch is not None and sch["name"] == SCHEMA_NAME:
                canopy_msgs.setdefault(cid, []).append((t, bytes(buf[q : q + f["data_length"]]), off))
            elif ch["topic"] == FAULTS_TOPIC:
                fault_msgs.append((bytes(buf[q : q + f["data_length"]]), off))

    cats: dict[int, Any] = {}
    reported: set[int] = set()

    def flush() -> None:
        for cid, msgs in canopy_msgs.items():
            _check_canopy_messages(ctx, cid, channels[cid], msgs, cats, reported)
        canopy_msgs.clear()

    # ------------------------------------------------------------ data section
    pos = M
    first = True
    data_end_off: int | None = None
    last_chunk: dict[str, Any] | None = None
    while pos < end:
        try:
            rec = R.read_record_at(mm, pos, limit=end)
        except TelemetryFormatError as exc:
            ctx.err("record", "file", pos, str(exc))
            return
        f, off = rec.fields, rec.offset
        if last_chunk is not None and rec.op != R.OP_MESSAGE_INDEX:
            last_chunk["messages"] = {}  # its message indexes are done: free the per-message map
        if first:
            if rec.op != R.OP_HEADER:
                ctx.err("header", rec.name, off, f"expected the first record to be a Header, found {rec.name}")
            first = False
        elif rec.op == R.OP_HEADER:
            ctx.err("header", "Header", off, "expected exactly one Header (at offset 8), found another")
        if rec.op == R.OP_DATA_END:
            data_end_off = off
            pos = rec.end
            break
        if rec.op == R.OP_FOOTER:
            ctx.err("data_end", "Footer", off, "expected a DataEnd record before the Footer, found none")
            pos = off
            break
        if rec.op in (R.OP_CHUNK_INDEX, R.OP_ATTACHMENT_INDEX, R.OP_METADATA_INDEX, R.OP_STATISTICS, R.OP_SUMMARY_OFFSET):
            ctx.err("section", rec.name, off, f"{rec.name} belongs in the summary section, found it in the data section")
        if rec.op == R.OP_SCHEMA:
            define("Schema", schemas, f, off, f"offset {off}")
        elif rec.op == R.OP_CHANNEL:
            define("Channel", channels, f, off, f"offset {off}")
        elif rec.op == R.OP_MESSAGE:
            message(f, mm, off, f"offset {off}")
        elif rec.op == R.OP_ATTACHMENT:
            attachments[off] = {**f, "length": rec.end - off}
            if f["crc"] != 0:
                stored, crc = R.attachment_crc(mm, off + R.RECORD_HEADER, rec.end)
                if crc != stored:
                    ctx.err("attachment_crc", "Attachment", off,
                            f"attachment {f['name']!r}: CRC expected 0x{stored:08X} (stored), found 0x{crc:08X}")
        elif rec.op == R.OP_METADATA:
            metadata[off] = {**f, "length": rec.end - off}
        elif rec.op == R.OP_CHUNK:
            last_chunk = _check_chunk(mm, rec, ctx, define, message, schemas, channels)
            chunks[off] = last_chunk
            flush()
        elif rec.op == R.OP_MESSAGE_INDEX:
            _check_message_index(rec, last_chunk, ctx)
        pos = rec.end
    if first:
        ctx.err("header", "file", M, "expected a Header record after the magic, found nothing")
    if data_end_off is None:
        if trailing_ok:
            ctx.err("data_end", "file", pos, "expected a DataEnd record ending the data section, found none")
        return
    de = R.read_record_at(mm, data_end_off)
    crc_stored = de.fields["data_section_crc"]
    if crc_stored != 0:
        crc = zlib.crc32(mm[:data_end_off])
        if crc != crc_stored:
            ctx.err("data_crc", "DataEnd", data_end_off,
                    f"data section CRC expected 0x{crc_stored:08X} (stored), found 0x{crc:08X} over bytes [0, {data_end_off})")
    for info in chunks.values():
        if info.get("mi_seen") is not None and info["mi_expected"] - info["mi_seen"]:
            missing = sorted(info["mi_expected"] - info["mi_seen"])
            if info["mi_seen"]:
                ctx.err("message_index", "Chunk", info["offset"],
                        f"chunk has messages on channels {missing} but no MessageIndex for them")
    if not trailing_ok:
        return

    # ------------------------------------------------------------ footer and summary
    foot_off = n - M - R.FOOTER_LENGTH
    try:
        footer = R.read_record_at(mm, foot_off, limit=n - M)
    except TelemetryFormatError as exc:
        ctx.err("footer", "Footer", foot_off, str(exc))
        return
    if footer.op != R.OP_FOOTER:
        ctx.err("footer", footer.name, foot_off, f"expected a Footer record just before the trailing magic, found {footer.name}")
        return
    ss, so = footer.fields["summary_start"], footer.fields["summary_offset_start"]
    summary_begin = pos  # first byte after DataEnd
    if ss == 0:
        if summary_begin != foot_off:
            ctx.err("summary_offset", "Footer", foot_off,
                    f"summary_start is 0 (no summary) but records occupy [{summary_begin}, {foot_off})")
        srecs: list[R.Record] = []
    else:
        if ss != summary_begin:
            ctx.err("summary_offset", "Footer", foot_off,
                    f"summary_start expected {summary_begin} (first byte after DataEnd), found {ss}")
            return
        try:
            srecs = list(R.iter_records(mm, ss, foot_off))
        except TelemetryFormatError as exc:
            ctx.err("record", "summary", ss, str(exc))
            return
    crc_stored = footer.fields["summary_crc"]
    if crc_stored != 0:
        crc = zlib.crc32(mm[(ss or foot_off) : foot_off + R.SUMMARY_CRC_FOOTER_BYTES])
        if crc != crc_stored:
            ctx.err("summary_crc", "Footer", foot_off,
                    f"summary CRC expected 0x{crc_stored:08X} (stored), found 0x{crc:08X}")
    offsets_at = [r.offset for r in srecs if r.op == R.OP_SUMMARY_OFFSET]
    if so:
        if not offsets_at or so != offsets_at[0]:
            ctx.err("summary_offset", "Footer", foot_off,
                    f"summary_offset_start expected {offsets_at[0] if offsets_at else 'a SummaryOffset record'}, "
                    f"found {so}")
        elif any(r.op != R.OP_SUMMARY_OFFSET for r in srecs if r.offset >= so):
            ctx.err("summary_offset", "Footer", foot_off, "records other than SummaryOffset follow summary_offset_start")
    elif offsets_at:
        ctx.err("summary_offset", "Footer", foot_off,
                f"summary_offset_start is 0 but SummaryOffset records start at {offsets_at[0]}")
    by_off = {r.offset: r for r in srecs}
    for r in srecs:
        f = r.fields
        if r.op == R.OP_SUMMARY_OFFSET:
            gs, gl = f["group_start"], f["group_length"]
            if gl == 0:  # an empty group (the mcap writer emits these); nothing to point at
                if not ss <= gs <= foot_off:
                    ctx.err("summary_offset", "SummaryOffset", r.offset,
                            f"empty group start {gs}: expected an offset inside the summary [{ss}, {foot_off}]")
                continue
            grp = [x for x in srecs if gs <= x.offset < gs + gl]
            if gs not in by_off or not grp or grp[-1].end != gs + gl:
                ctx.err("summary_offset", "SummaryOffset", r.offset,
                        f"group [{gs}, {gs + gl}) for {R.op_name(f['group_opcode'])} does not align with summary records")
            elif any(x.op != f["group_opcode"] for x in grp):
                bad = next(x for x in grp if x.op != f["group_opcode"])
                ctx.err("summary_offset", "SummaryOffset", r.offset,
                        f"group for {R.op_name(f['group_opcode'])} contains a {bad.name} at {bad.offset}")
        elif r.op == R.OP_SCHEMA:
            if f["id"] not in schemas or not _same(schemas[f["id"]], f, _SCHEMA_KEYS):
                ctx.err("summary_schema", "Schema", r.offset, f"summary schema {f['id']} does not match any Schema in the data section")
        elif r.op == R.OP_CHANNEL:
            if f["id"] not in channels or not _same(channels[f["id"]], f, _CHANNEL_KEYS):
                ctx.err("summary_channel", "Channel", r.offset, f"summary channel {f['id']} does not match any Channel in the data section")
        elif r.op == R.OP_CHUNK_INDEX:
            _check_chunk_index(r, chunks, ctx)
        elif r.op == R.OP_ATTACHMENT_INDEX:
            a = attachments.get(f["offset"])
            if a is None:
                ctx.err("attachment_index", "AttachmentIndex", r.offset, f"offset {f['offset']}: expected an Attachment record there, found none")
            elif (a["length"], a["name"], a["media_type"], a["log_time"], a["create_time"], len(a["data"])) != (
                f["length"], f["name"], f["media_type"], f["log_time"], f["create_time"], f["data_size"]):
                ctx.err("attachment_index", "AttachmentIndex", r.offset, f"fields do not match the Attachment at {f['offset']}")
        elif r.op == R.OP_METADATA_INDEX:
            m = metadata.get(f["offset"])
            if m is None:
                ctx.err("metadata_index", "MetadataIndex", r.offset, f"offset {f['offset']}: expected a Metadata record there, found none")
            elif (m["length"], m["name"]) != (f["length"], f["name"]):
                ctx.err("metadata_index", "MetadataIndex", r.offset,
                        f"expected length {m['length']} and name {m['name']!r} of the Metadata at {f['offset']}, found {f['length']} / {f['name']!r}")
        elif r.op == R.OP_STATISTICS:
            exp = {
                "message_count": sum(msg_count.values()),
                "schema_count": len(schemas),
                "channel_count": len(channels),
                "attachment_count": len(attachments),
                "metadata_count": len(metadata),
                "chunk_count": len(chunks),
                "message_start_time": trange[0] if trange else 0,
                "message_end_time": trange[1] if trange else 0,
                "channel_message_counts": {k: v for k, v in msg_count.items()},
            }
            for k, v in exp.items():
                got = f[k]
                if k == "channel_message_counts":
                    got = {c: x for c, x in got.items() if x}
                if got != v:
                    ctx.err("statistics", "Statistics", r.offset, f"{k}: expected {v} (counted in the data section), found {f[k]}")
        elif r.op in (R.OP_MESSAGE, R.OP_CHUNK, R.OP_HEADER, R.OP_DATA_END, R.OP_MESSAGE_INDEX, R.OP_ATTACHMENT):
            ctx.err("section", r.name, r.offset, f"{r.name} does not belong in the summary section")

    if canopy != "off":
        flush()
        _check_canopy(ctx, canopy, schemas, channels, metadata, fault_msgs)


def _check_chunk(mm: Any, rec: R.Record, ctx: _Ctx, define: Any, message: Any,
                 schemas: dict[int, Any], channels: dict[int, Any]) -> dict[str, Any]:
    f, off = rec.fields, rec.offset
    info: dict[str, Any] = {
        "offset": off, "length": rec.end - off, "compression": f["compression"],
        "compressed_size": f["records_length"], "uncompressed_size": f["uncompressed_size"],
        "message_start_time": f["message_start_time"], "message_end_time": f["message_end_time"],
        "messages": {}, "mi": {}, "mi_seen": set(), "mi_expected": set(), "mi_end": rec.end,
    }
    try:
        data = R.chunk_records(mm, rec)
    except ChunkError as exc:
        if exc.check == "chunk_crc":
            ctx.err("chunk_crc", "Chunk", off,
                    f"CRC expected 0x{exc.expected:08X} (stored), found 0x{exc.found:08X} over the "
                    f"{f['uncompressed_size']} uncompressed bytes; the chunk's contents are corrupt")
        else:
            ctx.err(exc.check, "Chunk", off, str(exc))
        info["mi_seen"] = None
        return info
    tmin, tmax = None, None
    try:
        for r in R.iter_records(data, 0, len(data), where_prefix=f"chunk@{off}+"):
            where = f"chunk@{off}+{r.offset}"
            if r.op == R.OP_SCHEMA:
                define("Schema", schemas, r.fields, off, where)
            elif r.op == R.OP_CHANNEL:
                define("Channel", channels, r.fields, off, where)
            elif r.op == R.OP_MESSAGE:
                message(r.fields, data, off, where)
                t = r.fields["log_time"]
                tmin = t if tmin is None else min(tmin, t)
                tmax = t if tmax is None else max(tmax, t)
                info["messages"][r.offset] = (r.fields["channel_id"], t)
                info["mi_expected"].add(r.fields["channel_id"])
            else:
                ctx.err("chunk_content", "Chunk", off, f"{where}: a chunk may hold only Schema, Channel and Message records, found {r.name}")
    except TelemetryFormatError as exc:
        ctx.err("chunk_content", "Chunk", off, str(exc))
    if tmin is not None and (tmin, tmax) != (f["message_start_time"], f["message_end_time"]):
        ctx.err("chunk_times", "Chunk", off,
                f"message_start_time/message_end_time expected {tmin}/{tmax} (min/max log time inside), "
                f"found {f['message_start_time']}/{f['message_end_time']}")
    return info


def _check_message_index(rec: R.Record, chunk: dict[str, Any] | None, ctx: _Ctx) -> None:
    f, off = rec.fields, rec.offset
    if chunk is None or chunk["mi_end"] is None:
        ctx.err("message_index", "MessageIndex", off, "expected a Chunk before this MessageIndex, found none")
        return
    if chunk["mi_end"] != off:
        ctx.err("message_index", "MessageIndex", off,
                f"expected MessageIndex records directly after their chunk (at {chunk['mi_end']}), found one at {off}")
    chunk["mi_end"] = rec.end
    chunk["mi"][f["channel_id"]] = (off, rec.end - off)
    if chunk["mi_seen"] is None:
        return  # chunk unreadable: already reported
    cid = f["channel_id"]
    chunk["mi_seen"].add(cid)
    msgs = chunk["messages"]
    want = sorted((t, o) for o, (c, t) in msgs.items() if c == cid)
    got = sorted((t, o) for t, o in f["records"])
    for t, o in got:
        if o not in msgs:
            ctx.err("message_index", "MessageIndex", off,
                    f"channel {cid}: entry (log_time {t}, offset {o}) points at no Message record of chunk {chunk['offset']}")
            return
        if msgs[o] != (cid, t):
            ctx.err("message_index", "MessageIndex", off,
                    f"channel {cid}: entry (log_time {t}, offset {o}) points at a message of channel "
                    f"{msgs[o][0]} with log time {msgs[o][1]} in chunk {chunk['offset']}")
            return
    if got != want:
        ctx.err("message_index", "MessageIndex", off,
                f"channel {cid}: expected {len(want)} entries (the chunk's messages of the channel), found {len(got)}")


def _check_chunk_index(r: R.Record, chunks: dict[int, dict[str, Any]], ctx: _Ctx) -> None:
    f = r.fields
    c = chunks.get(f["chunk_start_offset"])
    if c is None:
        ctx.err("chunk_index", "ChunkIndex", r.offset,
                f"chunk_start_offset {f['chunk_start_offset']}: expected a Chunk record there, found none "
                f"(chunks start at {sorted(chunks)[:5]}{'...' if len(chunks) > 5 else ''})")
        return
    for k in ("length", "compression", "compressed_size", "uncompressed_size", "message_start_time", "message_end_time"):
        fk = "chunk_length" if k == "length" else k
        if f[fk] != c[k]:
            ctx.err("chunk_index", "ChunkIndex", r.offset,
                    f"{fk}: expected {c[k]} (from the Chunk at {c['offset']}), found {f[fk]}")
    if f["message_index_offsets"] or c["mi"]:
        want = {cid: o for cid, (o, _) in c["mi"].items()}
        if f["message_index_offsets"] != want:
            ctx.err("chunk_index", "ChunkIndex", r.offset,
                    f"message_index_offsets: expected {want} (MessageIndex records after the chunk at "
                    f"{c['offset']}), found {f['message_index_offsets']}")
        ln = sum(x for _, x in c["mi"].values())
        if f["message_index_length"] != ln:
            ctx.err("chunk_index", "ChunkIndex", r.offset, f"message_index_length: expected {ln}, found {f['message_index_length']}")


def _check_canopy_messages(ctx: _Ctx, cid: int, c: dict[str, Any], msgs: list[tuple[int, bytes, int]],
                           cats: dict[int, Any], reported: set[int]) -> None:
    """Check one batch (one chunk's worth) of a Canopy channel's messages."""
    if cid in reported or not msgs:
        return
    if cid not in cats:
        try:
            cats[cid] = catalogue_from_json(c["metadata"]["canopy.points"])
        except (KeyError, TelemetryFormatError):
            cats[cid] = None  # reported by the channel checks
    cat = cats[cid]
    if cat is None or c["message_encoding"] != "protobuf":
        return
    md = c["metadata"]
    topic = c["topic"]
    n0 = len(ctx.problems)
    try:
        b = decode_batch([m for _, m, _ in msgs])
    except TelemetryFormatError as exc:
        # locate the first bad message
        for _, m, where in msgs:
            try:
                s = decode_zone_sample(m)
            except TelemetryFormatError as e2:
                ctx.err("canopy_values", "Message", where, f"channel {cid} {topic!r}: {e2}")
                break
            if s.values.size != len(cat):
                ctx.err("canopy_values", "Message", where,
                        f"channel {cid} {topic!r}: expected {len(cat)} values (catalogue length), found {s.values.size}")
                break
        else:
            ctx.err("canopy_values", "Channel", None, f"channel {cid} {topic!r}: {exc}")
        return
    if b.values.shape[1] != len(cat):
        ctx.err("canopy_values", "Message", msgs[0][2],
                f"channel {cid} {topic!r}: expected {len(cat)} values (catalogue length), found {b.values.shape[1]}")
        return
    want_ids = (md.get("canopy.facility_id"), md.get("canopy.zone_id"))
    if (b.facility_id, b.zone_id) != want_ids:
        ctx.err("canopy_values", "Message", msgs[0][2],
                f"channel {cid} {topic!r}: expected facility/zone {want_ids}, found {(b.facility_id, b.zone_id)}")
    logt = np.array([t for t, _, _ in msgs], dtype=np.int64)
    bad = np.flatnonzero(logt != b.t_ns)
    if bad.size:
        i = int(bad[0])
        ctx.err("canopy_values", "Message", msgs[i][2],
                f"channel {cid} {topic!r}: t_ns expected {int(logt[i])} (the log time), found {int(b.t_ns[i])}")
    nan_vs_flag = np.isnan(b.values) != ((b.quality & QUALITY_MISSING) != 0)
    if nan_vs_flag.any():
        i = int(np.flatnonzero(nan_vs_flag.any(axis=1))[0])
        ctx.err("canopy_values", "Message", msgs[i][2],
                f"channel {cid} {topic!r}: expected NaN exactly where the MISSING quality bit is set")
    if len(ctx.problems) > n0:
        reported.add(cid)  # one problem per channel is enough to reject it


def _check_canopy(ctx: _Ctx, mode: CanopyMode, schemas: dict[int, Any], channels: dict[int, Any],
                  metadata: dict[int, Any], fault_msgs: list[tuple[bytes, int]]) -> None:
    tele = {cid: c for cid, c in channels.items()
            if schemas.get(c["schema_id"], {}).get("name") == SCHEMA_NAME}
    if mode == "require":
        if not tele:
            ctx.err("canopy_schema", "file", None, f"expected at least one channel with schema {SCHEMA_NAME!r}, found none")
        if not any(m["name"] == METADATA_NAME for m in metadata.values()):
            ctx.err("canopy_metadata", "file", None, f"expected a Metadata record named {METADATA_NAME!r}, found none")
    for cid, c in sorted(tele.items()):
        sch = schemas[c["schema_id"]]
        topic = c["topic"]
        if sch["encoding"] != "protobuf" or c["message_encoding"] != "protobuf":
            ctx.err("canopy_schema", "Channel", None,
                    f"channel {cid} {topic!r}: expected schema and message encoding 'protobuf', "
                    f"found {sch['encoding']!r} / {c['message_encoding']!r}")
            continue
        md = c["metadata"]
        if md.get("canopy.schema_version") != str(SCHEMA_VERSION):
            ctx.err("canopy_schema", "Channel", None,
                    f"channel {cid} {topic!r}: expected canopy.schema_version {str(SCHEMA_VERSION)!r}, found {md.get('canopy.schema_version')!r}")
        try:
            cat = catalogue_from_json(md["canopy.points"])
        except KeyError:
            ctx.err("canopy_catalogue", "Channel", None, f"channel {cid} {topic!r}: metadata key 'canopy.points' missing")
            continue
        except TelemetryFormatError as exc:
            ctx.err("canopy_catalogue", "Channel", None, f"channel {cid} {topic!r}: {exc}")
            continue
        if md.get("canopy.n_points") != str(len(cat)):
            ctx.err("canopy_catalogue", "Channel", None,
                    f"channel {cid} {topic!r}: canopy.n_points expected {len(cat)} (catalogue length), found {md.get('canopy.n_points')!r}")
    for data, where in fault_msgs:
        try:
            FaultLabel.from_json(data)
        except TelemetryFormatError as exc:
            ctx.err("canopy_faults", "Message", where, f"{FAULTS_TOPIC}: {exc}")
    for c in channels.values():
        if c["topic"] == FAULTS_TOPIC and schemas.get(c["schema_id"], {}).get("name") != FAULT_SCHEMA_NAME:
            ctx.err("canopy_faults", "Channel", None, f"{FAULTS_TOPIC}: expected schema {FAULT_SCHEMA_NAME!r}")


__all__ = ["Problem", "check_file"]
