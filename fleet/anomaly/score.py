"""Score any multivariate time series for anomalies, without look-ahead.

:func:`score_series` takes ``values`` (n rows, p columns, NaN allowed) and returns one ``score``
(higher = more anomalous, finite) and one ``is_anomaly`` flag per row, in order. The method is
general: nothing in it is fitted to Canopy's own data; every default is stated below with its
reason (and in ``docs/anomaly.md``, "Scoring any CSV").

Pipeline (each stage reads only *reference* rows chosen by the baseline mode):

1. **Features per column**: the value ``x``, its first difference ``d`` (against the last valid
   earlier value) and the log short-window activity ``v = log(median |d| over the last m rows + eps)``
   (``m`` = :data:`SHORT_WINDOW`); ``v`` collapses on a stuck/flat-lined signal and jumps on a
   variance burst, and (a median) ignores a single spike.
2. **Robust standardisation** of each feature against the reference rows: median and
   IQR/1.349 (the Gaussian-consistent interquartile scale), falling back to the standard
   deviation and then to a tiny floor when the IQR is zero, so a constant column makes any
   departure from its constant anomalous.
3. **Components** (raw statistics, converted to a nominal ``-log10 p``): per column ``|z_x|``,
   ``|z_d|``, ``|z_v|`` (two-sided Gaussian tail) and the median of ``z_x`` over the last ``m`` rows
   (catches small persistent shifts; one spike does not move it); across columns (p >= 2) the
   Mahalanobis distance of the
   ``z_x`` vector and of the ``z_d`` vector under a Ledoit-Wolf shrinkage covariance of the
   reference (chi-square tail, Wilson-Hilferty), which catches a broken correlation that no single
   column shows.
4. **Calibration**: every component is mapped to an empirical tail probability against the same
   component's values in a calibration pool of reference rows: empirical up to the pool's median,
   a generalised Pareto tail above it whose shape and scale come from the pool's 75th and 87.5th
   percentiles (:func:`_calibrate`), never rarer than the pool's own fraction of values >= v. The
   per-row maximum over components is calibrated the same way with an exponential tail above the
   pool's 90th percentile (scale ``median(excess) / ln 2``). The final ``score`` is ``-log10`` of
   that calibrated tail probability: 3 means "as extreme as one normal row in a thousand".
   ``is_anomaly = score >= -log10(false_alarm_rate)``.

Baseline modes:

* ``baseline_rows=N``: the reference is the first N rows (normal operation).
  Baseline rows are scored out of sample with :data:`BASELINE_FOLDS` contiguous folds (each fold
  by statistics from the other folds, calibrated against the other folds' held-out values); later
  rows use the statistics of the whole baseline, calibrated against all held-out baseline values.
* default (``None``): a trailing window. Rows are processed in blocks of ``B = window // 20`` rows
  (:data:`REFRESH_FRACTION`); block ``[s, s+B)`` is standardised with statistics and covariances
  from rows ``[s-W, s)`` (``W`` = ``window``) and calibrated against pools from rows
  ``[s-4W, s)`` (:data:`CALIBRATION_WINDOWS`, refitted every :data:`CALIBRATION_REFIT` blocks,
  leaving out rows that scored beyond :data:`EXCLUDE_FACTOR` x the threshold); the short-window
  features look back only. So ``score[t]`` and ``is_anomaly[t]`` depend on rows ``<= t`` only.
  Rows before enough history (:data:`MIN_REFERENCE` reference rows, :data:`MIN_CALIBRATION` pool
  values) get score 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

DEFAULT_FALSE_ALARM_RATE = 1e-3
"""Default false-alarm rate [fraction of normal rows]: one alarm per thousand normal rows, the
usual operating point of unsupervised detectors on NAB/Yahoo-style benchmarks (a daily series of
1-minute rows then raises about 1.4 false alarms a day)."""

DEFAULT_WINDOW = 1000
"""Trailing reference window of the default (online) mode [rows]. Long enough for stable robust
quantiles and a calibration tail with about 100 exceedances; short enough that slow trends and
level changes are absorbed after a few hundred rows. Independent of the file length, so appending
rows never changes earlier scores."""

REFRESH_FRACTION = 20
"""Online mode: statistics are refitted every ``window // 20`` rows (50 rows at the default
window): a row is scored with statistics at most 5 % of a window old, and the block-wise refit keeps
a 300 000-row file fast."""

MIN_REFERENCE = 32
"""Fewest valid reference rows for a statistic or calibration pool [rows]; below it the row scores 0."""

SHORT_WINDOW = 10
"""Trailing window of the activity and mean-shift features [rows]: the mean of 10 standardised
values has standard deviation 1/sqrt(10) = 0.32, so a persistent shift of about 1.5 robust
standard deviations stands out within 10 rows; a stuck signal is seen after 10 identical values."""

BASELINE_FOLDS = 5
"""Contiguous folds for scoring the baseline rows out of sample (each fold is 20 % of the baseline)."""

TAIL_QUANTILE = 0.9
"""Calibration of the combined maximum: the pool's 90th percentile starts the exponential tail
(peaks over threshold with 10 % of the pool as exceedances, a standard choice for POT tail fits)."""

MIN_EXCESS = 10
"""Fewest exceedances for a fitted tail; with fewer the exponential with the nominal scale 1/ln 10
(that of a calibrated -log10 p) is used."""

GPD_QUANTILE = 0.5
"""Components: the generalised Pareto tail starts at the pool's median, so its shape comes from the
pool's 75th and 87.5th percentiles (a Pickands-type quantile estimate) and survives up to 12.5 %
anomalous rows in the pool; long events (drifts, stuck sensors) in the trailing pool would inflate
a shape read from the top few per cent. The component values are nominal -log10 p, exactly
exponential over their whole range for correctly modelled data, so the upper half is a fair
sample of the tail's shape."""

