"""L3 autonomy: small setpoint changes inside the paper's guardrails, logged and undoable.

Paper, Section IV, Table "L3 Autonomy Guardrails": an L3 system may move air temperature ±2 °C
and relative humidity ±5 % from the recipe, irrigation volume ±20 % and EC ±0.3 mS/cm; it may
never change the photoperiod or the growth-stage transitions. The bounds are those of
:class:`twin.control.guardrails.Guardrails` (the edge checks the same table), applied by building
the recipe with the change and running :func:`twin.control.guardrails.check_recipe` with
``autonomy="L3"`` against the facility's current recipe: the bound is always relative to the
recipe, so repeated small steps cannot walk a setpoint out of it.

A parameter is a stage field, ``t_max_c`` (the stage in force: the running growth cycle's day,
else the first stage) or ``stages[1].t_max_c``; the L3 parameters are :data:`L3_PARAMETERS`.
Each change is a row of ``autonomous_actions`` (old and new value, reason, confidence) and an
audit entry ``l3.setpoint_changed``; :func:`undo_l3` marks it undone (``l3.undone``) and the
value returns to what it was before. Only the latest active change of a parameter can be undone.
Changes made before the facility's current recipe was assigned no longer apply.

**The edge.** :func:`apply_and_publish` / :func:`undo_and_publish` (what the API and ``canopy
recipe l3`` run) log the change (or undo) and commit it first, then publish the facility's
*effective recipe* (:func:`effective_body`: the recipe in force with the active facility-wide
L3 overrides applied) to the edge exactly as a deployment does
(:func:`backend.workflow.send_to_edge`: ``canopy/<facility>/recipe``, the edge validates it
against its own guardrails and answers on ``canopy/<facility>/ack``), and store the answer on the
action (``edge_status`` / ``edge``, for the undo ``undo_edge_status`` / ``undo_edge``) with an
audit entry ``l3.edge_<status>`` / ``l3.undo_edge_<status>``:

- ``acked``: the edge runs the effective recipe;
- ``refused``: ``edge.reason`` is the edge's reason; the change is not in force (a refused
  change is no longer active: the effective recipe and value leave it out; a refused undo puts
  the change back in force, since the edge still runs it);
- ``no_ack``: no answer within the timeout; the logged change (or undo) stays as it is and
  ``edge.detail`` says so: whether the edge runs it is unknown until the next publish;
- ``not_sent``: a zone-scoped change (``zone_id``: the edge takes one recipe per facility, so a
  zone's override cannot be carried; it is logged only), or no Zenoh endpoint was configured or
  the publish failed (``edge.detail``).

:func:`apply_l3` / :func:`undo_l3` alone (in the caller's transaction) only log; a change logged
so has ``edge_status = 'pending'`` until published.
"""

from __future__ import annotations

import copy
import math
import re
import time
from datetime import datetime, timezone
from typing import Any, Union

import sqlalchemy as sa
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from twin.control.guardrails import Guardrails, check_recipe

from . import audit
from .db.models_workflow import AutonomousAction, GrowthCycle
from .errors import BackendError, Conflict, NotFound
from .principal import AccessRefused, Principal
from .recipes import current_assignment, current_recipe, validate_recipe

__all__ = ["L3_PARAMETERS", "NEVER", "EDGE_STATUSES", "L3Refused", "L3Invalid", "apply_l3", "undo_l3",
           "apply_and_publish", "undo_and_publish", "effective_body", "active_actions", "effective_value",
           "list_actions", "action_dict"]

L3_PARAMETERS = ("t_min_c", "t_max_c", "rh_min_pct", "rh_max_pct", "ec_ms_cm", "irrigation.volume_l_m2")
"""Stage fields an L3 change may move (paper's Table: T, RH, irrigation volume, EC)."""
NEVER = {"photoperiod_h": "photoperiod", "duration_days": "growth-stage transitions",
         "name": "growth-stage transitions", "stage": "growth-stage transitions"}
"""Fields L3 may never change, with the paper's wording."""
EDGE_STATUSES = ("pending", "acked", "refused", "no_ack", "not_sent")
"""What the edge answered to an L3 change or undo (``autonomous_actions.edge_status``)."""
SYSTEM = "system"
_PATH = re.compile(r"^(?:stages\[(\d+)\]\.)?([a-z_][a-z0-9_]*(?:\.[a-z_0-9]+)?)$")

Actor = Union[Principal, str]


class L3Refused(AccessRefused):
    """The change is outside the L3 guardrails (403); the message names the rule and the bound."""


class L3Invalid(BackendError, ValueError):
    """The request itself is malformed (422): unknown parameter, bad number, confidence or reason."""


