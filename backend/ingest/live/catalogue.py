"""Catalogue look-ups of the live ingest: the registered zones and points a flush checks messages against."""

from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.engine import Connection

from twin.telemetry.schema import PointInfo

from .records import ZoneInfo


def zone_catalogues(conn: Connection, zone_ids: list[int]) -> list[tuple[int, str, list[tuple[int, PointInfo]]]]:
    """``(zone id, zone key, [(point id, PointInfo)] in column order)`` of registered zones."""
    rows = conn.execute(sa.text(  # one row of arrays per zone, not one row object per point
        "SELECT z.id, z.key, array_agg(p.id ORDER BY p.index), array_agg(p.index ORDER BY p.index), "
        "array_agg(p.name ORDER BY p.index), array_agg(p.quantity ORDER BY p.index), "
        "array_agg(p.unit ORDER BY p.index), array_agg(p.sensor ORDER BY p.index) "
        "FROM zones z JOIN points p ON p.zone_id = z.id WHERE z.id = ANY(CAST(:z AS int[])) GROUP BY z.id, z.key"),
        {"z": list(zone_ids)}).all()
    return [(zid, key, [(pid, PointInfo(index=i, name=n, quantity=q, unit=u, sensor=sn))
                        for pid, i, n, q, u, sn in zip(ids, idx, names, qty, units, sensors)])
            for zid, key, ids, idx, names, qty, units, sensors in rows]


def zone_info_of(zone_id: int, pts: list[tuple[int, PointInfo]]) -> ZoneInfo | None:
    """The flush's view of a zone's catalogue; None unless its points have the indices 0..n-1."""
    if not pts or [p.index for _, p in pts] != list(range(len(pts))):
        return None
    return ZoneInfo(zone_id, [pid for pid, _ in pts], [p for _, p in pts])
