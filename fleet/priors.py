"""Fleet priors for onboarding a new facility (paper Sec. V-C: a new site starts from what the
fleet has learned instead of from scratch).

Three priors, each a pure aggregation (the backend gathers the inputs):

* **PID gains by equipment model** (:func:`pid_records`, :func:`aggregate_pid`): the relay
  auto-tuning the twin runs (:func:`twin.control.relay.tune_loops`) on every zone of the fleet's
  facility specs; each tuned loop is attributed to the equipment model that drives it in that
  zone (:func:`loop_equipment`: the unit with the largest rated capacity for the loop, named by
  its template in ``datasets/facilities/equipment-templates.toml``, else its ``model`` text);
  per model and loop the median, quartiles and range of Kp, Ti, Td over the zones. Loops whose
  relay experiment was not accepted (fallback gains) are counted but not aggregated: a
  fallback is a default, not something the fleet learned.
* **VPD trajectories per crop and stage** (:func:`vpd_prior`): from stored zone-days, the best
  ones (:func:`select_best_days`) give the hour-of-day VPD profile.
* **Seasonal templates per climate zone** (:func:`seasonal_template`): monthly normal outdoor T,
  RH and degree days of the zone's stations, and the fleet's stored HVAC energy per m² and day by
  month.

Where the inputs cannot supply a prior the result says so (``available: false`` and a
``reason``) instead of inventing numbers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from fleet.benchmark import (CDD_BASE_C, HDD_BASE_C, erbs_monthly_degree_days, monthly_outdoor_rh_pct)

__all__ = ["LOOPS", "MIN_COVERAGE", "TOP_FRACTION", "aggregate_pid", "loop_equipment", "pid_records",
           "seasonal_template", "select_best_days", "vpd_prior"]

LOOPS = ("heat", "cool", "dehum", "hum")
MIN_COVERAGE = 0.8
"""Least fraction of a zone-day's minutes with VPD data for the day to be a candidate [-]: a day
with long gaps has an hour-of-day profile with holes."""
TOP_FRACTION = 0.25
"""Share of a crop-stage's candidate zone-days kept as its best (the top quartile, at least one)."""


def _capacity(eq, loop: str) -> float:
    t = eq.type
    count = getattr(eq, "count", 1) or 1
    if loop == "cool":
        return count * float(getattr(eq, "rated_cooling_capacity_w", 0.0) or 0.0)
    if loop == "heat":
        if t == "boiler_pipe_heating":
            return count * float(eq.capacity_w)
        return count * float(getattr(eq, "rated_heating_capacity_w", 0.0) or 0.0)
    if loop == "dehum":
        return count * float(eq.capacity_l_day) if t == "dehumidifier" else 0.0
    if loop == "hum":
        return count * float(eq.capacity_kg_h) if t == "humidifier" else 0.0
    raise ValueError(f"loop: expected one of {LOOPS}, found {loop!r}")


def equipment_model(eq) -> str:
    """The name a prior is keyed by: the equipment's template, else its model text, else its type."""
    return eq.template or eq.model or eq.type


def loop_equipment(zone) -> dict[str, str]:
    """Per loop, the equipment model that drives it in ``zone`` (a ``twin.spec.Zone``): the unit
    with the largest rated capacity for the loop (cooling W, heating W, L/day, kg/h)."""
    out = {}
    for loop in LOOPS:
        best = max(((_capacity(e, loop), equipment_model(e)) for e in zone.equipment), default=(0.0, ""))
        if best[0] > 0:
            out[loop] = best[1]
    return out


def pid_records(facility, gains) -> list[dict]:
    """One record per zone and loop that has an actuator: facility, zone, loop, equipment model,
    Kp, Ti [s], Td [s], Tu [s] and whether the relay experiment was accepted. ``gains`` is the
    :class:`twin.control.relay.LoopGains` of ``facility`` (zones in spec order)."""
    out = []
    for j, z in enumerate(facility.zones):
        for loop, model in loop_equipment(z).items():
            tu = float(gains.tu_s[loop][j]) if loop in gains.tu_s else math.nan
            out.append({"facility_id": facility.id, "zone": z.id, "loop": loop, "equipment_model": model,
                        "kp": float(gains.kp[loop][j]), "ti_s": float(gains.ti_s[loop][j]),
                        "td_s": float(gains.td_s[loop][j]), "tu_s": None if math.isnan(tu) else tu,
                        "tuned": bool(gains.tuned[loop][j])})
    return out


