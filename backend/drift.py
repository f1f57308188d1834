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

- ``vpd_mean_kpa``: mean of those minute VPDs [kPa].

The predicted band of each KPI comes from the what-if run's result (``backend.whatif`` stores
:meth:`twin.whatif.WhatIfResult.to_dict`): ``metrics.<kpi>.proposed.{lo, hi}`` for the KPIs
the twin reports (``rh_mean_pct``, ``vpd_mean_kpa``), or an explicit ``band = {kpi: [lo, hi]}``
(any KPI above). The twin's ``vpd_sigma_kpa`` is the σ of VPD *minus its target*, which the
stored telemetry cannot reproduce without the lighting schedule, so ``vpd_std_kpa`` (σ of VPD
itself) is compared only with an explicit band. Each band is widened by :data:`TOLERANCE`, the
disagreement between a calibrated twin and the facility that is not drift (a point band without
an ensemble would otherwise flag every value).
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
KPIS = ("t_mean_c", "rh_mean_pct", "vpd_mean_kpa", "vpd_std_kpa")
TOLERANCE = {"t_mean_c": 0.5, "rh_mean_pct": 3.0, "vpd_mean_kpa": 0.1, "vpd_std_kpa": 0.05}
"""Half-widths added to each predicted band [°C, %, kPa, kPa]: chosen defaults (of the order of
climate-station sensor accuracy, ``twin.spec.sensors``: 0.1 °C, 1.5 % RH, widened for twin
error), not measured; a calibration's held-out RMSE would be the better width where known."""



def predicted_band(result: dict) -> dict[str, tuple[float, float]]:
    """``{kpi: (low, high)}`` predicted by a what-if result, widened by :data:`TOLERANCE`."""
    if not isinstance(result, dict):
        return {}
    raw: dict[str, object] = {}
    metrics = result.get("metrics")
    if isinstance(metrics, dict):
        for k in ("rh_mean_pct", "vpd_mean_kpa"):
            arm = (metrics.get(k) or {}).get("proposed") if isinstance(metrics.get(k), dict) else None
            if isinstance(arm, dict):
                raw[k] = [arm.get("lo"), arm.get("hi")]
    band = result.get("band")
    if isinstance(band, dict):
        raw.update({k: v for k, v in band.items() if k in KPIS})
    out: dict[str, tuple[float, float]] = {}
    for k, v in raw.items():
        if isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v) \
                and all(math.isfinite(x) for x in v) and v[0] <= v[1]:
            out[k] = (float(v[0]) - TOLERANCE[k], float(v[1]) + TOLERANCE[k])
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
    allv = [x for v in by_zone.values() for x in v]
    return {"t_mean_c": tsum / tn if tn else None, "rh_mean_pct": hsum / hn if hn else None,
            "vpd_mean_kpa": float(np.mean(allv)) if allv else None,
            "vpd_std_kpa": float(np.mean(stds)) if stds else None,
            "minutes": sum(len(v) for v in by_zone.values())}


# ------------------------------------------------------------------------------- alarms

UNITS = {"t_mean_c": "°C", "rh_mean_pct": "%", "vpd_mean_kpa": "kPa", "vpd_std_kpa": "kPa"}
_SEV_RANK = {"warning": 0, "critical": 1}


def drift_severity(live: float, lo: float, hi: float) -> str:
    """``critical`` when the live value lies beyond the (widened) band by more than the band's
    own width, else ``warning``: a KPI a whole band-width off is not twin error any more."""
    off = lo - live if live < lo else live - hi
    return "critical" if off > hi - lo else "warning"


def store_drift_alarms(session: Session, *, proposal_id: int, facility_id: str, whatif_id: int, since_ns: int,
                       checked_ns: int, outside: list[dict]) -> list[tuple[str, int]]:
    """Store one ``source = 'drift'`` alarm per KPI in ``outside`` (``{kpi, live, band}``) of
    the deployed proposal, in the caller's transaction; returns ``(event, alarm id)`` to publish.

    Repeat suppression: one alarm per (proposal, KPI) (the partial unique index
    ``uq_alarms_drift``). A later check that finds the same KPI outside again folds into it:
    ``repeat_count`` + 1, ``evidence.latest`` the newest check, the worse severity; it is
    published again (``extended``) only when its severity rose. The first finding is published
    as ``raised``. Facility-level: ``zone_id`` is NULL (migration ``0012``)."""
    from sqlalchemy.dialects.postgresql import insert

    from .db.models_alarms import DRIFT_CATEGORY, Alarm

    out: list[tuple[str, int]] = []
    for o in outside:
        kpi, live, (lo, hi) = o["kpi"], float(o["live"]), o["band"]
        side = "low" if live < lo else "high"
        sev = drift_severity(live, lo, hi)
        unit = UNITS.get(kpi, "")
        window = {"start_ns": int(since_ns), "end_ns": int(checked_ns)}
        ev = {"proposal_id": proposal_id, "whatif_id": whatif_id, "kpi": kpi, "unit": unit,
              "predicted_band": [lo, hi], "live": live, "limit_crossed": side, "window": window,
              "rollback": {"proposal_id": proposal_id, "api": f"POST /api/v1/proposals/{proposal_id}/rollback",
                           "cli": f"canopy approval rollback {proposal_id} --reason TEXT"}}
        text = (f"{kpi} {live:.3g} {unit} since proposal {proposal_id} was deployed is "
                f"{'below' if side == 'low' else 'above'} the what-if's predicted band [{lo:.3g}, {hi:.3g}] {unit}; "
                f"the approver may roll it back")
        row = session.execute(
            insert(Alarm).values(source="drift", facility_id=facility_id, zone_id=None, proposal_id=proposal_id,
                                 kpi=kpi, category=DRIFT_CATEGORY, severity=sev, limit_crossed=side,
                                 start_ns=int(checked_ns), state="active", explanation=text, evidence=ev)
            .on_conflict_do_nothing(index_elements=["proposal_id", "kpi"],
                                    index_where=sa.text("source = 'drift'"))
            .returning(Alarm.id)).scalar()
        if row is not None:
            out.append(("raised", row))
            continue
        a = session.execute(sa.select(Alarm).where(Alarm.source == "drift", Alarm.proposal_id == proposal_id,
                                                   Alarm.kpi == kpi).with_for_update()).scalars().one()
        rose = _SEV_RANK[sev] > _SEV_RANK[a.severity]
        a.repeat_count += 1
        a.evidence = {**a.evidence, "latest": {"live": live, "predicted_band": [lo, hi], "window": window,
                                               "severity": sev, "whatif_id": whatif_id}}
        if rose:
            a.severity = sev
            out.append(("extended", a.id))
    session.flush()
    return out


def clear_drift_alarms(session: Session, proposal_id: int, *, now_ns: int) -> list[int]:
    """End the active drift alarms of a proposal (it was rolled back); returns their ids."""
    from .db.models_alarms import Alarm

    ids = []
    for a in session.execute(sa.select(Alarm).where(Alarm.source == "drift", Alarm.proposal_id == proposal_id,
                                                    Alarm.state == "active").with_for_update()).scalars():
        a.end_ns, a.state = max(int(now_ns), a.start_ns + 1), "cleared"
        ids.append(a.id)
    session.flush()
    return ids
