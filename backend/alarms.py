"""Threshold alarms on ingested telemetry: rules, their evaluation on 1-minute rollups, acknowledgement.

A **rule** (table ``alarm_rules``) selects points by ``quantity`` and, optionally, facility, zone
key and point name; it names a ``low`` and/or ``high`` limit in the points' ``unit``, a delay
``delay_s`` and a severity. :func:`evaluate_alarms` finds its **episodes** (table ``alarms``):

* The signal is the **1-minute mean** of each point, ``vsum / n`` of ``rollup_1m``. Means, not the
  minute's extremes: one spiky sample does not make a minute "beyond", which is what a climate
  computer's alarm delay is for; the mean is also exact whatever the sample rate, and it is what
  the telemetry API returns at ``resolution=1m``.
* A minute is **beyond** a limit when its mean is ``> high`` or ``< low`` (a mean equal to a
  limit is within it).
* A **run** is a sequence of consecutive minutes (bucket starts exactly 60 s apart) all beyond
  the same limit. A minute without samples (no rollup row) ends a run: an unobserved minute is
  not evidence that the condition held.
* A run of ``k`` minutes lasts ``k × 60`` s; it is an **episode** when that is at least
  ``delay_s`` (so at least one minute, also for ``delay_s = 0``). With the 10-minute delay of the
  control study (``twin.sim.study.alarm_episodes``) 10 minutes beyond raise an alarm, 9 do not.
* The episode starts at the first minute of the run (``start_ns``) and ends at the start of the
  first minute after it (``end_ns`` = last minute + 60 s, state ``cleared``). A run that reaches
  the last stored minute of the point (no later rollup row at all) stays ``active`` with
  ``end_ns`` NULL. ``peak`` is the most extreme mean of the run (the highest for ``high``, the
  lowest for ``low``).

Evaluation is a pure function of the stored minutes, and the stored alarms are reconciled with
it inside the evaluated region, so evaluating the same data twice writes nothing, and evaluating
data window by window (file by file, live fold by live fold) gives the same alarms as evaluating
it all at once. See ``docs/ingest.md`` ("Alarms").

The same ``alarms`` table holds the anomalies the L1 detectors found (``source = 'anomaly'``,
stored by :mod:`backend.anomaly.store`) and the drifts of a deployed recipe's live KPIs from its
what-if band (``source = 'drift'``, facility-level: ``zone_id`` and ``zone_key`` are None; stored
by :func:`backend.drift.store_drift_alarms`; ``proposal_id``, ``kpi`` and, while the proposal is
still deployed, ``rollback``: how to roll it back). :func:`list_alarms`, :func:`get_alarm` and
:func:`acknowledge` serve every kind, the evaluation here reads and writes rule alarms only.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any, Literal

import numpy as np
import sqlalchemy as sa
from numpy.typing import NDArray
from sqlalchemy.engine import Connection
from sqlalchemy.exc import IntegrityError

from .db.models import Facility, Point, Zone
from .db.models_alarms import ALARM_SOURCES, ANOMALY_CATEGORIES, DRIFT_CATEGORY, SEVERITIES, Alarm, AlarmRule
from .db.models_workflow import Proposal
from .errors import BackendError, Conflict, NotFound, UnknownFacility

log = logging.getLogger(__name__)

MINUTE_NS = 60 * 10**9
"""Width of the evaluated buckets [ns] (``rollup_1m``)."""
MAX_DELAY_S = 7 * 86_400
"""Longest accepted rule delay [s]; it bounds how far back an evaluation looks."""
MAX_EXTEND_NS = 31 * 86_400 * 10**9
"""How far one evaluation follows a run beyond a limit past its region, each way [ns]."""
_PG_EPOCH_US = 946_684_800 * 1_000_000  # 2000-01-01T00:00:00Z in µs since the Unix epoch
_warned: set[tuple[int, int]] = set()  # (rule id, point id) pairs whose unit mismatch was logged
_LOCK_CLASS = 0x43414C41  # first key of the two-key advisory locks on points ("CALA")


class AlarmError(BackendError):
    """Base class of the errors of the alarm module."""


class BadRule(AlarmError, ValueError):
    """A rule's fields are invalid (the API answers 422)."""


class DuplicateRule(AlarmError, Conflict):
    """A rule of that name exists (409)."""


class AlreadyAcknowledged(AlarmError, Conflict):
    """The alarm was acknowledged before (409)."""


# --------------------------------------------------------------------------------------- rules


