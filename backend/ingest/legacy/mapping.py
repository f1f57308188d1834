"""The mapping file of a legacy CSV import (``MAP.toml``) and the suggested mapping.

A mapping says how to read a controller's exports (time zone, date/time columns and formats,
delimiter, encoding, sentinel codes) and which export column feeds which point of the
facility's catalogue (``[columns."<header>"]`` with ``zone``, ``point`` and an optional
``scale``, ``offset`` and plausible ``range``). Layout and defaults: ``docs/ingest.md``,
"Legacy controller exports". :func:`load_mapping` checks it against the catalogue the database
holds (:func:`load_catalogue`); :func:`suggest_map` writes one from an export's header.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import sqlalchemy as sa
from sqlalchemy.engine import Engine

from ...db.models import Facility, Point, Zone
from ...errors import UnknownFacility
from .errors import MappingError
from .parse import (
    DATE_FORMATS,
    DEFAULT_MISSING_VALUES,
    TIME_FORMATS,
    ParseSpec,
    _detect,
    _split_datetime,
    normalise_header,
    read_table,
)

_TOP_KEYS = {"timezone", "delimiter", "encoding", "date_column", "time_column", "datetime_column", "date_format",
             "time_format", "datetime_format", "missing_values", "zero_rows", "skip_after_header", "columns", "ignore",
             "records"}
_COLUMN_KEYS = {"zone", "point", "scale", "offset", "range"}
_RECORD_KEYS = {"zone", "channel", "scale", "offset"}
#: Channels a ``[records."<header>"]`` table may feed: recorded actuator positions per zone and the
#: site's outdoor conditions, which no catalogue point holds. They are kept beside the telemetry
#: (the ``legacy-records.json`` attachment of the import's MCAP) for the calibrator's open-loop
#: replay (:mod:`twin.calibration.openloop`). Units after ``scale``/``offset``.
RECORD_ZONE_CHANNELS: dict[str, str] = {
    "vent_open": "roof vent opening, 0 closed .. 1 fully open [-] (a % column: scale = 0.01)",
    "screen_pos": "screen position, 0 open .. 1 fully closed [-]",
    "light_frac": "lamps on (or dimming) fraction, 0 .. 1 [-]",
    "pipe_t_c": "heating pipe (water) temperature [degC]",
    "co2_frac": "CO2 dosing valve, 0 .. 1 of capacity [-]",
}
RECORD_SITE_CHANNELS: dict[str, str] = {
    "outdoor_t_c": "outdoor air temperature [degC]",
    "outdoor_rh_pct": "outdoor relative humidity [%]",
    "solar_w_m2": "outdoor global (horizontal) radiation [W/m2]",
    "wind_m_s": "wind speed [m/s]",
}
_ENCODINGS = {"utf-8", "utf-8-sig", "cp1252", "latin-1", "iso-8859-1", "iso-8859-15"}


# ----------------------------------------------------------------------------------- catalogue


@dataclass(frozen=True)
class CatPoint:
    name: str
    quantity: str
    unit: str
    sensor: str
    index: int


@dataclass(frozen=True)
class CatZone:
    id: int
    key: str
    name: str
    points: tuple[CatPoint, ...]
    """In index order (the zone's packed telemetry array)."""

    def point(self, name: str) -> CatPoint | None:
        return next((p for p in self.points if p.name == name), None)


@dataclass(frozen=True)
class Catalogue:
    facility_id: str
    timezone: str
    zones: dict[str, CatZone]


def load_catalogue(engine: Engine, facility_id: str) -> Catalogue:
    """The registered zones and points of a facility; :class:`UnknownFacility` when it is not registered."""
    with engine.connect() as conn:
        fac = conn.execute(sa.select(Facility.id, Facility.timezone).where(Facility.id == facility_id)).first()
        if fac is None:
            known = conn.execute(sa.select(Facility.id).order_by(Facility.id).limit(10)).scalars().all()
            raise UnknownFacility(f"--facility: facility {facility_id!r} is not in the catalogue; expected a "
                                  f"registered facility (known: {known or 'none'}); register it first with "
                                  "`canopy facility register SPEC.toml`")
        zones: dict[str, CatZone] = {}
        zrows = conn.execute(sa.select(Zone.id, Zone.key, Zone.name).where(Zone.facility_id == facility_id)
                             .order_by(Zone.key)).all()
        pts: dict[int, list[CatPoint]] = {}
        if zrows:
            for zid, name, q, unit, sensor, idx in conn.execute(
                    sa.select(Point.zone_id, Point.name, Point.quantity, Point.unit, Point.sensor, Point.index)
                    .where(Point.zone_id.in_([z.id for z in zrows])).order_by(Point.zone_id, Point.index)):
                pts.setdefault(zid, []).append(CatPoint(name, q, unit, sensor, idx))
        for z in zrows:
            zones[z.key] = CatZone(z.id, z.key, z.name, tuple(pts.get(z.id, [])))
    return Catalogue(facility_id, fac.timezone, zones)


def plausible_range(quantity: str, unit: str) -> tuple[float, float] | None:
    """Default plausible range of a point: the transmitter span of its quantity in the paper's
    Table I (:data:`twin.spec.sensors.TABLE_I`) when the units agree, else none."""
    from twin.spec.sensors import TABLE_I

    row = TABLE_I.get(quantity)
    if row is None or row.unit != unit:
        return None
    return float(row.scale[0]), float(row.scale[1])


# ------------------------------------------------------------------------------------- mapping


@dataclass(frozen=True)
class ColumnMap:
    column: str
    zone: str
    point: str
    scale: float = 1.0
    offset: float = 0.0
    low: float = -math.inf
    high: float = math.inf
    range_source: str = "none"


@dataclass(frozen=True)
class Mapping:
    path: str
    spec: ParseSpec
    columns: tuple[ColumnMap, ...]
    ignore: tuple[str, ...] = ()
    records: tuple["RecordMap", ...] = ()
    """Actuator and outdoor columns kept beside the telemetry (``[records."<header>"]``)."""


@dataclass(frozen=True)
class RecordMap:
    """A column that feeds a recorded actuator / outdoor channel (:data:`RECORD_ZONE_CHANNELS`,
    :data:`RECORD_SITE_CHANNELS`) instead of a catalogue point; ``zone`` is None for the site."""

    column: str
    zone: str | None
    channel: str
    scale: float = 1.0
    offset: float = 0.0


def _line_of(text: str, needle: str, *, key: bool = False) -> int | None:
    """Line (1-based) of the first line holding ``needle`` (with ``key``: a line ``needle = ...``)."""
    pat = re.compile(rf"^\s*{re.escape(needle)}\s*=") if key else None
    for i, line in enumerate(text.splitlines(), 1):
        if line.lstrip().startswith("#"):
            continue
        if (pat.match(line) if pat else needle in line):
            return i
    return None


def load_mapping(path: Path, catalogue: Catalogue) -> Mapping:
    """Read and check a mapping file against the facility's catalogue (:class:`MappingError`
    naming the file, the key and, where found, its line)."""
    src = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MappingError(f"{src}: cannot read the mapping: {exc}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MappingError(f"{src}: expected a TOML mapping: {exc}") from None

    def err(key: str, msg: str, needle: str | None = None) -> MappingError:
        ln = _line_of(text, needle) if needle else _line_of(text, key, key=True)
        return MappingError(f"{src}{f': line {ln}' if ln else ''}: {key}: {msg}")

    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise err(unknown[0], f"unknown key; expected one of {sorted(_TOP_KEYS)}")

    def text_opt(key: str) -> str | None:
        v = doc.get(key)
        if v is None:
            return None
        if not isinstance(v, str) or not v.strip():
            raise err(key, f"expected a non-empty string, found {v!r}")
        return v

    tz = text_opt("timezone")
    if tz is None:
        raise MappingError(f"{src}: timezone: expected the IANA time zone of the controller's clock "
                           f"(e.g. \"Europe/Amsterdam\"; the facility's is {catalogue.timezone!r}), found none")
    try:
        ZoneInfo(tz)
    except (ZoneInfoNotFoundError, ValueError):
        raise err("timezone", f"expected an IANA time zone such as \"Europe/Amsterdam\" or \"Etc/GMT-1\", "
                              f"found {tz!r}") from None
    dcol, tcol, dtcol = (text_opt(k) for k in ("date_column", "time_column", "datetime_column"))
    if dtcol is not None and (dcol is not None or tcol is not None):
        raise err("datetime_column", "expected either datetime_column or date_column (+ time_column), found both")
    if dtcol is None and dcol is None:
        raise MappingError(f"{src}: date_column: expected date_column (and time_column) or datetime_column, "
                           "found neither")
    if tcol is not None and dcol is None:
        raise err("time_column", "expected date_column with it, found none")
    fmts = {k: text_opt(k) for k in ("date_format", "time_format", "datetime_format")}
    for k, v in fmts.items():
        if v is not None and "%" not in v:
            raise err(k, f"expected a strptime format such as \"%d-%m-%Y\", found {v!r}")
    if fmts["datetime_format"] is not None and dtcol is None:
        raise err("datetime_format", "expected datetime_column with it, found date_column")
    delim = text_opt("delimiter")
    if delim is not None and delim not in (";", ",", "\t", "|"):
        raise err("delimiter", f"expected one of ';', ',', '\\t', '|', found {delim!r}")
    enc = text_opt("encoding")
    if enc is not None and enc.lower() not in _ENCODINGS:
        raise err("encoding", f"expected one of {sorted(_ENCODINGS)}, found {enc!r}")
    mv = doc.get("missing_values", list(DEFAULT_MISSING_VALUES))
    if not isinstance(mv, list) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and
                                           math.isfinite(x) for x in mv):
        raise err("missing_values", f"expected a list of finite numbers, found {mv!r}")
    zr = doc.get("zero_rows", "missing")
    if zr not in ("missing", "keep"):
        raise err("zero_rows", f"expected \"missing\" (all-zero rows are logger dropouts) or \"keep\", found {zr!r}")
    skip = doc.get("skip_after_header", 0)
    if isinstance(skip, bool) or not isinstance(skip, int) or not 0 <= skip <= 10:
        raise err("skip_after_header", f"expected an integer 0..10 (lines after the header to skip, e.g. a units "
                                       f"line), found {skip!r}")
    ign = doc.get("ignore", [])
    if not isinstance(ign, list) or not all(isinstance(x, str) for x in ign):
        raise err("ignore", f"expected a list of column names, found {ign!r}")
    cols = doc.get("columns")
    if not isinstance(cols, dict) or not cols:
        raise MappingError(f"{src}: columns: expected at least one [columns.\"<header>\"] table with zone and "
                           "point, found none")
    out: list[ColumnMap] = []
    seen_points: dict[tuple[str, str], str] = {}
    seen_cols: set[str] = set()
    time_cols = {normalise_header(c) for c in (dcol, tcol, dtcol) if c}

    def value_column(table: str, raw: str) -> tuple[str, str, str]:
        """The ``[<table>."<raw>"]`` entry's key, error needle and normalised column name, checked
        against the date/time columns and every value column mapped so far (points and records)."""
        key = f"{table}.{json.dumps(raw, ensure_ascii=False)}"
        needle = json.dumps(raw, ensure_ascii=False)
        col = normalise_header(raw)
        if not col:
            raise err(key, "expected a column name, found an empty one", needle)
        if col in seen_cols:
            raise err(key, f"column {col!r} is mapped twice (after whitespace normalisation)", needle)
        if col in time_cols:
            raise err(key, "expected a value column, found the date/time column", needle)
        seen_cols.add(col)
        return key, needle, col

    def scale_offset(entry: dict, key: str, needle: str) -> tuple[float, float]:
        """The entry's ``scale`` (finite, not 0; default 1) and ``offset`` (finite; default 0)."""
        nums: dict[str, float] = {}
        for k, default in (("scale", 1.0), ("offset", 0.0)):
            v = entry.get(k, default)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (k == "scale" and v == 0):
                raise err(f"{key}.{k}", f"expected a finite number{' other than 0' if k == 'scale' else ''}, "
                                        f"found {v!r}", needle)
            nums[k] = float(v)
        return nums["scale"], nums["offset"]

    for raw, entry in cols.items():
        key, needle, col = value_column("columns", raw)
        if not isinstance(entry, dict):
            raise err(key, f"expected a table with zone and point, found {entry!r}", needle)
        bad = sorted(set(entry) - _COLUMN_KEYS)
        if bad:
            raise err(f"{key}.{bad[0]}", f"unknown key; expected one of {sorted(_COLUMN_KEYS)}", needle)
        zone, point = entry.get("zone"), entry.get("point")
        if not isinstance(zone, str) or zone not in catalogue.zones:
            raise err(f"{key}.zone", f"expected a zone of facility {catalogue.facility_id!r} "
                                     f"({sorted(catalogue.zones)}), found {zone!r}", needle)
        z = catalogue.zones[zone]
        if not isinstance(point, str) or z.point(point) is None:
            raise err(f"{key}.point", f"expected a point of zone {zone!r} ({[p.name for p in z.points]}), "
                                      f"found {point!r}", needle)
        if (zone, point) in seen_points:
            raise err(f"{key}.point", f"point {zone}/{point} is already fed by column {seen_points[zone, point]!r}",
                      needle)
        seen_points[zone, point] = col
        scale, offset = scale_offset(entry, key, needle)
        cp = z.point(point)
        assert cp is not None
        rng = entry.get("range")
        if rng is not None:
            if (not isinstance(rng, list) or len(rng) != 2 or
                    not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in rng) or not rng[0] < rng[1]):
                raise err(f"{key}.range", f"expected [low, high] with low < high in {cp.unit!r}, found {rng!r}", needle)
            lo, hi, rsrc = float(rng[0]), float(rng[1]), "mapping"
        else:
            span = plausible_range(cp.quantity, cp.unit)
            lo, hi, rsrc = (span[0], span[1], "Table I transmitter span") if span else (-math.inf, math.inf, "none")
        out.append(ColumnMap(col, zone, point, scale, offset, lo, hi, rsrc))
    recs: list[RecordMap] = []
    rdoc = doc.get("records", {})
    if not isinstance(rdoc, dict):
        raise err("records", f"expected tables [records.\"<header>\"] with channel (and zone), found {rdoc!r}")
    seen_rec: dict[tuple[str | None, str], str] = {}
    for raw, entry in rdoc.items():
        key, needle, col = value_column("records", raw)
        if not isinstance(entry, dict):
            raise err(key, f"expected a table with channel (and zone), found {entry!r}", needle)
        bad = sorted(set(entry) - _RECORD_KEYS)
        if bad:
            raise err(f"{key}.{bad[0]}", f"unknown key; expected one of {sorted(_RECORD_KEYS)}", needle)
        zone, channel = entry.get("zone"), entry.get("channel")
        if zone is not None and (not isinstance(zone, str) or zone not in catalogue.zones):
            raise err(f"{key}.zone", f"expected a zone of facility {catalogue.facility_id!r} "
                                     f"({sorted(catalogue.zones)}) or no zone (a site channel), found {zone!r}", needle)
        allowed = RECORD_ZONE_CHANNELS if zone is not None else RECORD_SITE_CHANNELS
        if channel not in allowed:
            other = RECORD_SITE_CHANNELS if zone is not None else RECORD_ZONE_CHANNELS
            hint = (" (a site channel: leave zone out)" if zone is not None else " (a zone channel: set zone)") \
                if channel in other else ""
            raise err(f"{key}.channel", f"expected one of {sorted(allowed)}{hint}, found {channel!r}", needle)
        if (zone, channel) in seen_rec:
            raise err(f"{key}.channel", f"channel {zone or 'site'}/{channel} is already fed by column "
                                        f"{seen_rec[zone, channel]!r}", needle)
        seen_rec[zone, channel] = col
        scale, offset = scale_offset(entry, key, needle)
        recs.append(RecordMap(col, zone, str(channel), scale, offset))
    spec = ParseSpec(
        timezone=tz, columns=tuple(c.column for c in out) + tuple(r.column for r in recs),
        date_column=normalise_header(dcol) if dcol else None, time_column=normalise_header(tcol) if tcol else None,
        datetime_column=normalise_header(dtcol) if dtcol else None, date_format=fmts["date_format"],
        time_format=fmts["time_format"], datetime_format=fmts["datetime_format"], delimiter=delim, encoding=enc,
        missing_values=tuple(float(x) for x in mv), zero_rows_missing=zr == "missing", skip_after_header=skip)
    return Mapping(path=src, spec=spec, columns=tuple(out), ignore=tuple(normalise_header(x) for x in ign),
                   records=tuple(recs))


