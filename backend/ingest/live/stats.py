"""Counters and latency histograms of the live ingest."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


class LatencyHistogram:
    """Histogram of durations on log-spaced bins (thread-safe).

    Parameters
    ----------
    lo_s, hi_s : float
        Range of the bins [s]; values outside land in the first / last bin.
    bins_per_decade : int
        Resolution: a percentile is exact to within a factor ``10 ** (1 / bins_per_decade)``.
    """

    def __init__(self, *, lo_s: float = 1e-6, hi_s: float = 1e3, bins_per_decade: int = 50) -> None:
        self.lo = float(lo_s)
        self.k = int(bins_per_decade)
        self.n_bins = int(np.ceil(np.log10(hi_s / lo_s) * self.k))
        self.counts = np.zeros(self.n_bins, dtype=np.int64)
        self.max_s = 0.0
        self._lock = threading.Lock()

    def add(self, seconds: NDArray[np.floating]) -> None:
        """Count durations [s]."""
        s = np.asarray(seconds, dtype=np.float64).ravel()
        if s.size == 0:
            return
        i = np.floor(np.log10(np.maximum(s, self.lo) / self.lo) * self.k).astype(np.int64)
        np.clip(i, 0, self.n_bins - 1, out=i)
        with self._lock:
            np.add.at(self.counts, i, 1)
            self.max_s = max(self.max_s, float(s.max()))

    @property
    def count(self) -> int:
        return int(self.counts.sum())

    def percentile(self, q: float) -> float | None:
        """Upper edge of the bin holding the ``q``-th percentile [s] (None when empty)."""
        with self._lock:
            c = np.cumsum(self.counts)
        if c.size == 0 or c[-1] == 0:
            return None
        i = int(np.searchsorted(c, q / 100.0 * c[-1], side="left"))
        return min(self.lo * 10 ** ((i + 1) / self.k), self.max_s)


@dataclass
class LiveStats:
    """Counters of a :class:`backend.ingest.live.ingest.LiveIngest` (samples are zone samples: one message each)."""

    received: int = 0
    committed: int = 0
    duplicates: int = 0
    already_covered: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    reasons: dict[str, str] = field(default_factory=dict)
    """The last reason given per rejection kind (``facility/zone: reason``)."""
    simulated_committed: int = 0
    simulated: dict[str, int] = field(default_factory=dict)
    """Zone samples committed per simulated run (``facility/run id``), also counted in ``committed``."""
    gaps: int = 0
    backfill_requests: int = 0
    backfilled: int = 0
    flushes: int = 0
    flush_errors: int = 0
    segments_closed: int = 0
    segments_recovered: int = 0
    folds: int = 0
    folded_samples: int = 0
    fold_errors: int = 0
    by_transport: dict[str, int] = field(default_factory=dict)

