"""Read EnergyPlus Weather (EPW) files into a :class:`~twin.weather.series.WeatherSeries`.

Format: U.S. DOE, "Auxiliary Programs" (EnergyPlus documentation), ch. 2.9 "EnergyPlus Weather
File (EPW) Data Dictionary". Eight header lines (the first, ``LOCATION``, gives latitude,
longitude, time zone [h from UTC] and elevation [m]); then one comma-separated row per record
with year, month, day, hour 1-24 (the hour *ending* at that local standard time), minute, a
flags field, and the data fields. Fields used here (0-based column): 6 dry bulb [°C], 7 dew point
[°C], 8 relative humidity [%], 9 station pressure [Pa], 13 global horizontal, 14 direct normal,
15 diffuse horizontal irradiance [Wh/m² over the hour, i.e. mean W/m²], 21 wind speed [m/s].
Missing-value codes (99.9, 999, 999999, 9999) become NaN.
"""

from __future__ import annotations

import calendar
from pathlib import Path

import numpy as np

from twin.errors import DomainError
from twin.weather.series import WeatherSeries

_COLS = {"t_air_c": 6, "dew_c": 7, "rh_pct": 8, "pressure_pa": 9, "ghi_w_m2": 13,
         "dni_w_m2": 14, "dhi_w_m2": 15, "wind_m_s": 21}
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
        lines = path.read_text(encoding="latin-1").splitlines()
    except FileNotFoundError as exc:
        raise DomainError(f"expected an EPW file at {str(path)!r}; found none") from exc
    if not lines or not lines[0].startswith("LOCATION"):
        raise DomainError(
            f"{path}: expected the first line to start with 'LOCATION'; found {lines[:1]!r}"
        )
    loc = lines[0].split(",")
    try:
        lat, lon, tz, elev = (float(loc[6]), float(loc[7]), float(loc[8]), float(loc[9]))
    except (IndexError, ValueError) as exc:
        raise DomainError(f"{path}: expected numeric lat, lon, tz, elevation in LOCATION; found {loc}") from exc
    rows = [ln.split(",") for ln in lines[8:] if ln.strip()]
    if not rows:
        raise DomainError(f"{path}: expected data rows after the 8 header lines; found none")
    try:
        ymdh = np.array([[int(r[0]), int(r[1]), int(r[2]), int(r[3])] for r in rows])
        data = {k: np.array([float(r[c]) for r in rows]) for k, c in _COLS.items()}
    except (IndexError, ValueError) as exc:
        raise DomainError(f"{path}: expected at least 22 numeric fields per data row: {exc}") from exc
    for k, code in _MISSING.items():
        data[k] = np.where(data[k] >= code, np.nan, data[k])
    time_s = _times(ymdh, tz_h=tz, coerce_year=coerce_year)
    return WeatherSeries(
        time_s=time_s, t_air_c=data["t_air_c"], rh_pct=data["rh_pct"], ghi_w_m2=data["ghi_w_m2"],
        dni_w_m2=data["dni_w_m2"], dhi_w_m2=data["dhi_w_m2"], wind_m_s=data["wind_m_s"],
        dewpoint_c=data["dew_c"], pressure_kpa=data["pressure_pa"] / 1000.0, latitude_deg=lat, longitude_deg=lon,
        elevation_m=elev, irradiance_label="hour_ending", name=loc[1], source=str(path),
        meta={"tz_h": tz},
    )


def _times(ymdh: np.ndarray, *, tz_h: float, coerce_year: int | None) -> np.ndarray:
    def build(years: np.ndarray) -> np.ndarray:
        days = np.array([calendar.timegm((int(y), int(m), int(d), 0, 0, 0)) for y, (m, d) in
                         zip(years, ymdh[:, 1:3])], dtype=float)
        return days + ymdh[:, 3] * 3600.0 - tz_h * 3600.0

    if coerce_year is None:
        t = build(ymdh[:, 0])
        if np.all(np.diff(t) > 0):
            return t
        coerce_year = int(ymdh[0, 0])
    return build(np.full(len(ymdh), coerce_year))
