"""Model registry routes: training jobs and registered model versions.

=====================================  ==============================================================
``POST /api/v1/models/train``          start a training job (202, ``{"id", "state", ...}``); 422 for
                                       an unknown kind, bad days, seed, epochs or fleet file
``GET /api/v1/models/jobs/{id}``       the job's state, progress [0, 1], message, registered model
``GET /api/v1/models``                 every registered version (``kind=`` filters)
``GET /api/v1/models/{kind}/{version}`` one version (``latest``: the newest ready one); 404 unknown
=====================================  ==============================================================

Jobs run in the service process on one worker thread (:class:`backend.model_training.JobManager`)
and are kept in memory; the registry rows and archived files are permanent.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from .. import models_registry as reg
from ..model_training import DEFAULT_FLEET, MAX_DAYS, MAX_EPOCHS, JobManager, TrainRequest
from .deps import EngineDep
from .ingest import get_store

router = APIRouter(prefix="/api/v1", tags=["models"])


class TrainBody(BaseModel):
    kind: str = Field("zone_response", description="model kind to train (zone_response)")
    fleet: str = Field("demo-fleet", description="a shipped fleet, by name: datasets/fleets/<name>.toml "
                                                 "(the API reads no other files)")
    days: float = Field(3.0, description=f"simulated days per facility, (0, {MAX_DAYS:g}] [day]")
    val_days: float = Field(1.0, description="held-out days at the end of each facility's series [day]")
    seed: int = Field(0, description="weights and batch order; the same request gives the same weights hash")
    epochs: int = Field(30, description=f"training epochs, 1 to {MAX_EPOCHS}")
    facilities: list[str] = Field(default_factory=list, description="only these facilities (default: all)")


FLEETS_DIR = DEFAULT_FLEET.parent


def _fleet_file(name: str) -> str:
    names = sorted(p.stem for p in FLEETS_DIR.glob("*.toml"))
    if name not in names:
        raise reg.BadModelRequest(f"fleet: expected one of {names} (shipped fleets), found {name!r}")
    return str(FLEETS_DIR / f"{name}.toml")


def get_jobs(request: Request) -> JobManager:
    jm = getattr(request.app.state, "model_jobs", None)
    if jm is None:
        jm = JobManager(request.app.state.engine, get_store(request))
        request.app.state.model_jobs = jm
    return jm


JobsDep = Annotated[JobManager, Depends(get_jobs)]


@router.post("/models/train", status_code=202, summary="Start a training job")
def start_training(body: TrainBody, jobs: JobsDep) -> JSONResponse:
    job = jobs.submit(TrainRequest(kind=body.kind, fleet=_fleet_file(body.fleet), days=body.days, val_days=body.val_days,
                                   seed=body.seed, epochs=body.epochs, facilities=tuple(body.facilities)))
    return JSONResponse(job.public(), status_code=202, headers={"Location": f"/api/v1/models/jobs/{job.id}"})


@router.get("/models/jobs/{job_id}", summary="A training job's state and progress")
def job_status(job_id: Annotated[str, Path(max_length=64)], jobs: JobsDep) -> dict:
    return jobs.get(job_id).public()


@router.get("/models", summary="Registered model versions")
def models(engine: EngineDep, kind: Annotated[str | None, Query(max_length=64)] = None) -> list[dict]:
    return reg.list_models(engine, kind=kind)


@router.get("/models/{kind}/{version}", summary="One registered version ('latest': the newest ready one)")
def model(kind: Annotated[str, Path(max_length=64)], version: str, engine: EngineDep) -> dict:
    if version == "latest":
        return reg.get_model(engine, kind)
    try:
        v = int(version)
    except ValueError:
        raise reg.BadModelRequest(f"version: expected an integer >= 1 or 'latest', found {version!r}") from None
    if not 1 <= v <= 2**31 - 1:
        raise reg.BadModelRequest(f"version: expected an integer in [1, 2147483647] or 'latest', found {version!r}")
    return reg.get_model(engine, kind, v)
