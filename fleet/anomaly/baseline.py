"""Cached baseline statistics of the L1 detectors.

Every detector of :mod:`fleet.anomaly.detect` compares a zone with its baseline (the zone's
previous 14 days): medians, spreads, quantiles, daily profiles, regression coefficients and
irrigation-event statistics that depend on the baseline only. Scoring a facility-day with a
14-day baseline spends most of its time deriving them (the baseline is 14× the scored day), and
a rolling detector (the backend runs one call per window) derives the same ones again and again.

:class:`BaselineCache` keeps them per zone **and baseline window**: the key is the baseline's
:func:`fingerprint` -- facility, zone, the points (name, quantity, unit, accuracy, role), the first
minute and the number of minutes, and a SHA-1 digest of the values and the context series. A
different window (a later ``to``, another length), a changed point list or changed stored values
(late-arriving rollups inside the window) give another key, so a stale entry is never used: the
cache is invalidated by construction when the baseline changes, and least-recently-used entries
are dropped beyond ``max_entries`` zones. The cached values are exactly what the detectors would
compute (the same code runs on a miss), so cached and uncached scoring give identical detections
(``tests/fleet/test_anomaly_baseline_cache.py``).

:data:`BASELINE_CACHE` is the process-wide cache that :func:`fleet.anomaly.detect.detect_facility`
uses by default and that the backend's detection path (``backend.anomaly.service``: ``canopy
alarm detect`` and ``POST /api/v1/facilities/{id}/anomalies/detect``) shares; pass ``cache=None``
to a detector to derive everything afresh.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from typing import Any, Callable, TypeVar

import numpy as np

from fleet.anomaly.types import ZoneMinutes

__all__ = ["BASELINE_CACHE", "BaselineCache", "fingerprint"]

T = TypeVar("T")


def fingerprint(z: ZoneMinutes) -> tuple[Any, ...]:
    """Identity of a baseline: facility, zone, points, window (first minute, length) and a digest
    of the values and context series (a changed value inside the same window changes it)."""
    # SHA-1 as a change detector, not for security (the fastest of hashlib's here); the arrays are
    # hashed through the buffer protocol, without a copy when they are contiguous
    h = hashlib.sha1(usedforsecurity=False)
    h.update(np.ascontiguousarray(z.values, dtype=np.float64).reshape(-1).view(np.uint8))
    for k in sorted(z.context):
        h.update(k.encode())
        h.update(np.ascontiguousarray(z.context[k], dtype=np.float64).reshape(-1).view(np.uint8))
    pts = tuple((p.name, p.quantity, p.unit, float(p.accuracy), p.accuracy_kind, p.role) for p in z.points)
    t0 = int(z.t_ns[0]) if z.t_ns.size else None
    return (z.facility_id, z.zone_id, pts, t0, int(z.t_ns.size), h.hexdigest())


class BaselineStats:
    """The memo of one baseline: derived statistics by key (see :meth:`get`)."""

    __slots__ = ("key", "_memo")

    def __init__(self, key: tuple[Any, ...] | None) -> None:
        self.key = key
        self._memo: dict[Any, Any] = {}

    def get(self, name: Any, compute: Callable[[], T]) -> T:
        """The statistic ``name``, computed by ``compute()`` on first use."""
        try:
            return self._memo[name]
        except KeyError:
            v = self._memo[name] = compute()
            return v

    def __len__(self) -> int:
        return len(self._memo)


class BaselineCache:
    """Least-recently-used baseline statistics per zone and baseline window (module docstring)."""

    def __init__(self, max_entries: int = 1024) -> None:
        if max_entries < 1:
            raise ValueError(f"BaselineCache: max_entries must be >= 1, found {max_entries}")
        self.max_entries = max_entries
        self._entries: OrderedDict[tuple[Any, ...], BaselineStats] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def stats(self, base: ZoneMinutes) -> BaselineStats:
        """The statistics memo of ``base`` (a new, empty one for a baseline not seen before)."""
        key = fingerprint(base)
        with self._lock:
            s = self._entries.get(key)
            if s is not None:
                self._entries.move_to_end(key)
                self.hits += 1
                return s
            self.misses += 1
            s = self._entries[key] = BaselineStats(key)
            while len(self._entries) > self.max_entries:
                self._entries.popitem(last=False)
            return s

    def clear(self) -> None:
        """Drop every entry (and reset the counters)."""
        with self._lock:
            self._entries.clear()
            self.hits = self.misses = 0

    def __len__(self) -> int:
        return len(self._entries)


BASELINE_CACHE = BaselineCache()
"""The process-wide cache of the detectors and the backend's detection path."""


def memo_for(zone: ZoneMinutes, base: ZoneMinutes, cache: BaselineCache | None) -> BaselineStats:
    """The memo a detector uses: the cache's entry for a real baseline; a throw-away one when
    there is no cache or the zone is its own baseline (its statistics change with every call)."""
    if cache is None or base is zone:
        return BaselineStats(None)
    return cache.stats(base)
