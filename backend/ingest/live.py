"""Live ingest of ``canopy/<facility>/<zone>/telemetry`` over Zenoh (and MQTT, :mod:`.mqtt_bridge`).

Data path
---------
1. The Zenoh subscriber callback (and the MQTT bridge's ``on_message``) only appends
   ``(key, payload bytes, receive time, attachment)`` to a queue: no decoding, no I/O, nothing
   that can raise into the transport's thread.
2. A worker thread wakes every ``flush_interval_s``, drains the queue, groups the messages per
   zone by key, checks facility and zone against the catalogue (unknown: counted and logged as
   rejected with the reason), decodes each zone's messages at once
   (:func:`twin.telemetry.schema.decode_batch`; when the batch fails, message by message, so a
   malformed message is rejected alone with its reason and the others go on), drops duplicates (a sample time not after the
   zone's last one: the same sample over Zenoh and MQTT, or a replay), filters out the samples
   inside stored coverage (the file pipeline's overlap rule) and, in **one transaction per
   flush** with a fixed number of statements, COPYs each zone's samples into ``live_samples``
   (packed arrays: the committed *rollup input*) and extends the zone's live coverage rows. A
   sample counts as ingested when that transaction commits; this is what ``live_p99_s``
   measures.
3. A maintenance thread folds committed ``live_samples`` rows into the rollups every
   ``fold_interval_s`` (:meth:`LiveIngest.fold`: rows claimed with ``FOR UPDATE SKIP LOCKED``,
   marked ``folded`` and rolled up in one transaction, so each sample is rolled up exactly once
   even with several ingest workers), evaluates alarm rules on the result, and archives
   segments: every ``segment_seconds`` (and at :meth:`LiveIngest.stop`) a facility's open
   segment is rotated, its rows are written into an MCAP file
   (:class:`twin.telemetry.writer.TelemetryWriter`), hashed, put into the archive, indexed
   (channels, quality events) and its ``archive_objects`` row set ``state = 'closed'``; folded
   rows of closed objects are deleted. The slow work never runs on the flush path.

Simulated runs
--------------
A put whose attachment declares a simulated timebase (:mod:`twin.edge.timebase`: an
accelerated edge, ``canopy edge run --speed 60``) belongs to that run, not to the facility's
real time line: its samples are checked against the declared clock (at most
``future_tolerance_s × speed`` ahead of ``sim_epoch + speed × (receive − wall_epoch)``) and
committed into ``sim_samples`` under the run's ``sim_runs`` row (migration ``0005_sim_runs``),
never into coverage, ``live_samples``, rollups, alarms or the archive; no backfill is asked for
them. An undeclared sample more than ``future_tolerance_s`` ahead of the server clock is refused
as ``clock_skew`` with a reason that says how to declare. :mod:`backend.ingest.sim_runs` reads
the runs back.

No double counting between live data and files
-----------------------------------------------
The rule is the file pipeline's: *a zone's time line belongs to whoever covered it first*, and
coverage is committed in the same transaction as the samples it stands for. A segment's archive
row is therefore created by the first flush that commits one of its samples, with
``state='open'``, ``original_name='live-open/<facility>/<token>.mcap'``, ``size_bytes=1`` and a
placeholder sha256 (the SHA-256 of the text ``canopy-live-open:<token>``, which no file content
will produce in practice). Each flush inserts or extends that object's ``zone_coverage`` rows;
rows span runs of consecutive sequence numbers of the samples committed (consecutive numbers
mean no sample is missing between them). A later upload of the same samples finds them covered
and skips them; a live sample inside an interval a file already covers is skipped likewise.
Both the live flush and the file pipeline take the transaction-scoped advisory lock
``canopy.zone:<facility>/<zone>`` before reading coverage. Raw reads of an open segment read
its ``live_samples`` rows (:func:`backend.ingest.query.read_raw`).

Crash recovery
--------------
The process that owns an open segment holds the session-level advisory lock
``canopy.live-open:<token>`` on a dedicated connection; PostgreSQL releases it when the process
dies. At start-up (and every ``recover_interval_s``) an ingest looks for open live objects whose
lock it can take: their owner is gone, and the object is archived from its ``live_samples``
rows exactly as a normal close would; the fold rolls up whatever the dead owner had not.

Gaps and backfill
-----------------
Per zone the worker keeps the last sequence number and sample time. A jump in sequence numbers
is a gap ``(t_last, t_next)``. At the first sample of a zone after start-up the worker asks for
every gap of the zone's stored coverage within ``backfill_horizon_s`` before that sample (holes
left by an earlier outage included, not only the time after the last coverage); a zone with no
coverage at all asks for everything the edge still buffers before that sample. Each gap is queried from the edge's history queryable
(``canopy/<f>/history?zone=..;start=..;end=..``, ``ConsolidationMode.NONE``) by a backfill
thread; the replies are written into a small MCAP file and ingested with
:func:`backend.ingest.pipeline.ingest_file` (``source='live'``), so backfill obeys exactly the
same checks and overlap rule as an upload.

Latency
-------
For every sample committed live: ``latency`` = commit time − receive time, and ``age`` = commit
time − sample time ``t_ns`` (publish → commit when the edge stamps samples with the wall clock
of the same host, as the benchmark's publisher does). Both are kept in
:class:`LatencyHistogram` (log-spaced bins, 1 µs .. 1000 s).
"""

from __future__ import annotations

import hashlib
import logging
import os
import socket
import tempfile
import threading
import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
import sqlalchemy as sa
from numpy.typing import NDArray
from sqlalchemy.engine import Connection, Engine

from twin.telemetry.errors import TelemetryError
from twin.edge.timebase import Timebase, TimebaseError, parse_attachment
from twin.telemetry.schema import (Layout, PointInfo, check_id, decode_batch, decode_known, decode_zone_sample,
                                   make_layout)
from twin.telemetry.writer import TelemetryWriter, telemetry_topic

from ..archive.store import ObjectStore, sha256_file
from ..db.models import Facility, Point, Zone
from ..db.models_ingest import ArchiveChannel, ArchiveObject, ZoneCoverage
from ..errors import BackendError
from .errors import IngestError
from .pipeline import IngestPolicy, _merge_intervals, covered, ingest_file
from .rollup import RollupStage

log = logging.getLogger(__name__)

KEY_EXPR = "canopy/*/*/telemetry"
Transport = Literal["zenoh", "mqtt"]
NS = 1_000_000_000
_U32 = 0xFFFFFFFF
_NEG_CACHE_S = 5.0


class LiveIngestError(BackendError, RuntimeError):
    """The live ingest could not start or was used in a wrong state."""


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
class _ZoneInfo:
    zone_id: int
    point_ids: list[int]
    points: list[PointInfo]
    layout: Layout | None = None  # of the zone's messages, once one has decoded


@dataclass
class _ZoneState:
    last_seq: int | None = None
    last_t: int | None = None
    cov_row: int | None = None
    cov_object: int | None = None
    cov_end_seq: int | None = None


@dataclass
class _RunState:
    row_id: int
    speed: float
    sim_epoch_ns: int
    wall_epoch_ns: int


@dataclass
class _Segment:
    facility: str
    opened: float
    token: str
    object_id: int | None = None


@dataclass
class LiveStats:
    """Counters of a :class:`LiveIngest` (samples are zone samples: one message each)."""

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


def _unpack_rows(rows: list) -> dict[int, tuple[NDArray[np.int64], NDArray[np.uint32], NDArray[np.float32],
                                               NDArray[np.uint8]]]:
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


def _zone_catalogues(conn: Connection, zone_ids: list[int]) -> list[tuple[int, str, list[tuple[int, PointInfo]]]]:
    """``(zone id, zone key, [(point id, PointInfo)] in column order)`` of registered zones."""
    rows = conn.execute(sa.text(  # one row of arrays per zone, not one row object per point
        "SELECT z.id, z.key, array_agg(p.id ORDER BY p.index), array_agg(p.index ORDER BY p.index), "
        "array_agg(p.name ORDER BY p.index), array_agg(p.quantity ORDER BY p.index), "
        "array_agg(p.unit ORDER BY p.index), array_agg(p.sensor ORDER BY p.index) "
        "FROM zones z JOIN points p ON p.zone_id = z.id WHERE z.id = ANY(CAST(:z AS int[])) GROUP BY z.id, z.key"),
        {"z": list(zone_ids)}).all()
    return [(zid, key, [(pid, PointInfo(index=i, name=n, quantity=q, unit=u, sensor=sn))
                        for pid, i, n, q, u, sn in zip(ids, idx, names, qty, units, sensors)])
            for zid, key, ids, idx, names, qty, units, sensors in rows]