@dataclass(frozen=True)
class RuleSpec:
    """The fields of a new rule.

    Attributes
    ----------
    name : str
        Unique name, 1 to 128 characters.
    quantity : str
        ``points.quantity`` the rule selects, e.g. ``air_t`` (facility specs) or ``air_temperature``.
    unit : str
        Unit of ``low`` and ``high``; must equal the unit of every point the rule selects.
    low, high : float or None
        Limits [unit]; at least one, and ``low < high`` when both are given.
    delay_s : int
        How long the condition must hold before an alarm starts [s], 0 to :data:`MAX_DELAY_S`.
        Default 600 s (10 min, the VPD alarm delay of the control study).
    severity : str
        ``warning`` or ``critical``.
    facility_id, zone_key, point_name : str or None
        Narrow the selection to one facility, to zones of that key, to points of that name.
    enabled : bool
        Disabled rules are not evaluated.
    """

    name: str
    quantity: str
    unit: str
    low: float | None = None
    high: float | None = None
    delay_s: int = 600
    severity: str = "warning"
    facility_id: str | None = None
    zone_key: str | None = None
    point_name: str | None = None
    enabled: bool = True


def validate_rule(spec: RuleSpec) -> None:
    """Check the fields of ``spec`` that need no database.

    Raises
    ------
    BadRule
        The message names the field, what was expected and what was found.
    """
    for fname, limit in (("name", 128), ("quantity", 64), ("unit", 32)):
        v = getattr(spec, fname)
        if not isinstance(v, str) or not v.strip() or len(v) > limit:
            raise BadRule(f"{fname}: expected a non-empty text of at most {limit} characters, found {v!r}")
    for fname in ("zone_key", "point_name"):
        v = getattr(spec, fname)
        if v is not None and (not v.strip() or len(v) > 64):
            raise BadRule(f"{fname}: expected null or a non-empty text of at most 64 characters, found {v!r}")
    if spec.low is None and spec.high is None:
        raise BadRule("limits: expected a low or a high limit (or both), found neither")
    for fname in ("low", "high"):
        v = getattr(spec, fname)
        if v is not None and not math.isfinite(v):
            raise BadRule(f"{fname}: expected a finite number [{spec.unit}], found {v!r}")
    if spec.low is not None and spec.high is not None and not spec.low < spec.high:
        raise BadRule(f"limits: expected low < high, found low={spec.low!r} >= high={spec.high!r} [{spec.unit}]")
    if isinstance(spec.delay_s, bool) or not isinstance(spec.delay_s, int) \
            or not 0 <= spec.delay_s <= MAX_DELAY_S:
        raise BadRule(f"delay_s: expected an integer number of seconds from 0 to {MAX_DELAY_S}, found {spec.delay_s!r}")
    if spec.severity not in SEVERITIES:
        raise BadRule(f"severity: expected one of {', '.join(map(repr, SEVERITIES))}, found {spec.severity!r}")


def _selection(q: sa.Select, *, facility_id: Any, zone_key: Any, quantity: Any, point_name: Any) -> sa.Select:
    """``q`` (over ``points`` joined to ``zones``) narrowed to the points a rule selects.

    Arguments are Python values or columns of ``alarm_rules`` (NULL selects everything).
    """
    def opt(col, v):
        if v is None:
            return sa.true()
        if isinstance(v, str):
            return col == v
        return sa.or_(v.is_(None), col == v)

    return q.where(Point.quantity == quantity, opt(Zone.facility_id, facility_id), opt(Zone.key, zone_key),
                   opt(Point.name, point_name))


def create_rule(conn: Connection, spec: RuleSpec) -> dict[str, Any]:
    """Validate ``spec`` against the catalogue and insert it; the caller commits.

    Returns
    -------
    dict
        The stored rule (:func:`rule_dict`) plus ``matched_points``, the number of registered
        points it selects now (0 is allowed: points may be registered later).

    Raises
    ------
    BadRule
        Invalid fields, or the registered points the rule selects have another unit.
    UnknownFacility
        ``facility_id`` is not registered.
    DuplicateRule
        A rule of that name exists.
    """
    validate_rule(spec)
    if spec.facility_id is not None and conn.execute(
            sa.select(Facility.id).where(Facility.id == spec.facility_id)).scalar() is None:
        raise UnknownFacility(f"facility_id: expected a registered facility, found {spec.facility_id!r}")
    if conn.execute(sa.select(AlarmRule.id).where(AlarmRule.name == spec.name)).scalar() is not None:
        raise DuplicateRule(f"name: expected a name no other rule has, found {spec.name!r} (rule exists)")
    units = conn.execute(_selection(
        sa.select(Point.unit, sa.func.count()).join(Zone, Zone.id == Point.zone_id),
        facility_id=spec.facility_id, zone_key=spec.zone_key, quantity=spec.quantity, point_name=spec.point_name)
        .group_by(Point.unit)).all()
    found = {u: int(n) for u, n in sorted(units)}
    if len(found) == 1 and spec.unit not in found:
        (unit, n), = found.items()
        raise BadRule(f"unit: expected {unit!r} (the unit of the {n} registered points the rule selects), "
                      f"found {spec.unit!r}")
    if len(found) > 1:
        listing = ", ".join(f"{u!r} ({n} points)" for u, n in found.items())
        raise BadRule(f"unit: the registered points the rule selects have units {listing}; expected a selection "
                      f"with one unit (narrow it with facility_id, zone_key or point_name), found unit {spec.unit!r}")
    values = {k: getattr(spec, k) for k in ("name", "quantity", "unit", "low", "high", "delay_s", "severity",
                                            "facility_id", "zone_key", "point_name", "enabled")}
    try:
        with conn.begin_nested():
            rid = conn.execute(sa.insert(AlarmRule).values(**values).returning(AlarmRule.id)).scalar_one()
    except IntegrityError as exc:  # a concurrent insert of the same name
        raise DuplicateRule(f"name: expected a name no other rule has, found {spec.name!r} (rule exists)") from exc
    out = get_rule(conn, rid)
    out["matched_points"] = sum(found.values())
    return out


