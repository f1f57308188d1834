"""Detections of the L1 anomaly detectors stored as alarms (``alarms`` rows with ``source = 'anomaly'``).

:func:`store_detections` validates a batch of :class:`fleet.anomaly.types.Detection` and folds it
into the stored alarms, in the caller's transaction:

* **Identity.** An anomaly alarm is keyed by facility, zone, ``category``, ``detector`` and the
  sorted names of the ``points`` the detection names. Detections of different identities never
  touch each other's alarms.
* **Reach.** A detection covers ``[start_ns, reach)``: ``reach = end_ns`` when it ended inside
  the data; when it is still flagged at the end of the data (``end_ns`` None) ``reach`` is the
  end of the last minute with data in its zone (``data_end_ns``, :func:`backend.anomaly.data.data_end_ns`),
  at least ``start_ns`` + 1 min. An alarm's reach is its ``last_seen_ns`` (= ``end_ns`` once
  cleared).
* **Repeat suppression.** A detection whose span overlaps, or lies within
  :data:`SUPPRESS_S` (1 h) before or after, an alarm of its identity is the same anomaly again:
  it extends that alarm (the nearest one when several qualify) instead of raising a new one.
  The alarm's start moves back to the earlier start; when the detection reaches further the
  alarm's end follows it (a detection still open makes a cleared alarm active again; a
  detection that ended at or after the alarm's last seen minute clears it there); the highest
  score wins ``score``, ``threshold``, ``explanation`` and ``evidence``; ``severity`` becomes
  the worse of the two; ``repeat_count`` counts the detections folded in this way. A detection
  whose span lies inside the alarm and whose score is not higher adds nothing and writes
  nothing, so storing the same detections twice writes nothing. ``acknowledged_at`` / ``ack_by``
  are never changed: an acknowledged alarm that a repeat extends stays acknowledged (a repeat
  more than an hour after the alarm's last seen minute raises a new, unacknowledged alarm).

The suppression window is one hour: long enough that an anomaly flickering around its
detector's threshold (a drifting sensor crossing it again after a few minutes, an irrigation
fault seen in each of several valve cycles an hour apart) is one alarm for a person to
acknowledge, short enough that the next day's recurrence is a new alarm. It is a parameter
(``suppress_s``) of :func:`store_detections` and of the service.

Validation runs over the whole batch before anything is written; a bad detection raises with
its index and field named, and nothing is stored.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.engine import Connection

from fleet.anomaly.types import CATEGORIES, MINUTE_NS, Detection

from ..alarms import AlarmError, get_alarm, iso_utc
from ..db.models import Facility, Point, Zone
from ..db.models_alarms import ANOMALY_CATEGORIES, SEVERITIES, Alarm
from ..errors import UnknownFacility
from ..ingest.errors import UnknownZone

SUPPRESS_S = 3600
"""Repeat-suppression window [s] (module docstring: why one hour)."""
MAX_EVIDENCE_BYTES = 256 * 1024
"""Largest accepted ``evidence`` of one detection, as JSON [bytes]."""
_LOCK_CLASS = 0x43414E41  # first key of the two-key advisory locks on zones ("CANA")
_SEV_RANK = {"warning": 0, "critical": 1}
assert tuple(CATEGORIES) == ANOMALY_CATEGORIES, "fleet.anomaly.types.CATEGORIES and the alarms CHECK disagree"


class BadDetection(AlarmError, ValueError):
    """A detection's fields are invalid (the API answers 422); the message names index and field."""


# ----------------------------------------------------------------------------------- validation


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_real(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def json_safe(v: Any, where: str) -> Any:
    """``v`` as plain JSON values: numpy scalars and arrays become numbers and lists, NaN and
    infinities ``null``, tuples lists; anything else raises :class:`BadDetection` naming ``where``."""
    if v is None or isinstance(v, (str, bool)):
        return v
    if isinstance(v, np.bool_):
        return bool(v)
    if _is_int(v):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.ndarray):
        return [json_safe(x, f"{where}[{i}]") for i, x in enumerate(v.tolist())]
    if isinstance(v, (list, tuple)):
        return [json_safe(x, f"{where}[{i}]") for i, x in enumerate(v)]
    if isinstance(v, Mapping):
        out = {}
        for k, x in v.items():
            if not isinstance(k, str):
                raise BadDetection(f"{where}: expected text keys, found key {k!r} ({type(k).__name__})")
            out[k] = json_safe(x, f"{where}.{k}")
        return out
    raise BadDetection(f"{where}: expected JSON values (numbers, text, lists, mappings, numpy arrays), "
                       f"found {type(v).__name__}")