def _stats(v: Sequence[float]) -> dict:
    a = np.asarray(v, dtype=float)
    q25, med, q75 = np.percentile(a, [25, 50, 75])
    return {"median": float(med), "q25": float(q25), "q75": float(q75), "min": float(a.min()),
            "max": float(a.max())}


def aggregate_pid(records: Sequence[Mapping]) -> dict[str, dict]:
    """Per equipment model and loop: median/quartiles/range of Kp, Ti, Td over the tuned zones,
    the number of zones and facilities, and how many loops fell back to default gains."""
    out: dict[str, dict] = {}
    by: dict[tuple[str, str], list[Mapping]] = {}
    for r in records:
        by.setdefault((r["equipment_model"], r["loop"]), []).append(r)
    for (model, loop), rs in sorted(by.items()):
        tuned = [r for r in rs if r["tuned"]]
        entry = {"zones": len(tuned), "facilities": sorted({r["facility_id"] for r in tuned}),
                 "untuned_zones": len(rs) - len(tuned)}
        if tuned:
            entry.update(available=True, kp=_stats([r["kp"] for r in tuned]),
                         ti_s=_stats([r["ti_s"] for r in tuned]), td_s=_stats([r["td_s"] for r in tuned]))
        else:
            entry.update(available=False, reason=(
                f"none of the {len(rs)} zone loop(s) driven by {model!r} passed the relay experiment "
                "(they run the documented fallback gains), so the fleet has no learned gains for it"))
        out.setdefault(model, {})[loop] = entry
    return out


def select_best_days(days: Sequence[Mapping], *, crop: str, stage: str, min_coverage: float = MIN_COVERAGE,
                     top_fraction: float = TOP_FRACTION) -> tuple[list[Mapping], int]:
    """The best zone-days of ``crop`` in ``stage``: candidates are days entirely in that stage with at
    least ``min_coverage`` of their minutes observed; they are ranked by time in band (highest
    first), then VPD σ (lowest first); the top ``top_fraction`` (at least one) is kept. Returns the
    kept days and the number of candidates."""
    cand = [d for d in days if d["crop"] == crop and d["stage"] == stage and d["coverage"] >= min_coverage
            and d["in_band"] is not None]
    cand.sort(key=lambda d: (-d["in_band"], d["sigma_kpa"], d["facility_id"], d["zone"], d["date"]))
    k = max(1, math.ceil(top_fraction * len(cand))) if cand else 0
    return cand[:k], len(cand)