# ---------------------------------------------------------------------------------- suggestion

_PREFIX = re.compile(
    r"^(?:afd(?:eling)?|comp(?:artiment|artment)?|abt(?:eilung)?|kas|zone|sect(?:ion|ie)?|room|cel|bay|house|haus)"
    r"\.?\s*[-_:#]?\s*(\d+)(?![\d.,])[\s.:_-]*", re.IGNORECASE)
_UNIT = re.compile(r"[\[(]\s*([^\])]+?)\s*[\])]\s*$")
_DATETIME = re.compile(r"^(?:datum\s*[/ _-]?\s*(?:tijd|zeit)|date\s*[/ _-]?\s*time|datetime|timestamp|zeitstempel|"
                       r"tijdstip|time\s*stamp)$", re.IGNORECASE)
_DATE = re.compile(r"^(?:datum|date|dato|data|fecha|dag|tag|day)$", re.IGNORECASE)
_TIME = re.compile(r"^(?:tijd|time|zeit|uhrzeit|hora|tid|ora|uur)$", re.IGNORECASE)

#: Header keywords → kind, tried in order (more specific first), and the catalogue quantities a
#: kind may feed. The Table I quantities first; the other names are those other producers use
#: (synthetic files: ``air_temperature``, ``relative_humidity``) or a catalogue might add.
KINDS: tuple[tuple[str, str], ...] = (
    ("pipe_t", r"buis|pipe|rohr|heizung|verwarming|heating"),
    ("vent_position", r"raam|vent(?!il)|l[uü]ftung|lueftung|window|fenster"),
    ("screen_position", r"scherm|screen|schirm"),
    ("lamp", r"lamp|belicht|son-?t|\bled\b|assim|beleuchtung|lighting"),
    ("leaf_t", r"blad|leaf|blatt"),
    ("sub_t", r"(?:mat|substr|slab|wortel|root)\w*\s*-?\s*temp"),
    ("co2", r"co2|co₂"),
    ("ppfd", r"\bpar\b|[µu]mol|ppfd"),
    ("radiation", r"\brad\b|radiation|straling|strahlung|w\s*/\s*m\s*(?:2|²)|\bglobal"),
    ("vwc", r"\bvwc\b|\bwg\b|watergehalte|wassergehalt"),
    ("sub_ec", r"\bec\b"),
    ("sol_ph", r"\bph\b"),
    ("dp", r"druk|pressure|\bdp\b|\bpa\b"),
    ("power", r"vermogen|power|leistung|\bkw\b"),
    ("flow", r"debiet|flow|durchfluss"),
    ("air_t", r"temp|°\s*c|\bdegc\b|\bt\b"),
    ("air_rh", r"\brv\b|\brh\b|vocht|feucht|humid|\bhum\b|%"),
)
QUANTITIES: dict[str, tuple[str, ...]] = {
    "air_t": ("air_t", "air_temperature"),
    "air_rh": ("air_rh", "relative_humidity"),
    "co2": ("co2", "co2_concentration"),
    "ppfd": ("ppfd", "par"),
    "radiation": ("outdoor_radiation", "global_radiation", "solar_radiation", "radiation"),
    "pipe_t": ("pipe_t", "pipe_temperature", "heating_pipe_t"),
    "vent_position": ("vent_position", "vent", "window_position"),
    "screen_position": ("screen_position", "screen"),
    "lamp": ("lamp", "lamp_status", "lighting", "lamp_power"),
    "leaf_t": ("leaf_t", "leaf_temperature"),
    "sub_t": ("sub_t", "substrate_temperature"),
    "vwc": ("vwc",),
    "sub_ec": ("sub_ec", "sol_ec"),
    "sol_ph": ("sol_ph",),
    "dp": ("dp",),
    "power": ("power",),
    "flow": ("flow",),
    "outdoor_t": ("outdoor_t", "outdoor_air_t", "outside_t"),
    "outdoor_rh": ("outdoor_rh", "outside_rh"),
}
_OUTDOOR = re.compile(r"buiten|outside|outdoor|au(?:ss|ß)en|extern|weather|weer", re.IGNORECASE)
_LABEL = {"air_t": "air temperature", "air_rh": "relative humidity", "co2": "CO2", "ppfd": "PPFD",
          "radiation": "radiation", "pipe_t": "pipe temperature", "vent_position": "vent position",
          "screen_position": "screen position", "lamp": "lamp", "leaf_t": "leaf temperature",
          "sub_t": "substrate temperature", "vwc": "substrate water content", "sub_ec": "EC", "sol_ph": "pH",
          "dp": "differential pressure", "power": "power", "flow": "flow", "outdoor_t": "outdoor temperature",
          "outdoor_rh": "outdoor humidity"}


