"""What-if routes: a proposed recipe against the current one on a facility's twin.

=========================================  ==========================================================
``POST /api/v1/facilities/{id}/whatif``    body ``{"proposed": recipe, "days", "seed", "start_ns",
                                           "calibration", "zones", "proposal_id", "created_by"}``;
                                           202 ``{"id", "status": "queued"}``, the run goes on as a
                                           background task; 404 unknown facility, 422 a bad body
``GET /api/v1/whatif/{id}``                the run: status, progress [0, 1], inputs, result / error
=========================================  ==========================================================

Starting a run needs the ``agronomist`` role on the facility (an approver or admin may too);
reading one needs any role on its facility. ``created_by`` is the caller's user name.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, BackgroundTasks, Path
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from sqlalchemy.orm import Session

from .. import whatif as wi
from ..errors import NotFound
from ..principal import AccessRefused, Principal
from .deps import EngineDep, PrincipalDep

router = APIRouter(prefix="/api/v1", tags=["whatif"])


class WhatIfBody(BaseModel):
    proposed: dict[str, Any] = Field(description="the proposed recipe (twin.spec.Recipe as JSON)")
    days: float = Field(description=f"horizon (0, {wi.MAX_DAYS:g}] [day]")
    seed: int = Field(0, description="weather and forecast seed; the same inputs and seed give the same numbers")
    start_ns: int | None = Field(None, description="start [ns since the Unix epoch] (default: today 00:00 UTC)")
    calibration: str | int | None = Field("latest", description="'latest', a calibration id, or null (the spec twin)")
    zones: list[str] | None = Field(None, description="zones that get the proposal (default: all on the current recipe)")
    proposal_id: int | None = Field(None, description="the proposal this run serves")


def _bad(exc: Exception) -> JSONResponse:
    return JSONResponse({"detail": str(exc), "error": type(exc).__name__}, status_code=422)


@router.post("/facilities/{facility_id}/whatif", status_code=202, summary="Start a what-if run")
def start_whatif(facility_id: Annotated[str, Path(max_length=64)], body: WhatIfBody, engine: EngineDep,
                 background: BackgroundTasks, principal: PrincipalDep) -> JSONResponse:
    if not (principal.has("agronomist", facility_id) or principal.has("approver", facility_id)):
        principal.require("agronomist", facility_id, action="start a what-if run")
    try:
        run_id = wi.create_whatif(engine, facility_id, body.proposed, proposal_id=body.proposal_id, days=body.days,
                                  seed=body.seed, start_ns=body.start_ns, created_by=principal.name,
                                  calibration=body.calibration, zones=body.zones)
    except wi.BadWhatIf as exc:
        return _bad(exc)
    background.add_task(wi.execute_whatif, engine, run_id)
    return JSONResponse({"id": run_id, "status": "queued"}, status_code=202,
                        headers={"Location": f"/api/v1/whatif/{run_id}"})


@router.get("/whatif/{run_id}", summary="A what-if run's status, progress and result")
def whatif(run_id: int, engine: EngineDep, principal: PrincipalDep) -> dict:
    if not 1 <= run_id < 2**63:
        raise NotFound(f"what-if run {run_id} does not exist")
    with Session(engine) as s:
        run = wi.get_whatif(s, run_id)
        _may_read(principal, run.facility_id)
        return wi.run_row(run)


def _may_read(principal: Principal, facility_id: str) -> None:
    """Any role on the facility may read its runs."""
    if not any(principal.has(r, facility_id) for r in ("agronomist", "approver", "fleet_manager")):
        raise AccessRefused(f"read what-if run: refused by rule 'a role on facility {facility_id!r} required': "
                            f"user {principal.name!r} holds none there")
