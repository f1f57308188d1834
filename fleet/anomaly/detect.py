"""The four L1 detectors (paper, Section IV-A) over one zone's 1-minute grid.

Every detector compares the zone with its **baseline**: ``baseline`` (e.g. the zone's previous
14 days, :class:`ZoneMinutes` of the same points) when given, else the zone's own data (robust
statistics: medians and median absolute deviations, which a fault lasting a minority of the
window does not move much). Each threshold is a multiple of a spread measured on the baseline
with a physical floor from the sensors' stated accuracy, so nothing is tuned per file.

``sensor_drift`` (:func:`detect_sensor_faults`)
    Peer groups of co-located sensors of one quantity (``twin.sensors.crosscheck.peer_groups``
    rule: same quantity and role, two or more). The residual of a sensor is its reading minus the
    group median (for a pair: the difference of the two, and both are named, because two sensors
    cannot say which one is wrong), less the residual's baseline median (a constant bias is not a
    fault). *Drift*: its trailing :data:`DRIFT_WINDOW_MIN`-minute mean beyond
    ``max(DRIFT_K × baseline spread of that mean, DRIFT_ACC × accuracy)``; a drift of 3× the
    accuracy per day crosses 0.5× accuracy after 4 h. *Step* (failed sensor, spike): one minute's
    residual beyond ``max(STEP_K × baseline spread, STEP_ACC × accuracy)``. *Stuck* (any point):
    a run of exactly repeated 1-minute values longer than the baseline makes plausible
    (probability < :data:`STUCK_P` given the baseline's rate of repeats).
``equipment_degradation`` (:func:`detect_equipment`)
    Each power point's trailing 1-hour and 6-hour mean against what a least-squares model of the
    baseline predicts from the context (outdoor temperature, irradiance, lights, time of day);
    the relative residual is scored against its baseline spread (more power for the same
    conditions: falling COP; less or none: lost capacity or a trip). The zone's response, the air
    temperature's deviation from the same kind of baseline model, is the setpoint-achievement
    term.
``environmental`` (:func:`detect_environmental`)
    The fleet autoencoder's per-minute reconstruction error above its calibrated threshold
    (:mod:`fleet.anomaly.model`): the decoder sees weather and lights, so a hot day is expected.
    Without a model: no environmental detections.
``irrigation`` (:func:`detect_irrigation`)
    Irrigation events from the flow points (minutes with flow above 5 % of the baseline's
    high flow); each event's volume and flow level and the following dry-back rate of the zone's
    mean VWC, as robust z against the baseline's events; the median of the last
    :data:`IRR_EVENTS` events beyond :data:`IRR_K`.

:func:`detect_facility` runs all four on every zone and keeps the most specific explanation: an
``environmental`` detection overlapping another category's detection in the same zone is dropped
(the sensor, equipment or irrigation detector says why).
"""

from __future__ import annotations

import math
import warnings
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from fleet.anomaly.features import FEATURES, feature_groups, point_accuracy
from fleet.anomaly.model import MERGE_GAP_MIN, FleetAutoencoder, alarm_runs
from fleet.anomaly.types import MINUTE_NS, Detection, SeriesPoint, ZoneMinutes

__all__ = ["detect_environmental", "detect_equipment", "detect_facility", "detect_irrigation",
           "detect_sensor_faults", "detect_zone"]