def _zone_info_of(zone_id: int, pts: list[tuple[int, PointInfo]]) -> _ZoneInfo | None:
    """The flush's view of a zone's catalogue; None unless its points have the indices 0..n-1."""
    if not pts or [p.index for _, p in pts] != list(range(len(pts))):
        return None
    return _ZoneInfo(zone_id, [pid for pid, _ in pts], [p for _, p in pts])


def _parse_key(key: str) -> tuple[str, str] | None:
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != "canopy" or parts[3] != "telemetry" or not parts[1] or not parts[2]:
        return None
    return parts[1], parts[2]


def port_open(host: str, port: int, *, timeout_s: float = 0.5) -> bool:
    """True when something accepts TCP connections on ``host:port``."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


class LiveIngest:
    """Continuous ingest of Canopy telemetry from Zenoh into rollups, coverage and MCAP segments.

    Parameters
    ----------
    engine : Engine
        Database migrated to ``0002_ingest`` or later.
    store : ObjectStore
        Archive for the closed segments and backfill files.
    session_config : zenoh.Config, optional
        Config of the Zenoh session the ingest opens (e.g. ``twin.edge.zenoh_config(listen=[...])``).
        ``None`` with ``zenoh_enabled=False`` runs without Zenoh (MQTT only; no backfill).
    flush_interval_s : float
        Period of the worker's flush [s]; bounds the commit latency from below.
    segment_seconds : float
        Wall time after which a facility's open MCAP segment is closed and archived [s].
    fold_interval_s : float
        Period of the fold of committed samples into the rollups [s]; rollups (and alarms) trail
        the live data by about this much.
    recover_interval_s : float
        Period of the search for open segments of dead ingest workers [s].
    backfill_horizon_s : float
        At a zone's first sample after start-up, coverage gaps this far back are requested from
        the edge's history [s] (the edge buffers a bounded history).
    spool_dir : path, optional
        Folder of segment and backfill files being written (default: a temporary folder).
    history_timeout_s : float
        Timeout of one history query [s].
    backfill : bool
        Query the edge's history for gaps (needs Zenoh).
    policy : IngestPolicy, optional
        ``future_tolerance_s`` bounds sample times ahead of the server clock.
    facilities : sequence of str, optional
        This worker's share of the key space: it subscribes to ``canopy/<f>/*/telemetry`` for
        each (default: every facility, ``canopy/*/*/telemetry``) and rejects messages of other
        facilities that reach it by another path (``enqueue``), counted as ``not_in_share``.
        Several workers with disjoint shares scale the live ingest out behind Zenoh routers
        (see ``docs/ingest.md``, "How it scales").
    """

    def __init__(
        self,
        engine: Engine,
        store: ObjectStore,
        *,
        session_config: Any = None,
        flush_interval_s: float = 0.5,
        segment_seconds: float = 600,
        fold_interval_s: float = 30.0,
        recover_interval_s: float = 60.0,
        backfill_horizon_s: float = 86_400.0,
        spool_dir: str | os.PathLike[str] | None = None,
        history_timeout_s: float = 30.0,
        backfill: bool = True,
        zenoh_enabled: bool = True,
        policy: IngestPolicy | None = None,
        facilities: Sequence[str] | None = None,
    ) -> None:
        if not (flush_interval_s > 0 and segment_seconds > 0 and fold_interval_s > 0 and recover_interval_s > 0
                and backfill_horizon_s >= 0):
            raise LiveIngestError(
                "expected flush_interval_s, segment_seconds, fold_interval_s, recover_interval_s > 0 and "
                f"backfill_horizon_s >= 0, found {flush_interval_s}, {segment_seconds}, {fold_interval_s}, "
                f"{recover_interval_s}, {backfill_horizon_s}")
        self.facilities: frozenset[str] | None = None
        if facilities is not None:
            try:
                self.facilities = frozenset(check_id(f, what="facility") for f in facilities)
            except TelemetryError as exc:
                raise LiveIngestError(f"facilities: {exc}") from None
            if not self.facilities:
                raise LiveIngestError("facilities: expected at least one facility id (or None for all), found none")
        self.engine = engine
        self.store = store
        self.session_config = session_config
        self.flush_interval_s = float(flush_interval_s)
        self.segment_seconds = float(segment_seconds)
        self.fold_interval_s = float(fold_interval_s)
        self.recover_interval_s = float(recover_interval_s)
        self.backfill_horizon_s = float(backfill_horizon_s)
        self.history_timeout_s = float(history_timeout_s)
        self.backfill_enabled = bool(backfill) and zenoh_enabled
        self.zenoh_enabled = bool(zenoh_enabled)
        self.policy = policy or IngestPolicy()
        self._tmp = None
        if spool_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="canopy-live-")
            spool_dir = self._tmp.name
        self.spool = Path(spool_dir)
        self.spool.mkdir(parents=True, exist_ok=True)
        self.stats = LiveStats()
        self.n_callbacks = 0
        self.latency = LatencyHistogram()
        self.publish_latency = LatencyHistogram()
        """Publish → commit of Zenoh samples whose attachment carries the publish time."""
        self.age = LatencyHistogram()
        # (key, payload, (receive ns, publish ns or -1), transport, attachment bytes or None)
        self._queue: deque[tuple[str, bytes, tuple[int, int], str, bytes | None]] = deque()
        self._retry: list[tuple[str, bytes, tuple[int, int], str, bytes | None]] = []
        self._runs: dict[tuple[str, str], _RunState] = {}
        self._sim_state: dict[tuple[str, str, str], _ZoneState] = {}
        self._declared: dict[tuple[str, str], Timebase] = {}
        self._zones: dict[tuple[str, str], _ZoneInfo] = {}
        self._neg: dict[tuple[str, str], tuple[float, str, str]] = {}
        self._state: dict[tuple[str, str], _ZoneState] = {}
        self._segments: dict[str, _Segment] = {}
        self._warned: set[tuple[str, str, str]] = set()
        self._backfill_q: deque[tuple[str, str, int, int]] = deque()
        self.recent_gaps: deque[tuple[str, str, int, int]] = deque(maxlen=1000)
        """The last gaps found ``(facility, zone, start_ns, end_ns)``, requested or not."""
        self._backfill_busy = threading.Event()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._fold_wake = threading.Event()
        self._worker_done = threading.Event()
        self._seg_lock = threading.Lock()  # a flush's commit vs. a segment's rotation
        self._holder_lock = threading.Lock()
        self._holder: Any = None  # connection holding the session locks of our open segments
        self._maint_engine: Engine | None = None
        self._threads: list[threading.Thread] = []
        self._session: Any = None
        self._subs: list[Any] = []
        self._started = False

    @property
    def key_exprs(self) -> list[str]:
        """The Zenoh key expressions this worker subscribes to."""
        if self.facilities is None:
            return [KEY_EXPR]
        return [f"canopy/{f}/*/telemetry" for f in sorted(self.facilities)]

    @property
    def mqtt_topics(self) -> list[str]:
        """The MQTT topic filters of this worker's share (for :class:`backend.ingest.mqtt_bridge.MqttBridge`)."""
        if self.facilities is None:
            return ["canopy/+/+/telemetry"]
        return [f"canopy/{f}/+/telemetry" for f in sorted(self.facilities)]

    # ------------------------------------------------------------------ life cycle

    def start(self) -> None:
        """Open the Zenoh session, declare the subscriber and start the worker threads."""
        if self._started:
            return
        if self.zenoh_enabled:
            import zenoh

            from twin.edge import zenoh_config

            self._session = zenoh.open(self.session_config if self.session_config is not None else zenoh_config())
            self._subs = [self._session.declare_subscriber(k, self._on_sample) for k in self.key_exprs]
        self._holder = self.engine.connect()
        self._holder.execute(sa.text("SELECT 1"))
        self._holder.commit()
        self._started = True
        self._stop.clear()
        self._worker_done.clear()
        self._threads = [threading.Thread(target=self._worker, name="canopy-live-flush", daemon=True),
                         threading.Thread(target=self._maintainer, name="canopy-live-fold", daemon=True)]
        if self.backfill_enabled:
            self._threads.append(threading.Thread(target=self._backfiller, name="canopy-live-backfill", daemon=True))
        for t in self._threads:
            t.start()

    def stop(self, *, timeout_s: float = 60.0) -> None:
        """Stop receiving, flush what is queued, close and archive the open segments [timeout_s: s]."""
        if not self._started:
            return
        for sub in self._subs:
            sub.undeclare()
        self._subs = []
        self._stop.set()
        self._wake.set()
        for t in self._threads:
            t.join(timeout_s)
        self._threads = []
        if self._session is not None:
            self._session.close()
            self._session = None
        if self._holder is not None:
            self._holder.close()  # releases the session locks of segments not archived
            self._holder = None
        self._started = False
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> "LiveIngest":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ input

    def _on_sample(self, sample: Any) -> None:
        # Transport thread: copy out the bytes and return (no decoding here).
        recv = time.time_ns()
        att = sample.attachment
        pub = -1
        a = None
        if att is not None:
            a = att.to_bytes()
            if len(a) in (12, 56):  # sequence number + publish time (+ timebase: twin.edge.timebase)
                pub = int.from_bytes(a[4:12], "little", signed=True)
        self._queue.append((str(sample.key_expr), sample.payload.to_bytes(), (recv, pub), "zenoh", a))
        self.n_callbacks += 1

    def enqueue(self, key: str, payload: bytes, *, recv_ns: int | None = None, transport: Transport = "mqtt") -> None:
        """Queue one message for the worker (thread-safe; used by the MQTT bridge)."""
        self._queue.append((key, bytes(payload), (time.time_ns() if recv_ns is None else int(recv_ns), -1), transport,
                            None))

    def wait_idle(self, *, timeout_s: float = 30.0) -> bool:
        """Wait until the queue is empty, a flush has passed, no backfill is pending and what was
        committed is folded into the rollups [s]."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            f0 = self.stats.flushes
            if not self._queue and not self._backfill_q and not self._backfill_busy.is_set():
                while time.monotonic() < end and self.stats.flushes < f0 + 2:
                    time.sleep(0.02)
                if not self._queue and not self._backfill_q and not self._backfill_busy.is_set():
                    k0 = self.stats.folds
                    self._fold_wake.set()
                    while time.monotonic() < end and self.stats.folds < k0 + 1:
                        time.sleep(0.02)
                    if self.stats.folds > k0 and not self._queue:
                        return True
            time.sleep(0.02)
        return False

    def summary(self) -> dict[str, Any]:
        """Counters and latency percentiles as plain data."""
        s = self.stats
        return {
            "received": s.received, "committed": s.committed, "duplicates": s.duplicates,
            "already_covered": s.already_covered, "rejected": dict(s.rejected),
            "rejected_reasons": dict(s.reasons), "simulated_committed": s.simulated_committed,
            "simulated_runs": dict(s.simulated), "gaps": s.gaps,
            "backfill_requests": s.backfill_requests, "backfilled": s.backfilled, "flushes": s.flushes,
            "flush_errors": s.flush_errors, "segments_closed": s.segments_closed,
            "segments_recovered": s.segments_recovered, "folds": s.folds, "folded_samples": s.folded_samples,
            "fold_errors": s.fold_errors,
            "by_transport": dict(s.by_transport), "zenoh_callbacks": self.n_callbacks,
            "last_seq": {f"{f}/{z}": st.last_seq for (f, z), st in sorted(self._state.items())},
            "latency_p50_s": self.latency.percentile(50), "latency_p99_s": self.latency.percentile(99),
            "latency_max_s": self.latency.max_s if self.latency.count else None,
            "publish_latency_p50_s": self.publish_latency.percentile(50),
            "publish_latency_p99_s": self.publish_latency.percentile(99),
            "publish_latency_count": self.publish_latency.count,
            "age_p50_s": self.age.percentile(50), "age_p99_s": self.age.percentile(99),
            "age_max_s": self.age.max_s if self.age.count else None,
        }

    # ------------------------------------------------------------------ worker

    def _worker(self) -> None:
        try:
            while True:
                stopping = self._stop.is_set()
                self._wake.wait(self.flush_interval_s)
                self._wake.clear()
                try:
                    self.flush()
                except Exception:  # never let the worker die; the batch was put back or counted
                    log.exception("live ingest: flush failed")
                if stopping and not self._queue and not self._retry:
                    break
        finally:
            self._worker_done.set()

    def _maintainer(self) -> None:
        """Fold, rotate segments, recover orphans; after the worker's last flush, everything."""
        next_fold = time.monotonic() + self.fold_interval_s
        next_recover = time.monotonic()
        while True:
            final = self._worker_done.is_set()
            now = time.monotonic()
            if final or now >= next_fold or self._fold_wake.is_set():
                self._fold_wake.clear()
                try:
                    self.fold()
                except Exception:
                    self.stats.fold_errors += 1
                    log.exception("live ingest: fold failed (the rows stay unfolded and are retried)")
                next_fold = now + self.fold_interval_s
            try:
                self._rotate_segments(force=final)
            except Exception:
                log.exception("live ingest: archiving a segment failed (retried)")
            if now >= next_recover and not final:
                try:
                    self.recover_orphans()
                except Exception:
                    log.exception("live ingest: recovering open segments failed")
                next_recover = now + self.recover_interval_s
            if final:
                try:
                    self.fold()  # what the rotation's last flushes left
                except Exception:
                    self.stats.fold_errors += 1
                    log.exception("live ingest: final fold failed")
                break
            self._fold_wake.wait(min(0.2, self.fold_interval_s))

    def _reject(self, n: int, fac: str, zone: str, kind: str, reason: str) -> None:
        self.stats.rejected[kind] = self.stats.rejected.get(kind, 0) + n
        self.stats.reasons[kind] = f"{fac}/{zone}: {reason}"
        if (fac, zone, kind) not in self._warned:
            self._warned.add((fac, zone, kind))
            log.warning("live ingest: rejected %d sample(s) of %s/%s: %s", n, fac, zone, reason)

    def _prefetch_zones(self, conn: Connection, keys: list[tuple[str, str]]) -> None:
        """Catalogue look-up of the zones a flush sees for the first time, in two queries (the first
        flush after start-up sees every zone of the fleet at once)."""
        todo = [k for k in keys if k not in self._zones and k not in self._neg]
        if len(todo) < 2:
            return
        keys = {zid: (fac, key) for fac, key, zid in conn.execute(sa.text(
            "SELECT z.facility_id, z.key, z.id FROM zones z "
            "JOIN unnest(CAST(:f AS text[]), CAST(:k AS text[])) AS u(f, k) ON u.f = z.facility_id AND u.k = z.key"),
            {"f": [f for f, _ in todo], "k": [z for _, z in todo]})}
        for zid, _, pts in _zone_catalogues(conn, list(keys)):
            info = _zone_info_of(zid, pts)
            if info is not None:  # else _zone_info reports the catalogue
                self._zones[keys[zid]] = info

    def _zone_info(self, conn: Connection, fac: str, zone: str) -> tuple[_ZoneInfo | None, str, str]:
        key = (fac, zone)
        if key in self._zones:
            return self._zones[key], "", ""
        neg = self._neg.get(key)
        if neg is not None and time.monotonic() - neg[0] < _NEG_CACHE_S:
            return None, neg[1], neg[2]
        if conn.execute(sa.select(Facility.id).where(Facility.id == fac)).scalar() is None:
            kind, why = "unknown_facility", (f"facility {fac!r} is not in the catalogue; expected a registered "
                                             "facility (register it first)")
        else:
            zid = conn.execute(sa.select(Zone.id).where(Zone.facility_id == fac, Zone.key == zone)).scalar()
            if zid is None:
                kind, why = "unknown_zone", f"zone {zone!r} of facility {fac!r} is not registered"
            else:
                cat = _zone_catalogues(conn, [zid])
                info = _zone_info_of(zid, cat[0][2]) if cat else None
                if info is None:
                    idx = [p.index for _, p in cat[0][2]] if cat else []
                    kind, why = "catalogue", (f"zone {fac}/{zone}: expected registered points with indices "
                                              f"0..n-1, found indices {idx[:10]}")
                else:
                    self._zones[key] = info
                    self._neg.pop(key, None)
                    return info, "", ""
        self._neg[key] = (time.monotonic(), kind, why)
        return None, kind, why

    def flush(self) -> int:
        """Ingest everything queued now, in one transaction; returns the samples committed."""
        retry, self._retry = self._retry, []
        items = list(retry)
        while self._queue:
            items.append(self._queue.popleft())
        if not items:
            self.stats.flushes += 1
            return 0
        self.stats.received += len(items) - len(retry)
        try:
            return self._flush_items(items)
        except Exception:
            if retry:  # second failure of the same messages: give up on them, counted
                self._reject(len(items), "*", "*", "db_error", "the flush transaction failed twice")
            else:  # put the batch back once; the zones' state is unchanged, so a retry is exact
                self._retry = items
            raise

    def _flush_items(self, items: list[tuple[str, bytes, tuple[int, int], str, bytes | None]]) -> int:
        # (facility, zone, run id or None) -> [(payload, (receive ns, publish ns))]
        groups: dict[tuple[str, str, str | None], list[tuple[bytes, tuple[int, int]]]] = {}
        timebases: dict[bytes, Timebase | str] = {}  # a flush's puts of one run share one declaration
        for key, payload, recv, transport, att in items:
            self.stats.by_transport[transport] = self.stats.by_transport.get(transport, 0) + 1
            fz = _parse_key(key)
            if fz is None:
                self._reject(1, "?", "?", "key", f"key {key!r}: expected canopy/<facility>/<zone>/telemetry")
                continue
            if self.facilities is not None and fz[0] not in self.facilities:
                self._reject(1, fz[0], fz[1], "not_in_share",
                             f"facility {fz[0]!r} is not in this worker's share {sorted(self.facilities)}")
                continue
            run = None
            if att and len(att) not in (4, 12):
                tail = att[12:]
                tb = timebases.get(tail)
                if tb is None:
                    try:
                        tb = parse_attachment(att)[1]
                        if tb is None:
                            raise TimebaseError("expected a timebase declaration, found none")
                    except TimebaseError as exc:
                        tb = str(exc)
                    timebases[tail] = tb
                if isinstance(tb, str):
                    self._reject(1, fz[0], fz[1], "timebase", f"{tb}; the message was not ingested")
                    continue
                run = tb.run_id
                self._declared[(fz[0], run)] = tb
            groups.setdefault((fz[0], fz[1], run), []).append((payload, recv))
        now_ns = time.time_ns()
        limit = now_ns + int(self.policy.future_tolerance_s * NS)
        todo = []  # (fac, zone, info, st, t, seq, values, quality, recv)
        sim_todo = []  # (fac, zone, run id, info, st, t, seq, values, quality, recv)
        with self.engine.connect() as conn:
            self._prefetch_zones(conn, list({(f, z) for f, z, _ in groups}))
            for (fac, zone, run), msgs in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2] or "")):
                info, kind, why = self._zone_info(conn, fac, zone)
                if info is None:
                    self._reject(len(msgs), fac, zone, kind, why)
                    continue
                decoded = self._decode(fac, zone, info, msgs)
                if decoded is None:
                    continue
                b, recv = decoded
                t, seq, v, q = b.t_ns, b.sequence, b.values, b.quality
                if run is None:
                    future = t > limit
                    if future.any():
                        self._reject(int(future.sum()), fac, zone, "clock_skew",
                                     f"sample time up to {(int(t.max()) - now_ns) / 1e9:.1f} s after the server "
                                     f"clock; expected at most {self.policy.future_tolerance_s:g} s for real-time "
                                     "data. An accelerated or simulated edge must declare its timebase in the "
                                     "telemetry attachment (`canopy edge run --speed N` does; docs/edge.md, "
                                     "\"Timebase\"), and its samples are then stored as a simulated run")
                        keep = ~future
                        t, seq, v, q, recv = t[keep], seq[keep], v[keep], q[keep], recv[keep]
                else:
                    tb = self._declared[(fac, run)]
                    # the declared clock at receive time; an edge-cloud clock offset of d wall seconds
                    # shifts it by speed * d simulated seconds
                    ahead = (t - tb.sim_epoch_ns) - tb.speed * (recv[:, 0] - tb.wall_epoch_ns)  # [ns], float
                    future = ahead > self.policy.future_tolerance_s * tb.speed * NS
                    if future.any():
                        self._reject(int(future.sum()), fac, zone, "clock_skew",
                                     f"simulated run {run}: sample time up to {float(ahead.max()) / 1e9:.1f} s "
                                     f"after its declared clock (speed {tb.speed:g}, simulated "
                                     f"{tb.sim_epoch_ns} ns at wall {tb.wall_epoch_ns} ns); expected at most "
                                     f"{self.policy.future_tolerance_s * tb.speed:g} s (the clock tolerance "
                                     f"{self.policy.future_tolerance_s:g} s times the speed)")
                        keep = ~future
                        t, seq, v, q, recv = t[keep], seq[keep], v[keep], q[keep], recv[keep]
                if t.size > 1:
                    o = np.argsort(t, kind="stable")
                    t, seq, v, q, recv = t[o], seq[o], v[o], q[o], recv[o]
                if run is None:
                    st = self._state.setdefault((fac, zone), _ZoneState())
                else:
                    st = self._sim_state.setdefault((fac, zone, run), _ZoneState())
                new = np.ones(t.size, dtype=bool)
                if t.size > 1:
                    new[1:] = np.diff(t) > 0
                if st.last_t is not None:
                    new &= t > st.last_t
                if not new.all():  # (most flushes bring one new message per zone: no copies then)
                    self.stats.duplicates += int((~new).sum())
                    t, seq, v, q, recv = t[new], seq[new], v[new], q[new], recv[new]
                if not t.size:
                    continue
                if run is None:
                    todo.append((fac, zone, info, st, t, seq, v, q, recv))
                else:
                    sim_todo.append((fac, zone, run, info, st, t, seq, v, q, recv))
            committed = self._commit_sim(conn, sim_todo) if sim_todo else 0
            if not todo:
                self.stats.flushes += 1
                return committed
            committed += self._commit(conn, todo)
        return committed

    def _decode(self, fac: str, zone: str, info: _ZoneInfo, msgs: list[tuple[bytes, tuple[int, int]]]
                ) -> tuple[Any, NDArray[np.int64]] | None:
        """One zone's messages as one batch and their ``(receive, publish)`` times; a message that
        does not decode, names another zone or has another point count is rejected alone, with
        its reason, and the others go on (None when none is left)."""
        payloads = [m for m, _ in msgs]
        recv = np.array([r for _, r in msgs], dtype=np.int64).reshape(-1, 2)  # receive, publish (-1: none)
        b = None
        try:
            b = decode_known(payloads, info.layout) if info.layout is not None else None
            if b is None:
                b = decode_batch(payloads)
        except TelemetryError:
            b = None
        if b is not None and (b.facility_id, b.zone_id, b.values.shape[1]) == (fac, zone, len(info.points)):
            if info.layout is None:
                info.layout = make_layout(facility_id=fac, zone_id=zone, n_points=len(info.points))
            return b, recv
        good = []  # the batch failed: judge message by message
        for i, m in enumerate(payloads):
            try:
                smp = decode_zone_sample(m)
            except TelemetryError as exc:
                self._reject(1, fac, zone, "decode", f"expected a canopy.ZoneTelemetry message ({len(m)} bytes): {exc}")
                continue
            if (smp.facility_id, smp.zone_id) != (fac, zone):
                self._reject(1, fac, zone, "key_mismatch", f"expected facility/zone {fac}/{zone} in the message "
                             f"(the key), found {smp.facility_id}/{smp.zone_id}")
                continue
            if smp.values.size != len(info.points):
                self._reject(1, fac, zone, "catalogue", f"expected {len(info.points)} values per message (the "
                             f"registered catalogue), found {smp.values.size}")
                continue
            good.append(i)
        if not good:
            return None
        return decode_batch([payloads[i] for i in good]), recv[good]

    def _run_ids(self, conn: Connection, runs: set[tuple[str, str]]) -> dict[tuple[str, str], int]:
        """Row ids of the simulated runs of a flush; a run seen for the first time is registered
        with its declaration, one whose declaration changed gets the new anchor."""
        out = {}
        for fac, run in sorted(runs):
            tb = self._declared[(fac, run)]
            known = self._runs.get((fac, run))
            if known is not None and (known.speed, known.sim_epoch_ns, known.wall_epoch_ns) == (
                    tb.speed, tb.sim_epoch_ns, tb.wall_epoch_ns):
                out[(fac, run)] = known.row_id
                continue
            row = conn.execute(sa.text(
                "INSERT INTO sim_runs (facility_id, run_key, speed, sim_epoch_ns, wall_epoch_ns) "
                "VALUES (:f, :r, :s, :se, :we) ON CONFLICT (facility_id, run_key) DO UPDATE SET "
                "sim_epoch_ns = excluded.sim_epoch_ns, wall_epoch_ns = excluded.wall_epoch_ns, "
                "speed = excluded.speed, last_seen_at = now() RETURNING id"),
                {"f": fac, "r": run, "s": tb.speed, "se": tb.sim_epoch_ns, "we": tb.wall_epoch_ns}).scalar_one()
            if known is None:
                log.info("live ingest: simulated run %s of %s at %gx (declared timebase): stored apart from real "
                         "time", run, fac, tb.speed)
            self._runs[(fac, run)] = _RunState(row, tb.speed, tb.sim_epoch_ns, tb.wall_epoch_ns)
            out[(fac, run)] = row
        return out

    def _commit_sim(self, conn: Connection, todo: list) -> int:
        """Commit a flush's samples of simulated runs (one transaction): ``sim_samples`` rows and
        the runs' time ranges. No coverage, rollups, alarms or archive: the facility's real time
        line is untouched."""
        trans = conn.get_transaction() if conn.in_transaction() else conn.begin()
        try:
            ids = self._run_ids(conn, {(fac, run) for fac, _z, run, *_ in todo})
            rows_out, per_run = [], {}
            for fac, zone, run, info, st, t, seq, v, q, recv in todo:
                rid = ids[(fac, run)]
                rows_out.append((rid, info.zone_id, int(t[0]), int(t[-1]), int(t.size), int(v.shape[1]),
                                 t.astype("<i8").tobytes(), (seq & _U32).astype("<u4").tobytes(),
                                 np.ascontiguousarray(v, dtype="<f4").tobytes(),
                                 np.ascontiguousarray(q, dtype=np.uint8).tobytes()))
                lo, hi, n = per_run.get(rid, (int(t[0]), int(t[-1]), 0))
                per_run[rid] = (min(lo, int(t[0])), max(hi, int(t[-1])), n + int(t.size))
            raw = conn.connection.driver_connection
            with raw.cursor() as cur:
                with cur.copy("COPY sim_samples (run_id, zone_id, start_ns, end_ns, n_samples, n_points, t_ns, seq, "
                              "vals, quality) FROM STDIN (FORMAT BINARY)") as cp:
                    cp.set_types(["int8", "int4", "int8", "int8", "int4", "int4", "bytea", "bytea", "bytea", "bytea"])
                    for r in rows_out:
                        cp.write_row(r)
            conn.execute(sa.text(
                "UPDATE sim_runs SET start_ns = least(coalesce(start_ns, :lo), :lo), "
                "end_ns = greatest(coalesce(end_ns, :hi), :hi), n_samples = n_samples + :n, last_seen_at = now() "
                "WHERE id = :id"), [{"id": k, "lo": a, "hi": b, "n": n} for k, (a, b, n) in per_run.items()])
            trans.commit()
        except BaseException:
            if trans.is_active:
                trans.rollback()
            self.stats.flush_errors += 1
            raise
        commit_ns = time.time_ns()
        n_all = 0
        recv_all = []
        for fac, zone, run, info, st, t, seq, v, q, recv in todo:
            st.last_t, st.last_seq = int(t[-1]), int(seq[-1])
            n_all += int(t.size)
            key = f"{fac}/{run}"
            self.stats.simulated[key] = self.stats.simulated.get(key, 0) + int(t.size)
            recv_all.append(recv)
        rp = np.concatenate(recv_all)
        self.latency.add((commit_ns - rp[:, 0]) / 1e9)
        pub = rp[:, 1]
        if (pub >= 0).any():
            self.publish_latency.add((commit_ns - pub[pub >= 0]) / 1e9)
        self.stats.committed += n_all
        self.stats.simulated_committed += n_all
        return n_all

    def _commit(self, conn: Connection, todo: list) -> int:
        """One transaction for the whole flush, with a fixed number of statements (not per zone)."""
        with self._seg_lock:
            return self._commit_locked(conn, todo)

    def _start_gaps(self, conn: Connection, first: list[tuple[str, str, int, int]]) -> list[tuple[str, str, int, int]]:
        """Backfill requests for zones seen for the first time since start-up: every coverage gap
        within ``backfill_horizon_s`` before their first sample; everything for a zone never covered."""
        from .query import zone_coverage

        if not first:
            return []
        zids = [zid for _, _, zid, _ in first]
        known = set(conn.execute(sa.text(
            "SELECT DISTINCT zone_id FROM zone_coverage WHERE zone_id = ANY(CAST(:z AS int[]))"), {"z": zids}).scalars())
        out = []
        h = int(self.backfill_horizon_s * NS)
        for fac, zone, zid, t0 in first:
            if zid not in known:
                out.append((fac, zone, 0, t0))
                continue
            for g in zone_coverage(conn, zid, start_ns=max(t0 - h, 0), end_ns=t0, gap_factor=self.policy.gap_factor)["gaps"]:
                if g["end_ns"] > g["start_ns"]:
                    out.append((fac, zone, int(g["start_ns"]), int(g["end_ns"])))
        return out

    def _commit_locked(self, conn: Connection, todo: list) -> int:
        # the catalogue look-ups of this flush already began the transaction
        trans = conn.get_transaction() if conn.in_transaction() else conn.begin()
        new_objects: dict[str, int] = {}
        cov_updates: list[tuple[_ZoneState, int, int, int]] = []
        gaps: list[tuple[str, str, int, int]] = []
        kept_all = []
        try:
            keys = sorted(f"canopy.zone:{fac}/{zone}" for fac, zone, *_ in todo)
            conn.execute(sa.text("SELECT count(pg_advisory_xact_lock(hashtext(k))) FROM "
                                 "(SELECT k FROM unnest(CAST(:keys AS text[])) AS k ORDER BY k) AS s"), {"keys": keys})
            zids = [info.zone_id for _, _, info, *_ in todo]
            gaps += self._start_gaps(conn, [(fac, zone, info.zone_id, int(t[0]))
                                            for fac, zone, info, st, t, *_ in todo if st.last_seq is None])
            t_lo = min(int(t[0]) for *_, t, _s, _v, _q, _r in todo)
            t_hi = max(int(t[-1]) for *_, t, _s, _v, _q, _r in todo)
            cov: dict[int, list[tuple[int, int]]] = {}
            for zid, s0, e0 in conn.execute(sa.text(
                    "SELECT zone_id, start_ns, end_ns FROM zone_coverage WHERE zone_id = ANY(CAST(:z AS int[])) "
                    "AND end_ns >= :lo AND start_ns <= :hi"), {"z": zids, "lo": t_lo, "hi": t_hi}):
                cov.setdefault(zid, []).append((s0, e0))
            rows_out, upd, ins, ins_state, obj_range = [], [], [], [], {}
            for fac, zone, info, st, t, seq, v, q, recv in todo:
                if st.last_seq is not None:  # gaps: a jump in sequence numbers
                    prev_seq = np.concatenate(([st.last_seq], seq[:-1]))
                    prev_t = np.concatenate(([st.last_t], t[:-1]))
                    for i in np.flatnonzero(((seq - prev_seq) & _U32) > 1).tolist():
                        gaps.append((fac, zone, int(prev_t[i]) + 1, int(t[i])))
                rows = cov.get(info.zone_id, [])
                if rows:
                    cs, ce = _merge_intervals(np.array([r[0] for r in rows], np.int64),
                                              np.array([r[1] for r in rows], np.int64))
                    keep = ~covered(t, cs, ce)
                else:
                    keep = np.ones(t.size, dtype=bool)
                n_cov = int((~keep).sum())
                if n_cov:
                    kt, ks, kv, kq, kr = t[keep], seq[keep], v[keep], q[keep], recv[keep]
                else:
                    kt, ks, kv, kq, kr = t, seq, v, q, recv
                kept_all.append((fac, zone, info, st, t, seq, kt, kr, n_cov))
                if kt.size == 0:
                    continue
                seg = self._segment(fac)
                oid = seg.object_id or new_objects.get(fac)
                if oid is None:
                    oid = conn.execute(sa.insert(ArchiveObject).values(
                        sha256=hashlib.sha256(f"canopy-live-open:{seg.token}".encode()).hexdigest(),
                        facility_id=fac, kind="canopy", source="live", state="open",
                        original_name=f"live-open/{fac}/{seg.token}.mcap", size_bytes=1, start_ns=int(kt[0]),
                        end_ns=int(kt[-1]), message_count=0, channel_count=0).returning(ArchiveObject.id)).scalar_one()
                    new_objects[fac] = oid
                lo, hi = obj_range.get(oid, (int(kt[0]), int(kt[-1])))
                obj_range[oid] = (min(lo, int(kt[0])), max(hi, int(kt[-1])))
                rows_out.append((oid, info.zone_id, int(kt[0]), int(kt[-1]), int(kt.size), int(kv.shape[1]),
                                 kt.astype("<i8").tobytes(), ks.astype("<u4").tobytes(),
                                 np.ascontiguousarray(kv, dtype="<f4").tobytes(),
                                 np.ascontiguousarray(kq, dtype=np.uint8).tobytes()))
                # coverage runs: consecutive sequence numbers of the kept samples
                if kt.size > 1:
                    cut = np.flatnonzero(((ks[1:] - ks[:-1]) & _U32) != 1) + 1
                    bounds = [0, *cut.tolist(), int(kt.size)]
                else:
                    bounds = [0, 1]
                row, end_seq = st.cov_row, st.cov_end_seq
                last_new = None
                for j, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
                    n = b - a
                    per = int(np.median(np.diff(kt[a:b]))) if n > 1 else 0
                    if (j == 0 and row is not None and st.cov_object == oid and end_seq is not None
                            and ((int(ks[a]) - end_seq) & _U32) == 1):
                        upd.append((row, int(kt[b - 1]), n, per))
                    else:
                        ins.append(dict(zone_id=info.zone_id, object_id=oid, start_ns=int(kt[a]),
                                        end_ns=int(kt[b - 1]), n_samples=n, period_ns=per))
                        last_new = len(ins) - 1
                    end_seq = int(ks[b - 1])
                ins_state.append((st, row, last_new, oid, end_seq))
            if upd:
                conn.execute(sa.text(
                    "UPDATE zone_coverage c SET end_ns = u.e, n_samples = c.n_samples + u.n, "
                    "period_ns = greatest(c.period_ns, u.p) FROM unnest(CAST(:id AS bigint[]), CAST(:e AS bigint[]), "
                    "CAST(:n AS bigint[]), CAST(:p AS bigint[])) AS u(id, e, n, p) WHERE c.id = u.id"),
                    {"id": [u[0] for u in upd], "e": [u[1] for u in upd], "n": [u[2] for u in upd],
                     "p": [u[3] for u in upd]})
            new_ids: list[int] = []
            if ins:
                new_ids = list(conn.execute(sa.insert(ZoneCoverage).returning(
                    ZoneCoverage.id, sort_by_parameter_order=True), ins).scalars())
            for st, row, last_new, oid, end_seq in ins_state:
                cov_updates.append((st, new_ids[last_new] if last_new is not None else row, oid, end_seq))
            if obj_range:
                conn.execute(sa.text("UPDATE archive_objects SET start_ns = least(start_ns, :lo), "
                                     "end_ns = greatest(end_ns, :hi) WHERE id = :id"),
                             [{"id": k, "lo": a, "hi": b} for k, (a, b) in obj_range.items()])
            if rows_out:
                raw = conn.connection.driver_connection
                with raw.cursor() as cur:
                    with cur.copy("COPY live_samples (object_id, zone_id, start_ns, end_ns, n_samples, n_points, "
                                  "t_ns, seq, vals, quality) FROM STDIN (FORMAT BINARY)") as cp:
                        cp.set_types(["int8", "int4", "int8", "int8", "int4", "int4", "bytea", "bytea", "bytea",
                                      "bytea"])
                        for r in rows_out:
                            cp.write_row(r)
            trans.commit()
        except BaseException:
            if trans.is_active:
                trans.rollback()
            self.stats.flush_errors += 1
            raise
        commit_ns = time.time_ns()
        self.stats.flushes += 1
        committed = 0
        for fac, oid in new_objects.items():
            self._segments[fac].object_id = oid
        for st, row, oid, end_seq in cov_updates:
            st.cov_row, st.cov_object, st.cov_end_seq = row, oid, end_seq
        recv_all, t_all = [], []
        for fac, zone, info, st, t, seq, kt, kr, n_cov in kept_all:
            st.last_t, st.last_seq = int(t[-1]), int(seq[-1])
            self.stats.already_covered += n_cov
            if kt.size == 0:
                continue
            committed += int(kt.size)
            recv_all.append(kr)
            t_all.append(kt)
        if recv_all:
            rp = np.concatenate(recv_all)
            self.latency.add((commit_ns - rp[:, 0]) / 1e9)
            pub = rp[:, 1]
            if (pub >= 0).any():
                self.publish_latency.add((commit_ns - pub[pub >= 0]) / 1e9)
            self.age.add((commit_ns - np.concatenate(t_all)) / 1e9)
        self.stats.committed += committed
        for g in gaps:
            self.stats.gaps += 1
            self.recent_gaps.append(g)
            if self.backfill_enabled:
                self.stats.backfill_requests += 1
                self._backfill_q.append(g)
        return committed

    # ------------------------------------------------------------------ segments

    def _segment(self, fac: str) -> _Segment:
        """The facility's open segment; a new one holds its owner lock before any row names it."""
        seg = self._segments.get(fac)
        if seg is None:
            token = uuid.uuid4().hex
            self._lock_token(token, take=True)
            seg = self._segments[fac] = _Segment(facility=fac, opened=time.monotonic(), token=token)
        return seg

    def _lock_token(self, token: str, *, take: bool, try_only: bool = False) -> bool:
        """Take (blocking or ``try_only``) or release the session lock ``canopy.live-open:<token>``."""
        fn = ("pg_try_advisory_lock" if try_only else "pg_advisory_lock") if take else "pg_advisory_unlock"
        with self._holder_lock:
            if self._holder is None:
                raise LiveIngestError("live ingest: not started (no lock connection)")
            got = self._holder.execute(sa.text(f"SELECT {fn}(hashtext(:k))"), {"k": f"canopy.live-open:{token}"}).scalar()
            self._holder.commit()
        return bool(got) if take else True

    def _rotate_segments(self, *, force: bool) -> None:
        """Archive the segments open for ``segment_seconds`` (all with ``force``; else at most one
        per call, so that segments opened together are archived one after the other between
        flushes instead of in one burst that holds the interpreter)."""
        now = time.monotonic()
        due: list[_Segment] = []
        with self._seg_lock:  # no flush is between its COPY and its commit now
            for fac in list(self._segments):
                seg = self._segments[fac]
                if not force and due:
                    break
                if force or now - seg.opened >= self.segment_seconds:
                    del self._segments[fac]
                    due.append(seg)
                    for st in self._state.values():
                        if st.cov_object is not None and st.cov_object == seg.object_id:
                            st.cov_row = st.cov_object = st.cov_end_seq = None
        for seg in due:
            try:
                if seg.object_id is not None:
                    self.archive_object(seg.object_id)
                    self.stats.segments_closed += 1
            finally:
                self._lock_token(seg.token, take=False)

    def archive_object(self, object_id: int) -> str | None:
        """Write an open live object's ``live_samples`` rows into an MCAP file, archive and index it.

        Returns the sha256 under which the bytes are archived (None when the object had no rows
        and was removed). The archive row gets ``state='closed'`` with the file's real digest,
        size, time range and counts, its channels and quality events; folded rows are deleted by
        the next fold.
        """
        from ..db.models_ingest import IngestEvent, LiveSample
        from .pipeline import QUALITY_FLAGS

        with self.engine.connect() as conn, conn.begin():
            obj = conn.execute(sa.select(ArchiveObject.id, ArchiveObject.facility_id, ArchiveObject.state,
                                         ArchiveObject.original_name)
                               .where(ArchiveObject.id == object_id).with_for_update()).first()
            if obj is None or obj.state != "open":
                return None
            fac = obj.facility_id
            token = obj.original_name.rsplit("/", 1)[-1].removesuffix(".mcap")
            rows = conn.execute(sa.select(LiveSample.zone_id, LiveSample.n_samples, LiveSample.n_points,
                                          LiveSample.t_ns, LiveSample.seq, LiveSample.vals, LiveSample.quality)
                                .where(LiveSample.object_id == object_id)
                                .order_by(LiveSample.zone_id, LiveSample.start_ns)).all()
            if not rows:
                conn.execute(sa.delete(ArchiveObject).where(ArchiveObject.id == object_id))
                return None
            per_zone = _unpack_rows(rows)
            zones = {zid: (key, pts) for zid, key, pts in _zone_catalogues(conn, list(per_zone))}
            path = self.spool / f"segment_{fac}_{token[:12]}_{uuid.uuid4().hex[:8]}.mcap"
            events = []
            starts, ends, count = [], [], 0
            with TelemetryWriter(path, facility_id=fac, fleet="", seed=0, generator_version="live") as w:
                channel_of = {}
                for zid, (t, seq, v, q) in sorted(per_zone.items(), key=lambda kv: zones[kv[0]][0]):
                    key, pts = zones[zid]
                    channel_of[zid] = w.add_zone(key, [p for _, p in pts], first_sequence=int(seq[0]))
                    w.write_block(key, t, v, quality=q)
                    starts.append(int(t[0]))
                    ends.append(int(t[-1]))
                    count += int(t.size)
                    for name, bit in QUALITY_FLAGS.items():
                        m = (q & bit) != 0
                        for col in np.flatnonzero(m.any(axis=0)).tolist():
                            tt = t[m[:, col]]
                            events.append(dict(object_id=object_id, facility_id=fac, zone_id=zid,
                                               point_id=pts[col][0], kind="quality", code=name,
                                               start_ns=int(tt[0]), end_ns=int(tt[-1]), sample_count=int(tt.size),
                                               detail={"point": pts[col][1].name}))
            digest, size = sha256_file(path)
            put = None
            try:
                dup = conn.execute(sa.select(ArchiveObject.id).where(ArchiveObject.sha256 == digest)).scalar()
                if dup is not None:  # identical bytes already archived: point coverage and rows there
                    conn.execute(sa.update(ZoneCoverage).where(ZoneCoverage.object_id == object_id)
                                 .values(object_id=dup))
                    conn.execute(sa.update(LiveSample).where(LiveSample.object_id == object_id).values(object_id=dup))
                    conn.execute(sa.delete(ArchiveObject).where(ArchiveObject.id == object_id))
                else:
                    conn.execute(sa.update(ArchiveObject).where(ArchiveObject.id == object_id).values(
                        sha256=digest, size_bytes=size, start_ns=min(starts), end_ns=max(ends), state="closed",
                        message_count=count, channel_count=len(per_zone),
                        original_name=f"live/{fac}/{min(starts)}_{token[:8]}.mcap"))
                    conn.execute(sa.insert(ArchiveChannel), [
                        dict(object_id=object_id, channel_id=channel_of[zid], topic=telemetry_topic(fac, zones[zid][0]),
                             message_encoding="protobuf", schema_name="canopy.ZoneTelemetry",
                             schema_encoding="protobuf", message_count=int(t.size), start_ns=int(t[0]),
                             end_ns=int(t[-1]), zone_id=zid) for zid, (t, _s, _v, _q) in per_zone.items()])
                    if events:
                        conn.execute(sa.insert(IngestEvent), events)
                    put = self.store.put_file(path, sha256=digest, move=False)
            except BaseException:
                if put is not None and put.created:
                    self.store.delete(digest)
                raise
            finally:
                path.unlink(missing_ok=True)
        log.info("live ingest: archived segment of %s (%d samples, %d bytes, %s)", fac, count, size, digest[:12])
        return digest

    def recover_orphans(self) -> int:
        """Archive the open live objects whose owner is gone (its session lock is free); returns how many."""
        with self.engine.connect() as conn:
            rows = conn.execute(sa.select(ArchiveObject.id, ArchiveObject.original_name)
                                .where(ArchiveObject.state == "open", ArchiveObject.source == "live")).all()
        mine = {seg.token for seg in list(self._segments.values())}
        n = 0
        for oid, name in rows:
            token = name.rsplit("/", 1)[-1].removesuffix(".mcap")
            if token in mine or not self._lock_token(token, take=True, try_only=True):
                continue
            try:
                self.archive_object(oid)
                n += 1
                self.stats.segments_recovered += 1
                log.info("live ingest: archived open segment %s of a stopped ingest (object %d)", token[:12], oid)
            finally:
                self._lock_token(token, take=False)
        return n

    def _point_ids(self, conn: Connection, zone_ids: list[int]) -> dict[int, list[int]]:
        """Point ids in column order of each zone (the flush's catalogue, else one query)."""
        known = {info.zone_id: info.point_ids for info in list(self._zones.values())}
        out = {z: known[z] for z in zone_ids if z in known}
        missing = [z for z in zone_ids if z not in out]
        if missing:
            out.update(conn.execute(sa.text(
                "SELECT zone_id, array_agg(id ORDER BY index) FROM points WHERE zone_id = ANY(CAST(:z AS int[])) "
                "GROUP BY zone_id"), {"z": missing}).all())
        return out

    def fold(self, *, max_rows: int = 50_000) -> int:
        """Roll up committed, unfolded ``live_samples`` rows (any worker's); returns the samples folded.

        Rows are claimed ``max_rows`` at a time in (zone, id) order, so one transaction takes all
        of a zone's pending rows and writes each of its points' open buckets once: claimed in id
        (time) order, every slice would span every zone and upsert every point's 1-minute,
        15-minute and 1-hour rows again (3× the rows of a 30 s fold of 900 zones)."""
        from ..alarms import evaluate_alarms

        total = 0
        while True:
            with self.engine.connect() as conn, conn.begin():
                rows = conn.execute(sa.text(
                    "UPDATE live_samples SET folded = true WHERE id IN (SELECT id FROM live_samples WHERE NOT folded "
                    "ORDER BY zone_id, id LIMIT :lim FOR UPDATE SKIP LOCKED) "
                    "RETURNING zone_id, n_samples, n_points, t_ns, seq, vals, quality"), {"lim": max_rows}).all()
                if rows:
                    per_zone = _unpack_rows(rows)
                    cats = self._point_ids(conn, list(per_zone))
                    stage = RollupStage(conn)
                    batches, mapping = [], {}
                    for ch, (zid, (t, _seq, v, _q)) in enumerate(per_zone.items()):
                        batches.append((t, v, ch))
                        mapping[ch] = cats[zid]
                    stage.add_many(batches)
                    stage.map_points_many(mapping)
                    stage.merge(unique=True)
                conn.execute(sa.text(
                    "DELETE FROM live_samples s USING archive_objects o WHERE s.folded AND o.id = s.object_id "
                    "AND o.state = 'closed'"))
            if not rows:
                break
            n = sum(int(t.size) for t, *_ in per_zone.values())
            total += n
            self.stats.folded_samples += n
            try:
                with self.engine.begin() as conn:
                    evaluate_alarms(conn, zone_ids=list(per_zone), start_ns=min(int(t[0]) for t, *_ in per_zone.values()),
                                    end_ns=max(int(t[-1]) for t, *_ in per_zone.values()))
            except Exception:
                log.exception("live ingest: alarm evaluation after a fold failed; run `canopy alarm evaluate`")
            if len(rows) < max_rows:
                break
        self.stats.folds += 1
        return total

    # ------------------------------------------------------------------ backfill

    def _backfiller(self) -> None:
        while not self._stop.is_set() or self._backfill_q:
            if not self._backfill_q:
                self._stop.wait(0.05)
                continue
            self._backfill_busy.set()
            try:
                fac, zone, start, end = self._backfill_q.popleft()
                self.backfill(fac, zone, start_ns=start, end_ns=end)
            except Exception:
                log.exception("live ingest: backfill failed")
            finally:
                self._backfill_busy.clear()

    def backfill(self, facility_id: str, zone_id: str, *, start_ns: int, end_ns: int) -> int:
        """Query the edge's history for ``start_ns <= t < end_ns`` and ingest it; returns samples rolled up."""
        import zenoh

        if self._session is None or end_ns <= start_ns:
            return 0
        sel = f"canopy/{facility_id}/history?zone={zone_id};start={int(start_ns)};end={int(end_ns)}"
        msgs: list[bytes] = []
        for r in self._session.get(sel, consolidation=zenoh.ConsolidationMode.NONE, timeout=self.history_timeout_s):
            if r.ok is not None:
                msgs.append(r.ok.payload.to_bytes())
            else:
                log.warning("live ingest: history %s: %s", sel, r.err.payload.to_string())
        if not msgs:
            log.info("live ingest: history %s returned nothing", sel)
            return 0
        info = self._zones.get((facility_id, zone_id))
        if info is None:
            return 0
        b = decode_batch(msgs)
        o = np.argsort(b.t_ns, kind="stable")
        t = b.t_ns[o]
        keep = np.concatenate(([True], np.diff(t) > 0)) & (t >= start_ns) & (t < end_ns)
        t, v, q = t[keep], b.values[o][keep], b.quality[o][keep]
        if t.size == 0 or v.shape[1] != len(info.points):
            return 0
        path = self.spool / f"backfill_{facility_id}_{zone_id}_{int(t[0])}_{uuid.uuid4().hex[:8]}.mcap"
        with TelemetryWriter(path, facility_id=facility_id, fleet="", seed=0, generator_version="live-backfill") as w:
            w.add_zone(zone_id, info.points, first_sequence=int(b.sequence[o][keep][0]))
            w.write_block(zone_id, t, v, quality=q)
        try:
            res = ingest_file(path, engine=self.engine, store=self.store, source="live",
                              original_name=f"backfill/{facility_id}/{zone_id}/{int(t[0])}.mcap", policy=self.policy)
        except IngestError:
            log.exception("live ingest: backfill file of %s/%s rejected", facility_id, zone_id)
            return 0
        finally:
            path.unlink(missing_ok=True)
        n = int(t.size) - res.overlap_samples_skipped
        self.stats.backfilled += n
        log.info("live ingest: backfilled %d samples of %s/%s (%s)", n, facility_id, zone_id, sel)
        return n


