"""Live KPIs of a facility since a time, and the band a what-if predicted for them.

Used by :func:`backend.workflow.check_drift` after a deployment.

KPIs, from the stored 1-minute rollups (``rollup_1m``) of the facility's points:

- ``t_mean_c``: mean air temperature [°C] over every sample of the points whose quantity is
  one of :data:`T_QUANTITIES` (``Σ vsum / Σ n``);
- ``rh_mean_pct``: mean relative humidity [%] likewise (:data:`RH_QUANTITIES`);
- ``vpd_std_kpa``: standard deviation over the minutes of the facility's air VPD [kPa], each
  minute's VPD from that minute's zone-mean T and RH by the paper's eq. (eq:vpd),
  :math:`VPD = e_s(T)(1 - RH/100)`, :math:`e_s` of :func:`twin.psychro.saturation_vapour_pressure_kpa`
  (Alduchov & Eskridge 1996), minutes with both T and RH in a zone only, then averaged over zones.

The what-if's result carries the predicted band as ``result["band"] = {kpi: [low, high]}`` with
the KPI names above (any subset); a KPI the run did not predict is not checked.
"""

from __future__ import annotations

import math

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from twin.psychro import saturation_vapour_pressure_kpa

T_QUANTITIES = ("air_t", "air_temperature")
"""``points.quantity`` values of air-temperature points [°C]."""
RH_QUANTITIES = ("air_rh", "air_relative_humidity", "relative_humidity")
"""``points.quantity`` values of relative-humidity points [%]."""
KPIS = ("t_mean_c", "rh_mean_pct", "vpd_std_kpa")



def predicted_band(result: dict) -> dict[str, tuple[float, float]]:
    """``{kpi: (low, high)}`` of a what-if result's ``band`` (KPIs of :data:`KPIS` only)."""
    band = result.get("band") if isinstance(result, dict) else None
    out: dict[str, tuple[float, float]] = {}
    if not isinstance(band, dict):
        return out
    for k in KPIS:
        v = band.get(k)
        if isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v) \
                and all(math.isfinite(x) for x in v) and v[0] <= v[1]:
            out[k] = (float(v[0]), float(v[1]))
    return out


def live_kpis(session: Session, facility_id: str, *, start_ns: int, end_ns: int | None = None) -> dict:
    """The KPIs (module docstring) of the rollup minutes ``start_ns <= bucket < end_ns``; a KPI
    without data is None; ``minutes`` counts the minutes with T and RH."""
    where = "z.facility_id = :f AND r.bucket >= to_timestamp(:a / 1e9)" + (
        " AND r.bucket < to_timestamp(:b / 1e9)" if end_ns is not None else "")
    params = {"f": facility_id, "a": int(start_ns), "b": None if end_ns is None else int(end_ns),
              "tq": list(T_QUANTITIES), "hq": list(RH_QUANTITIES)}
    rows = session.execute(sa.text(
        "SELECT z.id AS zone, r.bucket AS bucket, "
        "sum(r.vsum) FILTER (WHERE p.quantity = ANY(:tq)) AS tsum, sum(r.n::float8) FILTER (WHERE p.quantity = ANY(:tq)) AS tn, "
        "sum(r.vsum) FILTER (WHERE p.quantity = ANY(:hq)) AS hsum, sum(r.n::float8) FILTER (WHERE p.quantity = ANY(:hq)) AS hn "
        "FROM rollup_1m r JOIN points p ON p.id = r.point_id JOIN zones z ON z.id = p.zone_id "
        f"WHERE {where} AND (p.quantity = ANY(:tq) OR p.quantity = ANY(:hq)) GROUP BY z.id, r.bucket "
        "ORDER BY z.id, r.bucket"), params).all()
    tsum = sum(r.tsum or 0.0 for r in rows)
    tn = sum(r.tn or 0 for r in rows)
    hsum = sum(r.hsum or 0.0 for r in rows)
    hn = sum(r.hn or 0 for r in rows)
    by_zone: dict[int, list[float]] = {}
    for r in rows:
        if r.tn and r.hn:
            t, h = r.tsum / r.tn, r.hsum / r.hn
            vpd = float(saturation_vapour_pressure_kpa(t, check=False) * (1.0 - h / 100.0))
            by_zone.setdefault(r.zone, []).append(vpd)
    stds = [float(np.std(v)) for v in by_zone.values() if len(v) >= 2]
    return {"t_mean_c": tsum / tn if tn else None, "rh_mean_pct": hsum / hn if hn else None,
            "vpd_std_kpa": float(np.mean(stds)) if stds else None,
            "minutes": sum(len(v) for v in by_zone.values())}