DRIFT_WINDOW_MIN = 60
"""Trailing mean of the peer residual for drift [min]: averages 1-minute noise down by √60."""
DRIFT_K = 6.0
"""Drift threshold in baseline standard deviations of the trailing mean [-]: a 6σ Gaussian tail is
1e-9 per sample, so the floor below (not noise) sets the threshold on clean co-located sensors."""
DRIFT_ACC = 0.5
"""Drift floor in units of the sensor's stated accuracy [-]: a sensor half its accuracy off its
peers is worth a maintenance look (paper Section II-A flags 2.5 standard uncertainties = 1.25×
accuracy for coverage 2; we flag half as much, sustained for an hour, to catch drift early)."""
STEP_K = 6.0
"""Step threshold in baseline standard deviations of the 1-minute residual [-]."""
STEP_ACC = 3.0
"""Step floor in units of the stated accuracy [-]."""
STUCK_P = 1e-7
"""Largest chance of the observed run of repeats under the baseline's repeat rate [-]."""
STUCK_MIN = 10
"""Shortest stuck run [min]."""
EQ_K = 6.0
"""Equipment threshold in baseline standard deviations of the residual means [-]."""
EQ_REL = 0.1
"""Equipment floor: 10 % of the point's mean baseline power [-] (COP and capacity losses of
interest are 10-40 %)."""
IRR_EVENTS = 3
"""Events in the irrigation statistic's running median [-]."""
IRR_K = 4.0
"""Irrigation threshold in baseline robust standard deviations [-]."""
IRR_REL = math.log(1.15)
"""Irrigation floor: a 15 % change of volume or flow level [-, natural log]."""
_MAD = 1.4826
"""Scale of the median absolute deviation to a Gaussian standard deviation [-]."""


# ------------------------------------------------------------------ helpers
def _nanmedian(x: NDArray[np.float64], axis: int | None = None) -> NDArray[np.float64] | float:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(x, axis=axis)


def _robust_sd(x: NDArray[np.float64]) -> float:
    x = x[~np.isnan(x)]
    if x.size < 5:
        return float("nan")
    return float(_MAD * np.median(np.abs(x - np.median(x))))


def _trailing_mean(x: NDArray[np.float64], w: int, min_frac: float = 0.5) -> NDArray[np.float64]:
    """Mean over ``[t - w + 1, t]`` ignoring NaN; NaN with fewer than ``min_frac × w`` values."""
    v = ~np.isnan(x)
    cs = np.concatenate(([0.0], np.cumsum(np.where(v, x, 0.0))))
    cn = np.concatenate(([0], np.cumsum(v)))
    i = np.arange(x.size)
    lo = np.maximum(0, i - w + 1)
    s, n = cs[i + 1] - cs[lo], cn[i + 1] - cn[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n >= max(1, int(min_frac * w)), s / np.maximum(n, 1), np.nan)


def _det(zone: ZoneMinutes, i0: int, i1: int, *, category: str, detector: str, score: float, threshold: float,
         points: Sequence[str], top: Sequence[tuple[str, float]], explanation: str, evidence: dict,
         severity: str = "warning") -> Detection:
    n = zone.t_ns.size
    end = None if i1 >= n else int(zone.t_ns[i1])
    return Detection(facility_id=zone.facility_id, zone_id=zone.zone_id, category=category,  # type: ignore[arg-type]
                     detector=detector, start_ns=int(zone.t_ns[i0]), end_ns=end, severity=severity,  # type: ignore[arg-type]
                     score=float(score), threshold=float(threshold), points=tuple(points),
                     top_points=tuple((p, round(float(s), 4)) for p, s in top), explanation=explanation,
                     evidence=evidence)


def _iso(t_ns: int) -> str:
    import datetime as _dt

    return _dt.datetime.fromtimestamp(t_ns / 1e9, tz=_dt.timezone.utc).strftime("%Y-%m-%dT%H:%MZ")


def _peer_groups(points: Sequence[SeriesPoint]) -> dict[str, list[int]]:
    """Co-located sensors of one quantity (and role), two or more: the rule of
    :func:`twin.sensors.crosscheck.peer_groups` on catalogue points."""
    g: dict[str, list[int]] = {}
    for i, p in enumerate(points):
        g.setdefault(f"{p.quantity}_{p.role}" if p.role else p.quantity, []).append(i)
    return {k: v for k, v in g.items() if len(v) >= 2}


def _check_baseline(zone: ZoneMinutes, baseline: ZoneMinutes | None) -> ZoneMinutes:
    if baseline is None:
        return zone
    if [p.name for p in baseline.points] != [p.name for p in zone.points]:
        raise ValueError(f"baseline of {zone.facility_id}/{zone.zone_id}: points "
                         f"{[p.name for p in baseline.points][:6]}... differ from the zone's "
                         f"{[p.name for p in zone.points][:6]}...")
    return baseline


