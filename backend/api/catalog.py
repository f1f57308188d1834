"""Catalogue routes: facilities, their zones, and the points of a zone."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException
from pydantic import BaseModel, ConfigDict
from sqlalchemy import select

from ..db.models import Facility, Point, Zone
from .deps import SessionDep, id_in_range

router = APIRouter(prefix="/api/v1", tags=["catalogue"])


class FacilityPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: str
    name: str
    kind: str
    latitude_deg: float
    longitude_deg: float
    elevation_m: float
    timezone: str
    climate_zone: str


class ZonePublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    facility_id: str
    key: str
    name: str
    floor_area_m2: float
    volume_m3: float


class PointPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    zone_id: int
    name: str
    quantity: str
    unit: str
    sensor: str
    index: int


@router.get("/facilities", response_model=list[FacilityPublic], summary="List facilities")
def list_facilities(session: SessionDep) -> list[Facility]:
    return list(session.scalars(select(Facility).order_by(Facility.id)))


@router.get("/facilities/{facility_id}/zones", response_model=list[ZonePublic], summary="Zones of a facility")
def list_zones(facility_id: str, session: SessionDep) -> list[Zone]:
    if session.get(Facility, facility_id) is None:
        raise HTTPException(404, detail=f"unknown facility {facility_id!r}")
    return list(session.scalars(select(Zone).where(Zone.facility_id == facility_id).order_by(Zone.key)))


@router.get("/facilities/{facility_id}/spec", summary="The facility spec it was registered from, as JSON")
def facility_spec(facility_id: str, session: SessionDep) -> dict:
    """The :class:`twin.spec.Facility` the catalogue's spec hash names (a shipped spec file, or the
    spec attached to the facility's archived telemetry), as JSON: what the viewers build geometry
    and VPD targets from. 404 for an unknown facility or one whose spec cannot be found."""
    from ..errors import NotFound
    from ..whatif import BadWhatIf, registered_spec

    try:
        spec = registered_spec(session, facility_id)
    except BadWhatIf as exc:
        raise NotFound(str(exc)) from exc
    return spec.model_dump(mode="json", by_alias=True)


@router.get("/zones/{zone_id}/points", response_model=list[PointPublic], summary="Points of a zone")
def list_points(zone_id: int, session: SessionDep) -> list[Point]:
    if not id_in_range(zone_id) or session.get(Zone, zone_id) is None:
        raise HTTPException(404, detail=f"unknown zone id {zone_id}")
    return list(session.scalars(select(Point).where(Point.zone_id == zone_id).order_by(Point.index)))
