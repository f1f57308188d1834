"""Fold: committed ``live_samples`` rows into the rollups, then the alarm rules on the result.

Rows are claimed with ``FOR UPDATE SKIP LOCKED``, marked ``folded`` and rolled up in one
transaction, so each sample is rolled up exactly once even with several ingest workers; folded
rows of closed segments are deleted.
"""

from __future__ import annotations

import logging

import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine

from ..rollup import RollupStage
from .records import ZoneInfo, unpack_rows
from .stats import LiveStats

log = logging.getLogger("backend.ingest.live")


class Fold:
    """The fold job of :class:`backend.ingest.live.ingest.LiveIngest` (a mixin: the state below is
    set up by ``LiveIngest.__init__``)."""

    engine: Engine
    stats: LiveStats
    _zones: dict[tuple[str, str], ZoneInfo]

    def _point_ids(self, conn: Connection, zone_ids: list[int]) -> dict[int, list[int]]:
        """Point ids in column order of each zone (the flush's catalogue, else one query)."""
        known = {info.zone_id: info.point_ids for info in list(self._zones.values())}
        out = {z: known[z] for z in zone_ids if z in known}
        missing = [z for z in zone_ids if z not in out]
        if missing:
            out.update(conn.execute(sa.text(
                "SELECT zone_id, array_agg(id ORDER BY index) FROM points WHERE zone_id = ANY(CAST(:z AS int[])) "
                "GROUP BY zone_id"), {"z": missing}).all())
        return out

    def fold(self, *, max_rows: int = 50_000) -> int:
        """Roll up committed, unfolded ``live_samples`` rows (any worker's); returns the samples folded.

        Rows are claimed ``max_rows`` at a time in (zone, id) order, so one transaction takes all
        of a zone's pending rows and writes each of its points' open buckets once: claimed in id
        (time) order, every slice would span every zone and upsert every point's 1-minute,
        15-minute and 1-hour rows again (3× the rows of a 30 s fold of 900 zones)."""
        from ...alarms import evaluate_alarms

        total = 0
        while True:
            with self.engine.connect() as conn, conn.begin():
                rows = conn.execute(sa.text(
                    "UPDATE live_samples SET folded = true WHERE id IN (SELECT id FROM live_samples WHERE NOT folded "
                    "ORDER BY zone_id, id LIMIT :lim FOR UPDATE SKIP LOCKED) "
                    "RETURNING zone_id, n_samples, n_points, t_ns, seq, vals, quality"), {"lim": max_rows}).all()
                if rows:
                    per_zone = unpack_rows(rows)
                    cats = self._point_ids(conn, list(per_zone))
                    stage = RollupStage(conn)
                    batches, mapping = [], {}
                    for ch, (zid, (t, _seq, v, _q)) in enumerate(per_zone.items()):
                        batches.append((t, v, ch))
                        mapping[ch] = cats[zid]
                    stage.add_many(batches)
                    stage.map_points_many(mapping)
                    stage.merge(unique=True)
                conn.execute(sa.text(
                    "DELETE FROM live_samples s USING archive_objects o WHERE s.folded AND o.id = s.object_id "
                    "AND o.state = 'closed'"))
            if not rows:
                break
            n = sum(int(t.size) for t, *_ in per_zone.values())
            total += n
            self.stats.folded_samples += n
            try:
                with self.engine.begin() as conn:
                    evaluate_alarms(conn, zone_ids=list(per_zone), start_ns=min(int(t[0]) for t, *_ in per_zone.values()),
                                    end_ns=max(int(t[-1]) for t, *_ in per_zone.values()))
            except Exception:
                log.exception("live ingest: alarm evaluation after a fold failed; run `canopy alarm evaluate`")
            if len(rows) < max_rows:
                break
        self.stats.folds += 1
        return total

