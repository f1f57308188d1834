"""Read EnergyPlus Weather (EPW) files into a :class:`~twin.weather.series.WeatherSeries`.

Format: U.S. DOE, "Auxiliary Programs" (EnergyPlus documentation), ch. 2.9 "EnergyPlus Weather
File (EPW) Data Dictionary". Eight header lines (the first, ``LOCATION``, gives latitude,
longitude, time zone [h from UTC] and elevation [m]); then one comma-separated row per record
with year, month, day, hour 1-24 (the hour *ending* at that local standard time), minute, a
flags field, and the data fields. Fields used here (0-based column): 6 dry bulb [°C], 7 dew point
[°C], 8 relative humidity [%], 9 station pressure [Pa], 13 global horizontal, 14 direct normal,
15 diffuse horizontal irradiance [Wh/m² over the hour, i.e. mean W/m²], 21 wind speed [m/s].
Missing-value codes (99.9, 999, 999999, 9999) become NaN.

The file is parsed by :func:`pvlib.iotools.read_epw`; this module checks the header, turns
pvlib's errors into :class:`~twin.errors.DomainError` lines, applies the missing-value codes,
and stamps each record with the *end* of its hour (pvlib's index is the hour's start).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import pandas as pd

from twin.errors import DomainError
from twin.weather.series import WeatherSeries

#: our names -> pvlib's column names
_COLS = {"t_air_c": "temp_air", "dew_c": "temp_dew", "rh_pct": "relative_humidity",
         "pressure_pa": "atmospheric_pressure", "ghi_w_m2": "ghi", "dni_w_m2": "dni",
         "dhi_w_m2": "dhi", "wind_m_s": "wind_speed"}
#: the EPW field (1-based) of each of those columns, for messages
_FIELD_NO = {"t_air_c": 7, "dew_c": 8, "rh_pct": 9, "pressure_pa": 10, "ghi_w_m2": 14, "dni_w_m2": 15,
             "dhi_w_m2": 16, "wind_m_s": 22}
_MISSING = {"t_air_c": 99.9, "dew_c": 99.9, "rh_pct": 999.0, "pressure_pa": 999999.0,
            "ghi_w_m2": 9999.0, "dni_w_m2": 9999.0, "dhi_w_m2": 9999.0, "wind_m_s": 999.0}


def read_epw(path: str | Path, *, coerce_year: int | None = None) -> WeatherSeries:
    """Read an EPW file.

    Parameters
    ----------
    path : str or Path
        The ``.epw`` file.
    coerce_year : int, optional
        Put every record in this year (typical-year files mix years). When omitted and the
        file's own years do not give increasing times, the first record's year is used.

    Returns
    -------
    WeatherSeries
        Hourly series, ``irradiance_label="hour_ending"``, pressure in kPa.
    """
    path = Path(path)
    try:
        with open(path, encoding="latin-1") as fh:
            first = fh.readline().rstrip("\r\n")
    except FileNotFoundError as exc:
        raise DomainError(f"expected an EPW file at {str(path)!r}; found none") from exc
    if not first.startswith("LOCATION"):
        raise DomainError(
            f"{path}: expected the first line to start with 'LOCATION'; found {[first] if first else []!r}"
        )
    loc = first.split(",")
    try:
        lat, lon, tz, elev = (float(loc[6]), float(loc[7]), float(loc[8]), float(loc[9]))
    except (IndexError, ValueError) as exc:
        raise DomainError(f"{path}: expected numeric lat, lon, tz, elevation in LOCATION; found {loc}") from exc
    df = _parse(path, coerce_year)
    time_s = _utc_s(df.index) + 3600.0  # pvlib stamps the hour's start; EPW's label is its end
    if coerce_year is None and not np.all(np.diff(time_s) > 0):
        df = _parse(path, int(df["year"].iloc[0]))
        time_s = _utc_s(df.index) + 3600.0
    data = {}
    for k, col in _COLS.items():
        try:
            v = df[col].to_numpy(dtype=float)
        except ValueError as exc:  # a field pandas could not read as a number
            raise DomainError(f"{path}: expected at least 22 numeric fields per data row: {_first_line(exc)}") from exc
        if np.isnan(v).any():  # pandas fills short rows and empty fields with NaN
            line = 9 + int(np.argmax(np.isnan(v)))
            raise DomainError(f"{path}: expected at least 22 numeric fields per data row: line {line} has "
                              f"no value in field {_FIELD_NO[k]} ({col})")
        data[k] = np.where(v >= _MISSING[k], np.nan, v)
    return WeatherSeries(
        time_s=time_s, t_air_c=data["t_air_c"], rh_pct=data["rh_pct"], ghi_w_m2=data["ghi_w_m2"],
        dni_w_m2=data["dni_w_m2"], dhi_w_m2=data["dhi_w_m2"], wind_m_s=data["wind_m_s"],
        dewpoint_c=data["dew_c"], pressure_kpa=data["pressure_pa"] / 1000.0, latitude_deg=lat, longitude_deg=lon,
        elevation_m=elev, irradiance_label="hour_ending", name=loc[1], source=str(path),
        meta={"tz_h": tz},
    )


def _parse(path: Path, coerce_year: int | None) -> pd.DataFrame:
    """pvlib's parse of the file, its errors as one :class:`DomainError` line."""
    import pandas as pd  # pvlib and pandas load on first use: a run without weather files never pays for them
    import pvlib

    try:
        with open(path, encoding="latin-1") as fh:
            df, _ = pvlib.iotools.read_epw(fh, coerce_year=coerce_year)
    except pd.errors.EmptyDataError as exc:
        raise DomainError(f"{path}: expected data rows after the 8 header lines; found none") from exc
    except (ValueError, TypeError, KeyError, IndexError) as exc:  # e.g. a date field pandas cannot read
        raise DomainError(f"{path}: expected at least 22 numeric fields per data row, fields 1-4 the "
                          f"integer year, month, day and hour 1-24 ({type(exc).__name__}: {_first_line(exc)})") from exc
    if df.empty:
        raise DomainError(f"{path}: expected data rows after the 8 header lines; found none")
    return df


def _utc_s(index: pd.DatetimeIndex) -> np.ndarray:
    """Seconds since the epoch (UTC) of a time-zone-aware index."""
    return index.tz_convert("UTC").as_unit("ns").asi8 / 1e9


def _first_line(exc: BaseException) -> str:
    """The first line of an exception's message (pandas adds multi-line hints)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