# ---------------------------------------------------------------------- benchmark


class _BenchSource:
    """Synthetic true values: point j of a zone is 20 + j/100 + sin(2π t / 1 day) (no physics)."""

    def __init__(self, zones: dict[str, int]) -> None:
        self.base = {z: 20.0 + np.arange(n) / 100 for z, n in zones.items()}

    def next_sample(self, t_ns: int) -> dict[str, NDArray[np.float64]]:
        s = np.sin(2 * np.pi * (t_ns % (86_400 * NS)) / (86_400 * NS))
        return {z: b + s for z, b in self.base.items()}

    def apply_recipe(self, recipe: object) -> None:
        """Recipes are not part of the benchmark."""


def _bench_layout(points: int) -> dict[str, int]:
    """Zones of a benchmark facility: 60-point zones (the demo fleet's), the rest in one more zone."""
    zones = {f"room-{i:02d}": 60 for i in range(points // 60)}
    if points % 60:
        zones[f"room-{len(zones):02d}"] = points % 60
    return zones


def _bench_publisher(port: int, facilities: int, points: int, seconds: float, buffer_root: str) -> None:
    """Child process of :func:`run_live_bench`: ``facilities`` edge agents on one session, 1 Hz, real time."""
    import json

    from twin.edge import EdgeAgent, MultiAgentLauncher, zenoh_config

    zones = _bench_layout(points)
    cat = {z: [PointInfo(index=i, name=f"p_{i}", quantity="x", unit="1") for i in range(n)] for z, n in zones.items()}
    t0 = time.time_ns()
    agents = [EdgeAgent(f"bench-live-{i:02d}", cat, _BenchSource(zones), buffer_dir=Path(buffer_root) / f"f{i:02d}",
                        buffer_max_bytes=256 * 2**20, speed=1.0, t0_ns=t0) for i in range(facilities)]
    launcher = MultiAgentLauncher(agents, session_config=zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    launcher.start()
    print("READY", flush=True)
    launcher.run(duration_s=seconds)
    time.sleep(5.0)  # keep serving history for the last gaps
    launcher.close()
    print(json.dumps({"samples": {a.facility_id: a.samples_taken for a in agents}, "t0_ns": t0}), flush=True)


def run_live_bench(*, facilities: int = 30, points: int = 1800, seconds: float = 600,
                   quick_seconds: float | None = None) -> dict[str, Any]:
    """Live benchmark: ``facilities`` edge agents × ``points`` points at 1 Hz over Zenoh on loopback.

    The agents run in a child process (real time, sample times from the wall clock of this host)
    and publish to a :class:`LiveIngest` in this process, which writes into a fresh temporary
    database on the configured server. Afterwards the rolled-up samples are counted in the
    database.

    Parameters
    ----------
    facilities : int
    points : int
        Points per facility (60-point zones).
    seconds : float
        Duration of the publishing run [s] (issue #6: 600).
    quick_seconds : float, optional
        A shorter run instead [s] (reported as such: ``live_seconds``).

    Returns
    -------
    dict
        ``live_lost`` (zone samples published but not in the rollups), ``live_p99_s`` (p99 of
        publish → commit of the sample's rollup input [s]: the edge puts its wall time in the
        attachment of every put, on the same host's clock), ``live_age_p99_s`` (p99 of sample
        time → commit: also the edge's lag between taking a sample and publishing it, an upper
        bound), ``live_latency_p99_s`` (receive → commit), counters.
    """
    import json
    import subprocess
    import sys

    from sqlalchemy.orm import Session

    from ..archive.store import LocalStore
    from ..config import get_settings
    from ..db.engine import scratch_database
    from twin.edge import zenoh_config

    run_s = float(quick_seconds if quick_seconds is not None else seconds)
    zones = _bench_layout(points)
    engine, drop_database = scratch_database("canopy_livebench", get_settings())
    try:
        with Session(engine) as s:
            for i in range(facilities):
                fid = f"bench-live-{i:02d}"
                s.add(Facility(id=fid, name=fid, kind="indoor", latitude_deg=36.2, longitude_deg=-115.1,
                               elevation_m=610.0, timezone="UTC", climate_zone="hot-dry"))
                s.flush()
                for z, n in zones.items():
                    zone = Zone(facility_id=fid, key=z, name=z, floor_area_m2=100.0, volume_m3=400.0)
                    s.add(zone)
                    s.flush()
                    s.add_all([Point(zone_id=zone.id, name=f"p_{j}", quantity="x", unit="1", sensor="", index=j)
                               for j in range(n)])
            s.commit()
        with tempfile.TemporaryDirectory(prefix="canopy-livebench-") as tmp:
            with socket.socket() as sock:
                sock.bind(("127.0.0.1", 0))
                port = int(sock.getsockname()[1])
            ing = LiveIngest(engine, LocalStore(Path(tmp) / "archive"),
                             session_config=zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]),
                             flush_interval_s=0.25, segment_seconds=600, spool_dir=Path(tmp) / "spool")
            ing.start()
            t_start = time.perf_counter()
            child = subprocess.Popen(
                [sys.executable, "-m", "backend.ingest.live", "bench-publisher", str(port), str(facilities),
                 str(points), str(run_s), str(Path(tmp) / "edge")],
                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                cwd=str(Path(__file__).resolve().parents[2]))
            try:
                assert child.stdout is not None
                line = child.stdout.readline()
                if line.strip() != "READY":
                    raise LiveIngestError(f"bench publisher: expected READY, found {line!r}")
                out, _ = child.communicate(timeout=run_s + 120)
            finally:
                if child.poll() is None:
                    child.kill()
                    child.wait(10)
            pub = json.loads(out.strip().splitlines()[-1])
            ing.wait_idle(timeout_s=120)
            ing.stop()
            elapsed = time.perf_counter() - t_start
        published = sum(pub["samples"].values()) * len(zones)
        with engine.connect() as conn:
            rolled = int(conn.execute(sa.text(
                "SELECT coalesce(sum(r.n), 0) FROM rollup_1h r JOIN points p ON p.id = r.point_id "
                "WHERE p.index = 0")).scalar())
            values = int(conn.execute(sa.text("SELECT coalesce(sum(n), 0) FROM rollup_1h")).scalar())
        s = ing.summary()
        return {
            "live_lost": published - rolled,
            "live_p99_s": s["publish_latency_p99_s"],
            "live_publish_timed_samples": s["publish_latency_count"],
            "live_age_p99_s": s["age_p99_s"],
            "live_latency_p99_s": s["latency_p99_s"],
            "live_age_max_s": s["age_max_s"],
            "live_published_samples": published,
            "live_rolled_up_samples": rolled,
            "live_values": values,
            "live_backfilled": s["backfilled"],
            "live_seconds": run_s,
            "live_facilities": facilities,
            "live_points": points,
            "live_elapsed_s": elapsed,
        }
    finally:
        drop_database()


if __name__ == "__main__":
    import sys

    if len(sys.argv) == 7 and sys.argv[1] == "bench-publisher":
        _bench_publisher(int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5]), sys.argv[6])
    else:
        raise SystemExit("usage: python -m backend.ingest.live bench-publisher PORT FACILITIES POINTS SECONDS DIR")
