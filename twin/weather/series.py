"""The common weather time series every reader and generator returns.

Times are seconds since the epoch (UTC). Air temperature, humidity, wind and pressure are
interpolated linearly by :meth:`WeatherSeries.at`. Irradiance is interpolated through the
clear-sky index: ``k = GHI / GHI_cs`` (Haurwitz, :func:`twin.weather.solar.clear_sky_ghi`) is
interpolated linearly and multiplied by the clear-sky irradiance at the target times, so the
result is zero at night and follows the sun's course inside an hour. Hourly files (EPW, TMY3)
label each irradiance value with the end of the hour it averages; those values are attributed
to the middle of their hour first (``irradiance_label="hour_ending"``).
"""

from __future__ import annotations

import calendar
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.errors import DomainError
from twin.weather.solar import clear_sky_ghi, sun_position

_ARRAYS = ("t_air_c", "rh_pct", "ghi_w_m2", "wind_m_s", "pressure_kpa")
_OPTIONAL = ("dni_w_m2", "dhi_w_m2", "dewpoint_c", "t_sky_c", "co2_ppm")
#: clear-sky GHI [W/m²] below which the clear-sky index is not used (twilight)
_K_MIN_CS = 20.0
#: largest clear-sky index kept (cloud enhancement can exceed 1 briefly; Haurwitz is low at high
#: elevations, so allow up to 1.3)
_K_MAX = 1.3


