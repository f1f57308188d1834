"""Fleet files: which facilities a simulated fleet has, where, growing what, from when.

A fleet file (TOML, ``datasets/fleets/*.toml``) has a ``name``, a ``seed``, a default
``start_utc`` and a list ``[[facilities]]``. Each entry is either a shipped spec used as it is
(``spec = "path"``) or a facility generated from a spec used as a template
(``template = "path"`` with any of ``zones``, ``weather_station``, ``climate_zone``, ``name``).
Paths are relative to the fleet file.

Entry fields
------------
``id`` (str, required)
    Facility id in the fleet (``^[a-z0-9][a-z0-9_-]*$``, unique).
``spec`` | ``template`` (str, exactly one)
    Facility TOML. ``spec`` keeps it whole (its own id is replaced by ``id``); ``template``
    allows the changes below.
``zones`` (int, template only)
    Number of zones: the template's first ``zones`` zones; more than the template has repeats
    its zones as further rooms ``<zone id>-r<k>`` (footprints shifted north by the template's
    extent + 10 m, no partitions between copies; adjacency kept only among original zones).
``weather_station`` (str, template only)
    A station of ``datasets/climate/normals.csv``; the facility's location (latitude,
    longitude, elevation, time zone, state, city) is the station's, and its IECC climate zone
    is :data:`STATION_CLIMATE_ZONE` unless ``climate_zone`` is given. The tariff stays the
    template's.
``crop`` (str, required)
    The main crop; must be the crop species of at least one of the facility's zones.
``start_utc`` (ISO 8601, optional)
    Start of the facility's telemetry (default: the fleet's ``start_utc``).

Errors are :class:`twin.errors.SpecError` naming the file, the entry (index and id) and the
field, with what was expected and what was found.
"""

from __future__ import annotations

import copy
import csv
import tomllib
import zlib
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import tomli_w

from twin.errors import SpecError
from twin.spec.facility import Facility
from twin.spec.load import facility_from_dict

__all__ = ["Fleet", "FleetEntry", "STATION_CLIMATE_ZONE", "load_fleet", "facility_seed"]

NORMALS_CSV = Path(__file__).resolve().parents[2] / "datasets" / "climate" / "normals.csv"

#: IECC / ASHRAE 169-2020 climate zone of each normals station's county (IECC 2021 Figure
#: C301.1 and Table C301.1): Maricopa AZ 2B, Clark NV 3B, Miami-Dade FL 1A, Orange FL 2A,
#: Cook IL 5A, Wayne MI 5A, Franklin OH 5A, Essex NJ 4A, Philadelphia PA 4A.
STATION_CLIMATE_ZONE: dict[str, str] = {
    "AZ-phoenix": "2B", "NV-las-vegas": "3B", "FL-miami": "1A", "FL-orlando": "2A",
    "IL-chicago": "5A", "MI-detroit": "5A", "OH-columbus": "5A", "NJ-newark": "4A",
    "PA-philadelphia": "4A",
}
_ENTRY_KEYS = {"id", "spec", "template", "zones", "weather_station", "climate_zone", "crop",
               "start_utc", "name"}
_TOP_KEYS = {"name", "seed", "start_utc", "description", "facilities"}


@dataclass(frozen=True)
class FleetEntry:
    """One facility of a fleet, resolved and validated.

    Attributes
    ----------
    id : str
    facility : twin.spec.Facility
        The validated facility (id = the entry's id).
    spec_toml : bytes
        The facility as TOML (equipment by template name, recipes from the shipped library), as
        stored in the telemetry file's ``facility.toml`` attachment.
    crop : str
    start_utc : datetime
        Start of its telemetry (UTC, aware).
    source : str
        Where it came from (``spec``/``template`` path and changes), for listings.
    fleet : str
        Fleet name.
    seed : int
        The facility's seed (:func:`facility_seed` of the fleet seed and the id).
    """

    id: str
    facility: Facility
    spec_toml: bytes
    crop: str
    start_utc: datetime
    source: str
    fleet: str
    seed: int

    @property
    def n_zones(self) -> int:
        return len(self.facility.zones)

    @property
    def n_points(self) -> int:
        return sum(len(z.sensor_points()) for z in self.facility.zones)