def _actor(who: Actor, facility_id: str, action: str) -> str:
    if isinstance(who, Principal):
        who.require("agronomist", facility_id, action=action)
        return who.name
    if who != SYSTEM:
        raise L3Invalid(f"actor: expected a Principal or {SYSTEM!r} (the L3 controller), found {who!r}")
    return SYSTEM


def _stage_in_force(session: Session, facility_id: str, recipe, now_ns: int) -> int:
    c = session.execute(sa.select(GrowthCycle).where(GrowthCycle.facility_id == facility_id,
                                                     GrowthCycle.ended_ns.is_(None))
                        .order_by(GrowthCycle.started_ns.desc()).limit(1)).scalars().first()
    if c is None:
        return 0
    day = max(0.0, (now_ns - c.started_ns) / 86_400e9)
    acc = 0.0
    for i, s in enumerate(recipe.stages):
        acc += s.duration_days
        if day < acc:
            return i
    return len(recipe.stages) - 1


def _parse(session: Session, facility_id: str, parameter: str, recipe, now_ns: int) -> tuple[int, str]:
    m = _PATH.match(parameter) if isinstance(parameter, str) else None
    if m is None:
        raise L3Invalid(f"parameter: expected a stage field such as 't_max_c' or 'stages[1].t_max_c', "
                        f"found {parameter!r}")
    idx = int(m.group(1)) if m.group(1) is not None else _stage_in_force(session, facility_id, recipe, now_ns)
    field = m.group(2)
    if field in NEVER:
        raise L3Refused(f"L3 change of {parameter}: refused by rule 'L3 guardrails': {NEVER[field]} may never be "
                        f"modified autonomously (paper, Table 'L3 Autonomy Guardrails')")
    if field not in L3_PARAMETERS:
        raise L3Invalid(f"parameter: expected one of {', '.join(L3_PARAMETERS)} (optionally 'stages[i].'), "
                        f"found {field!r}")
    if not 0 <= idx < len(recipe.stages):
        raise L3Invalid(f"parameter: stage index expected within [0, {len(recipe.stages) - 1}], found {idx}")
    return idx, field


def _get(body: dict, idx: int, field: str) -> float:
    node = body["stages"][idx]
    for k in field.split("."):
        node = node[k]
    return float(node)


def _set(body: dict, idx: int, field: str, value: float) -> None:
    node = body["stages"][idx]
    keys = field.split(".")
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value


def active_actions(session: Session, facility_id: str, *, zone_id: str | None = None,
                   parameter: str | None = None) -> list[AutonomousAction]:
    """Changes not undone, not refused by the edge and made since the facility's current recipe
    was assigned, oldest first (``zone_id`` only narrows together with ``parameter``)."""
    a = current_assignment(session, facility_id)
    q = sa.select(AutonomousAction).where(AutonomousAction.facility_id == facility_id,
                                          AutonomousAction.undone_at.is_(None),
                                          sa.or_(AutonomousAction.edge_status.is_(None),
                                                 AutonomousAction.edge_status != "refused"))
    if a is not None:
        q = q.where(AutonomousAction.t >= a.assigned_at)
    if parameter is not None:
        q = q.where(AutonomousAction.parameter == parameter)
        q = q.where(AutonomousAction.zone_id.is_(None) if zone_id is None else AutonomousAction.zone_id == zone_id)
    return list(session.execute(q.order_by(AutonomousAction.id)).scalars())


def effective_value(session: Session, facility_id: str, path: str, recipe_value: float,
                    zone_id: str | None = None) -> float:
    act = active_actions(session, facility_id, zone_id=zone_id, parameter=path)
    return act[-1].new_value if act else recipe_value