@dataclass(frozen=True)
class WeatherSeries:
    """Weather at a site, as numpy arrays on one time grid.

    Attributes
    ----------
    time_s : ndarray
        Sample times [s since 1970-01-01 UTC], strictly increasing.
    t_air_c : ndarray
        Dry-bulb air temperature [°C].
    rh_pct : ndarray
        Relative humidity [%].
    ghi_w_m2 : ndarray
        Global horizontal irradiance [W/m²].
    wind_m_s : ndarray
        Wind speed [m/s].
    pressure_kpa : ndarray
        Station pressure [kPa].
    dni_w_m2, dhi_w_m2 : ndarray or None
        Direct normal and diffuse horizontal irradiance [W/m²] where the source has them.
    dewpoint_c : ndarray or None
        Dew-point temperature [°C] where the source has it.
    t_sky_c : ndarray or None
        Effective sky temperature [°C] where the source has it (Canopy weather CSV).
    co2_ppm : ndarray or None
        Outdoor CO2 mole fraction [µmol/mol] where the source has it (Canopy weather CSV).
    latitude_deg, longitude_deg, elevation_m : float
        Site [°, °, m].
    irradiance_label : {"instant", "hour_ending"}
        What the irradiance time stamps mean.
    """

    time_s: NDArray[np.float64]
    t_air_c: NDArray[np.float64]
    rh_pct: NDArray[np.float64]
    ghi_w_m2: NDArray[np.float64]
    wind_m_s: NDArray[np.float64]
    pressure_kpa: NDArray[np.float64]
    latitude_deg: float
    longitude_deg: float
    elevation_m: float = 0.0
    dni_w_m2: NDArray[np.float64] | None = None
    dhi_w_m2: NDArray[np.float64] | None = None
    dewpoint_c: NDArray[np.float64] | None = None
    t_sky_c: NDArray[np.float64] | None = None
    co2_ppm: NDArray[np.float64] | None = None
    irradiance_label: Literal["instant", "hour_ending"] = "instant"
    name: str = ""
    source: str = ""
    meta: dict = field(default_factory=dict, compare=False)  #: scalar metadata only

    def __post_init__(self) -> None:
        t = np.asarray(self.time_s, dtype=float)
        object.__setattr__(self, "time_s", t)
        if t.ndim != 1 or t.size < 1:
            raise DomainError(f"expected a 1-D time_s with >= 1 sample; found shape {t.shape}")
        if not np.all(np.diff(t) > 0):
            bad = int(np.argmin(np.diff(t) > 0))
            raise DomainError(
                f"expected strictly increasing time_s; found {t[bad]} followed by {t[bad + 1]} "
                f"at index {bad}"
            )
        for name in _ARRAYS + _OPTIONAL:
            v = getattr(self, name)
            if v is None:
                continue
            a = np.asarray(v, dtype=float)
            if a.shape != t.shape:
                raise DomainError(f"expected {name} of shape {t.shape}; found {a.shape}")
            object.__setattr__(self, name, a)

    def __len__(self) -> int:
        return int(self.time_s.size)

    @property
    def step_s(self) -> float:
        """Median sample spacing [s] (0 for a single sample)."""
        return float(np.median(np.diff(self.time_s))) if len(self) > 1 else 0.0

    def _irradiance_times(self) -> NDArray[np.float64]:
        if self.irradiance_label == "hour_ending":
            return self.time_s - 0.5 * np.diff(self.time_s, prepend=self.time_s[0] - 3600.0)
        return self.time_s

    def clear_sky_ghi(self, times_s: ArrayLike | None = None) -> NDArray[np.float64]:
        """Haurwitz clear-sky GHI [W/m²] at ``times_s`` (default: the series' times)."""
        ts = self.time_s if times_s is None else np.asarray(times_s, dtype=float)
        sp = sun_position(ts, latitude_deg=self.latitude_deg, longitude_deg=self.longitude_deg)
        return clear_sky_ghi(sp.zenith_deg)

    def _interp_irr(self, values: NDArray, target: NDArray) -> NDArray:
        src_t = self._irradiance_times()
        cs_src = self.clear_sky_ghi(src_t)
        ok = cs_src > _K_MIN_CS
        if not ok.any():
            return np.zeros_like(target)
        k = np.clip(values[ok] / cs_src[ok], 0.0, _K_MAX)
        k_t = np.interp(target, src_t[ok], k)
        return k_t * self.clear_sky_ghi(target)

    def at(self, times_s: ArrayLike, *, extrapolate: bool = False) -> "WeatherSeries":
        """The series on another time grid ``times_s`` [s since epoch, UTC].

        Linear interpolation for temperature, humidity, wind, pressure, sky temperature and
        CO2; clear-sky-index
        interpolation for irradiance (see the module docstring). Times outside the series raise
        :class:`~twin.errors.DomainError` unless ``extrapolate`` (then end values are held).
        """
        tt = np.atleast_1d(np.asarray(times_s, dtype=float))
        if not extrapolate and (tt.min() < self.time_s[0] or tt.max() > self.time_s[-1]):
            raise DomainError(
                f"expected times within [{self.time_s[0]}, {self.time_s[-1]}] s; found "
                f"[{tt.min()}, {tt.max()}] (pass extrapolate=True to hold end values)"
            )
        kw: dict = {}
        for name in ("t_air_c", "rh_pct", "wind_m_s", "pressure_kpa"):
            kw[name] = np.interp(tt, self.time_s, getattr(self, name))
        for name in ("dewpoint_c", "t_sky_c", "co2_ppm"):
            v = getattr(self, name)
            kw[name] = None if v is None else np.interp(tt, self.time_s, v)
        kw["ghi_w_m2"] = self._interp_irr(self.ghi_w_m2, tt)
        kw["dhi_w_m2"] = None if self.dhi_w_m2 is None else self._interp_irr(self.dhi_w_m2, tt)
        kw["dni_w_m2"] = None
        if self.dni_w_m2 is not None:
            dni = np.interp(tt, self._irradiance_times(), self.dni_w_m2)
            kw["dni_w_m2"] = np.where(kw["ghi_w_m2"] > 0, dni, 0.0)
        return replace(self, time_s=tt, irradiance_label="instant", **kw)

    def slice(self, start_s: float, end_s: float) -> "WeatherSeries":
        """Samples with ``start_s <= time_s <= end_s``."""
        m = (self.time_s >= start_s) & (self.time_s <= end_s)
        kw = {n: getattr(self, n)[m] for n in _ARRAYS}
        for n in _OPTIONAL:
            v = getattr(self, n)
            kw[n] = None if v is None else v[m]
        return replace(self, time_s=self.time_s[m], **kw)

    def months(self) -> NDArray[np.int64]:
        """Calendar month (1-12, UTC) of each sample."""
        return (self.time_s.astype("datetime64[s]").astype("datetime64[M]").astype(int) % 12) + 1

    def to_columns(self) -> dict[str, NDArray[np.float64]]:
        """Columns with units in the names (for Parquet/Arrow)."""
        out = {"time_s": self.time_s}
        for n in _ARRAYS + _OPTIONAL:
            v = getattr(self, n)
            if v is not None:
                out[n] = v
        return out


def to_epoch_s(when: datetime | float | int | str) -> float:
    """Seconds since epoch (UTC) from a datetime (naive = UTC), ISO string or number."""
    if isinstance(when, (int, float)):
        return float(when)
    if isinstance(when, str):
        when = datetime.fromisoformat(when)
    if when.tzinfo is None:
        return float(calendar.timegm(when.timetuple())) + when.microsecond * 1e-6
    return when.astimezone(timezone.utc).timestamp()
