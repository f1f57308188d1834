"""Site benchmarking and fleet priors on stored data: load per-zone minute series from the
rollups, call :mod:`fleet.benchmark` / :mod:`fleet.priors`, return JSON-ready dicts.

What comes from where:

* catalogue (``facilities``, ``zones``, ``points``): kind, climate zone, floor areas, the points
  of quantity ``air_t``/``air_rh``/``power``/``flow`` (also the synthetic names
  ``air_temperature``/``relative_humidity``);
* ``rollup_1m``: minute means ``vsum / n`` of those points in ``[start, end)``;
* ``alarms``: episodes that started in the window, per zone;
* the facility spec (tariff, recipes, crops, equipment, weather station): the ``facility.toml``
  attachment of the facility's archived telemetry files whose SHA-256 is the one the catalogue
  registered (:func:`facility_spec`); a facility without one gets the KPIs that need no spec and
  notes saying which are missing;
* ``zone_coverage``: a zone's first stored sample is the start of its run, from which the recipe
  day is counted (:func:`fleet.benchmark.vpd_targets`).

Errors: :class:`backend.ingest.query.BadQuery` (422) for a bad window or parameter,
:class:`backend.errors.NotFound` (404) for an unknown facility, crop, stage, equipment model or
climate zone.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import re
import threading
import tomllib
from collections.abc import Iterator, Sequence
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import sqlalchemy as sa
from sqlalchemy.engine import Connection
from sqlalchemy.orm import Session

from fleet import benchmark as fb
from fleet import priors as fp
from twin.errors import TwinError
from twin.spec import Facility as FacilitySpec

from .archive.store import ArchiveError, ObjectStore
from .db.models import Facility, Point, Zone
from .db.models_alarms import Alarm
from .db.models_ingest import ArchiveObject, ZoneCoverage
from .errors import NotFound
from .ingest.query import BadQuery

log = logging.getLogger(__name__)

MAX_WINDOW_DAYS = 92
"""Longest window read from the 1-minute rollups [day]: minute series of a quarter (~132,000
minutes per point). The fleet priors stop here; the KPIs (:func:`kpi_window`) read a longer window
from the hourly rollups."""
MAX_KPI_WINDOW_DAYS = 3_660
"""Longest KPI window [day]: ten years of hourly means (87,840 per point), as the pages allow."""
LONG_WINDOW_ROLLUP = ("1h", 3600)
"""Rollup (table suffix, step [s]) the KPIs of a window over :data:`MAX_WINDOW_DAYS` are read from."""
PRIOR_DEFAULT_DAYS = 31
"""Window of the VPD prior when none is given [day]: the last month of stored data."""
T_QUANTITIES = ("air_t", "air_temperature")
RH_QUANTITIES = ("air_rh", "relative_humidity")
UNITS = {"air_t": "degC", "air_temperature": "degC", "air_rh": "%", "relative_humidity": "%",
         "power": "W", "flow": "L/min"}
PID_CACHE_VERSION = 1
"""Bumped when the tuning procedure changes, so cached gains of an older procedure are not served."""


# --------------------------------------------------------------------------------- inputs


def _ns(dt: datetime) -> int:
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    delta = dt - datetime(1970, 1, 1, tzinfo=timezone.utc)
    return (delta.days * 86_400 + delta.seconds) * 10**9 + delta.microseconds * 1000


def window(start: datetime, end: datetime) -> tuple[int, int]:
    """``(start_s, n_minutes)`` of a KPI window; raises :class:`BadQuery` naming what is wrong.
    The window is ``[start, end)``, both on whole minutes (UTC when no offset is given)."""
    s, e = _ns(start), _ns(end)
    if e <= s:
        raise BadQuery(f"window: expected end after start, found start {start.isoformat()} >= end {end.isoformat()}")
    if s % (60 * 10**9) or e % (60 * 10**9):
        raise BadQuery(f"window: expected start and end on whole minutes (the KPIs use 1-minute rollups), "
                       f"found start {start.isoformat()}, end {end.isoformat()}")
    days = (e - s) / 86_400e9
    if days > MAX_WINDOW_DAYS:
        raise BadQuery(f"window: expected at most {MAX_WINDOW_DAYS} days, found {days:.1f} days "
                       f"({start.isoformat()} to {end.isoformat()})")
    return s // 10**9, (e - s) // (60 * 10**9)


def kpi_window(start: datetime, end: datetime) -> tuple[int, int, int, list[str]]:
    """``(start_s, n_steps, step_s, notes)`` of a KPI window ``[start, end)`` (whole minutes, UTC
    when no offset is given): up to :data:`MAX_WINDOW_DAYS` days the minute grid of
    :func:`window`; longer (up to :data:`MAX_KPI_WINDOW_DAYS`) the hourly grid of the ``rollup_1h``
    means, the window widened to whole hours (said in ``notes``). Memory per zone: its points x
    the steps (a year of hours is 8,760 per point)."""
    s, e = _ns(start), _ns(end)
    if e <= s:
        raise BadQuery(f"window: expected end after start, found start {start.isoformat()} >= end {end.isoformat()}")
    days = (e - s) / 86_400e9
    if days <= MAX_WINDOW_DAYS:
        start_s, n = window(start, end)
        return start_s, n, 60, []
    if days > MAX_KPI_WINDOW_DAYS:
        raise BadQuery(f"window: expected at most {MAX_KPI_WINDOW_DAYS} days, found {days:.1f} days "
                       f"({start.isoformat()} to {end.isoformat()})")
    if s % (60 * 10**9) or e % (60 * 10**9):
        raise BadQuery(f"window: expected start and end on whole minutes, found start {start.isoformat()}, "
                       f"end {end.isoformat()}")
    step = LONG_WINDOW_ROLLUP[1]
    s_s, e_s = s // 10**9, e // 10**9
    a, b = s_s - s_s % step, -(-e_s // step) * step
    notes = [f"window: {days:.1f} days is over {MAX_WINDOW_DAYS}, so the KPIs are read from the hourly rollups "
             f"(rollup_{LONG_WINDOW_ROLLUP[0]})"]
    if (a, b) != (s_s, e_s):
        notes.append(f"window: widened to whole hours, {_iso(a)} to {_iso(b)}")
    return a, (b - a) // step, step, notes


_SPEC_LOCK = threading.Lock()
_SPEC_CACHE: dict[str, FacilitySpec] = {}


def facility_spec(conn: Connection, store: ObjectStore | None, fac: Facility) -> tuple[FacilitySpec | None, str | None]:
    """The spec the facility was registered from, read from the ``facility.toml`` attachment of one
    of its archived telemetry files whose SHA-256 equals the catalogue's ``spec_sha256`` (any file's
    spec when the catalogue has no hash). Returns ``(spec, None)`` or ``(None, reason)``."""
    from twin.spec.load import facility_from_dict
    from twin.telemetry.reader import open_telemetry

    key = fac.spec_sha256
    if key is not None and key in _SPEC_CACHE:
        return _SPEC_CACHE[key], None
    if store is None:
        return None, "no archive to read the facility spec from"
    shas = conn.execute(sa.select(ArchiveObject.sha256).where(
        ArchiveObject.facility_id == fac.id, ArchiveObject.kind == "canopy", ArchiveObject.state == "closed")
        .order_by(ArchiveObject.id.desc()).limit(20)).scalars().all()
    for sha in shas:
        try:
            with open_telemetry(store.local_path(sha)) as tf:
                raw = tf.spec_toml
        except (ArchiveError, TwinError, OSError, ValueError) as exc:
            log.warning("facility %s: archive object %s unreadable for its spec: %s", fac.id, sha, exc)
            continue
        if raw is None or (key is not None and hashlib.sha256(raw).hexdigest() != key):
            continue
        try:
            spec = facility_from_dict(tomllib.loads(raw.decode("utf-8")), source=f"{sha}: facility.toml")
        except (TwinError, UnicodeDecodeError, tomllib.TOMLDecodeError, ValueError) as exc:
            log.warning("facility %s: spec attached to %s does not load: %s", fac.id, sha, exc)
            continue
        with _SPEC_LOCK:
            _SPEC_CACHE[hashlib.sha256(raw).hexdigest()] = spec
        return spec, None
    return None, (f"no archived telemetry file of {fac.id!r} carries the spec it was registered from "
                  f"(sha256 {key}); tariff, recipes and the CT wiring are unknown")


def _orm(conn: Connection) -> Session:
    """An ORM session on the caller's connection (reads only; nothing is flushed)."""
    return Session(bind=conn, autoflush=False)