@dataclass(frozen=True)
class Fleet:
    """A loaded fleet file."""

    name: str
    seed: int
    path: Path
    entries: tuple[FleetEntry, ...] = field(default_factory=tuple)

    def entry(self, facility_id: str) -> FleetEntry:
        for e in self.entries:
            if e.id == facility_id:
                return e
        raise SpecError(f"fleet {self.name!r}: no facility {facility_id!r}; expected one of {[e.id for e in self.entries]}")

    @property
    def n_points(self) -> int:
        return sum(e.n_points for e in self.entries)


def facility_seed(fleet_seed: int, facility_id: str) -> int:
    """Seed of one facility: ``(fleet_seed * 1_000_003 + crc32(id)) mod 2**31`` (stable across
    runs and Python versions; different facilities get independent sensor and fault streams
    even where their zone ids coincide)."""
    return int((int(fleet_seed) * 1_000_003 + zlib.crc32(facility_id.encode())) % (2**31))


def _stations() -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    with open(NORMALS_CSV, newline="") as f:
        for row in csv.DictReader(f):
            out.setdefault(row["station"], row)
    return out


def _parse_time(value: Any, where: str) -> datetime:
    if isinstance(value, datetime):
        dt = value
    elif isinstance(value, str):
        try:
            dt = datetime.fromisoformat(value.replace("Z", "+00:00"))
        except ValueError:
            raise SpecError(f"{where}: expected an ISO 8601 time like 2025-06-01T00:00:00Z, found {value!r}") from None
    else:
        raise SpecError(f"{where}: expected an ISO 8601 time string, found {type(value).__name__} {value!r}")
    return dt.replace(tzinfo=timezone.utc) if dt.tzinfo is None else dt.astimezone(timezone.utc)


def _read(path: Path, where: str) -> dict[str, Any]:
    if not path.is_file():
        raise SpecError(f"{where}: expected an existing TOML file, found no file {str(path)!r}")
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{where}: {path} is not valid TOML: {exc}") from None


def _repeat_zones(data: dict[str, Any], n: int) -> None:
    zones = data["zones"]
    base = len(zones)
    if n <= base:
        keep = {z["id"] for z in zones[:n]}
        data["zones"] = zones[:n]
        data["adjacency"] = [a for a in data.get("adjacency", []) if a["zone_a"] in keep and a["zone_b"] in keep]
        return
    ys = [z["geometry"].get("origin_y_m", 0.0) + z["geometry"]["width_m"] for z in zones]
    y0 = [z["geometry"].get("origin_y_m", 0.0) for z in zones]
    shift = max(ys) - min(y0) + 10.0
    out = list(zones)
    k = 1
    while len(out) < n:
        for z in zones:
            if len(out) == n:
                break
            c = copy.deepcopy(z)
            c["id"] = f"{z['id']}-r{k}"
            if "name" in c:
                c["name"] = f"{z.get('name', z['id'])} (copy {k})"
            c["geometry"]["origin_y_m"] = c["geometry"].get("origin_y_m", 0.0) + k * shift
            out.append(c)
        k += 1
    data["zones"] = out