def classify(header: str) -> tuple[int | None, str | None, str | None]:
    """(compartment number or None, kind or None, unit text or None) of an export column header."""
    h = normalise_header(header)
    comp = None
    m = _PREFIX.match(h)
    rest = h
    if m is not None:
        comp, rest = int(m.group(1)), h[m.end():]
    um = _UNIT.search(rest)
    unit = um.group(1) if um else None
    low = rest.lower()
    kind = None
    for k, pat in KINDS:
        if re.search(pat, low, re.IGNORECASE):
            kind = k
            break
    if kind in ("air_t", "air_rh") and _OUTDOOR.search(low):
        kind = "outdoor_t" if kind == "air_t" else "outdoor_rh"
    return comp, kind, unit


_RECORD_OF_KIND = {"vent_position": "vent_open", "screen_position": "screen_pos", "lamp": "light_frac",
                   "pipe_t": "pipe_t_c", "outdoor_t": "outdoor_t_c", "outdoor_rh": "outdoor_rh_pct",
                   "radiation": "solar_w_m2"}


def _record_for(h: str, comp: int | None, kind: str | None, unit_text: str | None,
                catalogue: Catalogue) -> str | None:
    """A commented ``[records]`` table for an actuator or outdoor column (None for others)."""
    ch = _RECORD_OF_KIND.get(kind or "")
    if ch is None:
        return None
    site = ch in RECORD_SITE_CHANNELS
    if kind == "radiation" and comp is not None:
        return None  # a compartment's own radiation sensor is not the outdoor radiation
    zone = None
    if not site:
        zone, _ = _zone_for(comp, catalogue)
        if zone is None:
            return None
    pct = unit_text is not None and unit_text.strip() == "%" and ch in ("vent_open", "screen_pos", "light_frac")
    out = [f"# [records.{_q(h)}]"] + ([f"# zone = {_q(zone)}"] if zone else []) + [f"# channel = {_q(ch)}"]
    return "\n".join(out + (["# scale = 0.01  # % -> 0..1"] if pct else []))