# ------------------------------------------------------------------ sensor faults
def detect_sensor_faults(zone: ZoneMinutes, *, baseline: ZoneMinutes | None = None) -> list[Detection]:
    """``sensor_drift`` detections: peer drift, peer steps, stuck points (module docstring)."""
    base = _check_baseline(zone, baseline)
    out: list[Detection] = []
    for key, cols in _peer_groups(zone.points).items():
        level = float(_nanmedian(base.values[:, cols]))
        if not np.isfinite(level):
            continue
        if len(cols) == 2:
            members = [(cols, zone.values[:, cols[0]] - zone.values[:, cols[1]],
                        base.values[:, cols[0]] - base.values[:, cols[1]])]
        else:
            med = _nanmedian(zone.values[:, cols], axis=1)
            bmed = _nanmedian(base.values[:, cols], axis=1)
            members = [([c], zone.values[:, c] - med, base.values[:, c] - bmed) for c in cols]
        for mcols, r, rb in members:
            acc = float(np.nanmax([point_accuracy(zone.points[c], level) for c in mcols]))
            if not (np.isfinite(acc) and acc > 0):
                continue
            off = float(_nanmedian(rb))
            if not np.isfinite(off):
                continue
            d, db = r - off, rb - off
            long_, long_b = _trailing_mean(d, DRIFT_WINDOW_MIN), _trailing_mean(db, DRIFT_WINDOW_MIN)
            thr_l = max(DRIFT_K * np.nan_to_num(_robust_sd(long_b)), DRIFT_ACC * acc)
            thr_s = max(STEP_K * np.nan_to_num(_robust_sd(db)), STEP_ACC * acc)
            names = [zone.points[c].name for c in mcols]
            with np.errstate(invalid="ignore"):
                f_long = np.abs(long_) > thr_l
                f_step = np.abs(d) > thr_s
            for i0, i1 in alarm_runs(f_long | f_step, merge_gap=MERGE_GAP_MIN):
                seg_l, seg_s = np.abs(long_[i0:i1]), np.abs(d[i0:i1])
                ratio_l = float(np.nanmax(seg_l) / thr_l) if np.any(~np.isnan(seg_l)) else 0.0
                ratio_s = float(np.nanmax(seg_s) / thr_s) if np.any(~np.isnan(seg_s)) else 0.0
                kind = "drift" if f_long[i0:i1].sum() >= f_step[i0:i1].sum() else "step"
                # slope of the residual over the run [unit/day]: the drift rate
                tt = (np.arange(i0, i1) - i0) / 1440.0
                ok = ~np.isnan(d[i0:i1])
                slope = float(np.polyfit(tt[ok], d[i0:i1][ok], 1)[0]) if ok.sum() >= 3 else float("nan")
                peak = float(np.nanmax(np.abs(d[i0:i1]))) if ok.any() else float("nan")
                who = " and ".join(names)
                if len(mcols) == 2:
                    what = f"{who} disagree with each other"
                else:
                    what = f"{who} departs from its {len(cols) - 1} co-located {zone.points[mcols[0]].quantity} peers"
                expl = (f"{what} by up to {peak:.3g} {zone.points[mcols[0]].unit} "
                        f"({peak / acc:.1f}x its stated accuracy"
                        + (f", trending {slope:+.3g} {zone.points[mcols[0]].unit}/day" if kind == "drift" and np.isfinite(slope) else "")
                        + f") since {_iso(int(zone.t_ns[i0]))}: likely sensor {'drift' if kind == 'drift' else 'fault'}.")
                share = 1.0 / len(names)
                out.append(_det(zone, i0, i1, category="sensor_drift", detector=f"peer_{kind}",
                                score=max(ratio_l, ratio_s), threshold=1.0, points=names,
                                top=[(nm, share) for nm in names], explanation=expl,
                                evidence={"group": key, "offset": off, "accuracy": acc, "drift_threshold": thr_l,
                                          "step_threshold": thr_s, "peak_residual": peak, "slope_per_day": slope,
                                          "window_min": DRIFT_WINDOW_MIN}))
    out.extend(_stuck(zone, base))
    return out


