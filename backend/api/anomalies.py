"""Anomaly routes: run the L1 detectors on a facility's stored telemetry, count the anomaly alarms.

===================================================  ==========================================================
``POST /api/v1/facilities/{id}/anomalies/detect``    detect on a window (body ``{"start", "end"}``, ISO 8601;
                                                     default the last 24 h of the facility's coverage) and
                                                     store the detections as alarms (repeat suppression);
                                                     404 unknown facility, 422 bad window, 503 no detector
``GET /api/v1/anomalies/summary``                    anomaly alarms per category (``total``, ``active``,
                                                     ``unacknowledged``); ``facility`` narrows; 404 unknown
===================================================  ==========================================================

The stored alarms are listed and acknowledged with the other alarms (``GET /api/v1/alarms?source=anomaly``,
``POST /api/v1/alarms/{id}/ack``, :mod:`backend.api.alarms`). The detector the app runs is
``create_app(..., anomaly_detect=)`` (default: ``fleet.anomaly.detect.detect_facility`` with
``anomaly_model``); new and extended alarms are published on ``canopy/<facility>/alarm`` when the
app was given a Zenoh session (``alarm_session``).
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

import sqlalchemy as sa
from fastapi import APIRouter, Path, Query, Request
from pydantic import BaseModel, Field

from ..anomaly import service
from ..anomaly.store import SUPPRESS_S, anomaly_summary
from ..db.models import Facility
from ..errors import NotFound
from .alarms import AlarmPublic, ErrorResponse, _ns
from .deps import EngineDep

router = APIRouter(prefix="/api/v1", tags=["anomalies"])


class DetectRequest(BaseModel):
    start: datetime | None = Field(None, description="window start (ISO 8601; no zone: UTC); default end - 24 h")
    end: datetime | None = Field(None, description="window end, exclusive; default the end of the facility's "
                                                   "stored coverage")
    suppress_s: int = Field(SUPPRESS_S, ge=0, le=7 * 86_400,
                            description="repeat-suppression window [s]: a detection this close to an alarm of "
                                        "the same zone, category, detector and points extends it")


class DetectResult(BaseModel):
    facility_id: str
    start_ns: int
    end_ns: int
    start: str
    end: str
    zones: int = Field(description="zones loaded (those with points)")
    minutes: int = Field(description="grid rows per zone")
    minutes_with_data: int = Field(description="grid rows with any value, summed over the zones")
    detections: int = Field(description="detections the detector returned")
    inserted: list[int] = Field(description="ids of new alarms")
    extended: list[int] = Field(description="ids of stored alarms a repeat detection extended")
    unchanged: int = Field(description="detections already covered by a stored alarm")
    published: int = Field(description="alarms put on canopy/<facility>/alarm")
    alarms: list[AlarmPublic] = Field(description="the new alarms, then the extended ones")


class CategoryCounts(BaseModel):
    total: int
    active: int
    unacknowledged: int


class AnomalySummary(BaseModel):
    facility_id: str | None
    categories: dict[str, CategoryCounts] = Field(description="every category, also those with no alarm")
    total: int
    active: int
    unacknowledged: int


@router.post("/facilities/{facility_id}/anomalies/detect", response_model=DetectResult,
             summary="Detect anomalies on a window and store them as alarms",
             responses={404: {"model": ErrorResponse, "description": "unknown facility"},
                        422: {"model": ErrorResponse, "description": "bad window"},
                        500: {"model": ErrorResponse, "description": "the detector returned an invalid detection"},
                        503: {"model": ErrorResponse, "description": "the detector cannot be loaded"}})
def detect(facility_id: Annotated[str, Path(description="facility id")], body: DetectRequest, request: Request,
           engine: EngineDep) -> Any:
    with engine.connect() as conn:
        if conn.execute(sa.select(Facility.id).where(Facility.id == facility_id)).scalar() is None:
            raise NotFound(f"unknown facility {facility_id!r}")
        start_ns, end_ns = service.resolve_window(conn, facility_id, None if body.start is None else _ns(body.start),
                                                  None if body.end is None else _ns(body.end))
    st = request.app.state
    return service.detect_and_store(engine, facility_id, start_ns, end_ns,
                                    detect=getattr(st, "anomaly_detect", None),
                                    model=getattr(st, "anomaly_model", None),
                                    session=getattr(st, "alarm_session", None), suppress_s=body.suppress_s)


@router.get("/anomalies/summary", response_model=AnomalySummary, summary="Anomaly alarms per category",
            responses={404: {"model": ErrorResponse, "description": "unknown facility"}})
def summary(engine: EngineDep,
            facility: Annotated[str | None, Query(description="facility id (default: every facility)")] = None) -> Any:
    with engine.connect() as conn:
        return anomaly_summary(conn, facility_id=facility)