def validate_detection(d: Any, i: int) -> None:
    """Check the fields of detection number ``i`` that need no database; raise :class:`BadDetection`."""
    w = f"detections[{i}]"
    if not isinstance(d, Detection):
        raise BadDetection(f"{w}: expected a fleet.anomaly.types.Detection, found {type(d).__name__}")
    for name in ("facility_id", "zone_id", "detector"):
        v = getattr(d, name)
        if not isinstance(v, str) or not v.strip() or len(v) > 64:
            raise BadDetection(f"{w}.{name}: expected a non-empty text of at most 64 characters, found {v!r}")
    if d.category not in CATEGORIES:
        raise BadDetection(f"{w}.category: expected one of {', '.join(map(repr, CATEGORIES))}, found {d.category!r}")
    if d.severity not in SEVERITIES:
        raise BadDetection(f"{w}.severity: expected one of {', '.join(map(repr, SEVERITIES))}, found {d.severity!r}")
    if not _is_int(d.start_ns) or d.start_ns < 0:
        raise BadDetection(f"{w}.start_ns: expected an integer time >= 0 [ns since the Unix epoch], "
                           f"found {d.start_ns!r}")
    if d.end_ns is not None and (not _is_int(d.end_ns) or d.end_ns <= d.start_ns):
        raise BadDetection(f"{w}.end_ns: expected null or an integer time after start_ns={d.start_ns} [ns], "
                           f"found {d.end_ns!r}")
    for name in ("score", "threshold"):
        v = getattr(d, name)
        if not _is_real(v) or not math.isfinite(float(v)):
            raise BadDetection(f"{w}.{name}: expected a finite number, found {v!r}")
    if not isinstance(d.points, (tuple, list)) or not d.points:
        raise BadDetection(f"{w}.points: expected a non-empty list of point names, found {d.points!r}")
    for p in d.points:
        if not isinstance(p, str) or not p or len(p) > 64:
            raise BadDetection(f"{w}.points: expected point names of 1 to 64 characters, found {p!r}")
    if len(set(d.points)) != len(d.points):
        dup = sorted({p for p in d.points if list(d.points).count(p) > 1})
        raise BadDetection(f"{w}.points: expected each point once, found {', '.join(map(repr, dup))} repeated")
    if not isinstance(d.top_points, (tuple, list)):
        raise BadDetection(f"{w}.top_points: expected a list of (point name, share), found {d.top_points!r}")
    for tp in d.top_points:
        if (not isinstance(tp, (tuple, list)) or len(tp) != 2 or not isinstance(tp[0], str)
                or not _is_real(tp[1]) or not math.isfinite(float(tp[1]))):
            raise BadDetection(f"{w}.top_points: expected (point name, finite share) pairs, found {tp!r}")
    if not isinstance(d.explanation, str):
        raise BadDetection(f"{w}.explanation: expected a text, found {type(d.explanation).__name__}")
    if len(d.explanation) > 2000:
        raise BadDetection(f"{w}.explanation: expected a text of at most 2000 characters, found "
                           f"{len(d.explanation)} characters")
    if not isinstance(d.evidence, Mapping):
        raise BadDetection(f"{w}.evidence: expected a mapping, found {type(d.evidence).__name__}")


def _evidence(d: Detection, i: int) -> dict[str, Any]:
    """The stored evidence of one detection (the API's ``evidence``)."""
    ev = {
        "points": sorted(d.points),
        "window": {"start_ns": int(d.start_ns), "end_ns": None if d.end_ns is None else int(d.end_ns),
                   "start": iso_utc(int(d.start_ns)), "end": None if d.end_ns is None else iso_utc(int(d.end_ns))},
        "score": float(d.score),
        "threshold": float(d.threshold),
        "top_points": [{"point": p, "share": float(s)} for p, s in d.top_points],
        "detail": json_safe(d.evidence, f"detections[{i}].evidence"),
    }
    size = len(json.dumps(ev))
    if size > MAX_EVIDENCE_BYTES:
        raise BadDetection(f"detections[{i}].evidence: expected at most {MAX_EVIDENCE_BYTES} bytes of JSON, "
                           f"found {size}")
    return ev


# ------------------------------------------------------------------------------------ storing


@dataclass
class _Work:
    """An anomaly alarm being folded: a stored row (``id`` set) or a new one."""

    id: int | None
    start_ns: int
    end_ns: int | None
    reach: int
    severity: str
    score: float
    threshold: float
    explanation: str
    evidence: dict
    repeat_count: int = 0
    changed: bool = False
    stored: dict = field(default_factory=dict)


def _reach(d: Detection, data_end: int | None) -> int:
    if d.end_ns is not None:
        return int(d.end_ns)
    return max(int(d.start_ns) + MINUTE_NS, data_end if data_end is not None else 0)


def _gap(a: _Work, start: int, reach: int) -> int:
    """Time between ``[start, reach)`` and the alarm's span ``[start_ns, reach)`` [ns] (0: they overlap or touch)."""
    return max(a.start_ns - reach, start - a.reach, 0)