def _zone_for(comp: int | None, catalogue: Catalogue) -> tuple[str | None, str]:
    keys = sorted(catalogue.zones)
    if comp is None:
        if len(keys) == 1:
            return keys[0], "the facility's only zone"
        return None, "no compartment prefix and the facility has several zones"
    by_number = [k for k in keys if (nums := re.findall(r"\d+", k + " " + catalogue.zones[k].name))
                 and int(nums[0]) == comp]
    if len(by_number) == 1:
        return by_number[0], f"compartment {comp} -> zone {by_number[0]} (by number)"
    if 1 <= comp <= len(keys):
        return keys[comp - 1], f"compartment {comp} -> zone {keys[comp - 1]} (the {comp}. zone by key)"
    return None, f"compartment {comp}: the facility has no such zone ({keys})"


_FACTOR = re.compile(r"^(?:x\s*)?(\d+(?:[.,]\d+)?)\s*(?=\S)")


def _unit_conversion(unit_text: str | None, unit: str) -> tuple[float, float] | None:
    """(scale, offset) from a header's unit text to the point's unit: a leading factor (``0,1 °C``:
    tenths, ``x10 ppm``), °F → degC, kW → W; None when nothing is to convert."""
    if unit_text is None:
        return None
    u = unit_text.replace(" ", "").lower()
    m = _FACTOR.match(unit_text.strip())
    if m is not None:
        factor = float(m.group(1).replace(",", "."))
        rest = unit_text.strip()[m.end():]
        inner = _unit_conversion(rest, unit)
        if factor > 0 and factor != 1:
            return factor * (inner[0] if inner else 1.0), (inner[1] if inner else 0.0)
        return inner
    if unit == "degC" and u in ("°f", "degf", "f"):
        return 5.0 / 9.0, -32.0 * 5.0 / 9.0
    if unit == "W" and u == "kw":
        return 1000.0, 0.0
    return None


