"""Register facility specifications in the catalogue (facilities, zones, points).

The point list of a zone is exactly :meth:`twin.spec.Zone.sensor_points`, in that order; a point's
``index`` is its position in the zone's packed telemetry array, so the catalogue and the telemetry
files agree by construction.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from twin.spec import Facility as FacilitySpec
from twin.spec import load_facility

from .db.models import Facility, Point, Zone
from .errors import Conflict


@dataclass(frozen=True)
class Registration:
    facility_id: str
    created: bool
    zones: int
    points: int


def _points_of(zone_spec) -> list[Point]:
    return [
        Point(name=p.point, quantity=p.quantity, unit=p.unit, sensor=p.sensor, index=i)
        for i, p in enumerate(zone_spec.sensor_points())
    ]


def register_facility(session: Session, spec: FacilitySpec, *, spec_sha256: str | None = None,
                      replace: bool = False) -> Registration:
    """Add ``spec`` to the catalogue; the caller commits.

    A facility already registered with the same spec hash is left as it is. One registered from a
    different spec raises :class:`Conflict` unless ``replace`` is set, in which case zones and points
    are rewritten from the new spec.
    """
    existing = session.get(Facility, spec.id)
    if existing is not None:
        if spec_sha256 is not None and existing.spec_sha256 == spec_sha256:
            n_points = sum(len(z.points) for z in existing.zones)
            return Registration(spec.id, False, len(existing.zones), n_points)
        if not replace:
            raise Conflict(
                f"facility {spec.id!r} is already registered from another spec "
                f"(sha256 {existing.spec_sha256 or 'unknown'}); pass replace=True (CLI: --replace) to overwrite"
            )
        session.delete(existing)
        session.flush()
    loc = spec.location
    fac = Facility(id=spec.id, name=spec.name, kind=spec.kind, latitude_deg=loc.latitude_deg,
                   longitude_deg=loc.longitude_deg, elevation_m=loc.elevation_m, timezone=loc.time_zone,
                   climate_zone=spec.climate_zone, spec_sha256=spec_sha256)
    for z in spec.zones:
        zone = Zone(key=z.id, name=z.name or z.id, floor_area_m2=z.floor_area_m2, volume_m3=z.volume_m3)
        zone.points = _points_of(z)
        fac.zones.append(zone)
    session.add(fac)
    session.flush()
    return Registration(spec.id, True, len(fac.zones), sum(len(z.points) for z in fac.zones))


def register_file(session: Session, path: Path, *, replace: bool = False) -> Registration:
    """Load a facility TOML (validated by :func:`twin.spec.load_facility`) and register it."""
    digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return register_facility(session, load_facility(path), spec_sha256=digest, replace=replace)


def facility_ids(session: Session) -> list[str]:
    return list(session.scalars(select(Facility.id).order_by(Facility.id)))