def rule_dict(r: Any) -> dict[str, Any]:
    """A rule row as a plain dict (the API's ``AlarmRulePublic``)."""
    return {k: getattr(r, k) for k in ("id", "name", "facility_id", "zone_key", "quantity", "point_name", "low",
                                        "high", "unit", "delay_s", "severity", "enabled", "created_at")}


def get_rule(conn: Connection, rule_id: int) -> dict[str, Any]:
    """One rule; :class:`~backend.errors.NotFound` when there is none of that id."""
    r = conn.execute(sa.select(AlarmRule).where(AlarmRule.id == rule_id)).first()
    if r is None:
        raise NotFound(f"unknown alarm rule id {rule_id}")
    return rule_dict(r)


def list_rules(conn: Connection) -> list[dict[str, Any]]:
    """Every rule, by name."""
    return [rule_dict(r) for r in conn.execute(sa.select(AlarmRule).order_by(AlarmRule.name))]


def delete_rule(conn: Connection, rule_id: int) -> None:
    """Delete a rule and its alarms (``ON DELETE CASCADE``); :class:`NotFound` for an unknown id."""
    if conn.execute(sa.delete(AlarmRule).where(AlarmRule.id == rule_id).returning(AlarmRule.id)).first() is None:
        raise NotFound(f"unknown alarm rule id {rule_id}")


# -------------------------------------------------------------------------------------- alarms

_ALARM_COLS = (Alarm.id, Alarm.source, Alarm.rule_id, AlarmRule.name.label("rule_name"),
               sa.func.coalesce(Alarm.severity, AlarmRule.severity).label("severity"), Alarm.point_id,
               Alarm.facility_id, Alarm.zone_id, Zone.key.label("zone_key"), Point.name.label("point_name"),
               Point.quantity, Point.unit, Alarm.start_ns, Alarm.end_ns, Alarm.peak, Alarm.limit_crossed,
               AlarmRule.low, AlarmRule.high, Alarm.state, Alarm.acknowledged_at, Alarm.ack_by, Alarm.category,
               Alarm.detector, Alarm.score, Alarm.threshold, Alarm.points, Alarm.explanation, Alarm.evidence,
               Alarm.repeat_count, Alarm.last_seen_ns, Alarm.proposal_id, Alarm.kpi,
               Proposal.state.label("proposal_state"))


def _alarm_query() -> sa.Select:
    # outer joins: an anomaly alarm (source 'anomaly') has no rule and no single point; a drift
    # alarm (source 'drift') has neither and no zone either (it is the facility's)
    return (sa.select(*_ALARM_COLS).outerjoin(AlarmRule, AlarmRule.id == Alarm.rule_id)
            .outerjoin(Point, Point.id == Alarm.point_id).outerjoin(Zone, Zone.id == Alarm.zone_id)
            .outerjoin(Proposal, Proposal.id == Alarm.proposal_id))


def rollback_offer(proposal_id: int | None, proposal_state: str | None) -> dict[str, Any] | None:
    """How the approver rolls back the deployment a drift alarm names, while it is still deployed."""
    if proposal_id is None or proposal_state != "deployed":
        return None
    return {"proposal_id": proposal_id, "api": f"POST /api/v1/proposals/{proposal_id}/rollback",
            "cli": f"canopy approval rollback {proposal_id} --reason TEXT"}


def _alarm_dict(r: Any) -> dict[str, Any]:
    d = dict(r._mapping)
    d["limit_value"] = d.pop("high") if d["limit_crossed"] == "high" else d.pop("low")
    d.pop("high", None)
    d.pop("low", None)
    d["point"] = None if d["point_name"] is None else f"{d['facility_id']}/{d['zone_key']}/{d['point_name']}"
    d["start"] = iso_utc(d["start_ns"])
    d["end"] = None if d["end_ns"] is None else iso_utc(d["end_ns"])
    d["last_seen"] = None if d["last_seen_ns"] is None else iso_utc(d["last_seen_ns"])
    d["points"] = None if d["points"] is None else list(d["points"])
    d["rollback"] = rollback_offer(d["proposal_id"], d["proposal_state"])
    return d


