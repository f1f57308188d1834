"""Facility-wide telemetry in one response: every zone point's series, its catalogue and alarms.

``GET /api/v1/facilities/{facility_id}/frames?start=&end=&resolution=auto|raw|1m|15m|1h&max_buckets=&run=&format=parquet|json``

What a viewer loads (``viewer.client.fetch_frames``): one request instead of one per point. The
series are read by the same query functions as ``GET /api/v1/telemetry``
(:mod:`backend.ingest.query`, :mod:`backend.ingest.sim_runs`): rollups from the rollup tables (one
query for all the facility's points), raw samples from the archive through each MCAP file's chunk
index (each zone's chunks decoded once for all its points).

* ``resolution=auto`` (the default) picks the finest rollup (``1m``, ``15m``, ``1h``) whose bucket
  count over the window is at most ``max_buckets`` (default 2000), else ``1h``: a day loads at 1 min,
  ten days at 15 min, a month or a year at 1 h. ``raw`` is never chosen automatically; asked for, it is limited
  to :data:`MAX_FACILITY_RAW_SPAN_S` (a whole facility's points at 1 Hz grow fast).
* The table is long: one row per (point, time) with ``point`` (the row of the catalogue), ``t_ns``
  (sample time or bucket start [ns since the Unix epoch]), ``value`` (the sample, or the bucket's
  mean) and ``count`` (samples in the bucket; rollups) or ``quality`` (flag bits; raw). Rows are in
  catalogue order, then time order.
* The catalogue (``points``: ``index, point_id, zone, point, quantity, unit``), the zones, the
  resolution used and the alarms overlapping the window (both sources, oldest first:
  ``start_ns, end_ns, zone, category, severity, state, source, message``) come in the Parquet
  file's key-value metadata under ``canopy.frames`` (JSON), or beside ``columns`` in the JSON answer.

Errors: unknown facility 404; ``end`` not after ``start``, a raw window beyond the limit or a
malformed run id 422 naming the parameter, the limit and the value found.
"""

from __future__ import annotations

import io
import json
from datetime import datetime
from typing import Annotated, Literal

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import sqlalchemy as sa
from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import Response

from .. import alarms as al
from ..db.models import Facility, Point, Zone
from ..db.models_ingest import RESOLUTIONS
from ..ingest.query import PointRef, read_rollups_many, read_zone_raw
from ..ingest.sim_runs import read_run_raw, read_run_rollups, resolve_run
from .deps import EngineDep
from .ingest import StoreDep
from .telemetry import _encode_json, _json_col, _ns

router = APIRouter(prefix="/api/v1", tags=["telemetry"])

MAX_FACILITY_RAW_SPAN_S = 86_400
"""Longest window of a facility-wide raw read [s]: one day (a 30-zone facility's 1,266 points at
1 Hz are 109 M values a day); longer windows read rollups."""
DEFAULT_MAX_BUCKETS = 2000
"""Bucket budget of ``resolution=auto`` (a plot a couple of thousand pixels wide)."""
METADATA_KEY = b"canopy.frames"
"""Parquet key-value metadata key of the catalogue, zones, resolution and alarms (JSON)."""

_ROLLUPS = ("1m", "15m", "1h")