def _fold(a: _Work, d: Detection, reach: int, ev: dict) -> bool:
    """Fold detection ``d`` into alarm ``a`` (module docstring); True when ``a`` changed."""
    changed = False
    if d.start_ns < a.start_ns:
        a.start_ns = int(d.start_ns)
        changed = True
    if reach > a.reach or (reach == a.reach and a.end_ns is None and d.end_ns is not None):
        a.reach, a.end_ns = reach, None if d.end_ns is None else int(d.end_ns)
        changed = True
    if float(d.score) > a.score:
        a.score, a.threshold, a.explanation, a.evidence = float(d.score), float(d.threshold), d.explanation, ev
        changed = True
    if _SEV_RANK[d.severity] > _SEV_RANK[a.severity]:
        a.severity = d.severity
        changed = True
    if changed:
        a.repeat_count += 1
        a.changed = True
    return changed


def store_detections(conn: Connection, detections: Iterable[Detection], *,
                     data_end_ns: Mapping[tuple[str, str], int | None] | int | None = None,
                     suppress_s: int = SUPPRESS_S) -> dict[str, Any]:
    """Validate ``detections`` and fold them into the stored anomaly alarms (module docstring);
    the caller commits.

    Parameters
    ----------
    detections : iterable of Detection
    data_end_ns : mapping or int, optional
        End of the data the detector saw [ns], per ``(facility_id, zone_id)`` or one for all:
        how far a detection still open at the end (``end_ns`` None) reaches. Default: its start
        + 1 min.
    suppress_s : int
        Repeat-suppression window [s], 0 to 7 days.

    Returns
    -------
    dict
        ``detections`` (received), ``inserted`` and ``extended`` (alarm ids), ``unchanged``
        (detections that added nothing), ``alarms`` (the new and changed alarms as
        :func:`backend.alarms.get_alarm` returns them, ``inserted`` first).

    Raises
    ------
    BadDetection
        A field is invalid, or names a point the zone does not have.
    UnknownFacility
        A detection's facility is not registered.
    UnknownZone
        A detection's zone is not a zone of its facility.
    """
    if not _is_int(suppress_s) or not 0 <= suppress_s <= 7 * 86_400:
        raise BadDetection(f"suppress_s: expected an integer number of seconds from 0 to 604800, found {suppress_s!r}")
    dets = list(detections)
    for i, d in enumerate(dets):
        validate_detection(d, i)
    evs = [_evidence(d, i) for i, d in enumerate(dets)]
    summary: dict[str, Any] = {"detections": len(dets), "inserted": [], "extended": [], "unchanged": 0, "alarms": []}
    if not dets:
        return summary

    facs = sorted({d.facility_id for d in dets})
    known = set(conn.execute(sa.select(Facility.id).where(Facility.id.in_(facs))).scalars())
    zones: dict[tuple[str, str], tuple[int, set[str]]] = {}
    for zid, fac, key, pname in conn.execute(
            sa.select(Zone.id, Zone.facility_id, Zone.key, Point.name).outerjoin(Point, Point.zone_id == Zone.id)
            .where(Zone.facility_id.in_(sorted(known)))).all():
        zones.setdefault((fac, key), (zid, set()))[1].update([pname] if pname is not None else [])
    for i, d in enumerate(dets):
        if d.facility_id not in known:
            raise UnknownFacility(f"detections[{i}].facility_id: expected a registered facility, "
                                  f"found {d.facility_id!r}")
        z = zones.get((d.facility_id, d.zone_id))
        if z is None:
            have = ", ".join(repr(k) for f, k in sorted(zones) if f == d.facility_id) or "none"
            raise UnknownZone(f"detections[{i}].zone_id: expected a zone of facility {d.facility_id!r} ({have}), "
                              f"found {d.zone_id!r}")
        for p in (*d.points, *(tp[0] for tp in d.top_points)):
            if p not in z[1]:
                raise BadDetection(f"detections[{i}]: expected names of points of zone {d.facility_id}/{d.zone_id}, "
                                   f"found unknown point {p!r}")

    def end_of(d: Detection) -> int | None:
        if isinstance(data_end_ns, Mapping):
            return data_end_ns.get((d.facility_id, d.zone_id))
        return data_end_ns

    # concurrent stores into the same zones are serialised (zone ids in order: no deadlock)
    for zid in sorted({zones[(d.facility_id, d.zone_id)][0] for d in dets}):
        conn.execute(sa.text("SELECT pg_advisory_xact_lock(:c, :k)"), {"c": _LOCK_CLASS, "k": zid})

    W = int(suppress_s) * 10**9
    groups: dict[tuple, list[int]] = {}
    for i, d in enumerate(dets):
        ident = (d.facility_id, zones[(d.facility_id, d.zone_id)][0], d.category, d.detector, tuple(sorted(d.points)))
        groups.setdefault(ident, []).append(i)

    new_rows: list[tuple[tuple, _Work]] = []
    for ident, idx in groups.items():
        fac, zid, cat, det, pts = ident
        idx.sort(key=lambda i: (dets[i].start_ns, _reach(dets[i], end_of(dets[i]))))
        lo = min(int(dets[i].start_ns) for i in idx) - W
        hi = max(_reach(dets[i], end_of(dets[i])) for i in idx) + W
        alarms = [_Work(id=r.id, start_ns=r.start_ns, end_ns=r.end_ns, reach=r.last_seen_ns, severity=r.severity,
                        score=r.score, threshold=r.threshold, explanation=r.explanation or "", evidence=r.evidence,
                        repeat_count=r.repeat_count)
                  for r in conn.execute(
                      sa.select(Alarm.id, Alarm.start_ns, Alarm.end_ns, Alarm.last_seen_ns, Alarm.severity, Alarm.score,
                                Alarm.threshold, Alarm.explanation, Alarm.evidence, Alarm.repeat_count)
                      .where(Alarm.source == "anomaly", Alarm.facility_id == fac, Alarm.zone_id == zid,
                             Alarm.category == cat, Alarm.detector == det, Alarm.points == list(pts),
                             Alarm.start_ns <= hi, Alarm.last_seen_ns >= lo)
                      .order_by(Alarm.start_ns)).all()]
        for i in idx:
            d = dets[i]
            reach = _reach(d, end_of(d))
            near = [a for a in alarms if _gap(a, int(d.start_ns), reach) <= W]
            if near:
                a = min(near, key=lambda a: (_gap(a, int(d.start_ns), reach), -a.start_ns))
                if not _fold(a, d, reach, evs[i]):
                    summary["unchanged"] += 1
                continue
            a = _Work(id=None, start_ns=int(d.start_ns), end_ns=None if d.end_ns is None else int(d.end_ns),
                      reach=reach, severity=d.severity, score=float(d.score), threshold=float(d.threshold),
                      explanation=d.explanation, evidence=evs[i])
            alarms.append(a)
            new_rows.append((ident, a))
        for a in alarms:
            if a.id is not None and a.changed:
                conn.execute(sa.update(Alarm).where(Alarm.id == a.id).values(
                    start_ns=a.start_ns, end_ns=a.end_ns, state="active" if a.end_ns is None else "cleared",
                    last_seen_ns=a.reach, severity=a.severity, score=a.score, threshold=a.threshold,
                    explanation=a.explanation, evidence=a.evidence, repeat_count=a.repeat_count))
                summary["extended"].append(a.id)
    for (fac, zid, cat, det, pts), a in new_rows:
        a.id = conn.execute(sa.insert(Alarm).values(
            source="anomaly", facility_id=fac, zone_id=zid, category=cat, detector=det, points=list(pts),
            start_ns=a.start_ns, end_ns=a.end_ns, state="active" if a.end_ns is None else "cleared",
            last_seen_ns=a.reach, severity=a.severity, score=a.score, threshold=a.threshold,
            explanation=a.explanation, evidence=a.evidence, repeat_count=a.repeat_count)
            .returning(Alarm.id)).scalar_one()
        summary["inserted"].append(a.id)
    summary["alarms"] = [get_alarm(conn, aid) for aid in (*summary["inserted"], *summary["extended"])]
    return summary