XI_MAX = 2.0
"""Largest GPD shape of a calibration tail. The components are nominal -log10 p, which grow like
z^2, so a power-law tail P(|z| > t) ~ t^-a becomes shape 2/a: 2 covers Cauchy-like (a = 1) data.
The shape is clipped at 0 from below: a bounded (light) tail is treated as exponential, the
conservative side."""

MIN_CALIBRATION = 100
"""Fewest pool values for a calibration [rows]: 10 exceedances above the 90th percentile, the
least for a usable tail scale. Rows scored before a pool is that large get score 0."""

SCORE_CAP = 1000.0
"""Largest score returned (-log10 p); keeps every score finite."""

Z_CLIP_FIT = 5.0
"""Standardised values are clipped to +-5 before fitting a covariance, so a few anomalous
reference rows cannot dominate it."""

LN10 = math.log(10.0)


@dataclass
class ScoreResult:
    """One score and flag per input row, plus what the scorer used."""

    score: NDArray[np.float64]
    is_anomaly: NDArray[np.int8]
    threshold: float
    false_alarm_rate: float
    mode: str
    used_columns: list[int]
    components: list[str]
    warnings: list[str] = field(default_factory=list)
    component_scores: NDArray[np.float64] | None = None


class ScoreInputError(ValueError):
    """The arrays or options handed to the scorer are unusable (the message says which and why)."""


# --------------------------------------------------------------------------- small numerics


def _col_quantiles(a: NDArray, qs: tuple[float, ...]) -> tuple[NDArray, NDArray, NDArray]:
    """Per-column linear-interpolated quantiles of ``a`` (m, k) ignoring NaN.

    Returns (quantiles (len(qs), k), sorted a with NaN last, count of valid values per column)."""
    s = np.sort(a, axis=0)
    cnt = np.sum(~np.isnan(a), axis=0)
    out = np.full((len(qs), a.shape[1]), np.nan)
    ok = cnt > 0
    if not ok.any():
        return out, s, cnt
    cols = np.nonzero(ok)[0]
    c = cnt[cols]
    for i, q in enumerate(qs):
        pos = q * (c - 1)
        lo = np.floor(pos).astype(np.int64)
        hi = np.minimum(lo + 1, c - 1)
        w = pos - lo
        out[i, cols] = s[lo, cols] * (1 - w) + s[hi, cols] * w
    return out, s, cnt


def _nominal_gauss(z: NDArray) -> NDArray:
    """-log10 of the two-sided standard normal tail of ``|z|`` (NaN stays NaN)."""
    from scipy.special import log_ndtr

    return -(math.log(2.0) + log_ndtr(-np.abs(z))) / LN10


