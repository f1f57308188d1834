"""Monthly climate normals and a seeded hourly weather generator built on them.

``datasets/climate/normals.csv`` holds, for one representative station in each of the paper's
8 states (two for Florida), monthly mean daily maximum and minimum temperature, mean dew point,
mean daily global horizontal irradiation and mean wind speed (sources in
``datasets/climate/README.md``).

The generator (:func:`generate_weather`) is a simple stochastic model in the tradition of
Richardson-type weather generators [1]_:

* daily normals are interpolated from mid-month values with a mean-preserving correction, so the
  monthly mean of the interpolated daily values equals the normal;
* day-to-day anomalies are AR(1): :math:`a_d = \\phi a_{d-1} + \\sigma\\sqrt{1-\\phi^2}\\,\\epsilon_d`
  (lag-one autocorrelation of daily temperature anomalies ~0.6-0.8 and standard deviation
  2-4 °C at U.S. stations [1]_, [2]_);
* hourly temperature passes through the daily minimum at sunrise and the maximum at 15:00 true
  solar time, joined by half-cosines (the shape of the ASHRAE design-day profile, ASHRAE
  Handbook - Fundamentals 2021 ch. 14, Table 6: minimum near sunrise, maximum 14-16 h);
* dew point follows its own daily normal plus an anomaly partly correlated with temperature and
  a small diurnal term; RH = 100 e_s(T_d)/e_s(T) (Alduchov & Eskridge Magnus form), with the dew
  point clipped to the air temperature;
* GHI = Haurwitz clear-sky GHI × a daily clearness factor drawn from a Beta distribution whose
  mean is the month's ratio of normal to clear-sky irradiation (so GHI is 0 at night, never above
  clear sky, and its monthly mean matches the normal); day-to-day persistence through a Gaussian
  copula AR(1);
* wind: Weibull (shape 2, the Rayleigh case typical of inland U.S. sites [3]_) daily means with
  AR(1) persistence via a Gaussian copula, times a diurnal factor peaking mid-afternoon;
* pressure from elevation with the standard atmosphere (ASHRAE Fundamentals ch. 1, eq. 3).

Known limits: clouds do not feed back on the temperature range; no precipitation; no
intra-day cloud variability; irradiance split (DNI/DHI) is not generated.

References
----------
.. [1] C. W. Richardson, "Stochastic simulation of daily precipitation, temperature, and solar
   radiation", Water Resources Research 17 (1981) 182-190.
.. [2] D. S. Wilks and R. L. Wilby, "The weather generation game: a review of stochastic weather
   models", Progress in Physical Geography 23 (1999) 329-357.
.. [3] C. G. Justus, W. R. Hargraves, A. Mikhail, D. Graber, "Methods for estimating wind speed
   frequency distributions", J. Appl. Meteor. 17 (1978) 350-353.
"""

from __future__ import annotations

import csv
import difflib
import math
from dataclasses import dataclass
from datetime import datetime
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy import special, stats

from twin.errors import DomainError
from twin.psychro import saturation_vapour_pressure_kpa
from twin.weather.series import WeatherSeries, to_epoch_s
from twin.weather.solar import clear_sky_ghi, declination_eot, sun_position, sunrise_solar_h

NORMALS_CSV = Path(__file__).resolve().parents[2] / "datasets" / "climate" / "normals.csv"
_MID_MONTH_DOY = np.array([15.5, 45.0, 74.5, 105.0, 135.5, 166.0, 196.5, 227.5, 258.0, 288.5,
                           319.0, 349.5])
_MONTH_START = np.cumsum([0, 31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30])


@dataclass(frozen=True)
class Normals:
    """Monthly normals of one station; arrays have 12 entries, January first."""

    station: str
    state: str
    city: str
    latitude_deg: float
    longitude_deg: float
    elevation_m: float
    time_zone: str
    t_max_c: NDArray[np.float64]
    t_min_c: NDArray[np.float64]
    dewpoint_c: NDArray[np.float64]
    ghi_kwh_m2_day: NDArray[np.float64]
    wind_m_s: NDArray[np.float64]