def _entry(raw: Any, i: int, *, base: Path, fleet_name: str, fleet_seed: int, start: datetime,
           stations: dict[str, dict[str, str]], src: str) -> FleetEntry:
    where = f"{src}: facilities[{i}]"
    if not isinstance(raw, dict):
        raise SpecError(f"{where}: expected a table, found {type(raw).__name__}")
    fid = raw.get("id")
    if not isinstance(fid, str) or not fid:
        raise SpecError(f"{where}.id: expected a facility id string, found {fid!r}")
    where = f"{src}: facilities[{i}] ({fid})"
    unknown = sorted(set(raw) - _ENTRY_KEYS)
    if unknown:
        raise SpecError(f"{where}: unknown fields {unknown}; expected among {sorted(_ENTRY_KEYS)}")
    has_spec, has_tpl = "spec" in raw, "template" in raw
    if has_spec == has_tpl:
        raise SpecError(f"{where}: expected exactly one of 'spec' or 'template', found "
                        f"{'both' if has_spec else 'neither'}")
    key = "spec" if has_spec else "template"
    if not isinstance(raw[key], str):
        raise SpecError(f"{where}.{key}: expected a path string, found {raw[key]!r}")
    path = (base / raw[key]).resolve()
    data = _read(path, f"{where}.{key}")
    if has_spec:
        extra = sorted(set(raw) & {"zones", "weather_station", "climate_zone", "name"})
        if extra:
            raise SpecError(f"{where}: fields {extra} need 'template', not 'spec' (a spec is used as it is)")
    data["id"] = fid
    source = f"{key} {raw[key]}"
    if "name" in raw:
        data["name"] = str(raw["name"])
    if "zones" in raw:
        n = raw["zones"]
        if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= 200:
            raise SpecError(f"{where}.zones: expected an integer 1..200, found {n!r}")
        _repeat_zones(data, n)
        source += f", {n} zones"
    if "weather_station" in raw:
        st = raw["weather_station"]
        if st not in stations:
            raise SpecError(f"{where}.weather_station: expected one of {sorted(stations)}, found {st!r}")
        row = stations[st]
        data["weather_station"] = st
        data["location"] = {
            "latitude_deg": float(row["latitude_deg"]), "longitude_deg": float(row["longitude_deg"]),
            "elevation_m": float(row["elevation_m"]), "time_zone": row["time_zone"],
            "state": row["state"], "city": row["city"],
        }
        data["climate_zone"] = raw.get("climate_zone", STATION_CLIMATE_ZONE.get(st, data.get("climate_zone", "")))
        source += f", at {st}"
    elif "climate_zone" in raw:
        data["climate_zone"] = raw["climate_zone"]
    fac = facility_from_dict(data, source=where)
    crop = raw.get("crop")
    species = sorted({z.crop.species for z in fac.zones if z.crop is not None})
    if crop not in species:
        raise SpecError(f"{where}.crop: expected one of the zones' crops {species}, found {crop!r}")
    t0 = _parse_time(raw["start_utc"], f"{where}.start_utc") if "start_utc" in raw else start
    return FleetEntry(id=fac.id, facility=fac, spec_toml=tomli_w.dumps(data).encode(), crop=str(crop),
                      start_utc=t0, source=source, fleet=fleet_name, seed=facility_seed(fleet_seed, fac.id))


def load_fleet(path: str | Path) -> Fleet:
    """Load and validate a fleet file (see the module docstring).

    Raises
    ------
    twin.errors.SpecError
        Naming the file, the entry and the field.
    """
    p = Path(path)
    src = str(p)
    data = _read(p, "fleet file")
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise SpecError(f"{src}: unknown top-level fields {unknown}; expected among {sorted(_TOP_KEYS)}")
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise SpecError(f"{src}: name: expected a fleet name string, found {name!r}")
    seed = data.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise SpecError(f"{src}: seed: expected an integer >= 0, found {seed!r}")
    if "start_utc" not in data:
        raise SpecError(f"{src}: start_utc: expected a default start time, found none")
    start = _parse_time(data["start_utc"], f"{src}: start_utc")
    raw = data.get("facilities")
    if not isinstance(raw, list) or not raw:
        raise SpecError(f"{src}: facilities: expected a non-empty list of [[facilities]] tables, found {raw!r}")
    stations = _stations()
    entries = []
    seen: set[str] = set()
    for i, r in enumerate(raw):
        e = _entry(r, i, base=p.parent, fleet_name=name, fleet_seed=seed, start=start,
                   stations=stations, src=src)
        if e.id in seen:
            raise SpecError(f"{src}: facilities[{i}] ({e.id}).id: expected a unique id, found a duplicate")
        seen.add(e.id)
        entries.append(e)
    return Fleet(name=name, seed=seed, path=p, entries=tuple(entries))
