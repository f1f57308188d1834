"""Site benchmarking: KPIs per site and period, climate normalisation, peer groups and a ranked
comparison that says why a site is behind its peers (paper Sec. II-C and V-C: cross-facility
learning needs KPIs that are comparable across sites).

Pure computations on arrays and records (the backend loads the series from PostgreSQL and calls
these). Every series is on one **minute grid** of the window: element ``i`` is the minute that
starts at ``start_s + 60 i``; a minute without data is NaN. A long window may instead be on a
coarser grid of ``step_s`` (:attr:`ZoneSeries.step_s`: the 15-minute or hourly rollups' means):
energy, cost and water are then the same sums (a mean times its duration), time shares are
weighted by ``step_s`` (counts below stay in minutes), the VPD statistics are those of the
coarser means (ripple inside a step is averaged out, so ``vpd_sigma_kpa`` is lower and
``vpd_in_band`` higher than on minutes), prices and targets are those at each step's start, and
``recovery_min`` (a minute-scale rule) is not computed (null, with a note).

KPI definitions (units in brackets; the same text is in ``docs/fleet.md``, "Site benchmarking"):

* ``hvac_kwh_m2`` - electric energy of the HVAC classes (cooling, heating, dehumidifier,
  humidifier, fans: the control study's ``hvac_kwh`` set, lights and pumps excluded) from the
  zone's CT clamps, per m² of zone floor [kWh/m²]. Each clamp's share of each class comes from
  :func:`twin.sensors.truth.ct_circuits` (the wiring the twin uses); a clamp that measures a
  shared sub-panel with HVAC and non-HVAC classes is counted as HVAC and the KPI says so
  (``hvac_includes_shared_panel``). Fuel-fired heating (boilers, gas furnaces) is on no clamp
  and is not in it. Minutes without data are filled with the mean power of the observed minutes
  (the ``downtime`` KPI says how much was filled).
* ``hvac_kwh_m2_per_1000dd`` - ``hvac_kwh_m2`` / (HDD + CDD) x 1000 [kWh/m² per 1000 K·day], the
  climate-normalised energy (:func:`normal_degree_days`).
* ``energy_kwh_m2`` - all metered electricity (every clamp) per m² [kWh/m²].
* ``energy_per_gram`` - kWh per gram of yield: no stored yield proxy exists yet, so always null
  (``None``) with the reason in ``notes``.
* ``energy_cost_usd_m2`` - every clamp's energy of each minute at the tariff's time-of-use price
  of that local minute (:func:`tariff_prices`), plus water at the tariff's water price, per m²
  [USD/m²]; the demand charge is not included (a window is not a billing month).
* ``water_l_m2`` - sum of the zone's flow meters (L/min, minute means x 1 min) per m² [L/m²];
  gaps filled like power.
* ``vpd_sigma_kpa`` - population standard deviation of VPD_air - VPD_target over the observed
  minutes of recipe zones [kPa] (the control study's ``vpd_sigma_kpa``); VPD from the minute
  means of the zone's air T and RH sensors (mean over the co-located stations) with
  :func:`twin.psychro.vpd_air_kpa`.
* ``vpd_in_band`` - fraction of observed minutes with |VPD - target| <= :data:`VPD_BAND_KPA` [-].
* ``recovery_min`` - median recovery time after the window's disturbances [min]: a disturbance
  is an **excursion**, a run of at least :data:`EXCURSION_MIN` observed minutes with
  |VPD - target| > band; its recovery time is the minutes from the excursion's first minute until
  the first minute from which |VPD - target| stays within the band for :data:`RECOVERY_HOLD_MIN`
  consecutive minutes (the study's ``recovery_min`` rule, measured from the excursion's start
  because stored data carries no disturbance end). An excursion not recovered before the window
  ends is censored and counted in ``recovery_censored``, not in the median.
* ``alarms_per_zone_month`` - alarm episodes (``backend.alarms``) that started in the window,
  per zone and 30 days [1/(zone·30 d)].
* ``downtime`` - fraction of zone-minutes of the window without any sample of the zone [-].

Normalisation for climate: heating and cooling degree days of the window from the station's
climate normals (``datasets/climate/normals.csv``) with the monthly method of Erbs, Klein and
Beckman [1]_ at base 18.3 °C (65 °F, the base of NOAA's degree-day products and of ASHRAE
Handbook - Fundamentals 2021 ch. 14). They are the **normal** degree days of those calendar days,
not those of the weather that actually happened (the telemetry has no outdoor sensor).
Normalisation for crop: peer groups hold the crop fixed (see :func:`peer_groups`).

References
----------
.. [1] D. G. Erbs, S. A. Klein, W. A. Beckman, "Estimation of degree-days and ambient temperature
   bin data from monthly-average temperatures", ASHRAE Journal 25(6) (1983) 60-65.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from zoneinfo import ZoneInfo

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.psychro import saturation_vapour_pressure_kpa, vpd_air_kpa

Array = NDArray[np.float64]

__all__ = [
    "CDD_BASE_C", "EXCURSION_MIN", "HDD_BASE_C", "HVAC_CLASSES", "KPI_SPECS", "RECOVERY_HOLD_MIN",
    "VPD_BAND_KPA", "Comparison", "KpiSpec", "PeerGroup", "SiteInfo", "ZoneSeries", "degree_days",
    "erbs_monthly_degree_days", "hour_of_day_profile", "monthly_outdoor_rh_pct", "normal_degree_days", "peer_groups",
    "rank_sites", "recovery_times", "site_kpis", "tariff_prices", "vpd_error", "vpd_targets",
    "zone_kpis",
]

MINUTE_S = 60
HDD_BASE_C = 18.3
"""Heating degree-day base [°C] = 65 °F: NOAA NCEI degree-day products and ASHRAE Handbook -
Fundamentals 2021 ch. 14 (climatic design information) tabulate HDD65."""
CDD_BASE_C = 18.3
"""Cooling degree-day base [°C] = 65 °F (NOAA CDD65, ASHRAE Fundamentals 2021 ch. 14)."""
ERBS_A = 1.698
"""Shape constant of the Erbs-Klein-Beckman monthly degree-day correlation [-] ([1], eq. 3)."""
VPD_BAND_KPA = 0.15
"""Half-width of the VPD band around the recipe target [kPa]: the control study's ``band_kpa``
(``twin.sim.study``), about the ±0.1-0.2 kPa VPD tolerance of greenhouse climate practice."""
EXCURSION_MIN = 5
"""Shortest run of out-of-band minutes counted as a disturbance [min]: shorter runs are sensor
noise or control ripple, not an event to recover from (half the 10-minute alarm delay)."""
RECOVERY_HOLD_MIN = 15
"""Minutes VPD must stay in the band to count as recovered [min] (the study's ``hold_min``)."""
HVAC_CLASSES = ("cooling", "heating", "dehum", "humidifier", "fans")
"""Power classes (``twin.sensors.truth.POWER_CLASSES``) that make up HVAC energy."""
LIGHTS_ON_LOCAL_H = 19.0
"""Local hour the light period starts [h]: the default of ``twin.control.recipe_runtime``, which
every shipped controller runs with (the facility spec holds no lights-on hour)."""


# ------------------------------------------------------------------------------ degree days


def degree_days(t_daily_mean_c: ArrayLike, *, base_c: float, kind: str) -> float:
    """Degree days from daily mean temperatures [K·day]: HDD = Σ max(0, base - T_d), CDD = Σ
    max(0, T_d - base). NaN days are skipped."""
    t = np.asarray(t_daily_mean_c, dtype=float)
    t = t[np.isfinite(t)]
    if kind == "heating":
        return float(np.sum(np.maximum(0.0, base_c - t)))
    if kind == "cooling":
        return float(np.sum(np.maximum(0.0, t - base_c)))
    raise ValueError(f"kind: expected 'heating' or 'cooling', found {kind!r}")


def erbs_monthly_degree_days(t_month_c: float, *, sigma_yr_c: float, n_days: int, base_c: float,
                             kind: str) -> float:
    """Expected degree days of a month from its mean temperature (Erbs, Klein, Beckman [1]).

    .. math:: DD = \\sigma_m N^{3/2}\\left[\\frac{h}{2} + \\frac{\\ln(e^{-a h} + e^{a h})}{2a}\\right],
              \\quad h = \\frac{\\pm(T_b - \\bar T_m)}{\\sigma_m \\sqrt N},\\quad a = 1.698,

    with :math:`\\sigma_m = 1.45 - 0.0290\\,\\bar T_m + 0.0664\\,\\sigma_{yr}` [°C] the standard
    deviation of the monthly mean temperature and :math:`\\sigma_{yr}` that of the 12 monthly
    means ([1], eqs. 3-5). ``+`` for heating, ``-`` for cooling, so HDD - CDD = N (T_b - T_m)
    exactly. Parameters: ``t_month_c`` [°C], ``sigma_yr_c`` [K], ``n_days`` [day], ``base_c`` [°C].
    """
    sign = {"heating": 1.0, "cooling": -1.0}.get(kind)
    if sign is None:
        raise ValueError(f"kind: expected 'heating' or 'cooling', found {kind!r}")
    sigma_m = max(1.45 - 0.0290 * t_month_c + 0.0664 * sigma_yr_c, 0.1)
    root_n = math.sqrt(n_days)
    h = sign * (base_c - t_month_c) / (sigma_m * root_n)
    ah = ERBS_A * h
    # ln(e^-ah + e^ah) = |ah| + ln(1 + e^-2|ah|), stable for large |h|
    log_term = abs(ah) + math.log1p(math.exp(-2.0 * abs(ah)))
    return sigma_m * n_days ** 1.5 * (h / 2.0 + log_term / (2.0 * ERBS_A))


def _days_in_month(year: int, month: int) -> int:
    nxt = datetime(year + (month == 12), month % 12 + 1, 1, tzinfo=timezone.utc)
    return (nxt - datetime(year, month, 1, tzinfo=timezone.utc)).days


def normal_degree_days(t_mean_monthly_c: ArrayLike, *, start_s: float, end_s: float,
                       hdd_base_c: float = HDD_BASE_C, cdd_base_c: float = CDD_BASE_C) -> dict[str, float]:
    """Normal heating and cooling degree days of the window ``[start_s, end_s)`` [UTC epoch s].

    ``t_mean_monthly_c`` (12 values, January first) are the station's monthly normal mean
    temperatures [°C] ((T_max + T_min)/2 of ``datasets/climate/normals.csv``). Each calendar month
    the window touches contributes its Erbs degree days × the fraction of the month inside the
    window. Returns ``{"hdd", "cdd", "days"}`` [K·day, K·day, day]."""
    tm = np.asarray(t_mean_monthly_c, dtype=float)
    if tm.shape != (12,):
        raise ValueError(f"t_mean_monthly_c: expected 12 monthly values, found shape {tm.shape}")
    sigma_yr = float(np.std(tm, ddof=0))
    hdd = cdd = 0.0
    t = datetime.fromtimestamp(start_s, tz=timezone.utc)
    cur = datetime(t.year, t.month, 1, tzinfo=timezone.utc)
    while cur.timestamp() < end_s:
        n = _days_in_month(cur.year, cur.month)
        m_end = cur.timestamp() + n * 86_400
        overlap = max(0.0, min(end_s, m_end) - max(start_s, cur.timestamp())) / (n * 86_400)
        if overlap > 0:
            t_m = float(tm[cur.month - 1])
            hdd += overlap * erbs_monthly_degree_days(t_m, sigma_yr_c=sigma_yr, n_days=n, base_c=hdd_base_c,
                                                      kind="heating")
            cdd += overlap * erbs_monthly_degree_days(t_m, sigma_yr_c=sigma_yr, n_days=n, base_c=cdd_base_c,
                                                      kind="cooling")
        cur = datetime(cur.year + (cur.month == 12), cur.month % 12 + 1, 1, tzinfo=timezone.utc)
    return {"hdd": hdd, "cdd": cdd, "days": (end_s - start_s) / 86_400}


def monthly_outdoor_rh_pct(t_mean_c: ArrayLike, dewpoint_c: ArrayLike) -> Array:
    """Monthly mean RH from mean temperature and mean dew point [%]: 100 e_s(T_d)/e_s(T)
    (:func:`twin.psychro.saturation_vapour_pressure_kpa`), dew point clipped to T."""
    t = np.asarray(t_mean_c, dtype=float)
    td = np.minimum(np.asarray(dewpoint_c, dtype=float), t)
    return 100.0 * saturation_vapour_pressure_kpa(td) / saturation_vapour_pressure_kpa(t)


# ------------------------------------------------------------------------- tariff and targets


def _local_hours(start_s: int, n_minutes: int, time_zone: str, step_s: int = MINUTE_S
                 ) -> tuple[Array, NDArray[np.bool_], NDArray[np.int64]]:
    """Local hour (fractional), weekday flag and month of every step (``n_minutes`` of them,
    ``step_s`` apart; minutes by default) of the grid."""
    tz = ZoneInfo(time_zone)
    n_h = (n_minutes * step_s + 3599) // 3600 + 1
    base_h = start_s - start_s % 3600
    hours, wd, mon, offs = [], [], [], []
    for k in range(n_h):
        dt = datetime.fromtimestamp(base_h + 3600 * k, tz=tz)
        hours.append(dt.hour)
        wd.append(dt.weekday() < 5)
        mon.append(dt.month)
        offs.append(dt.minute)  # zones with half-hour offsets
    t = start_s + step_s * np.arange(n_minutes, dtype=np.int64)
    idx = (t - base_h) // 3600
    frac = ((t - base_h) % 3600) / 3600.0
    local_h = (np.asarray(hours, float)[idx] + np.asarray(offs, float)[idx] / 60.0 + frac) % 24.0
    return local_h, np.asarray(wd)[idx], np.asarray(mon)[idx]


def tariff_prices(tariff, *, start_s: int, n_minutes: int, time_zone: str, step_s: int = MINUTE_S) -> Array:
    """Energy price of every minute (every ``step_s``, at its start) of the grid [USD/kWh] from a
    ``twin.spec.facility.Tariff`` (its time-of-use period at the local hour, day type and month)."""
    local_h, weekday, month = _local_hours(start_s, n_minutes, time_zone, step_s)
    hour = np.floor(local_h).astype(int)
    table = {}
    out = np.empty(n_minutes)
    for i in range(n_minutes):
        key = (int(hour[i]), bool(weekday[i]), int(month[i]))
        if key not in table:
            table[key] = tariff.price_usd_kwh(hour=key[0], weekday=key[1], month=key[2])
        out[i] = table[key]
    return out


def vpd_targets(recipe, *, day_at_start: float, cycle_start_s: float, start_s: int, n_minutes: int,
                time_zone: str, lights_on_local_h: float = LIGHTS_ON_LOCAL_H,
                step_s: int = MINUTE_S) -> tuple[Array, list[str]]:
    """The recipe's VPD target of every minute [kPa] and the stage name of every minute.

    The day of the cycle at time t is ``(day_at_start + (t - cycle_start_s)/86400) mod
    cycle_days`` (how ``twin.control.recipe_runtime`` counts it, with ``cycle_start_s`` the start
    of the zone's run); the stage is ``recipe.stage_at(day)``; the day target applies while the
    light period is on (``photoperiod_h`` hours from ``lights_on_local_h`` local time), the night
    target otherwise. ``step_s``: a coarser grid (the value at each step's start)."""
    t = start_s + step_s * np.arange(n_minutes, dtype=np.int64)
    day = np.mod(day_at_start + (t - cycle_start_s) / 86_400.0, recipe.cycle_days)
    local_h, _, _ = _local_hours(start_s, n_minutes, time_zone, step_s)
    ends = np.cumsum([s.duration_days for s in recipe.stages])
    k = np.minimum(np.searchsorted(ends, day, side="right"), len(recipe.stages) - 1)
    vday = np.array([s.vpd_day_kpa for s in recipe.stages])[k]
    vnight = np.array([s.vpd_night_kpa for s in recipe.stages])[k]
    photo = np.array([s.photoperiod_h for s in recipe.stages])[k]
    is_day = np.mod(local_h - lights_on_local_h, 24.0) < photo
    names = [recipe.stages[int(j)].name for j in k]
    return np.where(is_day, vday, vnight), names


# ---------------------------------------------------------------------------- zone series


@dataclass
class ZoneSeries:
    """One zone's minute series over the window (NaN: no data that minute).

    Attributes
    ----------
    zone : str
        Zone key.
    floor_area_m2 : float
        Floor area [m²].
    start_s : int
        Start of the first minute [UTC epoch s]; every array has ``n_minutes`` entries.
    air_t_c, rh_pct : ndarray
        Minute mean of the air temperature [°C] and RH [%] (mean over the zone's stations).
    power_w : dict of str to ndarray
        Minute mean power per CT point [W].
    circuits : dict of str to dict
        Per CT point ``{class: share}`` (``twin.sensors.truth.ct_circuits``).
    flow_l_min : ndarray or None
        Minute mean of the summed flow meters [L/min].
    present : ndarray of bool
        Minutes with any sample of the zone.
    vpd_target_kpa : ndarray or None
        Recipe VPD target per minute [kPa]; None for a zone without a recipe.
    price_usd_kwh : ndarray or None
        Tariff price per minute [USD/kWh]; None when the tariff is unknown.
    water_usd_m3 : float or None
        Water price [USD/m³].
    alarms : int
        Alarm episodes of the zone that started in the window.
    step_s : int
        Grid step [s]: 60 (minutes, the default) or a rollup's (900, 3600); every array then has
        one entry per step (module docstring).
    """

    zone: str
    floor_area_m2: float
    start_s: int
    air_t_c: Array
    rh_pct: Array
    power_w: dict[str, Array] = field(default_factory=dict)
    circuits: dict[str, dict[str, float]] = field(default_factory=dict)
    flow_l_min: Array | None = None
    present: NDArray[np.bool_] | None = None
    vpd_target_kpa: Array | None = None
    price_usd_kwh: Array | None = None
    water_usd_m3: float | None = None
    alarms: int = 0
    step_s: int = MINUTE_S

    @property
    def n_steps(self) -> int:
        return int(np.asarray(self.air_t_c).size)

    @property
    def n_minutes(self) -> int:
        return self.n_steps * self.step_s // MINUTE_S


def vpd_error(air_t_c: ArrayLike, rh_pct: ArrayLike, target_kpa: ArrayLike) -> Array:
    """VPD_air - target per minute [kPa] (NaN where T or RH is missing or out of the psychrometric
    domain: T in [-40, 60] °C, RH in [0, 100] %)."""
    t = np.asarray(air_t_c, dtype=float)
    rh = np.asarray(rh_pct, dtype=float)
    ok = np.isfinite(t) & np.isfinite(rh) & (t >= -40) & (t <= 60) & (rh >= 0) & (rh <= 100)
    out = np.full(t.shape, np.nan)
    out[ok] = vpd_air_kpa(t[ok], rh[ok], check=False) - np.asarray(target_kpa, dtype=float)[ok]
    return out


def recovery_times(err_kpa: ArrayLike, *, band_kpa: float = VPD_BAND_KPA, min_excursion: int = EXCURSION_MIN,
                   hold: int = RECOVERY_HOLD_MIN) -> tuple[list[int], int]:
    """Recovery times of the excursions in a minute series of VPD errors (see the module docstring).

    Returns ``(times, censored)``: minutes from each recovered excursion's first minute to the
    first minute of ``hold`` consecutive in-band minutes, and the number of excursions not
    recovered before the series ends. NaN minutes are neither in nor out of band: they end an
    out-of-band run and interrupt an in-band hold."""
    e = np.asarray(err_kpa, dtype=float)
    n = e.size
    obs = np.isfinite(e)
    out_b = obs & (np.abs(np.where(obs, e, 0.0)) > band_kpa)
    in_b = obs & ~out_b
    # start index of a run of `hold` in-band minutes at each i: in-band run length from i forward
    run_in = np.zeros(n + 1, dtype=np.int64)
    for i in range(n - 1, -1, -1):
        run_in[i] = run_in[i + 1] + 1 if in_b[i] else 0
    times: list[int] = []
    censored = 0
    i = 0
    while i < n:
        if not out_b[i]:
            i += 1
            continue
        j = i
        while j < n and out_b[j]:
            j += 1
        if j - i < min_excursion:
            i = j
            continue
        k = j
        while k < n and run_in[k] < hold:
            k += 1
        if k >= n:
            censored += 1
            break
        times.append(int(k - i))
        i = k
    return times, censored


def _fill_energy_kwh(p_w: Array, step_s: int = MINUTE_S) -> tuple[Array, bool]:
    """Per-step energy [kWh] with gaps filled by the mean of the observed steps."""
    p = np.asarray(p_w, dtype=float)
    ok = np.isfinite(p)
    if not ok.any():
        return np.zeros(p.shape), False
    filled = np.where(ok, p, float(np.mean(p[ok])))
    return filled * (step_s / 3.6e6), True  # W × step_s s / (3.6e6 J/kWh)


def zone_kpis(z: ZoneSeries) -> dict:
    """The KPIs of one zone (absolute sums as well as per-m² values, so zones can be pooled).
    Counts (``minutes``, ``minutes_with_data``, ``vpd_minutes``, ...) are minutes whatever the
    grid step; on a coarser grid each step counts ``step_s / 60`` minutes."""
    n_steps = z.n_steps
    step = int(z.step_s)
    w = step / MINUTE_S  # minutes per step
    n = n_steps * step // MINUTE_S
    area = float(z.floor_area_m2)
    present = np.asarray(z.present if z.present is not None else np.isfinite(z.air_t_c), dtype=bool)
    hvac_kwh = 0.0
    all_kwh = 0.0
    shared = False
    metered = False
    by_class: dict[str, float] = {}
    minute_kwh = np.zeros(n_steps)
    for name, p in z.power_w.items():
        e, ok = _fill_energy_kwh(p, step)
        if not ok:
            continue
        metered = True
        minute_kwh += e
        total = float(e.sum())
        all_kwh += total
        share = z.circuits.get(name, {})
        classes = set(share)
        if classes & set(HVAC_CLASSES):
            hvac_kwh += total
            if classes - set(HVAC_CLASSES):
                shared = True
                by_class["shared_panel"] = by_class.get("shared_panel", 0.0) + total
                continue
        for c, s in share.items():
            by_class[c] = by_class.get(c, 0.0) + total * s
    water_l = None
    if z.flow_l_min is not None:
        f = np.asarray(z.flow_l_min, dtype=float)
        if np.isfinite(f).any():
            ok = np.isfinite(f)
            water_l = float(np.where(ok, f, f[ok].mean()).sum()) * w  # L/min × minutes per step
    cost = None
    if z.price_usd_kwh is not None and metered:
        cost = float(np.sum(minute_kwh * np.asarray(z.price_usd_kwh, dtype=float)))
        if water_l is not None and z.water_usd_m3 is not None:
            cost += water_l / 1000.0 * z.water_usd_m3
    err = None
    if z.vpd_target_kpa is not None:
        err = vpd_error(z.air_t_c, z.rh_pct, z.vpd_target_kpa)
    classified = metered and all(name in z.circuits for name in z.power_w)
    out: dict = {
        "zone": z.zone, "floor_area_m2": area, "minutes": n, "minutes_with_data": int(round(present.sum() * w)),
        "downtime": float(1.0 - present.mean()) if n else None, "step_s": step,
        "metered": metered, "hvac_kwh": hvac_kwh if classified else None, "energy_kwh": all_kwh if metered else None,
        "energy_by_class_kwh": by_class, "hvac_includes_shared_panel": shared,
        "hvac_kwh_m2": hvac_kwh / area if classified else None,
        "energy_kwh_m2": all_kwh / area if metered else None,
        "energy_cost_usd": cost, "energy_cost_usd_m2": None if cost is None else cost / area,
        "water_l": water_l, "water_l_m2": None if water_l is None else water_l / area,
        "alarms": int(z.alarms),
        "alarms_per_zone_month": z.alarms / (n / 1440.0 / 30.0) if n else None,
    }
    if err is not None and np.isfinite(err).any():
        e = err[np.isfinite(err)]
        if step == MINUTE_S:
            times, cens = recovery_times(err)
            rec = {"recovery_min": float(np.median(times)) if times else None, "recovery_times_min": times,
                   "recovery_censored": cens, "excursions": len(times) + cens}
        else:  # the recovery rule counts minutes: not on a coarser grid
            rec = {"recovery_min": None, "recovery_times_min": [], "recovery_censored": None, "excursions": None}
        out.update(vpd_sigma_kpa=float(np.std(e)), vpd_in_band=float(np.mean(np.abs(e) <= VPD_BAND_KPA)),
                   vpd_minutes=int(round(e.size * w)), vpd_sq_sum=float(np.sum(e * e)) * w,
                   vpd_sum=float(np.sum(e)) * w,
                   vpd_in_band_minutes=int(round(np.sum(np.abs(e) <= VPD_BAND_KPA) * w)), **rec)
    else:
        out.update(vpd_sigma_kpa=None, vpd_in_band=None, vpd_minutes=0, vpd_sq_sum=0.0, vpd_sum=0.0,
                   vpd_in_band_minutes=0, recovery_min=None, recovery_times_min=[],
                   recovery_censored=0 if step == MINUTE_S else None, excursions=0 if step == MINUTE_S else None)
    return out


def hour_of_day_profile(values: ArrayLike, *, start_s: int, time_zone: str) -> Array:
    """Median of a minute series per local hour of day (24 values, NaN for an hour without data)."""
    v = np.asarray(values, dtype=float)
    local_h, _, _ = _local_hours(start_s, v.size, time_zone)
    h = np.floor(local_h).astype(int) % 24
    out = np.full(24, np.nan)
    for k in range(24):
        sel = v[(h == k) & np.isfinite(v)]
        if sel.size:
            out[k] = float(np.median(sel))
    return out


# ------------------------------------------------------------------------------ site KPIs


@dataclass(frozen=True)
class SiteInfo:
    """What peer grouping and normalisation need to know of a site."""

    facility_id: str
    kind: str                 #: greenhouse | indoor | vertical_farm
    climate_zone: str         #: IECC / ASHRAE 169 zone, e.g. "3B"
    crop: str | None          #: main crop (most floor area)
    hdd: float | None = None  #: normal heating degree days of the window [K·day]
    cdd: float | None = None  #: normal cooling degree days of the window [K·day]


def site_kpis(info: SiteInfo, zones: Sequence[Mapping]) -> dict:
    """Pool the zone KPIs of one site (sums over zones divided by the summed area; VPD statistics
    over all recipe zone-minutes; recovery median over all excursions)."""
    area = sum(z["floor_area_m2"] for z in zones)
    metered = [z for z in zones if z["metered"]]
    notes = ["energy_per_gram: no yield proxy is stored yet (no harvest or weight data), so it is null"]
    out: dict = {"facility_id": info.facility_id, "kind": info.kind, "climate_zone": info.climate_zone,
                 "crop": info.crop, "zones": len(zones), "floor_area_m2": area, "hdd": info.hdd, "cdd": info.cdd,
                 "energy_per_gram": None}
    m_area = sum(z["floor_area_m2"] for z in metered)
    if metered:
        out["energy_kwh_m2"] = sum(z["energy_kwh"] for z in metered) / m_area
        classified = [z for z in metered if z["hvac_kwh"] is not None]
        if classified:
            out["hvac_kwh_m2"] = (sum(z["hvac_kwh"] for z in classified)
                                  / sum(z["floor_area_m2"] for z in classified))
        else:
            out["hvac_kwh_m2"] = None
            notes.append("hvac_kwh_m2: which CT clamp meters which equipment class is unknown (no facility "
                         "spec stored), so HVAC energy cannot be split from the total")
        out["hvac_includes_shared_panel"] = any(z["hvac_includes_shared_panel"] for z in metered)
        dd = None if info.hdd is None or info.cdd is None else info.hdd + info.cdd
        out["hvac_kwh_m2_per_1000dd"] = (out["hvac_kwh_m2"] / dd * 1000.0
                                         if dd and dd > 0 and out["hvac_kwh_m2"] is not None else None)
        if dd is not None and not dd > 0:
            notes.append("hvac_kwh_m2_per_1000dd: the window has no degree days, nothing to normalise by")
        if len(metered) < len(zones):
            notes.append(f"energy: {len(zones) - len(metered)} zone(s) without CT data are left out")
    else:
        out.update(hvac_kwh_m2=None, energy_kwh_m2=None, hvac_kwh_m2_per_1000dd=None, hvac_includes_shared_panel=False)
        notes.append("energy: no CT clamp (power) data in the window")
    if info.hdd is None:
        notes.append("degree days: the site has no weather station with climate normals")
    costed = [z for z in zones if z["energy_cost_usd"] is not None]
    out["energy_cost_usd_m2"] = (sum(z["energy_cost_usd"] for z in costed) / sum(z["floor_area_m2"] for z in costed)
                                 if costed else None)
    if metered and not costed:
        notes.append("energy_cost_usd_m2: the site's tariff is unknown (no facility spec stored)")
    watered = [z for z in zones if z["water_l"] is not None]
    out["water_l_m2"] = (sum(z["water_l"] for z in watered) / sum(z["floor_area_m2"] for z in watered)
                         if watered else None)
    n_v = sum(z["vpd_minutes"] for z in zones)
    if n_v:
        mean = sum(z["vpd_sum"] for z in zones) / n_v
        out["vpd_sigma_kpa"] = math.sqrt(max(sum(z["vpd_sq_sum"] for z in zones) / n_v - mean * mean, 0.0))
        out["vpd_in_band"] = sum(z["vpd_in_band_minutes"] for z in zones) / n_v
    else:
        out["vpd_sigma_kpa"] = out["vpd_in_band"] = None
        notes.append("VPD: no recipe zone with air T and RH data in the window (or no recipe known)")
    times = [t for z in zones for t in z["recovery_times_min"]]
    coarse = sorted({int(z.get("step_s", MINUTE_S)) for z in zones} - {MINUTE_S})
    if coarse:
        out["recovery_min"] = out["excursions"] = out["recovery_censored"] = None
        notes.append(f"recovery_min: needs minute data; this window is read from {coarse[0] // 60}-minute rollup "
                     "means, on which the recovery rule is not defined (shorten the window to at most "
                     "92 days for it)")
        notes.append(f"vpd_sigma_kpa, vpd_in_band: from {coarse[0] // 60}-minute means (ripple inside a "
                     "step is averaged out: sigma lower, in-band share higher than on minutes)")
    else:
        out["recovery_min"] = float(np.median(times)) if times else None
        out["excursions"] = sum(z["excursions"] for z in zones)
        out["recovery_censored"] = sum(z["recovery_censored"] for z in zones)
    minutes = sum(z["minutes"] for z in zones)
    out["alarms"] = sum(z["alarms"] for z in zones)
    out["alarms_per_zone_month"] = out["alarms"] / (minutes / 1440.0 / 30.0) if minutes else None
    out["downtime"] = 1.0 - sum(z["minutes_with_data"] for z in zones) / minutes if minutes else None
    out["notes"] = notes
    return out


# ------------------------------------------------------------------------ peers and ranking


@dataclass(frozen=True)
class KpiSpec:
    """A ranked KPI: its key, label, unit and direction."""

    key: str
    label: str
    unit: str
    lower_is_better: bool = True


#: The KPIs the ranking compares, in the order explanations list ties.
KPI_SPECS: tuple[KpiSpec, ...] = (
    KpiSpec("hvac_kwh_m2_per_1000dd", "HVAC energy", "kWh/m² per 1000 degree days"),
    KpiSpec("energy_cost_usd_m2", "energy cost", "USD/m²"),
    KpiSpec("water_l_m2", "water use", "L/m²"),
    KpiSpec("vpd_sigma_kpa", "VPD σ", "kPa"),
    KpiSpec("vpd_in_band", "VPD time in band", "fraction", lower_is_better=False),
    KpiSpec("recovery_min", "VPD recovery time", "min"),
    KpiSpec("alarms_per_zone_month", "alarms", "per zone-month"),
    KpiSpec("downtime", "downtime", "fraction"),
)

MIN_GROUP_MEMBERS = 2
"""A peer group is used when it has at least this many sites, the site itself included (so at
least one peer); otherwise the next coarser level is tried."""


def kind_class(kind: str) -> str:
    """``greenhouse`` or ``indoor`` (vertical farms are indoor rooms)."""
    return "greenhouse" if kind == "greenhouse" else "indoor"


#: Peer-group levels, finest first: (name, key function of a SiteInfo).
PEER_LEVELS = (
    ("climate zone, facility type and crop", lambda s: (s.climate_zone, kind_class(s.kind), s.crop)),
    ("facility type and crop", lambda s: (kind_class(s.kind), s.crop)),
    ("facility type", lambda s: (kind_class(s.kind),)),
    ("whole fleet", lambda s: ()),
)


@dataclass(frozen=True)
class PeerGroup:
    """The peers a site is compared with, and at which level the group was found."""

    level: str
    key: tuple
    peers: tuple[str, ...]


def peer_groups(sites: Sequence[SiteInfo], *, min_members: int = MIN_GROUP_MEMBERS) -> dict[str, PeerGroup]:
    """Each site's peer group: the finest level of :data:`PEER_LEVELS` (same climate zone, facility
    type and crop; then type and crop; then type; then the fleet) at which its group has at least
    ``min_members`` sites. A fleet of one site gets no peers."""
    out = {}
    for s in sites:
        for name, key in PEER_LEVELS:
            k = key(s)
            members = [o.facility_id for o in sites if key(o) == k]
            if len(members) >= min_members or name == "whole fleet":
                out[s.facility_id] = PeerGroup(name, k, tuple(m for m in members if m != s.facility_id))
                break
    return out


@dataclass(frozen=True)
class Comparison:
    """One KPI of one site against its peer median."""

    kpi: str
    label: str
    unit: str
    value: float
    peer_median: float
    peers: tuple[str, ...]
    gap: float      #: relative gap, positive = worse than the peers [-] (inf when the median is 0)
    worse: bool


def _fmt(v: float) -> str:
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:,.0f}"


