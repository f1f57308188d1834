"""Read Canopy telemetry MCAP files.

:func:`open_telemetry` reads the footer and the summary section only. :meth:`TelemetryFile.read_zone`
then uses the summary's chunk indexes to read just the chunks that hold the zone in the asked
time range, checks each chunk's CRC, uses the chunk's message index to locate the zone's messages
and gathers them into one array with numpy (no per-message Python work for files this package
writes). Files whose summary is missing, or does not repeat the Schema and Channel records, or
that have no chunk index, are read by one streaming pass over the data section instead (CRCs
checked all the same).
"""

from __future__ import annotations

import mmap
import os
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twin.telemetry import mcap_io as R
from twin.telemetry.errors import TelemetryFormatError
from twin.telemetry.schema import (
    SCHEMA_NAME,
    FaultLabel,
    PointInfo,
    ZoneBatch,
    catalogue_from_json,
    decode_batch,
    decode_rows,
    make_layout,
)
from twin.telemetry.writer import FAULTS_TOPIC, METADATA_NAME, SPEC_ATTACHMENT_NAME

_MSG_DATA = R.MESSAGE_HEADER


@dataclass
class _Chan:
    id: int
    topic: str
    schema_id: int
    message_encoding: str
    metadata: dict[str, str]


@dataclass
class TelemetryFile:
    """An opened Canopy telemetry file (see :func:`open_telemetry`).

    Attributes
    ----------
    path : Path
    facility_id : str
    metadata : dict
        The ``canopy`` metadata record (facility_id, fleet, generator_version, seed, ...).
    zones : list of str
        Zone ids, in channel-id order.
    catalogues : dict of str to list of PointInfo
    spec_toml : bytes or None
        The ``facility.toml`` attachment.
    faults : list of FaultLabel
    indexed : bool
        True when reads seek through the summary's chunk index; False for the streaming fallback.
    """

    path: Path
    facility_id: str
    metadata: dict[str, str]
    zones: list[str]
    catalogues: dict[str, list[PointInfo]]
    spec_toml: bytes | None
    faults: list[FaultLabel]
    indexed: bool
    _mm: Any = field(repr=False, default=None)
    _channels: dict[str, _Chan] = field(repr=False, default_factory=dict)
    _chunk_indexes: list[dict[str, Any]] = field(repr=False, default_factory=list)
    _streamed: dict[int, list[tuple[int, bytes]]] = field(repr=False, default_factory=dict)

    # ---------------------------------------------------------------- reads

    def read_zone(
        self, zone: str, start_ns: int | None = None, end_ns: int | None = None
    ) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        """Samples of a zone with ``start_ns <= t < end_ns`` [ns], in time order.

        Returns
        -------
        t_ns : int64 array, shape (n,)
        values : float32 array, shape (n, n_points), columns in catalogue order
        """
        b = self.read_zone_batch(zone, start_ns, end_ns)
        return b.t_ns, b.values

    def read_zone_batch(self, zone: str, start_ns: int | None = None, end_ns: int | None = None) -> ZoneBatch:
        """Like :meth:`read_zone`, also returning sequence numbers and quality flags."""
        return self.read_zones([zone], start_ns, end_ns)[zone]

    def read_zones(
        self, zones: list[str] | None = None, start_ns: int | None = None, end_ns: int | None = None
    ) -> dict[str, ZoneBatch]:
        """Samples of several zones (default: all) with ``start_ns <= t < end_ns`` [ns].

        Each needed chunk is read, CRC-checked and decompressed once for all asked zones,
        which is what an ingest of a whole file wants (chunks interleave the zones).
        """
        want = list(self.zones if zones is None else zones)
        for zone in want:
            if zone not in self._channels:
                raise TelemetryFormatError(
                    f"read_zone: zone {zone!r} not in file; expected one of {self.zones}"
                )
        lo = 0 if start_ns is None else int(start_ns)
        hi = (1 << 64) if end_ns is None else int(end_ns)
        layouts = {
            self._channels[z].id: make_layout(
                facility_id=self.facility_id, zone_id=z, n_points=len(self.catalogues[z])
            )
            for z in want
        }
        parts: dict[int, list[ZoneBatch]] = {cid: [] for cid in layouts}
        if self.indexed:
            for ci in self._chunk_indexes:
                mio = ci["message_index_offsets"]
                ids = [c for c in layouts if c in mio] if mio else list(layouts)
                if not ids or ci["message_end_time"] < lo or ci["message_start_time"] >= hi:
                    continue
                for cid, b in self._read_chunk(ci, ids, lo, hi, layouts).items():
                    parts[cid].append(b)
        else:
            for cid in layouts:
                msgs = [d for t, d in self._streamed.get(cid, []) if lo <= t < hi]
                if msgs:
                    parts[cid].append(decode_batch(msgs))
        return {z: self._join(z, parts[self._channels[z].id]) for z in want}

    def _join(self, zone: str, batches: list[ZoneBatch]) -> ZoneBatch:
        n_points = len(self.catalogues[zone])
        if not batches:
            return ZoneBatch(
                facility_id=self.facility_id, zone_id=zone,
                t_ns=np.zeros(0, np.int64), sequence=np.zeros(0, np.int64),
                values=np.zeros((0, n_points), np.float32), quality=np.zeros((0, n_points), np.uint8),
            )
        for b in batches:
            if b.values.shape[1] != n_points or (b.facility_id, b.zone_id) != (self.facility_id, zone):
                raise TelemetryFormatError(
                    f"zone {zone!r}: expected messages of {self.facility_id}/{zone} with {n_points} values "
                    f"(catalogue), found {b.facility_id}/{b.zone_id} with {b.values.shape[1]}"
                )
        if len(batches) == 1:
            out = batches[0]
        else:
            out = ZoneBatch(
                facility_id=self.facility_id, zone_id=zone,
                t_ns=np.concatenate([b.t_ns for b in batches]),
                sequence=np.concatenate([b.sequence for b in batches]),
                values=np.concatenate([b.values for b in batches]),
                quality=np.concatenate([b.quality for b in batches]),
            )
        t = out.t_ns
        if t.size > 1 and np.any(np.diff(t) < 0):
            order = np.argsort(t, kind="stable")
            out = ZoneBatch(
                facility_id=out.facility_id, zone_id=zone, t_ns=t[order], sequence=out.sequence[order],
                values=out.values[order], quality=out.quality[order],
            )
        return out

    def _read_chunk(
        self, ci: dict[str, Any], ids: list[int], lo: int, hi: int, layouts: dict[int, Any]
    ) -> dict[int, ZoneBatch]:
        mm = self._mm
        off = ci["chunk_start_offset"]
        rec = R.read_record_at(mm, off, limit=min(len(mm), off + ci["chunk_length"]))
        if rec.op != R.OP_CHUNK:
            raise TelemetryFormatError(
                f"chunk index points at offset {off}: expected a Chunk record, found {rec.name}"
            )
        data = R.chunk_records(mm, rec)
        out: dict[int, ZoneBatch] = {}
        mio = ci["message_index_offsets"]
        # The MessageIndex records are not covered by any CRC; the chunk is. A message index
        # that is inconsistent in any way (see _gather) is not trusted: the channel is then
        # read by parsing the CRC-checked chunk itself.
        slow: list[int] = list(layouts) if not mio else []
        if mio:
            ends = sorted(mio.values()) + [off + ci["chunk_length"] + ci["message_index_length"]]
            next_of = {o: ends[i + 1] for i, o in enumerate(ends[:-1])}
            buf = np.frombuffer(data, dtype=np.uint8)
            for ch_id in ids:
                b = self._gather(mm, buf, data, off, ch_id, mio[ch_id], next_of.get(mio[ch_id], -1),
                                 lo, hi, layouts[ch_id])
                if b is False:
                    slow.append(ch_id)
                elif b is not None:
                    out[ch_id] = b
        if slow:
            msgs: dict[int, list[bytes]] = {}
            for r in R.iter_records(data, 0, len(data), where_prefix=f"chunk@{off}+"):
                f = r.fields
                if r.op == R.OP_MESSAGE and f["channel_id"] in slow and lo <= f["log_time"] < hi:
                    q = f["data_offset"]
                    msgs.setdefault(f["channel_id"], []).append(data[q : q + f["data_length"]])
            out.update({cid: decode_batch(m) for cid, m in msgs.items()})
        return out

    @staticmethod
    def _gather(mm: Any, buf: NDArray[np.uint8], data: bytes, off: int, ch_id: int, mi_off: int,
                mi_end: int, lo: int, hi: int, layout: Any) -> ZoneBatch | None | bool:
        """Gather one channel's messages of a decompressed chunk through its message index.

        Returns None when no message is in range, False when the index is unusable
        (inconsistent with the chunk index or with the chunk's records).
        """
        try:
            mi = R.read_record_at(mm, mi_off, limit=min(len(mm), max(mi_end, 0)))
        except TelemetryFormatError:
            return False
        if (
            mi.op != R.OP_MESSAGE_INDEX
            or mi.fields["channel_id"] != ch_id
            or mi.end != mi_end
            or mi.length != 2 + 4 + mi.fields["records_length"]
        ):
            return False
        k = mi.fields["records_length"] // 16
        ro = mi.fields["records_offset"]
        idx = np.frombuffer(mm[ro : ro + 16 * k], dtype="<u8").reshape(k, 2)  # a copy: no view of the map
        if k == 0:
            return None
        if idx[:, 1].max() + _MSG_DATA > buf.size:  # uint64: a corrupt huge offset cannot wrap
            return False
        # Check every entry (not only those in range) against the CRC-checked records, so a
        # corrupt entry can neither add nor hide a message.
        all_offs = idx[:, 1].astype(np.int64)
        hdr = buf[all_offs[:, None] + np.arange(_MSG_DATA)]
        length_all = np.ascontiguousarray(hdr[:, 1:9]).view("<u8").ravel()
        chan = np.ascontiguousarray(hdr[:, 9:11]).view("<u2").ravel()
        logt = np.ascontiguousarray(hdr[:, 15:23]).view("<u8").ravel()
        if not (np.all(hdr[:, 0] == R.OP_MESSAGE) and np.all(chan == ch_id) and np.array_equal(logt, idx[:, 0])):
            return False
        if np.any(length_all < 22) or np.any(all_offs + R.RECORD_HEADER + length_all.astype(np.int64) > buf.size):
            return False
        if np.unique(all_offs).size != k:
            return False
        sel = (idx[:, 0] >= lo) & (idx[:, 0] < hi) if hi < (1 << 64) else idx[:, 0] >= lo
        offs, length = all_offs[sel], length_all[sel]
        if offs.size == 0:
            return None
        L = layout.length
        if np.all(length == L + 22):
            rows = buf[offs[:, None] + (_MSG_DATA + np.arange(L))]
            b = decode_rows(rows, layout)
            if b is not None:
                return b
        return decode_batch(
            [data[o + _MSG_DATA : o + R.RECORD_HEADER + int(n)] for o, n in zip(offs.tolist(), length.tolist())]
        )

    def close(self) -> None:
        """Release the file mapping."""
        if self._mm is not None:
            try:
                self._mm.close()
            except BufferError:  # a caller still holds a view; the map goes with the last view
                pass
            self._mm = None

    def __enter__(self) -> "TelemetryFile":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -------------------------------------------------------------------- opening


