"""The detectors' input from PostgreSQL: a zone's 1-minute rollups as a :class:`ZoneMinutes` grid.

:func:`zone_minutes` reads ``rollup_1m`` for every registered point of one zone, one query for
all of them, and lays the means out on a regular grid:

* The grid's rows are the minute starts ``t`` with ``floor_minute(start_ns) <= t < end_ns``
  (``t_ns[i] = t_ns[0] + 60 s × i``), so the minute holding ``start_ns`` is the first row and a
  minute that starts at ``end_ns`` is not in it.
* ``values[i, j]`` is the **1-minute mean** ``vsum / n`` of point ``j`` in minute ``i`` (the
  signal the threshold rules and the telemetry API's ``resolution=1m`` use), NaN where no rollup
  row exists (no sample in that minute: a gap, never a missing row).
* Columns are the zone's points in their telemetry order (``points.index``).

Each column's :class:`SeriesPoint` takes ``name``, ``quantity`` and ``unit`` from the ``points``
table. Registration stores no accuracy or supply/drain role, so they come from the telemetry
catalogue every registered spec is expanded with (:data:`twin.spec.sensors.TABLE_I`, the paper's
Table I, through :func:`twin.spec.sensors.sensor_points`):

* ``accuracy`` / ``accuracy_kind``: Table I's datasheet accuracy of the point's quantity, when
  the quantity is a Table I code and the unit the table's (``air_t`` in ``degC``: ±0.1 absolute;
  ``flow``: 2 % of reading, ``relative``); NaN and ``absolute`` for any other point (a foreign or
  synthetic catalogue, e.g. ``air_temperature``).
* ``role``: ``supply`` for ``sol_ec_1`` / ``sol_ph_1`` and ``drain`` for ``sol_ec_<i>`` /
  ``sol_ph_<i>`` with ``i > 1``, the naming :func:`~twin.spec.sensors.sensor_points` gives
  solution sensors; ``""`` otherwise.

``context`` is left empty: the backend stores no weather or recipe series per minute.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
import sqlalchemy as sa
from sqlalchemy.engine import Connection

from fleet.anomaly.types import MINUTE_NS, SeriesPoint, ZoneMinutes
from twin.spec.sensors import TABLE_I

from ..db.models import Facility, Point, Zone
from ..errors import BackendError, UnknownFacility
from ..ingest.errors import UnknownZone

MAX_WINDOW_NS = 31 * 86_400 * 10**9
"""Longest window one load reads [ns] (31 days: 44 640 grid rows per point)."""
_PG_EPOCH_US = 946_684_800 * 1_000_000  # 2000-01-01T00:00:00Z in µs since the Unix epoch
_KIND = {"abs": "absolute", "rel": "relative"}
_SOLUTION = re.compile(r"^(sol_ec|sol_ph)_([0-9]+)$")


class BadWindow(BackendError, ValueError):
    """A time window is empty, reversed or too long (the API answers 422)."""


@dataclass(frozen=True, slots=True)
class _ZoneRow:
    zone_id: int
    key: str


def series_point(name: str, quantity: str, unit: str) -> SeriesPoint:
    """The :class:`SeriesPoint` of a registered point (module docstring: where each field comes from)."""
    row = TABLE_I.get(quantity)
    accuracy, kind = math.nan, "absolute"
    if row is not None and row.unit == unit:
        accuracy, kind = float(row.accuracy), _KIND[row.accuracy_kind]
    role = ""
    m = _SOLUTION.match(name)
    if m is not None and m.group(1) == quantity:
        role = "supply" if int(m.group(2)) == 1 else "drain"
    return SeriesPoint(name=name, quantity=quantity, unit=unit, accuracy=accuracy, accuracy_kind=kind, role=role)


def check_window(start_ns: int, end_ns: int) -> None:
    """Raise :class:`BadWindow` unless ``0 <= start_ns < end_ns`` and the window is at most 31 days."""
    for name, v in (("start_ns", start_ns), ("end_ns", end_ns)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise BadWindow(f"{name}: expected an integer time [ns since the Unix epoch], found {v!r}")
    if start_ns < 0:
        raise BadWindow(f"start_ns: expected a time at or after 1970-01-01T00:00:00Z [ns >= 0], found {start_ns}")
    if end_ns <= start_ns:
        raise BadWindow(f"window: expected start < end, found start_ns={start_ns} >= end_ns={end_ns}")
    if end_ns - start_ns > MAX_WINDOW_NS:
        raise BadWindow(f"window: expected at most {MAX_WINDOW_NS // (86_400 * 10**9)} days, found "
                        f"{(end_ns - start_ns) / (86_400 * 10**9):.3g} days")


def _grid(start_ns: int, end_ns: int) -> np.ndarray:
    t0 = int(start_ns) // MINUTE_NS * MINUTE_NS
    n = -(-(int(end_ns) - t0) // MINUTE_NS)
    return t0 + np.arange(n, dtype=np.int64) * MINUTE_NS


def _facility_zones(conn: Connection, facility_id: str) -> list[_ZoneRow]:
    if conn.execute(sa.select(Facility.id).where(Facility.id == facility_id)).scalar() is None:
        raise UnknownFacility(f"facility_id: expected a registered facility, found {facility_id!r}")
    return [_ZoneRow(*r) for r in conn.execute(sa.select(Zone.id, Zone.key).where(Zone.facility_id == facility_id)
                                               .order_by(Zone.key)).all()]


def _load(conn: Connection, facility_id: str, zones: list[_ZoneRow], start_ns: int, end_ns: int,
          *, skip_empty: bool) -> list[ZoneMinutes]:
    t = _grid(start_ns, end_ns)
    by_zone: dict[int, list] = {z.zone_id: [] for z in zones}
    for r in conn.execute(sa.select(Point.id, Point.zone_id, Point.name, Point.quantity, Point.unit)
                          .where(Point.zone_id.in_(list(by_zone))).order_by(Point.zone_id, Point.index)).all():
        by_zone[r.zone_id].append(r)
    point_ids = [p.id for ps in by_zone.values() for p in ps]
    means: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    if point_ids and t.size:
        # one row per point: its bucket starts and means as concatenated big-endian binary values
        rows = conn.execute(sa.text(
            "SELECT point_id, string_agg(timestamptz_send(bucket), ''::bytea ORDER BY bucket), "
            "string_agg(float8send(vsum / n), ''::bytea ORDER BY bucket) FROM rollup_1m "
            "WHERE point_id = ANY(:p) AND n > 0 "
            "AND bucket >= timestamptz 'epoch' + :s * interval '1 microsecond' "
            "AND bucket < timestamptz 'epoch' + :e * interval '1 microsecond' GROUP BY point_id"),
            {"p": point_ids, "s": int(t[0]) // 1000, "e": -(-int(end_ns) // 1000)}).all()
        for pid, tb, mb in rows:
            bt = (np.frombuffer(tb, ">i8").astype(np.int64) + _PG_EPOCH_US) * 1000
            means[int(pid)] = (bt, np.frombuffer(mb, ">f8").astype(np.float64))
    out = []
    for z in zones:
        pts = by_zone[z.zone_id]
        if skip_empty and not pts:
            continue
        values = np.full((t.size, len(pts)), np.nan)
        for j, p in enumerate(pts):
            got = means.get(p.id)
            if got is None:
                continue
            bt, m = got
            rows_i = (bt - int(t[0])) // MINUTE_NS
            ok = (rows_i >= 0) & (rows_i < t.size) & ((bt - int(t[0])) % MINUTE_NS == 0)
            values[rows_i[ok], j] = m[ok]
        out.append(ZoneMinutes(facility_id=facility_id, zone_id=z.key, t_ns=t.copy(), values=values,
                               points=tuple(series_point(p.name, p.quantity, p.unit) for p in pts)))
    return out


def zone_minutes(conn: Connection, facility_id: str, zone_key: str, start_ns: int, end_ns: int) -> ZoneMinutes:
    """One zone's points as 1-minute means over ``[start_ns, end_ns)`` (module docstring).

    Raises
    ------
    UnknownFacility
        ``facility_id`` is not registered.
    UnknownZone
        The facility has no zone ``zone_key`` (the message lists the zones it has).
    BadWindow
        Empty, reversed or longer than :data:`MAX_WINDOW_NS`.
    """
    check_window(start_ns, end_ns)
    zones = _facility_zones(conn, facility_id)
    match = [z for z in zones if z.key == zone_key]
    if not match:
        have = ", ".join(repr(z.key) for z in zones) or "none"
        raise UnknownZone(f"zone_id: expected a zone of facility {facility_id!r} ({have}), found {zone_key!r}")
    return _load(conn, facility_id, match, start_ns, end_ns, skip_empty=False)[0]


def facility_minutes(conn: Connection, facility_id: str, start_ns: int, end_ns: int) -> list[ZoneMinutes]:
    """:func:`zone_minutes` of every zone of a facility that has points, by zone key (one query for all).

    Raises
    ------
    UnknownFacility, BadWindow
        As :func:`zone_minutes`.
    """
    check_window(start_ns, end_ns)
    return _load(conn, facility_id, _facility_zones(conn, facility_id), start_ns, end_ns, skip_empty=True)


def data_end_ns(zm: ZoneMinutes) -> int | None:
    """End of the last grid minute with any value [ns] (None: no value at all): how far a detection
    still open at the end of ``zm`` is known to reach."""
    has = np.flatnonzero(~np.all(np.isnan(zm.values), axis=1)) if zm.values.shape[1] else np.zeros(0, np.int64)
    return None if has.size == 0 else int(zm.t_ns[has[-1]]) + MINUTE_NS
