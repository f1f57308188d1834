"""Sun position, clear-sky irradiance and the split of GHI into direct and diffuse.

Sun position follows the NOAA Solar Calculator equations, which implement the low-precision
algorithms of Meeus [1]_ (accuracy about 0.01° for 1800-2100; refraction not applied, so the
zenith is the geometric one). It is kept here rather than taken from
:func:`pvlib.solarposition.get_solarposition` because pvlib is measurably slower on the paths
that call it (docs/weather.md, "Sun position", has the figures): the environment asks for one
time per light period, where pvlib's pandas round trip costs 3.2 ms a call (``nrel_numpy``;
1.1 ms ``ephemeris``) against 0.09 ms here, and ``nrel_numba`` compiles for about 4 s in every
process; pvlib also gives no declination, which the weather generator needs. The tests check
these values against pvlib's NREL SPA.

Clear-sky global horizontal irradiance is the Haurwitz model [2]_
(:func:`pvlib.clearsky.haurwitz`); the split of GHI into DNI and DHI is the Erbs et al.
correlation [3]_ (:func:`pvlib.irradiance.erbs`).

References
----------
.. [1] J. Meeus, "Astronomical Algorithms", 2nd ed., Willmann-Bell, 1998, ch. 25 and 28;
   NOAA Global Monitoring Laboratory, "Solar Calculation Details" (NOAA_Solar_Calculations).
.. [2] B. Haurwitz, "Insolation in relation to cloudiness and cloud density", J. Meteorology 2
   (1945) 154-166; GHI_cs = 1098 cos(z) exp(-0.059 / cos(z)) [W/m²], in the form given by
   M. Reno, C. Hansen, J. Stein, "Global Horizontal Irradiance Clear Sky Models: Implementation
   and Analysis", Sandia report SAND2012-2389, 2012.
.. [3] D. G. Erbs, S. A. Klein, J. A. Duffie, "Estimation of the diffuse radiation fraction for
   hourly, daily and monthly-average global radiation", Solar Energy 28(4) (1982) 293-302.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timezone

import numpy as np
from numpy.typing import ArrayLike, NDArray

_DEG = np.pi / 180.0


@dataclass(frozen=True)
class SunPosition:
    """Sun position arrays [°]: zenith from vertical, azimuth clockwise from north."""

    zenith_deg: NDArray[np.float64]
    azimuth_deg: NDArray[np.float64]
    declination_deg: NDArray[np.float64]
    equation_of_time_min: NDArray[np.float64]

    @property
    def elevation_deg(self) -> NDArray[np.float64]:
        """Solar elevation above the horizon [°]."""
        return 90.0 - self.zenith_deg

    def direction(self) -> NDArray[np.float64]:
        """Unit vectors (east, north, up) pointing from the ground to the sun, shape (n, 3)."""
        z = self.zenith_deg * _DEG
        a = self.azimuth_deg * _DEG
        return np.stack([np.sin(z) * np.sin(a), np.sin(z) * np.cos(a), np.cos(z)], axis=-1)


def _julian_century(time_s: NDArray[np.float64]) -> NDArray[np.float64]:
    jd = time_s / 86400.0 + 2440587.5
    return (jd - 2451545.0) / 36525.0


def declination_eot(time_s: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Solar declination [°] and equation of time [min] at ``time_s`` [s since epoch, UTC] [1]."""
    t = _julian_century(np.asarray(time_s, dtype=float))
    l0 = np.mod(280.46646 + t * (36000.76983 + t * 0.0003032), 360.0)
    m = 357.52911 + t * (35999.05029 - 0.0001537 * t)
    ecc = 0.016708634 - t * (0.000042037 + 0.0000001267 * t)
    mr = m * _DEG
    c = (
        np.sin(mr) * (1.914602 - t * (0.004817 + 0.000014 * t))
        + np.sin(2 * mr) * (0.019993 - 0.000101 * t)
        + np.sin(3 * mr) * 0.000289
    )
    omega = (125.04 - 1934.136 * t) * _DEG
    app_long = (l0 + c - 0.00569 - 0.00478 * np.sin(omega)) * _DEG
    eps0 = 23.0 + (26.0 + (21.448 - t * (46.815 + t * (0.00059 - t * 0.001813))) / 60.0) / 60.0
    eps = (eps0 + 0.00256 * np.cos(omega)) * _DEG
    decl = np.arcsin(np.sin(eps) * np.sin(app_long))
    y = np.tan(eps / 2.0) ** 2
    l0r = l0 * _DEG
    eot = 4.0 / _DEG * (
        y * np.sin(2 * l0r)
        - 2 * ecc * np.sin(mr)
        + 4 * ecc * y * np.sin(mr) * np.cos(2 * l0r)
        - 0.5 * y * y * np.sin(4 * l0r)
        - 1.25 * ecc * ecc * np.sin(2 * mr)
    )
    return decl / _DEG, eot


