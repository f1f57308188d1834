"""Telemetry query routes: rollups or raw samples of one point, and coverage/gap reports.

``GET /api/v1/telemetry?point=...&start=...&end=...&resolution=raw|1m|15m|1h&format=json|csv|parquet``

* ``point``: a point id, or ``facility/zone/name``.
* ``start``, ``end``: ISO 8601 date-times (a missing offset means UTC); ``start <= t < end``.
* ``resolution=raw`` reads the archive through each MCAP file's chunk index; the others read the
  rollup tables. Rollup columns: ``t`` (bucket start), ``t_ns``, ``count``, ``mean``, ``std``
  (population), ``min``, ``max``, ``last``, ``last_t_ns``. Raw columns: ``t``, ``t_ns``,
  ``value``, ``quality`` (flag bits, ``docs/telemetry.md``).
* ``run``: a simulated run's id (``GET /api/v1/facilities/{id}/runs``): read the samples an
  accelerated edge declared as that run (``docs/ingest.md``, "Simulated runs") instead of the
  facility's real-time data; ``start``/``end`` are then simulated times, and rollups are computed
  from the run's samples.
* ``format=json`` answers ``{"point": {...}, "resolution", "run", "start", "end", "n", "columns": {name:
  [values]}}`` (NaN as ``null``); ``csv`` one header line then one row per sample or bucket
  (written by ``pyarrow.csv``: bare values, floats in shortest round-trip form, NaN as an empty field);
  ``parquet`` an Apache Parquet file of the same columns.
"""

from __future__ import annotations

import io
from datetime import datetime, timezone
from typing import Annotated, Literal

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pcsv
import pyarrow.parquet as pq
import sqlalchemy as sa
from sqlalchemy.dialects.postgresql import JSONB
from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import Response
from pydantic import BaseModel

from ..db.models import Facility, Zone
from ..db.models_ingest import IngestEvent

try:  # msgspec (pinned in requirements.lock) encodes float columns ~5x faster than the json module
    from msgspec.json import encode as _encode_json
except ImportError:  # pragma: no cover - fallback keeps the route working without it
    import json as _json

    def _encode_json(obj: object) -> bytes:
        return _json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
from ..ingest.query import read_raw, read_rollups, resolve_point, zone_coverage
from ..ingest.sim_runs import list_runs, read_run_raw, read_run_rollups, resolve_run
from .deps import EngineDep, id_in_range
from .ingest import StoreDep

router = APIRouter(prefix="/api/v1", tags=["telemetry"])

MAX_RAW_SPAN_S = 31 * 86_400
"""Longest window a raw query may span [s] (raw answers grow with the sample rate)."""


def _ns(dt: datetime) -> int:
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    delta = dt - datetime(1970, 1, 1, tzinfo=timezone.utc)
    return (delta.days * 86_400 + delta.seconds) * 10**9 + delta.microseconds * 1000


def _iso(t_ns: np.ndarray) -> list[str]:
    return np.datetime_as_string(t_ns.astype("datetime64[ns]"), unit="ms", timezone="UTC").tolist()


class IntervalPublic(BaseModel):
    start_ns: int
    end_ns: int
    period_ns: int


class GapPublic(BaseModel):
    start_ns: int
    end_ns: int


class CoveragePublic(BaseModel):
    zone_id: int
    start_ns: int
    end_ns: int
    intervals: list[IntervalPublic]
    gaps: list[GapPublic]
    covered_fraction: float


