"""Read NREL TMY3 CSV files into a :class:`~twin.weather.series.WeatherSeries`.

Format: S. Wilcox and W. Marion, "Users Manual for TMY3 Data Sets", NREL/TP-581-43156, 2008,
section 2 and Table 1-2. Line 1: USAF id, station name, state, time zone [h from UTC], latitude
[°], longitude [°], elevation [m]. Line 2: column names. Then hourly rows, local standard time,
``Time (HH:MM)`` 01:00-24:00 marking the end of the hour the irradiance values average.
Columns used: GHI, DNI, DHI [W/m²], Dry-bulb [°C], RHum [%], Pressure [mbar], Wspd [m/s].
"""

from __future__ import annotations

import calendar
import csv
from pathlib import Path

import numpy as np

from twin.errors import DomainError
from twin.weather.series import WeatherSeries

_NAMES = {
    "ghi_w_m2": "GHI (W/m^2)", "dni_w_m2": "DNI (W/m^2)", "dhi_w_m2": "DHI (W/m^2)",
    "t_air_c": "Dry-bulb (C)", "dew_c": "Dew-point (C)", "rh_pct": "RHum (%)",
    "pressure_mbar": "Pressure (mbar)", "wind_m_s": "Wspd (m/s)",
}


def read_tmy3(path: str | Path, *, coerce_year: int | None = 1990) -> WeatherSeries:
    """Read a TMY3 CSV file.

    Parameters
    ----------
    path : str or Path
        The TMY3 ``.csv`` file.
    coerce_year : int or None
        Put every record in this year (TMY months come from different years); the last record
        (Dec 31 24:00) then falls on Jan 1 of the next year. ``None`` keeps the file's years,
        which must then give increasing times.

    Returns
    -------
    WeatherSeries
        Hourly series, ``irradiance_label="hour_ending"``.
    """
    path = Path(path)
    try:
        with open(path, newline="", encoding="latin-1") as fh:
            reader = csv.reader(fh)
            meta = next(reader)
            header = next(reader)
            rows = list(reader)
    except FileNotFoundError as exc:
        raise DomainError(f"expected a TMY3 file at {str(path)!r}; found none") from exc
    except StopIteration as exc:
        raise DomainError(f"{path}: expected two header lines; found fewer") from exc
    try:
        tz, lat, lon, elev = float(meta[3]), float(meta[4]), float(meta[5]), float(meta[6])
    except (IndexError, ValueError) as exc:
        raise DomainError(f"{path}: expected 'USAF,name,state,tz,lat,lon,elev' on line 1; found {meta}") from exc
    idx = {}
    for key, col in _NAMES.items():
        if col not in header:
            raise DomainError(f"{path}: expected a column {col!r}; found columns {header[:8]}...")
        idx[key] = header.index(col)
    data = {k: np.array([float(r[i]) for r in rows]) for k, i in idx.items()}
    stamps = []
    for r in rows:
        mm, dd, yyyy = (int(x) for x in r[0].split("/"))
        hh, mi = (int(x) for x in r[1].split(":"))
        year = coerce_year if coerce_year is not None else yyyy
        stamps.append(calendar.timegm((year, mm, dd, 0, 0, 0)) + hh * 3600 + mi * 60)
    time_s = np.array(stamps, dtype=float) - tz * 3600.0
    return WeatherSeries(
        time_s=time_s, t_air_c=data["t_air_c"], rh_pct=data["rh_pct"], ghi_w_m2=data["ghi_w_m2"],
        dni_w_m2=data["dni_w_m2"], dhi_w_m2=data["dhi_w_m2"], wind_m_s=data["wind_m_s"],
        dewpoint_c=data["dew_c"], pressure_kpa=data["pressure_mbar"] / 10.0, latitude_deg=lat, longitude_deg=lon,
        elevation_m=elev, irradiance_label="hour_ending", name=meta[1], source=str(path),
        meta={"tz_h": tz, "usaf": meta[0], "state": meta[2]},
    )