def _stuck(zone: ZoneMinutes, base: ZoneMinutes) -> list[Detection]:
    out = []
    for j, p in enumerate(zone.points):
        b = base.values[:, j]
        db = np.diff(b)
        db = db[~np.isnan(db)]
        if db.size < 60:
            continue
        p_eq = float(np.mean(db == 0))
        if p_eq >= 0.5:
            continue  # a point that often repeats (a pump that is off, a flat series) cannot look stuck
        need = max(STUCK_MIN, int(math.ceil(math.log(STUCK_P) / math.log(max(p_eq, 1e-12)))))
        x = zone.values[:, j]
        same = np.concatenate(([False], np.diff(x) == 0))
        # runs of repeats: minutes i where x[i] == x[i-1]
        for i0, i1 in alarm_runs(same, merge_gap=0):
            if i1 - i0 + 1 < need:
                continue
            a = i0 - 1
            out.append(_det(zone, a, i1, category="sensor_drift", detector="stuck", score=(i1 - a) / need,
                            threshold=1.0, points=[p.name], top=[(p.name, 1.0)],
                            explanation=(f"{p.name} has repeated exactly {x[a]:.6g} {p.unit} for {i1 - a} min "
                                         f"since {_iso(int(zone.t_ns[a]))} (the baseline repeats a value in "
                                         f"{100 * p_eq:.2g}% of minutes): likely a stuck sensor."),
                            evidence={"value": float(x[a]), "run_min": int(i1 - a), "repeat_rate": p_eq,
                                      "min_run": need}))
    return out


# ------------------------------------------------------------------ equipment
def _design(z: ZoneMinutes) -> NDArray[np.float64]:
    n = z.t_ns.size
    cols = [np.ones(n)]
    ctx = z.context
    for k in ("outdoor_t_c", "ghi_w_m2", "lights_on", "hour_sin", "hour_cos"):
        if k in ctx:
            v = np.nan_to_num(ctx[k], nan=float(_nanmedian(ctx[k])) if np.any(~np.isnan(ctx[k])) else 0.0)
            cols.append(v)
    if "outdoor_t_c" in ctx:
        cols.append(np.nan_to_num(ctx["outdoor_t_c"]) ** 2 / 100.0)
    return np.stack(cols, axis=1)


def _fit_predict(base: ZoneMinutes, zone: ZoneMinutes, yb: NDArray[np.float64]) -> NDArray[np.float64] | None:
    Xb = _design(base)
    ok = ~np.isnan(yb)
    if ok.sum() < 10 * Xb.shape[1]:
        return None
    coef, *_ = np.linalg.lstsq(Xb[ok], yb[ok], rcond=None)
    return coef