def rank_sites(kpis: Mapping[str, Mapping], infos: Sequence[SiteInfo], *, threshold: float = 0.10,
               min_members: int = MIN_GROUP_MEMBERS) -> list[dict]:
    """Rank the sites against their peers and say why each is behind.

    For every KPI of :data:`KPI_SPECS` that the site and at least one peer have, the gap is
    ``(value - peer median) / |peer median|`` signed so that positive is worse (for time in band,
    ``(median - value) / |median|``); a zero median gives ±inf (or 0 when the value is also 0).
    A site's **score** is the mean of its gaps clipped to [-1, 1] (100 % worse counts as much as any
    larger gap); sites are ranked by score, best (lowest) first, sites without any comparison last. **Reasons** are the KPIs at least
    ``threshold`` (10 %) worse than the peer median, largest gap first, each as a sentence naming
    the KPI, the value, the peer median, the gap and the peers."""
    groups = peer_groups(infos, min_members=min_members)
    rows = []
    for s in infos:
        g = groups[s.facility_id]
        mine = kpis[s.facility_id]
        comps: list[Comparison] = []
        for spec in KPI_SPECS:
            v = mine.get(spec.key)
            pv = [kpis[p].get(spec.key) for p in g.peers]
            pv = [x for x in pv if x is not None and math.isfinite(x)]
            if v is None or not math.isfinite(v) or not pv:
                continue
            med = float(np.median(pv))
            diff = (v - med) if spec.lower_is_better else (med - v)
            gap = diff / abs(med) if med != 0 else (0.0 if diff == 0 else math.copysign(math.inf, diff))
            used = tuple(p for p in g.peers if kpis[p].get(spec.key) is not None)
            comps.append(Comparison(spec.key, spec.label, spec.unit, float(v), med, used, gap, gap >= threshold))
        score = float(np.mean([max(-1.0, min(1.0, c.gap)) for c in comps])) if comps else None
        worse = sorted((c for c in comps if c.worse), key=lambda c: -c.gap)
        reasons = []
        for c in worse:
            pct = "above" if c.gap > 0 and KPI_BY_KEY[c.kpi].lower_is_better else "below"
            how = f"{c.gap * 100:.0f} % {pct}" if math.isfinite(c.gap) else pct
            reasons.append(f"{s.facility_id}: {c.label} {_fmt(c.value)} {c.unit} is {how} its peer median "
                           f"{_fmt(c.peer_median)} ({len(c.peers)} peer{'s' if len(c.peers) != 1 else ''} "
                           f"by {g.level}: {', '.join(c.peers)})")
        rows.append({"facility_id": s.facility_id, "score": score, "peer_group": {
            "level": g.level, "key": list(g.key), "peers": list(g.peers)},
            "comparisons": [{"kpi": c.kpi, "label": c.label, "unit": c.unit, "value": c.value,
                             "peer_median": c.peer_median, "gap": c.gap if math.isfinite(c.gap) else None,
                             "gap_infinite": not math.isfinite(c.gap), "worse": c.worse,
                             "peers": list(c.peers)} for c in comps],
            "behind_on": [c.kpi for c in worse], "reasons": reasons})
    rows.sort(key=lambda r: (r["score"] if r["score"] is not None else math.inf, r["facility_id"]))
    for i, r in enumerate(rows, 1):
        r["rank"] = i
    return rows


KPI_BY_KEY = {k.key: k for k in KPI_SPECS}
