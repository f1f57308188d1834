"""Segment archiving: a facility's open live segment, its owner lock, rotation, and the archive.

Every ``segment_seconds`` (and at stop) a facility's open segment is rotated: its
``live_samples`` rows are written into an MCAP file (:class:`twin.telemetry.writer.TelemetryWriter`),
hashed, put into the archive and indexed (channels and quality events:
:mod:`backend.ingest.archive_index`), and its ``archive_objects`` row set ``state = 'closed'``.
The process that owns an open segment holds the session-level advisory lock
``canopy.live-open:<token>``; :meth:`Segments.recover_orphans` archives the open segments whose
owner is gone.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.engine import Engine

from twin.telemetry.writer import TelemetryWriter, telemetry_topic

from ...archive.store import ObjectStore, sha256_file
from ...db.models_ingest import ArchiveChannel, ArchiveObject, IngestEvent, LiveSample, ZoneCoverage
from ..archive_index import QUALITY_FLAGS, channel_row, quality_flag_event
from .catalogue import zone_catalogues
from .records import LiveIngestError, Segment, ZoneState, unpack_rows
from .stats import LiveStats

log = logging.getLogger("backend.ingest.live")


class Segments:
    """The segment-archiving job of :class:`backend.ingest.live.ingest.LiveIngest` (a mixin: the
    state below is set up by ``LiveIngest.__init__``)."""

    engine: Engine
    store: ObjectStore
    spool: Path
    segment_seconds: float
    stats: LiveStats
    _segments: dict[str, Segment]
    _state: dict[tuple[str, str], ZoneState]
    _seg_lock: threading.Lock
    _holder_lock: threading.Lock
    _holder: Any

    def _segment(self, fac: str) -> Segment:
        """The facility's open segment; a new one holds its owner lock before any row names it."""
        seg = self._segments.get(fac)
        if seg is None:
            token = uuid.uuid4().hex
            self._lock_token(token, take=True)
            seg = self._segments[fac] = Segment(facility=fac, opened=time.monotonic(), token=token)
        return seg

    def _lock_token(self, token: str, *, take: bool, try_only: bool = False) -> bool:
        """Take (blocking or ``try_only``) or release the session lock ``canopy.live-open:<token>``."""
        fn = ("pg_try_advisory_lock" if try_only else "pg_advisory_lock") if take else "pg_advisory_unlock"
        with self._holder_lock:
            if self._holder is None:
                raise LiveIngestError("live ingest: not started (no lock connection)")
            got = self._holder.execute(sa.text(f"SELECT {fn}(hashtext(:k))"), {"k": f"canopy.live-open:{token}"}).scalar()
            self._holder.commit()
        return bool(got) if take else True

    def _rotate_segments(self, *, force: bool) -> None:
        """Archive the segments open for ``segment_seconds`` (all with ``force``; else at most one
        per call, so that segments opened together are archived one after the other between
        flushes instead of in one burst that holds the interpreter)."""
        now = time.monotonic()
        due: list[Segment] = []
        with self._seg_lock:  # no flush is between its COPY and its commit now
            for fac in list(self._segments):
                seg = self._segments[fac]
                if not force and due:
                    break
                if force or now - seg.opened >= self.segment_seconds:
                    del self._segments[fac]
                    due.append(seg)
                    for st in self._state.values():
                        if st.cov_object is not None and st.cov_object == seg.object_id:
                            st.cov_row = st.cov_object = st.cov_end_seq = None
        for seg in due:
            try:
                if seg.object_id is not None:
                    self.archive_object(seg.object_id)
                    self.stats.segments_closed += 1
            finally:
                self._lock_token(seg.token, take=False)

    def archive_object(self, object_id: int) -> str | None:
        """Write an open live object's ``live_samples`` rows into an MCAP file, archive and index it.

        Returns the sha256 under which the bytes are archived (None when the object had no rows
        and was removed). The archive row gets ``state='closed'`` with the file's real digest,
        size, time range and counts, its channels and quality events; folded rows are deleted by
        the next fold.
        """
        with self.engine.connect() as conn, conn.begin():
            obj = conn.execute(sa.select(ArchiveObject.id, ArchiveObject.facility_id, ArchiveObject.state,
                                         ArchiveObject.original_name)
                               .where(ArchiveObject.id == object_id).with_for_update()).first()
            if obj is None or obj.state != "open":
                return None
            fac = obj.facility_id
            token = obj.original_name.rsplit("/", 1)[-1].removesuffix(".mcap")
            rows = conn.execute(sa.select(LiveSample.zone_id, LiveSample.n_samples, LiveSample.n_points,
                                          LiveSample.t_ns, LiveSample.seq, LiveSample.vals, LiveSample.quality)
                                .where(LiveSample.object_id == object_id)
                                .order_by(LiveSample.zone_id, LiveSample.start_ns)).all()
            if not rows:
                conn.execute(sa.delete(ArchiveObject).where(ArchiveObject.id == object_id))
                return None
            per_zone = unpack_rows(rows)
            zones = {zid: (key, pts) for zid, key, pts in zone_catalogues(conn, list(per_zone))}
            path = self.spool / f"segment_{fac}_{token[:12]}_{uuid.uuid4().hex[:8]}.mcap"
            events = []
            starts, ends, count = [], [], 0
            with TelemetryWriter(path, facility_id=fac, fleet="", seed=0, generator_version="live") as w:
                channel_of = {}
                for zid, (t, seq, v, q) in sorted(per_zone.items(), key=lambda kv: zones[kv[0]][0]):
                    key, pts = zones[zid]
                    channel_of[zid] = w.add_zone(key, [p for _, p in pts], first_sequence=int(seq[0]))
                    w.write_block(key, t, v, quality=q)
                    starts.append(int(t[0]))
                    ends.append(int(t[-1]))
                    count += int(t.size)
                    for name, bit in QUALITY_FLAGS.items():
                        m = (q & bit) != 0
                        for col in np.flatnonzero(m.any(axis=0)).tolist():
                            tt = t[m[:, col]]
                            events.append(quality_flag_event(
                                object_id=object_id, facility_id=fac, zone_id=zid, point_id=pts[col][0],
                                point_name=pts[col][1].name, code=name, start_ns=int(tt[0]), end_ns=int(tt[-1]),
                                sample_count=int(tt.size)))
            digest, size = sha256_file(path)
            put = None
            try:
                dup = conn.execute(sa.select(ArchiveObject.id).where(ArchiveObject.sha256 == digest)).scalar()
                if dup is not None:  # identical bytes already archived: point coverage and rows there
                    conn.execute(sa.update(ZoneCoverage).where(ZoneCoverage.object_id == object_id)
                                 .values(object_id=dup))
                    conn.execute(sa.update(LiveSample).where(LiveSample.object_id == object_id).values(object_id=dup))
                    conn.execute(sa.delete(ArchiveObject).where(ArchiveObject.id == object_id))
                else:
                    conn.execute(sa.update(ArchiveObject).where(ArchiveObject.id == object_id).values(
                        sha256=digest, size_bytes=size, start_ns=min(starts), end_ns=max(ends), state="closed",
                        message_count=count, channel_count=len(per_zone),
                        original_name=f"live/{fac}/{min(starts)}_{token[:8]}.mcap"))
                    conn.execute(sa.insert(ArchiveChannel), [
                        channel_row(object_id=object_id, channel_id=channel_of[zid],
                                    topic=telemetry_topic(fac, zones[zid][0]), message_count=int(t.size),
                                    start_ns=int(t[0]), end_ns=int(t[-1]), zone_id=zid)
                        for zid, (t, _s, _v, _q) in per_zone.items()])
                    if events:
                        conn.execute(sa.insert(IngestEvent), events)
                    put = self.store.put_file(path, sha256=digest, move=False)
            except BaseException:
                if put is not None and put.created:
                    self.store.delete(digest)
                raise
            finally:
                path.unlink(missing_ok=True)
        log.info("live ingest: archived segment of %s (%d samples, %d bytes, %s)", fac, count, size, digest[:12])
        return digest

    def recover_orphans(self) -> int:
        """Archive the open live objects whose owner is gone (its session lock is free); returns how many."""
        with self.engine.connect() as conn:
            rows = conn.execute(sa.select(ArchiveObject.id, ArchiveObject.original_name)
                                .where(ArchiveObject.state == "open", ArchiveObject.source == "live")).all()
        mine = {seg.token for seg in list(self._segments.values())}
        n = 0
        for oid, name in rows:
            token = name.rsplit("/", 1)[-1].removesuffix(".mcap")
            if token in mine or not self._lock_token(token, take=True, try_only=True):
                continue
            try:
                self.archive_object(oid)
                n += 1
                self.stats.segments_recovered += 1
                log.info("live ingest: archived open segment %s of a stopped ingest (object %d)", token[:12], oid)
            finally:
                self._lock_token(token, take=False)
        return n