def apply_l3(session: Session, who: Actor, facility_id: str, parameter: str, new_value: float, *, reason: str,
             confidence: float, zone_id: str | None = None, now_ns: int | None = None) -> AutonomousAction:
    """Change one setpoint within the L3 guardrails (module docstring); returns the logged action.

    ``who`` is a Principal (agronomist on the facility) or ``"system"`` (the L3 controller)."""
    actor = _actor(who, facility_id, f"L3 change on facility {facility_id!r}")
    if isinstance(new_value, bool) or not isinstance(new_value, (int, float)) or not math.isfinite(new_value):
        raise L3Invalid(f"new_value: expected a finite number, found {new_value!r}")
    if isinstance(confidence, bool) or not isinstance(confidence, (int, float)) or not 0 <= confidence <= 1:
        raise L3Invalid(f"confidence: expected a number within [0, 1], found {confidence!r}")
    if not isinstance(reason, str) or not reason.strip():
        raise L3Invalid("reason: expected a non-empty reason for the change, found an empty one")
    if zone_id is not None and (not isinstance(zone_id, str) or not 1 <= len(zone_id) <= 64):
        raise L3Invalid(f"zone_id: expected 1 to 64 characters, found {zone_id!r}")
    base = current_recipe(session, facility_id)
    if base is None:
        raise L3Invalid(f"facility {facility_id!r} runs no recipe: L3 changes are relative to a recipe")
    recipe = validate_recipe(base.body)
    t = time.time_ns() if now_ns is None else now_ns
    idx, field = _parse(session, facility_id, parameter, recipe, t)
    path = f"stages[{idx}].{field}"
    session.execute(sa.text("SELECT pg_advisory_xact_lock(hashtext(:k))"), {"k": f"canopy:l3:{facility_id}:{path}"})
    recipe_value = _get(base.body, idx, field)
    old = effective_value(session, facility_id, path, recipe_value, zone_id)
    if math.isclose(old, float(new_value), abs_tol=1e-12):
        raise L3Invalid(f"new_value: {path} is already {old}; the change would do nothing")
    changed = copy.deepcopy(base.body)
    _set(changed, idx, field, float(new_value))
    decision = check_recipe(changed, current=recipe, guardrails=Guardrails(autonomy="L3"))
    if not decision.accepted:
        raise L3Refused(f"L3 change of {path} to {new_value}: refused by rule 'L3 guardrails': {decision.reason}")
    act = AutonomousAction(facility_id=facility_id, zone_id=zone_id, parameter=path, old_value=old,
                           new_value=float(new_value), reason=reason.strip(), confidence=float(confidence),
                           t=datetime.now(timezone.utc), edge_status="pending")
    session.add(act)
    session.flush()
    audit.append(session, actor=actor, kind="l3.setpoint_changed", subject=f"l3:{act.id}",
                 payload={"facility_id": facility_id, "zone_id": zone_id, "parameter": path, "old": old,
                          "new": float(new_value), "recipe_value": recipe_value, "reason": act.reason,
                          "confidence": act.confidence, "recipe": f"{base.recipe_id}@{base.version}"})
    return act


def undo_l3(session: Session, who: Actor, action_id: int, *, reason: str = "") -> AutonomousAction:
    """Undo an L3 change: the parameter returns to the action's old value."""
    act = session.get(AutonomousAction, action_id, with_for_update=True)
    if act is None:
        raise NotFound(f"L3 action {action_id}: not stored")
    actor = _actor(who, act.facility_id, f"undo L3 action {action_id}")
    if act.undone_at is not None:
        raise Conflict(f"L3 action {action_id} was already undone at {act.undone_at.isoformat()} by {act.undone_by}")
    later = [a for a in active_actions(session, act.facility_id, zone_id=act.zone_id, parameter=act.parameter)
             if a.id > act.id]
    if later:
        raise Conflict(f"L3 action {action_id}: {act.parameter} was changed again by action {later[-1].id}; "
                       f"undo that one first")
    if act.edge_status == "refused":
        raise Conflict(f"L3 action {action_id}: the edge refused it ({(act.edge or {}).get('reason')}); "
                       f"it never was in force, there is nothing to undo")
    act.undone_at, act.undone_by = datetime.now(timezone.utc), actor
    act.undo_edge_status, act.undo_edge = "pending", None
    session.flush()
    audit.append(session, actor=actor, kind="l3.undone", subject=f"l3:{act.id}",
                 payload={"facility_id": act.facility_id, "zone_id": act.zone_id, "parameter": act.parameter,
                          "restored": act.old_value, "undone_value": act.new_value, "reason": reason})
    return act


def action_dict(a: AutonomousAction) -> dict:
    return {"id": a.id, "facility_id": a.facility_id, "zone_id": a.zone_id, "t": a.t.isoformat(),
            "parameter": a.parameter, "old_value": a.old_value, "new_value": a.new_value, "reason": a.reason,
            "confidence": a.confidence, "undone_at": a.undone_at.isoformat() if a.undone_at else None,
            "undone_by": a.undone_by, "edge": {"status": a.edge_status, **(a.edge or {})},
            "undo_edge": None if a.undo_edge_status is None else {"status": a.undo_edge_status, **(a.undo_edge or {})}}


def list_actions(session: Session, facility_id: str, *, limit: int = 100) -> list[AutonomousAction]:
    return list(session.execute(sa.select(AutonomousAction).where(AutonomousAction.facility_id == facility_id)
                                .order_by(AutonomousAction.id.desc()).limit(limit)).scalars())


# ------------------------------------------------------------------------------- the edge


def effective_body(session: Session, facility_id: str) -> dict | None:
    """The facility's recipe body with its active facility-wide L3 overrides applied (oldest
    first, so the latest change of a parameter wins); None when it runs no recipe. Zone-scoped
    changes are not in it: a facility recipe has no per-zone setpoints."""
    base = current_recipe(session, facility_id)
    if base is None:
        return None
    body = copy.deepcopy(base.body)
    for a in active_actions(session, facility_id):
        m = _PATH.match(a.parameter)
        if a.zone_id is None and m is not None and m.group(1) is not None:
            _set(body, int(m.group(1)), m.group(2), a.new_value)
    return body


