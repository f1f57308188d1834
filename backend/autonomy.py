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
"""

from __future__ import annotations

import copy
import math
import re
import time
from datetime import datetime, timezone
from typing import Union

import sqlalchemy as sa
from sqlalchemy.orm import Session

from twin.control.guardrails import Guardrails, check_recipe

from . import audit
from .db.models_workflow import AutonomousAction, GrowthCycle
from .errors import BackendError, Conflict, NotFound
from .principal import AccessRefused, Principal
from .recipes import current_assignment, current_recipe, validate_recipe

__all__ = ["L3_PARAMETERS", "NEVER", "L3Refused", "L3Invalid", "apply_l3", "undo_l3", "active_actions",
           "effective_value", "list_actions"]

L3_PARAMETERS = ("t_min_c", "t_max_c", "rh_min_pct", "rh_max_pct", "ec_ms_cm", "irrigation.volume_l_m2")
"""Stage fields an L3 change may move (paper's Table: T, RH, irrigation volume, EC)."""
NEVER = {"photoperiod_h": "photoperiod", "duration_days": "growth-stage transitions",
         "name": "growth-stage transitions", "stage": "growth-stage transitions"}
"""Fields L3 may never change, with the paper's wording."""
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
    """Changes not undone and made since the facility's current recipe was assigned, oldest first."""
    a = current_assignment(session, facility_id)
    q = sa.select(AutonomousAction).where(AutonomousAction.facility_id == facility_id,
                                          AutonomousAction.undone_at.is_(None))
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
                           t=datetime.now(timezone.utc))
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
    act.undone_at, act.undone_by = datetime.now(timezone.utc), actor
    session.flush()
    audit.append(session, actor=actor, kind="l3.undone", subject=f"l3:{act.id}",
                 payload={"facility_id": act.facility_id, "zone_id": act.zone_id, "parameter": act.parameter,
                          "restored": act.old_value, "undone_value": act.new_value, "reason": reason})
    return act


def action_dict(a: AutonomousAction) -> dict:
    return {"id": a.id, "facility_id": a.facility_id, "zone_id": a.zone_id, "t": a.t.isoformat(),
            "parameter": a.parameter, "old_value": a.old_value, "new_value": a.new_value, "reason": a.reason,
            "confidence": a.confidence, "undone_at": a.undone_at.isoformat() if a.undone_at else None,
            "undone_by": a.undone_by}


def list_actions(session: Session, facility_id: str, *, limit: int = 100) -> list[AutonomousAction]:
    return list(session.execute(sa.select(AutonomousAction).where(AutonomousAction.facility_id == facility_id)
                                .order_by(AutonomousAction.id.desc()).limit(limit)).scalars())