@router.get(
    "/telemetry", summary="Samples or rollups of one point",
    responses={200: {"description": "JSON, CSV or Parquet", "content": {
        "application/json": {}, "text/csv": {}, "application/vnd.apache.parquet": {}}},
        404: {"description": "unknown point"}, 422: {"description": "malformed parameter"}},
)
def get_telemetry(
    engine: EngineDep,
    store: StoreDep,
    point: Annotated[str, Query(description="point id, or facility/zone/name")],
    start: Annotated[datetime, Query(description="window start (inclusive), ISO 8601")],
    end: Annotated[datetime, Query(description="window end (exclusive), ISO 8601")],
    resolution: Annotated[Literal["raw", "1m", "15m", "1h"], Query()] = "1m",
    format: Annotated[Literal["json", "csv", "parquet"], Query()] = "json",
    run: Annotated[str | None, Query(description="a simulated run's id (GET /api/v1/facilities/{id}/runs); "
                                     "default: the facility's real-time data")] = None,
) -> Response:
    if point.isdigit() and not id_in_range(int(point)):
        raise HTTPException(404, detail=f"unknown point {point!r}")
    s_ns, e_ns = _ns(start), _ns(end)
    if e_ns <= s_ns:
        raise HTTPException(422, detail=f"end: expected a time after start {start.isoformat()}, found {end.isoformat()}")
    if resolution == "raw" and e_ns - s_ns > MAX_RAW_SPAN_S * 10**9:
        raise HTTPException(422, detail=f"raw window: expected at most {MAX_RAW_SPAN_S // 86_400} days, found "
                                        f"{(e_ns - s_ns) / 86_400e9:.1f} days; use a rollup resolution")
    with engine.connect() as conn:  # NotFound: 404, BadQuery: 422 (backend.api.errors)
        p = resolve_point(conn, point)
        if run is not None:
            rid = resolve_run(conn, p.facility_id, run)
            if resolution == "raw":
                cols = read_run_raw(conn, rid, p, start_ns=s_ns, end_ns=e_ns)
            else:
                cols = read_run_rollups(conn, rid, p, resolution=resolution, start_ns=s_ns, end_ns=e_ns)
        elif resolution == "raw":
            cols = read_raw(conn, store, p, start_ns=s_ns, end_ns=e_ns)
        else:
            cols = read_rollups(conn, p, resolution=resolution, start_ns=s_ns, end_ns=e_ns)
    n = int(cols["t_ns"].size)
    iso = _iso(cols["t_ns"])
    if format in ("parquet", "csv"):
        table = pa.table({"t": pa.array(cols["t_ns"].astype("datetime64[ns]"), type=pa.timestamp("ns", tz="UTC")),
                          **{k: pa.array(v) for k, v in cols.items()}},
                         metadata={"point": f"{p.facility_id}/{p.zone_key}/{p.name}", "unit": p.unit,
                                   "resolution": resolution})
        buf = io.BytesIO()
        if format == "parquet":
            pq.write_table(table, buf)
            return Response(buf.getvalue(), media_type="application/vnd.apache.parquet",
                            headers={"Content-Disposition": f'attachment; filename="{p.name}-{resolution}.parquet"'})
        pcsv.write_csv(_csv_table(table, iso), buf, _CSV_OPTIONS)
        return Response(buf.getvalue(), media_type="text/csv",
                        headers={"Content-Disposition": f'attachment; filename="{p.name}-{resolution}.csv"'})
    body = {
        "point": {"id": p.point_id, "facility_id": p.facility_id, "zone": p.zone_key, "zone_id": p.zone_id,
                  "name": p.name, "quantity": p.quantity, "unit": p.unit},
        "resolution": resolution, "run": run, "start": start.isoformat(), "end": end.isoformat(), "n": n,
        "columns": {"t": iso, **{k: _json_col(v) for k, v in cols.items()}},
    }
    return Response(_encode_json(body), media_type="application/json")


def _json_col(v: np.ndarray) -> list:
    if v.dtype.kind == "f":
        out = v.astype(np.float64)
        lst = out.tolist()
        if np.isnan(out).any():
            return [None if x != x else x for x in lst]
        return lst
    return v.tolist()


_CSV_OPTIONS = pcsv.WriteOptions(quoting_style="none", quoting_header="none", null_string="", eol="\n")
"""One header line of bare column names, then bare values; a null (NaN) is an empty field."""


def _csv_table(table: pa.Table, iso: list[str]) -> pa.Table:
    """The CSV form of a query's table: ``t`` as ISO 8601 text (ms, ``Z``), float columns as
    float64 (the JSON answer's values, written in their shortest round-trip form) with NaN as
    null."""
    out = table.set_column(0, "t", pa.array(iso, pa.string()))
    for i, f in enumerate(out.schema):
        if pa.types.is_floating(f.type):
            col = pc.cast(out.column(i), pa.float64())
            out = out.set_column(i, f.name, pc.if_else(pc.is_nan(col), pa.scalar(None, pa.float64()), col))
    return out


def _check_window(start: datetime | None, end: datetime | None) -> None:
    """A coverage window must run forwards: ``end`` after ``start`` when both are given."""
    if start is not None and end is not None and _ns(end) <= _ns(start):
        raise HTTPException(422, detail=f"end: expected a time after start {start.isoformat()}, found {end.isoformat()}")