def _facility(conn: Connection, facility_id: str) -> Facility:
    fac = _orm(conn).get(Facility, facility_id)
    if fac is None:
        known = conn.execute(sa.select(Facility.id).order_by(Facility.id)).scalars().all()
        raise NotFound(f"facility: expected a registered facility (one of {known}), found {facility_id!r}")
    return fac


def _normals(spec: FacilitySpec | None):
    from twin.weather.normals import station_normals

    if spec is None or not spec.weather_station:
        return None
    try:
        return station_normals(spec.weather_station)
    except TwinError:
        return None


def _main_crop(spec: FacilitySpec | None) -> str | None:
    if spec is None:
        return None
    area: dict[str, float] = {}
    for z in spec.zones:
        if z.crop is not None:
            area[z.crop.species] = area.get(z.crop.species, 0.0) + z.floor_area_m2
    return max(sorted(area), key=lambda c: area[c]) if area else None


def _minute_matrix(conn: Connection, point_ids: Sequence[int], start_s: int, n: int, table: str = "rollup_1m",
                   step_s: int = 60) -> dict[int, np.ndarray]:
    """Minute (``table``'s step ``step_s``) means per point over the grid (NaN: no row)."""
    out = {p: np.full(n, np.nan) for p in point_ids}
    if not point_ids:
        return out
    rows = conn.execute(sa.text(
        f"SELECT point_id, array_agg(CAST(EXTRACT(EPOCH FROM bucket) AS bigint)), array_agg(vsum / n) FROM {table} "
        "WHERE point_id = ANY(:ids) AND bucket >= :s AND bucket < :e AND n > 0 GROUP BY point_id"),
        {"ids": list(point_ids), "s": datetime.fromtimestamp(start_s, tz=timezone.utc),
         "e": datetime.fromtimestamp(start_s + step_s * n, tz=timezone.utc)}).all()
    for pid, ts, vals in rows:
        idx = (np.asarray(ts, dtype=np.int64) - start_s) // step_s
        out[int(pid)][idx] = np.asarray(vals, dtype=float)
    return out