def sun_position(
    time_s: ArrayLike, *, latitude_deg: float, longitude_deg: float
) -> SunPosition:
    """Sun zenith and azimuth at times ``time_s`` [s since epoch, UTC] [1].

    Parameters
    ----------
    time_s : array_like
        Times [s since 1970-01-01 UTC].
    latitude_deg : float
        Latitude, north positive [°].
    longitude_deg : float
        Longitude, east positive [°].
    """
    ts = np.atleast_1d(np.asarray(time_s, dtype=float))
    decl, eot = declination_eot(ts)
    minutes_utc = np.mod(ts, 86400.0) / 60.0
    true_solar_min = np.mod(minutes_utc + eot + 4.0 * longitude_deg, 1440.0)
    ha = (true_solar_min / 4.0 - 180.0) * _DEG
    lat = latitude_deg * _DEG
    dr = decl * _DEG
    cosz = np.clip(np.sin(lat) * np.sin(dr) + np.cos(lat) * np.cos(dr) * np.cos(ha), -1.0, 1.0)
    zen = np.arccos(cosz)
    az = np.arctan2(np.sin(ha), np.cos(ha) * np.sin(lat) - np.tan(dr) * np.cos(lat)) / _DEG + 180.0
    return SunPosition(zen / _DEG, np.mod(az, 360.0), decl, eot)


def solar_time_h(time_s: ArrayLike, *, longitude_deg: float) -> NDArray[np.float64]:
    """Apparent (true) solar time [h since the epoch's first solar midnight at this longitude]."""
    ts = np.asarray(time_s, dtype=float)
    _, eot = declination_eot(ts)
    return ts / 3600.0 + longitude_deg / 15.0 + eot / 60.0


def sunrise_solar_h(*, latitude_deg: float, declination_deg: ArrayLike) -> NDArray[np.float64]:
    """Sunrise in true solar time [h] from the sunset hour angle, cos ω_s = -tan φ tan δ.

    Duffie & Beckman, "Solar Engineering of Thermal Processes", 4th ed., eq. (1.6.10).
    Polar day gives 0 h, polar night 12 h.
    """
    x = -np.tan(latitude_deg * _DEG) * np.tan(np.asarray(declination_deg, dtype=float) * _DEG)
    ws = np.arccos(np.clip(x, -1.0, 1.0)) / _DEG
    return 12.0 - ws / 15.0


def clear_sky_ghi(zenith_deg: ArrayLike) -> NDArray[np.float64]:
    """Haurwitz clear-sky global horizontal irradiance [W/m²] [2] (:func:`pvlib.clearsky.haurwitz`,
    here of the geometric zenith); 0 with the sun down."""
    z = np.asarray(zenith_deg, dtype=float)
    import pandas as pd  # pvlib and pandas load on first use: a run without weather files never pays for them
    import pvlib

    ghi = pvlib.clearsky.haurwitz(pd.Series(z.ravel()))["ghi"].to_numpy()
    return ghi.reshape(z.shape)


def diffuse_split(ghi_w_m2: float, zenith_deg: float, t_s: float) -> tuple[float, float]:
    """Split GHI into DNI and DHI [W/m²] with the Erbs et al. correlation [3]
    (:func:`pvlib.irradiance.erbs`, its defaults: cos z floored at 0.065, all diffuse beyond
    87° zenith, Spencer's extraterrestrial irradiance on the UTC day of year of ``t_s``).

    Clearness index ``kt = GHI / (I0 cos z)``; diffuse fraction ``1 - 0.09 kt`` for kt <= 0.22,
    ``0.9511 - 0.1604 kt + 4.388 kt² - 16.638 kt³ + 12.336 kt⁴`` for kt <= 0.80, else 0.165.
    Returns ``(dni, dhi)``; GHI = DHI + DNI cos z.
    """
    doy = datetime.fromtimestamp(t_s, tz=timezone.utc).timetuple().tm_yday
    import pvlib

    out = pvlib.irradiance.erbs(float(ghi_w_m2), float(zenith_deg), doy)
    return float(out["dni"]), float(out["dhi"])