def _forwards(cov: dict) -> dict:
    """A window whose defaulted end (the last covered sample) falls before the given start is
    reversed too: 422, not a coverage of 100 %."""
    if cov["end_ns"] < cov["start_ns"]:
        raise HTTPException(422, detail=(
            f"window of zone {cov['zone_id']}: expected end after start, found start {cov['start_ns']} ns after "
            f"end {cov['end_ns']} ns (a bound not given defaults to the zone's first or last covered sample); "
            "give both start and end"))
    return cov


@router.get("/zones/{zone_id}/coverage", response_model=CoveragePublic, summary="Coverage and gaps of a zone")
def get_zone_coverage(
    zone_id: int,
    engine: EngineDep,
    start: Annotated[datetime | None, Query(description="window start; default: first covered sample")] = None,
    end: Annotated[datetime | None, Query(description="window end; default: last covered sample")] = None,
) -> dict:
    _check_window(start, end)
    if not id_in_range(zone_id):
        raise HTTPException(404, detail=f"unknown zone id {zone_id}")
    with engine.connect() as conn:
        return _forwards(zone_coverage(conn, zone_id, start_ns=None if start is None else _ns(start),
                                       end_ns=None if end is None else _ns(end)))


@router.get("/facilities/{facility_id}/coverage", response_model=list[CoveragePublic],
            summary="Coverage and gaps of every zone of a facility")
def get_facility_coverage(
    facility_id: str,
    engine: EngineDep,
    start: Annotated[datetime | None, Query(description="window start; default: per zone, first covered sample")] = None,
    end: Annotated[datetime | None, Query(description="window end; default: per zone, last covered sample")] = None,
) -> list[dict]:
    _check_window(start, end)
    with engine.connect() as conn:
        if conn.execute(sa.select(Facility.id).where(Facility.id == facility_id)).scalar() is None:
            raise HTTPException(404, detail=f"unknown facility {facility_id!r}")
        zones = conn.execute(sa.select(Zone.id).where(Zone.facility_id == facility_id).order_by(Zone.key)).scalars().all()
        return [_forwards(zone_coverage(conn, z, start_ns=None if start is None else _ns(start),
                                        end_ns=None if end is None else _ns(end))) for z in zones]


class SimRunPublic(BaseModel):
    run: str
    facility_id: str
    speed: float
    sim_epoch_ns: int
    wall_epoch_ns: int
    start_ns: int | None
    end_ns: int | None
    n_samples: int
    first_seen_at: datetime
    last_seen_at: datetime


@router.get("/facilities/{facility_id}/runs", response_model=list[SimRunPublic],
            summary="Simulated runs of a facility (accelerated edges, stored apart from real time)")
def get_facility_runs(facility_id: str, engine: EngineDep) -> list[dict]:
    with engine.connect() as conn:
        return list_runs(conn, facility_id)


class EventPublic(BaseModel):
    id: int
    object_id: int
    zone_id: int | None
    point_id: int | None
    kind: str
    code: str
    start_ns: int
    end_ns: int
    sample_count: int | None
    detail: dict


@router.get("/zones/{zone_id}/events", response_model=list[EventPublic],
            summary="Fault labels and data-quality findings of a zone")
def get_zone_events(
    zone_id: int,
    engine: EngineDep,
    kind: Annotated[Literal["fault", "quality"] | None, Query()] = None,
    start: Annotated[datetime | None, Query(description="events ending at or after this time")] = None,
    end: Annotated[datetime | None, Query(description="events starting before this time")] = None,
) -> list[dict]:
    with engine.connect() as conn:
        if conn.execute(sa.select(Zone.id).where(Zone.id == zone_id)).scalar() is None:
            raise HTTPException(404, detail=f"unknown zone id {zone_id}")
        q = sa.select(IngestEvent).where(IngestEvent.zone_id == zone_id)
        if kind is not None:
            q = q.where(IngestEvent.kind == kind)
        if start is not None:
            q = q.where(IngestEvent.end_ns >= _ns(start))
        if end is not None:
            q = q.where(IngestEvent.start_ns < _ns(end))
        rows = conn.execute(q.order_by(IngestEvent.start_ns, IngestEvent.id)).all()
    return [dict(id=r.id, object_id=r.object_id, zone_id=r.zone_id, point_id=r.point_id, kind=r.kind, code=r.code,
                 start_ns=r.start_ns, end_ns=r.end_ns, sample_count=r.sample_count, detail=r.detail) for r in rows]