def anomaly_summary(conn: Connection, *, facility_id: str | None = None) -> dict[str, Any]:
    """Counts of anomaly alarms per category: ``total``, ``active``, ``unacknowledged``.

    Raises
    ------
    NotFound
        ``facility_id`` is given and not registered.
    """
    from ..errors import NotFound

    if facility_id is not None and conn.execute(
            sa.select(Facility.id).where(Facility.id == facility_id)).scalar() is None:
        raise NotFound(f"unknown facility {facility_id!r}")
    q = (sa.select(Alarm.category, sa.func.count(),
                   sa.func.count().filter(Alarm.state == "active"),
                   sa.func.count().filter(Alarm.acknowledged_at.is_(None)))
         .where(Alarm.source == "anomaly").group_by(Alarm.category))
    if facility_id is not None:
        q = q.where(Alarm.facility_id == facility_id)
    got = {c: (int(n), int(a), int(u)) for c, n, a, u in conn.execute(q).all()}
    cats = {c: dict(zip(("total", "active", "unacknowledged"), got.get(c, (0, 0, 0)))) for c in CATEGORIES}
    return {"facility_id": facility_id, "categories": cats,
            "total": sum(v["total"] for v in cats.values()), "active": sum(v["active"] for v in cats.values()),
            "unacknowledged": sum(v["unacknowledged"] for v in cats.values())}