def detect_equipment(zone: ZoneMinutes, *, baseline: ZoneMinutes | None = None) -> list[Detection]:
    """``equipment_degradation`` detections from power points and the zone's air temperature."""
    base = _check_baseline(zone, baseline)
    out: list[Detection] = []
    series: list[tuple[str, list[int], str]] = [(zone.points[c].name, [c], "power") for c in zone.columns("power")]
    flagged_any = np.zeros(zone.t_ns.size, dtype=bool)
    comps: list[tuple[str, NDArray[np.float64], float, float, str]] = []
    for name, cols, kind in series:
        c = cols[0]
        mean_b = float(np.nanmean(base.values[:, c])) if np.any(~np.isnan(base.values[:, c])) else float("nan")
        if not (np.isfinite(mean_b) and mean_b > 1.0):
            continue  # a clamp that reads nothing in the baseline cannot degrade
        for w in (60, 360):
            yb = _trailing_mean(base.values[:, c], w)
            coef = _fit_predict(base, zone, yb)
            if coef is None:
                continue
            rb = (yb - _design(base) @ coef) / mean_b
            y = _trailing_mean(zone.values[:, c], w)
            r = (y - _design(zone) @ coef) / mean_b
            sd = _robust_sd(rb)
            thr = max(EQ_K * np.nan_to_num(sd), EQ_REL * (1.0 if w == 360 else 3.0))
            comps.append((name, r, thr, w, kind))
    # setpoint achievement: the air temperature against its baseline model
    at = zone.columns("air_t")
    if at:
        yb = _trailing_mean(np.asarray(_nanmedian(base.values[:, at], axis=1), dtype=float), 360)
        coef = _fit_predict(base, zone, yb)
        if coef is not None:
            rb = yb - _design(base) @ coef
            y = _trailing_mean(np.asarray(_nanmedian(zone.values[:, at], axis=1), dtype=float), 360)
            r = y - _design(zone) @ coef
            acc = float(np.nanmean([point_accuracy(zone.points[c], 20.0) for c in at]))
            thr = max(EQ_K * np.nan_to_num(_robust_sd(rb)), 5.0 * acc)
            comps.append(("air_t", r, thr, 360, "response"))
    flags = []
    for name, r, thr, w, kind in comps:
        with np.errstate(invalid="ignore"):
            f = np.abs(r) > thr
        flags.append(f)
        flagged_any |= f
    for i0, i1 in alarm_runs(flagged_any, merge_gap=MERGE_GAP_MIN * 4):
        contrib = []
        for (name, r, thr, w, kind), f in zip(comps, flags):
            if f[i0:i1].any():
                contrib.append((name, float(np.nanmax(np.abs(r[i0:i1])) / thr), float(np.nanmean(r[i0:i1][f[i0:i1]])), w, kind))
        contrib.sort(key=lambda t: -t[1])
        tot = sum(c[1] for c in contrib) or 1.0
        power = [c for c in contrib if c[4] == "power"]
        if power:
            nm, ratio, mean_r, w, _ = power[0]
            what = (f"{nm} draws {abs(mean_r) * 100:.0f}% {'more' if mean_r > 0 else 'less'} power than the "
                    f"baseline predicts for the weather, lights and time of day ({w // 60} h mean)")
            why = "falling efficiency (COP)" if mean_r > 0 else "lost capacity or a tripped unit"
        else:
            nm, ratio, mean_r, w, _ = contrib[0]
            what = f"the air temperature is {mean_r:+.2f} off its baseline for the conditions ({w // 60} h mean)"
            why = "equipment no longer achieving the setpoint"
        pts = [c[0] for c in contrib if c[0] != "air_t"] + (["air_t"] if any(c[0] == "air_t" for c in contrib) else [])
        names = [p if p != "air_t" else zone.points[at[0]].name for p in pts]
        out.append(_det(zone, i0, i1, category="equipment_degradation", detector="power_response",
                        score=contrib[0][1], threshold=1.0, points=names,
                        top=[(n2 if n2 != "air_t" else zone.points[at[0]].name, c[1] / tot) for n2, c in
                             zip([c[0] for c in contrib], contrib)][:5],
                        explanation=f"Since {_iso(int(zone.t_ns[i0]))} {what}: likely {why}.",
                        evidence={"components": [{"point": c[0], "ratio": c[1], "mean_residual": c[2], "window_min": c[3],
                                                  "kind": c[4]} for c in contrib]}))
    return out


# ------------------------------------------------------------------ environmental
def detect_environmental(zone: ZoneMinutes, model: FleetAutoencoder | None, *,
                         baseline: ZoneMinutes | None = None) -> list[Detection]:
    """``environmental`` detections from the fleet autoencoder (none without a model)."""
    if model is None:
        return []
    base = _check_baseline(zone, baseline) if baseline is not None else None
    s, err, m = model.score(zone, baseline=base)
    thr = model.threshold
    with np.errstate(invalid="ignore"):
        flag = s > thr
    groups = feature_groups(zone.points)
    out = []
    for i0, i1 in alarm_runs(flag, merge_gap=MERGE_GAP_MIN):
        e = np.nansum(err[i0:i1], axis=0)
        tot = float(e.sum()) or 1.0
        order = np.argsort(-e)
        top: list[tuple[str, float]] = []
        feats = []
        for j in order[:3]:
            if e[j] <= 0:
                break
            k = FEATURES[j]
            feats.append((k, float(e[j] / tot)))
            cols = groups.get(k, [])
            for c in cols:
                top.append((zone.points[c].name, float(e[j] / tot) / len(cols)))
        desc = ", ".join(f"{k} ({100 * sh:.0f}%)" for k, sh in feats)
        out.append(_det(zone, i0, i1, category="environmental", detector="fleet_autoencoder",
                        score=float(np.nanmax(s[i0:i1])), threshold=thr,
                        points=[p for p, _ in top], top=top[:6],
                        explanation=(f"The zone climate departs from the fleet model's expectation for its weather, "
                                     f"lights and time of day since {_iso(int(zone.t_ns[i0]))}; most of the "
                                     f"deviation is in {desc}."),
                        evidence={"features": feats, "peak_score": float(np.nanmax(s[i0:i1])), "threshold": thr}))
    return out