def pick_resolution(span_ns: int, max_buckets: int) -> str:
    """The finest rollup whose bucket count over ``span_ns`` is at most ``max_buckets`` (``1h``
    when none is)."""
    for r in _ROLLUPS:
        if -(-span_ns // (RESOLUTIONS[r] * 10**9)) <= max_buckets:
            return r
    return "1h"


def _alarm_marks(conn, facility_id: str, s_ns: int, e_ns: int) -> list[dict]:
    rows = al.list_alarms(conn, facility_id=facility_id, start_ns=s_ns, end_ns=e_ns, limit=10_000)
    out = []
    for a in reversed(rows):  # list_alarms is newest first
        if a["source"] == "anomaly":
            msg = a.get("explanation") or f"anomaly ({a.get('detector')}) score {a.get('score')}"
        else:
            msg = (f"{a['point']}: 1-min mean beyond the {a['limit_crossed']} limit {a['limit_value']} {a['unit']}"
                   f" (peak {a['peak']}), rule {a['rule_name']!r}")
        out.append({"start_ns": int(a["start_ns"]), "end_ns": None if a["end_ns"] is None else int(a["end_ns"]),
                    "zone": a["zone_key"], "category": a.get("category") or f"threshold:{a.get('quantity')}",
                    "severity": a["severity"], "state": a["state"], "source": a["source"], "message": msg})
    return out


@router.get(
    "/facilities/{facility_id}/frames", summary="Every zone point's series of a facility, with catalogue and alarms",
    responses={200: {"description": "Parquet (long table, metadata 'canopy.frames') or JSON", "content": {
        "application/vnd.apache.parquet": {}, "application/json": {}}},
        404: {"description": "unknown facility or run"}, 422: {"description": "malformed parameter"}},
)
def get_facility_frames(
    facility_id: str,
    engine: EngineDep,
    store: StoreDep,
    start: Annotated[datetime, Query(description="window start (inclusive), ISO 8601")],
    end: Annotated[datetime, Query(description="window end (exclusive), ISO 8601")],
    resolution: Annotated[Literal["auto", "raw", "1m", "15m", "1h"], Query(
        description="auto: the finest rollup with at most max_buckets buckets")] = "auto",
    max_buckets: Annotated[int, Query(ge=10, le=1_000_000, description="bucket budget of resolution=auto")] = (
        DEFAULT_MAX_BUCKETS),
    run: Annotated[str | None, Query(description="a simulated run's id (GET /api/v1/facilities/{id}/runs); "
                                     "default: the facility's real-time data")] = None,
    format: Annotated[Literal["parquet", "json"], Query()] = "parquet",
) -> Response:
    s_ns, e_ns = _ns(start), _ns(end)
    if e_ns <= s_ns:
        raise HTTPException(422, detail=f"end: expected a time after start {start.isoformat()}, found {end.isoformat()}")
    res = pick_resolution(e_ns - s_ns, max_buckets) if resolution == "auto" else resolution
    if res == "raw" and e_ns - s_ns > MAX_FACILITY_RAW_SPAN_S * 10**9:
        raise HTTPException(422, detail=(
            f"raw window: expected at most {MAX_FACILITY_RAW_SPAN_S / 3600:g} h for a whole facility, found "
            f"{(e_ns - s_ns) / 3600e9:.1f} h; use resolution=auto or a rollup (1m, 15m, 1h)"))
    with engine.connect() as conn:  # NotFound: 404, BadQuery: 422 (backend.api.errors)
        if conn.execute(sa.select(Facility.id).where(Facility.id == facility_id)).scalar() is None:
            raise HTTPException(404, detail=f"unknown facility {facility_id!r}")
        cat = conn.execute(
            sa.select(Point.id, Point.zone_id, Zone.key, Point.name, Point.unit, Point.quantity, Point.index)
            .join(Zone, Zone.id == Point.zone_id).where(Zone.facility_id == facility_id)
            .order_by(Zone.key, Point.index)).all()
        zones = conn.execute(sa.select(Zone.key).where(Zone.facility_id == facility_id)
                             .order_by(Zone.key)).scalars().all()
        refs = [PointRef(pid, zid, facility_id, zkey, name, unit, qty, idx)
                for pid, zid, zkey, name, unit, qty, idx in cat]
        rid = resolve_run(conn, facility_id, run) if run is not None else None
        series = _read(conn, store, refs, res, s_ns, e_ns, rid)
        alarms = _alarm_marks(conn, facility_id, s_ns, e_ns)
    pidx = np.concatenate([np.full(c["t_ns"].size, i, np.uint32) for i, c in enumerate(series)]) if series else (
        np.zeros(0, np.uint32))
    cols: dict[str, np.ndarray] = {"point": pidx}
    extra = "quality" if res == "raw" else "count"
    for name, src, dtype in (("t_ns", "t_ns", np.int64), ("value", "value" if res == "raw" else "mean", np.float64),
                             (extra, extra, np.uint8 if res == "raw" else np.int64)):
        cols[name] = (np.concatenate([c[src] for c in series]).astype(dtype) if series else np.zeros(0, dtype))
    meta = {"facility_id": facility_id, "resolution": res, "requested_resolution": resolution, "run": run,
            "start_ns": s_ns, "end_ns": e_ns, "zones": list(zones),
            "points": [{"index": i, "point_id": r.point_id, "zone": r.zone_key, "point": r.name,
                        "quantity": r.quantity, "unit": r.unit} for i, r in enumerate(refs)],
            "alarms": alarms}
    if format == "json":
        body = {**meta, "n": int(pidx.size), "columns": {k: _json_col(v) for k, v in cols.items()}}
        return Response(_encode_json(body), media_type="application/json")
    table = pa.table({k: pa.array(v) for k, v in cols.items()},
                     metadata={METADATA_KEY: json.dumps(meta, separators=(",", ":")).encode()})
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    return Response(buf.getvalue(), media_type="application/vnd.apache.parquet",
                    headers={"Content-Disposition": f'attachment; filename="{facility_id}-{res}.parquet"'})


def _read(conn, store, refs: list[PointRef], res: str, s_ns: int, e_ns: int, run_id: int | None) -> list[dict]:
    """Each point's columns, in ``refs`` order (``t_ns`` plus ``mean``/``count`` or ``value``/``quality``)."""
    if run_id is not None:
        if res == "raw":
            return [read_run_raw(conn, run_id, r, start_ns=s_ns, end_ns=e_ns) for r in refs]
        return [read_run_rollups(conn, run_id, r, resolution=res, start_ns=s_ns, end_ns=e_ns)  # type: ignore[arg-type]
                for r in refs]
    if res != "raw":
        got = read_rollups_many(conn, [r.point_id for r in refs], resolution=res,  # type: ignore[arg-type]
                                start_ns=s_ns, end_ns=e_ns)
        return [got[r.point_id] for r in refs]
    out: list[dict] = []
    by_zone: dict[int, list[PointRef]] = {}
    for r in refs:
        by_zone.setdefault(r.zone_id, []).append(r)
    cache: dict[int, dict] = {}
    for zid, rs in by_zone.items():
        cache[zid] = read_zone_raw(conn, store, zid, rs[0].zone_key, start_ns=s_ns, end_ns=e_ns,
                                   n_points=max(r.index for r in rs) + 1)
    for r in refs:
        z = cache[r.zone_id]
        out.append({"t_ns": z["t_ns"], "value": z["values"][:, r.index], "quality": z["quality"][:, r.index]})
    return out
