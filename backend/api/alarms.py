"""Alarm routes: threshold rules and the alarm episodes found on ingested telemetry.

=================================  =====================================================================
``GET /api/v1/alarms``             alarms of every source (rule episodes, anomalies, recipe drifts), newest first;
                                   filters ``facility``, ``zone`` (id), ``state``, ``source``,
                                   ``category``, ``acknowledged``, ``start``/``end`` (alarms
                                   overlapping the window), ``limit``
``POST /api/v1/alarms/{id}/ack``   acknowledge (body ``{"by": "<name>"}``); 404 unknown, 409 acknowledged
``GET /api/v1/alarm-rules``        every rule
``POST /api/v1/alarm-rules``       create a rule (201); 422 invalid fields or unknown facility, 409 name taken
``DELETE /api/v1/alarm-rules/{id}`` delete a rule and its alarms (204); 404 unknown
=================================  =====================================================================

Error bodies of the alarm checks are ``{"detail": "<field>: expected ..., found ...", "error": <class>}``
(:mod:`backend.api.errors` maps the errors to the status codes).
An unknown facility is 404 as a query filter (the collection asked for does not exist) and 422
inside a rule body (the URL exists; the facility the body names does not), as for ingest. A
rejected request changes nothing. Evaluation itself runs after ingest (``backend.alarms``).
Anomaly detection and its summary are :mod:`backend.api.anomalies`.
"""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Annotated, Literal

from fastapi import APIRouter, Path, Query
from fastapi.responses import Response
from pydantic import BaseModel, Field

from .. import alarms as al
from ..db.models_alarms import ANOMALY_CATEGORIES, DRIFT_CATEGORY, SEVERITIES
from .deps import EngineDep

router = APIRouter(prefix="/api/v1", tags=["alarms"])


class ErrorResponse(BaseModel):
    detail: str = Field(description="what was expected and what was found")
    error: str = Field(description="error class, e.g. BadRule, DuplicateRule, NotFound")


class AlarmRuleCreate(BaseModel):
    """A new threshold rule. A 1-minute mean above ``high`` or below ``low`` for ``delay_s`` raises an alarm."""

    name: str = Field(description="unique name", examples=["bay VPD high"])
    quantity: str = Field(description="points.quantity the rule selects, e.g. air_t, air_rh, air_temperature")
    unit: str = Field(description="unit of the limits; must equal the unit of the selected points", examples=["degC"])
    low: float | None = Field(None, description="lower limit [unit]; at least one of low and high")
    high: float | None = Field(None, description="upper limit [unit]; low < high when both are set")
    delay_s: int = Field(600, description="how long the condition must hold before an alarm starts [s], "
                                          f"0 to {al.MAX_DELAY_S}")
    severity: str = Field("warning", description="warning | critical",
                          json_schema_extra={"enum": list(SEVERITIES)})
    facility_id: str | None = Field(None, description="only this facility (default: every facility)")
    zone_key: str | None = Field(None, description="only zones with this key (default: every zone)")
    point_name: str | None = Field(None, description="only points with this name (default: all of the quantity)")
    enabled: bool = Field(True, description="disabled rules are not evaluated")


class AlarmRulePublic(BaseModel):
    id: int
    name: str
    facility_id: str | None
    zone_key: str | None
    quantity: str
    point_name: str | None
    low: float | None = Field(description="[unit]")
    high: float | None = Field(description="[unit]")
    unit: str
    delay_s: int = Field(description="[s]")
    severity: str
    enabled: bool
    created_at: datetime


class AlarmRuleCreated(AlarmRulePublic):
    matched_points: int = Field(description="registered points the rule selects now")


class AlarmPublic(BaseModel):
    """One alarm. ``source`` tells a threshold-rule episode (``rule``: rule, point, peak and limit
    set) from an anomaly a detector found (``anomaly``: category, detector, score, threshold,
    points, explanation, evidence set; no rule, no single point) and from the drift of a deployed
    recipe's live KPIs out of its what-if band (``drift``: facility-level, no zone; category
    ``recipe_drift``, ``proposal_id``, ``kpi``, ``limit_crossed`` the side of the band, evidence,
    and ``rollback`` while the proposal is still deployed)."""

    id: int
    source: Literal["rule", "anomaly", "drift"]
    rule_id: int | None = Field(description="the rule (source rule); null for anomalies")
    rule_name: str | None
    severity: str = Field(description="warning | critical (a rule alarm: the rule's)")
    point_id: int | None = Field(description="the point (source rule); null for anomalies")
    point: str | None = Field(description="facility/zone/point name (source rule)")
    facility_id: str
    zone_id: int | None = Field(description="the zone; null for a facility-level drift alarm")
    zone_key: str | None = Field(description="the zone's key; null for a facility-level drift alarm")
    point_name: str | None
    quantity: str | None
    unit: str | None
    start_ns: int = Field(description="start of the first minute beyond the limit or flagged [ns since the Unix epoch]")
    end_ns: int | None = Field(description="start of the first minute back within the limit or no longer flagged "
                                           "[ns]; null while active")
    start: str = Field(description="start_ns as ISO 8601 (UTC)")
    end: str | None = Field(description="end_ns as ISO 8601 (UTC); null while active")
    peak: float | None = Field(description="most extreme 1-minute mean of the episode [unit] (source rule)")
    limit_crossed: Literal["low", "high"] | None
    limit_value: float | None = Field(description="the rule's limit that was crossed [unit]")
    state: Literal["active", "cleared"]
    acknowledged_at: datetime | None
    ack_by: str | None
    category: str | None = Field(None, description="anomaly category (source anomaly); recipe_drift (source drift)",
                                 json_schema_extra={"enum": [*ANOMALY_CATEGORIES, DRIFT_CATEGORY]})
    detector: str | None = Field(None, description="detector that found it (source anomaly)")
    score: float | None = Field(None, description="highest score folded in, on the detector's own scale")
    threshold: float | None = Field(None, description="the detector's threshold (an alarm means score > threshold)")
    points: list[str] | None = Field(None, description="the zone's points the detection names, sorted")
    explanation: str | None = None
    evidence: dict | None = Field(None, description="points, window, score, threshold, top_points [{point, share}], "
                                                    "detail (the detector's own)")
    repeat_count: int = Field(0, description="repeat detections folded into this alarm (suppression)")
    last_seen_ns: int | None = Field(None, description="end of the last flagged minute seen [ns] (source anomaly)")
    last_seen: str | None = None
    proposal_id: int | None = Field(None, description="the deployed proposal whose KPIs drifted (source drift)")
    kpi: str | None = Field(None, description="the KPI outside its predicted band (source drift)")
    proposal_state: str | None = Field(None, description="that proposal's state now (source drift)")
    rollback: dict | None = Field(None, description="while the proposal is deployed: how the approver rolls it back "
                                                    "({proposal_id, api, cli}); else null")


