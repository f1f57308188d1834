"""Backfill: gaps of a zone's time line queried from the edge's history and ingested as a file.

Each gap is queried from the edge's history queryable (:func:`twin.telemetry.keyspace.history_selector`,
``ConsolidationMode.NONE``) by the backfill thread; the replies are written into a small MCAP
file and ingested with :func:`backend.ingest.pipeline.ingest_file` (``source='live'``), so
backfill obeys exactly the same checks and overlap rule as an upload.
"""

from __future__ import annotations

import logging
import threading
import uuid
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy.engine import Engine

from twin.telemetry.keyspace import history_selector
from twin.telemetry.schema import decode_batch
from twin.telemetry.writer import TelemetryWriter

from ...archive.store import ObjectStore
from ...errors import UnknownFacility
from ..errors import IngestError
from ..pipeline import IngestPolicy, ingest_file
from .records import Gap, ZoneInfo
from .stats import LiveStats

log = logging.getLogger("backend.ingest.live")


class Backfill:
    """The backfill job of :class:`backend.ingest.live.ingest.LiveIngest` (a mixin: the state below
    is set up by ``LiveIngest.__init__``)."""

    engine: Engine
    store: ObjectStore
    spool: Path
    policy: IngestPolicy
    history_timeout_s: float
    stats: LiveStats
    _session: Any
    _zones: dict[tuple[str, str], ZoneInfo]
    _backfill_q: deque[Gap]
    _backfill_busy: threading.Event
    _stop: threading.Event

    def _backfiller(self) -> None:
        while not self._stop.is_set() or self._backfill_q:
            if not self._backfill_q:
                self._stop.wait(0.05)
                continue
            self._backfill_busy.set()
            try:
                fac, zone, start, end = self._backfill_q.popleft()
                self.backfill(fac, zone, start_ns=start, end_ns=end)
            except Exception:
                log.exception("live ingest: backfill failed")
            finally:
                self._backfill_busy.clear()

    def backfill(self, facility_id: str, zone_id: str, *, start_ns: int, end_ns: int) -> int:
        """Query the edge's history for ``start_ns <= t < end_ns`` and ingest it; returns samples rolled up."""
        import zenoh

        if self._session is None or end_ns <= start_ns:
            return 0
        sel = history_selector(facility_id, zone=zone_id, start_ns=start_ns, end_ns=end_ns)
        msgs: list[bytes] = []
        for r in self._session.get(sel, consolidation=zenoh.ConsolidationMode.NONE, timeout=self.history_timeout_s):
            if r.ok is not None:
                msgs.append(r.ok.payload.to_bytes())
            else:
                log.warning("live ingest: history %s: %s", sel, r.err.payload.to_string())
        if not msgs:
            log.info("live ingest: history %s returned nothing", sel)
            return 0
        info = self._zones.get((facility_id, zone_id))
        if info is None:
            return 0
        b = decode_batch(msgs)
        o = np.argsort(b.t_ns, kind="stable")
        t = b.t_ns[o]
        keep = np.concatenate(([True], np.diff(t) > 0)) & (t >= start_ns) & (t < end_ns)
        t, v, q = t[keep], b.values[o][keep], b.quality[o][keep]
        if t.size == 0 or v.shape[1] != len(info.points):
            return 0
        path = self.spool / f"backfill_{facility_id}_{zone_id}_{int(t[0])}_{uuid.uuid4().hex[:8]}.mcap"
        with TelemetryWriter(path, facility_id=facility_id, fleet="", seed=0, generator_version="live-backfill") as w:
            w.add_zone(zone_id, info.points, first_sequence=int(b.sequence[o][keep][0]))
            w.write_block(zone_id, t, v, quality=q)
        try:
            res = ingest_file(path, engine=self.engine, store=self.store, source="live",
                              original_name=f"backfill/{facility_id}/{zone_id}/{int(t[0])}.mcap", policy=self.policy)
        except (IngestError, UnknownFacility):
            log.exception("live ingest: backfill file of %s/%s rejected", facility_id, zone_id)
            return 0
        finally:
            path.unlink(missing_ok=True)
        n = int(t.size) - res.overlap_samples_skipped
        self.stats.backfilled += n
        log.info("live ingest: backfilled %d samples of %s/%s (%s)", n, facility_id, zone_id, sel)
        return n


