"""Weather files for a run: EPW, TMY3 or the Canopy weather CSV, checked for the run's period.

:func:`load_weather` is what ``canopy twin simulate --weather FILE`` calls. It picks the reader
from the file (``.epw``: EnergyPlus; ``.csv``: TMY3 when line 2 is TMY3's column header, else
the Canopy weather CSV), places a typical-year file (TMY3, or an EPW whose records come from
several years) in the years of the run, keeps the records that bracket the run, and checks
them: every value the physics uses must be finite and inside :data:`CSV_COLUMNS`' range, and
the records must cover the run. Errors are one :class:`~twin.errors.DomainError` line naming
the file, the row (line number in the file), the column, the value and the allowed range.

The Canopy weather CSV (:func:`read_weather_csv`; docs/weather.md) has a header line and one
row per time stamp; lines starting with ``#`` are comments:

============  ==============  ==============  =============================================
column        unit            allowed         meaning
============  ==============  ==============  =============================================
``time``      ISO 8601        increasing      time stamp; without an offset it is UTC
``time_s``    s since epoch   increasing      instead of ``time``: seconds since 1970 UTC
``t_air_c``   °C              [-60, 60]       outdoor dry-bulb temperature
``rh_pct``    %               [0, 100]        outdoor relative humidity
``ghi_w_m2``  W/m²            [0, 1500]       global horizontal irradiance at the time stamp
``wind_m_s``  m/s             [0, 80]         wind speed
``t_sky_c``   °C              [-100, 60]      optional: effective sky temperature
``co2_ppm``   µmol/mol        [250, 2000]     optional: outdoor CO2 (drives infiltration and
                                              vent exchange; default 420)
``pressure_kpa``  kPa         [50, 110]       optional: station pressure
============  ==============  ==============  =============================================

The ranges are those of the zone physics' weather check (:meth:`twin.physics.ZoneWeather.check`)
for the required columns; the optional ones are physical bounds (sky temperature: clear-sky
values reach about -40 °C, Berdahl & Martin 1984; outdoor CO2 below 250 ppm does not occur in
the modern record, NOAA Mauna Loa > 315 ppm since 1958; pressure: 50 kPa is about 5.5 km up).
"""

from __future__ import annotations

import csv
import difflib
import math
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from twin.errors import DomainError
from twin.weather.series import WeatherSeries

__all__ = ["CSV_COLUMNS", "WeatherColumn", "load_weather", "read_weather_csv", "weather_format"]


@dataclass(frozen=True)
class WeatherColumn:
    """A column of the Canopy weather CSV: name, unit, allowed range, whether required."""

    name: str
    unit: str
    lo: float
    hi: float
    required: bool
    meaning: str


#: The value columns of the Canopy weather CSV (the time column is ``time`` or ``time_s``).
CSV_COLUMNS: tuple[WeatherColumn, ...] = (
    WeatherColumn("t_air_c", "°C", -60.0, 60.0, True, "outdoor dry-bulb temperature"),
    WeatherColumn("rh_pct", "%", 0.0, 100.0, True, "outdoor relative humidity"),
    WeatherColumn("ghi_w_m2", "W/m²", 0.0, 1500.0, True, "global horizontal irradiance"),
    WeatherColumn("wind_m_s", "m/s", 0.0, 80.0, True, "wind speed"),
    WeatherColumn("t_sky_c", "°C", -100.0, 60.0, False, "effective sky temperature"),
    WeatherColumn("co2_ppm", "µmol/mol", 250.0, 2000.0, False, "outdoor CO2"),
    WeatherColumn("pressure_kpa", "kPa", 50.0, 110.0, False, "station pressure"),
)
_COL = {c.name: c for c in CSV_COLUMNS}
#: how the readers' source fields are called in the files (for error messages)
_FIELD = {
    "epw": {"t_air_c": "field 7 (dry bulb)", "rh_pct": "field 9 (relative humidity)",
            "ghi_w_m2": "field 14 (global horizontal radiation)", "wind_m_s": "field 22 (wind speed)"},
    "tmy3": {"t_air_c": "column 'Dry-bulb (C)'", "rh_pct": "column 'RHum (%)'",
             "ghi_w_m2": "column 'GHI (W/m^2)'", "wind_m_s": "column 'Wspd (m/s)'"},
}
_TIME = ("time", "time_s")


