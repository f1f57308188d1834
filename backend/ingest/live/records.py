"""Named records of the live ingest: queued messages, per-zone state, the batches of the commit
path, segments, and the packed ``live_samples`` rows."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from twin.telemetry.schema import Layout, PointInfo

from ...errors import BackendError

Transport = Literal["zenoh", "mqtt"]
NS = 1_000_000_000
U32 = 0xFFFFFFFF


class LiveIngestError(BackendError, RuntimeError):
    """The live ingest could not start or was used in a wrong state."""


class Received(NamedTuple):
    """One message as a transport queued it (no decoding on the transport's thread)."""

    key: str
    payload: bytes
    times: tuple[int, int]
    """``(receive ns, publish ns or -1)``."""
    transport: str
    attachment: bytes | None


class Gap(NamedTuple):
    """A stretch of a zone's time line with no samples, ``start_ns <= t < end_ns``."""

    facility: str
    zone: str
    start_ns: int
    end_ns: int


@dataclass
class ZoneInfo:
    """The flush's view of a zone's catalogue."""

    zone_id: int
    point_ids: list[int]
    points: list[PointInfo]
    layout: Layout | None = None  # of the zone's messages, once one has decoded


@dataclass
class ZoneState:
    """What the worker remembers of a zone (or of a zone in one simulated run) between flushes."""

    last_seq: int | None = None
    last_t: int | None = None
    cov_row: int | None = None
    cov_object: int | None = None
    cov_end_seq: int | None = None


@dataclass
class RunState:
    """A simulated run's ``sim_runs`` row and the declaration it was stored with."""

    row_id: int
    speed: float
    sim_epoch_ns: int
    wall_epoch_ns: int


@dataclass
class Segment:
    """A facility's open live segment: its owner-lock token and, once a flush committed into it,
    its ``archive_objects`` row."""

    facility: str
    opened: float
    token: str
    object_id: int | None = None


@dataclass(slots=True)
class PendingSamples:
    """One zone's new samples of a flush, time-sorted, duplicates and future samples removed:
    what a commit writes."""

    facility: str
    zone: str
    run: str | None
    """Simulated run id (None: real time)."""
    info: ZoneInfo
    state: ZoneState
    t: NDArray[np.int64]
    seq: NDArray[np.uint32]
    values: NDArray[np.float32]
    quality: NDArray[np.uint8]
    recv: NDArray[np.int64]
    """``(n, 2)``: receive and publish time [ns] (publish -1: unknown)."""


@dataclass(slots=True)
class KeptSamples:
    """The samples of a :class:`PendingSamples` outside stored coverage (committed)."""

    pending: PendingSamples
    t: NDArray[np.int64]
    recv: NDArray[np.int64]
    n_covered: int
    """Samples skipped as already covered."""


@dataclass(slots=True)
class CoverageTail:
    """Where a zone's live coverage ends after a commit: the row to extend next (an updated one,
    or the ``new_index``-th inserted), its object and the last sequence number it covers."""

    state: ZoneState
    row: int | None
    new_index: int | None
    object_id: int
    end_seq: int


ZoneArrays = tuple[NDArray[np.int64], NDArray[np.uint32], NDArray[np.float32], NDArray[np.uint8]]
"""``(t, seq, values, quality)`` of a zone, time-sorted."""


def unpack_rows(rows: list) -> dict[int, ZoneArrays]:
    """``live_samples`` rows (zone_id, n_samples, n_points, t_ns, seq, vals, quality) as one
    time-sorted ``(t, seq, values, quality)`` per zone."""
    parts: dict[int, list] = {}
    for zid, n, p, t, seq, vals, q in rows:
        parts.setdefault(zid, []).append((np.frombuffer(t, "<i8"), np.frombuffer(seq, "<u4"),
                                          np.frombuffer(vals, "<f4").reshape(n, p), np.frombuffer(q, np.uint8).reshape(n, p)))
    out = {}
    for zid, ps in parts.items():
        t = np.concatenate([a[0] for a in ps])
        o = np.argsort(t, kind="stable")
        out[zid] = (t[o], np.concatenate([a[1] for a in ps])[o], np.concatenate([a[2] for a in ps])[o],
                    np.concatenate([a[3] for a in ps])[o])
    return out