def iso_utc(t_ns: int) -> str:
    return datetime.fromtimestamp(t_ns // 10**9, tz=timezone.utc).isoformat().replace("+00:00", "Z")


def list_alarms(conn: Connection, *, facility_id: str | None = None, zone_id: int | None = None,
                state: Literal["active", "cleared"] | None = None, start_ns: int | None = None,
                end_ns: int | None = None, limit: int = 1000, source: Literal["rule", "anomaly", "drift"] | None = None,
                category: str | None = None, acknowledged: bool | None = None) -> list[dict[str, Any]]:
    """Alarms of every source, newest first, that overlap ``[start_ns, end_ns)`` (an active alarm
    extends to now); ``source``, ``category`` (anomaly alarms only) and ``acknowledged`` narrow it.

    Raises
    ------
    NotFound
        ``facility_id`` or ``zone_id`` is given and not registered.
    BadRule
        ``source`` or ``category`` is not one of the allowed values.
    """
    if facility_id is not None and conn.execute(
            sa.select(Facility.id).where(Facility.id == facility_id)).scalar() is None:
        raise NotFound(f"unknown facility {facility_id!r}")
    if zone_id is not None and conn.execute(sa.select(Zone.id).where(Zone.id == zone_id)).scalar() is None:
        raise NotFound(f"unknown zone id {zone_id}")
    if source is not None and source not in ALARM_SOURCES:
        raise BadRule(f"source: expected one of {', '.join(map(repr, ALARM_SOURCES))}, found {source!r}")
    if category is not None and category not in (*ANOMALY_CATEGORIES, DRIFT_CATEGORY):
        raise BadRule(f"category: expected one of {', '.join(map(repr, (*ANOMALY_CATEGORIES, DRIFT_CATEGORY)))}, "
                      f"found {category!r}")
    q = _alarm_query()
    if facility_id is not None:
        q = q.where(Alarm.facility_id == facility_id)
    if zone_id is not None:
        q = q.where(Alarm.zone_id == zone_id)
    if state is not None:
        q = q.where(Alarm.state == state)
    if source is not None:
        q = q.where(Alarm.source == source)
    if category is not None:
        q = q.where(Alarm.category == category)
    if acknowledged is not None:
        q = q.where(Alarm.acknowledged_at.is_not(None) if acknowledged else Alarm.acknowledged_at.is_(None))
    if start_ns is not None:
        q = q.where(sa.or_(Alarm.end_ns.is_(None), Alarm.end_ns > start_ns))
    if end_ns is not None:
        q = q.where(Alarm.start_ns < end_ns)
    rows = conn.execute(q.order_by(Alarm.start_ns.desc(), Alarm.id.desc()).limit(limit)).all()
    return [_alarm_dict(r) for r in rows]


def get_alarm(conn: Connection, alarm_id: int) -> dict[str, Any]:
    """One alarm; :class:`NotFound` when there is none of that id."""
    r = conn.execute(_alarm_query().where(Alarm.id == alarm_id)).first()
    if r is None:
        raise NotFound(f"unknown alarm id {alarm_id}")
    return _alarm_dict(r)


def acknowledge(conn: Connection, alarm_id: int, *, by: str) -> dict[str, Any]:
    """Mark an alarm acknowledged by ``by`` now (one atomic UPDATE); the caller commits.

    Raises
    ------
    BadRule
        ``by`` is empty or longer than 128 characters.
    NotFound
        No alarm of that id.
    AlreadyAcknowledged
        It was acknowledged before; nothing changes.
    """
    if not isinstance(by, str) or not by.strip() or len(by) > 128:
        raise BadRule(f"by: expected a non-empty name of at most 128 characters, found {by!r}")
    done = conn.execute(sa.update(Alarm).where(Alarm.id == alarm_id, Alarm.acknowledged_at.is_(None))
                        .values(acknowledged_at=sa.func.now(), ack_by=by).returning(Alarm.id)).first()
    if done is None:
        prior = conn.execute(sa.select(Alarm.acknowledged_at, Alarm.ack_by).where(Alarm.id == alarm_id)).first()
        if prior is None:
            raise NotFound(f"unknown alarm id {alarm_id}")
        raise AlreadyAcknowledged(f"alarm {alarm_id}: expected an unacknowledged alarm, found one acknowledged by "
                                  f"{prior.ack_by!r} at {prior.acknowledged_at.isoformat()}")
    return get_alarm(conn, alarm_id)


# ---------------------------------------------------------------------------------- evaluation


@dataclass(frozen=True, slots=True)
class Episode:
    """A run of minutes beyond one limit of a rule (times [ns], ``peak`` [unit])."""

    start_ns: int
    end_ns: int | None
    peak: float
    limit_crossed: str

    @property
    def state(self) -> str:
        return "active" if self.end_ns is None else "cleared"


def find_episodes(t_ns: NDArray[np.int64], mean: NDArray[np.float64], *, low: float | None, high: float | None,
                  delay_s: int, open_end: bool) -> list[Episode]:
    """Episodes of one rule in one point's series of 1-minute means (vectorised, no loop per minute).

    Parameters
    ----------
    t_ns : int64 array, shape (n,)
        Bucket starts [ns], strictly increasing, multiples of 60 s.
    mean : float64 array, shape (n,)
        1-minute means [rule unit].
    low, high : float or None
        Limits [rule unit]; a minute is beyond when ``mean < low`` or ``mean > high``.
    delay_s : int
        Minimum duration of a run [s]; a run of ``k`` minutes lasts ``60 k`` s.
    open_end : bool
        True when no later minute of the point is stored: a run that reaches the last minute of
        the series is then still going on (``end_ns`` None, state ``active``).

    Returns
    -------
    list of Episode
        In time order.
    """
    n = t_ns.size
    if n == 0:
        return []
    side = np.zeros(n, np.int8)
    if high is not None:
        side[mean > high] = 1
    if low is not None:
        side[mean < low] = -1
    same_as_next = np.zeros(n, bool)
    same_as_next[:-1] = (side[1:] == side[:-1]) & (np.diff(t_ns) == MINUTE_NS)
    beyond = side != 0
    starts = np.flatnonzero(beyond & ~np.concatenate(([False], same_as_next[:-1])))
    ends = np.flatnonzero(beyond & ~same_as_next)
    min_minutes = max(1, -(-int(delay_s) // 60))
    keep = ends - starts + 1 >= min_minutes
    starts, ends = starts[keep], ends[keep]
    if starts.size == 0:
        return []
    signed = np.append(side * mean, np.nan)  # the most extreme beyond a limit is the max of side × mean
    peaks = np.maximum.reduceat(signed, np.ravel(np.column_stack((starts, ends + 1))))[::2] * side[starts]
    out = []
    for s, e, p in zip(starts.tolist(), ends.tolist(), peaks.tolist()):
        end = None if open_end and e == n - 1 else int(t_ns[e]) + MINUTE_NS
        out.append(Episode(int(t_ns[s]), end, float(p), "high" if side[s] > 0 else "low"))
    return out


@dataclass
class _PointWork:
    """The series of one point being evaluated and the region ``[lo, hi)`` [ns] it spans."""

    point_id: int
    zone_id: int
    facility_id: str
    lo: int
    hi: int
    rules: list[tuple[int, float | None, float | None, int]] = field(default_factory=list)  # id, low, high, delay
    t: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    m: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    next_t: int | None = None
    next_m: float = math.nan

    def beyond(self, v: float) -> bool:
        return any((hi is not None and v > hi) or (lo is not None and v < lo) for _, lo, hi, _ in self.rules)


def _floor_min(t_ns: int) -> int:
    return int(t_ns) // MINUTE_NS * MINUTE_NS


def _fetch(conn: Connection, spans: Sequence[tuple[int, int, int]]) -> dict[int, tuple[NDArray, NDArray]]:
    """1-minute means of each ``(point_id, lo_ns, hi_ns)``, buckets ``lo <= bucket < hi``, in one query."""
    if not spans:
        return {}
    pids, los, his = (list(x) for x in zip(*spans))
    rows = conn.execute(sa.text(
        "SELECT w.pid, string_agg(timestamptz_send(r.bucket), ''::bytea ORDER BY r.bucket), "
        "string_agg(float8send(r.vsum / r.n), ''::bytea ORDER BY r.bucket) "
        "FROM unnest(CAST(:pids AS int4[]), CAST(:los AS int8[]), CAST(:his AS int8[])) AS w(pid, lo, hi) "
        "JOIN rollup_1m r ON r.point_id = w.pid "
        "AND r.bucket >= timestamptz 'epoch' + w.lo * interval '1 microsecond' "
        "AND r.bucket < timestamptz 'epoch' + w.hi * interval '1 microsecond' "
        # constant bounds as well, so that the planner prunes partitions outside the whole span
        "WHERE r.bucket >= timestamptz 'epoch' + :glo * interval '1 microsecond' "
        "AND r.bucket < timestamptz 'epoch' + :ghi * interval '1 microsecond' AND r.n > 0 "
        "GROUP BY w.pid"),
        {"pids": pids, "los": [v // 1000 for v in los], "his": [v // 1000 for v in his],
         "glo": min(los) // 1000, "ghi": max(his) // 1000}).all()
    out = {}
    for pid, tb, mb in rows:
        t = (np.frombuffer(tb, ">i8").astype(np.int64) + _PG_EPOCH_US) * 1000
        out[int(pid)] = (t, np.frombuffer(mb, ">f8").astype(np.float64))
    return out


def _fetch_next(conn: Connection, spans: Sequence[tuple[int, int]]) -> dict[int, tuple[int, float]]:
    """The first stored minute at or after ``hi_ns`` of each ``(point_id, hi_ns)``: ``(bucket_ns, mean)``."""
    if not spans:
        return {}
    pids, his = (list(x) for x in zip(*spans))
    rows = conn.execute(sa.text(
        "SELECT w.pid, nx.t_us, nx.mean FROM unnest(CAST(:pids AS int4[]), CAST(:his AS int8[])) AS w(pid, hi) "
        "CROSS JOIN LATERAL (SELECT (extract(epoch FROM r.bucket) * 1000000)::int8 AS t_us, r.vsum / r.n AS mean "
        "FROM rollup_1m r WHERE r.point_id = w.pid AND r.n > 0 "
        "AND r.bucket >= timestamptz 'epoch' + w.hi * interval '1 microsecond' ORDER BY r.bucket LIMIT 1) nx"),
        {"pids": pids, "his": [v // 1000 for v in his]}).all()
    return {int(p): (int(t) * 1000, float(m)) for p, t, m in rows}


def _stored(conn: Connection, work: dict[int, _PointWork], rule_ids: set[int]) -> dict[tuple[int, int], list]:
    """Stored alarms of the evaluated (rule, point) pairs that meet each point's region (any end)."""
    if not work:
        return {}
    lo = min(w.lo for w in work.values())
    hi = max(w.hi for w in work.values())
    rows = conn.execute(
        sa.select(Alarm.id, Alarm.rule_id, Alarm.point_id, Alarm.start_ns, Alarm.end_ns, Alarm.peak,
                  Alarm.limit_crossed, Alarm.state)
        .where(Alarm.point_id.in_(list(work)), Alarm.rule_id.in_(sorted(rule_ids)), Alarm.start_ns < hi,
               sa.or_(Alarm.end_ns.is_(None), Alarm.end_ns >= lo))
        .order_by(Alarm.start_ns)).all()
    out: dict[tuple[int, int], list] = {}
    for r in rows:
        w = work[r.point_id]
        if r.start_ns < w.hi and (r.end_ns is None or r.end_ns >= w.lo):
            out.setdefault((r.rule_id, r.point_id), []).append(r)
    return out


def evaluate_alarms(conn: Connection, *, zone_ids: Iterable[int] | None, start_ns: int, end_ns: int,
                    rule_ids: Iterable[int] | None = None) -> int:
    """Evaluate the enabled rules on the 1-minute rollups of ``zone_ids`` written in ``[start_ns, end_ns]``.

    Runs in the caller's transaction (the caller commits). Call it after the rollups of a file
    or a live fold have committed, with the zones and the sample time range just written; calling
    it again on the same data changes nothing and returns 0.

    The region evaluated per point starts ``delay_s`` + 1 min before ``start_ns`` and ends one
    minute after the minute of ``end_ns``; it is widened to cover every stored alarm of the point
    that meets it (so an active alarm is continued, not duplicated) and, as long as a run beyond
    a limit touches one of its edges, further back or forward until the whole run is inside.
    Inside the region the stored alarms of each (rule, point) are made equal to the episodes the
    data holds: unchanged rows stay, an alarm whose run grew, shrank or ended is updated in place
    (keeping its id and acknowledgement), a run not stored yet is inserted, and a stored alarm
    whose run the data no longer holds (the minute means changed) is deleted.

    Parameters
    ----------
    conn : Connection
        In a transaction; advisory locks on the evaluated points serialise concurrent evaluations.
    zone_ids : iterable of int or None
        Zones whose rollups changed; None evaluates every zone.
    start_ns, end_ns : int
        First and last sample time written [ns since the Unix epoch] (``end_ns`` inclusive).
    rule_ids : iterable of int, optional
        Evaluate only these rules (default: every enabled rule).

    Returns
    -------
    int
        Alarm rows inserted, changed or deleted.

    Notes
    -----
    When no enabled rule selects a point of the zones this costs one query (none for an empty
    ``zone_ids``). Otherwise about seven, whatever the number of points and minutes: rules and
    points, locks, stored alarms (twice), minute means, the minute after each region, writes.
    Points whose unit differs from the rule's are skipped (logged on ``backend.alarms``).
    """
    if zone_ids is not None:
        zone_ids = sorted({int(z) for z in zone_ids})
        if not zone_ids:
            return 0
    if end_ns < start_ns:
        raise ValueError(f"end_ns: expected a time at or after start_ns={start_ns}, found {end_ns}")
    q = (sa.select(AlarmRule.id, AlarmRule.name, AlarmRule.low, AlarmRule.high, AlarmRule.unit, AlarmRule.delay_s,
                   Point.id, Point.unit, Point.name, Zone.id, Zone.facility_id, Zone.key)
         .select_from(AlarmRule).join(Zone, sa.true()).join(Point, Point.zone_id == Zone.id)
         .where(AlarmRule.enabled))
    q = _selection(q, facility_id=AlarmRule.facility_id, zone_key=AlarmRule.zone_key, quantity=AlarmRule.quantity,
                   point_name=AlarmRule.point_name)
    if zone_ids is not None:
        q = q.where(Zone.id.in_(zone_ids))
    if rule_ids is not None:
        q = q.where(AlarmRule.id.in_(sorted({int(r) for r in rule_ids})))
    matches = conn.execute(q).all()
    if not matches:
        return 0

    w_lo, w_hi = _floor_min(start_ns), _floor_min(end_ns) + 2 * MINUTE_NS
    work: dict[int, _PointWork] = {}
    for rid, rname, low, high, unit, delay_s, pid, punit, pname, zid, fac, zkey in matches:
        if punit != unit:
            if (rid, pid) not in _warned:  # once per process, not once per live fold
                _warned.add((rid, pid))
                log.warning("alarm rule %r skips point %s/%s/%s: expected unit %r (the rule's), found %r",
                            rname, fac, zkey, pname, unit, punit)
            continue
        lo = w_lo - (max(1, -(-delay_s // 60)) + 1) * MINUTE_NS
        w = work.setdefault(pid, _PointWork(pid, zid, fac, lo, w_hi))
        w.lo = min(w.lo, lo)
        w.rules.append((rid, low, high, delay_s))
    if not work:
        return 0
    rule_set = {r[0] for w in work.values() for r in w.rules}
    conn.execute(sa.text("SELECT count(pg_advisory_xact_lock(:c, k)) FROM (SELECT k FROM unnest(CAST(:ks AS int4[])) "
                         "AS u(k) ORDER BY k) s"), {"c": _LOCK_CLASS, "ks": sorted(work)})

    # widen each region to the stored alarms it meets (the minute before a start and the minute at
    # an end were within limits when they were evaluated, so they bound the widened region)
    for rows in _stored(conn, work, rule_set).values():
        for r in rows:
            w = work[r.point_id]
            w.lo = min(w.lo, r.start_ns - MINUTE_NS)
            if r.end_ns is not None:
                w.hi = max(w.hi, r.end_ns + MINUTE_NS)

    for pid, (t, m) in _fetch(conn, [(w.point_id, w.lo, w.hi) for w in work.values()]).items():
        work[pid].t, work[pid].m = t, m
    for pid, (t, m) in _fetch_next(conn, [(w.point_id, w.hi) for w in work.values()]).items():
        work[pid].next_t, work[pid].next_m = t, m

    # grow regions while a run beyond a limit touches an edge (doubling steps: few queries), at
    # most MAX_EXTEND_NS each way per call
    step = {pid: w.hi - w.lo for pid, w in work.items()}
    lo0 = {pid: w.lo for pid, w in work.items()}
    hi0 = {pid: w.hi for pid, w in work.items()}
    while True:
        back = [w for w in work.values() if w.t.size and w.t[0] == w.lo and w.beyond(float(w.m[0]))]
        fwd = [w for w in work.values() if w.t.size and w.t[-1] == w.hi - MINUTE_NS and w.beyond(float(w.m[-1]))
               and w.next_t == w.hi and w.beyond(w.next_m)]
        for w in [w for w in back if lo0[w.point_id] - w.lo >= MAX_EXTEND_NS]:
            log.warning("alarms: point %d is beyond a limit for more than %d days before %d ns; the episode "
                        "start found is the search limit", w.point_id, MAX_EXTEND_NS // (86_400 * 10**9), w.lo)
            back.remove(w)
        for w in [w for w in fwd if w.hi - hi0[w.point_id] >= MAX_EXTEND_NS]:
            w.next_t = None  # keep the run open: later evaluations continue it
            fwd.remove(w)
        if not back and not fwd:
            break
        for w in (*back, *fwd):
            step[w.point_id] = min(step[w.point_id], MAX_EXTEND_NS)
        spans = []
        for w in back:
            spans.append((w.point_id, w.lo - step[w.point_id], w.lo))
        for w in fwd:
            spans.append((w.point_id, w.hi, w.hi + step[w.point_id]))
        got_back = _fetch(conn, spans[:len(back)])
        got_fwd = _fetch(conn, spans[len(back):])
        for w in back:
            t, m = got_back.get(w.point_id, (np.zeros(0, np.int64), np.zeros(0)))
            w.lo -= step[w.point_id]
            w.t, w.m = np.concatenate([t, w.t]), np.concatenate([m, w.m])
        for w in fwd:
            t, m = got_fwd.get(w.point_id, (np.zeros(0, np.int64), np.zeros(0)))
            w.hi += step[w.point_id]
            w.t, w.m = np.concatenate([w.t, t]), np.concatenate([w.m, m])
            w.next_t, w.next_m = None, math.nan
        for pid, (t, m) in _fetch_next(conn, [(w.point_id, w.hi) for w in fwd]).items():
            work[pid].next_t, work[pid].next_m = t, m
        for w in (*back, *fwd):
            step[w.point_id] *= 2

    stored = _stored(conn, work, rule_set)
    inserts: list[dict] = []
    updates: list[dict] = []
    deletes: list[int] = []
    for w in work.values():
        for rid, low, high, delay_s in w.rules:
            found = find_episodes(w.t, w.m, low=low, high=high, delay_s=delay_s, open_end=w.next_t is None)
            old = [r for r in stored.get((rid, w.point_id), []) if w.lo <= r.start_ns < w.hi]
            ins, upd, dele = _reconcile(found, old)
            inserts += [dict(rule_id=rid, point_id=w.point_id, facility_id=w.facility_id, zone_id=w.zone_id,
                             start_ns=e.start_ns, end_ns=e.end_ns, peak=e.peak, limit_crossed=e.limit_crossed,
                             state=e.state) for e in ins]
            updates += [dict(b_id=aid, start_ns=e.start_ns, end_ns=e.end_ns, peak=e.peak,
                             limit_crossed=e.limit_crossed, state=e.state) for aid, e in upd]
            deletes += dele
    if deletes:
        conn.execute(sa.delete(Alarm).where(Alarm.id.in_(deletes)))
    if updates:
        conn.execute(sa.update(Alarm).where(Alarm.id == sa.bindparam("b_id")), updates)
    if inserts:
        conn.execute(sa.insert(Alarm), inserts)
    return len(inserts) + len(updates) + len(deletes)


def _reconcile(found: list[Episode], old: list) -> tuple[list[Episode], list[tuple[int, Episode]], list[int]]:
    """Match stored alarms (rows with ``id, start_ns, end_ns, peak, limit_crossed``) to ``found`` episodes.

    A stored alarm with the same start is the same episode; a remaining episode takes over the
    earliest remaining stored alarm it overlaps (its run changed: it keeps the row). Returns the
    episodes to insert, the ``(alarm id, episode)`` rows to update (only those that differ) and
    the alarm ids to delete.
    """
    by_start = {r.start_ns: r for r in old}
    used: set[int] = set()
    pairs: list[tuple[Any, Episode]] = []
    rest: list[Episode] = []
    for e in found:
        r = by_start.get(e.start_ns)
        if r is not None:
            used.add(r.id)
            pairs.append((r, e))
        else:
            rest.append(e)
    ins = []
    for e in rest:
        e_end = math.inf if e.end_ns is None else e.end_ns
        cand = [r for r in old if r.id not in used and r.start_ns < e_end
                and (r.end_ns is None or r.end_ns > e.start_ns)]
        if cand:
            used.add(cand[0].id)
            pairs.append((cand[0], e))
        else:
            ins.append(e)
    upd = [(r.id, e) for r, e in pairs
           if (r.start_ns, r.end_ns, r.peak, r.limit_crossed, r.state) != (e.start_ns, e.end_ns, e.peak,
                                                                            e.limit_crossed, e.state)]
    dele = [r.id for r in old if r.id not in used]
    return ins, upd, dele


def evaluate_range(conn: Connection, *, zone_ids: Iterable[int] | None, start_ns: int, end_ns: int,
                   rule_ids: Iterable[int] | None = None, chunk_s: int = 86_400) -> int:
    """:func:`evaluate_alarms` over a long window, one ``chunk_s`` piece at a time (bounded memory).

    Pieces run in order in the caller's transaction; each continues the alarms of the one before,
    so the result equals one evaluation of the whole window. Returns the sum of the rows written.
    """
    if chunk_s <= 0:
        raise ValueError(f"chunk_s: expected a positive number of seconds, found {chunk_s}")
    zones = None if zone_ids is None else sorted({int(z) for z in zone_ids})
    rules = None if rule_ids is None else sorted({int(r) for r in rule_ids})
    total = 0
    s = int(start_ns)
    while s <= end_ns:
        e = min(int(end_ns), s + chunk_s * 10**9 - 1)
        total += evaluate_alarms(conn, zone_ids=zones, start_ns=s, end_ns=e, rule_ids=rules)
        s = e + 1
    return total