def _nominal_chi2(d2: NDArray, dof: int) -> NDArray:
    """-log10 of the chi-square(dof) upper tail of ``d2`` by the Wilson-Hilferty cube-root normal
    approximation (Wilson & Hilferty 1931), accurate to a few per cent of the exponent in the tail."""
    from scipy.special import log_ndtr

    a = 2.0 / (9.0 * dof)
    z = (np.cbrt(np.maximum(d2, 0.0) / dof) - (1.0 - a)) / math.sqrt(a)
    return -log_ndtr(-z) / LN10


def _ledoit_wolf_precision(z: NDArray) -> tuple[NDArray, NDArray] | None:
    """Mean and inverse of the Ledoit-Wolf (2004) shrinkage covariance of the rows of ``z``
    (NaN rows dropped, entries clipped to +-:data:`Z_CLIP_FIT`); None when too few rows."""
    z = z[~np.isnan(z).any(axis=1)]
    m, p = z.shape
    if m < max(MIN_REFERENCE, p + 2):
        return None
    z = np.clip(z, -Z_CLIP_FIT, Z_CLIP_FIT)
    mu = z.mean(axis=0)
    x = z - mu
    s = x.T @ x / m
    nu = np.trace(s) / p
    d2 = np.sum((s - nu * np.eye(p)) ** 2)
    b2_bar = (np.sum(np.sum(x * x, axis=1) ** 2) / m - np.sum(s * s)) / m
    shrink = 0.0 if d2 <= 0 else min(max(b2_bar / d2, 0.0), 1.0)
    cov = shrink * nu * np.eye(p) + (1.0 - shrink) * s
    cov += 1e-6 * max(nu, 1e-12) * np.eye(p) + 1e-12 * np.eye(p)
    return mu, np.linalg.inv(cov)


def _fit_calibration(pool: NDArray, shape: bool = True) -> list[tuple | None]:
    """Per column of ``pool`` (m, k): (sorted valid values, u, xi, sigma, pi_u), or None when the
    column has fewer than :data:`MIN_CALIBRATION` values. ``shape=False``: exponential tail (xi = 0).
    See :func:`_calibrate`."""
    qv, s, cnt = _col_quantiles(pool, (GPD_QUANTILE if shape else TAIL_QUANTILE,))
    out: list[tuple | None] = []
    for j in range(pool.shape[1]):
        c = int(cnt[j])
        if c < MIN_CALIBRATION:
            out.append(None)
            continue
        sj = np.ascontiguousarray(s[:c, j])
        u = float(qv[0, j])
        i0 = int(np.searchsorted(sj, u, side="right"))
        exc = sj[i0:] - u
        xi, sigma = 0.0, 1.0 / LN10
        if len(exc) >= MIN_EXCESS:
            q50, q75 = np.quantile(exc, (0.5, 0.75))
            if q50 > 0:
                ratio = q75 / q50 - 1.0
                xi = min(max(math.log2(ratio), 0.0), XI_MAX) if (ratio > 0 and shape) else 0.0
                sigma = q50 * xi / (2.0**xi - 1.0) if xi > 1e-9 else q50 / math.log(2.0)
        out.append((sj, u, xi, max(sigma, 1e-3 / LN10), (len(exc) + 1.0) / (c + 1.0)))
    return out


def _apply_calibration(fit: list[tuple | None], vals: NDArray) -> NDArray:
    """Calibrated -log10 p of ``vals`` under ``fit``; NaN where the value is NaN or the column has no fit."""
    out = np.full(vals.shape, np.nan)
    for j, f in enumerate(fit):
        if f is None:
            continue
        sj, u, xi, sigma, pi_u = f
        v = vals[:, j]
        ok = ~np.isnan(v)
        if not ok.any():
            continue
        vv = v[ok]
        c = len(sj)
        ge = c - np.searchsorted(sj, vv, side="left")
        logp = np.log((ge + 1.0) / (c + 1.0))
        above = vv > u
        if above.any():
            x = (vv[above] - u) / sigma
            tail = -x if xi <= 1e-9 else -np.log1p(xi * x) / xi
            floor = np.log(np.maximum(ge[above], 1e-300) / (c + 1.0))  # never rarer than the pool shows
            logp[above] = np.maximum(math.log(pi_u) + tail, floor)
        out[ok, j] = np.clip(-logp / LN10, 0.0, SCORE_CAP)
    return out