class AckRequest(BaseModel):
    by: str = Field(description="who acknowledges (1 to 128 characters)", examples=["operator@site"])


def _ns(dt: datetime) -> int:
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    delta = dt - datetime(1970, 1, 1, tzinfo=timezone.utc)
    return (delta.days * 86_400 + delta.seconds) * 10**9 + delta.microseconds * 1000


_E404 = {"model": ErrorResponse, "description": "unknown id"}


@router.get("/alarms", response_model=list[AlarmPublic], summary="Alarms, newest first",
            responses={404: {"model": ErrorResponse, "description": "unknown facility or zone"},
                       422: {"description": "malformed parameter"}})
def get_alarms(
    engine: EngineDep,
    facility: Annotated[str | None, Query(description="facility id")] = None,
    zone: Annotated[int | None, Query(description="zone id")] = None,
    state: Annotated[Literal["active", "cleared"] | None, Query()] = None,
    source: Annotated[Literal["rule", "anomaly", "drift"] | None,
                      Query(description="rule episodes, anomalies or recipe drifts")] = None,
    category: Annotated[Literal[(*ANOMALY_CATEGORIES, DRIFT_CATEGORY)] | None,  # type: ignore[valid-type]
                        Query(description="anomaly category, or recipe_drift (rule alarms have none)")] = None,
    acknowledged: Annotated[bool | None,
                            Query(description="true: acknowledged only; false: unacknowledged only")] = None,
    start: Annotated[datetime | None, Query(description="alarms going on at or after this time (ISO 8601)")] = None,
    end: Annotated[datetime | None, Query(description="alarms starting before this time (ISO 8601)")] = None,
    limit: Annotated[int, Query(ge=1, le=10_000, description="at most this many alarms")] = 1000,
):
    with engine.connect() as conn:
        return al.list_alarms(conn, facility_id=facility, zone_id=zone, state=state, source=source,
                              category=category, acknowledged=acknowledged,
                              start_ns=None if start is None else _ns(start),
                              end_ns=None if end is None else _ns(end), limit=limit)


@router.post("/alarms/{alarm_id}/ack", response_model=AlarmPublic, summary="Acknowledge an alarm",
             responses={404: _E404, 409: {"model": ErrorResponse, "description": "already acknowledged"},
                        422: {"model": ErrorResponse, "description": "empty or too long 'by'"}})
def ack_alarm(alarm_id: Annotated[int, Path(description="alarm id")], body: AckRequest, engine: EngineDep):
    with engine.begin() as conn:
        return al.acknowledge(conn, alarm_id, by=body.by)


@router.get("/alarm-rules", response_model=list[AlarmRulePublic], summary="Alarm rules, by name")
def get_rules(engine: EngineDep):
    with engine.connect() as conn:
        return al.list_rules(conn)


@router.post("/alarm-rules", status_code=201, response_model=AlarmRuleCreated, summary="Create an alarm rule",
             responses={409: {"model": ErrorResponse, "description": "a rule of that name exists"},
                        422: {"model": ErrorResponse,
                              "description": "invalid field (limits, delay, severity, unit) or unknown facility"}})
def post_rule(body: AlarmRuleCreate, engine: EngineDep):
    with engine.begin() as conn:
        return al.create_rule(conn, al.RuleSpec(**body.model_dump()))


@router.delete("/alarm-rules/{rule_id}", status_code=204, summary="Delete an alarm rule and its alarms",
               responses={404: _E404})
def delete_rule(rule_id: Annotated[int, Path(description="rule id")], engine: EngineDep):
    with engine.begin() as conn:
        al.delete_rule(conn, rule_id)
    return Response(status_code=204)