def _map(path: Path) -> Any:
    size = path.stat().st_size
    if size < 2 * len(R.MAGIC) + R.FOOTER_LENGTH:
        raise TelemetryFormatError(
            f"{path}: expected an MCAP file of at least {2 * len(R.MAGIC) + R.FOOTER_LENGTH} bytes "
            f"(magic, footer, magic), found {size} bytes"
        )
    with open(path, "rb") as f:
        return mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)


def _scan(mm: Any) -> tuple[dict[int, dict[str, Any]], dict[int, dict[str, Any]], list[dict[str, Any]], list[dict[str, Any]], dict[int, list[tuple[int, bytes]]]]:
    """One streaming pass over the data section: schemas, channels, metadata, attachments, messages."""
    schemas: dict[int, dict[str, Any]] = {}
    channels: dict[int, dict[str, Any]] = {}
    metas: list[dict[str, Any]] = []
    atts: list[dict[str, Any]] = []
    msgs: dict[int, list[tuple[int, bytes]]] = {}

    def take(rec: R.Record, buf: Any) -> None:
        f = rec.fields
        if rec.op == R.OP_SCHEMA:
            schemas[f["id"]] = f
        elif rec.op == R.OP_CHANNEL:
            channels[f["id"]] = f
        elif rec.op == R.OP_MESSAGE:
            p = f["data_offset"]
            msgs.setdefault(f["channel_id"], []).append((f["log_time"], bytes(buf[p : p + f["data_length"]])))
        elif rec.op == R.OP_METADATA:
            metas.append(f)
        elif rec.op == R.OP_ATTACHMENT:
            _check_attachment_crc(mm, rec)
            atts.append(f)

    pos = len(R.MAGIC)
    end = len(mm) - len(R.MAGIC)
    while pos < end:
        rec = R.read_record_at(mm, pos, limit=end)
        if rec.op == R.OP_CHUNK:
            data = R.chunk_records(mm, rec)
            for inner in R.iter_records(data, 0, len(data), where_prefix=f"chunk@{rec.offset}+"):
                take(inner, data)
        elif rec.op in (R.OP_DATA_END, R.OP_FOOTER):
            break
        else:
            take(rec, mm)
        pos = rec.end
    return schemas, channels, metas, atts, msgs


