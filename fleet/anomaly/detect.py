"""The four L1 detectors (paper, Section IV-A) over one zone's 1-minute grid.

Every detector compares the zone with its **baseline**: ``baseline`` (e.g. the zone's previous
14 days, :class:`ZoneMinutes` of the same points) when given, else the zone's own data (robust
statistics: medians and median absolute deviations, which a fault lasting a minority of the
window does not move much). Each threshold is a multiple of a spread measured on the baseline
with a physical floor from the sensors' stated accuracy, so nothing is tuned per file.

``sensor_drift`` (:func:`detect_sensor_faults`)
    Peer groups of co-located sensors of one quantity (``twin.sensors.crosscheck.peer_groups``
    rule: same quantity and role, two or more; CT clamps excluded, they sit on different
    circuits). The residual of a sensor is its reading minus the median of the others after each
    sensor's constant bias (its baseline median departure) is removed (for a pair: the difference
    of the two, and both are named, because two sensors cannot say which one is wrong), in units of
    its stated accuracy. *Drift*: its trailing :data:`DRIFT_WINDOW_MIN`-minute mean beyond
    ``max(DRIFT_K × baseline spread of that mean, DRIFT_ACC × accuracy)``; a drift of 3× the
    accuracy per day crosses 0.5× accuracy after 4 h. *Step* (failed sensor, spike): one minute's
    residual beyond ``max(STEP_K × baseline spread, STEP_ACC × accuracy)``. *Stuck* (any point):
    a run of exactly repeated 1-minute values longer than the baseline makes plausible
    (probability < :data:`STUCK_P` given the baseline's rate of repeats at that level, and
    :data:`STUCK_BASELINE_FACTOR` × its longest run there). *Lone sensors* (no peer): drift
    against a least-squares model of the zone's other sensors (``model_drift``) and one-minute
    spikes against the running median of the neighbouring minutes (``lone_step``).
``equipment_degradation`` (:func:`detect_equipment`)
    Each CT clamp's **energy signature**: its hourly mean power regressed (least squares) on the
    load drivers of the room's heat balance -- lights (PPFD), indoor temperature, indoor-outdoor
    difference, irradiance, outdoor humidity and the daily schedule (two harmonics of the time of
    day) -- so that ``P = Q / COP`` at the baseline's COP and capacity (the inverse model of ASHRAE
    Handbook Fundamentals ch. 19 / Guideline 14). The residual as a fraction of the clamp's running
    power, averaged over trailing windows of :data:`ES_WINDOWS_H` hours (hourly means average the
    control cycling out, which a per-minute daily profile could not), is the delivered capacity per
    unit power: more power for the same load is a falling COP, less is lost capacity or a trip.
    Thresholds come from out-of-sample residuals of the baseline (:data:`ES_FOLDS` contiguous
    folds): the Gaussian quantile for :data:`EQ_FA_TARGET` false alarms per zone-month, never below
    the largest held-out departure, with the floors :data:`ES_FLOOR`.
``environmental`` (:func:`detect_environmental`)
    Abrupt joint changes of air temperature, humidity, CO2 and room pressure (``transient``:
    doors, vents; not right after the recipe switches the lights), and the fleet autoencoder's
    per-minute reconstruction error above its calibrated threshold (:mod:`fleet.anomaly.model`):
    the decoder sees weather and lights, so a hot day is expected. Without a model only the
    transients.
``irrigation`` (:func:`detect_irrigation`)
    Irrigation events from the flow points (minutes with flow above 5 % of the baseline's
    high flow); each event's volume and flow level and the following dry-back rate of the zone's
    mean VWC, as robust z against the baseline's events; the median of the last
    :data:`IRR_EVENTS` events beyond :data:`IRR_K` on volume or flow level raises the alarm, the
    dry-back z is its evidence.

:func:`detect_facility` runs all four on every zone and keeps the most specific explanation: an
``environmental`` detection overlapping another category's detection in the same zone is dropped
(the sensor, equipment or irrigation detector says why); equipment and irrigation detections that
:data:`COMMON_MODE_PEERS` or more like zones share at the same time are a common cause (weather,
recipe) and dropped.

The baseline statistics of every detector are derived once per baseline and kept in a
:class:`fleet.anomaly.baseline.BaselineCache` (``cache=``; default the process-wide
:data:`fleet.anomaly.baseline.BASELINE_CACHE`, ``None`` derives them afresh): the same detections,
without re-deriving the 14-day baseline on every call.
"""

from __future__ import annotations

import math
import warnings
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from fleet.anomaly.baseline import BASELINE_CACHE, BaselineCache, BaselineStats, memo_for
from fleet.anomaly.features import FEATURES, feature_groups, fit_norm, point_accuracy
from fleet.anomaly.model import MERGE_GAP_MIN, FleetAutoencoder, alarm_runs
from fleet.anomaly.types import MINUTE_NS, Detection, SeriesPoint, ZoneMinutes

