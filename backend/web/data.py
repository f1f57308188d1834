"""What the pages need from the database besides the public API: the time window a page shows,
the rollup resolution for it, and zone climate series (T, RH, VPD, CO2) aligned on one time axis.

The pages read KPIs, rankings, alarms and the catalogue from ``/api/v1``. Two page-data routes
live here because the API has no answer for them: ``GET /ui/data/zones/{zone_id}/climate`` and
``GET /ui/data/facilities/{facility_id}/trend``. Both read rollups only (never raw samples), at
the resolution :func:`resolution_for` picks for the window, so a year costs 8 760 buckets per
series; VPD is computed here with :func:`twin.psychro.vpd_air_kpa` (one formula for the project,
not a second copy in JavaScript). Errors answer ``{"detail", "error"}`` like the API.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from typing import Annotated

import numpy as np
import sqlalchemy as sa
from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse
from sqlalchemy.engine import Connection

from twin.psychro import vpd_air_kpa

from ..api.deps import EngineDep, id_in_range
from ..db.models import Facility, Point, Zone
from ..db.models_ingest import ZoneCoverage
from ..ingest.query import PointRef, read_rollups

router = APIRouter(prefix="/ui/data", include_in_schema=False)

#: (resolution, longest window it is used for [s]): 1-minute rollups up to 2 days (2 880 buckets),
#: 15-minute up to 31 days (2 976), hourly beyond (8 784 for a leap year).
RESOLUTION_LIMITS: tuple[tuple[str, int], ...] = (("1m", 2 * 86_400), ("15m", 31 * 86_400))

#: Days a page shows when no window is given: the last week of stored data.
DEFAULT_DAYS = 7

#: Longest window a page accepts [days] (ten years of hourly buckets).
MAX_DAYS = 3_660

#: Quantities the climate plots show, with their label and the unit shown for each stored unit.
CLIMATE = (("air_t", "Air temperature"), ("air_rh", "Relative humidity"), ("vpd", "VPD"), ("co2", "CO₂"))
UNIT_LABELS = {"degC": "°C", "pct": "%", "%": "%", "ppm": "ppm", "kPa": "kPa"}


class BadPageQuery(ValueError):
    """A page's query parameter that cannot be used; the message names the field, what was
    expected and what was found."""


def resolution_for(span_s: float) -> str:
    """The rollup resolution for a window of ``span_s`` seconds (:data:`RESOLUTION_LIMITS`)."""
    for res, limit in RESOLUTION_LIMITS:
        if span_s <= limit:
            return res
    return "1h"


def _iso(dt: datetime) -> str:
    return dt.astimezone(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def parse_time(field: str, text: str) -> datetime:
    """``text`` as an aware UTC date-time (ISO 8601; no offset means UTC)."""
    try:
        dt = datetime.fromisoformat(text.strip())
    except ValueError:
        raise BadPageQuery(f"{field}: expected an ISO 8601 date-time such as 2025-06-01T00:00Z, found {text!r}") from None
    return dt.replace(tzinfo=timezone.utc) if dt.tzinfo is None else dt.astimezone(timezone.utc)


@dataclass(frozen=True)
class Window:
    """The window a page shows. ``start_param``/``end_param`` are what the page passes to the API:
    the user's own text when given (so the API judges it), else whole-minute ISO strings."""

    start: datetime
    end: datetime
    start_param: str
    end_param: str
    resolution: str
    defaulted: bool

    @property
    def span_s(self) -> float:
        return (self.end - self.start).total_seconds()

    def form_value(self, which: str) -> str:
        """``start``/``end`` as a ``datetime-local`` input's value (UTC, minutes)."""
        return (self.start if which == "start" else self.end).strftime("%Y-%m-%dT%H:%M")


def data_range(conn: Connection, facility_id: str | None = None) -> tuple[datetime, datetime] | None:
    """First and last covered instant of stored telemetry (of one facility, or all)."""
    q = sa.select(sa.func.min(ZoneCoverage.start_ns), sa.func.max(ZoneCoverage.end_ns))
    if facility_id is not None:
        q = q.join(Zone, Zone.id == ZoneCoverage.zone_id).where(Zone.facility_id == facility_id)
    lo, hi = conn.execute(q).one()
    if lo is None:
        return None
    return (datetime.fromtimestamp(int(lo) / 1e9, tz=timezone.utc), datetime.fromtimestamp(int(hi) / 1e9, tz=timezone.utc))