def _check_attachment_crc(mm: Any, rec: R.Record) -> None:
    f = rec.fields
    if f["crc"] != 0:
        stored, crc = R.attachment_crc(mm, rec.offset + R.RECORD_HEADER, rec.end)
        if crc != stored:
            raise TelemetryFormatError(
                f"Attachment {f['name']!r} at offset {rec.offset}: CRC mismatch: expected "
                f"0x{stored:08X}, found 0x{crc:08X}"
            )


def open_telemetry(path: str | os.PathLike[str]) -> TelemetryFile:
    """Open a Canopy telemetry MCAP file.

    Reads magic, footer and summary (checking the summary CRC), the ``canopy`` metadata record,
    the ``facility.toml`` attachment, the ``/faults`` labels and every zone's catalogue. Falls
    back to a streaming pass when the summary lacks Schema/Channel records or chunk indexes.

    Raises
    ------
    TelemetryFormatError
        Bad magic, truncated file, CRC mismatch, missing or unparseable catalogue, schema other
        than ``canopy.ZoneTelemetry``, more than one facility.
    """
    p = Path(path)
    mm = _map(p)
    try:
        return _open(p, mm)
    except BaseException:
        try:
            mm.close()
        except BufferError:
            pass
        raise


def _open(p: Path, mm: Any) -> TelemetryFile:
    if mm[: len(R.MAGIC)] != R.MAGIC:
        raise TelemetryFormatError(
            f"{p}: offset 0: expected MCAP magic {R.MAGIC!r}, found {bytes(mm[:8])!r}"
        )
    if mm[-len(R.MAGIC):] != R.MAGIC:
        raise TelemetryFormatError(
            f"{p}: offset {len(mm) - 8}: expected trailing MCAP magic {R.MAGIC!r}, found "
            f"{bytes(mm[-8:])!r} (file truncated?)"
        )
    foot_off = len(mm) - len(R.MAGIC) - R.FOOTER_LENGTH
    footer = R.read_record_at(mm, foot_off, limit=len(mm) - len(R.MAGIC))
    if footer.op != R.OP_FOOTER:
        raise TelemetryFormatError(f"{p}: offset {foot_off}: expected Footer, found {footer.name}")
    ss = footer.fields["summary_start"]
    schemas: dict[int, dict[str, Any]] = {}
    channels: dict[int, dict[str, Any]] = {}
    chunk_idx: list[dict[str, Any]] = []
    meta_idx: list[dict[str, Any]] = []
    att_idx: list[dict[str, Any]] = []
    stats: dict[str, Any] | None = None
    if ss:
        if not len(R.MAGIC) <= ss <= foot_off:
            raise TelemetryFormatError(
                f"{p}: Footer summary_start {ss}: expected an offset in [8, {foot_off}]"
            )
        crc = footer.fields["summary_crc"]
        if crc:
            got = zlib.crc32(mm[ss : foot_off + R.SUMMARY_CRC_FOOTER_BYTES])
            if got != crc:
                raise TelemetryFormatError(
                    f"{p}: summary section at {ss}: CRC mismatch: expected 0x{crc:08X}, found 0x{got:08X}"
                )
        for rec in R.iter_records(mm, ss, foot_off):
            f = rec.fields
            if rec.op == R.OP_SCHEMA:
                schemas[f["id"]] = f
            elif rec.op == R.OP_CHANNEL:
                channels[f["id"]] = f
            elif rec.op == R.OP_CHUNK_INDEX:
                chunk_idx.append(f)
            elif rec.op == R.OP_METADATA_INDEX:
                meta_idx.append(f)
            elif rec.op == R.OP_ATTACHMENT_INDEX:
                att_idx.append(f)
            elif rec.op == R.OP_STATISTICS:
                stats = f
    referenced = {c for ci in chunk_idx for c in ci["message_index_offsets"]}
    indexed = bool(
        ss
        and chunk_idx
        and channels
        and referenced <= set(channels)
        and all(ch["schema_id"] == 0 or ch["schema_id"] in schemas for ch in channels.values())
        and (stats is None or stats["channel_count"] == len(channels))
    )
    streamed: dict[int, list[tuple[int, bytes]]] = {}
    if indexed:
        metas = []
        for mi in meta_idx:
            r = R.read_record_at(mm, mi["offset"])
            if r.op != R.OP_METADATA:
                raise TelemetryFormatError(
                    f"{p}: MetadataIndex points at {mi['offset']}: expected Metadata, found {r.name}"
                )
            metas.append(r.fields)
        atts = []
        for ai in att_idx:
            if ai["name"] != SPEC_ATTACHMENT_NAME:
                continue
            r = R.read_record_at(mm, ai["offset"])
            if r.op != R.OP_ATTACHMENT:
                raise TelemetryFormatError(
                    f"{p}: AttachmentIndex points at {ai['offset']}: expected Attachment, found {r.name}"
                )
            _check_attachment_crc(mm, r)
            atts.append(r.fields)
    else:
        schemas, channels, metas, atts, streamed = _scan(mm)

    meta = next((m["metadata"] for m in metas if m["name"] == METADATA_NAME), None)
    zones: list[str] = []
    cats: dict[str, list[PointInfo]] = {}
    chans: dict[str, _Chan] = {}
    fault_ch: int | None = None
    facility: str | None = None
    for cid in sorted(channels):
        c = channels[cid]
        if c["topic"] == FAULTS_TOPIC:
            fault_ch = cid
            continue
        if not c["topic"].endswith("/telemetry"):
            continue
        sch = schemas.get(c["schema_id"])
        if sch is None or sch["name"] != SCHEMA_NAME or c["message_encoding"] != "protobuf":
            raise TelemetryFormatError(
                f"{p}: channel {cid} {c['topic']!r}: expected schema {SCHEMA_NAME!r} with "
                f"message encoding 'protobuf', found schema "
                f"{None if sch is None else sch['name']!r} / {c['message_encoding']!r}"
            )
        md = c["metadata"]
        if "canopy.points" not in md or "canopy.zone_id" not in md:
            raise TelemetryFormatError(
                f"{p}: channel {cid} {c['topic']!r}: expected metadata keys 'canopy.points' and "
                f"'canopy.zone_id', found {sorted(md)}"
            )
        fid = md.get("canopy.facility_id", "")
        if facility is None:
            facility = fid
        elif fid != facility:
            raise TelemetryFormatError(
                f"{p}: channel {cid}: expected facility {facility!r} (one facility per file), found {fid!r}"
            )
        z = md["canopy.zone_id"]
        try:
            cats[z] = catalogue_from_json(md["canopy.points"])
        except TelemetryFormatError as exc:
            raise TelemetryFormatError(f"{p}: channel {cid} {c['topic']!r}: {exc}") from exc
        zones.append(z)
        chans[z] = _Chan(cid, c["topic"], c["schema_id"], c["message_encoding"], md)
    if facility is None:
        facility = (meta or {}).get("facility_id", "")
    faults: list[FaultLabel] = []
    if fault_ch is not None:
        if indexed:
            raw = _read_channel_generic(mm, chunk_idx, fault_ch)
        else:
            raw = [d for _, d in streamed.get(fault_ch, [])]
        faults = [FaultLabel.from_json(d) for d in raw]
    spec = next((a["data"] for a in atts if a["name"] == SPEC_ATTACHMENT_NAME), None)
    return TelemetryFile(
        path=p, facility_id=facility, metadata=dict(meta or {}), zones=zones, catalogues=cats,
        spec_toml=spec, faults=faults, indexed=indexed, _mm=mm, _channels=chans,
        _chunk_indexes=chunk_idx, _streamed=streamed,
    )


def _read_channel_generic(mm: Any, chunk_idx: list[dict[str, Any]], ch_id: int) -> list[bytes]:
    out: list[tuple[int, bytes]] = []
    for ci in chunk_idx:
        if ci["message_index_offsets"] and ch_id not in ci["message_index_offsets"]:
            continue
        off = ci["chunk_start_offset"]
        rec = R.read_record_at(mm, off, limit=min(len(mm), off + ci["chunk_length"]))
        data = R.chunk_records(mm, rec)
        for r in R.iter_records(data, 0, len(data), where_prefix=f"chunk@{off}+"):
            if r.op == R.OP_MESSAGE and r.fields["channel_id"] == ch_id:
                q = r.fields["data_offset"]
                out.append((r.fields["log_time"], data[q : q + r.fields["data_length"]]))
    out.sort(key=lambda x: x[0])
    return [d for _, d in out]


__all__ = ["TelemetryFile", "open_telemetry"]
