"""Recipe, proposal and approval routes: the L4 workflow, L3 actions and L2 recommendations.

Every route needs a caller (:data:`backend.api.deps.PrincipalDep`: a session cookie or a bearer
token; 401 without). Refusals by role, scope or an approval rule are 403 with the rule's message;
a step the proposal's state does not allow is 409 naming the state; a body that does not
validate is 422 naming the field, the allowed range and the value; an edge that refuses a
recipe is 409 with the edge's reason; no acknowledgement in time is 504 (nothing changed).

=====================================================  ===============================================
``GET  /api/v1/recipes``                               recipe ids with their latest version
``POST /api/v1/recipes``                               store a version ``{recipe, reason}`` (201; 200
                                                       ``created: false`` when identical to the latest)
``GET  /api/v1/recipes/{rid}/versions``                versions (``?body=true`` with bodies)
``GET  /api/v1/recipes/{rid}/versions/{v}``            one version with its body
``GET  /api/v1/recipes/{rid}/diff?from=&to=``          field-by-field diff of two versions
``GET  /api/v1/facilities/{fid}/recipe``               current version and assignment history
``PUT  /api/v1/facilities/{fid}/recipe``               assign ``{recipe_id, version, reason}`` (approver)
``GET|POST /api/v1/facilities/{fid}/cycles``           growth cycles; start one
``POST /api/v1/cycles/{id}/complete``                  ``{yield_g_m2, quality, notes}``
``POST /api/v1/facilities/{fid}/proposals``            propose ``{proposed, autonomy, note}`` (201)
``GET  /api/v1/proposals``                             ``?facility=&state=`` in the caller's scope
``GET  /api/v1/proposals/{id}``                        with diff, latest what-if and audit trail
``POST /api/v1/proposals/{id}/simulate``               ``{days, seed}``: 202, runs in the background
``POST /api/v1/proposals/{id}/approve|reject``         ``{reason}``
``POST /api/v1/proposals/{id}/deploy``                 ``{timeout_s}``: waits for the edge's ack
``POST /api/v1/proposals/{id}/rollback``               ``{reason, timeout_s}``
``POST /api/v1/proposals/{id}/drift``                  compare live KPIs with the what-if band; a KPI
                                                       outside stores a drift alarm (``alarms``,
                                                       ``raised``) published on the alarm key
``GET  /api/v1/approvals/queue``                       simulated proposals the caller may approve
``GET|POST /api/v1/facilities/{fid}/l3-actions``       L3 changes; make one (``{parameter, new_value,
                                                       reason, confidence, zone_id, timeout_s}``: 201,
                                                       logged, published to the edge; ``edge.status``
                                                       acked | refused | no_ack | not_sent)
``POST /api/v1/l3-actions/{id}/undo``                  ``{reason, timeout_s}``: ``undo_edge.status``
``GET  /api/v1/recommendations``                       open/scheduled L2 recommendations in scope
``POST /api/v1/facilities/{fid}/recommendations``      ``{change, confidence, evidence}``
``POST /api/v1/recommendations/{id}/accept|dismiss``   accept → draft proposal; dismiss ``{reason}``
``POST /api/v1/recommendations/{id}/schedule``         ``{when}`` (ISO 8601 with timezone)
``GET  /api/v1/recommendations/{id}/why``              the evidence in words
=====================================================  ===============================================
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from fastapi import APIRouter, BackgroundTasks, Query, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from .. import autonomy, recipes, recommendations as l2, workflow
from ..errors import NotFound
from .deps import EngineDep, PrincipalDep, SessionDep

router = APIRouter(prefix="/api/v1", tags=["workflow"])


class RecipeCreate(BaseModel):
    recipe: dict[str, Any] = Field(description="a recipe (twin.spec.Recipe fields)")
    reason: str = Field("", max_length=2000)


class Assign(BaseModel):
    recipe_id: str = Field(min_length=1, max_length=64)
    version: int | None = Field(None, ge=1, description="default: the latest")
    reason: str = Field(min_length=1, max_length=2000)


class CycleStart(BaseModel):
    started_ns: int | None = Field(None, gt=0, description="[ns since the Unix epoch]; default now")


class CycleComplete(BaseModel):
    yield_g_m2: float = Field(ge=0, le=100_000, description="harvested yield [g/m²]")
    quality: str = Field(min_length=1, max_length=200)
    notes: str = Field("", max_length=10_000)
    ended_ns: int | None = Field(None, gt=0)


class ProposalCreate(BaseModel):
    proposed: dict[str, Any] = Field(description="the proposed recipe (same id as the facility's current one)")
    autonomy: Literal["L2", "L3", "L4"] = "L4"
    note: str = Field("", max_length=2000)


class Simulate(BaseModel):
    days: float = Field(gt=0, le=366, description="what-if horizon [day]")
    seed: int = Field(0, ge=0, le=2**31 - 1)


class Decision(BaseModel):
    reason: str = Field(max_length=2000, description="why; an empty reason is refused by rule 'reason required'")


class Deploy(BaseModel):
    timeout_s: float = Field(10.0, gt=0, le=120, description="how long to wait for the edge's ack [s]")


class Rollback(Decision):
    timeout_s: float = Field(10.0, gt=0, le=120)


class L3Change(BaseModel):
    parameter: str = Field(min_length=1, max_length=64, examples=["stages[1].t_max_c", "t_max_c"])
    new_value: float
    reason: str = Field(min_length=1, max_length=2000)
    confidence: float = Field(ge=0, le=1)
    zone_id: str | None = Field(None, min_length=1, max_length=64)
    timeout_s: float = Field(10.0, gt=0, le=120, description="how long to wait for the edge's ack [s]")


class Undo(BaseModel):
    reason: str = Field("", max_length=2000)
    timeout_s: float = Field(10.0, gt=0, le=120, description="how long to wait for the edge's ack [s]")


class RecommendationCreate(BaseModel):
    change: dict[str, Any] = Field(examples=[{"parameter": "stages[1].vpd_day_kpa", "value": 1.0}])
    confidence: float = Field(ge=0, le=1)
    evidence: dict[str, Any] = Field(default_factory=dict,
                                     examples=[{"analogous_cycles": 4, "whatif_id": None, "fleet_prior": "..."}])


class Schedule(BaseModel):
    when: datetime


def _read(principal, facility_id: str, what: str) -> None:
    if not any(principal.has(r, facility_id) for r in ("agronomist", "approver", "fleet_manager")):
        principal.require("fleet_manager", facility_id, action=what)


def _zenoh(request: Request):
    st = request.app.state
    return getattr(st, "zenoh_session", None) or getattr(st, "alarm_session", None)


# ------------------------------------------------------------------------------- recipes


@router.get("/recipes")
def list_recipes(session: SessionDep, principal: PrincipalDep) -> list[dict]:
    return recipes.list_recipes(session)


@router.post("/recipes", status_code=201)
def create_recipe_version(body: RecipeCreate, session: SessionDep, principal: PrincipalDep):
    sv = recipes.create_version(session, principal, body.recipe, reason=body.reason)
    session.commit()
    out = {**recipes.version_dict(sv.version), "created": sv.created, "message": sv.message}
    return out if sv.created else JSONResponse(out, status_code=200)


@router.get("/recipes/{recipe_id}/versions")
def recipe_versions(recipe_id: str, session: SessionDep, principal: PrincipalDep, body: bool = False) -> list[dict]:
    vs = recipes.versions(session, recipe_id)
    if not vs:
        raise NotFound(f"recipe {recipe_id!r}: not stored")
    return [recipes.version_dict(v, body=body) for v in vs]


@router.get("/recipes/{recipe_id}/versions/{version}")
def recipe_version(recipe_id: str, version: int, session: SessionDep, principal: PrincipalDep) -> dict:
    return recipes.version_dict(recipes.get_version(session, recipe_id, version))


@router.get("/recipes/{recipe_id}/diff")
def recipe_diff(recipe_id: str, session: SessionDep, principal: PrincipalDep,
                from_: int = Query(alias="from", ge=1), to: int = Query(ge=1)) -> dict:
    a, b = recipes.get_version(session, recipe_id, from_), recipes.get_version(session, recipe_id, to)
    return {"recipe_id": recipe_id, "from": from_, "to": to, "diff": recipes.diff(a, b)}


@router.get("/facilities/{facility_id}/recipe")
def facility_recipe(facility_id: str, session: SessionDep, principal: PrincipalDep) -> dict:
    _read(principal, facility_id, f"read facility {facility_id!r}'s recipe")
    cur = recipes.current_recipe(session, facility_id)
    return {"facility_id": facility_id, "current": None if cur is None else recipes.version_dict(cur),
            "history": recipes.facility_history(session, facility_id)}


@router.put("/facilities/{facility_id}/recipe")
def assign_recipe(facility_id: str, body: Assign, session: SessionDep, principal: PrincipalDep) -> dict:
    recipes.assign(session, principal, facility_id, body.recipe_id, body.version, reason=body.reason)
    session.commit()
    return facility_recipe(facility_id, session, principal)


# ------------------------------------------------------------------------------- cycles


@router.get("/facilities/{facility_id}/cycles")
def cycles(facility_id: str, session: SessionDep, principal: PrincipalDep) -> dict:
    _read(principal, facility_id, f"read facility {facility_id!r}'s cycles")
    return {"facility_id": facility_id, "complete_cycles": recipes.complete_cycles(session, facility_id),
            "l4_min_cycles": recipes.L4_MIN_CYCLES, "cycles": recipes.list_cycles(session, facility_id)}


@router.post("/facilities/{facility_id}/cycles", status_code=201)
def start_cycle(facility_id: str, body: CycleStart, session: SessionDep, principal: PrincipalDep) -> dict:
    c = recipes.start_cycle(session, principal, facility_id, started_ns=body.started_ns)
    session.commit()
    return {"id": c.id, "facility_id": c.facility_id, "started_ns": c.started_ns}


@router.post("/cycles/{cycle_id}/complete")
def complete_cycle(cycle_id: int, body: CycleComplete, session: SessionDep, principal: PrincipalDep) -> dict:
    c = recipes.complete_cycle(session, principal, cycle_id, yield_g_m2=body.yield_g_m2, quality=body.quality,
                               notes=body.notes, ended_ns=body.ended_ns)
    session.commit()
    return {"id": c.id, "facility_id": c.facility_id, "ended_ns": c.ended_ns, "outcome": c.outcome}


# ------------------------------------------------------------------------------- proposals


@router.post("/facilities/{facility_id}/proposals", status_code=201)
def create_proposal(facility_id: str, body: ProposalCreate, session: SessionDep, principal: PrincipalDep) -> dict:
    p = workflow.propose(session, principal, facility_id, body.proposed, autonomy=body.autonomy, note=body.note)
    session.commit()
    return workflow.proposal_dict(session, p)


@router.get("/proposals")
def list_proposals(session: SessionDep, principal: PrincipalDep, facility: str | None = None,
                   state: str | None = None) -> list[dict]:
    return [workflow.proposal_dict(session, p, trail=False)
            for p in workflow.list_proposals(session, principal, facility_id=facility, state=state)]


@router.get("/proposals/{proposal_id}")
def get_proposal(proposal_id: int, session: SessionDep, principal: PrincipalDep) -> dict:
    p = workflow.get_proposal(session, proposal_id)
    _read(principal, p.facility_id, f"read proposal {proposal_id}")
    if p.state == "simulating":
        workflow.sync_simulation(session, p)
        session.commit()
    return workflow.proposal_dict(session, p)


@router.post("/proposals/{proposal_id}/simulate", status_code=202)
def simulate(proposal_id: int, body: Simulate, background: BackgroundTasks, engine: EngineDep, session: SessionDep,
             principal: PrincipalDep) -> dict:
    p = workflow.get_proposal(session, proposal_id)
    principal.require("agronomist", p.facility_id, action=f"simulate proposal {p.id}")
    workflow.check_state(p, ("draft", "simulated"), "simulate")
    background.add_task(workflow.simulate, engine, principal, proposal_id, days=body.days, seed=body.seed)
    return {"id": proposal_id, "state": "simulating", "poll": f"/api/v1/proposals/{proposal_id}"}


@router.post("/proposals/{proposal_id}/approve")
def approve(proposal_id: int, body: Decision, session: SessionDep, principal: PrincipalDep) -> dict:
    p = workflow.approve(session, principal, proposal_id, body.reason)
    session.commit()
    return workflow.proposal_dict(session, p)


@router.post("/proposals/{proposal_id}/reject")
def reject(proposal_id: int, body: Decision, session: SessionDep, principal: PrincipalDep) -> dict:
    p = workflow.reject(session, principal, proposal_id, body.reason)
    session.commit()
    return workflow.proposal_dict(session, p)


@router.post("/proposals/{proposal_id}/deploy")
def deploy(proposal_id: int, body: Deploy, request: Request, engine: EngineDep, session: SessionDep,
           principal: PrincipalDep) -> dict:
    workflow.deploy(engine, principal, proposal_id, zenoh_session=_zenoh(request), timeout_s=body.timeout_s)
    return workflow.proposal_dict(session, workflow.get_proposal(session, proposal_id))


@router.post("/proposals/{proposal_id}/rollback")
def rollback(proposal_id: int, body: Rollback, request: Request, engine: EngineDep, session: SessionDep,
             principal: PrincipalDep) -> dict:
    workflow.rollback(engine, principal, proposal_id, body.reason, zenoh_session=_zenoh(request),
                      timeout_s=body.timeout_s)
    return workflow.proposal_dict(session, workflow.get_proposal(session, proposal_id))


@router.post("/proposals/{proposal_id}/drift")
def drift(proposal_id: int, request: Request, engine: EngineDep, session: SessionDep, principal: PrincipalDep) -> dict:
    p = workflow.get_proposal(session, proposal_id)
    _read(principal, p.facility_id, f"check drift of proposal {proposal_id}")
    return workflow.check_drift(engine, proposal_id, zenoh_session=_zenoh(request), publish=False)


@router.get("/approvals/queue")
def approval_queue(session: SessionDep, principal: PrincipalDep) -> list[dict]:
    return workflow.approval_queue(session, principal)


# ------------------------------------------------------------------------------- L3


@router.get("/facilities/{facility_id}/l3-actions")
def l3_actions(facility_id: str, session: SessionDep, principal: PrincipalDep) -> list[dict]:
    _read(principal, facility_id, f"read facility {facility_id!r}'s L3 actions")
    return [autonomy.action_dict(a) for a in autonomy.list_actions(session, facility_id)]


@router.post("/facilities/{facility_id}/l3-actions", status_code=201)
def l3_apply(facility_id: str, body: L3Change, request: Request, engine: EngineDep, principal: PrincipalDep) -> dict:
    a = autonomy.apply_and_publish(engine, principal, facility_id, body.parameter, body.new_value,
                                   reason=body.reason, confidence=body.confidence, zone_id=body.zone_id,
                                   zenoh_session=_zenoh(request), timeout_s=body.timeout_s)
    return autonomy.action_dict(a)


@router.post("/l3-actions/{action_id}/undo")
def l3_undo(action_id: int, body: Undo, request: Request, engine: EngineDep, principal: PrincipalDep) -> dict:
    a = autonomy.undo_and_publish(engine, principal, action_id, reason=body.reason, zenoh_session=_zenoh(request),
                                  timeout_s=body.timeout_s)
    return autonomy.action_dict(a)


# ------------------------------------------------------------------------------- L2


@router.get("/recommendations")
def list_recommendations(session: SessionDep, principal: PrincipalDep, facility: str | None = None) -> list[dict]:
    return [l2.rec_dict(r) for r in l2.list_open(session, principal, facility)]


@router.post("/facilities/{facility_id}/recommendations")
def create_recommendation(facility_id: str, body: RecommendationCreate, session: SessionDep,
                          principal: PrincipalDep):
    principal.require("agronomist", facility_id, action=f"recommend a change on facility {facility_id!r}")
    r = l2.recommend(session, facility_id, body.change, body.confidence, body.evidence, actor=principal.name)
    session.commit()
    out = {"suppressed": r.suppressed, "threshold": r.threshold, "similarity_key": r.similarity_key,
           "reason": r.reason, "recommendation": None if r.suppressed else l2.rec_dict(r.recommendation)}
    return JSONResponse(out, status_code=200 if r.suppressed else 201)


@router.post("/recommendations/{rec_id}/accept", status_code=201)
def accept_recommendation(rec_id: int, session: SessionDep, principal: PrincipalDep) -> dict:
    p = l2.accept(session, principal, rec_id)
    session.commit()
    return workflow.proposal_dict(session, p)


@router.post("/recommendations/{rec_id}/dismiss")
def dismiss_recommendation(rec_id: int, body: Undo, session: SessionDep, principal: PrincipalDep) -> dict:
    r = l2.dismiss(session, principal, rec_id, body.reason)
    session.commit()
    return l2.rec_dict(r)


@router.post("/recommendations/{rec_id}/schedule")
def schedule_recommendation(rec_id: int, body: Schedule, session: SessionDep, principal: PrincipalDep) -> dict:
    r = l2.schedule(session, principal, rec_id, body.when)
    session.commit()
    return l2.rec_dict(r)


@router.get("/recommendations/{rec_id}/why")
def why(rec_id: int, session: SessionDep, principal: PrincipalDep) -> dict:
    d = l2.why(session, rec_id)
    _read(principal, d["facility_id"], f"read recommendation {rec_id}")
    return d