# ------------------------------------------------------------------ irrigation
def _events(flow: NDArray[np.float64], on: float) -> list[tuple[int, int]]:
    with np.errstate(invalid="ignore"):
        return alarm_runs(flow > on, merge_gap=1)


def _event_stats(flow: NDArray[np.float64], vwc: NDArray[np.float64] | None, ev: list[tuple[int, int]]
                 ) -> NDArray[np.float64]:
    """Per event: log volume [log L], log median flow level [log L/min], dry-back rate [%/h]."""
    out = np.full((len(ev), 3), np.nan)
    for k, (a, b) in enumerate(ev):
        seg = flow[a:b]
        vol = float(np.nansum(seg))
        out[k, 0] = math.log(vol) if vol > 0 else np.nan
        lvl = float(_nanmedian(seg))
        out[k, 1] = math.log(lvl) if lvl > 0 else np.nan
        if vwc is not None and b + 60 < vwc.size:
            nxt = ev[k + 1][0] if k + 1 < len(ev) else vwc.size
            if nxt >= b + 60:
                v0, v1 = _nanmedian(vwc[b + 2:b + 12]), _nanmedian(vwc[b + 50:b + 60])
                out[k, 2] = (v1 - v0) / (48 / 60.0)
    return out


def detect_irrigation(zone: ZoneMinutes, *, baseline: ZoneMinutes | None = None) -> list[Detection]:
    """``irrigation`` detections from irrigation events and dry-back (module docstring)."""
    base = _check_baseline(zone, baseline)
    out: list[Detection] = []
    vc = zone.columns("vwc")
    vwc = np.asarray(_nanmedian(zone.values[:, vc], axis=1), dtype=float) if vc else None
    vwcb = np.asarray(_nanmedian(base.values[:, vc], axis=1), dtype=float) if vc else None
    labels = ("volume", "flow level", "dry-back rate")
    for c in zone.columns("flow"):
        fb = base.values[:, c]
        if not np.any(fb > 0):
            continue
        on = 0.05 * float(np.nanpercentile(fb[fb > 0], 99))
        evb = _events(fb, on)
        if len(evb) < 2 * IRR_EVENTS:
            continue
        sb = _event_stats(fb, vwcb, evb)
        ev = _events(zone.values[:, c], on)
        if not ev:
            continue
        st = _event_stats(zone.values[:, c], vwc, ev)
        med = _nanmedian(sb, axis=0)
        sd = np.array([_robust_sd(sb[:, j]) for j in range(3)])
        floor = np.array([IRR_REL, IRR_REL, np.nan])
        z = np.full_like(st, np.nan)
        for j in range(3):
            if not np.isfinite(med[j]):
                continue
            dev = st[:, j] - med[j]
            s_j = max(np.nan_to_num(sd[j]), 1e-9)
            if j < 2:
                ok = np.abs(dev) > floor[j]
                z[:, j] = np.where(ok, dev / s_j, 0.0)
            else:
                z[:, j] = dev / max(s_j, 1e-3)
        run = np.full_like(z, np.nan)
        for k in range(len(ev)):
            run[k] = _nanmedian(z[max(0, k - IRR_EVENTS + 1):k + 1], axis=0)
        with np.errstate(invalid="ignore"):
            bad = np.nanmax(np.abs(np.nan_to_num(run, nan=0.0)), axis=1) > IRR_K
        k = 0
        while k < len(ev):
            if not bad[k]:
                k += 1
                continue
            k1 = k
            while k1 + 1 < len(ev) and bad[k1 + 1]:
                k1 += 1
            first = max(0, k - IRR_EVENTS + 1)
            # the run of abnormal events: from the first event in the window that deviates
            devs = np.abs(np.nan_to_num(z[first:k + 1], nan=0.0)).max(axis=1) > IRR_K
            k0 = first + int(np.argmax(devs)) if devs.any() else k
            i0, i1 = ev[k0][0], ev[k1][1]
            seg = np.nan_to_num(run[k:k1 + 1], nan=0.0)
            j = int(np.argmax(np.abs(seg).max(axis=0)))
            zz = float(seg[np.argmax(np.abs(seg[:, j])), j])
            ratio = math.exp(float(_nanmedian(st[k0:k1 + 1, j])) - float(med[j])) if j < 2 else float("nan")
            nm = zone.points[c].name
            what = (f"irrigation {labels[j]} is {ratio:.2f}x the baseline" if j < 2 else
                    f"the dry-back after irrigation is {zz:+.1f} robust SD off the baseline")
            why = ("clogged emitters or a restricted valve" if (j < 2 and ratio < 1) else
                   "a leak or a valve stuck open" if j < 2 else "a change in uptake or drainage")
            pts = [nm] + ([zone.points[v].name for v in vc] if vc and j == 2 else [])
            out.append(_det(zone, i0, i1, category="irrigation", detector="dry_back", score=abs(zz) / IRR_K,
                            threshold=1.0, points=pts, top=[(nm, 1.0)] if j < 2 else [(p, 1.0 / len(pts)) for p in pts],
                            explanation=(f"Over {k1 - k0 + 1} irrigation events since {_iso(int(zone.t_ns[i0]))} "
                                         f"{what} (on {nm}): likely {why}."),
                            evidence={"events": k1 - k0 + 1, "statistic": labels[j], "robust_z": zz,
                                      "baseline_median": float(med[j]), "baseline_events": len(evb)}))
            k = k1 + 1
    return out


