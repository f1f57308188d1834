"""Receiver and flush: the transports' queue, the flush worker, and the one-transaction commit.

The Zenoh subscriber callback (:meth:`Receiver._on_sample`) and the MQTT bridge
(:meth:`Receiver.enqueue`) only append a :class:`~.records.Received` to the queue. The flush
worker drains it every ``flush_interval_s``, checks keys, shares and timebase declarations
(:mod:`twin.telemetry.keyspace`), looks the zones up in the catalogue, decodes, drops
duplicates and future samples, and commits each zone's :class:`~.records.PendingSamples`: real
time into ``live_samples`` and coverage (:meth:`Receiver._commit_locked`), simulated runs into
``sim_samples`` (:meth:`Receiver._commit_sim`). Gaps found on the way are queued for backfill.
"""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import sqlalchemy as sa
from numpy.typing import NDArray
from sqlalchemy.engine import Connection, Engine

from twin.telemetry.errors import TelemetryError
from twin.telemetry.keyspace import ATTACHMENT_REAL, declares_timebase, parse_attachment, parse_telemetry_key, publish_ns
from twin.telemetry.schema import decode_batch, decode_known, decode_zone_sample, make_layout
from twin.telemetry.timebase import Timebase, TimebaseError

from ...db.models import Facility, Zone
from ...db.models_ingest import ArchiveObject, ZoneCoverage
from ..coverage import covered, merge_intervals
from ..pipeline import IngestPolicy
from .catalogue import zone_catalogues, zone_info_of
from .records import (NS, U32, CoverageTail, Gap, KeptSamples, PendingSamples, Received, RunState, Segment,
                      Transport, ZoneInfo, ZoneState)
from .stats import LatencyHistogram, LiveStats

log = logging.getLogger("backend.ingest.live")

_NEG_CACHE_S = 5.0