def _q(s: str) -> str:
    """A TOML basic string."""
    return json.dumps(s, ensure_ascii=False)


def header_of_export(path: Path, *, delimiter: str | None = None, encoding: str | None = None):
    """The header, its time columns and the first rows of an export, for :func:`suggest_map`."""

    def is_header(fields: list[str]) -> bool:
        return len(fields) >= 2 and any(_DATETIME.match(f) or _DATE.match(f) for f in fields)

    return read_table(path, delimiter=delimiter, encoding=encoding, is_header=is_header,
                      expect="a line with a date or datetime column (Datum, Date, Datum/Tijd, Timestamp, ...)")


def suggest_map(paths: list[Path], catalogue: Catalogue) -> str:
    """A mapping (TOML text) derived from the exports' headers against the facility's catalogue:
    compartment prefix → zone, keyword → quantity → the zone's next unused point of it; columns
    left unmatched are listed as comments."""
    if not paths:
        raise MappingError("--suggest-map: expected at least one CSV export, found none")
    table = header_of_export(paths[0])
    header = table.header
    dt = next((h for h in header if _DATETIME.match(h)), None)
    dcol = None if dt else next((h for h in header if _DATE.match(h)), None)
    tcol = None if dt else next((h for h in header if _TIME.match(h)), None)
    rows = table.rows[:50]
    lines = [f"# Suggested by `canopy ingest --csv --suggest-map` for facility {catalogue.facility_id!r} from",
             f"# {paths[0]} (header line {table.header_line}, delimiter {table.delimiter!r}, {table.encoding}).",
             "# Check every entry, then import with --map. Columns not mapped are listed at the end.",
             f"timezone = {_q(catalogue.timezone)}  # the facility's zone; set the zone of the controller's clock",
             f"delimiter = {_q(table.delimiter)}"]
    if table.encoding != "utf-8":
        lines.append(f"encoding = {_q(table.encoding)}")
    fmt_notes = []
    if dt is not None:
        j = header.index(dt)
        lines.append(f"datetime_column = {_q(dt)}")
        vals = [(ln, f[j]) for ln, f in rows if j < len(f)]
        if vals:
            try:
                df = _detect(table.path, [(ln, _split_datetime(v)[0]) for ln, v in vals], DATE_FORMATS, "date", dt)
                tf = _detect(table.path, [(ln, _split_datetime(v)[1]) for ln, v in vals], TIME_FORMATS, "time", dt)
                lines.append(f"datetime_format = {_q(df + ' ' + tf)}")
            except Exception as exc:  # noqa: BLE001 - a suggestion: say so and go on
                fmt_notes.append(f"# datetime_format: not detected ({exc})")
    elif dcol is not None:
        lines.append(f"date_column = {_q(dcol)}")
        if tcol is not None:
            lines.append(f"time_column = {_q(tcol)}")
        for col, fmts, what in ((dcol, DATE_FORMATS, "date"), (tcol, TIME_FORMATS, "time")):
            if col is None:
                continue
            j = header.index(col)
            vals = [(ln, f[j].strip()) for ln, f in rows if j < len(f)]
            if what == "time":
                vals = [(ln, "00:00" if v.startswith("24:00") else v) for ln, v in vals]
            if vals:
                try:
                    lines.append(f"{what}_format = {_q(_detect(table.path, vals, fmts, what, col))}")
                except Exception as exc:  # noqa: BLE001
                    fmt_notes.append(f"# {what}_format: not detected ({exc})")
    lines.extend(fmt_notes)
    lines.append("missing_values = [" + ", ".join(f"{x:g}" if x != int(x) else str(int(x))
                                                  for x in DEFAULT_MISSING_VALUES) + "]")
    lines.append("")
    used: set[tuple[str, str]] = set()
    unmatched: list[str] = []
    time_cols = {c for c in (dt, dcol, tcol) if c}
    records: list[str] = []
    for h in header:
        if not h or h in time_cols:
            continue
        comp, kind, unit_text = classify(h)
        rec = _record_for(h, comp, kind, unit_text, catalogue)
        if rec is not None:
            records.append(rec)
        if kind is None:
            unmatched.append(f"# {_q(h)}: no known keyword")
            continue
        zone, why = _zone_for(comp, catalogue)
        if zone is None:
            unmatched.append(f"# {_q(h)}: {_LABEL[kind]}; {why}")
            continue
        z = catalogue.zones[zone]
        cands = [p for p in z.points if p.quantity in QUANTITIES[kind] and (zone, p.name) not in used]
        if kind == "radiation" and not cands:
            pp = [p for p in z.points if p.quantity in QUANTITIES["ppfd"] and (zone, p.name) not in used]
            hint = (f"; zone {zone}'s {pp[0].name} is PPFD inside: mapping a radiation column to it needs a "
                    "conversion (scale) and is not suggested") if pp else ""
            unmatched.append(f"# {_q(h)}: radiation; zone {zone} has no radiation point{hint}")
            continue
        if not cands:
            have = any(p.quantity in QUANTITIES[kind] for p in z.points)
            unmatched.append(f"# {_q(h)}: {_LABEL[kind]}; zone {zone} has "
                             f"{'no unused' if have else 'no'} such point (ignored on import)")
            continue
        p = cands[0]
        used.add((zone, p.name))
        lines.append(f"[columns.{_q(h)}]")
        lines.append(f"zone = {_q(zone)}")
        lines.append(f"point = {_q(p.name)}  # {p.quantity} [{p.unit}]; {why}")
        conv = _unit_conversion(unit_text, p.unit)
        if conv is not None:
            lines.append(f"scale = {conv[0]!r}  # {unit_text} -> {p.unit}")
            lines.append(f"offset = {conv[1]!r}")
        lines.append("")
    if unmatched:
        lines.append("# Not mapped (add a [columns.\"...\"] table to map one to a point of the catalogue):")
        lines.extend(unmatched)
    if records:
        lines.append("")
        lines.append("# Actuator and outdoor columns the calibrator replays (`canopy calibrate run`, docs/calibration.md)")
        lines.append("# are kept beside the telemetry as [records]; uncomment the ones to keep:")
        lines.extend(records)
    others = []
    for extra in paths[1:]:
        try:
            hx = header_of_export(extra).header
        except Exception:  # noqa: BLE001 - the import reports it with its line
            continue
        others.extend(f"# {_q(h)} (only in {extra})" for h in hx if h and h not in header and h not in others)
    if others:
        lines.append("# Columns of the other files that the first one lacks:")
        lines.extend(dict.fromkeys(others))
    return "\n".join(lines) + "\n"

