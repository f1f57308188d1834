"""Read NREL TMY3 CSV files into a :class:`~twin.weather.series.WeatherSeries`.

Format: S. Wilcox and W. Marion, "Users Manual for TMY3 Data Sets", NREL/TP-581-43156, 2008,
section 2 and Table 1-2. Line 1: USAF id, station name, state, time zone [h from UTC], latitude
[°], longitude [°], elevation [m]. Line 2: column names. Then hourly rows, local standard time,
``Time (HH:MM)`` 01:00-24:00 marking the end of the hour the irradiance values average.
Columns used: GHI, DNI, DHI [W/m²], Dry-bulb [°C], RHum [%], Pressure [mbar], Wspd [m/s].

The file is parsed by :func:`pvlib.iotools.read_tmy3` (``map_variables=True``); this module
checks the two header lines, turns pvlib's errors into :class:`~twin.errors.DomainError` lines
and stamps the records itself from the file's date and time columns: pvlib's ``coerce_year``
moves the *last* record into the next year whatever its date (right only for a file ending
Dec 31 24:00, wrong for a file of a few days) and moves Feb 29 onto Mar 1.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import pandas as pd

from twin.errors import DomainError
from twin.weather.epw import _first_line
from twin.weather.series import WeatherSeries

#: our names -> the file's column names (for the header check and messages)
_NAMES = {
    "ghi_w_m2": "GHI (W/m^2)", "dni_w_m2": "DNI (W/m^2)", "dhi_w_m2": "DHI (W/m^2)",
    "t_air_c": "Dry-bulb (C)", "dew_c": "Dew-point (C)", "rh_pct": "RHum (%)",
    "pressure_mbar": "Pressure (mbar)", "wind_m_s": "Wspd (m/s)",
}
_DATE, _TIME = "Date (MM/DD/YYYY)", "Time (HH:MM)"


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
    except FileNotFoundError as exc:
        raise DomainError(f"expected a TMY3 file at {str(path)!r}; found none") from exc
    except StopIteration as exc:
        raise DomainError(f"{path}: expected two header lines; found fewer") from exc
    try:
        tz, lat, lon, elev = float(meta[3]), float(meta[4]), float(meta[5]), float(meta[6])
        int(meta[0])  # pvlib reads the USAF id as an integer
    except (IndexError, ValueError) as exc:
        raise DomainError(f"{path}: expected 'USAF,name,state,tz,lat,lon,elev' on line 1; found {meta}") from exc
    for col in (_DATE, _TIME, *_NAMES.values()):
        if col not in header:
            raise DomainError(f"{path}: expected a column {col!r}; found columns {header[:8]}...")
    import pandas as pd  # pvlib and pandas load on first use: a run without weather files never pays for them
    import pvlib

    try:
        df, _ = pvlib.iotools.read_tmy3(path, coerce_year=None, map_variables=True, encoding="latin-1")
    except pd.errors.EmptyDataError as exc:
        raise DomainError(f"{path}: expected data rows after the two header lines; found none") from exc
    except (ValueError, TypeError, KeyError, IndexError, AttributeError) as exc:
        raise DomainError(f"{path}: expected {_DATE!r} as MM/DD/YYYY and {_TIME!r} as HH:MM on every row "
                          f"({type(exc).__name__}: {_first_line(exc)})") from exc
    if df.empty:
        raise DomainError(f"{path}: expected data rows after the two header lines; found none")
    data = {}
    for key, col in _NAMES.items():
        mapped = pvlib.iotools.tmy.VARIABLE_MAP.get(col, col)
        try:
            v = df[mapped].to_numpy(dtype=float)
        except ValueError as exc:
            raise DomainError(f"{path}: expected numbers in column {col!r}: {_first_line(exc)}") from exc
        if np.isnan(v).any():  # pandas reads an empty field as NaN
            raise DomainError(f"{path}: expected numbers in column {col!r}; line {3 + int(np.argmax(np.isnan(v)))} "
                              f"has none")
        data[key] = v
    time_s = _stamps(df[_DATE], df[_TIME], coerce_year) - tz * 3600.0
    return WeatherSeries(
        time_s=time_s, t_air_c=data["t_air_c"], rh_pct=data["rh_pct"], ghi_w_m2=data["ghi_w_m2"],
        dni_w_m2=data["dni_w_m2"], dhi_w_m2=data["dhi_w_m2"], wind_m_s=data["wind_m_s"],
        dewpoint_c=data["dew_c"], pressure_kpa=data["pressure_mbar"] / 10.0, latitude_deg=lat, longitude_deg=lon,
        elevation_m=elev, irradiance_label="hour_ending", name=meta[1], source=str(path),
        meta={"tz_h": tz, "usaf": meta[0], "state": meta[2]},
    )


def _stamps(dates: pd.Series, times: pd.Series, coerce_year: int | None) -> np.ndarray:
    """Local standard time [s since the epoch, as if UTC] of ``MM/DD/YYYY`` + ``HH:MM`` records.

    ``coerce_year`` replaces every record's year; a day or hour past the end of its month or
    day (24:00, Feb 29 in a common year) runs on into the next, as :func:`calendar.timegm` does.
    """
    mdy = dates.str.split("/", expand=True).astype(np.int64).to_numpy()
    hm = times.str.split(":", expand=True).astype(np.int64).to_numpy()
    year = np.full(len(mdy), coerce_year) if coerce_year is not None else mdy[:, 2]
    first = ((year - 1970) * 12 + (mdy[:, 0] - 1)).astype("datetime64[M]").astype("datetime64[D]").astype(np.int64)
    return (first + mdy[:, 1] - 1) * 86400.0 + hm[:, 0] * 3600.0 + hm[:, 1] * 60.0