__all__ = ["detect_environmental", "detect_transients", "detect_equipment", "detect_facility", "detect_irrigation",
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
ATTRIBUTION_RATIO = 1.25
"""A peer detection overlapping one with a departure this many times larger is the echo of that
fault in the peers' reference (a faulty sensor of three shifts the others' reference by half
its departure: ratio 2), not a fault of its own [-]."""
STUCK_P = 1e-7
"""Largest chance of the observed run of repeats under the baseline's repeat rate [-]."""
STUCK_MIN = 10
"""Shortest stuck run [min]."""
STUCK_BASELINE_FACTOR = 2
"""A stuck run must also be this many times the longest run of repeats the baseline shows at the
same level (repeats are correlated in time, so the independent-minute chance alone is optimistic) [-]."""
EQ_Q = 0.999
"""Quantile of the baseline's |hourly-mean residual| that sets the lone-sensor drift threshold
(``model_drift``) [-]: the residual of a zone model carries the weather's and the schedule's
day-to-day variation, heavy-tailed, so the threshold is a margin over the baseline's own extremes
rather than a multiple of a spread."""
EQ_MARGIN = 2.0
"""Margin over that quantile [-]."""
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
    x = np.asarray(x, dtype=float)
    if x.ndim == 2 and axis in (0, 1):  # sort-based: numpy's nanmedian goes through masked arrays
        xs = np.sort(x if axis == 1 else x.T, axis=1)  # NaN sort last
        n = np.sum(~np.isnan(xs), axis=1)
        r = np.arange(xs.shape[0])
        lo, hi = xs[r, np.maximum(n - 1, 0) // 2], xs[r, np.minimum(n // 2, xs.shape[1] - 1)]
        return np.where(n > 0, 0.5 * (lo + hi), np.nan)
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


NOT_PEERS = ("power",)
"""Quantities whose points measure different things: a zone's CT clamps sit on different circuits
(:func:`twin.sensors.truth.ct_circuits`), so they are no peer group."""


def _peer_groups(points: Sequence[SeriesPoint]) -> dict[str, list[int]]:
    """Co-located sensors of one quantity (and role), two or more: the rule of
    :func:`twin.sensors.crosscheck.peer_groups` on catalogue points, less :data:`NOT_PEERS`."""
    g: dict[str, list[int]] = {}
    for i, p in enumerate(points):
        if p.quantity in NOT_PEERS:
            continue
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
def _peer_fit(base: ZoneMinutes, cols: list[int], points: Sequence[SeriesPoint]) -> dict | None:
    """Baseline statistics of one peer group: the typical level, each sensor's constant bias and,
    per member, the residual's offset and the drift and step thresholds [accuracies]."""
    level = float(_nanmedian(base.values[:, cols]))
    if not np.isfinite(level):
        return None
    if len(cols) == 2:
        bias = None
        members = [(list(cols), base.values[:, cols[0]] - base.values[:, cols[1]])]
    else:
        bias = np.asarray(_nanmedian(base.values[:, cols] - np.asarray(
            _nanmedian(base.values[:, cols], axis=1))[:, None], axis=0), dtype=float)
        bc = base.values[:, cols] - bias
        members = []
        for j, c in enumerate(cols):
            others = [k for k in range(len(cols)) if k != j]
            members.append(([c], bc[:, j] - np.asarray(_nanmedian(bc[:, others], axis=1))))
    rel_group = any(points[c].accuracy_kind == "relative" for c in cols)
    fits: list[tuple[list[int], float, float, float] | None] = []
    lvlb = None
    for mcols, rb in members:
        if rel_group and not abs(level) > 0:
            fits.append(None)
            continue
        pts = [points[c] for c in mcols]
        rel = any(p.accuracy_kind == "relative" for p in pts)
        a_abs = float(np.nanmax([p.accuracy for p in pts]))
        if not (np.isfinite(a_abs) and a_abs > 0):
            fits.append(None)
            continue
        if rel:
            if lvlb is None:
                lvlb = np.maximum(np.abs(np.asarray(_nanmedian(base.values[:, cols], axis=1), dtype=float)),
                                  0.01 * abs(level))
            acc_tb = a_abs * lvlb
        else:
            acc_tb = np.full(base.t_ns.size, a_abs)
        off = float(_nanmedian(rb / acc_tb))
        if not np.isfinite(off):
            fits.append(None)
            continue
        db = rb / acc_tb - off
        long_b = _trailing_mean(db, DRIFT_WINDOW_MIN)
        thr_l = max(DRIFT_K * np.nan_to_num(_robust_sd(long_b)), DRIFT_ACC)
        thr_s = max(STEP_K * np.nan_to_num(_robust_sd(db)), STEP_ACC)
        fits.append((mcols, off, float(thr_l), float(thr_s)))
    return {"level": level, "bias": bias, "members": fits}


def detect_sensor_faults(zone: ZoneMinutes, *, baseline: ZoneMinutes | None = None,
                         cache: BaselineCache | None = BASELINE_CACHE) -> list[Detection]:
    """``sensor_drift`` detections: peer drift, peer steps, stuck points (module docstring).
    ``cache``: where the baseline statistics are kept (:mod:`fleet.anomaly.baseline`; None: none)."""
    base = _check_baseline(zone, baseline)
    return _sensor_faults(zone, base, memo_for(zone, base, cache))


def _sensor_faults(zone: ZoneMinutes, base: ZoneMinutes, memo: BaselineStats) -> list[Detection]:
    out: list[Detection] = []
    for key, cols in _peer_groups(zone.points).items():
        fit = memo.get(("peer", key, tuple(cols)), lambda: _peer_fit(base, cols, zone.points))
        if fit is None:
            continue
        level, bias = fit["level"], fit["bias"]
        if bias is None:
            rs = [zone.values[:, cols[0]] - zone.values[:, cols[1]]]
        else:
            # each sensor against the median of the others, after removing every sensor's
            # constant bias (its baseline median departure from the group median)
            zc = zone.values[:, cols] - bias
            rs = [zc[:, j] - np.asarray(_nanmedian(zc[:, [k for k in range(len(cols)) if k != j]], axis=1))
                  for j in range(len(cols))]
        lvl = None
        group_dets: list[Detection] = []
        for r, mfit in zip(rs, fit["members"]):
            if mfit is None:
                continue
            mcols, off, thr_l, thr_s = mfit
            pts = [zone.points[c] for c in mcols]
            rel = any(p.accuracy_kind == "relative" for p in pts)
            a_abs = float(np.nanmax([p.accuracy for p in pts]))
            if rel:  # relative accuracy: of the group's reading that minute (floor: 1 % of the typical level)
                if lvl is None:
                    lvl = np.maximum(np.abs(np.asarray(_nanmedian(zone.values[:, cols], axis=1), dtype=float)),
                                     0.01 * abs(level))
                acc_t = a_abs * lvl
            else:
                acc_t = np.full(zone.t_ns.size, a_abs)
            acc = a_abs * abs(level) if rel else a_abs
            # residuals in units of the stated accuracy
            d = r / acc_t - off
            long_ = _trailing_mean(d, DRIFT_WINDOW_MIN)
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
                unit = zone.points[mcols[0]].unit
                if len(mcols) == 2:
                    what = f"{who} disagree with each other"
                else:
                    what = f"{who} departs from its {len(cols) - 1} co-located {zone.points[mcols[0]].quantity} peers"
                expl = (f"{what} by up to {peak:.1f}x the stated accuracy (about {peak * acc:.3g} {unit}"
                        + (f", trending {slope * acc:+.3g} {unit}/day" if kind == "drift" and np.isfinite(slope) else "")
                        + f") since {_iso(int(zone.t_ns[i0]))}: likely sensor {'drift' if kind == 'drift' else 'fault'}.")
                share = 1.0 / len(names)
                group_dets.append(_det(zone, i0, i1, category="sensor_drift", detector=f"peer_{kind}",
                                score=max(ratio_l, ratio_s), threshold=1.0, points=names,
                                top=[(nm, share) for nm in names], explanation=expl,
                                evidence={"group": key, "offset_acc": off, "accuracy": acc, "relative_accuracy": rel,
                                          "drift_threshold_acc": float(thr_l), "step_threshold_acc": float(thr_s),
                                          "peak_residual_acc": peak, "slope_acc_per_day": slope,
                                          "window_min": DRIFT_WINDOW_MIN}))
        # with three sensors a faulty one pulls the others' reference by half its departure: keep,
        # of overlapping detections in a group, those within ATTRIBUTION_RATIO of the largest
        for d in group_dets:
            rivals = [e for e in group_dets if e is not d and d.start_ns < (e.end_ns or 2**63)
                      and e.start_ns < (d.end_ns or 2**63)]
            if any(e.evidence["peak_residual_acc"] > ATTRIBUTION_RATIO * d.evidence["peak_residual_acc"] for e in rivals):
                continue
            out.append(d)
    out.extend(_single_drift(zone, base, memo))
    out.extend(_lone_steps(zone, base, memo))
    out.extend(_stuck(zone, base, memo))
    return out


LONE_STEP_SKIP = ("flow", "ppfd", "leaf_t", "dp")
"""Quantities whose minute-to-minute steps are operation, not glitches: pumps and lights switch,
the canopy temperature an IR sensor sees follows the radiation within a minute, room pressure
follows the fan speed."""
LONE_HALF_WINDOW = 3
"""Half width of the running median a lone sensor's minute is compared with [min]."""


def _lone_dev(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """|x - median of its 2 × LONE_HALF_WINDOW neighbouring minutes|."""
    w = 2 * LONE_HALF_WINDOW + 1
    if x.size < w:
        return np.full(x.size, np.nan)
    win = np.lib.stride_tricks.sliding_window_view(np.pad(x, LONE_HALF_WINDOW, constant_values=np.nan), w)
    nb = np.concatenate([win[:, :LONE_HALF_WINDOW], win[:, LONE_HALF_WINDOW + 1:]], axis=1)
    return np.abs(x - np.asarray(_nanmedian(nb, axis=1), dtype=float))


def _lone_fit(base: ZoneMinutes, j: int, p: SeriesPoint) -> tuple[float, float] | None:
    """(accuracy, threshold) of a lone sensor's one-minute departure, from the baseline."""
    level = float(_nanmedian(base.values[:, j]))
    acc = point_accuracy(p, level)
    if not (np.isfinite(acc) and acc > 0):
        return None
    db = _lone_dev(base.values[:, j])
    ok = db[~np.isnan(db)]
    if ok.size < 1440:
        return None
    return acc, max(TRANSIENT_MARGIN * float(np.quantile(ok, TRANSIENT_Q)), STEP_ACC * acc)


def _lone_steps(zone: ZoneMinutes, base: ZoneMinutes, memo: BaselineStats) -> list[Detection]:
    """Spikes of a sensor without peers (not CT clamps): one minute's departure from the running
    median of its neighbours beyond max(TRANSIENT_MARGIN x the baseline's TRANSIENT_Q quantile of the
    same statistic, STEP_ACC x accuracy); not for :data:`LONE_STEP_SKIP`."""
    out = []
    grouped = {c for v in _peer_groups(zone.points).values() for c in v}
    for j, p in enumerate(zone.points):
        if j in grouped or p.quantity in NOT_PEERS or p.quantity in LONE_STEP_SKIP:
            continue
        fit = memo.get(("lone_step", j), lambda: _lone_fit(base, j, p))
        if fit is None:
            continue
        acc, thr = fit
        d = _lone_dev(zone.values[:, j])
        with np.errstate(invalid="ignore"):
            flag = d > thr
        for i0, i1 in alarm_runs(flag, merge_gap=0):
            peak = float(np.nanmax(d[i0:i1]))
            out.append(_det(zone, i0, i1, category="sensor_drift", detector="lone_step", score=peak / thr,
                            threshold=1.0, points=[p.name], top=[(p.name, 1.0)],
                            explanation=(f"{p.name} jumps {peak:.3g} {p.unit} ({peak / acc:.1f}x its stated accuracy) "
                                         f"away from its neighbouring minutes at {_iso(int(zone.t_ns[i0]))} for "
                                         f"{i1 - i0} min: likely a sensor spike or glitch."),
                            evidence={"peak": peak, "threshold": thr, "accuracy": acc, "minutes": int(i1 - i0)}))
    return out


SINGLE_QUANTITIES = ("air_t", "air_rh", "co2", "leaf_t")
"""Quantities whose lone sensors (no co-located peer) are checked against the zone model: the air
and canopy state, which the zone's other sensors predict; solution and substrate sensors follow
irrigation and dosing, which the model does not see."""
SINGLE_ACC = 1.5
"""Floor of the lone-sensor drift threshold in units of the stated accuracy [-]: three times the
peer floor, because a model's expectation is less exact than a co-located twin sensor."""
_REGRESSORS = ("air_t", "air_rh", "co2", "ppfd", "leaf_t", "sub_t", "vwc")


def _single_fit(base: ZoneMinutes, j: int, p: SeriesPoint) -> tuple | None:
    """(accuracy, coefficients, threshold, last residuals) of a lone sensor's zone model."""
    level = float(_nanmedian(base.values[:, j]))
    acc = point_accuracy(p, level)
    if not (np.isfinite(acc) and acc > 0):
        return None
    Xb = _single_design(base, j)
    yb = base.values[:, j]
    ok = ~np.isnan(yb) & ~np.isnan(Xb).any(axis=1)
    if ok.sum() < 1440:
        return None
    coef, *_ = np.linalg.lstsq(Xb[ok], yb[ok], rcond=None)
    rb = (yb - Xb @ coef) / acc
    lb = _trailing_mean(rb, DRIFT_WINDOW_MIN)
    a = np.abs(lb[~np.isnan(lb)])
    if a.size < 1440:
        return None
    thr = max(EQ_MARGIN * float(np.quantile(a, EQ_Q)), SINGLE_ACC)
    return acc, coef, thr, rb[-DRIFT_WINDOW_MIN:].copy()


def _single_design(z: ZoneMinutes, j: int) -> NDArray[np.float64]:
    cols = [np.ones(z.t_ns.size)]
    for q in _REGRESSORS:
        cs = [c for c in z.columns(q) if c != j]
        if cs:
            cols.append(np.asarray(_nanmedian(z.values[:, cs], axis=1), dtype=float))
    h = (z.t_ns / 3.6e12) % 24.0
    cols += [np.sin(2 * np.pi * h / 24), np.cos(2 * np.pi * h / 24)]
    return np.stack(cols, axis=1)


def _with_history(x: NDArray[np.float64], xb: NDArray[np.float64], zone: ZoneMinutes, base: ZoneMinutes,
                  w: int) -> NDArray[np.float64]:
    """Trailing ``w``-minute mean of the zone's ``x``, continued from the baseline's last minutes
    (``xb``: the baseline's series, or at least its last ``w`` values) when the baseline ends where
    the zone starts (a rolling baseline), so the first hours are full windows too."""
    if base is not zone and base.t_ns.size and int(base.t_ns[-1]) + MINUTE_NS == int(zone.t_ns[0]):
        h = min(w, xb.size)
        return _trailing_mean(np.concatenate([xb[-h:], x]), w, 0.9)[h:]
    return _trailing_mean(x, w, 0.9)


def _single_drift(zone: ZoneMinutes, base: ZoneMinutes, memo: BaselineStats) -> list[Detection]:
    """Drift of a sensor without peers: its trailing-hour residual from a least-squares model of the
    baseline that predicts it from the zone's other climate quantities and the time of day."""
    out = []
    groups = _peer_groups(zone.points)
    grouped = {c for v in groups.values() for c in v}
    for j, p in enumerate(zone.points):
        if j in grouped or p.quantity not in SINGLE_QUANTITIES:
            continue
        fit = memo.get(("single", j), lambda: _single_fit(base, j, p))
        if fit is None:
            continue
        acc, coef, thr, rb_tail = fit
        r = (zone.values[:, j] - _single_design(zone, j) @ coef) / acc
        l_ = _with_history(r, rb_tail, zone, base, DRIFT_WINDOW_MIN)
        with np.errstate(invalid="ignore"):
            flag = np.abs(l_) > thr
        for i0, i1 in alarm_runs(flag, merge_gap=MERGE_GAP_MIN):
            peak = float(np.nanmax(np.abs(l_[i0:i1])))
            out.append(_det(zone, i0, i1, category="sensor_drift", detector="model_drift", score=peak / thr,
                            threshold=1.0, points=[p.name], top=[(p.name, 1.0)],
                            explanation=(f"{p.name} (no co-located peer) departs from what the zone's other "
                                         f"sensors predict by up to {peak:.1f}x its stated accuracy (about "
                                         f"{peak * acc:.3g} {p.unit}, hourly mean) since {_iso(int(zone.t_ns[i0]))}: "
                                         f"likely sensor drift."),
                            evidence={"threshold_acc": thr, "peak_residual_acc": peak, "accuracy": acc,
                                      "coefficients": [float(c) for c in coef]}))
    return out


def _stuck_fit(b: NDArray[np.float64]) -> tuple | None:
    """Repeat statistics of one point's baseline: level bin edges, repeat rate and longest run of
    repeats per bin, and the baseline's extremes."""
    okb = ~np.isnan(b[1:]) & ~np.isnan(b[:-1]) & (b[1:] != 0)  # an idle unit reads exactly 0: not stuck
    if okb.sum() < 60:
        return None
    rep = (np.diff(b) == 0)[okb]
    lvl = b[1:][okb]
    # repeat rate per level decile: a dark PPFD sensor or a quantised low reading repeats often
    edges = np.unique(np.quantile(lvl, np.linspace(0, 1, 11)))
    bins = np.clip(np.searchsorted(edges, lvl, side="right") - 1, 0, max(edges.size - 2, 0))
    nb = max(edges.size - 1, 1)
    rate = np.array([rep[bins == k].mean() if np.any(bins == k) else 1.0 for k in range(nb)])
    # longest run of repeats the baseline shows at each level: a stuck run must be longer
    longest = np.zeros(nb, dtype=int)
    sb = np.concatenate(([False], (np.diff(b) == 0) & (b[1:] != 0)))
    for r0, r1 in alarm_runs(sb, merge_gap=0):
        kb = int(np.clip(np.searchsorted(edges, b[r0], side="right") - 1, 0, nb - 1))
        longest[kb] = max(longest[kb], r1 - r0 + 1)
    return edges, rate, longest, float(np.nanmin(b)), float(np.nanmax(b))


def _stuck(zone: ZoneMinutes, base: ZoneMinutes, memo: BaselineStats) -> list[Detection]:
    out = []
    for j, p in enumerate(zone.points):
        fit = memo.get(("stuck", j), lambda: _stuck_fit(base.values[:, j]))
        if fit is None:
            continue
        edges, rate, longest, bmin, bmax = fit
        x = zone.values[:, j]
        same = np.concatenate(([False], (np.diff(x) == 0) & (x[1:] != 0)))
        # runs of repeats: minutes i where x[i] == x[i-1]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            lo, hi = np.nanmin([np.nanmin(x), bmin]), np.nanmax([np.nanmax(x), bmax])
        for i0, i1 in alarm_runs(same, merge_gap=0):
            if i1 - i0 + 1 < STUCK_MIN:
                continue  # shorter than any run that can be stuck (need >= STUCK_MIN below)
            a = i0 - 1
            if x[a] in (lo, hi):
                continue  # pegged at the extreme of everything seen: a saturated transmitter span
            k = int(np.clip(np.searchsorted(edges, x[a], side="right") - 1, 0, rate.size - 1))
            p_eq = float(rate[k])
            if p_eq >= 0.5:
                continue  # a level that often repeats cannot look stuck
            need = max(STUCK_MIN, int(math.ceil(math.log(STUCK_P) / math.log(max(p_eq, 1e-12)))),
                       STUCK_BASELINE_FACTOR * int(longest[k]))
            if i1 - i0 + 1 < need:
                continue
            out.append(_det(zone, a, i1, category="sensor_drift", detector="stuck", score=(i1 - a) / need,
                            threshold=1.0, points=[p.name], top=[(p.name, 1.0)],
                            explanation=(f"{p.name} has repeated exactly {x[a]:.6g} {p.unit} for {i1 - a} min "
                                         f"since {_iso(int(zone.t_ns[a]))} (the baseline repeats a value at that level in "
                                         f"{100 * p_eq:.2g}% of minutes): likely a stuck sensor."),
                            evidence={"value": float(x[a]), "run_min": int(i1 - a), "repeat_rate": p_eq,
                                      "min_run": need}))
    return out


# ------------------------------------------------------------------ equipment
EQ_FA_TARGET = 0.2
"""False alarms per zone per 30-day month allowed to the equipment detector on normal data
[1/(zone·month)]: a fifth of the one-per-zone-month budget of the whole L1 detector set, split
evenly over the zone's CT clamps and the statistic's windows (:func:`_es_z`)."""
ES_WINDOWS_H = (1, 6, 24)
"""Trailing windows of the energy-signature residual [h]: 1 h sees a trip of half an hour or more
of a unit that was running; 6 h and 24 h average the control cycling and the weather's noise down
for the slow loss of a degradation (COP or capacity falling over 1-7 days)."""
ES_FLOOR = {1: 0.3, 6: 0.15, 24: 0.10}
"""Physical floor of the threshold per window, as a fraction of the clamp's running power [-]: 10 %
over a day is the low end of the 10-40 % COP and capacity losses worth a service visit (ASHRAE
Guideline 14-2014 accepts a CV(RMSE) of 30 % hourly and 15 % monthly for calibrated energy models,
so a model-based claim finer than 10 % a day is not credible); 15 % over 6 h; 30 % over an hour,
a unit that tripped for 20 min or more."""
ES_FOLDS = 5
"""Contiguous folds of the baseline hours for out-of-sample residuals [-]: each fold's residuals
come from a model fitted on the other folds, so the threshold is calibrated on held-out normal
hours (never on the data the model was fitted to)."""
ES_MIN_HOURS = 36
"""Fewest baseline hours with every regressor and the power present to fit a clamp's signature [h]."""
ES_MERGE_H = 6
"""Exceedances closer than this are one alarm [h]."""
_HOUR_NS = 3600 * 10**9


def _hourly(z: ZoneMinutes, x: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Means of the minutes ``x`` (n,) or (n, k) per UTC hour of ``z`` (NaN: under half the hour
    present) and the hour index of each row (``t // 1 h``)."""
    h = (z.t_ns // _HOUR_NS).astype(np.int64)
    hours, inv = np.unique(h, return_inverse=True)
    x2 = x.reshape(x.shape[0], -1)
    v = ~np.isnan(x2)
    s = np.zeros((hours.size, x2.shape[1]))
    n = np.zeros((hours.size, x2.shape[1]))
    np.add.at(s, inv, np.where(v, x2, 0.0))
    np.add.at(n, inv, v)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.where(n >= 30, s / np.maximum(n, 1), np.nan)
    return hours, m.reshape((hours.size,) + x.shape[1:])


def _es_regressors(z: ZoneMinutes) -> tuple[list[str], NDArray[np.float64]]:
    """The load drivers of a zone's equipment per minute (names, (n, k)): the heat balance of a
    conditioned room, Q = UA (T_out - T_in) + solar gain + lighting heat + latent load, makes each
    unit's electric power P = Q / COP linear in them at a given COP (the energy-signature, or
    inverse, model of ASHRAE Handbook Fundamentals 2021 ch. 19 and ASHRAE Guideline 14): the
    lights (PPFD, in kµmol m⁻² s⁻¹), the indoor temperature (the setpoint schedule), the indoor-
    outdoor difference, the global irradiance (kW m⁻²) and the outdoor humidity (fraction), each
    where the zone has it."""
    names, cols = [], []
    ppfd = z.context.get("ppfd")
    if ppfd is None and z.columns("ppfd"):
        ppfd = np.asarray(_nanmedian(z.values[:, z.columns("ppfd")], axis=1), dtype=float)
    if ppfd is not None:
        names.append("ppfd")
        cols.append(ppfd / 1000.0)
    at = z.columns("air_t")
    t_in = np.asarray(_nanmedian(z.values[:, at], axis=1), dtype=float) if at else None
    if t_in is not None:
        names.append("t_in")
        cols.append(t_in)
    if "outdoor_t_c" in z.context and t_in is not None:
        names.append("t_out_minus_in")
        cols.append(z.context["outdoor_t_c"] - t_in)
    if "ghi_w_m2" in z.context:
        names.append("ghi")
        cols.append(z.context["ghi_w_m2"] / 1000.0)
    if "outdoor_rh_pct" in z.context:
        names.append("rh_out")
        cols.append(z.context["outdoor_rh_pct"] / 100.0)
    # the daily schedule (setpoints, photoperiod, the controller's day and night modes) as the
    # first two harmonics of the UTC time of day
    h = 2 * np.pi * ((z.t_ns / 3.6e12) % 24.0) / 24.0
    for k in (1, 2):
        names += [f"sin{k}h", f"cos{k}h"]
        cols += [np.sin(k * h), np.cos(k * h)]
    return names, (np.stack(cols, axis=1) if cols else np.zeros((z.t_ns.size, 0)))


def _es_z(n_clamps: int, w_h: int) -> float:
    """Two-sided Gaussian quantile of one window's statistic for :data:`EQ_FA_TARGET`: the rate is
    split over ``n_clamps`` clamps and the windows, and a month holds 720 / ``w_h`` independent
    ``w_h``-hour windows."""
    from statistics import NormalDist

    rate = EQ_FA_TARGET / (max(n_clamps, 1) * len(ES_WINDOWS_H))
    p = rate / (720.0 / w_h)
    return float(NormalDist().inv_cdf(1.0 - p / 2.0))


def _trailing_hours(e: NDArray[np.float64], w: int) -> NDArray[np.float64]:
    return _trailing_mean(e, w, 0.75)


def _equipment_fit(base: ZoneMinutes) -> dict | None:
    """Per CT clamp of the baseline: the energy signature (least squares of the hourly power on the
    load drivers), the running power it is scaled by, the out-of-sample centre and threshold of each
    window's mean residual, and the last day of residuals (history for the trailing means)."""
    pc = base.columns("power")
    if not pc:
        return None
    names, X = _es_regressors(base)
    hours, Xh = _hourly(base, X)
    _, Ph = _hourly(base, base.values[:, pc])
    Ah = np.column_stack([np.ones(hours.size), Xh])
    p95 = np.array([float(np.nanpercentile(base.values[:, c], 95)) if np.any(~np.isnan(base.values[:, c]))
                    else np.nan for c in pc])
    top = float(np.nanmax(p95)) if np.any(np.isfinite(p95)) else float("nan")
    if not (np.isfinite(top) and top > 1.0):
        return None  # no clamp reads anything: nothing can degrade
    clamps = []
    for k, c in enumerate(pc):
        y = Ph[:, k]
        ok = ~np.isnan(y) & ~np.isnan(Ah).any(axis=1)
        if ok.sum() < ES_MIN_HOURS:
            continue
        # a clamp's own running power, at least 5 % of the zone's largest (a unit idle in the
        # baseline is scaled by the zone's equipment, so a little draw does not look like a loss)
        level = max(float(np.nan_to_num(p95[k])), 0.05 * top, 1.0)
        coef, *_ = np.linalg.lstsq(Ah[ok], y[ok], rcond=None)
        # out-of-sample residuals: contiguous folds of the baseline hours
        idx = np.flatnonzero(ok)
        e_oos = np.full(hours.size, np.nan)
        for f in np.array_split(idx, ES_FOLDS):
            tr = np.setdiff1d(idx, f)
            if tr.size < Ah.shape[1] + 2:
                continue
            cf, *_ = np.linalg.lstsq(Ah[tr], y[tr], rcond=None)
            e_oos[f] = (y[f] - Ah[f] @ cf) / level
        wins = []
        for w in ES_WINDOWS_H:
            sw = _trailing_hours(e_oos, w)
            sv = sw[~np.isnan(sw)]
            if sv.size < 2 * w or sv.size < 12:
                continue
            centre = float(np.median(sv))
            sd = _robust_sd(sv)
            # the Gaussian quantile for the stated rate, but never below the largest held-out
            # departure: cycling equipment has heavier tails than a Gaussian, and the held-out
            # days are normal operation by definition
            thr = max(_es_z(len(pc), w) * float(np.nan_to_num(sd)), float(np.max(np.abs(sv - centre))),
                      ES_FLOOR[w])
            wins.append((w, centre, thr))
        if not wins:
            continue
        e_in = (y - Ah @ coef) / level
        clamps.append({"col": c, "coef": coef, "level": level, "windows": wins,
                       "tail": e_in[-max(ES_WINDOWS_H):].copy(), "last_hour": int(hours[-1])})
    return {"names": names, "clamps": clamps} if clamps else None


def detect_equipment(zone: ZoneMinutes, *, baseline: ZoneMinutes | None = None,
                     cache: BaselineCache | None = BASELINE_CACHE) -> list[Detection]:
    """``equipment_degradation`` detections: each CT clamp's power against its energy signature
    (module docstring)."""
    base = _check_baseline(zone, baseline)
    return _equipment(zone, base, memo_for(zone, base, cache))


def _equipment(zone: ZoneMinutes, base: ZoneMinutes, memo: BaselineStats) -> list[Detection]:
    fit = memo.get("equipment", lambda: _equipment_fit(base))
    if fit is None:
        return []
    names, X = _es_regressors(zone)
    if names != fit["names"]:
        return []  # the zone lacks a driver the baseline's signature uses
    hours, Xh = _hourly(zone, X)
    Ah = np.column_stack([np.ones(hours.size), Xh])
    zh = (zone.t_ns // _HOUR_NS).astype(np.int64)
    row = np.searchsorted(hours, zh)  # each minute's hour row
    _, Ph = _hourly(zone, zone.values[:, [c["col"] for c in fit["clamps"]]])
    n = zone.t_ns.size
    flags, comps = np.zeros(n, dtype=bool), []
    for k, cl in enumerate(fit["clamps"]):
        e = (Ph[:, k] - Ah @ cl["coef"]) / cl["level"]
        h0 = 0
        if base is not zone and cl["last_hour"] + 1 == int(hours[0]):
            h0 = cl["tail"].size  # a rolling baseline: the trailing means continue from it
            e = np.concatenate([cl["tail"], e])
        for w, centre, thr in cl["windows"]:
            sw = _trailing_hours(e, w)[h0:] - centre
            with np.errstate(invalid="ignore"):
                fh = np.abs(sw) > thr
            fm = fh[row]  # the minutes of each flagged hour
            flags |= fm
            comps.append((cl, w, thr, sw, fm))
    out: list[Detection] = []
    for i0, i1 in alarm_runs(flags, merge_gap=ES_MERGE_H * 60):
        hit = []
        for cl, w, thr, sw, fm in comps:
            if not fm[i0:i1].any():
                continue
            seg = sw[np.unique(row[i0:i1])]
            seg = seg[~np.isnan(seg)]
            if seg.size == 0:
                continue
            j = int(np.argmax(np.abs(seg)))
            hit.append((float(abs(seg[j]) / thr), float(seg[j]), cl, w, thr))
        if not hit:
            continue
        hit.sort(key=lambda t: -t[0])
        ratio, dev, cl, w, thr = hit[0]
        nm = zone.points[cl["col"]].name
        more = dev > 0
        what = (f"{nm} draws {abs(dev) * 100:.0f}% of its running power {'more' if more else 'less'} than its "
                f"energy signature predicts for the lights, indoor and outdoor conditions ({w} h mean)")
        why = ("falling efficiency (COP): more electricity for the same load" if more else
               "lost capacity or a tripped unit: less delivered for the load")
        share: dict[str, float] = {}
        tot = sum(h[0] for h in hit) or 1.0
        for h in hit:
            p = zone.points[h[2]["col"]].name
            share[p] = max(share.get(p, 0.0), h[0] / tot)
        pts = sorted(share, key=lambda q: -share[q])
        out.append(_det(zone, i0, i1, category="equipment_degradation", detector="energy_signature",
                        score=ratio, threshold=1.0, points=pts, top=[(q, share[q]) for q in pts[:5]],
                        explanation=f"Since {_iso(int(zone.t_ns[i0]))} {what}: likely {why}.",
                        evidence={"regressors": fit["names"],
                                  "components": [{"point": zone.points[h[2]["col"]].name, "ratio": h[0],
                                                  "mean_residual_of_running_power": h[1], "window_h": h[3],
                                                  "threshold": h[4]} for h in hit],
                                  "false_alarm_target_per_zone_month": EQ_FA_TARGET}))
    return out


# ------------------------------------------------------------------ environmental
TRANSIENT_QUANTITIES = ("air_t", "air_rh", "co2", "dp")
"""Zone-climate quantities whose joint abrupt change marks an outside disturbance (a door or vent
opened: outdoor air mixes in, the room's pressure equalises)."""
TRANSIENT_LAG = 2
"""Span of the change statistic [min]: ``x(t) - x(t - 2)`` sees onsets spread over two minutes."""
LIGHTS_SETTLE_MIN = 15
"""Minutes after a lights step during which the climate settles and no transient is scored [min]."""
TRANSIENT_AFTERMATH_NS = 2 * 3600 * 10**9
"""After a transient the zone climate recovers for about two hours (CO2 enrichment refills a room
at a few hundred ppm per hour); lone-sensor drift starting then is not scored [ns]."""
TRANSIENT_Q = 0.9999
"""Quantile of the baseline's transient score taken as its normal extreme [-]."""
TRANSIENT_MARGIN = 1.5
"""Margin over that extreme [-]."""


def _lights_ref(base: ZoneMinutes) -> float | None:
    """The baseline's high PPFD (95th percentile) [µmol m⁻² s⁻¹]; None without PPFD."""
    if "ppfd" not in base.context or not np.any(~np.isnan(base.context["ppfd"])):
        return None
    return float(np.nanpercentile(base.context["ppfd"], 95))


def _after_lights_step(zz: ZoneMinutes, ref: float | None, before: int = 0) -> NDArray[np.bool_]:
    """Minutes from ``before`` minutes before to :data:`LIGHTS_SETTLE_MIN` after a step of the
    zone's PPFD (the recipe switching the lights) of more than 20 % of the baseline's high PPFD
    ``ref`` (:func:`_lights_ref`); all False without PPFD."""
    ppfd = zz.context.get("ppfd")
    out = np.zeros(zz.t_ns.size, dtype=bool)
    if ppfd is None or ref is None:
        return out
    if not ref > 0:
        return out
    d = np.abs(np.concatenate((np.full(TRANSIENT_LAG, 0.0), ppfd[TRANSIENT_LAG:] - ppfd[:-TRANSIENT_LAG])))
    step = np.nan_to_num(d) > 0.2 * ref
    near = np.convolve(step.astype(float), np.ones(LIGHTS_SETTLE_MIN + 1), mode="full")[:step.size] > 0
    for k in range(1, before + 1):
        near[:-k] |= step[k:]
    return near


def _lag_change(x: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.concatenate((np.full(TRANSIENT_LAG, np.nan), x[TRANSIENT_LAG:] - x[:-TRANSIENT_LAG]))


def _transient_fit(base: ZoneMinutes) -> tuple[list[str], list[float], float | None, float | None] | None:
    """Quantities scored, their baseline robust SD of the 2-minute change, the lights reference and
    the threshold (None: under a day of baseline scores); None with fewer than two quantities."""
    keys, sds, zbs = [], [], []
    for q in TRANSIENT_QUANTITIES:
        cols = base.columns(q)
        if not cols:
            continue
        dxb = _lag_change(np.asarray(_nanmedian(base.values[:, cols], axis=1), dtype=float))
        sd = _robust_sd(dxb)
        if not (np.isfinite(sd) and sd > 0):
            continue
        keys.append(q)
        sds.append(sd)
        zbs.append(dxb / sd)
    if len(keys) < 2:
        return None
    ref = _lights_ref(base)
    Zb = np.stack(zbs, axis=1)
    Zb[_after_lights_step(base, ref)] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        scb = np.nanmean(Zb ** 2, axis=1)
    ok = scb[~np.isnan(scb)]
    thr = TRANSIENT_MARGIN * float(np.quantile(ok, TRANSIENT_Q)) if ok.size >= 1440 else None
    return keys, sds, ref, thr


def detect_transients(zone: ZoneMinutes, *, baseline: ZoneMinutes | None = None,
                      cache: BaselineCache | None = BASELINE_CACHE) -> list[Detection]:
    """``environmental`` detections of abrupt joint changes of the zone climate (doors, vents):
    the mean squared robust z of the 2-minute changes of air temperature, humidity, CO2 and room
    pressure, above :data:`TRANSIENT_MARGIN` × its baseline :data:`TRANSIENT_Q` quantile."""
    base = _check_baseline(zone, baseline)
    return _transients(zone, base, memo_for(zone, base, cache))


def _transients(zone: ZoneMinutes, base: ZoneMinutes, memo: BaselineStats) -> list[Detection]:
    fit = memo.get("transient", lambda: _transient_fit(base))
    if fit is None or fit[3] is None:
        return []
    keys, sds, ref, thr = fit
    Z = np.stack([_lag_change(np.asarray(_nanmedian(zone.values[:, zone.columns(q)], axis=1), dtype=float)) / sd
                  for q, sd in zip(keys, sds)], axis=1)
    # the recipe's light switching steps the climate on purpose: no transient within
    # LIGHTS_SETTLE_MIN after a step of the zone's PPFD
    Z[_after_lights_step(zone, ref)] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        sc = np.nanmean(Z ** 2, axis=1)
    out = []
    with np.errstate(invalid="ignore"):
        flag = sc > thr
    for i0, i1 in alarm_runs(flag, merge_gap=10):
        a = max(0, i0 - TRANSIENT_LAG)
        parts = []
        top = []
        for q in keys:
            cols = zone.columns(q)
            x = np.asarray(_nanmedian(zone.values[a:i1 + 1, cols], axis=1), dtype=float)
            if np.all(np.isnan(x)):
                continue
            ch = float(np.nanmax(x) - np.nanmin(x))
            parts.append(f"{q} {ch:.3g} {zone.points[cols[0]].unit}")
            top.extend((zone.points[c].name, 1.0 / (len(keys) * len(cols))) for c in cols)
        out.append(_det(zone, a, i1, category="environmental", detector="transient",
                        score=float(np.nanmax(sc[i0:i1])), threshold=thr, points=[p for p, _ in top], top=top[:6],
                        explanation=(f"Abrupt joint change of the zone climate at {_iso(int(zone.t_ns[a]))} "
                                     f"(swing of {', '.join(parts)}): outside air coming in, e.g. a door or vent "
                                     f"left open."),
                        evidence={"quantities": keys, "peak_score": float(np.nanmax(sc[i0:i1])), "threshold": thr}))
    return out


def detect_environmental(zone: ZoneMinutes, model: FleetAutoencoder | None, *,
                         baseline: ZoneMinutes | None = None,
                         cache: BaselineCache | None = BASELINE_CACHE) -> list[Detection]:
    """``environmental`` detections: abrupt transients (:func:`detect_transients`) and the fleet
    autoencoder's reconstruction error (none of the latter without a model)."""
    base = _check_baseline(zone, baseline)
    return _environmental(zone, model, base, memo_for(zone, base, cache), baseline is not None)


def _environmental(zone: ZoneMinutes, model: FleetAutoencoder | None, base: ZoneMinutes, memo: BaselineStats,
                   has_baseline: bool) -> list[Detection]:
    trans = _transients(zone, base, memo)
    if model is None:
        return trans
    if has_baseline:
        s, err, m = model.score(zone, norm=memo.get("ae_norm", lambda: fit_norm(base)))
    else:
        s, err, m = model.score(zone)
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
    end = int(zone.t_ns[-1]) + MINUTE_NS
    out = [d for d in out if not any(_overlaps(d, t, end) for t in trans)]
    return sorted(trans + out, key=lambda d: d.start_ns)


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


def _irrigation_fit(base: ZoneMinutes) -> tuple | None:
    """The baseline's irrigation events: the flow threshold of an event, the event count, and the
    median and robust SD of each event statistic; None with too few events."""
    vc, fc = base.columns("vwc"), base.columns("flow")
    vwcb = np.asarray(_nanmedian(base.values[:, vc], axis=1), dtype=float) if vc else None
    fb = np.asarray(_nanmedian(base.values[:, fc], axis=1), dtype=float)
    if not np.any(fb > 0):
        return None
    on = 0.05 * float(np.nanpercentile(fb[fb > 0], 99))
    evb = _events(fb, on)
    if len(evb) < 2 * IRR_EVENTS:
        return None
    sb = _event_stats(fb, vwcb, evb)
    med = np.asarray(_nanmedian(sb, axis=0), dtype=float)
    sd = np.array([_robust_sd(sb[:, j]) for j in range(3)])
    return on, len(evb), med, sd


def detect_irrigation(zone: ZoneMinutes, *, baseline: ZoneMinutes | None = None,
                      cache: BaselineCache | None = BASELINE_CACHE) -> list[Detection]:
    """``irrigation`` detections from irrigation events and dry-back (module docstring)."""
    base = _check_baseline(zone, baseline)
    return _irrigation(zone, base, memo_for(zone, base, cache))


def _irrigation(zone: ZoneMinutes, base: ZoneMinutes, memo: BaselineStats) -> list[Detection]:
    out: list[Detection] = []
    vc = zone.columns("vwc")
    vwc = np.asarray(_nanmedian(zone.values[:, vc], axis=1), dtype=float) if vc else None
    labels = ("volume", "flow level", "dry-back rate")
    fc = zone.columns("flow")
    if not fc:
        return out
    # co-located flow meters measure the same line: their median is the zone's flow
    flow_z = np.asarray(_nanmedian(zone.values[:, fc], axis=1), dtype=float)
    fit = memo.get("irrigation", lambda: _irrigation_fit(base))
    if fit is None:
        return out
    on, n_evb, med, sd = fit
    ev = _events(flow_z, on)
    if not ev:
        return out
    st = _event_stats(flow_z, vwc, ev)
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
        else:  # floor: a tenth of the VWC sensors' stated accuracy per hour
            acc_v = float(np.nanmean([zone.points[v].accuracy for v in vc])) if vc else 1.0
            z[:, j] = dev / max(s_j, 0.1 * acc_v)
    run = np.full_like(z, np.nan)
    for k in range(len(ev)):
        run[k] = _nanmedian(z[max(0, k - IRR_EVENTS + 1):k + 1], axis=0)
    with np.errstate(invalid="ignore"):
        # volume and flow level raise the alarm; the dry-back rate is evidence (its baseline
        # spread is too small on clean substrates to be a trigger of its own)
        bad = np.nanmax(np.abs(np.nan_to_num(run[:, :2], nan=0.0)), axis=1) > IRR_K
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
        devs = np.abs(np.nan_to_num(z[first:k + 1, :2], nan=0.0)).max(axis=1) > IRR_K
        k0 = first + int(np.argmax(devs)) if devs.any() else k
        i0, i1 = ev[k0][0], ev[k1][1]
        seg = np.nan_to_num(run[k:k1 + 1, :2], nan=0.0)
        j = int(np.argmax(np.abs(seg).max(axis=0)))
        db = float(_nanmedian(z[k0:k1 + 1, 2])) if np.any(~np.isnan(z[k0:k1 + 1, 2])) else float("nan")
        zz = float(seg[np.argmax(np.abs(seg[:, j])), j])
        ratio = math.exp(float(_nanmedian(st[k0:k1 + 1, j])) - float(med[j])) if j < 2 else float("nan")
        what = f"irrigation {labels[j]} is {ratio:.2f}x the baseline" + (
            f" and the dry-back after it {db:+.1f} robust SD off the baseline's" if np.isfinite(db) else "")
        why = "clogged emitters or a restricted valve" if ratio < 1 else "a leak or a valve stuck open"
        nm = " / ".join(zone.points[f].name for f in fc)
        pts = [zone.points[f].name for f in fc] + ([zone.points[v].name for v in vc] if vc and np.isfinite(db) else [])
        out.append(_det(zone, i0, i1, category="irrigation", detector="dry_back", score=abs(zz) / IRR_K,
                        threshold=1.0, points=pts, top=[(zone.points[f].name, 1.0 / len(fc)) for f in fc],
                        explanation=(f"Over {k1 - k0 + 1} irrigation events since {_iso(int(zone.t_ns[i0]))} "
                                     f"{what} (on {nm}): likely {why}."),
                        evidence={"events": k1 - k0 + 1, "statistic": labels[j], "robust_z": zz,
                                  "ratio": ratio, "dry_back_robust_z": db,
                                  "baseline_median": float(med[j]), "baseline_events": n_evb}))
        k = k1 + 1
    return out


# ------------------------------------------------------------------ all four
def _overlaps(a: Detection, b: Detection, end_ns: int) -> bool:
    ae = end_ns if a.end_ns is None else a.end_ns
    be = end_ns if b.end_ns is None else b.end_ns
    return a.start_ns < be and b.start_ns < ae


def detect_zone(zone: ZoneMinutes, model: FleetAutoencoder | None = None, *,
                baseline: ZoneMinutes | None = None,
                cache: BaselineCache | None = BASELINE_CACHE) -> list[Detection]:
    """All four detectors on one zone, sorted by start; environmental detections that overlap a
    more specific one are dropped (module docstring). The baseline statistics are kept in
    ``cache`` (:data:`fleet.anomaly.baseline.BASELINE_CACHE` by default; None: derived afresh)."""
    if zone.t_ns.size == 0:
        return []
    base = _check_baseline(zone, baseline)
    memo = memo_for(zone, base, cache)
    specific = (_sensor_faults(zone, base, memo) + _equipment(zone, base, memo) + _irrigation(zone, base, memo))
    env = _environmental(zone, model, base, memo, baseline is not None)
    end = int(zone.t_ns[-1]) + MINUTE_NS
    # a lone sensor departing from the zone model right after an outside-air transient follows the
    # zone climate (CO2 recovering after a door), not a sensor fault
    trans = [e for e in env if e.detector == "transient"]
    specific = [d for d in specific if d.detector != "model_drift" or not any(
        t.start_ns <= d.start_ns <= (t.end_ns or end) + TRANSIENT_AFTERMATH_NS for t in trans)]
    env = [e for e in env if not any(_overlaps(e, s, end) for s in specific)]
    return sorted(specific + env, key=lambda d: (d.start_ns, d.category, d.detector))


def detect_facility(zones: Sequence[ZoneMinutes], model: FleetAutoencoder | None = None,
                    baseline: Sequence[ZoneMinutes] | dict[str, ZoneMinutes] | None = None, *,
                    cache: BaselineCache | None = BASELINE_CACHE) -> list[Detection]:
    """:func:`detect_zone` on each zone; ``baseline`` per zone id (a mapping, or a sequence matched by
    zone id); ``cache`` as for :func:`detect_zone`."""
    if baseline is None:
        bmap: dict[str, ZoneMinutes] = {}
    elif isinstance(baseline, dict):
        bmap = baseline
    else:
        bmap = {b.zone_id: b for b in baseline}
    out: list[Detection] = []
    for z in zones:
        out.extend(detect_zone(z, model, baseline=bmap.get(z.zone_id), cache=cache))
    return _drop_common_mode(out, zones)


COMMON_MODE_PEERS = 2
"""An equipment or irrigation detection is dropped when at least this many other zones of the
facility with a point of the same name depart the same way at the same time [-]. A unit's fault
or a clogged line is a rare, local event: two other rooms doing the same thing at once have a
common cause -- the weather, the recipe (a stage change of the dose or the setpoints), the
schedule -- that the rooms' own baselines do not know about. Applied with three or more like zones."""


def _direction(d: Detection) -> float:
    if d.detector == "energy_signature":
        return float(np.sign(d.evidence["components"][0]["mean_residual_of_running_power"]))
    r = d.evidence.get("ratio", float("nan"))
    return float(np.sign(r - 1.0)) if np.isfinite(r) else 0.0


def _drop_common_mode(dets: list[Detection], zones: Sequence[ZoneMinutes]) -> list[Detection]:
    """Drop equipment (``energy_signature``) and irrigation (``dry_back``) detections that
    :data:`COMMON_MODE_PEERS` or more like zones of the facility share (same point, same direction,
    overlapping in time): a common cause, not a fault of one zone."""
    cand = [d for d in dets if d.detector in ("energy_signature", "dry_back")]
    if len(cand) <= COMMON_MODE_PEERS:
        return dets
    have: dict[str, set[str]] = {}
    for z in zones:
        for p in z.points:
            have.setdefault(p.name, set()).add(z.zone_id)
    end = max(int(z.t_ns[-1]) for z in zones if z.t_ns.size) + MINUTE_NS
    drop = set()
    for d in cand:
        pt = d.points[0]
        peers = have.get(pt, set()) - {d.zone_id}
        if len(peers) < 2:
            continue
        same = {e.zone_id for e in cand if e.zone_id in peers and e.detector == d.detector and e.points[0] == pt
                and _direction(e) == _direction(d) and _overlaps(d, e, end)}
        if len(same) >= COMMON_MODE_PEERS:
            drop.add(id(d))
    return [d for d in dets if id(d) not in drop]