def _circuits(spec: FacilitySpec) -> dict[str, dict[str, dict[str, float]]]:
    """Per zone key and CT point name, ``{class: share}`` (the twin's wiring)."""
    from twin.physics.facility import params_from_facility
    from twin.sensors.truth import zone_circuits

    p = params_from_facility(spec)
    pts = {z.id: z.sensor_points() for z in spec.zones}
    wiring = zone_circuits(pts, p.params.as_dict(), p.zone_ids)
    out = {}
    for z in spec.zones:
        names = [q.point for q in pts[z.id] if q.quantity == "power"]
        out[z.id] = dict(zip(names, wiring[z.id], strict=True))
    return out


def load_facility_series(conn: Connection, store: ObjectStore | None, fac: Facility, start_s: int, n: int,
                         step_s: int = 60) -> tuple[Iterator[tuple[fb.ZoneSeries, list[str] | None]], dict]:
    """The zones' minute series of the window, one zone at a time (a zone's points in one query,
    so memory holds one zone's series: ~1 MB per point for a 92-day window), with each zone's stage
    names per minute (None without a recipe), and the context (spec, notes). ``step_s`` 3600: ``n``
    hours of the hourly rollups instead (:func:`kpi_window`)."""
    table = "rollup_1m" if step_s == 60 else {900: "rollup_15m", 3600: "rollup_1h"}[step_s]
    spec, reason = facility_spec(conn, store, fac)
    notes = [] if reason is None else [reason]
    zones = _orm(conn).scalars(sa.select(Zone).where(Zone.facility_id == fac.id).order_by(Zone.key)).all()
    pts = conn.execute(sa.select(Point.id, Point.zone_id, Point.name, Point.quantity, Point.unit)
                       .join(Zone, Zone.id == Point.zone_id).where(Zone.facility_id == fac.id)).all()
    wanted = [p for p in pts if p.quantity in UNITS]
    keys = {z.id: z.key for z in zones}
    for p in wanted:
        if p.unit != UNITS[p.quantity]:
            notes.append(f"point {keys[p.zone_id]}/{p.name}: unit {p.unit!r}, expected {UNITS[p.quantity]!r}; left out")
    wanted = [p for p in wanted if p.unit == UNITS[p.quantity]]
    alarms = dict(conn.execute(sa.select(Alarm.zone_id, sa.func.count()).where(
        Alarm.facility_id == fac.id, Alarm.start_ns >= start_s * 10**9, Alarm.start_ns < (start_s + step_s * n) * 10**9)
        .group_by(Alarm.zone_id)).all())
    first = dict(conn.execute(sa.select(ZoneCoverage.zone_id, sa.func.min(ZoneCoverage.start_ns))
                              .where(ZoneCoverage.zone_id.in_([z.id for z in zones])).group_by(ZoneCoverage.zone_id)).all()) if zones else {}
    circuits = {}
    if spec is not None:
        try:
            circuits = _circuits(spec)
        except (TwinError, ValueError) as exc:
            notes.append(f"CT wiring of the spec could not be worked out: {exc}")
    prices = None
    if spec is not None:
        prices = fb.tariff_prices(spec.tariff, start_s=start_s, n_minutes=n, time_zone=spec.location.time_zone,
                                  step_s=step_s)

    def zone_series(z: Zone) -> tuple[fb.ZoneSeries, list[str] | None]:
        mine = [p for p in wanted if p.zone_id == z.id]
        series = _minute_matrix(conn, [p.id for p in mine], start_s, n, table, step_s)

        def mean_of(qs):
            cols = [series[p.id] for p in mine if p.quantity in qs]
            if not cols:
                return np.full(n, np.nan)
            m = np.vstack(cols)
            ok = np.isfinite(m)
            cnt = ok.sum(axis=0)
            return np.where(cnt > 0, np.where(ok, m, 0.0).sum(axis=0) / np.maximum(cnt, 1), np.nan)

        t = mean_of(T_QUANTITIES)
        rh = mean_of(RH_QUANTITIES)
        power = {p.name: series[p.id] for p in mine if p.quantity == "power"}
        flows = [series[p.id] for p in mine if p.quantity == "flow"]
        flow = None
        if flows:
            f = np.vstack(flows)
            flow = np.where(np.isfinite(f).any(axis=0), np.where(np.isfinite(f), f, 0.0).sum(axis=0), np.nan)
        present = np.zeros(n, dtype=bool)
        for p in mine:
            present |= np.isfinite(series[p.id])
        target = names = None
        zspec = None
        if spec is not None:
            try:
                zspec = spec.zone(z.key)
            except KeyError:
                zspec = None
        if zspec is not None and zspec.recipe is not None and z.id in first:
            target, names = fb.vpd_targets(spec.recipes[zspec.recipe], day_at_start=zspec.crop.day_at_start,
                                           cycle_start_s=first[z.id] / 1e9, start_s=start_s, n_minutes=n,
                                           time_zone=spec.location.time_zone, step_s=step_s)
        return fb.ZoneSeries(
            zone=z.key, floor_area_m2=z.floor_area_m2, start_s=start_s, air_t_c=t, rh_pct=rh, power_w=power,
            circuits=circuits.get(z.key, {}), flow_l_min=flow, present=present, vpd_target_kpa=target,
            price_usd_kwh=prices, water_usd_m3=None if spec is None else spec.tariff.water_usd_m3,
            alarms=int(alarms.get(z.id, 0)), step_s=step_s), names

    return (zone_series(z) for z in zones), {"spec": spec, "notes": notes}