def vpd_prior(days: Sequence[Mapping], *, crop: str, stage: str) -> dict:
    """The hour-of-day VPD trajectory of ``crop`` in ``stage`` from the fleet's best zone-days.

    ``days``: one record per zone and local day with ``facility_id``, ``zone``, ``date``, ``crop``,
    ``stage``, ``coverage``, ``in_band``, ``sigma_kpa``, ``profile_kpa`` (24 hour-of-day medians of
    VPD) and ``target_kpa`` (24 medians of the recipe target). The prior per hour is the mean of the
    selected days' medians weighted by their time in band (equal weights if all are 0)."""
    known = {(d["crop"], d["stage"]) for d in days}
    if not any(c == crop for c, _ in known):
        crops = sorted({c for c, _ in known})
        return {"crop": crop, "stage": stage, "available": False,
                "reason": f"no stored zone-day of crop {crop!r} (crops with data: {crops})"}
    best, n_cand = select_best_days(days, crop=crop, stage=stage)
    if not best:
        stages = sorted({s for c, s in known if c == crop})
        return {"crop": crop, "stage": stage, "available": False, "candidates": 0,
                "reason": (f"no zone-day of {crop!r} entirely in stage {stage!r} with at least "
                           f"{MIN_COVERAGE:.0%} of its minutes observed (stages with data: {stages})")}
    prof = np.array([d["profile_kpa"] for d in best], dtype=float)
    tgt = np.array([d["target_kpa"] for d in best], dtype=float)
    w = np.array([d["in_band"] for d in best], dtype=float)
    if not w.sum() > 0:
        w = np.ones_like(w)
    ok = np.isfinite(prof)
    wsum = (w[:, None] * ok).sum(axis=0)
    mean = np.where(wsum > 0, (np.where(ok, prof, 0.0) * w[:, None]).sum(axis=0) / np.where(wsum > 0, wsum, 1), np.nan)
    return {"crop": crop, "stage": stage, "available": True, "candidates": n_cand, "selected": len(best),
            "selection": (f"days of this crop and stage with >= {MIN_COVERAGE:.0%} of minutes observed, ranked "
                          f"by VPD time in band then VPD σ; best {TOP_FRACTION:.0%} kept (at least one); "
                          "hourly medians averaged with weights = time in band"),
            "hour_of_day_vpd_kpa": [None if not math.isfinite(x) else float(x) for x in mean],
            "hour_of_day_target_kpa": [None if not np.isfinite(tgt[:, h]).any() else float(np.nanmedian(tgt[:, h]))
                                       for h in range(24)],
            "days": [{"facility_id": d["facility_id"], "zone": d["zone"], "date": d["date"],
                      "in_band": d["in_band"], "sigma_kpa": d["sigma_kpa"]} for d in best]}


def seasonal_template(climate_zone: str, stations: Mapping[str, object], energy: Sequence[Mapping]) -> dict:
    """Monthly template of an IECC climate zone.

    ``stations``: station id -> ``twin.weather.normals.Normals`` of the zone's facilities. Per month
    the mean over stations of the normal mean temperature [°C] ((T_max + T_min)/2), RH [%]
    (:func:`fleet.benchmark.monthly_outdoor_rh_pct`) and Erbs HDD/CDD at 18.3 °C [K·day].
    ``energy``: records ``{"facility_id", "month" (1-12), "hvac_kwh_m2_day"}`` from stored data; the
    fleet's mean per month (months without data: null and listed in ``months_without_data``)."""
    months = []
    days_in = [31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31]
    rows = []
    for n in stations.values():
        tm = (np.asarray(n.t_max_c) + np.asarray(n.t_min_c)) / 2.0
        sig = float(np.std(tm))
        rh = monthly_outdoor_rh_pct(tm, n.dewpoint_c)
        hdd = [erbs_monthly_degree_days(float(tm[m]), sigma_yr_c=sig, n_days=days_in[m], base_c=HDD_BASE_C,
                                        kind="heating") for m in range(12)]
        cdd = [erbs_monthly_degree_days(float(tm[m]), sigma_yr_c=sig, n_days=days_in[m], base_c=CDD_BASE_C,
                                        kind="cooling") for m in range(12)]
        rows.append((tm, rh, np.array(hdd), np.array(cdd)))
    missing = []
    for m in range(12):
        e = [r["hvac_kwh_m2_day"] for r in energy if r["month"] == m + 1 and r["hvac_kwh_m2_day"] is not None]
        if not e:
            missing.append(m + 1)
        months.append({
            "month": m + 1,
            "outdoor_t_c": float(np.mean([r[0][m] for r in rows])) if rows else None,
            "outdoor_rh_pct": float(np.mean([r[1][m] for r in rows])) if rows else None,
            "hdd": float(np.mean([r[2][m] for r in rows])) if rows else None,
            "cdd": float(np.mean([r[3][m] for r in rows])) if rows else None,
            "hvac_kwh_m2_day": float(np.mean(e)) if e else None,
            "energy_facilities": len({r["facility_id"] for r in energy if r["month"] == m + 1}),
        })
    return {"climate_zone": climate_zone, "stations": sorted(stations), "months": months,
            "months_without_data": missing,
            "degree_day_base_c": HDD_BASE_C,
            "note": ("outdoor values are climate normals of the zone's stations (datasets/climate/normals.csv); "
                     "hvac_kwh_m2_day is the fleet's stored HVAC energy per m² and day, mean over facilities; "
                     "a month without stored data is null")}