class FacilityEventPublic(EventPublic):
    facility_id: str | None
    zone_key: str | None
    point_name: str | None
    source: Literal["sender", "server", "label"]
    start: str
    end: str


@router.get("/facilities/{facility_id}/events", response_model=list[FacilityEventPublic],
            summary="Fault labels and data-quality events of a facility",
            responses={404: {"description": "unknown facility or zone"}, 422: {"description": "malformed parameter"}})
def get_facility_events(
    facility_id: str,
    engine: EngineDep,
    kind: Annotated[Literal["fault", "quality"] | None, Query(description="fault labels or data-quality events")] = None,
    code: Annotated[str | None, Query(max_length=64, description="e.g. stuck, out_of_range, stale, gap, spike")] = None,
    source: Annotated[Literal["sender", "server", "label"] | None, Query(
        description="quality events flagged by the sender, found by the server's checks, or fault labels")] = None,
    zone: Annotated[str | None, Query(max_length=64, description="zone key")] = None,
    point: Annotated[str | None, Query(max_length=64, description="point name, e.g. air_t_1")] = None,
    start: Annotated[datetime | None, Query(description="events ending at or after this time")] = None,
    end: Annotated[datetime | None, Query(description="events starting before this time")] = None,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1_000,
) -> list[dict]:
    """Events of the facility in time order: ``source`` is ``label`` for fault labels (kind
    ``fault``), ``sender`` for quality flags the sender set, ``server`` for the ingest's own
    checks (``docs/ingest.md``, "Data quality"), whose ``detail`` holds the thresholds used."""
    from ..db.models import Point

    if start is not None and end is not None and _ns(end) <= _ns(start):
        raise HTTPException(422, detail=f"end: expected a time after start {start.isoformat()}, found {end.isoformat()}")
    with engine.connect() as conn:
        if conn.execute(sa.select(Facility.id).where(Facility.id == facility_id)).scalar() is None:
            raise HTTPException(404, detail=f"unknown facility {facility_id!r}")
        q = (sa.select(*IngestEvent.__table__.c, Zone.key.label("zone_key"), Point.name.label("point_name"))
             .outerjoin(Zone, Zone.id == IngestEvent.zone_id).outerjoin(Point, Point.id == IngestEvent.point_id)
             .where(IngestEvent.facility_id == facility_id))
        if zone is not None:
            if conn.execute(sa.select(Zone.id).where(Zone.facility_id == facility_id, Zone.key == zone)).scalar() is None:
                raise HTTPException(404, detail=f"unknown zone {zone!r} of facility {facility_id!r}")
            q = q.where(Zone.key == zone)
        if point is not None:
            q = q.where(Point.name == point)
        if kind is not None:
            q = q.where(IngestEvent.kind == kind)
        if code is not None:
            q = q.where(IngestEvent.code == code)
        src = sa.cast(IngestEvent.detail, JSONB)["source"].astext
        if source == "label":
            q = q.where(IngestEvent.kind == "fault")
        elif source == "server":
            q = q.where(IngestEvent.kind == "quality", src == "server")
        elif source == "sender":
            q = q.where(IngestEvent.kind == "quality", src.is_(None))
        if start is not None:
            q = q.where(IngestEvent.end_ns >= _ns(start))
        if end is not None:
            q = q.where(IngestEvent.start_ns < _ns(end))
        rows = conn.execute(q.order_by(IngestEvent.start_ns, IngestEvent.id).limit(limit)).all()
    if not rows:
        return []
    iso_s = _iso(np.array([r.start_ns for r in rows], np.int64))
    iso_e = _iso(np.array([r.end_ns for r in rows], np.int64))
    out = []
    for e, s_iso, e_iso in zip(rows, iso_s, iso_e):
        det = e.detail or {}
        out.append(dict(id=e.id, object_id=e.object_id, facility_id=e.facility_id, zone_id=e.zone_id,
                        zone_key=e.zone_key, point_id=e.point_id, point_name=e.point_name, kind=e.kind, code=e.code,
                        source="label" if e.kind == "fault" else ("server" if det.get("source") == "server" else "sender"),
                        start_ns=e.start_ns, end_ns=e.end_ns, start=s_iso, end=e_iso, sample_count=e.sample_count,
                        detail=det))
    return out