@dataclass(frozen=True)
class GeneratorParams:
    """Parameters of the weather generator (sources in the module docstring)."""

    t_anomaly_sd_c: float = 2.5          #: SD of daily temperature anomaly [°C] [1], [2]
    t_anomaly_phi: float = 0.7           #: lag-1 autocorrelation of daily anomaly [-] [2]
    range_anomaly_sd_c: float = 1.0      #: SD of the daily temperature-range anomaly [°C]
    t_max_solar_h: float = 15.0          #: time of daily maximum, true solar time [h]
    dew_from_t: float = 0.5              #: regression of dew-point on temperature anomaly [-]
    dew_anomaly_sd_c: float = 1.5        #: SD of the independent dew-point anomaly [°C]
    dew_anomaly_phi: float = 0.6         #: its lag-1 autocorrelation [-]
    dew_diurnal_amp_c: float = 0.5       #: dew-point diurnal half-amplitude, max at noon [°C]
    clearness_concentration: float = 6.0  #: Beta α+β of the daily clearness factor [-]
    clearness_phi: float = 0.4           #: lag-1 autocorrelation of clearness (copula) [-]
    wind_weibull_k: float = 2.0          #: Weibull shape of daily wind [-] [3]
    wind_phi: float = 0.5                #: lag-1 autocorrelation of daily wind (copula) [-]
    wind_diurnal_amp: float = 0.3        #: relative diurnal wind amplitude, max 15 h [-]


def load_normals(path: str | Path = NORMALS_CSV) -> dict[str, Normals]:
    """Read the normals CSV, one :class:`Normals` per station id."""
    path = Path(path)
    rows: dict[str, list[dict[str, str]]] = {}
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            rows.setdefault(r["station"], []).append(r)
    out: dict[str, Normals] = {}
    for sid, rs in rows.items():
        rs.sort(key=lambda r: int(r["month"]))
        if [int(r["month"]) for r in rs] != list(range(1, 13)):
            raise DomainError(f"{path}: station {sid}: expected months 1..12; found {[r['month'] for r in rs]}")
        col = lambda k: np.array([float(r[k]) for r in rs])  # noqa: E731
        r0 = rs[0]
        out[sid] = Normals(
            station=sid, state=r0["state"], city=r0["city"],
            latitude_deg=float(r0["latitude_deg"]), longitude_deg=float(r0["longitude_deg"]),
            elevation_m=float(r0["elevation_m"]), time_zone=r0["time_zone"],
            t_max_c=col("t_max_c"), t_min_c=col("t_min_c"), dewpoint_c=col("dewpoint_c"),
            ghi_kwh_m2_day=col("ghi_kwh_m2_day"), wind_m_s=col("wind_m_s"),
        )
    return out


