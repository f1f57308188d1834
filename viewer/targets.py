"""The VPD target the zone colours are measured against, and Frames -> :class:`Snapshot`.

A source that knows the target (the twin run, the backend) puts it in
:attr:`viewer.frames.Frames.vpd_target_kpa`; otherwise :func:`vpd_target_kpa` derives it from the
facility spec:

* a zone with a ``recipe`` takes its stage's ``vpd_day_kpa`` while its lights are on and
  ``vpd_night_kpa`` otherwise; "lights on" is read from the data: the zone's mean PPFD above
  :data:`LIGHTS_ON_PPFD` (without PPFD data, day is assumed). The stage is the recipe's stage at the
  number of days since ``cycle_start_ns`` (default the first frame): the spec carries no planting date.
* a zone with a climate band (``setpoints``) with an RH band takes the VPD at the band's middle
  temperature and middle RH (paper eq. (eq:vpd), :func:`twin.psychro.vpd_air_kpa`).
* any other zone: NaN (drawn grey: no target).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from twin.psychro import vpd_air_kpa

__all__ = ["ALARM_WINDOW_S", "LIGHTS_ON_PPFD", "vpd_target_kpa", "zone_vpd_kpa"]

#: PPFD above which a zone counts as lit [µmol m⁻² s⁻¹] (ours: well above moonlight/leakage,
#: well below any grow light).
LIGHTS_ON_PPFD = 5.0
#: How long an alarm marker stays shown after the alarm's time [s].
ALARM_WINDOW_S = 3600.0
_NS_PER_DAY = 86_400 * 10**9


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


def vpd_target_kpa(facility, t_ns: NDArray[np.int64], ppfd: NDArray[np.float64] | None, *,
                   cycle_start_ns: int | None = None) -> NDArray[np.float64]:
    """VPD target [kPa] per time (n,) and zone of ``facility`` (rules in the module docstring),
    shape (n, n_zones); ``ppfd`` (n, n_zones) [µmol m⁻² s⁻¹] or None."""
    t = np.asarray(t_ns, dtype=np.int64)
    n, zones = t.shape[0], facility.zones
    out = np.full((n, len(zones)), np.nan)
    t0 = int(t[0]) if cycle_start_ns is None and n else int(cycle_start_ns or 0)
    day_no = (t - t0) / _NS_PER_DAY
    for j, z in enumerate(zones):
        if z.recipe and z.recipe in facility.recipes:
            rec = facility.recipes[z.recipe]
            lit = np.ones(n, dtype=bool) if ppfd is None else ~(ppfd[:, j] <= LIGHTS_ON_PPFD)
            day_v = np.empty(n)
            night_v = np.empty(n)
            for k, d in enumerate(day_no):
                st = rec.stage_at(float(d))
                day_v[k], night_v[k] = st.vpd_day_kpa, st.vpd_night_kpa
            out[:, j] = np.where(lit, day_v, night_v)
        elif z.setpoints is not None and z.setpoints.rh_min_pct is not None and z.setpoints.rh_max_pct is not None:
            sp = z.setpoints
            out[:, j] = zone_vpd_kpa(0.5 * (sp.t_min_c + sp.t_max_c), 0.5 * (sp.rh_min_pct + sp.rh_max_pct))
    return out