# ------------------------------------------------------------------ all four
def _overlaps(a: Detection, b: Detection, end_ns: int) -> bool:
    ae = end_ns if a.end_ns is None else a.end_ns
    be = end_ns if b.end_ns is None else b.end_ns
    return a.start_ns < be and b.start_ns < ae


def detect_zone(zone: ZoneMinutes, model: FleetAutoencoder | None = None, *,
                baseline: ZoneMinutes | None = None) -> list[Detection]:
    """All four detectors on one zone, sorted by start; environmental detections that overlap a
    more specific one are dropped (module docstring)."""
    if zone.t_ns.size == 0:
        return []
    specific = (detect_sensor_faults(zone, baseline=baseline) + detect_equipment(zone, baseline=baseline)
                + detect_irrigation(zone, baseline=baseline))
    env = detect_environmental(zone, model, baseline=baseline)
    end = int(zone.t_ns[-1]) + MINUTE_NS
    env = [e for e in env if not any(_overlaps(e, s, end) for s in specific)]
    return sorted(specific + env, key=lambda d: (d.start_ns, d.category, d.detector))


def detect_facility(zones: Sequence[ZoneMinutes], model: FleetAutoencoder | None = None,
                    baseline: Sequence[ZoneMinutes] | dict[str, ZoneMinutes] | None = None) -> list[Detection]:
    """:func:`detect_zone` on each zone; ``baseline`` per zone id (a mapping, or a sequence matched by
    zone id)."""
    if baseline is None:
        bmap: dict[str, ZoneMinutes] = {}
    elif isinstance(baseline, dict):
        bmap = baseline
    else:
        bmap = {b.zone_id: b for b in baseline}
    out: list[Detection] = []
    for z in zones:
        out.extend(detect_zone(z, model, baseline=bmap.get(z.zone_id)))
    return out
