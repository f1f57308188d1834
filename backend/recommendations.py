"""L2 recommendations: a suggested recipe change with its confidence and evidence, which a person
accepts (it becomes a draft L4 proposal), dismisses or schedules; :func:`why` explains one.

**Dismissal rule.** Recommendations are grouped by ``similarity_key``, the changed parameter and
the direction (``stages[1].vpd_day_kpa:up``). A new recommendation is stored only when its
confidence reaches the group's threshold at that moment::

    threshold = BASE_THRESHOLD + DISMISSAL_STEP × (dismissals of the same key on the facility
                                                   in the last DISMISSAL_WINDOW_DAYS days)

i.e. 0.5, then +0.1 per dismissal in 30 days: after three dismissals only recommendations with
confidence ≥ 0.8 are shown; after five, none (a confidence cannot exceed 1). A suppressed
recommendation is not stored; :func:`recommend` says so and why.

Evidence is ``{"analogous_cycles": N, "whatif_id": id or null, "fleet_prior": text or null}``:
"based on N analogous cycles", the what-if run that simulated the change, and what the fleet's
prior says.
"""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session

from . import audit
from .db.models_twin import WhatIfRun
from .db.models_workflow import Recommendation
from .errors import BackendError, NotFound
from .principal import Principal
from .recipes import current_recipe

__all__ = ["BASE_THRESHOLD", "DISMISSAL_STEP", "DISMISSAL_WINDOW_DAYS", "RecommendationInvalid", "Recommended",
           "threshold", "similarity_key", "recommend", "accept", "dismiss", "schedule", "why", "list_open"]

BASE_THRESHOLD = 0.5
"""Confidence a recommendation needs with no recent dismissals of its kind [-]."""
DISMISSAL_STEP = 0.1
"""Rise of the threshold per dismissal of the same similarity key [-]."""
DISMISSAL_WINDOW_DAYS = 30
"""How long a dismissal keeps raising the threshold [day]."""
_PATH = re.compile(r"^stages\[(\d+)\]\.([a-z_][a-z0-9_]*(?:\.[a-z_0-9]+)?)$")
_EVIDENCE_KEYS = {"analogous_cycles", "whatif_id", "fleet_prior", "notes"}


class RecommendationInvalid(BackendError, ValueError):
    """The change, confidence or evidence is malformed (422)."""


@dataclass(frozen=True)
class Recommended:
    """What :func:`recommend` did: the stored recommendation, or None when it was suppressed."""

    recommendation: Recommendation | None
    threshold: float
    similarity_key: str
    reason: str

    @property
    def suppressed(self) -> bool:
        return self.recommendation is None


def _now() -> datetime:
    return datetime.now(timezone.utc)


def _node(body: dict, idx: int, field: str) -> Any:
    node = body["stages"][idx]
    for k in field.split("."):
        node = node[k]
    return node


def _check_change(body: dict, change: Any) -> tuple[str, float, float]:
    if not isinstance(change, dict) or set(change) - {"parameter", "value"} or "parameter" not in change \
            or "value" not in change:
        raise RecommendationInvalid(f"change: expected {{'parameter': 'stages[i].field', 'value': number}}, "
                                    f"found {change!r}")
    path, value = change["parameter"], change["value"]
    m = _PATH.match(path) if isinstance(path, str) else None
    if m is None:
        raise RecommendationInvalid(f"change.parameter: expected 'stages[i].field', found {path!r}")
    idx, field = int(m.group(1)), m.group(2)
    if idx >= len(body["stages"]):
        raise RecommendationInvalid(f"change.parameter: stage index expected within [0, {len(body['stages']) - 1}], "
                                    f"found {idx}")
    try:
        old = _node(body, idx, field)
    except (KeyError, TypeError):
        raise RecommendationInvalid(f"change.parameter: the recipe has no field {path!r}") from None
    if isinstance(old, bool) or not isinstance(old, (int, float)):
        raise RecommendationInvalid(f"change.parameter: {path} is not a number ({old!r})")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise RecommendationInvalid(f"change.value: expected a finite number, found {value!r}")
    if math.isclose(float(old), float(value), abs_tol=1e-12):
        raise RecommendationInvalid(f"change.value: {path} is already {old}; the change would do nothing")
    return path, float(old), float(value)


