"""Reads of ingested telemetry: rollups from PostgreSQL, raw samples from the archive, coverage.

Raw reads never scan every file: the zone's coverage rows name the archive objects whose time
range meets the window, and each object is read through its MCAP chunk index
(:meth:`twin.telemetry.reader.TelemetryFile.read_zone_batch`), which decompresses only the
chunks that hold the zone in the window. Samples a later file repeats inside coverage of an
earlier one are dropped, by the same rule as the rollups (``docs/ingest.md``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import sqlalchemy as sa
from numpy.typing import NDArray
from sqlalchemy.engine import Connection

from twin.telemetry.reader import open_telemetry

from ..archive.store import ObjectStore
from ..db.models import Point, Zone
from ..db.models_ingest import ArchiveObject, ZoneCoverage
from ..errors import NotFound
from .errors import IngestError
from .coverage import covered, merge_intervals

Resolution = Literal["raw", "1m", "15m", "1h"]


class BadQuery(IngestError, ValueError):
    """A query parameter is malformed (the API answers 422)."""


@dataclass(frozen=True, slots=True)
class PointRef:
    """A resolved point: ids, names, unit and its column in the zone's telemetry messages."""

    point_id: int
    zone_id: int
    facility_id: str
    zone_key: str
    name: str
    unit: str
    quantity: str
    index: int


def resolve_point(conn: Connection, ref: str) -> PointRef:
    """Resolve ``<point id>`` or ``<facility>/<zone>/<point name>``.

    Raises
    ------
    NotFound
        No such point.
    BadQuery
        ``ref`` is neither form.
    """
    q = sa.select(Point.id, Point.zone_id, Zone.facility_id, Zone.key, Point.name, Point.unit, Point.quantity,
                  Point.index).join(Zone, Zone.id == Point.zone_id)
    if ref.isdigit():
        row = conn.execute(q.where(Point.id == int(ref))).first()
    else:
        parts = ref.split("/")
        if len(parts) != 3 or not all(parts):
            raise BadQuery(f"point: expected an integer id or 'facility/zone/name', found {ref!r}")
        row = conn.execute(q.where(Zone.facility_id == parts[0], Zone.key == parts[1], Point.name == parts[2])).first()
    if row is None:
        raise NotFound(f"unknown point {ref!r}")
    return PointRef(*row)


def read_rollups(conn: Connection, point: PointRef, *, resolution: Literal["1m", "15m", "1h"], start_ns: int,
                 end_ns: int) -> dict[str, NDArray]:
    """Buckets with ``start_ns <= bucket < end_ns`` as columns: ``t_ns, count, mean, std, min, max, last, last_t_ns``.

    ``std`` is the population standard deviation, ``sqrt(max(S2/n - mean², 0))``.
    """
    return read_rollups_many(conn, [point.point_id], resolution=resolution, start_ns=start_ns,
                             end_ns=end_ns)[point.point_id]


