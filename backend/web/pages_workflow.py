"""The agronomist's and the approver's pages, and the 3D-view page.

=============================================  ========================================================
``GET /ui/recipes``                            recipes with their latest version, the facilities'
                                               current recipes, the proposals in the caller's scope
``GET /ui/recipes/{recipe_id}?from=&to=``      a recipe's versions and a field-by-field diff of two
``GET /ui/facilities/{facility_id}/propose``   the recipe editor: the facility's current recipe, sent
                                               as a proposal (``POST .../proposals``)
``GET /ui/proposals/{proposal_id}``            a proposal: diff, what-if launcher with progress,
                                               decision, deploy / rollback, audit trail
``GET /ui/whatif/{run_id}``                    a what-if result: interval plots, KPI table,
                                               guardrail findings, confidence, 3D-view link
``GET /ui/approvals``                          the L4 queue of the caller
``GET /ui/approvals/{proposal_id}``            one queue item (the proposal page, decision first)
``GET /ui/scene``                              how to open the 3D view of each facility
=============================================  ========================================================

The pages hold no data of their own: their modules ask the workflow, what-if and audit routes
with the browser's session cookie, so a caller without the role sees the API's refusal (its
rule and message) in an error panel, and the API stays the only place where rules are checked.
"""

from __future__ import annotations

from typing import Annotated

import sqlalchemy as sa
from fastapi import APIRouter, Path, Query, Request
from fastapi.responses import HTMLResponse

from ..api.deps import EngineDep
from ..config import get_settings
from ..db.models import Facility
from .pages import render

router = APIRouter(include_in_schema=False)

MAX_ID = 2**63 - 1


def _id(value: str, what: str) -> tuple[int | None, str | None]:
    """A page's row id from its path: (id, None), or (None, the error naming it) for a bad one."""
    if value.isascii() and value.isdigit() and 1 <= int(value) <= MAX_ID:
        return int(value), None
    return None, f"{what}: expected a whole number 1..{MAX_ID}, found {value[:40]!r}"


def _facilities(engine) -> list:
    with engine.connect() as conn:
        return conn.execute(sa.select(Facility.id, Facility.name).order_by(Facility.id)).all()


def viewer_url() -> str:
    """The 3D view's base URL (setting ``CANOPY_VIEWER_URL``)."""
    return get_settings().viewer_url


@router.get("/ui/recipes", name="web.recipes")
def recipes_page(request: Request, engine: EngineDep) -> HTMLResponse:
    return render(request, "recipes.html", title="Recipes", current="web.recipes", facilities=_facilities(engine))


@router.get("/ui/recipes/{recipe_id}", name="web.recipe")
def recipe_page(request: Request, recipe_id: Annotated[str, Path(min_length=1, max_length=64)],
                from_: Annotated[int | None, Query(alias="from", ge=1)] = None,
                to: Annotated[int | None, Query(ge=1)] = None) -> HTMLResponse:
    return render(request, "recipe.html", title=f"Recipe {recipe_id}", current="web.recipes", recipe_id=recipe_id,
                  diff_from=from_ or "", diff_to=to or "")


@router.get("/ui/facilities/{facility_id}/propose", name="web.propose")
def propose_page(request: Request, facility_id: Annotated[str, Path(min_length=1, max_length=64)],
                 engine: EngineDep) -> HTMLResponse:
    known = {f.id for f in _facilities(engine)}
    if facility_id not in known:
        return render(request, "propose.html", title=f"Propose a recipe change · {facility_id}",
                      current="web.recipes", facility_id=facility_id, status=404,
                      page_error=f"unknown facility {facility_id!r}; registered: {', '.join(sorted(known)) or 'none'}")
    return render(request, "propose.html", title=f"Propose a recipe change · {facility_id}", current="web.recipes",
                  facility_id=facility_id)


@router.get("/ui/proposals/{proposal_id}", name="web.proposal")
def proposal_page(request: Request, proposal_id: str) -> HTMLResponse:
    return _proposal(request, proposal_id, title="Proposal", current="web.recipes", decision_first=False)


def _proposal(request: Request, raw: str, *, title: str, current: str, decision_first: bool) -> HTMLResponse:
    pid, err = _id(raw, "proposal id")
    if err:
        return render(request, "error.html", title=title, current=current, status=422, page_error=err)
    return render(request, "proposal.html", title=f"{title} {pid}", current=current, proposal_id=pid,
                  decision_first=decision_first)


@router.get("/ui/approvals", name="web.approvals")
def approvals_page(request: Request) -> HTMLResponse:
    return render(request, "approvals.html", title="Approvals", current="web.approvals")


@router.get("/ui/approvals/{proposal_id}", name="web.approval")
def approval_page(request: Request, proposal_id: str) -> HTMLResponse:
    return _proposal(request, proposal_id, title="Approval of proposal", current="web.approvals", decision_first=True)


@router.get("/ui/whatif/{run_id}", name="web.whatif")
def whatif_page(request: Request, run_id: str) -> HTMLResponse:
    rid, err = _id(run_id, "what-if run id")
    if err:
        return render(request, "error.html", title="What-if run", current="web.recipes", status=422, page_error=err)
    return render(request, "whatif.html", title=f"What-if run {rid}", current="web.recipes", run_id=rid,
                  viewer_url=viewer_url())


@router.get("/ui/scene", name="web.scene")
def scene_page(request: Request, engine: EngineDep) -> HTMLResponse:
    return render(request, "scene.html", title="3D view", current="web.scene", facilities=_facilities(engine),
                  viewer_url=viewer_url())
