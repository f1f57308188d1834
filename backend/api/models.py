"""Model registry routes: training jobs and registered model versions.

=====================================  ==============================================================
``POST /api/v1/models/train``          start a training job (202, ``{"id", "state", ...}``); 422 for
                                       an unknown kind, bad days, seed, epochs or fleet file
``GET /api/v1/models/jobs/{id}``       the job's state, progress [0, 1], message, registered model
``GET /api/v1/models``                 every registered version (``kind=`` filters)
``GET /api/v1/models/{kind}/{version}`` one version (``latest``: the newest ready one); 404 unknown
``POST /api/v1/models/zone_response/  next-step predictions of a registered zone-response model for
{version}/predict``                    rows of features (``fleet.models.data.FEATURE_NAMES``) of one
                                       of its facilities; 422 a wrong row length or facility
=====================================  ==============================================================

Jobs run in the service process on one worker thread (:class:`backend.model_training.JobManager`)
and are kept in memory; the registry rows and archived files are permanent.
"""

from __future__ import annotations

from datetime import datetime

import threading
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
    kind: str = Field("zone_response", description="model kind to train: zone_response (the fleet's simulated "
                                                   "runs) or anomaly_autoencoder (the stored 1-minute rollups)")
    fleet: str = Field("demo-fleet", description="a shipped fleet, by name: datasets/fleets/<name>.toml "
                                                 "(the API reads no other files)")
    days: float = Field(3.0, description=f"simulated days per facility, (0, {MAX_DAYS:g}] [day]")
    val_days: float = Field(1.0, description="held-out days at the end of each facility's series [day]")
    seed: int = Field(0, description="weights and batch order; the same request gives the same weights hash")
    epochs: int = Field(30, description=f"training epochs, 1 to {MAX_EPOCHS}")
    facilities: list[str] = Field(default_factory=list, description="only these facilities (default: all)")
    end: datetime | None = Field(None, description="anomaly_autoencoder: end of the stored baseline window, whose "
                                                   "length is `days` (default: the end of the stored telemetry)")


FLEETS_DIR = DEFAULT_FLEET.parent
_SERVED_LOCK = threading.Lock()


def _end_ns(t: datetime) -> int:
    if t.tzinfo is None:
        raise reg.BadModelRequest(f"end: expected a time with a zone offset (e.g. ...Z), found {t.isoformat()!r}")
    return int(round(t.timestamp())) * 10**9


def _fleet_file(name: str) -> str:
    names = sorted(p.stem for p in FLEETS_DIR.glob("*.toml"))
    if name not in names:
        raise reg.BadModelRequest(f"fleet: expected one of {names} (shipped fleets), found {name!r}")
    return str(FLEETS_DIR / f"{name}.toml")


class PredictBody(BaseModel):
    facility_id: str = Field(description="a facility the model was trained on (its embedding)")
    x: list[list[float]] = Field(description="rows of the 32 features of fleet.models.data.FEATURE_NAMES, "
                                             "in that order and their units", max_length=100_000)
    base: list[list[float]] | None = Field(None, description="the twin's predicted targets per row (residual models)")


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
                                   seed=body.seed, epochs=body.epochs, facilities=tuple(body.facilities),
                                   end_ns=None if body.end is None else _end_ns(body.end)))
    return JSONResponse(job.public(), status_code=202, headers={"Location": f"/api/v1/models/jobs/{job.id}"})


@router.get("/models/jobs/{job_id}", summary="A training job's state and progress")
def job_status(job_id: Annotated[str, Path(max_length=64)], jobs: JobsDep) -> dict:
    return jobs.get(job_id).public()


@router.get("/models", summary="Registered model versions")
def models(engine: EngineDep, kind: Annotated[str | None, Query(max_length=64)] = None) -> list[dict]:
    return reg.list_models(engine, kind=kind)


@router.get("/models/{kind}/{version}", summary="One registered version ('latest': the newest ready one)")
def model(kind: Annotated[str, Path(max_length=64)], version: str, engine: EngineDep) -> dict:
    return reg.get_model(engine, kind, _version(version))


def _version(version: str) -> int | None:
    if version == "latest":
        return None
    try:
        v = int(version)
    except ValueError:
        raise reg.BadModelRequest(f"version: expected an integer >= 1 or 'latest', found {version!r}") from None
    if not 1 <= v <= 2**31 - 1:
        raise reg.BadModelRequest(f"version: expected an integer in [1, 2147483647] or 'latest', found {version!r}")
    return v


@router.post("/models/zone_response/{version}/predict", summary="Next-step predictions of a zone-response model")
def predict(version: str, body: PredictBody, request: Request, engine: EngineDep) -> dict:
    import numpy as np

    from fleet.models.data import FEATURE_NAMES, TARGET_NAMES
    from twin.errors import TwinError

    row = reg.get_model(engine, "zone_response", _version(version))
    key = ("zone_response", row["version"], row["weights_sha256"])
    with _SERVED_LOCK:
        served = getattr(request.app.state, "served_model", None)
        if served is None or served[0] != key:  # one served model at a time: the last one asked for
            served = (key, reg.load_model(engine, get_store(request), "zone_response", row["version"])[0])
            request.app.state.served_model = served
    m = served[1]
    n = len(FEATURE_NAMES)
    for i, r in enumerate(body.x):
        if len(r) != n:
            raise reg.BadModelRequest(f"x[{i}]: expected {n} features ({', '.join(FEATURE_NAMES[:3])}, ...), found {len(r)}")
    if body.facility_id not in m.facility_ids:
        raise reg.BadModelRequest(f"facility_id: expected one of {m.facility_ids} (the model's facilities), "
                                  f"found {body.facility_id!r}")
    x = np.asarray(body.x, dtype=np.float32).reshape(-1, n)
    if not np.isfinite(x).all():
        raise reg.BadModelRequest("x: expected finite numbers")
    base = None
    if body.base is not None:
        base = np.asarray(body.base, dtype=np.float32)
        if base.shape != (x.shape[0], len(TARGET_NAMES)):
            raise reg.BadModelRequest(f"base: expected {x.shape[0]} rows of {len(TARGET_NAMES)}, found shape {list(base.shape)}")
    try:
        y = m.predict(x, body.facility_id, base=base)
    except TwinError as exc:
        raise reg.BadModelRequest(str(exc)) from None
    return {"kind": "zone_response", "version": row["version"], "targets": list(TARGET_NAMES), "y": y.tolist()}