def _publish(engine: Engine, action_id: int, step: str, actor: str, *, zenoh_session: Any,
             timeout_s: float) -> AutonomousAction:
    """Publish the facility's effective recipe after an L3 change or undo (``step`` apply |
    undo) and store the edge's answer on the action (module docstring)."""
    from twin.telemetry.keyspace import ack_key

    from .workflow import send_to_edge  # noqa: PLC0415 - workflow's one send/ack path

    with Session(engine) as s:
        act = s.get(AutonomousAction, action_id)
        facility_id, zone_id = act.facility_id, act.zone_id
        body = None if zone_id is not None else effective_body(s, facility_id)
    t_sent = datetime.now(timezone.utc)
    ack, detail = None, None
    if zone_id is not None:
        detail = (f"zone-scoped change (zone {zone_id!r}): the edge takes one recipe per facility on "
                  f"canopy/{facility_id}/recipe, which cannot carry one zone's setpoint; logged, not published")
    elif body is None:
        detail = f"facility {facility_id!r} runs no recipe to publish"
    else:
        try:
            ack = send_to_edge(zenoh_session, facility_id, body, timeout_s)
        except Exception as exc:  # noqa: BLE001 - the logged change must stay, with why it was not sent
            detail = f"not published: {exc}"
    if detail is not None:
        status = "not_sent"
    elif ack is None:
        status = "no_ack"
        detail = (f"no acknowledgement from facility {facility_id!r}'s edge on {ack_key(facility_id)} within "
                  f"{timeout_s} s; the {'change' if step == 'apply' else 'undo'} stays logged, whether the edge "
                  f"runs it is unknown")
    else:
        status = "acked" if ack["accepted"] else "refused"
    outcome = {"recipe_id": None if body is None else body.get("id"), "sent_at": t_sent.isoformat(),
               "timeout_s": timeout_s, "ack": ack, "reason": None if ack is None else ack.get("reason"),
               "detail": detail}
    with Session(engine, expire_on_commit=False) as s, s.begin():
        act = s.get(AutonomousAction, action_id, with_for_update=True)
        payload = {"facility_id": facility_id, "zone_id": zone_id, "parameter": act.parameter,
                   "status": status, **outcome}
        if step == "apply":
            act.edge_status, act.edge = status, outcome
            audit.append(s, actor=actor, kind=f"l3.edge_{status}", subject=f"l3:{act.id}",
                         payload={**payload, "value": act.new_value})
        else:
            act.undo_edge_status, act.undo_edge = status, outcome
            if status == "refused":  # the edge still runs the change: it is in force again
                act.undone_at, act.undone_by = None, None
            audit.append(s, actor=actor, kind=f"l3.undo_edge_{status}", subject=f"l3:{act.id}",
                         payload={**payload, "restored": act.old_value, "reinstated": status == "refused"})
    return act


def apply_and_publish(engine: Engine, who: Actor, facility_id: str, parameter: str, new_value: float, *,
                      reason: str, confidence: float, zone_id: str | None = None, zenoh_session: Any = None,
                      timeout_s: float = 10.0, now_ns: int | None = None) -> AutonomousAction:
    """:func:`apply_l3`, committed, then the effective recipe published to the edge and its
    answer stored on the action (module docstring, "The edge"); returns the action.
    ``zenoh_session`` None: one is opened from the ``CANOPY_ZENOH_*`` settings."""
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) or not 0 < timeout_s <= 600:
        raise L3Invalid(f"timeout_s: expected within (0, 600] s, found {timeout_s!r}")
    with Session(engine) as s, s.begin():
        act = apply_l3(s, who, facility_id, parameter, new_value, reason=reason, confidence=confidence,
                       zone_id=zone_id, now_ns=now_ns)
        action_id = act.id
    actor = who.name if isinstance(who, Principal) else SYSTEM
    return _publish(engine, action_id, "apply", actor, zenoh_session=zenoh_session, timeout_s=timeout_s)


def undo_and_publish(engine: Engine, who: Actor, action_id: int, *, reason: str = "", zenoh_session: Any = None,
                     timeout_s: float = 10.0) -> AutonomousAction:
    """:func:`undo_l3`, committed, then the effective recipe without the change published to the
    edge and its answer stored on the action (module docstring, "The edge")."""
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) or not 0 < timeout_s <= 600:
        raise L3Invalid(f"timeout_s: expected within (0, 600] s, found {timeout_s!r}")
    with Session(engine) as s, s.begin():
        undo_l3(s, who, action_id, reason=reason)
    actor = who.name if isinstance(who, Principal) else SYSTEM
    return _publish(engine, action_id, "undo", actor, zenoh_session=zenoh_session, timeout_s=timeout_s)