class Receiver:
    """The receive-and-flush job of :class:`backend.ingest.live.ingest.LiveIngest` (a mixin: the
    state below is set up by ``LiveIngest.__init__``)."""

    engine: Engine
    policy: IngestPolicy
    facilities: frozenset[str] | None
    flush_interval_s: float
    backfill_enabled: bool
    stats: LiveStats
    n_callbacks: int
    latency: LatencyHistogram
    publish_latency: LatencyHistogram
    age: LatencyHistogram
    recent_gaps: deque[Gap]
    _queue: deque[Received]
    _retry: list[Received]
    _runs: dict[tuple[str, str], RunState]
    _sim_state: dict[tuple[str, str, str], ZoneState]
    _declared: dict[tuple[str, str], Timebase]
    _zones: dict[tuple[str, str], ZoneInfo]
    _neg: dict[tuple[str, str], tuple[float, str, str]]
    _state: dict[tuple[str, str], ZoneState]
    _segments: dict[str, Segment]
    _warned: set[tuple[str, str, str]]
    _backfill_q: deque[Gap]
    _stop: threading.Event
    _wake: threading.Event
    _worker_done: threading.Event
    _seg_lock: threading.Lock
    _segment: Callable[[str], Segment]
    """The facility's open segment (the segments job, :mod:`backend.ingest.live.segments`)."""

    def _on_sample(self, sample: Any) -> None:
        # Transport thread: copy out the bytes and return (no decoding here).
        recv = time.time_ns()
        att = sample.attachment
        a = att.to_bytes() if att is not None else None
        self._queue.append(Received(str(sample.key_expr), sample.payload.to_bytes(), (recv, publish_ns(a)), "zenoh", a))
        self.n_callbacks += 1

    def enqueue(self, key: str, payload: bytes, *, recv_ns: int | None = None, transport: Transport = "mqtt") -> None:
        """Queue one message for the worker (thread-safe; used by the MQTT bridge)."""
        self._queue.append(Received(key, bytes(payload), (time.time_ns() if recv_ns is None else int(recv_ns), -1),
                                    transport, None))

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
        for zid, _, pts in zone_catalogues(conn, list(keys)):
            info = zone_info_of(zid, pts)
            if info is not None:  # else _zone_info reports the catalogue
                self._zones[keys[zid]] = info

    def _zone_info(self, conn: Connection, fac: str, zone: str) -> tuple[ZoneInfo | None, str, str]:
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
                cat = zone_catalogues(conn, [zid])
                info = zone_info_of(zid, cat[0][2]) if cat else None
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

    def _flush_items(self, items: list[Received]) -> int:
        # (facility, zone, run id or None) -> [(payload, (receive ns, publish ns))]
        groups: dict[tuple[str, str, str | None], list[tuple[bytes, tuple[int, int]]]] = {}
        timebases: dict[bytes, Timebase | str] = {}  # a flush's puts of one run share one declaration
        for m in items:
            self.stats.by_transport[m.transport] = self.stats.by_transport.get(m.transport, 0) + 1
            att = m.attachment
            fz = parse_telemetry_key(m.key)
            if fz is None:
                self._reject(1, "?", "?", "key", f"key {m.key!r}: expected canopy/<facility>/<zone>/telemetry")
                continue
            if self.facilities is not None and fz[0] not in self.facilities:
                self._reject(1, fz[0], fz[1], "not_in_share",
                             f"facility {fz[0]!r} is not in this worker's share {sorted(self.facilities)}")
                continue
            run = None
            if declares_timebase(att):
                assert att is not None
                tail = att[ATTACHMENT_REAL:]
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
            groups.setdefault((fz[0], fz[1], run), []).append((m.payload, m.times))
        now_ns = time.time_ns()
        limit = now_ns + int(self.policy.future_tolerance_s * NS)
        todo: list[PendingSamples] = []
        sim_todo: list[PendingSamples] = []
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
                    st = self._state.setdefault((fac, zone), ZoneState())
                else:
                    st = self._sim_state.setdefault((fac, zone, run), ZoneState())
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
                (todo if run is None else sim_todo).append(PendingSamples(fac, zone, run, info, st, t, seq, v, q, recv))
            committed = self._commit_sim(conn, sim_todo) if sim_todo else 0
            if not todo:
                self.stats.flushes += 1
                return committed
            committed += self._commit(conn, todo)
        return committed

    def _decode(self, fac: str, zone: str, info: ZoneInfo, msgs: list[tuple[bytes, tuple[int, int]]]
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

    # ------------------------------------------------------------------ commit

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
            self._runs[(fac, run)] = RunState(row, tb.speed, tb.sim_epoch_ns, tb.wall_epoch_ns)
            out[(fac, run)] = row
        return out

    def _commit_sim(self, conn: Connection, todo: list[PendingSamples]) -> int:
        """Commit a flush's samples of simulated runs (one transaction): ``sim_samples`` rows and
        the runs' time ranges. No coverage, rollups, alarms or archive: the facility's real time
        line is untouched."""
        trans = conn.get_transaction() if conn.in_transaction() else conn.begin()
        try:
            ids = self._run_ids(conn, {(p.facility, p.run) for p in todo if p.run is not None})
            rows_out, per_run = [], {}
            for p in todo:
                rid = ids[(p.facility, p.run)]
                t = p.t
                rows_out.append((rid, p.info.zone_id, int(t[0]), int(t[-1]), int(t.size), int(p.values.shape[1]),
                                 t.astype("<i8").tobytes(), (p.seq & U32).astype("<u4").tobytes(),
                                 np.ascontiguousarray(p.values, dtype="<f4").tobytes(),
                                 np.ascontiguousarray(p.quality, dtype=np.uint8).tobytes()))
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
        for p in todo:
            p.state.last_t, p.state.last_seq = int(p.t[-1]), int(p.seq[-1])
            n_all += int(p.t.size)
            key = f"{p.facility}/{p.run}"
            self.stats.simulated[key] = self.stats.simulated.get(key, 0) + int(p.t.size)
            recv_all.append(p.recv)
        rp = np.concatenate(recv_all)
        self.latency.add((commit_ns - rp[:, 0]) / 1e9)
        pub = rp[:, 1]
        if (pub >= 0).any():
            self.publish_latency.add((commit_ns - pub[pub >= 0]) / 1e9)
        self.stats.committed += n_all
        self.stats.simulated_committed += n_all
        return n_all

    def _commit(self, conn: Connection, todo: list[PendingSamples]) -> int:
        """One transaction for the whole flush, with a fixed number of statements (not per zone)."""
        with self._seg_lock:
            return self._commit_locked(conn, todo)

    def _start_gaps(self, conn: Connection, first: list[tuple[str, str, int, int]]) -> list[Gap]:
        """Backfill requests for zones seen for the first time since start-up: every coverage gap
        within ``backfill_horizon_s`` before their first sample; everything for a zone never covered."""
        from ..query import zone_coverage

        if not first:
            return []
        zids = [zid for _, _, zid, _ in first]
        known = set(conn.execute(sa.text(
            "SELECT DISTINCT zone_id FROM zone_coverage WHERE zone_id = ANY(CAST(:z AS int[]))"), {"z": zids}).scalars())
        out = []
        h = int(self.backfill_horizon_s * NS)
        for fac, zone, zid, t0 in first:
            if zid not in known:
                out.append(Gap(fac, zone, 0, t0))
                continue
            for g in zone_coverage(conn, zid, start_ns=max(t0 - h, 0), end_ns=t0, gap_factor=self.policy.gap_factor)["gaps"]:
                if g["end_ns"] > g["start_ns"]:
                    out.append(Gap(fac, zone, int(g["start_ns"]), int(g["end_ns"])))
        return out

    def _commit_locked(self, conn: Connection, todo: list[PendingSamples]) -> int:
        # the catalogue look-ups of this flush already began the transaction
        trans = conn.get_transaction() if conn.in_transaction() else conn.begin()
        new_objects: dict[str, int] = {}
        cov_updates: list[tuple[ZoneState, int | None, int, int]] = []  # (state, row, object id, end seq)
        gaps: list[Gap] = []
        kept_all: list[KeptSamples] = []
        try:
            keys = sorted(f"canopy.zone:{p.facility}/{p.zone}" for p in todo)
            conn.execute(sa.text("SELECT count(pg_advisory_xact_lock(hashtext(k))) FROM "
                                 "(SELECT k FROM unnest(CAST(:keys AS text[])) AS k ORDER BY k) AS s"), {"keys": keys})
            zids = [p.info.zone_id for p in todo]
            gaps += self._start_gaps(conn, [(p.facility, p.zone, p.info.zone_id, int(p.t[0]))
                                            for p in todo if p.state.last_seq is None])
            t_lo = min(int(p.t[0]) for p in todo)
            t_hi = max(int(p.t[-1]) for p in todo)
            cov: dict[int, list[tuple[int, int]]] = {}
            for zid, s0, e0 in conn.execute(sa.text(
                    "SELECT zone_id, start_ns, end_ns FROM zone_coverage WHERE zone_id = ANY(CAST(:z AS int[])) "
                    "AND end_ns >= :lo AND start_ns <= :hi"), {"z": zids, "lo": t_lo, "hi": t_hi}):
                cov.setdefault(zid, []).append((s0, e0))
            rows_out, upd, ins, obj_range = [], [], [], {}
            ins_state: list[CoverageTail] = []
            for p in todo:
                fac, zone, info, st, t, seq = p.facility, p.zone, p.info, p.state, p.t, p.seq
                if st.last_seq is not None:  # gaps: a jump in sequence numbers
                    prev_seq = np.concatenate(([st.last_seq], seq[:-1]))
                    prev_t = np.concatenate(([st.last_t], t[:-1]))
                    for i in np.flatnonzero(((seq - prev_seq) & U32) > 1).tolist():
                        gaps.append(Gap(fac, zone, int(prev_t[i]) + 1, int(t[i])))
                rows = cov.get(info.zone_id, [])
                if rows:
                    cs, ce = merge_intervals(np.array([r[0] for r in rows], np.int64),
                                             np.array([r[1] for r in rows], np.int64))
                    keep = ~covered(t, cs, ce)
                else:
                    keep = np.ones(t.size, dtype=bool)
                n_cov = int((~keep).sum())
                if n_cov:
                    kt, ks, kv, kq, kr = t[keep], seq[keep], p.values[keep], p.quality[keep], p.recv[keep]
                else:
                    kt, ks, kv, kq, kr = t, seq, p.values, p.quality, p.recv
                kept_all.append(KeptSamples(p, kt, kr, n_cov))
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
                    cut = np.flatnonzero(((ks[1:] - ks[:-1]) & U32) != 1) + 1
                    bounds = [0, *cut.tolist(), int(kt.size)]
                else:
                    bounds = [0, 1]
                row, end_seq = st.cov_row, st.cov_end_seq
                last_new = None
                for j, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
                    n = b - a
                    per = int(np.median(np.diff(kt[a:b]))) if n > 1 else 0
                    if (j == 0 and row is not None and st.cov_object == oid and end_seq is not None
                            and ((int(ks[a]) - end_seq) & U32) == 1):
                        upd.append((row, int(kt[b - 1]), n, per))
                    else:
                        ins.append(dict(zone_id=info.zone_id, object_id=oid, start_ns=int(kt[a]),
                                        end_ns=int(kt[b - 1]), n_samples=n, period_ns=per))
                        last_new = len(ins) - 1
                    end_seq = int(ks[b - 1])
                ins_state.append(CoverageTail(st, row, last_new, oid, end_seq))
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
            for c in ins_state:
                cov_updates.append((c.state, new_ids[c.new_index] if c.new_index is not None else c.row, c.object_id,
                                    c.end_seq))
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
        for k in kept_all:
            p = k.pending
            p.state.last_t, p.state.last_seq = int(p.t[-1]), int(p.seq[-1])
            self.stats.already_covered += k.n_covered
            if k.t.size == 0:
                continue
            committed += int(k.t.size)
            recv_all.append(k.recv)
            t_all.append(k.t)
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