def _check_evidence(evidence: Any) -> dict:
    if not isinstance(evidence, dict) or set(evidence) - _EVIDENCE_KEYS:
        raise RecommendationInvalid(f"evidence: expected keys among {sorted(_EVIDENCE_KEYS)}, found {evidence!r}")
    n = evidence.get("analogous_cycles", 0)
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise RecommendationInvalid(f"evidence.analogous_cycles: expected an integer >= 0, found {n!r}")
    w = evidence.get("whatif_id")
    if w is not None and (isinstance(w, bool) or not isinstance(w, int) or w < 1):
        raise RecommendationInvalid(f"evidence.whatif_id: expected a what-if run id (integer >= 1), found {w!r}")
    fp = evidence.get("fleet_prior")
    if fp is not None and not isinstance(fp, (str, dict)):
        raise RecommendationInvalid(f"evidence.fleet_prior: expected text or an object, found {type(fp).__name__}")
    return {"analogous_cycles": n, "whatif_id": w, "fleet_prior": fp, **({"notes": evidence["notes"]}
                                                                         if "notes" in evidence else {})}


def similarity_key(parameter: str, old: float, new: float) -> str:
    return f"{parameter}:{'up' if new > old else 'down'}"


def threshold(session: Session, facility_id: str, key: str, *, now: datetime | None = None) -> float:
    """The confidence a new recommendation of ``key`` needs now (module docstring)."""
    since = (now or _now()) - timedelta(days=DISMISSAL_WINDOW_DAYS)
    n = session.execute(sa.select(sa.func.count()).select_from(Recommendation).where(
        Recommendation.facility_id == facility_id, Recommendation.similarity_key == key,
        Recommendation.status == "dismissed", Recommendation.decided_at >= since)).scalar_one()
    return round(BASE_THRESHOLD + DISMISSAL_STEP * int(n), 6)


def recommend(session: Session, facility_id: str, change: dict, confidence: float, evidence: dict, *,
              actor: str = "system") -> Recommended:
    """Store an L2 recommendation unless recent dismissals of its kind suppress it."""
    base = current_recipe(session, facility_id)
    if base is None:
        raise RecommendationInvalid(f"facility {facility_id!r} runs no recipe: nothing to recommend a change to")
    if isinstance(confidence, bool) or not isinstance(confidence, (int, float)) or not 0 <= confidence <= 1:
        raise RecommendationInvalid(f"confidence: expected a number within [0, 1], found {confidence!r}")
    path, old, new = _check_change(base.body, change)
    ev = _check_evidence(evidence)
    key = similarity_key(path, old, new)
    th = threshold(session, facility_id, key)
    if confidence < th:
        return Recommended(None, th, key, f"suppressed: confidence {confidence:.2f} is below {th:.2f}, the threshold "
                           f"of {key} after recent dismissals")
    r = Recommendation(facility_id=facility_id, similarity_key=key,
                       change={"parameter": path, "old": old, "value": new,
                               "recipe": f"{base.recipe_id}@{base.version}", "base_version_id": base.id},
                       confidence=float(confidence), evidence=ev, status="open", threshold=th)
    session.add(r)
    session.flush()
    audit.append(session, actor=actor, kind="l2.recommended", subject=f"recommendation:{r.id}",
                 payload={"facility_id": facility_id, "change": r.change, "confidence": r.confidence,
                          "evidence": ev, "threshold": th, "similarity_key": key})
    return Recommended(r, th, key, f"stored: confidence {confidence:.2f} reaches the threshold {th:.2f}")


def _get(session: Session, rec_id: int) -> Recommendation:
    r = session.get(Recommendation, rec_id, with_for_update=True)
    if r is None:
        raise NotFound(f"recommendation {rec_id}: not stored")
    return r


def _open(r: Recommendation, step: str, allowed=("open", "scheduled")) -> None:
    if r.status not in allowed:
        from .workflow import IllegalTransition

        raise IllegalTransition(f"{step}: recommendation {r.id} is {r.status!r}; {step} needs "
                                f"{' or '.join(repr(a) for a in allowed)}")


def accept(session: Session, principal: Principal, rec_id: int):
    """Accept: a draft proposal (autonomy ``L2``) with the change applied to the facility's current
    recipe; it then goes through simulation and L4 approval like any proposal."""
    from .workflow import propose

    r = _get(session, rec_id)
    principal.require("agronomist", r.facility_id, action=f"accept recommendation {r.id}")
    _open(r, "accept")
    base = current_recipe(session, r.facility_id)
    body = copy.deepcopy(base.body)
    m = _PATH.match(r.change["parameter"])
    idx, keys = int(m.group(1)), m.group(2).split(".")
    node = body["stages"][idx]
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = r.change["value"]
    p = propose(session, principal, r.facility_id, body, autonomy="L2", note=f"from recommendation {r.id}")
    r.status, r.proposal_id, r.decided_by, r.decided_at = "accepted", p.id, principal.name, _now()
    session.flush()
    audit.append(session, actor=principal.name, kind="l2.accepted", subject=f"recommendation:{r.id}",
                 payload={"facility_id": r.facility_id, "proposal_id": p.id, "change": r.change})
    return p