# ------------------------------------------------------------------------------------ KPIs

_PUBLIC_ZONE_KEYS = ("zone", "floor_area_m2", "minutes", "minutes_with_data", "downtime", "hvac_kwh_m2",
                     "energy_kwh_m2", "energy_by_class_kwh", "hvac_includes_shared_panel", "energy_cost_usd_m2",
                     "water_l_m2", "vpd_sigma_kpa", "vpd_in_band", "recovery_min", "excursions",
                     "recovery_censored", "alarms", "alarms_per_zone_month")


def _info(fac: Facility, spec: FacilitySpec | None, start_s: int, n: int, step_s: int = 60) -> fb.SiteInfo:
    norm = _normals(spec)
    hdd = cdd = None
    if norm is not None:
        dd = fb.normal_degree_days((norm.t_max_c + norm.t_min_c) / 2.0, start_s=start_s,
                                   end_s=start_s + step_s * n)
        hdd, cdd = dd["hdd"], dd["cdd"]
    return fb.SiteInfo(fac.id, fac.kind, fac.climate_zone, _main_crop(spec), hdd, cdd)


def facility_kpis(conn: Connection, store: ObjectStore | None, fac: Facility, start_s: int, n: int,
                  step_s: int = 60) -> tuple[dict, fb.SiteInfo]:
    zs, ctx = load_facility_series(conn, store, fac, start_s, n, step_s)
    info = _info(fac, ctx["spec"], start_s, n, step_s)
    zk = [fb.zone_kpis(z) for z, _ in zs]
    site = fb.site_kpis(info, zk)
    site["notes"] = ctx["notes"] + site["notes"]
    site["weather_station"] = None if ctx["spec"] is None else (ctx["spec"].weather_station or None)
    site["zone_kpis"] = [{k: z[k] for k in _PUBLIC_ZONE_KEYS} for z in zk]
    return site, info


