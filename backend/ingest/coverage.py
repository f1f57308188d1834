"""Coverage rules shared by the file pipeline, the live ingest and the queries.

A zone's time line belongs to whoever covered it first: ``zone_coverage`` rows are closed
intervals ``[start_ns, end_ns]`` of sample times; a sample inside any of them is already
stored. :func:`coverage_intervals` cuts a file's sample times into such rows,
:func:`merge_intervals` unions stored rows and :func:`covered` tests times against the union.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def merge_intervals(starts: NDArray[np.int64], ends: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Union of closed intervals, as sorted disjoint ``(starts, ends)``."""
    if starts.size == 0:
        return starts, ends
    o = np.argsort(starts, kind="stable")
    s, e = starts[o], ends[o]
    run_end = np.maximum.accumulate(e)
    new = np.concatenate(([True], s[1:] > run_end[:-1]))
    idx = np.flatnonzero(new)
    return s[idx], np.maximum.reduceat(run_end, idx)


def covered(t_ns: NDArray[np.int64], starts: NDArray[np.int64], ends: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Mask of the times inside any of the sorted disjoint closed intervals ``[starts, ends]``."""
    if starts.size == 0:
        return np.zeros(t_ns.shape, dtype=bool)
    i = np.searchsorted(starts, t_ns, side="right") - 1
    ok = i >= 0
    return ok & (t_ns <= ends[np.where(ok, i, 0)])


def coverage_intervals(t_ns: NDArray[np.int64], *, gap_factor: float) -> list[tuple[int, int, int, int]]:
    """Split sorted sample times into ``(start_ns, end_ns, n_samples, period_ns)`` runs.

    The period is the median positive spacing; a run ends where the spacing exceeds
    ``gap_factor`` × period.
    """
    if t_ns.size == 0:
        return []
    d = np.diff(t_ns)
    pos = d[d > 0]
    period = int(np.median(pos)) if pos.size else 0
    if period == 0:
        return [(int(t_ns[0]), int(t_ns[-1]), int(t_ns.size), 0)]
    cut = np.flatnonzero(d > gap_factor * period) + 1
    bounds = np.concatenate(([0], cut, [t_ns.size]))
    return [(int(t_ns[a]), int(t_ns[b - 1]), int(b - a), period) for a, b in zip(bounds[:-1], bounds[1:])]