def station_normals(station: str) -> Normals:
    """Normals of ``station`` (e.g. ``"NV-las-vegas"``); unknown ids get a suggestion."""
    table = _normals_cached()
    if station not in table:
        close = difflib.get_close_matches(station, table, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise DomainError(f"unknown climate station {station!r}{hint} (expected one of {sorted(table)})")
    return table[station]


@lru_cache(maxsize=1)
def _normals_cached() -> dict[str, Normals]:
    return load_normals()


def _month_of_doy(doy: NDArray) -> NDArray:
    return np.searchsorted(_MONTH_START, np.mod(doy, 365.0), side="right") - 1


def _mean_preserving_nodes(values: NDArray) -> NDArray:
    """Mid-month node values whose periodic linear interpolation has monthly means = values."""
    doy = np.arange(365) + 0.5
    month = _month_of_doy(doy)
    nodes = values.astype(float).copy()
    for _ in range(8):
        curve = _interp_periodic(doy, nodes)
        means = np.array([curve[month == m].mean() for m in range(12)])
        nodes += values - means
    return nodes


def _interp_periodic(doy: NDArray, nodes: NDArray) -> NDArray:
    x = np.concatenate([_MID_MONTH_DOY - 365.0, _MID_MONTH_DOY, _MID_MONTH_DOY + 365.0])
    y = np.tile(nodes, 3)
    return np.interp(np.mod(doy, 365.0), x, y)


def _doy(time_s: NDArray) -> NDArray:
    """Day of year [0, 365) with fractional part, Feb 29 folded onto Feb 28."""
    d64 = np.asarray(time_s, dtype="float64").astype("datetime64[s]")
    year_start = d64.astype("datetime64[Y]").astype("datetime64[s]")
    doy = (d64 - year_start).astype(float) / 86400.0
    years = d64.astype("datetime64[Y]").astype(int) + 1970
    leap = (years % 4 == 0) & ((years % 100 != 0) | (years % 400 == 0))
    return np.where(leap & (doy >= 59.0), np.maximum(doy - 1.0, 58.0), doy)


@lru_cache(maxsize=32)
def clear_sky_monthly_kwh_m2_day(latitude_deg: float, longitude_deg: float) -> NDArray[np.float64]:
    """Mean daily Haurwitz clear-sky irradiation per month [kWh/m²/day] (year 2021, 10 min)."""
    t0 = to_epoch_s("2021-01-01T00:00:00")
    ts = t0 + np.arange(0, 365 * 86400, 600.0)
    sp = sun_position(ts, latitude_deg=latitude_deg, longitude_deg=longitude_deg)
    ghi = clear_sky_ghi(sp.zenith_deg)
    local_day = np.floor((ts - t0) / 86400.0 + longitude_deg / 360.0).clip(0, 364)
    month = _month_of_doy(local_day + 0.5)
    out = np.empty(12)
    for m in range(12):
        sel = month == m
        out[m] = ghi[sel].sum() * 600.0 / 3.6e6 / (sel.sum() * 600.0 / 86400.0)
    return out


def _ar1(rng: np.random.Generator, n: int, *, phi: float, sd: float) -> NDArray:
    eps = rng.standard_normal(n)
    out = np.empty(n)
    out[0] = sd * eps[0]
    c = sd * math.sqrt(1.0 - phi * phi)
    for i in range(1, n):
        out[i] = phi * out[i - 1] + c * eps[i]
    return out


def _cos_join(x: NDArray, xs: NDArray, ys: NDArray) -> NDArray:
    """Half-cosine interpolation through nodes (xs increasing): flat at every node."""
    i = np.clip(np.searchsorted(xs, x, side="right") - 1, 0, len(xs) - 2)
    s = np.clip((x - xs[i]) / (xs[i + 1] - xs[i]), 0.0, 1.0)
    return ys[i] + (ys[i + 1] - ys[i]) * 0.5 * (1.0 - np.cos(np.pi * s))


def generate_weather(
    *,
    station: str | Normals,
    start: datetime | float | str,
    days: float,
    seed: int,
    step_s: float = 3600.0,
    params: GeneratorParams = GeneratorParams(),
) -> WeatherSeries:
    """Generate a seeded synthetic weather series from a station's monthly normals.

    Parameters
    ----------
    station : str or Normals
        Station id in ``datasets/climate/normals.csv`` (e.g. ``"IL-chicago"``) or normals.
    start : datetime, float or str
        First sample (naive datetimes and ISO strings are UTC) [s since epoch if a number].
    days : float
        Length [day]; samples are ``start + k·step_s`` for ``k·step_s < days·86400``.
    seed : int
        Random seed; the same seed, start, length and step give the same series.
    step_s : float
        Sample spacing [s], 60-3600.
    params : GeneratorParams
        Model parameters (see the module docstring for their sources).

    Returns
    -------
    WeatherSeries
        ``irradiance_label="instant"``, with ``dewpoint_c``.
    """
    nm = station_normals(station) if isinstance(station, str) else station
    if not 60.0 <= step_s <= 3600.0:
        raise DomainError(f"expected step_s within [60, 3600] s; found {step_s}")
    if not 0 < days <= 366 * 50:
        raise DomainError(f"expected days within (0, 18300]; found {days}")
    t0 = to_epoch_s(start)
    ts = t0 + np.arange(0.0, days * 86400.0, step_s)
    lat, lon = nm.latitude_deg, nm.longitude_deg
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x57EA]))

    # solar time and the solar-day grid (one extra day each side for the joins)
    _, eot_t = declination_eot(ts)
    h_sol = ts / 3600.0 + lon / 15.0 + eot_t / 60.0
    d_first = int(np.floor(h_sol[0] / 24.0)) - 1
    d_last = int(np.floor(h_sol[-1] / 24.0)) + 1
    dd = np.arange(d_first, d_last + 1)
    nd = dd.size
    noon_s = (dd * 24.0 + 12.0 - lon / 15.0) * 3600.0
    doy_d = _doy(noon_s)
    month_d = _month_of_doy(doy_d)
    decl_d, _ = declination_eot(noon_s)
    rise_d = sunrise_solar_h(latitude_deg=lat, declination_deg=decl_d)

    tmax_n = _interp_periodic(doy_d, _mean_preserving_nodes(nm.t_max_c))
    tmin_n = _interp_periodic(doy_d, _mean_preserving_nodes(nm.t_min_c))
    dew_n = _interp_periodic(doy_d, _mean_preserving_nodes(nm.dewpoint_c))
    wind_n = _interp_periodic(doy_d, _mean_preserving_nodes(nm.wind_m_s))

    # temperature
    a = _ar1(rng, nd, phi=params.t_anomaly_phi, sd=params.t_anomaly_sd_c)
    r = params.range_anomaly_sd_c * rng.standard_normal(nd)
    tmax_d = tmax_n + a + 0.5 * r
    tmin_d = np.minimum(tmin_n + a - 0.5 * r, tmax_d - 1.0)
    xs = np.empty(2 * nd)
    ys = np.empty(2 * nd)
    xs[0::2] = dd * 24.0 + rise_d
    ys[0::2] = tmin_d
    xs[1::2] = dd * 24.0 + np.maximum(params.t_max_solar_h, rise_d + 1.0)
    ys[1::2] = tmax_d
    t_air = _cos_join(h_sol, xs, ys)

    # dew point and RH
    c = params.dew_from_t * a + _ar1(rng, nd, phi=params.dew_anomaly_phi, sd=params.dew_anomaly_sd_c)
    dew_daily = dew_n + c
    s_h = np.mod(h_sol, 24.0)
    dew = np.interp(h_sol, dd * 24.0 + 12.0, dew_daily)
    dew = dew + params.dew_diurnal_amp_c * np.cos(2.0 * np.pi * (s_h - 12.0) / 24.0)
    dew = np.minimum(dew, t_air)
    rh = np.clip(100.0 * saturation_vapour_pressure_kpa(dew, check=False)
                 / saturation_vapour_pressure_kpa(t_air, check=False), 1.0, 100.0)

    # irradiance
    cs_month = clear_sky_monthly_kwh_m2_day(lat, lon)
    ratio = np.clip(nm.ghi_kwh_m2_day / cs_month, 0.05, 0.995)[month_d]
    kappa = params.clearness_concentration
    z = _ar1(rng, nd, phi=params.clearness_phi, sd=1.0)
    u = np.clip(special.ndtr(z), 1e-9, 1.0 - 1e-9)
    f_d = stats.beta.ppf(u, ratio * kappa, (1.0 - ratio) * kappa)
    day_idx = np.floor(h_sol / 24.0).astype(int) - d_first
    sp = sun_position(ts, latitude_deg=lat, longitude_deg=lon)
    ghi = clear_sky_ghi(sp.zenith_deg) * f_d[day_idx]

    # wind
    k = params.wind_weibull_k
    zw = _ar1(rng, nd, phi=params.wind_phi, sd=1.0)
    uw = np.clip(special.ndtr(zw), 1e-12, 1.0 - 1e-12)
    scale = wind_n / math.gamma(1.0 + 1.0 / k)
    w_d = scale * (-np.log1p(-uw)) ** (1.0 / k)
    wind = w_d[day_idx] * (1.0 + params.wind_diurnal_amp * np.cos(2.0 * np.pi * (s_h - 15.0) / 24.0))

    p_kpa = 101.325 * (1.0 - 2.25577e-5 * nm.elevation_m) ** 5.2559
    return WeatherSeries(
        time_s=ts, t_air_c=t_air, rh_pct=rh, ghi_w_m2=ghi, wind_m_s=wind,
        pressure_kpa=np.full(ts.size, p_kpa), dewpoint_c=dew, latitude_deg=lat, longitude_deg=lon,
        elevation_m=nm.elevation_m, irradiance_label="instant", name=nm.station,
        source=f"twin.weather.normals.generate_weather(seed={seed})",
        meta={"seed": int(seed)},
    )