def _iso(s: int) -> str:
    return datetime.fromtimestamp(s, tz=timezone.utc).isoformat().replace("+00:00", "Z")


def kpis(conn: Connection, store: ObjectStore | None, *, start: datetime, end: datetime,
         facility: str | None = None) -> dict:
    """KPIs of one facility or of every registered facility for ``[start, end)`` (a window over
    :data:`MAX_WINDOW_DAYS` from the hourly rollups: :func:`kpi_window`, said in ``notes``)."""
    start_s, n, step, wnotes = kpi_window(start, end)
    facs = ([_facility(conn, facility)] if facility is not None else
            _orm(conn).scalars(sa.select(Facility).order_by(Facility.id)).all())
    sites = [facility_kpis(conn, store, f, start_s, n, step)[0] for f in facs]
    return {"start": _iso(start_s), "end": _iso(start_s + step * n), "minutes": n * step // 60,
            "resolution": "1m" if step == 60 else LONG_WINDOW_ROLLUP[0], "notes": wnotes,
            "degree_day_base_c": {"heating": fb.HDD_BASE_C, "cooling": fb.CDD_BASE_C}, "sites": sites}


def ranking(conn: Connection, store: ObjectStore | None, *, start: datetime, end: datetime) -> dict:
    """Every facility with data in the window, ranked against its peers with the reasons (a window
    over :data:`MAX_WINDOW_DAYS` from the hourly rollups, as :func:`kpis`)."""
    start_s, n, step, wnotes = kpi_window(start, end)
    facs = _orm(conn).scalars(sa.select(Facility).order_by(Facility.id)).all()
    res = {}
    infos = []
    without = []
    for f in facs:
        site, info = facility_kpis(conn, store, f, start_s, n, step)
        if site["downtime"] is None or site["downtime"] >= 1.0:
            without.append(f.id)
            continue
        res[f.id] = site
        infos.append(info)
    rows = fb.rank_sites(res, infos)
    for r in rows:
        r["kpis"] = {k.key: res[r["facility_id"]].get(k.key) for k in fb.KPI_SPECS}
    return {"start": _iso(start_s), "end": _iso(start_s + step * n), "ranking": rows,
            "resolution": "1m" if step == 60 else LONG_WINDOW_ROLLUP[0], "notes": wnotes,
            "facilities_without_data": without,
            "method": ("gap = (value - peer median)/|peer median|, positive = worse; score = mean gap clipped "
                       "to [-1, 1]; rank 1 = best; reasons list KPIs >= 10 % worse than the peer median")}


