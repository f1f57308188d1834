"""Register facility specifications in the catalogue (facilities, zones, points).

The point list of a zone is exactly :meth:`twin.spec.Zone.sensor_points`, in that order; a point's
``index`` is its position in the zone's packed telemetry array, so the catalogue and the telemetry
files agree by construction.
"""

from __future__ import annotations

import hashlib
import tomllib
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from twin.errors import SpecError
from twin.spec import Facility as FacilitySpec
from twin.spec import load_facility
from twin.spec.load import facility_from_dict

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


#: Top-level tables of the shipped library files next to the facility specs, and what they are.
LIBRARY_KINDS = {"templates": "equipment template library", "recipes": "recipe library"}


def library_kind(path: Path) -> str | None:
    """What a TOML file in ``datasets/facilities/`` is when it is a library, not a facility spec.

    A file with no ``id`` and no ``zones`` whose top-level tables are only ``templates`` or
    ``recipes`` is the equipment-template or recipe library that facility specs refer to; returns
    its description, or ``None`` for anything else (which is then validated as a facility spec).
    """
    try:
        doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None  # load_facility reports it with its own message
    keys = set(doc)
    if "id" in keys or "zones" in keys or not keys or not keys <= set(LIBRARY_KINDS):
        return None
    return " and ".join(LIBRARY_KINDS[k] for k in sorted(keys))


def register_spec_toml(session: Session, spec_toml: bytes, *, source: str, expected_id: str | None = None,
                       replace: bool = False) -> Registration:
    """Register a facility given as TOML bytes (a fleet entry's spec, a telemetry file's
    ``facility.toml`` attachment); the spec hash is the sha256 of those bytes.

    ``expected_id``, when given, must be the spec's id (the facility the telemetry file names).
    """
    try:
        data = tomllib.loads(spec_toml.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SpecError(f"{source}: expected a facility spec in TOML, found undecodable text ({exc})") from None
    spec = facility_from_dict(data, source=source)
    if expected_id is not None and spec.id != expected_id:
        raise SpecError(f"{source}: id: expected {expected_id!r} (the facility the file's channels name), "
                        f"found {spec.id!r}")
    return register_facility(session, spec, spec_sha256=hashlib.sha256(spec_toml).hexdigest(), replace=replace)


def register_fleet(session: Session, fleet_path: Path, *, replace: bool = False) -> list[Registration]:
    """Register every facility a fleet file defines (:func:`twin.spec.fleet.load_fleet`), each
    with the spec its telemetry files carry, so registering again, or from a file's attachment,
    is a no-op."""
    from twin.spec.fleet import load_fleet

    fleet = load_fleet(fleet_path)
    return [register_facility(session, e.facility, spec_sha256=hashlib.sha256(e.spec_toml).hexdigest(),
                              replace=replace) for e in fleet.entries]


def facility_ids(session: Session) -> list[str]:
    return list(session.scalars(select(Facility.id).order_by(Facility.id)))