def page_window(conn: Connection, start: str | None, end: str | None, *, facility_id: str | None = None,
                now: datetime | None = None) -> Window:
    """The window of a page's ``start``/``end`` parameters; a missing bound defaults to the last
    :data:`DEFAULT_DAYS` days of stored data (whole minutes, from the first stored minute when
    there is less; the end is the end of the minute of the last covered instant; with no data,
    the week before ``now``)."""
    start = start or None
    end = end or None
    s = None if start is None else parse_time("start", start)
    e = None if end is None else parse_time("end", end)
    if e is None:
        rng = data_range(conn, facility_id)
        ref = rng[1] if rng is not None else (now or datetime.now(timezone.utc))
        # the end of the minute holding the last covered instant: its bucket is shown
        e = ref.replace(second=0, microsecond=0) + timedelta(minutes=1)
        if s is not None and e <= s:
            e = s + timedelta(days=DEFAULT_DAYS)
    if s is None:
        s = e - timedelta(days=DEFAULT_DAYS)
        rng = data_range(conn, facility_id)
        if rng is not None and rng[0] > s and rng[0] < e:
            s = rng[0].replace(second=0, microsecond=0)
    if e <= s:
        raise BadPageQuery(f"end: expected a time after start {_iso(s)}, found {_iso(e)}")
    if (e - s).total_seconds() > MAX_DAYS * 86_400:
        raise BadPageQuery(f"window: expected at most {MAX_DAYS} days, found {(e - s).total_seconds() / 86_400:.0f} days")
    return Window(start=s, end=e, start_param=start if start is not None else _iso(s),
                  end_param=end if end is not None else _iso(e), resolution=resolution_for((e - s).total_seconds()),
                  defaulted=start is None and end is None)


# ----------------------------------------------------------------------------- climate series


def _ns(dt: datetime) -> int:
    return int(round(dt.timestamp())) * 10**9


def _mean_series(conn: Connection, points: list[PointRef], resolution: str, s_ns: int, e_ns: int
                 ) -> dict[int, float] | None:
    """Bucket start [ns] -> mean over ``points`` of their bucket means; None without points."""
    if not points:
        return None
    acc: dict[int, list[float]] = {}
    for p in points:
        cols = read_rollups(conn, p, resolution=resolution, start_ns=s_ns, end_ns=e_ns)  # type: ignore[arg-type]
        for t, v in zip(cols["t_ns"].tolist(), cols["mean"].tolist()):
            if v == v:
                acc.setdefault(t, []).append(v)
    return {t: sum(v) / len(v) for t, v in acc.items()}


