"""A forecast view of a weather series: the truth plus a seeded error that grows with lead time.

The error of each variable at lead time τ is :math:`e(\\tau) = \\sigma(\\tau)\\, z(\\tau)`, with
``z`` a unit-variance AR(1) process in lead time (correlation time ``corr_time_s``, so errors
are smooth over hours) and σ(τ) piecewise linear through documented points. For a Gaussian
error the mean absolute error is σ·√(2/π) ≈ 0.8 σ.

Default σ(τ) (:class:`ForecastErrorModel`):

* air temperature: 0 at issue, 1.9 °C at 1 day, 3.8 °C at 5 days, 5.0 °C from 10 days, i.e.
  MAE ≈ 1.5 °C at day 1 and ≈ 3 °C at day 5 — the range of NWS max/min temperature forecast
  verification (NWS MOS / NDFD verification statistics, approximate) [1]_;
* dew point: 1.2 × the temperature σ (dew-point forecasts verify somewhat worse than
  temperature, ibid., approximate);
* GHI: multiplicative error on the clear-sky index, σ_k = 0.15 at 1 day to 0.30 at 5 days
  (day-ahead NWP irradiance RMSE ~20-40 % of mean GHI, Perez et al. 2013 [2]_);
* wind: 1.0 m/s at 1 day to 2.0 m/s at 5 days (approximate).

References
----------
.. [1] NOAA National Weather Service, "National Digital Forecast Database verification" and
   MOS verification pages (temperature MAE by lead time).
.. [2] R. Perez et al., "Comparison of numerical weather prediction solar irradiance forecasts
   in the US, Canada and Europe", Solar Energy 94 (2013) 305-326.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.errors import DomainError
from twin.psychro import MAGNUS_B, MAGNUS_C_C, saturation_vapour_pressure_kpa
from twin.weather.series import WeatherSeries


@dataclass(frozen=True)
class ForecastErrorModel:
    """σ(lead) points: lead in days, σ in the variable's unit (GHI: clear-sky-index units)."""

    lead_days: tuple[float, ...] = (0.0, 1.0, 5.0, 10.0)
    t_sd_c: tuple[float, ...] = (0.0, 1.9, 3.8, 5.0)
    dew_factor: float = 1.2
    ghi_k_sd: tuple[float, ...] = (0.0, 0.15, 0.30, 0.35)
    wind_sd_m_s: tuple[float, ...] = (0.0, 1.0, 2.0, 2.5)
    corr_time_s: float = 6 * 3600.0

    def sigma(self, quantity: str, lead_s: ArrayLike) -> NDArray[np.float64]:
        """σ at lead times ``lead_s`` [s] for ``"t_air_c"``, ``"dew_c"``, ``"ghi_k"``, ``"wind_m_s"``."""
        x = np.asarray(lead_s, dtype=float) / 86400.0
        if quantity == "t_air_c":
            return np.interp(x, self.lead_days, self.t_sd_c)
        if quantity == "dew_c":
            return self.dew_factor * np.interp(x, self.lead_days, self.t_sd_c)
        if quantity == "ghi_k":
            return np.interp(x, self.lead_days, self.ghi_k_sd)
        if quantity == "wind_m_s":
            return np.interp(x, self.lead_days, self.wind_sd_m_s)
        raise DomainError(
            f"expected quantity in ('t_air_c', 'dew_c', 'ghi_k', 'wind_m_s'); found {quantity!r}"
        )


@dataclass(frozen=True)
class Forecast:
    """A forecast issued at ``issued_s``: ``series`` on ``issued_s + lead_s``."""

    issued_s: float
    lead_s: NDArray[np.float64]
    series: WeatherSeries
    truth: WeatherSeries


def _dew_from_rh(t_c: NDArray, rh_pct: NDArray) -> NDArray:
    # inverse of eq. 1 (twin.psychro's Magnus form; RH floored at 0.1 %)
    g = np.log(np.clip(rh_pct, 0.1, 100.0) / 100.0) + MAGNUS_B * t_c / (t_c + MAGNUS_C_C)
    return MAGNUS_C_C * g / (MAGNUS_B - g)


def _ar1_unit(rng: np.random.Generator, lead_s: NDArray, corr_time_s: float) -> NDArray:
    z = np.empty(lead_s.size)
    eps = rng.standard_normal(lead_s.size)
    z[0] = eps[0]
    for i in range(1, lead_s.size):
        rho = math.exp(-(lead_s[i] - lead_s[i - 1]) / corr_time_s)
        z[i] = rho * z[i - 1] + math.sqrt(1.0 - rho * rho) * eps[i]
    return z


def make_forecast(
    truth: WeatherSeries,
    *,
    issued_s: float,
    horizon_s: float,
    seed: int,
    step_s: float = 3600.0,
    errors: ForecastErrorModel = ForecastErrorModel(),
) -> Forecast:
    """Forecast of ``truth`` issued at ``issued_s`` [s since epoch] for ``horizon_s`` [s].

    The same ``seed`` and ``issued_s`` give the same forecast; forecasts issued at different
    times have independent errors. Values at lead 0 equal the truth.
    """
    if horizon_s <= 0 or step_s <= 0:
        raise DomainError(f"expected horizon_s > 0 and step_s > 0; found {horizon_s}, {step_s}")
    lead = np.arange(0.0, horizon_s + 0.5 * step_s, step_s)
    tt = issued_s + lead
    true = truth.at(tt)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(round(issued_s)), 0xF0C]))
    c = errors.corr_time_s
    e_t = errors.sigma("t_air_c", lead) * _ar1_unit(rng, lead, c)
    e_d = errors.sigma("dew_c", lead) * _ar1_unit(rng, lead, c)
    e_k = errors.sigma("ghi_k", lead) * _ar1_unit(rng, lead, c)
    e_w = errors.sigma("wind_m_s", lead) * _ar1_unit(rng, lead, c)
    t_f = true.t_air_c + e_t
    dew_true = true.dewpoint_c if true.dewpoint_c is not None else _dew_from_rh(true.t_air_c, true.rh_pct)
    dew_f = np.minimum(dew_true + e_d, t_f)
    rh_f = np.clip(100.0 * saturation_vapour_pressure_kpa(dew_f, check=False)
                   / saturation_vapour_pressure_kpa(t_f, check=False), 1.0, 100.0)
    cs = true.clear_sky_ghi()
    ghi_f = np.clip(true.ghi_w_m2 + e_k * cs, 0.0, cs * 1.3)
    wind_f = np.maximum(true.wind_m_s + e_w, 0.0)
    series = replace(true, t_air_c=t_f, rh_pct=rh_f, ghi_w_m2=ghi_f, wind_m_s=wind_f, dewpoint_c=dew_f,
                     dni_w_m2=None, dhi_w_m2=None,
                     source=f"forecast(seed={seed}, issued_s={issued_s}) of {truth.source}")
    return Forecast(issued_s=float(issued_s), lead_s=lead, series=series, truth=true)
