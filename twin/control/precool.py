"""Predictive pre-cooling and load shifting from the weather forecast and the time-of-use tariff.

The paper's Nevada case study: the on-peak summer afternoon costs several times the off-peak
price. The zones' thermal mass (slab, substrate water, racks: tens of MJ/K per
room) stores "cold": cooling it below the setpoint before the peak and letting the air float
up during the peak moves compressor work from on-peak to off-peak hours.

Rule, evaluated every control period (all hours local time, prices from the facility tariff):

* *on-peak* hours are those whose price is at least ``peak_ratio`` times the lowest price of
  the next 24 h;
* if now is off-peak, an on-peak period starts within ``lead_h`` hours, and the forecast
  (``FacilityEnv.forecast``) says the outdoor temperature reaches ``hot_c`` during it, the T
  setpoint is lowered by ``depth_k`` (pre-cooling);
* during such a hot on-peak period the T setpoint is raised by ``coast_k`` (coasting on the
  stored cold);
* otherwise no change.

The caller clips the shifted setpoint to the recipe's T bounds (the cascade keeps the VPD
target by moving RH along the constraint curve, eq. 8), so the recipe limits always hold.
``enabled=False`` makes :meth:`PreCooling.shift_k` return zeros: the switch that lets the
study measure the mechanism's own share. Defaults: ``depth_k = 1.5`` K and ``coast_k = 1`` K
stay well inside the ±2 K L3 temperature guardrail of the paper; ``lead_h = 4`` h is about
three time constants of the slab-air coupling of the shipped rooms (C_mass / UA_mass-air =
67 MJ/K / 2.5 kW/K ≈ 7.5 h is the mass node's own time constant, the air follows it within
minutes); ``hot_c = 30`` °C marks afternoons where the envelope load matters.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np
from numpy.typing import NDArray

from twin.errors import DomainError

__all__ = ["PreCooling"]


class PreCooling:
    """Pre-cooling / load-shifting setpoint offsets (module docstring).

    Parameters
    ----------
    tariff : twin.spec.Tariff
        Time-of-use tariff (``price_usd_kwh(hour=, weekday=, month=)``).
    time_zone : str
        IANA zone of the site (local clock of the tariff).
    enabled : bool
        The switch; False returns zero offsets.
    depth_k, coast_k : float
        Setpoint lowering before / raising during a hot on-peak period [K], >= 0.
    lead_h : float
        How long before the on-peak start pre-cooling begins [h], > 0.
    hot_c : float
        Forecast outdoor temperature that makes an on-peak period worth shifting [degC].
    peak_ratio : float
        Price ratio to the next 24 h minimum that defines on-peak [-], > 1.
    """

    def __init__(
        self,
        tariff,
        *,
        time_zone: str,
        enabled: bool = True,
        depth_k: float = 1.5,
        coast_k: float = 1.0,
        lead_h: float = 4.0,
        hot_c: float = 30.0,
        peak_ratio: float = 1.5,
    ) -> None:
        for name, v in (("depth_k", depth_k), ("coast_k", coast_k)):
            if not (math.isfinite(v) and 0.0 <= v <= 2.0):
                raise DomainError(f"{name}: expected within [0, 2] K (L3 guardrail), found {v!r}")
        if not lead_h > 0:
            raise DomainError(f"lead_h: expected > 0 h, found {lead_h!r}")
        if not peak_ratio > 1:
            raise DomainError(f"peak_ratio: expected > 1, found {peak_ratio!r}")
        self.tariff = tariff
        self.tz = ZoneInfo(time_zone)
        self.enabled = bool(enabled)
        self.depth_k, self.coast_k = float(depth_k), float(coast_k)
        self.lead_h, self.hot_c, self.peak_ratio = float(lead_h), float(hot_c), float(peak_ratio)
        self._hour_key: int | None = None
        self._state = 0.0
        self.mode = "idle"

    def _price(self, t_s: float) -> float:
        lt = datetime.fromtimestamp(t_s, tz=self.tz)
        return self.tariff.price_usd_kwh(hour=lt.hour, weekday=lt.weekday() < 5, month=lt.month)

    def plan(self, t_s: float, *, forecast: Callable[..., Mapping[str, object]] | None) -> float:
        """Setpoint offset [K] for the hour containing ``t_s`` (cached per hour)."""
        key = int(t_s // 3600.0)
        if key == self._hour_key:
            return self._state
        self._hour_key = key
        h0 = key * 3600.0
        prices = np.array([self._price(h0 + 3600.0 * k) for k in range(24)])
        peak = prices >= self.peak_ratio * prices.min()
        if not peak.any():
            self._state, self.mode = 0.0, "idle"
            return 0.0
        # the on-peak run that is now or comes next
        if peak[0]:
            start, mode = 0, "coast"
        else:
            nxt = np.flatnonzero(peak)
            start, mode = int(nxt[0]), "precool"
            if start > self.lead_h:
                self._state, self.mode = 0.0, "idle"
                return 0.0
        end = start
        while end < 24 and peak[end]:
            end += 1
        hot = True
        if forecast is not None:
            fc = forecast(horizon_s=3600.0 * (end + 1))
            ft = np.asarray(fc["time_s"], dtype=float)
            tt = np.asarray(fc["t_out_c"], dtype=float)
            win = (ft >= h0 + 3600.0 * start) & (ft <= h0 + 3600.0 * end)
            hot = bool(win.any() and float(tt[win].max()) >= self.hot_c)
        if not hot:
            self._state, self.mode = 0.0, "idle"
        elif mode == "precool":
            self._state, self.mode = -self.depth_k, "precool"
        else:
            self._state, self.mode = self.coast_k, "coast"
        return self._state

    def shift_k(self, obs: Mapping[str, object], *, forecast=None, n: int) -> NDArray[np.float64]:
        """Offsets [K] for ``n`` zones at ``obs["time_s"]``; zeros when disabled."""
        if not self.enabled:
            return np.zeros(n)
        t_s = float(obs["time_s"])  # type: ignore[arg-type]
        return np.full(n, self.plan(t_s, forecast=forecast))