def zone_climate(conn: Connection, zone, *, resolution: str, start_ns: int, end_ns: int) -> dict:
    """Zone-mean T [°C], RH [%] and CO2 [ppm] (mean over the zone's points of each quantity) and
    VPD [kPa] from the mean T and RH of each bucket, on the union of their bucket times [s].
    ``zone``: a row with the zone's ``id``, ``key`` and ``facility_id``."""
    pts = conn.execute(sa.select(Point.id, Point.name, Point.quantity, Point.unit, Point.index)
                       .where(Point.zone_id == zone.id).order_by(Point.index)).all()
    by_q: dict[str, list[PointRef]] = {}
    units: dict[str, str] = {}
    for p in pts:
        if p.quantity in ("air_t", "air_rh", "co2"):
            by_q.setdefault(p.quantity, []).append(PointRef(point_id=p.id, zone_id=zone.id,
                                                            facility_id=zone.facility_id, zone_key=zone.key,
                                                            name=p.name, unit=p.unit, quantity=p.quantity,
                                                            index=p.index))
            units.setdefault(p.quantity, p.unit)
    means = {q: _mean_series(conn, by_q.get(q, []), resolution, start_ns, end_ns) for q in ("air_t", "air_rh", "co2")}
    t_all = sorted(set().union(*[m.keys() for m in means.values() if m]))
    t = np.array(t_all, dtype=np.int64)

    def col(q: str) -> np.ndarray:
        m = means[q]
        return np.array([m.get(x, np.nan) for x in t_all], dtype=np.float64) if m else np.full(t.size, np.nan)

    air_t, air_rh = col("air_t"), col("air_rh")
    ok = (air_t >= -40) & (air_t <= 60) & (air_rh >= 0) & (air_rh <= 100)
    vpd = np.full(t.size, np.nan)
    if ok.any():
        vpd[ok] = vpd_air_kpa(air_t[ok], air_rh[ok])
    values = {"air_t": air_t, "air_rh": air_rh, "vpd": vpd, "co2": col("co2")}
    units["vpd"] = "kPa"
    return {"t": (t // 10**9).tolist(), "values": values, "units": units,
            "points": {q: [p.name for p in by_q.get(q, [])] for q in ("air_t", "air_rh", "co2")}}


def _json(v: np.ndarray) -> list:
    return [None if x != x else round(x, 4) for x in v.tolist()]


def _error(status: int, detail: str, error: str) -> JSONResponse:
    return JSONResponse({"detail": detail, "error": error}, status_code=status)


def _series_doc(clim: dict) -> list[dict]:
    return [{"key": q, "label": label, "unit": UNIT_LABELS.get(clim["units"].get(q, ""), clim["units"].get(q, "")),
             "values": _json(clim["values"][q])} for q, label in CLIMATE]


_ZONE_COLS = sa.select(Zone.id, Zone.key, Zone.name, Zone.facility_id)

Start = Annotated[str | None, Query(description="window start, ISO 8601 (default: a week before end)")]
End = Annotated[str | None, Query(description="window end, ISO 8601 (default: the end of stored data)")]


@router.get("/zones/{zone_id}/climate")
def get_zone_climate(zone_id: int, engine: EngineDep, start: Start = None, end: End = None) -> JSONResponse:
    """Zone-mean T, RH, VPD and CO2 of the window at the resolution the window calls for."""
    with engine.connect() as conn:
        zone = (conn.execute(_ZONE_COLS.where(Zone.id == zone_id)).first() if id_in_range(zone_id) else None)
        if zone is None:
            return _error(404, f"unknown zone id {zone_id}", "NotFound")
        try:
            w = page_window(conn, start, end, facility_id=zone.facility_id)
        except BadPageQuery as exc:
            return _error(422, str(exc), "BadPageQuery")
        clim = zone_climate(conn, zone, resolution=w.resolution, start_ns=_ns(w.start), end_ns=_ns(w.end))
    return JSONResponse({"zone": {"id": zone.id, "key": zone.key, "name": zone.name, "facility_id": zone.facility_id},
                         "resolution": w.resolution, "start": _iso(w.start), "end": _iso(w.end), "t": clim["t"],
                         "points": clim["points"], "series": _series_doc(clim)})


@router.get("/facilities/{facility_id}/trend")
def get_facility_trend(facility_id: str, engine: EngineDep, start: Start = None, end: End = None) -> JSONResponse:
    """Facility trend: the mean over its zones of each zone's climate series (T, RH, VPD, CO2)."""
    with engine.connect() as conn:
        if conn.execute(sa.select(Facility.id).where(Facility.id == facility_id)).scalar() is None:
            return _error(404, f"unknown facility {facility_id!r}", "NotFound")
        try:
            w = page_window(conn, start, end, facility_id=facility_id)
        except BadPageQuery as exc:
            return _error(422, str(exc), "BadPageQuery")
        zones = conn.execute(_ZONE_COLS.where(Zone.facility_id == facility_id).order_by(Zone.key)).all()
        clims = [zone_climate(conn, z, resolution=w.resolution, start_ns=_ns(w.start), end_ns=_ns(w.end)) for z in zones]
    t_all = sorted(set().union(*[c["t"] for c in clims])) if clims else []
    values, units = {}, {}
    for q, _label in CLIMATE:
        stack = np.full((len(clims), len(t_all)), np.nan)
        pos = {x: i for i, x in enumerate(t_all)}
        for k, c in enumerate(clims):
            idx = np.array([pos[x] for x in c["t"]], dtype=np.int64)
            if idx.size:
                stack[k, idx] = c["values"][q]
            units.setdefault(q, c["units"].get(q))
        with np.errstate(all="ignore"):
            n = np.sum(~np.isnan(stack), axis=0)
            s = np.nansum(stack, axis=0)
            values[q] = np.where(n > 0, s / np.maximum(n, 1), np.nan)
    units["vpd"] = "kPa"
    clim = {"t": t_all, "values": values, "units": {k: v for k, v in units.items() if v}}
    return JSONResponse({"facility_id": facility_id, "zones": len(zones), "zone_keys": [z.key for z in zones],
                         "resolution": w.resolution,
                         "start": _iso(w.start), "end": _iso(w.end), "t": t_all, "series": _series_doc(clim)})
