"""Server-side data-quality checks at ingest: stuck, out-of-range, stale, gap and spike.

A sender flags what it knows (quality bits ``stale``, ``out_of_range``, ``device_fault``); these
checks find what it does not, from the values and times alone, with thresholds taken from the
point catalogue of the channel (:class:`twin.telemetry.schema.PointInfo`: quantity, unit,
interface, stated accuracy) and from the zone's own sample spacing. Nothing is tuned per file.

Checks (one event per point, check and contiguous episode; ``docs/ingest.md`` "Data quality")

``stuck``
    A run of bit-identical consecutive readings that a working sensor is unlikely to produce.
    With noise of standard deviation :math:`\\sigma` and a quantisation step :math:`q`, two
    consecutive readings of a steady value fall in the same step with probability

    .. math:: P_= = \\operatorname{erf}\\!\\Big(\\frac{r}{\\sqrt2}\\Big)
              - \\frac{2}{r\\sqrt{2\\pi}}\\big(1 - e^{-r^2/2}\\big), \\qquad r = \\frac{q}{\\sigma\\sqrt2}

    (the difference of two readings is :math:`N(0, 2\\sigma^2)`; the steady value's position in
    its step is uniform). ``N`` identical readings in a row then have probability
    :math:`P_=^{N-1}`; a run is stuck when :math:`P_=^{N-1} \\le \\alpha` (``stuck_alpha``), when it
    has at least ``stuck_min_samples`` readings and lasts at least ``stuck_min_s``.
    :math:`\\sigma` = ``noise_fraction`` × the stated standard uncertainty :math:`u_c = a/k`
    (absolute accuracy) or :math:`a|x|/k` (relative accuracy, at the held value :math:`x`); a
    sensor whose stated noise at the held value is zero (a relative-accuracy sensor reading 0:
    lights off, a pump off) is never stuck. :math:`q` is the interface's resolution
    (``resolution X`` in the interface text; an analog span over ``analog_adc_bits``; ``float32``:
    none), capped by the smallest non-zero change seen on the point in the file (an upper bound
    of the real step, so the cap never makes the check more eager than the data allow); for an
    interface that states neither, the stated accuracy.
``out_of_range``
    Readings below the low or above the high end of the point's range: the span written in the
    interface text (``4-20 mA -20..60 degC``), else the transmitter span of the quantity in the
    paper's Table I (:data:`twin.spec.sensors.TABLE_I`, same unit). Points with neither have no
    range check.
``stale``
    A point with no valid reading (NaN: missing) for longer than ``gap_factor`` × the zone's
    expected sample interval, while the zone's messages go on. The missing span runs from the
    last valid reading before to the next one after (one interval beyond the file's first or
    last sample where the file starts or ends missing).
``gap``
    No message of the zone for longer than ``gap_factor`` × the expected interval: the breaks
    between the file's coverage intervals (:func:`backend.ingest.coverage.coverage_intervals`),
    one event per zone (``point_id`` NULL).
``spike``
    A transient of 1 to ``spike_max_samples`` samples: every sample departs from the baseline
    (mean of the sample before and the sample after) to the same side by more than the
    threshold, and the samples before and after agree within it. Threshold
    :math:`\\theta = K\\max(u_c(x_b), \\hat\\sigma) + 2q`, :math:`K` = ``spike_k``, with the
    robust noise :math:`\\hat\\sigma = 1.4826\\,\\mathrm{median}|\\Delta x| / \\sqrt2` of the
    point's non-zero first differences in the batch (63 evenly spaced rows of a batch of about
    262,000 values; zeros left out so that held stretches do not pull it down, and the previous
    batch's estimate kept where most changes are zero): a jump must beat
    both the sensor's stated uncertainty and its observed noise. A step (a change that stays) is
    never a spike, whatever its size.

The expected interval is the median spacing of the zone's samples in the file's first batch
(the coverage rule's period). State carried between batches per zone: the last 4 rows (spike
windows), the open run of each point per check (start, count, value), the smallest non-zero
change per point; episodes that cross batch boundaries are reported once, whole.

Everything is vectorised over the batch arrays (``n_samples × n_points``); Python runs per
episode only, and episodes per point and check are bounded (``max_episodes``: later ones merge
into the last, which says how many it holds).
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twin.telemetry.schema import PointInfo

CODES = ("stuck", "out_of_range", "stale", "gap", "spike")
"""Codes of server-checked quality events (``ingest_events.code``, ``kind='quality'``)."""
SOURCE = "server"
"""``detail.source`` of server-checked events (sender-flagged events carry no ``source``)."""
_MAD_TO_SIGMA = 1.4826
"""σ of a normal distribution per unit of its median absolute deviation [-]."""
_TAIL = 4
_NOISE_ROWS = 63
"""First differences per point and batch behind the noise estimate (evenly spaced rows) [-]:
the median of 63 has a relative standard error of about 16 %, well inside the spike threshold's
margin (8 × the noise)."""


@dataclass(frozen=True, slots=True)
class QualityPolicy:
    """Thresholds of the server-side checks (rationale in the module docstring and ``docs/ingest.md``).

    Parameters
    ----------
    coverage_factor : float
        ``k`` of a stated ± accuracy, ``u_c = a / k`` (GUM §6.2-6.3: ≈95 % bound; the
        measurement model's :data:`twin.sensors.measurement.COVERAGE_FACTOR`) [-].
    noise_fraction : float
        Sample-to-sample noise of a working sensor, as a fraction of ``u_c`` [-]. The twin's
        measurement model puts half the variance in a fixed bias (noise ``0.71 u_c``); 0.5 assumes
        less noise than that, which makes repeated readings more likely and the stuck check
        slower to fire (our assumption: Table I states accuracy, not noise).
    stuck_alpha : float
        Largest probability that a working sensor repeats one reading ``N - 1`` times in a row [-]:
        1e-9: at most one run starts per sample, so at most one false episode per ~400
        zone-days of 1 Hz samples of 30 points.
    stuck_min_samples : int
        Fewest identical readings of a stuck episode [-].
    stuck_min_s : float
        Shortest stuck episode [s]: edge pollers repeat a last good register through a few
        retries of ~10 s; a hold must outlast that to be blamed on the sensor (our assumption).
    analog_adc_bits : int
        ADC resolution assumed for analog (4-20 mA, 0-10 V) inputs [bit]: 12, the coarser of the
        common 12/16-bit cards (a coarser step only makes the stuck check more cautious).
    spike_k : float
        Spike threshold in units of the larger of ``u_c`` and the observed noise [-]. 8: a
        Gaussian departure beyond it is a ≤1e-10 event per sample, while the twin's injected
        spikes (5-20 × the stated accuracy, i.e. ≥ 10 ``u_c``) clear it.
    spike_max_samples : int
        Longest spike [samples]; a longer excursion is a level change, not a spike.
    gap_factor : float
        Stale and gap threshold in expected sample intervals [-] (the coverage rule's, from
        :class:`backend.ingest.pipeline.IngestPolicy`).
    max_episodes : int
        Most events per point and check per file [-]; later episodes merge into the last one.
    """

    coverage_factor: float = 2.0
    noise_fraction: float = 0.5
    stuck_alpha: float = 1e-9
    stuck_min_samples: int = 5
    stuck_min_s: float = 60.0
    analog_adc_bits: int = 12
    spike_k: float = 8.0
    spike_max_samples: int = 3
    gap_factor: float = 3.0
    max_episodes: int = 1000


# ---------------------------------------------------------------------------------- limits

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_SPAN_RE = re.compile(rf"(?<![\w.])({_NUM})\s*\.\.\s*({_NUM})")
_RES_RE = re.compile(rf"\bresolution\s+({_NUM})")
_ANALOG_RE = re.compile(r"4\s*-\s*20\s*mA|0\s*-\s*10\s*V", re.IGNORECASE)


@dataclass(frozen=True)
class PointLimits:
    """Per-point thresholds of a zone's catalogue (arrays of shape (p,), in the points' units).

    ``lo``/``hi``: range (NaN: none); ``acc_abs``/``acc_rel``: stated accuracy split by kind (NaN
    where unknown; the other one 0); ``step_abs``/``step_rel``: quantisation step, absolute or as
    a fraction of the reading (assumed equal to the accuracy where the interface says nothing).
    """

    lo: NDArray[np.float64]
    hi: NDArray[np.float64]
    range_source: tuple[str, ...]
    acc_abs: NDArray[np.float64]
    acc_rel: NDArray[np.float64]
    step_abs: NDArray[np.float64]
    step_rel: NDArray[np.float64]
    step_source: tuple[str, ...]


@functools.lru_cache(maxsize=None)
def _table_i_span(quantity: str, unit: str) -> tuple[float, float] | None:
    from twin.spec.sensors import TABLE_I

    row = TABLE_I.get(quantity)
    if row is None or row.unit != unit:
        return None
    return float(row.scale[0]), float(row.scale[1])


def point_limits(points: Sequence[PointInfo], policy: QualityPolicy | None = None) -> PointLimits:
    """Range, accuracy and quantisation of each point, from its catalogue entry (cached per
    catalogue: every file of a zone carries the same one)."""
    return _point_limits(tuple(points), policy or QualityPolicy())


@functools.lru_cache(maxsize=256)
def _point_limits(points: tuple[PointInfo, ...], policy: QualityPolicy) -> PointLimits:
    n = len(points)
    lo, hi = np.full(n, np.nan), np.full(n, np.nan)
    acc_abs, acc_rel = np.zeros(n), np.zeros(n)
    step_abs, step_rel = np.zeros(n), np.zeros(n)
    rsrc, ssrc = [], []
    for i, p in enumerate(points):
        a = float(p.accuracy)
        if not (math.isfinite(a) and a >= 0):
            acc_abs[i] = acc_rel[i] = np.nan
        elif p.accuracy_kind == "relative":
            acc_rel[i] = a
        else:
            acc_abs[i] = a
        iface = p.interface or ""
        span = _SPAN_RE.search(iface)
        if span is not None and float(span.group(1)) < float(span.group(2)):
            lo[i], hi[i] = float(span.group(1)), float(span.group(2))
            rsrc.append("interface span")
        elif (t := _table_i_span(p.quantity, p.unit)) is not None:
            lo[i], hi[i] = t
            rsrc.append("Table I transmitter span")
        else:
            rsrc.append("none")
        res = _RES_RE.search(iface)
        if res is not None and float(res.group(1)) > 0:
            step_abs[i] = float(res.group(1))
            ssrc.append("interface resolution")
        elif span is not None and _ANALOG_RE.search(iface) and np.isfinite(lo[i]):
            step_abs[i] = (hi[i] - lo[i]) / (2 ** policy.analog_adc_bits - 1)
            ssrc.append(f"analog span / {policy.analog_adc_bits}-bit ADC")
        elif "float32" in iface or "float64" in iface:
            ssrc.append("float")
        else:  # nothing stated: assume readings are not finer than the stated accuracy
            step_abs[i], step_rel[i] = acc_abs[i], acc_rel[i]
            ssrc.append("stated accuracy")
    return PointLimits(lo=lo, hi=hi, range_source=tuple(rsrc), acc_abs=acc_abs, acc_rel=acc_rel,
                       step_abs=step_abs, step_rel=step_rel, step_source=tuple(ssrc))


def p_repeat(step: NDArray[np.float64], sigma: NDArray[np.float64]) -> NDArray[np.float64]:
    """Probability that two readings of a steady value with noise ``sigma`` fall in one step
    ``step`` of the quantiser (module docstring); 1 where ``sigma == 0``, NaN where unknown."""
    step = np.asarray(step, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = step / (sigma * math.sqrt(2.0))
        erf = np.array([math.erf(x) if math.isfinite(x) else (1.0 if x > 0 else float("nan"))
                        for x in np.ravel(r / math.sqrt(2.0)).tolist()]).reshape(np.shape(r))
        p = erf - 2.0 / (r * math.sqrt(2.0 * math.pi)) * -np.expm1(-0.5 * r * r)
    p = np.where(step == 0, 0.0, p)
    p = np.where((sigma == 0) & (step > 0), 1.0, p)
    return np.where(np.isnan(sigma) | np.isnan(step), np.nan, np.clip(p, 0.0, 1.0))


def _col_reduce(uf: np.ufunc, a: NDArray[Any]) -> NDArray[Any]:
    """``uf.reduce(a, axis=0)`` for a C-ordered (n, p) array, fast also for few points: rows
    are folded in blocks of ``k`` so that each step works on at least 512 values."""
    n, p = a.shape
    k = max(1, -(-512 // max(p, 1)))
    m = (n // k) * k
    if k == 1 or m == 0:
        return uf.reduce(a, axis=0)
    r = uf.reduce(uf.reduce(a[:m].reshape(m // k, k * p), axis=0).reshape(k, p), axis=0)
    return uf(r, uf.reduce(a[m:], axis=0)) if m < n else r


# ---------------------------------------------------------------------------------- episodes


@dataclass
class Episodes:
    """Episodes of one check as arrays (one entry each): column, first and last sample time
    [ns], sample count, a value (``ext``: worst excess, held value, largest departure, missing
    span), the times of the valid samples around the episode (-1: none), how many episodes each
    one stands for (``merged``) and per-check evidence arrays (``ev``; merging keeps the smallest)."""

    col: NDArray[np.int64]
    start: NDArray[np.int64]
    end: NDArray[np.int64]
    count: NDArray[np.int64]
    ext: NDArray[np.float64]
    before: NDArray[np.int64]
    after: NDArray[np.int64]
    merged: NDArray[np.int64] | None = None
    ev: dict[str, NDArray[Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.merged is None:
            self.merged = np.ones(self.col.size, np.int64)

    @classmethod
    def empty(cls) -> "Episodes":
        z = np.zeros(0, np.int64)
        return cls(z, z, z, z, np.zeros(0), z, z)

    @classmethod
    def concat(cls, parts: list["Episodes"]) -> "Episodes":
        if not parts:
            return cls.empty()
        if len(parts) == 1:
            return parts[0]
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in _FIELDS),
                   ev={k: np.concatenate([p.ev[k] for p in parts]) for k in parts[0].ev})

    def take(self, m: NDArray[Any]) -> "Episodes":
        return Episodes(*(getattr(self, f)[m] for f in _FIELDS), ev={k: v[m] for k, v in self.ev.items()})

    def __len__(self) -> int:
        return int(self.col.size)


_FIELDS = ("col", "start", "end", "count", "ext", "before", "after", "merged")


class _Runs:
    """Maximal runs of True along the time axis of ``(n, p)`` masks fed batch by batch; a run
    open at the end of a batch goes on in the next one and is reported once, when it ends."""

    def __init__(self, p: int, *, ext: str) -> None:
        self.ext_mode = ext  # "max" (largest value over the run) or "last" (value at its last sample)
        self.open = np.zeros(p, bool)
        self.o_start = np.zeros(p, np.int64)
        self.o_before = np.full(p, -1, np.int64)
        self.o_end = np.zeros(p, np.int64)
        self.o_count = np.zeros(p, np.int64)
        self.o_ext = np.zeros(p)
        self.closed: list[Episodes] = []

    def _close_open(self, cols: NDArray[np.int64], after: int) -> None:
        if cols.size:
            self.closed.append(Episodes(cols, self.o_start[cols], self.o_end[cols], self.o_count[cols],
                                        self.o_ext[cols], self.o_before[cols], np.full(cols.size, after, np.int64)))
            self.open[cols] = False

    def feed(self, mask: NDArray[np.bool_], t: NDArray[np.int64], tb: NDArray[np.int64],
             val: NDArray[np.floating] | None, cols: NDArray[np.int64]) -> None:
        """One batch: ``mask`` (n, c) is the check's mask of the points ``cols`` (False for every
        other point); ``t`` (n,) sample times; ``tb`` (n,) time of the sample before each (-1 for
        the file's first); ``val`` (n, c) the values behind ``ext`` (or None)."""
        n = t.size
        others = self.open.copy()
        others[cols] = False
        self._close_open(np.flatnonzero(others), int(t[0]))
        if not cols.size:
            return
        c_n = mask.shape[1]
        pad = np.zeros((c_n, n + 2), np.int8)
        pad[:, 1:-1] = mask.T
        d = np.diff(pad.ravel())
        s = np.flatnonzero(d == 1)
        e = np.flatnonzero(d == -1)
        w = n + 2
        loc = s // w
        a = s - loc * w
        b = e - loc * w - 1
        # carried open runs that do not go on at this batch's first sample end here
        self._close_open(cols[self.open[cols] & ~mask[0]], int(t[0]))
        if not s.size:
            return
        col = cols[loc]
        count = (b - a + 1).astype(np.int64)
        start, before, end = t[a], tb[a], t[b]
        if val is None:
            ext = np.zeros(s.size)
        elif self.ext_mode == "last":
            ext = val[b, loc].astype(np.float64)
        else:
            flat = np.concatenate((np.ascontiguousarray(val.T, dtype=np.float64).ravel(), [0.0]))
            idx = np.empty(2 * s.size, np.int64)
            idx[0::2], idx[1::2] = loc * n + a, loc * n + b + 1
            ext = np.maximum.reduceat(flat, idx)[0::2]
        cont = (a == 0) & self.open[col]
        if cont.any():
            c = col[cont]
            start[cont], before[cont] = self.o_start[c], self.o_before[c]
            count[cont] += self.o_count[c]
            if self.ext_mode == "max":
                ext[cont] = np.maximum(ext[cont], self.o_ext[c])
            self.open[c] = False
        last = b == n - 1
        done = ~last
        if done.any():
            nxt = np.minimum(b[done] + 1, n - 1)
            self.closed.append(Episodes(col[done], start[done], end[done], count[done], ext[done], before[done],
                                        t[nxt]))
        if last.any():
            c = col[last]
            self.open[c] = True
            self.o_start[c], self.o_before[c], self.o_end[c] = start[last], before[last], end[last]
            self.o_count[c], self.o_ext[c] = count[last], ext[last]

    def set_open(self, cols, *, start, before, end, count, ext) -> None:
        """Make runs of ``cols`` (none open) open, as if fed: they may go on in the next batch."""
        self.open[cols] = True
        self.o_start[cols], self.o_before[cols], self.o_end[cols] = start, before, end
        self.o_count[cols], self.o_ext[cols] = count, ext

    def close(self) -> None:
        """End of the file: open runs end at their last sample (no sample after them)."""
        self._close_open(np.flatnonzero(self.open), -1)

    def take_closed(self) -> Episodes:
        out = Episodes.concat(self.closed)
        self.closed = []
        return out


def _merge(ep: Episodes, *, gap_ns: int, cap: int) -> Episodes:
    """Sort by (column, start); merge episodes of a column at most ``gap_ns`` apart, then
    merge all beyond the ``cap``-th of a column into its last one."""
    if len(ep) == 0:
        return ep
    ep = ep.take(np.lexsort((ep.start, ep.col)))
    newcol = np.concatenate(([True], ep.col[1:] != ep.col[:-1]))
    ep = _reduce(ep, np.flatnonzero(newcol | np.concatenate(([True], ep.start[1:] - ep.end[:-1] > gap_ns))))
    newcol = np.concatenate(([True], ep.col[1:] != ep.col[:-1]))
    first = np.maximum.accumulate(np.where(newcol, np.arange(len(ep)), 0))
    return _reduce(ep, np.flatnonzero(newcol | (np.arange(len(ep)) - first < cap)))


def _reduce(ep: Episodes, idx: NDArray[np.int64]) -> Episodes:
    """Merge the sorted episodes into the groups starting at ``idx``."""
    if idx.size == len(ep):
        return ep
    last = np.concatenate((idx[1:], [len(ep)])) - 1
    return Episodes(ep.col[idx], ep.start[idx], np.maximum.reduceat(ep.end, idx), np.add.reduceat(ep.count, idx),
                    np.maximum.reduceat(ep.ext, idx), ep.before[idx], ep.after[last], np.add.reduceat(ep.merged, idx),
                    ev={k: np.minimum.reduceat(v, idx) for k, v in ep.ev.items()})


# ---------------------------------------------------------------------------------- checker


class ZoneQuality:
    """The checks of one zone's samples, fed in time order batch by batch.

    ``push(t_ns, values)`` with sorted times (n,) and values (n, p) (NaN: missing);
    :meth:`events` after the last batch returns the episodes as event dicts (``col`` is the
    catalogue column; -1 for zone-level gaps, which :func:`gap_events` gives).
    """

    def __init__(self, points: Sequence[PointInfo], *, policy: QualityPolicy | None = None) -> None:
        self.policy = policy or QualityPolicy()
        self.points = list(points)
        p = len(self.points)
        self.lim = point_limits(self.points, self.policy)
        self._has_range = bool(np.isfinite(self.lim.lo).any())
        k = self.policy.coverage_factor
        self._u_abs = (self.lim.acc_abs / k).astype(np.float32)
        self._u_rel = (self.lim.acc_rel / k).astype(np.float32)
        self._lo32 = np.where(np.isnan(self.lim.lo), -np.inf, self.lim.lo).astype(np.float32)
        self._hi32 = np.where(np.isnan(self.lim.hi), np.inf, self.lim.hi).astype(np.float32)
        self.period_ns: int | None = None
        self.obs_step = np.full(p, np.inf)
        self.n_seen = 0
        self._tail_v = np.zeros((0, p), np.float32)
        self._tail_t = np.zeros(0, np.int64)
        self._last_t = -1
        self._stuck = _Runs(p, ext="last")
        self._oor = _Runs(p, ext="max")
        self._stale = _Runs(p, ext="max")
        self._stuck_cand: list[Episodes] = []
        self._spikes: list[tuple[NDArray[np.int64], ...]] = []
        self._sigma: NDArray[np.float64] | None = None

    # ------------------------------------------------------------------ batches

    def push(self, t: NDArray[np.int64], v: NDArray[np.floating]) -> None:
        """Check one batch: sample times (n,), sorted and after the previous batch's, and
        values (n, p) in catalogue order (NaN: missing)."""
        n = int(t.size)
        if n == 0:
            return
        v = np.asarray(v, dtype=np.float32)
        T = self._tail_t.size
        if self.period_ns is None:
            dt = np.diff(np.concatenate(([self._last_t], t)) if self._last_t >= 0 else t)
            pos = dt[dt > 0]
            if pos.size:
                self.period_ns = int(np.median(pos))
        tb = np.concatenate(([self._last_t], t[:-1]))  # time of the sample before each (-1: none)
        d = np.diff(v, axis=0)  # d[j] = v[j + 1] - v[j]
        eq0 = v[0] == self._tail_v[-1] if T else np.zeros(v.shape[1], bool)
        self._check_stuck(t, tb, v, d, eq0)
        # missing values and range: per-point extremes say which points need a closer look
        cmin = _col_reduce(np.minimum, v)
        nan_cols = np.isnan(cmin)
        cols = np.flatnonzero(nan_cols | self._stale.open)
        if cols.size:
            self._stale.feed(np.isnan(v[:, cols]), t, tb, None, cols)
        if self._has_range:
            cmax = _col_reduce(np.maximum, v)
            cols = np.flatnonzero(nan_cols | (cmin < self._lo32) | (cmax > self._hi32) | self._oor.open)
            if cols.size:
                vc = v[:, cols]
                excess = np.fmax(self._lo32[cols] - vc, vc - self._hi32[cols])
                self._oor.feed(excess > 0, t, tb, excess, cols)
        # noise and step estimates from evenly spaced rows of the first differences
        sub = np.sort(np.abs(d[:: max(1, d.shape[0] // _NOISE_ROWS)][:_NOISE_ROWS]), axis=0)  # NaN last
        if sub.shape[0]:
            self.obs_step = np.minimum(self.obs_step, np.where(sub > 0, sub, np.float32(np.inf)).min(axis=0))
            # median of the non-zero changes where at least half the changes are non-zero: a held
            # stretch (a stuck sensor) would otherwise pull the estimate down and let ordinary noise
            # pass as spikes. Where most are zero the point is mostly steady and its few changes
            # may be the very spikes: the previous batch's estimate stands (0 at first).
            valid = sub.shape[0] - np.count_nonzero(np.isnan(sub), axis=0)
            zero = np.count_nonzero(sub == 0, axis=0)
            moved = valid - zero
            mid = np.minimum(zero + np.maximum(moved - 1, 0) // 2, sub.shape[0] - 1)
            med = _MAD_TO_SIGMA * sub[mid, np.arange(sub.shape[1])].astype(np.float64) / math.sqrt(2.0)
            prev = self._sigma if self._sigma is not None else np.zeros(sub.shape[1])
            sigma = np.where(2 * moved >= valid, med, np.where(np.isnan(prev), 0.0, prev))
            sigma = np.where(valid > 0, sigma, prev if self._sigma is not None else np.nan)
        elif self._sigma is not None:
            sigma = self._sigma
        else:
            sigma = np.full(v.shape[1], np.nan)
        self._sigma = sigma
        self._check_spikes(t, v, d, sigma, nan_cols)
        keep = min(_TAIL, n)
        if keep < _TAIL and T:
            self._tail_v = np.concatenate((self._tail_v, v))[-_TAIL:]
            self._tail_t = np.concatenate((self._tail_t, t))[-_TAIL:]
        else:
            self._tail_v, self._tail_t = v[-keep:].copy(), t[-keep:].copy()
        self.n_seen += n
        self._last_t = int(t[-1])

    def _check_stuck(self, t, tb, v, d, eq0) -> None:
        """Runs of readings equal to the one before (``eq``), followed in full only on the points
        that may hold one long enough to matter (``k`` equal readings in a row at least, from the
        policy's minimum count and duration at the batch's widest spacing): such a run holds
        4 consecutive rows whose index is a multiple of ``s = k // 4``, so those rows find the
        points. A run cut by the end of the batch is carried as an open run from the rows after
        the last unequal one, so that the next batch continues it. Held values whose stated noise
        is zero (a relative-accuracy sensor reading 0: lights or a pump off) are left out: such a
        sensor is never stuck."""
        pol = self.policy
        n, p = v.shape
        dt_max = int(max(np.max(np.diff(t)) if n > 1 else 0, t[0] - self._last_t if self._last_t >= 0 else 0, 1))
        k = max(pol.stuck_min_samples - 1, int(math.ceil(pol.stuck_min_s * 1e9 / dt_max)), 1)
        cand = eq0 | self._stuck.open
        trail = np.zeros(p, np.int64)
        if n > 1:
            s = max(1, k // 4)
            e = d[s - 1::s] == 0  # eq rows s, 2s, ...
            if e.shape[0] >= 4 and e.any():
                e &= self._u_abs + self._u_rel * np.abs(v[s::s]) > 0
                cand |= (e[:-3] & e[1:-2] & e[2:-1] & e[3:]).any(axis=0)
            w = min(n - 1, k)
            et = d[n - 1 - w:] == 0
            if et.any():
                et = (et & (self._u_abs + self._u_rel * np.abs(v[n - w:]) > 0))[::-1]
                trail = np.where(et.all(axis=0), w, np.argmin(et, axis=0))
                cand |= trail >= k
        cols = np.flatnonzero(cand)
        if cols.size:
            eq = np.empty((n, cols.size), bool)
            eq[0] = eq0[cols]
            eq[1:] = d[:, cols] == 0
            self._stuck.feed(eq, t, tb, v[:, cols], cols)
        else:
            self._stuck.feed(np.zeros((n, 0), bool), t, tb, None, cols)
        pend = np.flatnonzero(~cand & (trail > 0))
        if pend.size:
            r = n - trail[pend]
            self._stuck.set_open(pend, start=t[r], before=tb[r], end=np.full(pend.size, t[-1]), count=trail[pend],
                                 ext=v[-1, pend].astype(np.float64))
        self._collect_stuck()

    def _u(self, x: NDArray[np.floating], cols: NDArray[np.int64]) -> NDArray[np.float64]:
        return self._u_abs[cols] + self._u_rel[cols] * np.abs(x)

    def _step(self, x: NDArray[np.floating], cols: NDArray[np.int64]) -> NDArray[np.float64]:
        assumed = self.lim.step_abs[cols] + self.lim.step_rel[cols] * np.abs(x)
        return np.fmin(assumed, self.obs_step[cols])

    def _check_spikes(self, t, v, d, sigma, nan_cols) -> None:
        """Spike windows of this batch: those inside it, on the points whose largest jump (or
        a missing value) could hide one, at onsets whose jump beats the lowest threshold the
        point can have; then those that start in the carried tail."""
        pol = self.policy
        thr_lo = pol.spike_k * np.fmax(self._u_abs, sigma) + 2.0 * np.fmin(self.lim.step_abs, self.obs_step)
        thr_lo = np.where(np.isnan(thr_lo), np.inf, thr_lo).astype(np.float32)
        if d.shape[0]:
            big = (_col_reduce(np.maximum, d) > thr_lo) | (_col_reduce(np.minimum, d) < -thr_lo) | nan_cols
            cols = np.flatnonzero(big)
            if cols.size:
                j, c = np.nonzero(np.abs(d[:, cols]) > thr_lo[cols])
                if j.size:
                    self._spike_windows(v, t, j + 1, cols[c], sigma, g0=self.n_seen, min_after=0)
        T = self._tail_t.size
        if T:  # windows whose sample before lies in the previous batch
            xs = np.concatenate((self._tail_v, v[:_TAIL]))
            xt = np.concatenate((self._tail_t, t[:_TAIL]))
            jj, cc = np.nonzero(np.abs(xs[1:T + 1] - xs[:T]) > thr_lo)
            if jj.size:
                self._spike_windows(xs, xt, jj + 1, cc, sigma, g0=self.n_seen - T, min_after=T)

    def _spike_windows(self, xs, xt, i, c, sigma, *, g0: int, min_after: int) -> None:
        """Test the windows of 1..``spike_max_samples`` samples starting at rows ``i`` of points
        ``c`` of ``xs`` whose sample after is a row ``>= min_after``; record flagged samples by
        global index (``g0`` + row)."""
        pol = self.policy
        m = xs.shape[0]
        for L in range(1, pol.spike_max_samples + 1):
            ok = (i + L <= m - 1) & (i + L >= min_after)
            if not ok.any():
                continue
            ii, cc = i[ok], c[ok]
            before = xs[ii - 1, cc].astype(np.float64)
            after = xs[ii + L, cc].astype(np.float64)
            base = 0.5 * (before + after)
            thr = pol.spike_k * np.fmax(self._u(base, cc), sigma[cc]) + 2.0 * self._step(base, cc)
            good = np.abs(after - before) <= thr
            sign = np.sign(xs[ii, cc] - base)
            for k in range(L):
                good &= (xs[ii + k, cc] - base) * sign > thr
            if not good.any():
                continue
            ii, cc, base, thr = ii[good], cc[good], base[good], thr[good]
            for k in range(L):
                r = ii + k
                self._spikes.append((cc.astype(np.int64), (g0 + r).astype(np.int64), xt[r],
                                     np.abs(xs[r, cc] - base), thr))

    def _collect_stuck(self) -> None:
        """Keep the closed runs of equal readings that are long enough to matter as candidates
        (decided at the end, with the file's smallest observed steps)."""
        ep = self._stuck.take_closed()
        if not len(ep):
            return
        pol = self.policy
        ok = (ep.count + 1 >= pol.stuck_min_samples) & (ep.before >= 0)
        ok &= ep.end - ep.before >= int(pol.stuck_min_s * 1e9)
        if ok.any():
            self._stuck_cand.append(ep.take(ok))

    # ------------------------------------------------------------------ results

    def episodes(self) -> dict[str, Episodes]:
        """Episodes per check after the last batch (``code -> Episodes``; checks without any
        are left out). Call once."""
        pol = self.policy
        period = self.period_ns or 0
        gap_ns = int(pol.gap_factor * period)
        out: dict[str, Episodes] = {}
        # stuck: a run of equal readings counts from the reading before the first equal one
        self._stuck.close()
        self._collect_stuck()
        ep = Episodes.concat(self._stuck_cand)
        if len(ep):
            ep.start, ep.count = ep.before.copy(), ep.count + 1
            c = ep.col
            sigma = pol.noise_fraction * (self.lim.acc_abs[c] + self.lim.acc_rel[c] * np.abs(ep.ext)) / pol.coverage_factor
            step = self._step(ep.ext, c)
            prob = p_repeat(step, sigma)
            with np.errstate(divide="ignore", invalid="ignore"):
                need = np.where(prob <= 0, 1.0, 1.0 + np.log(pol.stuck_alpha) / np.log(prob))
            need = np.where(np.isnan(prob) | (prob >= 1.0), np.inf, np.ceil(np.maximum(need, pol.stuck_min_samples)))
            ok = ep.count >= need
            ep.ev = {"need": need, "prob": prob, "sigma": sigma, "step": step}
            ep = _merge(ep.take(ok), gap_ns=0, cap=pol.max_episodes)
            if len(ep):
                out["stuck"] = ep
        # out of range
        self._oor.close()
        ep = _merge(self._oor.take_closed(), gap_ns=gap_ns, cap=pol.max_episodes)
        if len(ep):
            out["out_of_range"] = ep
        # stale: missing for longer than gap_factor x the expected interval
        self._stale.close()
        ep = self._stale.take_closed()
        if len(ep) and period > 0:
            before = np.where(ep.before >= 0, ep.before, ep.start - period)
            after = np.where(ep.after >= 0, ep.after, ep.end + period)
            span = after - before
            ok = span > gap_ns
            ep.ext = span.astype(np.float64)
            ep = _merge(ep.take(ok), gap_ns=0, cap=pol.max_episodes)
            if len(ep):
                out["stale"] = ep
        # spikes: flagged samples -> episodes of consecutive samples
        if self._spikes:
            col, idx, tt, dev, thr = (np.concatenate(x) for x in zip(*self._spikes))
            o = np.lexsort((idx, col))
            col, idx, tt, dev, thr = col[o], idx[o], tt[o], dev[o], thr[o]
            u = np.concatenate(([True], (col[1:] != col[:-1]) | (idx[1:] != idx[:-1])))
            col, idx, tt, dev, thr = col[u], idx[u], tt[u], dev[u], thr[u]
            new = np.flatnonzero(np.concatenate(([True], (col[1:] != col[:-1]) | (idx[1:] - idx[:-1] != 1))))
            lastk = np.concatenate((new[1:], [col.size])) - 1
            none = np.full(new.size, -1, np.int64)
            ep = Episodes(col[new], tt[new], tt[lastk], np.diff(np.concatenate((new, [col.size]))),
                          np.maximum.reduceat(dev, new), none, none, ev={"thr": np.minimum.reduceat(thr, new)})
            out["spike"] = _merge(ep, gap_ns=gap_ns, cap=pol.max_episodes)
        return out

    def events(self) -> list[dict[str, Any]]:
        """Event dicts after the last batch: ``code``, ``col`` (catalogue column), ``start_ns``,
        ``end_ns`` (first and last sample of the episode), ``sample_count``, ``detail`` (the
        evidence and thresholds). Call once."""
        pol = self.policy
        period = self.period_ns or 0
        rows: list[dict[str, Any]] = []
        for code, ep in self.episodes().items():
            for k, c in enumerate(ep.col.tolist()):
                p = self.points[c]
                det: dict[str, Any] = {"point": p.name, "source": SOURCE, "unit": p.unit}
                if code == "stuck":
                    det.update(value=_f(ep.ext[k]), min_readings=_f(ep.ev["need"][k]),
                               p_repeat=_f(ep.ev["prob"][k]), noise_sigma=_f(ep.ev["sigma"][k]),
                               step=_f(ep.ev["step"][k]), step_source=self.lim.step_source[c],
                               alpha=pol.stuck_alpha, min_duration_s=pol.stuck_min_s)
                elif code == "out_of_range":
                    det.update(low=_f(self.lim.lo[c]), high=_f(self.lim.hi[c]), range_source=self.lim.range_source[c],
                               worst_excess=_f(ep.ext[k]))
                elif code == "stale":
                    det.update(missing_s=_f(ep.ext[k] / 1e9), threshold_s=_f(pol.gap_factor * period / 1e9),
                               expected_interval_s=_f(period / 1e9))
                elif code == "spike":
                    det.update(max_departure=_f(ep.ext[k]), threshold=_f(ep.ev["thr"][k]), spike_k=pol.spike_k)
                if ep.merged[k] > 1:
                    det["episodes"] = int(ep.merged[k])
                rows.append(dict(code=code, col=c, start_ns=int(ep.start[k]), end_ns=int(ep.end[k]),
                                 sample_count=int(ep.count[k]), detail=det))
        return rows


def gap_events(intervals: Sequence[tuple[int, int, int, int]], *, gap_factor: float) -> list[dict[str, Any]]:
    """Zone-level ``gap`` events between consecutive coverage intervals ``(start_ns, end_ns,
    n_samples, period_ns)`` of one file (:func:`backend.ingest.coverage.coverage_intervals`)."""
    out = []
    for (_, e0, _, per), (s1, _, _, _) in zip(intervals[:-1], intervals[1:]):
        gap = s1 - e0
        out.append(dict(code="gap", col=-1, start_ns=int(e0), end_ns=int(s1), sample_count=0, detail={
            "source": SOURCE, "duration_s": gap / 1e9, "threshold_s": gap_factor * per / 1e9,
            "expected_interval_s": per / 1e9, "missing_samples": max(0, int(round(gap / per)) - 1) if per else None}))
    return out


def _f(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None
