"""The VPD target the zone colours are measured against.

A source that knows the target puts it in :attr:`viewer.frames.Frames.vpd_target_kpa`; otherwise
:func:`vpd_target_kpa` derives it from the facility spec the way the twin's recipe runtime does
(:class:`twin.control.recipe_runtime.RecipeRuntime`):

* a zone with a ``recipe``: the day of its crop cycle is ``crop.day_at_start`` plus the days since
  ``cycle_start_ns`` (default the first time asked for), modulo the recipe's cycle; that day's
  stage gives ``vpd_day_kpa`` during the light period (``photoperiod_h`` from
  :data:`LIGHTS_ON_LOCAL_H` local time in the facility's time zone, the controllers' default) and
  ``vpd_night_kpa`` outside it. Rule adjustments are not applied (they depend on the live state).
* a zone with a climate band (``setpoints``) with an RH band: the VPD at the band's middle
  temperature and middle RH (paper eq. (eq:vpd), :func:`twin.psychro.vpd_air_kpa`).
* any other zone: NaN (drawn grey: no target).
"""

from __future__ import annotations

from datetime import datetime, timezone

import numpy as np
from numpy.typing import NDArray

from twin.psychro import vpd_air_kpa

__all__ = ["ALARM_WINDOW_S", "LIGHTS_ON_LOCAL_H", "local_hours", "vpd_target_kpa", "zone_vpd_kpa"]

#: Local clock hour the light period starts [h]: the default of the twin's controllers
#: (:class:`twin.control.policies` ``lights_on_local_h``).
LIGHTS_ON_LOCAL_H = 19.0
#: How long an alarm marker stays shown after the alarm's time [s].
ALARM_WINDOW_S = 3600.0


def zone_vpd_kpa(air_t_c: NDArray[np.float64], air_rh_pct: NDArray[np.float64]) -> NDArray[np.float64]:
    """Air VPD [kPa] from zone air temperature [°C] and RH [%] (NaN where either is NaN)."""
    t = np.asarray(air_t_c, dtype=np.float64)
    rh = np.clip(np.asarray(air_rh_pct, dtype=np.float64), 0.0, 100.0)
    ok = np.isfinite(t) & np.isfinite(rh)
    out = np.full(np.broadcast(t, rh).shape, np.nan)
    if ok.any():
        out[ok] = vpd_air_kpa(np.broadcast_to(t, out.shape)[ok], np.broadcast_to(rh, out.shape)[ok],
                              check=False)
    return out


def local_hours(t_ns: NDArray[np.int64], time_zone: str) -> NDArray[np.float64]:
    """Local clock hour [h] in the IANA zone ``time_zone`` of each time [ns since the epoch]
    (the UTC offset looked up once per distinct UTC hour)."""
    from zoneinfo import ZoneInfo

    t = np.asarray(t_ns, dtype=np.int64)
    if t.size == 0:
        return np.zeros(0)
    tz = ZoneInfo(time_zone)
    hours = t // (3600 * 10**9)
    uniq, inv = np.unique(hours, return_inverse=True)
    off = np.array([datetime.fromtimestamp(int(h) * 3600, tz=timezone.utc).astimezone(tz).utcoffset().total_seconds()
                    for h in uniq])
    return np.mod((t / 1e9 + off[inv.ravel()]) / 3600.0, 24.0)


def vpd_target_kpa(facility, t_ns: NDArray[np.int64], *, cycle_start_ns: int | None = None,
                   lights_on_local_h: float = LIGHTS_ON_LOCAL_H) -> NDArray[np.float64]:
    """VPD target [kPa] per time (n,) and zone of ``facility`` (rules in the module docstring),
    shape (n, n_zones)."""
    t = np.asarray(t_ns, dtype=np.int64).ravel()
    zones = facility.zones
    out = np.full((t.size, len(zones)), np.nan)
    if t.size == 0:
        return out
    t0 = int(t[0]) if cycle_start_ns is None else int(cycle_start_ns)
    elapsed_d = (t - t0) / 86_400e9
    since_on = np.mod(local_hours(t, facility.location.time_zone) - lights_on_local_h, 24.0)
    for j, z in enumerate(zones):
        if z.recipe and z.recipe in facility.recipes:
            rec = facility.recipes[z.recipe]
            day0 = z.crop.day_at_start if z.crop is not None else 0.0
            day = np.mod(day0 + elapsed_d, rec.cycle_days)
            ends = np.cumsum([st.duration_days for st in rec.stages])
            k = np.minimum(np.searchsorted(ends, day, side="right"), len(rec.stages) - 1)
            pick = lambda name: np.array([getattr(st, name) for st in rec.stages])[k]  # noqa: E731
            out[:, j] = np.where(since_on < pick("photoperiod_h"), pick("vpd_day_kpa"), pick("vpd_night_kpa"))
        elif z.setpoints is not None and z.setpoints.rh_min_pct is not None and z.setpoints.rh_max_pct is not None:
            sp = z.setpoints
            out[:, j] = zone_vpd_kpa(0.5 * (sp.t_min_c + sp.t_max_c), 0.5 * (sp.rh_min_pct + sp.rh_max_pct))
    return out
