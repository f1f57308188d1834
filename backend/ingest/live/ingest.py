"""The live ingest service: configuration, life cycle and threads of :class:`LiveIngest`.

:class:`LiveIngest` is the four jobs of the package (receiver and flush, segment archiving,
fold, backfill) on one shared state; this module starts and stops their threads and reports
their counters (:meth:`LiveIngest.summary`).
"""

from __future__ import annotations

import logging
import os
import socket
import tempfile
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Engine

from twin.telemetry.errors import TelemetryError
from twin.telemetry.keyspace import mqtt_topic_filters, telemetry_key_exprs, zenoh_config
from twin.telemetry.schema import check_id
from twin.telemetry.timebase import Timebase

from ...archive.store import ObjectStore
from ..pipeline import IngestPolicy
from .backfill import Backfill
from .fold import Fold
from .receiver import Receiver
from .records import Gap, LiveIngestError, Received, RunState, Segment, ZoneInfo, ZoneState
from .segments import Segments
from .stats import LatencyHistogram, LiveStats

log = logging.getLogger("backend.ingest.live")


def port_open(host: str, port: int, *, timeout_s: float = 0.5) -> bool:
    """True when something accepts TCP connections on ``host:port``."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


class LiveIngest(Receiver, Segments, Fold, Backfill):
    """Continuous ingest of Canopy telemetry from Zenoh into rollups, coverage and MCAP segments.

    Parameters
    ----------
    engine : Engine
        Database migrated to ``0002_ingest`` or later.
    store : ObjectStore
        Archive for the closed segments and backfill files.
    session_config : zenoh.Config, optional
        Config of the Zenoh session the ingest opens (e.g. ``twin.telemetry.keyspace.zenoh_config(listen=[...])``).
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
        self._queue: deque[Received] = deque()
        self._retry: list[Received] = []
        self._runs: dict[tuple[str, str], RunState] = {}
        self._sim_state: dict[tuple[str, str, str], ZoneState] = {}
        self._declared: dict[tuple[str, str], Timebase] = {}
        self._zones: dict[tuple[str, str], ZoneInfo] = {}
        self._neg: dict[tuple[str, str], tuple[float, str, str]] = {}
        self._state: dict[tuple[str, str], ZoneState] = {}
        self._segments: dict[str, Segment] = {}
        self._warned: set[tuple[str, str, str]] = set()
        self._backfill_q: deque[Gap] = deque()
        self.recent_gaps: deque[Gap] = deque(maxlen=1000)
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
        return telemetry_key_exprs(self.facilities)

    @property
    def mqtt_topics(self) -> list[str]:
        """The MQTT topic filters of this worker's share (for :class:`backend.ingest.mqtt_bridge.MqttBridge`)."""
        return mqtt_topic_filters(self.facilities)

    # ------------------------------------------------------------------ life cycle

    def start(self) -> None:
        """Open the Zenoh session, declare the subscriber and start the worker threads."""
        if self._started:
            return
        if self.zenoh_enabled:
            import zenoh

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

    # ------------------------------------------------------------------ state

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

    # ------------------------------------------------------------------ threads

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