def _iso(t_s: float) -> str:
    return datetime.fromtimestamp(t_s, tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _std_pressure_kpa(elevation_m: float) -> float:
    """Standard-atmosphere pressure at an elevation (ASHRAE Fundamentals 2021 ch. 1 eq. 3) [kPa]."""
    return 101.325 * (1.0 - 2.25577e-5 * elevation_m) ** 5.2559


def read_weather_csv(path: str | Path, *, latitude_deg: float, longitude_deg: float,
                     elevation_m: float = 0.0) -> tuple[WeatherSeries, NDArray[np.int64]]:
    """Read a Canopy weather CSV (columns in the module docstring).

    The site is the facility's (the file has none): it places the sun for the irradiance
    interpolation. Returns the series (``irradiance_label="instant"``) and the line number in
    the file of each record. Values are not range-checked here (:func:`load_weather` checks
    the records a run uses).
    """
    path = Path(path)
    where = f"weather file {str(path)!r}"
    header: list[str] | None = None
    lines: list[list[str]] = []
    numbers: list[int] = []
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            for no, text in enumerate(fh, start=1):
                if not text.strip() or text.lstrip().startswith("#"):
                    continue
                row = next(csv.reader([text]))
                if all(not c.strip() for c in row):
                    continue
                if header is None:
                    header = [c.strip() for c in row]
                else:
                    lines.append(row)
                    numbers.append(no)
    except FileNotFoundError:
        raise DomainError(f"{where}: not found") from None
    except (csv.Error, UnicodeDecodeError) as exc:
        raise DomainError(f"{where}: not a readable CSV file ({exc})") from None
    if header is None:
        raise DomainError(f"{where}: expected a header line (time,t_air_c,rh_pct,ghi_w_m2,wind_m_s); "
                          f"found an empty file")
    allowed = set(_TIME) | set(_COL)
    for name in header:
        if name not in allowed:
            close = difflib.get_close_matches(name, sorted(allowed), n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise DomainError(f"{where}: unknown column {name!r}{hint} (expected time or time_s, "
                              f"{', '.join(c.name for c in CSV_COLUMNS)}; units in docs/weather.md)")
    dup = sorted({n for n in header if header.count(n) > 1})
    if dup:
        raise DomainError(f"{where}: column {dup[0]!r} appears twice in the header")
    tcol = [n for n in _TIME if n in header]
    missing = [c.name for c in CSV_COLUMNS if c.required and c.name not in header]
    if len(tcol) != 1 or missing:
        need = ([] if len(tcol) == 1 else ["time (ISO 8601) or time_s (exactly one)"]) + missing
        raise DomainError(f"{where}: expected columns {', '.join(need)}; found header {header}")
    if not lines:
        raise DomainError(f"{where}: expected data rows after the header; found none")
    idx = {n: header.index(n) for n in header}
    n = len(lines)
    times = np.empty(n)
    vals = {name: np.empty(n) for name in header if name in _COL}
    for k, row in enumerate(lines):
        line = numbers[k]
        if len(row) != len(header):
            raise DomainError(f"{where} row {line}: expected {len(header)} fields like the header, "
                              f"found {len(row)}")
        cell = row[idx[tcol[0]]].strip()
        if tcol[0] == "time":
            try:
                dt = datetime.fromisoformat(cell)
            except ValueError:
                raise DomainError(f"{where} row {line} column time: expected an ISO 8601 time "
                                  f"(e.g. 2025-07-01T13:00:00Z), found {cell!r}") from None
            if dt.tzinfo is None:
                dt = dt.replace(tzinfo=timezone.utc)
            times[k] = dt.timestamp()
        else:
            try:
                times[k] = float(cell)
            except ValueError:
                raise DomainError(f"{where} row {line} column time_s: expected seconds since "
                                  f"1970-01-01 UTC, found {cell!r}") from None
        for name, arr in vals.items():
            c = row[idx[name]].strip()
            try:
                arr[k] = float(c)
            except ValueError:
                col = _COL[name]
                raise DomainError(f"{where} row {line} column {name}: expected a number in "
                                  f"[{col.lo:g}, {col.hi:g}] {col.unit}, found {c!r}") from None
    d = np.diff(times)
    if np.any(d <= 0):
        k = int(np.argmax(d <= 0))
        raise DomainError(f"{where} row {numbers[k + 1]} column {tcol[0]}: expected times "
                          f"increasing, found {_iso(times[k + 1])} after {_iso(times[k])}")
    pressure = vals.get("pressure_kpa")
    if pressure is None:
        pressure = np.full(n, _std_pressure_kpa(elevation_m))
    series = WeatherSeries(
        time_s=times, t_air_c=vals["t_air_c"], rh_pct=vals["rh_pct"], ghi_w_m2=vals["ghi_w_m2"],
        wind_m_s=vals["wind_m_s"], pressure_kpa=pressure, t_sky_c=vals.get("t_sky_c"),
        co2_ppm=vals.get("co2_ppm"), latitude_deg=latitude_deg, longitude_deg=longitude_deg,
        elevation_m=elevation_m, irradiance_label="instant", name=path.stem, source=str(path),
    )
    return series, np.asarray(numbers, dtype=np.int64)


def weather_format(path: str | Path) -> str:
    """``"epw"``, ``"tmy3"`` or ``"csv"`` (the Canopy weather CSV) for a file, from its name and
    first lines; :class:`DomainError` for a missing file or an unknown format."""
    path = Path(path)
    where = f"weather file {str(path)!r}"
    if not path.is_file():
        raise DomainError(f"{where}: not found" if not path.exists() else f"{where}: not a file")
    suffix = path.suffix.lower()
    if suffix == ".epw":
        return "epw"
    if suffix != ".csv":
        raise DomainError(f"{where}: unknown format {path.suffix or '(no extension)'!r}; expected .epw "
                          f"(EnergyPlus) or .csv (TMY3, or the Canopy weather CSV of docs/weather.md)")
    with open(path, encoding="latin-1") as fh:
        head = [fh.readline() for _ in range(2)]
    if head[1].startswith("Date (MM/DD/YYYY)"):
        return "tmy3"
    return "csv"


def _epw_years(path: Path) -> set[int]:
    """Years of an EPW's records (field 1 of each data line)."""
    years: set[int] = set()
    with open(path, encoding="latin-1") as fh:
        lines = fh.read().splitlines()
    for ln in lines[8:]:
        if ln.strip():
            try:
                years.add(int(ln.split(",", 1)[0]))
            except ValueError:
                pass  # the reader names malformed rows
    return years


def _typical_years(read, years: range) -> tuple[WeatherSeries, NDArray[np.int64]]:
    """A typical-year file placed in each of ``years`` and joined (each record once, in order)."""
    parts = [read(y) for y in years]
    t = np.concatenate([p[0].time_s for p in parts])
    rows = np.concatenate([p[1] for p in parts])
    keep = np.ones(t.size, dtype=bool)
    last = -math.inf
    for i, v in enumerate(t):  # a year's Dec 31 24:00 record is the next year's first hour
        keep[i] = v > last
        last = max(last, v)
    base = parts[0][0]
    kw = {}
    for name in ("t_air_c", "rh_pct", "ghi_w_m2", "wind_m_s", "pressure_kpa", "dni_w_m2", "dhi_w_m2",
                 "dewpoint_c", "t_sky_c", "co2_ppm"):
        if getattr(base, name) is None:
            kw[name] = None
            continue
        kw[name] = np.concatenate([getattr(p[0], name) for p in parts])[keep]
    return replace(base, time_s=t[keep], **kw), rows[keep]


def load_weather(path: str | Path, *, start_s: float, end_s: float, latitude_deg: float,
                 longitude_deg: float, elevation_m: float = 0.0) -> WeatherSeries:
    """The weather of ``path`` for a run over ``[start_s, end_s]`` [s since epoch, UTC].

    Typical-year files (TMY3 always; an EPW whose records come from more than one year) are
    placed in the run's years, so a TMY file serves any start date; an EPW of one actual year
    keeps its year. The records bracketing the run are checked (finite, inside the ranges of
    :data:`CSV_COLUMNS` for t_air_c, rh_pct, ghi_w_m2, wind_m_s and the optional columns
    present) and must cover it. ``latitude_deg``/``longitude_deg``/``elevation_m`` (the
    facility's) are the site of a Canopy CSV.
    """
    from twin.weather.epw import read_epw
    from twin.weather.tmy3 import read_tmy3

    path = Path(path)
    where = f"weather file {str(path)!r}"
    fmt = weather_format(path)
    y0 = datetime.fromtimestamp(start_s, tz=timezone.utc).year
    y1 = datetime.fromtimestamp(end_s, tz=timezone.utc).year
    if fmt == "csv":
        w, rows = read_weather_csv(path, latitude_deg=latitude_deg, longitude_deg=longitude_deg,
                                   elevation_m=elevation_m)
    else:
        first = 9 if fmt == "epw" else 3  # line of the first record (8 / 2 header lines)

        def read(year: int | None) -> tuple[WeatherSeries, NDArray[np.int64]]:
            try:
                s = read_epw(path, coerce_year=year) if fmt == "epw" else read_tmy3(path, coerce_year=year)
            except DomainError as exc:  # the readers' messages start with the path
                raise DomainError(f"weather file {exc}" if str(exc).startswith(str(path))
                                  else f"{where}: {exc}") from None
            except (ValueError, IndexError) as exc:  # malformed rows the readers do not name
                raise DomainError(f"{where}: not a readable {fmt.upper()} file ({exc})") from None
            return s, first + np.arange(len(s), dtype=np.int64)

        typical = fmt == "tmy3" or len(_epw_years(path)) > 1
        if typical:
            w, rows = _typical_years(read, range(y0 - 1, y1 + 2))
        else:
            w, rows = read(None)
    t = w.time_s
    if t[0] > start_s or t[-1] < end_s:
        raise DomainError(
            f"{where} covers {_iso(t[0])} to {_iso(t[-1])}; the run needs {_iso(start_s)} to "
            f"{_iso(end_s)} (set --start and --days inside the file's period)")
    # the records a run interpolates between (the last at or before the start to the first at
    # or after the end), and one more each side for the irradiance of hour-ending records
    i0 = max(int(np.searchsorted(t, start_s, side="right")) - 2, 0)
    i1 = min(int(np.searchsorted(t, end_s, side="left")) + 1, t.size - 1)
    w = w.slice(t[i0], t[i1])
    rows = rows[i0:i1 + 1]
    for col in CSV_COLUMNS:
        v = getattr(w, col.name)
        if v is None or (col.name == "pressure_kpa" and fmt != "csv"):
            continue
        bad = ~np.isfinite(v) | (v < col.lo) | (v > col.hi)
        if bad.any():
            k = int(np.argmax(bad))
            found = "a missing value" if not np.isfinite(v[k]) else f"{v[k]:g}"
            field = _FIELD.get(fmt, {}).get(col.name)
            label = f"column {col.name}" if field is None else f"{field} -> {col.name}"
            raise DomainError(
                f"{where} row {int(rows[k])} ({_iso(w.time_s[k])}) {label}: "
                f"expected {col.meaning} in [{col.lo:g}, {col.hi:g}] {col.unit}, found {found}")
    return w