def _calibrate(pool: NDArray, vals: NDArray, shape: bool = True) -> NDArray:
    """Calibrated -log10 tail probability of ``vals`` (t, k) against ``pool`` (m, k), per column.

    Empirical tail (count of pool >= v, +1 smoothed) up to the pool's :data:`GPD_QUANTILE`
    quantile ``u`` (``shape=False``: :data:`TAIL_QUANTILE`, and xi = 0 with
    ``sigma = median(excess) / ln 2``); above ``u`` a generalised Pareto tail ``pi_u * (1 + xi (v-u)/sigma)^(-1/xi)``
    (peaks over threshold, Pickands 1975) fitted from the median and upper quartile of the
    excesses: for a GPD ``Q75/Q50 = 2^xi + 1``, so ``xi = log2(Q75/Q50 - 1)`` clipped to
    ``[0, XI_MAX]`` and ``sigma = Q50 xi / (2^xi - 1)`` (``Q50 / ln 2`` at ``xi = 0``, the
    exponential). Quantiles of the excesses resist a few anomalous pool values. Above ``u`` the
    probability is never below the pool's own fraction of values >= v (ties and atoms of
    quantised data stay as common as they are). NaN values, and
    columns whose pool has fewer than :data:`MIN_CALIBRATION` values, give NaN (no evidence)."""
    if vals.shape[0] == 0:
        return np.full(vals.shape, np.nan)
    return _apply_calibration(_fit_calibration(pool, shape), vals)


# --------------------------------------------------------------------------- the scorer