def read_rollups_many(conn: Connection, point_ids: list[int], *, resolution: Literal["1m", "15m", "1h"],
                      start_ns: int, end_ns: int) -> dict[int, dict[str, NDArray]]:
    """:func:`read_rollups` of several points in one query (a facility's points: one round trip,
    not one per point): ``{point_id: columns}``, every asked id present (empty columns when it
    has no bucket in the window)."""
    if resolution not in ("1m", "15m", "1h"):
        raise BadQuery(f"resolution: expected one of '1m', '15m', '1h', found {resolution!r}")
    table = f"rollup_{resolution}"
    # One row per point of byte strings (each column's big-endian binary values, concatenated in
    # bucket order) instead of one Python row object per bucket: numpy parses each column in one call.
    cols = ("bucket", "n", "vsum", "vsumsq", "vmin", "vmax", "last_value", "last_t_ns")
    send = {"bucket": "timestamptz_send", "n": "int8send", "last_t_ns": "int8send"}
    agg = ", ".join(f"string_agg({send.get(c, 'float8send')}({c}), ''::bytea ORDER BY bucket)" for c in cols)
    ids = [int(i) for i in point_ids]
    rows = conn.execute(sa.text(
        f"SELECT point_id, count(*), {agg} FROM {table} WHERE point_id = ANY(:p) "
        "AND bucket >= timestamptz 'epoch' + :s * interval '1 microsecond' "
        "AND bucket < timestamptz 'epoch' + :e * interval '1 microsecond' GROUP BY point_id"),
        {"p": ids, "s": int(start_ns) // 1000, "e": -(-int(end_ns) // 1000)}).all() if ids else []
    found = {int(r[0]): r for r in rows}
    out: dict[int, dict[str, NDArray]] = {}
    for pid in ids:
        row = found.get(pid)
        k = 0 if row is None else int(row[1])
        a = {c: (np.frombuffer(row[i + 2], dtype=">i8" if c in send else ">f8") if k else np.zeros(0))
             for i, c in enumerate(cols)}
        n = a["n"].astype(np.int64)
        vsum, vsumsq = a["vsum"].astype(np.float64), a["vsumsq"].astype(np.float64)
        mean = vsum / np.maximum(n, 1)
        var = np.maximum(vsumsq / np.maximum(n, 1) - mean * mean, 0.0)
        t_ns = (a["bucket"].astype(np.int64) + _PG_EPOCH_US) * 1000
        out[pid] = {"t_ns": t_ns, "count": n, "mean": mean, "std": np.sqrt(var), "min": a["vmin"].astype(np.float64),
                    "max": a["vmax"].astype(np.float64), "last": a["last_value"].astype(np.float64),
                    "last_t_ns": a["last_t_ns"].astype(np.int64)}
    return out


_PG_EPOCH_US = 946_684_800 * 1_000_000


def read_raw(conn: Connection, store: ObjectStore, point: PointRef, *, start_ns: int, end_ns: int) -> dict[str, NDArray]:
    """Full-resolution samples ``start_ns <= t < end_ns`` from the archive: ``t_ns, value, quality``."""
    z = read_zone_raw(conn, store, point.zone_id, point.zone_key, start_ns=start_ns, end_ns=end_ns,
                      n_points=point.index + 1)
    return {"t_ns": z["t_ns"], "value": z["values"][:, point.index], "quality": z["quality"][:, point.index]}


def read_zone_raw(conn: Connection, store: ObjectStore, zone_id: int, zone_key: str, *, start_ns: int, end_ns: int,
                  n_points: int) -> dict[str, NDArray]:
    """Every point's full-resolution samples of a zone, ``start_ns <= t < end_ns``, from the
    archive (each object's chunks decoded once for all points): ``t_ns`` (n,), ``values``
    float32 (n, points) and ``quality`` uint8 (n, points), columns in catalogue order
    (``n_points`` sizes an empty answer)."""
    cov = conn.execute(
        sa.select(ZoneCoverage.object_id, ZoneCoverage.start_ns, ZoneCoverage.end_ns, ArchiveObject.sha256,
                  ArchiveObject.state)
        .join(ArchiveObject, ArchiveObject.id == ZoneCoverage.object_id)
        .where(ZoneCoverage.zone_id == zone_id).order_by(ZoneCoverage.object_id)).all()
    ts, vs, qs = [], [], []
    prior_s = np.zeros(0, np.int64)
    prior_e = np.zeros(0, np.int64)
    objects: dict[int, tuple[str, str, list[tuple[int, int]]]] = {}
    for oid, s, e, sha, state in cov:
        objects.setdefault(oid, (sha, state, []))[2].append((s, e))
    for oid, (sha, state, ivs) in objects.items():
        if any(s < end_ns and e >= start_ns for s, e in ivs):
            if state == "open":  # a live segment still being written: its committed rows
                t, v, q = _open_segment_samples(conn, oid, zone_id, start_ns=start_ns, end_ns=end_ns)
            else:
                with open_telemetry(store.local_path(sha)) as tf:
                    b = tf.read_zone_batch(zone_key, start_ns, end_ns)
                t, v, q = b.t_ns, b.values, b.quality
            keep = ~covered(t, prior_s, prior_e)
            ts.append(t[keep])
            vs.append(v[keep])
            qs.append(q[keep])
        s_arr = np.concatenate([prior_s, np.array([s for s, _ in ivs], np.int64)])
        e_arr = np.concatenate([prior_e, np.array([e for _, e in ivs], np.int64)])
        prior_s, prior_e = merge_intervals(s_arr, e_arr)
    if not ts:
        return {"t_ns": np.zeros(0, np.int64), "values": np.zeros((0, n_points), np.float32),
                "quality": np.zeros((0, n_points), np.uint8)}
    t = np.concatenate(ts)
    o = np.argsort(t, kind="stable")
    return {"t_ns": t[o], "values": np.concatenate(vs)[o], "quality": np.concatenate(qs)[o]}


def _open_segment_samples(conn: Connection, object_id: int, zone_id: int, *, start_ns: int,
                          end_ns: int) -> tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.uint8]]:
    """A zone's samples ``start_ns <= t < end_ns`` of an open live segment (``live_samples`` rows)."""
    from ..db.models_ingest import LiveSample

    rows = conn.execute(sa.select(LiveSample.n_samples, LiveSample.n_points, LiveSample.t_ns, LiveSample.vals,
                                  LiveSample.quality)
                        .where(LiveSample.object_id == object_id, LiveSample.zone_id == zone_id,
                               LiveSample.start_ns < end_ns, LiveSample.end_ns >= start_ns)).all()
    return packed_zone_samples(rows, start_ns=start_ns, end_ns=end_ns)