def dismiss(session: Session, principal: Principal, rec_id: int, reason: str = "") -> Recommendation:
    """Dismiss: stored, and similar recommendations need a higher confidence for 30 days."""
    r = _get(session, rec_id)
    if not (principal.has("agronomist", r.facility_id) or principal.has("approver", r.facility_id)):
        principal.require("agronomist", r.facility_id, action=f"dismiss recommendation {r.id}")
    _open(r, "dismiss")
    r.status, r.decided_by, r.decided_at = "dismissed", principal.name, _now()
    session.flush()
    th = threshold(session, r.facility_id, r.similarity_key)
    audit.append(session, actor=principal.name, kind="l2.dismissed", subject=f"recommendation:{r.id}",
                 payload={"facility_id": r.facility_id, "reason": reason, "similarity_key": r.similarity_key,
                          "threshold_now": th})
    return r


def schedule(session: Session, principal: Principal, rec_id: int, when: datetime) -> Recommendation:
    """Schedule for later review (``when`` in the future, timezone-aware)."""
    r = _get(session, rec_id)
    principal.require("agronomist", r.facility_id, action=f"schedule recommendation {r.id}")
    _open(r, "schedule", ("open", "scheduled"))
    if not isinstance(when, datetime) or when.tzinfo is None or when <= _now():
        raise RecommendationInvalid(f"when: expected a future time with a timezone, found {when!r}")
    r.status, r.scheduled_for, r.decided_by = "scheduled", when, principal.name
    session.flush()
    audit.append(session, actor=principal.name, kind="l2.scheduled", subject=f"recommendation:{r.id}",
                 payload={"facility_id": r.facility_id, "scheduled_for": when.isoformat()})
    return r


def rec_dict(r: Recommendation) -> dict:
    return {"id": r.id, "facility_id": r.facility_id, "similarity_key": r.similarity_key, "change": r.change,
            "confidence": r.confidence, "evidence": r.evidence, "status": r.status, "threshold": r.threshold,
            "created_at": r.created_at.isoformat() if r.created_at else None, "decided_by": r.decided_by,
            "scheduled_for": r.scheduled_for.isoformat() if r.scheduled_for else None, "proposal_id": r.proposal_id}


def why(session: Session, rec_id: int) -> dict:
    """Why this recommendation: the change, its evidence in words, the threshold it met."""
    r = session.get(Recommendation, rec_id)
    if r is None:
        raise NotFound(f"recommendation {rec_id}: not stored")
    ev = r.evidence or {}
    c = r.change
    lines = [f"change {c['parameter']} from {c['old']} to {c['value']} ({c.get('recipe')})",
             f"based on {ev.get('analogous_cycles', 0)} analogous cycle(s)"]
    run = session.get(WhatIfRun, ev["whatif_id"]) if ev.get("whatif_id") else None
    if ev.get("whatif_id"):
        lines.append(f"what-if run {ev['whatif_id']}: " + (f"{run.status}, twin {run.twin_version}, calibration "
                                                           f"{run.calibration_id}" if run else "not stored"))
    if ev.get("fleet_prior") is not None:
        lines.append(f"fleet prior: {ev['fleet_prior']}")
    lines.append(f"confidence {r.confidence:.2f}; it needed {r.threshold:.2f} when made "
                 f"({r.similarity_key}; +{DISMISSAL_STEP} per dismissal in {DISMISSAL_WINDOW_DAYS} days)")
    return {**rec_dict(r), "why": lines,
            "whatif": None if run is None else {"id": run.id, "status": run.status, "result": run.result},
            "threshold_now": threshold(session, r.facility_id, r.similarity_key)}


def list_open(session: Session, principal: Principal, facility_id: str | None = None) -> list[Recommendation]:
    q = sa.select(Recommendation).where(Recommendation.status.in_(("open", "scheduled"))).order_by(Recommendation.id)
    if facility_id is not None:
        q = q.where(Recommendation.facility_id == facility_id)
    return [r for r in session.execute(q).scalars()
            if principal.has("agronomist", r.facility_id) or principal.has("approver", r.facility_id)]