def ranking_lines(doc: dict, *, reasons: int | None = None) -> list[str]:
    """The ranking as text, a line a site (``rank. id (score; peers by level: peers)``) followed by
    its reasons (the first ``reasons`` of them; None: all), then the sites without data."""
    lines = []
    for r in doc["ranking"]:
        score = "no comparison" if r["score"] is None else f"score {r['score']:+.2f}"
        lines.append(f"{r['rank']}. {r['facility_id']} ({score}; peers by {r['peer_group']['level']}: "
                     f"{', '.join(r['peer_group']['peers']) or 'none'})")
        lines.extend(f"   {reason}" for reason in r["reasons"][:reasons])
    if doc["facilities_without_data"]:
        lines.append(f"no data in the window: {', '.join(doc['facilities_without_data'])}")
    return lines


# ---------------------------------------------------------------------------------- priors


def _specs(conn: Connection, store: ObjectStore | None) -> tuple[list[tuple[Facility, FacilitySpec]], list[str]]:
    facs = _orm(conn).scalars(sa.select(Facility).order_by(Facility.id)).all()
    have, missing = [], []
    for f in facs:
        spec, _ = facility_spec(conn, store, f)
        (have.append((f, spec)) if spec is not None else missing.append(f.id))
    return have, missing


def _pid_cache_dir() -> Path | None:
    try:
        from .config import get_settings

        return get_settings().home_dir / "priors"
    except Exception:  # noqa: BLE001 - no writable home: the in-process cache still works
        return None


_PID_CACHE: dict[str, list[dict]] = {}


def _pid_records(fac: Facility, spec: FacilitySpec) -> list[dict]:
    """The relay-tuned gains of one spec, cached in process and in ``$CANOPY_HOME/priors/``
    under the spec's SHA-256 (tuning is deterministic for a spec)."""
    from twin.control.relay import tune_loops

    key = f"v{PID_CACHE_VERSION}-{fac.spec_sha256 or fac.id}"
    if key in _PID_CACHE:
        return _PID_CACHE[key]
    d = _pid_cache_dir()
    path = None if d is None else d / f"pid-{key}.json"
    if path is not None and path.is_file():
        try:
            recs = json.loads(path.read_text())
            _PID_CACHE[key] = recs
            return recs
        except (OSError, ValueError):
            pass
    recs = fp.pid_records(spec, tune_loops(spec))
    _PID_CACHE[key] = recs
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(recs))
            tmp.replace(path)
        except OSError as exc:
            log.warning("PID prior cache %s not written: %s", path, exc)
    return recs


def pid_prior(conn: Connection, store: ObjectStore | None, *, equipment_model: str) -> dict:
    if not equipment_model.strip():
        raise BadQuery("equipment_model: expected an equipment template name such as 'rtu-10ton-gas', found ''")
    specs, missing = _specs(conn, store)
    models = sorted({m for _, s in specs for z in s.zones for m in fp.loop_equipment(z).values()})
    if equipment_model not in models:
        raise NotFound(f"equipment_model: expected a model that drives a climate loop in one of the fleet's "
                       f"facilities (one of {models}), found {equipment_model!r}")
    recs = []
    for f, s in specs:
        if any(equipment_model in fp.loop_equipment(z).values() for z in s.zones):
            recs += [r for r in _pid_records(f, s) if r["equipment_model"] == equipment_model]
    loops = fp.aggregate_pid(recs).get(equipment_model, {})
    return {"equipment_model": equipment_model, "loops": loops, "facilities_without_spec": missing,
            "units": {"kp": "output fraction per K (heat, cool) or per %RH (dehum, hum)", "ti_s": "s", "td_s": "s"},
            "method": ("twin.control.relay.tune_loops on each facility spec's zone physics; a loop is attributed "
                       "to the unit with the largest rated capacity for it; fallback gains are not aggregated")}