def packed_zone_samples(rows, *, start_ns: int, end_ns: int
                        ) -> tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.uint8]]:
    """Every point's ``(t_ns, values (n, points), quality (n, points))`` with
    ``start_ns <= t < end_ns`` from packed sample rows ``(n_samples, n_points, t_ns, vals,
    quality)`` (``live_samples``, ``sim_samples``), in row order."""
    width = max((int(r[1]) for r in rows), default=0)
    ts = [np.zeros(0, np.int64)]
    vs = [np.zeros((0, width), np.float32)]
    qs = [np.zeros((0, width), np.uint8)]
    for n, p, t, v, q in rows:
        t = np.frombuffer(t, "<i8")
        sel = (t >= start_ns) & (t < end_ns)
        ts.append(t[sel])
        vv = np.full((int(sel.sum()), width), np.nan, np.float32)
        qq = np.zeros((int(sel.sum()), width), np.uint8)
        vv[:, :p] = np.frombuffer(v, "<f4").reshape(n, p)[sel]
        qq[:, :p] = np.frombuffer(q, np.uint8).reshape(n, p)[sel]
        vs.append(vv)
        qs.append(qq)
    return np.concatenate(ts), np.concatenate(vs), np.concatenate(qs)


def packed_point_samples(rows, point: PointRef, *, start_ns: int, end_ns: int
                         ) -> tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.uint8]]:
    """One point's ``(t_ns, value, quality)`` with ``start_ns <= t < end_ns`` from packed sample
    rows ``(n_samples, n_points, t_ns, vals, quality)`` (``live_samples``, ``sim_samples``), in
    row order."""
    ts, vs, qs = [np.zeros(0, np.int64)], [np.zeros(0, np.float32)], [np.zeros(0, np.uint8)]
    for n, p, t, v, q in rows:
        t = np.frombuffer(t, "<i8")
        sel = (t >= start_ns) & (t < end_ns)
        ts.append(t[sel])
        vs.append(np.frombuffer(v, "<f4").reshape(n, p)[sel, point.index].astype(np.float32))
        qs.append(np.frombuffer(q, np.uint8).reshape(n, p)[sel, point.index])
    return np.concatenate(ts), np.concatenate(vs), np.concatenate(qs)


def zone_coverage(conn: Connection, zone_id: int, *, start_ns: int | None = None, end_ns: int | None = None,
                  gap_factor: float = 3.0) -> dict:
    """Merged coverage intervals and gaps of a zone within ``[start_ns, end_ns)``.

    Intervals of different files merge when they overlap or when the space between them is at
    most ``gap_factor`` × the larger of their sample periods (no sample is missing there).
    """
    if conn.execute(sa.select(Zone.id).where(Zone.id == zone_id)).scalar() is None:
        raise NotFound(f"unknown zone id {zone_id}")
    rows = conn.execute(sa.select(ZoneCoverage.start_ns, ZoneCoverage.end_ns, ZoneCoverage.n_samples,
                                  ZoneCoverage.period_ns).where(ZoneCoverage.zone_id == zone_id)
                        .order_by(ZoneCoverage.start_ns)).all()
    merged: list[list[int]] = []  # [start, end, period]
    for s, e, _, per in rows:
        if merged and s - merged[-1][1] <= gap_factor * max(per, merged[-1][2]):
            merged[-1][1] = max(merged[-1][1], e)
            merged[-1][2] = max(merged[-1][2], per)
        else:
            merged.append([s, e, per])
    if not merged:
        lo = start_ns if start_ns is not None else 0
        hi = end_ns if end_ns is not None else lo
        return {"zone_id": zone_id, "start_ns": lo, "end_ns": hi, "intervals": [],
                "gaps": [{"start_ns": lo, "end_ns": hi}] if hi > lo else [], "covered_fraction": 0.0}
    lo = merged[0][0] if start_ns is None else start_ns
    hi = merged[-1][1] if end_ns is None else end_ns
    intervals = []
    for s, e, per in merged:
        cs, ce = max(s, lo), min(e, hi)
        if ce >= cs and s < hi and e >= lo:
            intervals.append({"start_ns": cs, "end_ns": ce, "period_ns": per})
    gaps = []
    cur = lo
    for iv in intervals:
        if iv["start_ns"] > cur + gap_factor * iv["period_ns"]:
            gaps.append({"start_ns": cur, "end_ns": iv["start_ns"]})
        cur = max(cur, iv["end_ns"])
    if hi > cur and (not intervals or hi - cur > gap_factor * intervals[-1]["period_ns"]):
        gaps.append({"start_ns": cur, "end_ns": hi})
    span = hi - lo
    gap_ns = sum(g["end_ns"] - g["start_ns"] for g in gaps)
    return {"zone_id": zone_id, "start_ns": lo, "end_ns": hi, "intervals": intervals, "gaps": gaps,
            "covered_fraction": 1.0 - gap_ns / span if span > 0 else 1.0}
