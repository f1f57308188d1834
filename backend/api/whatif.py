"""What-if routes: a proposed recipe against the current one on a facility's twin.

=========================================  ==========================================================
``POST /api/v1/facilities/{id}/whatif``    body ``{"proposed": recipe, "days", "seed", "start_ns",
                                           "calibration", "zones", "proposal_id", "created_by"}``;
                                           202 ``{"id", "status": "queued"}``, the run goes on as a
                                           background task; 404 unknown facility, 422 a bad body
``GET /api/v1/whatif/{id}``                the run: status, progress [0, 1], inputs, result / error
``GET /api/v1/whatif/{id}/frames``         one arm's time series (``arm=current|proposed``,
                                           optional ``start``/``end``, ``quantity`` (repeatable),
                                           ``max_buckets``, ``format=parquet|json``) in
                                           the shape of ``GET /api/v1/facilities/{id}/frames``;
                                           404 unknown run or a run without stored series, 409 a
                                           run not done yet, 503 the archive cannot give them
=========================================  ==========================================================

The frames of a run: the long table ``point, t_ns, value, count`` of the arm (15-minute means,
:mod:`backend.whatif_series`), with the catalogue, zones, ``resolution`` (``"15m"``) and an empty
alarm list in the Parquet metadata ``canopy.frames`` (or beside ``columns`` in JSON), plus
``whatif``: ``run_id``, ``arm``, ``recipe`` (the arm's), ``series_sha256`` (the archive object
read, checked against its hash) and ``values_sha256``.

Starting a run needs the ``agronomist`` role on the facility (an approver or admin may too);
reading one needs any role on its facility. ``created_by`` is the caller's user name.
"""

from __future__ import annotations

import io
import json
from datetime import datetime
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, BackgroundTasks, HTTPException, Path, Query, Request
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, Field
from sqlalchemy.orm import Session

from .. import whatif as wi
from .. import whatif_series as ws
from ..errors import Conflict, NotFound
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
                 background: BackgroundTasks, principal: PrincipalDep, request: Request) -> JSONResponse:
    if not (principal.has("agronomist", facility_id) or principal.has("approver", facility_id)):
        principal.require("agronomist", facility_id, action="start a what-if run")
    try:
        run_id = wi.create_whatif(engine, facility_id, body.proposed, proposal_id=body.proposal_id, days=body.days,
                                  seed=body.seed, start_ns=body.start_ns, created_by=principal.name,
                                  calibration=body.calibration, zones=body.zones)
    except wi.BadWhatIf as exc:
        return _bad(exc)
    # the app's archive when it has one (tests, a configured app), else the settings' (in the task)
    background.add_task(wi.execute_whatif, engine, run_id, store=getattr(request.app.state, "archive", None))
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


def _resolution(period_s: float) -> str:
    return f"{period_s / 60:g}m" if period_s < 3600 else f"{period_s / 3600:g}h"


@router.get(
    "/whatif/{run_id}/frames", summary="One arm's time series of a what-if run, as facility frames",
    responses={200: {"description": "Parquet (long table, metadata 'canopy.frames') or JSON", "content": {
        "application/vnd.apache.parquet": {}, "application/json": {}}},
        404: {"description": "unknown run, or a run without stored series"},
        409: {"description": "the run is not done"}, 503: {"description": "the archive cannot give the series"}},
)
def whatif_frames(
    run_id: int, engine: EngineDep, principal: PrincipalDep, request: Request,
    arm: Annotated[Literal["current", "proposed"], Query(description="current or proposed recipe")] = "current",
    start: Annotated[datetime | None, Query(description="window start (inclusive), ISO 8601; default the run's")] = None,
    end: Annotated[datetime | None, Query(description="window end (exclusive), ISO 8601; default the run's")] = None,
    quantity: Annotated[list[str] | None, Query(description="only points of these quantities (repeatable)")] = None,
    max_buckets: Annotated[int | None, Query(ge=10, le=1_000_000, description=(
        "at most this many times per point: consecutive periods merged (count-weighted means)"))] = None,
    format: Annotated[Literal["parquet", "json"], Query()] = "parquet",
) -> Response:
    from .ingest import get_store
    from .telemetry import _encode_json, _json_col, _ns

    if not 1 <= run_id < 2**63:
        raise NotFound(f"what-if run {run_id} does not exist")
    with Session(engine) as s:
        run = wi.get_whatif(s, run_id)
        _may_read(principal, run.facility_id)
        status, result, facility_id, error = run.status, run.result, run.facility_id, run.error
    if status == "failed":
        raise Conflict(f"what-if run {run_id} failed, it has no series: {error}")
    if status != "done":
        raise Conflict(f"what-if run {run_id} is {status}: its series are stored when it is done (GET "
                       f"/api/v1/whatif/{run_id} gives its progress)")
    ref = (result or {}).get("series")
    if not ref:
        why = (result or {}).get("series_error") or "it ran before what-if runs kept their series"
        raise NotFound(f"what-if run {run_id} has no stored time series ({why}); run the what-if again to get them")
    s_ns = _ns(start) if start is not None else None
    e_ns = _ns(end) if end is not None else None
    if s_ns is not None and e_ns is not None and e_ns <= s_ns:
        raise HTTPException(422, detail=f"end: expected a time after start {start.isoformat()}, found {end.isoformat()}")
    table, meta = ws.load(get_store(request), ref["sha256"])
    pts = None
    if quantity:
        known = sorted({p["quantity"] for p in meta["points"]})
        bad = [q for q in quantity if q not in known]
        if bad:
            raise HTTPException(422, detail=f"quantity: expected some of {known}, found {bad}")
        pts = [p["index"] for p in meta["points"] if p["quantity"] in quantity]
    cols, k = ws.arm_columns(table, arm, start_ns=s_ns, end_ns=e_ns, points=pts, max_buckets=max_buckets)
    out = {"facility_id": facility_id, "resolution": _resolution(meta["period_s"] * k),
           "requested_resolution": "auto" if max_buckets else "stored", "run": None,
           "start_ns": meta["start_ns"] if s_ns is None else s_ns, "end_ns": meta["end_ns"] if e_ns is None else e_ns,
           "zones": meta["zones"], "points": meta["points"], "alarms": [],
           "whatif": {"run_id": run_id, "arm": arm, "recipe": meta["arms"][arm], "period_s": meta["period_s"],
                      "series_sha256": ref["sha256"], "values_sha256": meta["values_sha256"]}}
    if format == "json":
        body = {**out, "n": int(cols["point"].size), "columns": {k: _json_col(v) for k, v in cols.items()}}
        return Response(_encode_json(body), media_type="application/json")
    import pyarrow as pa
    import pyarrow.parquet as pq

    from .frames import METADATA_KEY

    tab = pa.table({k: pa.array(np.asarray(v)) for k, v in cols.items()},
                   metadata={METADATA_KEY: json.dumps(out, separators=(",", ":")).encode()})
    buf = io.BytesIO()
    pq.write_table(tab, buf, compression="zstd")
    return Response(buf.getvalue(), media_type="application/vnd.apache.parquet",
                    headers={"Content-Disposition": f'attachment; filename="whatif-{run_id}-{arm}.parquet"'})