def _coverage_range(conn: Connection) -> tuple[int, int] | None:
    lo, hi = conn.execute(sa.select(sa.func.min(ZoneCoverage.start_ns), sa.func.max(ZoneCoverage.end_ns))).one()
    return None if lo is None else (int(lo), int(hi))


def _default_window(conn: Connection, start: datetime | None, end: datetime | None) -> tuple[int, int] | None:
    """The given window, or the last :data:`PRIOR_DEFAULT_DAYS` days of stored data (whole minutes)."""
    if start is not None and end is not None:
        return window(start, end)
    rng = _coverage_range(conn)
    if rng is None:
        return None
    e_s = (rng[1] // 10**9) // 60 * 60 + 60 if end is None else _ns(end) // 10**9
    s_s = max((rng[0] // 10**9) // 60 * 60, e_s - PRIOR_DEFAULT_DAYS * 86_400) if start is None else _ns(start) // 10**9
    return window(datetime.fromtimestamp(s_s, tz=timezone.utc), datetime.fromtimestamp(e_s, tz=timezone.utc))


def zone_days(conn: Connection, store: ObjectStore | None, specs, start_s: int, n: int) -> list[dict]:
    """One record per recipe zone and local day of the window (see :func:`fleet.priors.vpd_prior`)."""
    from zoneinfo import ZoneInfo

    out = []
    for fac, spec in specs:
        zs, ctx = load_facility_series(conn, store, fac, start_s, n)
        tz = ZoneInfo(spec.location.time_zone)
        t = start_s + 60 * np.arange(n)
        dates = np.array([datetime.fromtimestamp(int(x), tz=tz).date().isoformat() for x in t[::60]])
        date_of = np.repeat(dates, 60)[:n]
        for z, names in zs:
            if z.vpd_target_kpa is None:
                continue
            zspec = spec.zone(z.zone)
            err = fb.vpd_error(z.air_t_c, z.rh_pct, z.vpd_target_kpa)
            vpd = err + z.vpd_target_kpa
            stages = np.array(names)
            for d in np.unique(date_of):
                m = date_of == d
                if m.sum() < 1440:  # partial local day at the window's edges
                    continue
                e = err[m]
                ok = np.isfinite(e)
                st = set(stages[m])
                i0 = int(np.argmax(m))
                out.append({"facility_id": fac.id, "zone": z.zone, "date": str(d), "crop": zspec.crop.species,
                            "stage": st.pop() if len(st) == 1 else "(stage change)",
                            "coverage": float(ok.mean()),
                            "in_band": float(np.mean(np.abs(e[ok]) <= fb.VPD_BAND_KPA)) if ok.any() else None,
                            "sigma_kpa": float(np.std(e[ok])) if ok.any() else None,
                            "profile_kpa": fb.hour_of_day_profile(vpd[m], start_s=int(t[i0]), time_zone=spec.location.time_zone).tolist(),
                            "target_kpa": fb.hour_of_day_profile(z.vpd_target_kpa[m], start_s=int(t[i0]), time_zone=spec.location.time_zone).tolist()})
    return out


def vpd_prior(conn: Connection, store: ObjectStore | None, *, crop: str, stage: str,
              start: datetime | None = None, end: datetime | None = None) -> dict:
    specs, missing = _specs(conn, store)
    crops: dict[str, set[str]] = {}
    for _, s in specs:
        for r in s.recipes.values():
            crops.setdefault(r.crop, set()).update(st.name for st in r.stages)
    if crop not in crops:
        raise NotFound(f"crop: expected a crop grown in the fleet (one of {sorted(crops)}), found {crop!r}")
    if stage not in crops[crop]:
        raise NotFound(f"stage: expected a recipe stage of {crop!r} (one of {sorted(crops[crop])}), found {stage!r}")
    win = _default_window(conn, start, end)
    if win is None:
        return {"crop": crop, "stage": stage, "available": False, "reason": "no telemetry is stored yet"}
    start_s, n = win
    days = zone_days(conn, store, [(f, s) for f, s in specs if crop in {z.crop.species for z in s.zones if z.crop}],
                     start_s, n)
    out = fp.vpd_prior(days, crop=crop, stage=stage)
    if not out["available"] and "days" not in out:
        out["reason"] += f" in {_iso(start_s)} .. {_iso(start_s + 60 * n)}"
    out.update(start=_iso(start_s), end=_iso(start_s + 60 * n), zone_days_read=len(days),
               facilities_without_spec=missing)
    return out


_CLIMATE_ZONE = re.compile(r"^[0-8][ABC]?$")


def seasonal_prior(conn: Connection, store: ObjectStore | None, *, climate_zone: str) -> dict:
    from twin.weather.normals import station_normals

    if not _CLIMATE_ZONE.match(climate_zone):
        raise BadQuery(f"climate_zone: expected an IECC / ASHRAE 169 climate zone such as '3B' or '5A' "
                       f"(digit 0-8, optional A/B/C), found {climate_zone!r}")
    facs = _orm(conn).scalars(sa.select(Facility).where(Facility.climate_zone == climate_zone).order_by(Facility.id)).all()
    if not facs:
        known = conn.execute(sa.select(Facility.climate_zone).distinct().order_by(Facility.climate_zone)).scalars().all()
        raise NotFound(f"climate_zone: expected a climate zone of a registered facility (one of {known}), "
                       f"found {climate_zone!r}")
    stations, energy, notes = {}, [], []
    for f in facs:
        spec, reason = facility_spec(conn, store, f)
        if spec is None:
            notes.append(f"{f.id}: {reason}")
            continue
        if spec.weather_station:
            stations[spec.weather_station] = station_normals(spec.weather_station)
        energy += _monthly_hvac(conn, f, spec)
    out = fp.seasonal_template(climate_zone, stations, energy)
    out["facilities"] = [f.id for f in facs]
    out["notes"] = notes
    if not stations:
        out["notes"].append("no facility of this climate zone names a weather station with normals: "
                            "outdoor values are null")
    return out


def _monthly_hvac(conn: Connection, fac: Facility, spec: FacilitySpec) -> list[dict]:
    """Per calendar month of stored data: HVAC kWh per m² per day (from the 1-hour rollups: mean
    power of each HVAC clamp over the month's stored hours × 24 h)."""
    circuits = _circuits(spec)
    zones = _orm(conn).scalars(sa.select(Zone).where(Zone.facility_id == fac.id)).all()
    pts = conn.execute(sa.select(Point.id, Point.zone_id, Point.name).join(Zone, Zone.id == Point.zone_id)
                       .where(Zone.facility_id == fac.id, Point.quantity == "power", Point.unit == "W")).all()
    if not pts:
        return []
    zone_of = {z.id: z for z in zones}
    rows = conn.execute(sa.text(
        "SELECT point_id, EXTRACT(MONTH FROM bucket)::int AS m, sum(vsum / n) / count(*) AS w "
        "FROM rollup_1h WHERE point_id = ANY(:ids) AND n > 0 GROUP BY point_id, m"),
        {"ids": [p.id for p in pts]}).all()
    by_month: dict[int, dict[int, float]] = {}
    info = {p.id: p for p in pts}
    for pid, m, w in rows:
        p = info[pid]
        share = circuits.get(zone_of[p.zone_id].key, {}).get(p.name, {})
        if set(share) & set(fb.HVAC_CLASSES):
            by_month.setdefault(int(m), {}).setdefault(p.zone_id, 0.0)
            by_month[int(m)][p.zone_id] += float(w)
        else:
            by_month.setdefault(int(m), {}).setdefault(p.zone_id, 0.0)
    out = []
    for m, zw in sorted(by_month.items()):
        area = sum(zone_of[z].floor_area_m2 for z in zw)
        out.append({"facility_id": fac.id, "month": m, "hvac_kwh_m2_day": sum(zw.values()) * 24 / 1000.0 / area})
    return out


def _clean(obj):
    """JSON-safe: NaN/inf floats become None."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


clean = _clean