def _features(x: NDArray) -> NDArray:
    """(n, 3p) raw features [x | d | v] for values ``x`` (n, p); look back only."""
    import pandas as pd

    n, p = x.shape
    df = pd.DataFrame(x)
    prev = df.ffill().shift(1).to_numpy()
    d = x - prev
    med_abs = pd.DataFrame(np.abs(d)).rolling(SHORT_WINDOW, min_periods=max(2, SHORT_WINDOW // 2)).median().to_numpy()
    eps = 1e-9 * (1.0 + np.abs(np.nan_to_num(prev)))
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.log(med_abs + eps)
    return np.concatenate([x, d, v], axis=1)


def _loc_scale(ref: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Median and robust scale per column of ``ref`` (m, k): IQR/1.349, else std, else a floor.
    Also the count of valid values."""
    q, _, cnt = _col_quantiles(ref, (0.25, 0.5, 0.75))
    med = q[1]
    scale = (q[2] - q[0]) / 1.349
    bad = ~(scale > 0)
    if bad.any():
        with np.errstate(invalid="ignore", divide="ignore"):
            scale[bad] = np.nanstd(ref[:, bad], axis=0) if ref.shape[0] else np.nan
    floor = 1e-9 * (1.0 + np.abs(np.nan_to_num(med)))
    scale = np.where(scale > floor, scale, floor)
    return med, scale, cnt


EXCLUDE_FACTOR = 2.0
"""Online mode: a row whose score reaches twice the threshold (tail probability <= rate^2, 1e-6 at
the default rate) is left out of later calibration pools. Cutting the normal tail there changes
the fitted tail negligibly, while excluding every flagged row would truncate the tail, lower the
bar and feed back into ever more flags."""

CALIBRATION_REFIT = 4
"""Online mode: the calibration tails are refitted every 4 blocks (200 rows at the default window),
a twentieth of the 4000-row pool they are fitted on; refitting every block would cost 4x the time
for no visible change."""

CALIBRATION_WINDOWS = 4
"""Online mode: the calibration pools reach back this many windows (4000 rows at the default
window). Calibrated values are already standardised, so an older pool is still comparable, and a
4x larger pool makes the extrapolated tail (and so the false-alarm rate) about half as noisy."""


def _warmup_rows(window: int) -> int:
    """Rows before the first non-zero score in the trailing-window mode (no NaN): statistics need
    MIN_REFERENCE rows, then each of the two calibrations MIN_CALIBRATION pool values, on the block grid."""
    step = max(1, window // REFRESH_FRACTION)
    up = lambda r: -(-r // step) * step  # noqa: E731
    return up(MIN_REFERENCE) + 2 * up(MIN_CALIBRATION)


@dataclass
class _Group:
    rows: slice | NDArray  # target rows
    ref: slice | NDArray  # reference rows (statistics, covariance)
    pool: slice | NDArray  # calibration pool rows


def _groups(n: int, baseline_n: int | None, window: int) -> list[_Group]:
    if baseline_n is None:
        step = max(1, window // REFRESH_FRACTION)
        return [_Group(slice(s, min(s + step, n)), slice(max(0, s - window), s),
                       slice(max(0, s - CALIBRATION_WINDOWS * window), s)) for s in range(0, n, step)]
    k = BASELINE_FOLDS if baseline_n >= BASELINE_FOLDS * MIN_REFERENCE else 2
    edges = np.linspace(0, baseline_n, k + 1).round().astype(int)
    out = []
    base = np.arange(baseline_n)
    for f in range(k):
        a, b = edges[f], edges[f + 1]
        other = np.concatenate([base[:a], base[b:]])
        out.append(_Group(slice(a, b), other, other))
    if baseline_n < n:
        out.append(_Group(slice(baseline_n, n), slice(0, baseline_n), slice(0, baseline_n)))
    return out


def score_series(values: NDArray, *, baseline_rows: int | None = None,
                 false_alarm_rate: float = DEFAULT_FALSE_ALARM_RATE, window: int = DEFAULT_WINDOW,
                 column_names: list[str] | None = None, keep_components: bool = False) -> ScoreResult:
    """Score every row of ``values`` (n,) or (n, p); see the module docstring for the method.

    ``baseline_rows``: fit on the first N rows as normal operation (rows inside are scored out of
    sample); None: trailing-window mode with no look-ahead. ``false_alarm_rate`` in (0, 0.5):
    the fraction of normal rows allowed to be flagged. ``window`` [rows] only for the default mode.
    """
    x = np.asarray(values, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ScoreInputError(f"values must be 1-D or 2-D (rows, columns), got shape {x.shape}")
    n, p0 = x.shape
    names = column_names or [f"column{j + 1}" for j in range(p0)]
    if not (0.0 < false_alarm_rate < 0.5):
        raise ScoreInputError(f"false_alarm_rate must be in (0, 0.5), got {false_alarm_rate}")
    if window < 2 * MIN_REFERENCE:
        raise ScoreInputError(f"window must be at least {2 * MIN_REFERENCE} rows, got {window}")
    if baseline_rows is not None:
        if baseline_rows < 2 * MIN_REFERENCE:
            raise ScoreInputError(f"baseline must cover at least {2 * MIN_REFERENCE} rows, got {baseline_rows}")
        if baseline_rows > n:
            raise ScoreInputError(f"baseline_rows={baseline_rows} exceeds the {n} rows of the series")
    x = np.where(np.isfinite(x), x, np.nan)
    warnings: list[str] = []
    used = [j for j in range(p0) if not np.isnan(x[:, j]).all()]
    for j in range(p0):
        if j not in used:
            warnings.append(f"column {names[j]!r} has no numeric value; ignored")
    threshold = -math.log10(false_alarm_rate)
    mode = "online" if baseline_rows is None else "baseline"
    if not used or n == 0:
        if not used and p0:
            warnings.append("no usable column: every score is 0")
        return ScoreResult(np.zeros(n), np.zeros(n, np.int8), threshold, false_alarm_rate, mode, used, [], warnings)
    x = x[:, used]
    p = len(used)
    if baseline_rows is not None:
        for j in range(p):
            if np.isnan(x[:baseline_rows, j]).all():
                warnings.append(f"column {names[used[j]]!r} has no value inside the baseline: it is scored "
                                "against a tiny scale, so any value is anomalous")
    feats = _features(x)
    groups = _groups(n, baseline_rows, window)

    # stage 2: robust standardisation
    z = np.full_like(feats, np.nan)
    for g in groups:
        ref = feats[g.ref]
        if ref.shape[0] < MIN_REFERENCE:
            continue
        med, scale, cnt = _loc_scale(ref)
        zz = (feats[g.rows] - med) / scale
        zz[:, cnt < MIN_REFERENCE] = np.nan
        z[g.rows] = zz
    zx, zd, zv = z[:, :p], z[:, p:2 * p], z[:, 2 * p:]
    import pandas as pd

    # the median of SHORT_WINDOW standard normals has sd ~ 1.2533/sqrt(m) (asymptotic median variance)
    zbar = pd.DataFrame(zx).rolling(SHORT_WINDOW, min_periods=max(2, SHORT_WINDOW // 2)).median().to_numpy()
    zbar = zbar * (math.sqrt(SHORT_WINDOW) / 1.2533)
    comps = [_nominal_gauss(zx), _nominal_gauss(zd), _nominal_gauss(zv), _nominal_gauss(zbar)]
    comp_names = ([f"level:{names[j]}" for j in used] + [f"step:{names[j]}" for j in used]
                  + [f"activity:{names[j]}" for j in used] + [f"shift:{names[j]}" for j in used])

    # stage 3: multivariate components
    if p >= 2:
        for label, zz in (("mahalanobis:level", zx), ("mahalanobis:step", zd)):
            d2 = np.full(n, np.nan)
            for g in groups:
                fit = _ledoit_wolf_precision(zz[g.ref])
                if fit is None:
                    continue
                mu, prec = fit
                t = zz[g.rows]
                valid = ~np.isnan(t).all(axis=1)
                c = np.where(np.isnan(t), 0.0, t - mu)
                d2g = np.einsum("ij,jk,ik->i", c, prec, c)
                d2g[~valid] = np.nan
                d2[g.rows] = d2g
            comps.append(_nominal_chi2(d2, p)[:, None])
            comp_names.append(label)
    raw = np.concatenate(comps, axis=1)

    # stage 4: per-component calibration, then calibration of the maximum.
    # A component without a calibration (too few reference rows) is NaN, not 0: "no evidence" must
    # not enter later pools as a value. fmax ignores NaN and gives NaN only when all are NaN.
    cal = np.full_like(raw, np.nan)
    score = np.zeros(n)
    if baseline_rows is not None:
        for g in groups:
            cal[g.rows] = _calibrate(raw[g.pool], raw[g.rows])
        comb = np.fmax.reduce(cal, axis=1)
        for g in groups:
            score[g.rows] = _calibrate(comb[g.pool][:, None], comb[g.rows][:, None], shape=False)[:, 0]
    else:
        # Online, rows that scored beyond EXCLUDE_FACTOR x the threshold (p <= far^2) are left out of
        # later calibration pools, so clear anomalies do not raise the bar for the next ones; the
        # statistics of stages 2-3 still use every row, so a lasting change of level is absorbed.
        excl = EXCLUDE_FACTOR * threshold
        comb = np.full(n, np.nan)
        b = 0
        while b < len(groups):
            # refit on the schedule (every CALIBRATION_REFIT blocks), and at every block while some
            # fit still lacks data (warm-up); one fit serves all rows up to the next refit
            g = groups[b]
            pool = np.arange(g.pool.start, g.pool.stop)
            pool = pool[score[pool] < excl]
            fit_c = _fit_calibration(raw[pool])
            fit_s = _fit_calibration(comb[pool][:, None], shape=False)
            complete = fit_s[0] is not None and all(f is not None for f in fit_c)
            b_end = min(len(groups), (b // CALIBRATION_REFIT + 1) * CALIBRATION_REFIT) if complete else b + 1
            rows = slice(g.rows.start, groups[b_end - 1].rows.stop)
            cal[rows] = _apply_calibration(fit_c, raw[rows])
            c = np.fmax.reduce(cal[rows], axis=1)
            comb[rows] = c
            score[rows] = np.nan_to_num(_apply_calibration(fit_s, c[:, None])[:, 0], nan=0.0)
            b = b_end
    score = np.nan_to_num(score, nan=0.0, posinf=SCORE_CAP, neginf=0.0)
    flags = (score >= threshold).astype(np.int8)
    if n and not score.any():
        warnings.append(f"no row had enough history to be scored (every score is 0): the trailing-window mode needs "
                        f"about {_warmup_rows(window)} rows"
                        if baseline_rows is None else "no row could be scored (every score is 0)")
    return ScoreResult(score, flags, threshold, false_alarm_rate, mode, used, comp_names, warnings,
                       np.nan_to_num(cal, nan=0.0) if keep_components else None)
