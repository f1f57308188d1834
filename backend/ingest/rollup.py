"""Vectorised rollups and their bulk write (COPY into a staging table, then one merge).

A rollup of one point over one bucket ``[b, b + W)`` holds the count ``n`` of non-missing
samples, ``min``, ``max``, ``sum``, ``sum of squares`` and the last value with its time. These
combine exactly over any union of disjoint sample sets (counts, sums and sums of squares add;
min/max take the extreme; ``last`` is the one with the larger time), so partial rollups of
several batches or files merge without reading samples again. Mean and standard deviation over
any window follow from them:

.. math::  \\bar x = S_1 / n, \\qquad \\sigma^2 = S_2 / n - \\bar x^2 \\quad \\text{(population)}

Buckets are aligned to the Unix epoch (``b = floor(t / W) W``).

The write path per file: :class:`IncrementalRollups` rolls each channel's batches up as their
buckets close (every bucket produced once); :meth:`RollupStage.write` turns the rollups into
PostgreSQL's binary COPY format with numpy (no per-value or per-row Python) and streams them
into a temporary staging table keyed by (MCAP channel, column); :meth:`RollupStage.merge` maps
columns to point ids, groups the staged rows when a bucket may repeat, and upserts them with
``INSERT ... ON CONFLICT DO UPDATE``, creating missing monthly partitions first. Everything runs
in the caller's transaction.

Direct path (files of registered zones): the rows of buckets that no stored coverage interval
of the zone touches cannot exist yet (rollups are only ever written for samples inside
committed coverage, in the same transaction), so they go straight into the rollup tables. The
1-minute rows stream through one binary COPY that stays open while the scan goes on, fed by a
writer thread (:class:`_CopyPipe`): PostgreSQL inserts them on another core while Python parses
the next chunk. The 15-minute and 1-hour rows (1/15 and 1/60 as many) are held and copied in
one COPY per table before the merge. Only the rows of buckets at the edges of stored coverage go
through the staging table and the upsert. Should a direct row meet an existing key anyway, the
COPY fails with a unique violation, :class:`DirectConflict` is raised and the caller retries
the file with the direct path off.
"""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass
from datetime import datetime, timezone

import numpy as np
import sqlalchemy as sa
from numpy.typing import NDArray
from sqlalchemy.engine import Connection

from ..db.models_ingest import PARTITION_SCHEMA, RESOLUTIONS

NS = 1_000_000_000
RES_CODES = {"1m": 1, "15m": 2, "1h": 3}
_PG_EPOCH_US = 946_684_800 * 1_000_000  # 2000-01-01T00:00:00Z in µs since the Unix epoch
_STAGE = "_canopy_rollup_stage"
_MAP = "_canopy_point_map"


@dataclass(frozen=True, slots=True)
class Rollup:
    """Rollups of ``p`` points over ``k`` buckets (arrays of shape (k, p) unless noted).

    Attributes
    ----------
    bucket_ns : int64 array, shape (k,)
        Bucket start times [ns since the Unix epoch].
    n : int64 array
        Non-missing sample counts; rows with ``n == 0`` carry NaN statistics.
    vmin, vmax, vsum, vsumsq, last_value : float64 arrays
        In the point's unit (squared for ``vsumsq``).
    last_t_ns : int64 array
        Time of ``last_value`` [ns]; -1 where ``n == 0``.
    """

    bucket_ns: NDArray[np.int64]
    n: NDArray[np.int64]
    vmin: NDArray[np.float64]
    vmax: NDArray[np.float64]
    vsum: NDArray[np.float64]
    vsumsq: NDArray[np.float64]
    last_value: NDArray[np.float64]
    last_t_ns: NDArray[np.int64]


def _segments(starts: NDArray[np.intp], n: int) -> tuple[int, int, int] | None:
    """``(a, b, k)`` when every bucket but the first and the last holds exactly ``k > 1`` rows
    (rows ``a:b``; regular sampling): reductions over them are a reshape and one reduce along
    an axis, several times faster than ``reduceat``. None otherwise."""
    if starts.size < 3:
        return None
    mid = np.diff(starts[1:])
    k = int(mid[0])
    if k < 2 or not np.all(mid == k):
        return None
    return int(starts[1]), int(starts[-1]), k


def _reduce(op: np.ufunc, x: NDArray, starts: NDArray[np.intp], seg: tuple[int, int, int] | None,
            dtype=None) -> NDArray:
    """``op.reduceat(x, starts, axis=0)``, by reshape over the regular middle buckets ``seg``."""
    if seg is None:
        return op.reduceat(x, starts, axis=0, dtype=dtype)
    a, b, k = seg
    return np.concatenate([op.reduce(x[:a], axis=0, keepdims=True, dtype=dtype),
                           op.reduce(x[a:b].reshape(-1, k, x.shape[1]), axis=1, dtype=dtype),
                           op.reduce(x[b:], axis=0, keepdims=True, dtype=dtype)])


def rollup(t_ns: NDArray[np.int64], values: NDArray[np.floating], *, width_s: int) -> Rollup:
    """Bucket reductions of time-sorted samples.

    Parameters
    ----------
    t_ns : int64 array, shape (n,)
        Sample times [ns], non-decreasing.
    values : float array, shape (n, p)
        Samples; NaN = missing (not counted).
    width_s : int
        Bucket width [s].
    """
    t = np.asarray(t_ns, dtype=np.int64)
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2 or v.shape[0] != t.size:
        raise ValueError(f"rollup: expected values of shape ({t.size}, p), found {v.shape}")
    if t.size and np.any(np.diff(t) < 0):
        raise ValueError("rollup: expected non-decreasing t_ns")
    w = int(width_s) * NS
    b = np.floor_divide(t, w)
    if t.size == 0:
        z = np.zeros((0, v.shape[1]))
        return Rollup(np.zeros(0, np.int64), z.astype(np.int64), z, z, z, z, z, z.astype(np.int64))
    starts = np.concatenate(([0], np.flatnonzero(np.diff(b)) + 1))
    ends = np.append(starts[1:], t.size)
    seg = _segments(starts, t.size)
    missing = bool(np.isnan(v).any())
    if missing:
        valid = ~np.isnan(v)
        x = np.where(valid, v, 0.0)
        n = _reduce(np.add, valid, starts, seg, dtype=np.int64)
        lo, hi = np.fmin, np.fmax
    else:  # the common case: no missing sample, so no masks
        x = v
        n = np.broadcast_to((ends - starts)[:, None], (starts.size, v.shape[1])).astype(np.int64)
        lo, hi = np.minimum, np.maximum
    vsum = _reduce(np.add, x, starts, seg)
    vsumsq = _reduce(np.add, x * x, starts, seg)
    vmin = _reduce(lo, v, starts, seg)
    vmax = _reduce(hi, v, starts, seg)
    last_value = v[ends - 1]
    last_t = np.broadcast_to(t[ends - 1][:, None], last_value.shape).copy()
    if missing and np.isnan(last_value).any():  # a bucket's last sample is missing: search back
        rows = np.where(valid, np.arange(t.size)[:, None], -1)
        li = np.maximum.reduceat(rows, starts, axis=0)
        ok = li >= 0
        lic = np.where(ok, li, 0)
        cols = np.broadcast_to(np.arange(v.shape[1]), li.shape)
        last_value = np.where(ok, v[lic, cols], np.nan)
        last_t = np.where(ok, t[lic], -1)
    return Rollup(b[starts] * w, n, vmin, vmax, vsum, vsumsq, last_value, last_t)


def coarsen(r: Rollup, *, width_s: int) -> Rollup:
    """Combine the rollups ``r`` (time-sorted buckets that nest in ``width_s``) into ``width_s`` buckets."""
    w = int(width_s) * NS
    b = np.floor_divide(r.bucket_ns, w)
    if b.size == 0:
        return r
    starts = np.concatenate(([0], np.flatnonzero(np.diff(b)) + 1))
    n = np.add.reduceat(r.n, starts, axis=0)
    vsum = np.add.reduceat(np.where(r.n > 0, r.vsum, 0.0), starts, axis=0)
    vsumsq = np.add.reduceat(np.where(r.n > 0, r.vsumsq, 0.0), starts, axis=0)
    vmin = np.fmin.reduceat(r.vmin, starts, axis=0)
    vmax = np.fmax.reduceat(r.vmax, starts, axis=0)
    rows = np.where(r.n > 0, np.arange(b.size)[:, None], -1)
    li = np.maximum.reduceat(rows, starts, axis=0)
    ok = li >= 0
    lic = np.where(ok, li, 0)
    cols = np.broadcast_to(np.arange(r.n.shape[1]), li.shape)
    return Rollup(b[starts] * w, n, vmin, vmax, vsum, vsumsq, np.where(ok, r.last_value[lic, cols], np.nan),
                  np.where(ok, r.last_t_ns[lic, cols], -1))


def rollups(t_ns: NDArray[np.int64], values: NDArray[np.floating]) -> dict[str, Rollup]:
    """Rollups at every resolution of :data:`RESOLUTIONS`: the finest from the samples, the others
    by :func:`coarsen` (exact, because epoch-aligned buckets nest)."""
    items = sorted(RESOLUTIONS.items(), key=lambda kv: kv[1])
    base_name, base_w = items[0]
    out = {base_name: rollup(t_ns, values, width_s=base_w)}
    for name, w in items[1:]:
        if w % base_w:
            raise ValueError(f"rollup widths: expected multiples of {base_w} s, found {w} s")
        out[name] = coarsen(out[base_name], width_s=w)
    return out


def _concat(parts: list[Rollup]) -> Rollup:
    if len(parts) == 1:
        return parts[0]
    return Rollup(*(np.concatenate([getattr(r, f) for r in parts]) for f in Rollup.__slots__))


def _take(r: Rollup, idx) -> Rollup:
    return Rollup(*(getattr(r, f)[idx] for f in Rollup.__slots__))


class IncrementalRollups:
    """One channel's rollups at every resolution of :data:`RESOLUTIONS`, batch by batch, with each
    bucket produced once.

    :meth:`push` rolls up a batch's samples but carries those of its last (still open) minute
    over to the next batch, and keeps the 1-minute rollups of the open hour until the hour
    closes, then coarsens them into its 15-minute and 1-hour rollups (exact: epoch-aligned
    buckets nest). So no two batches of a channel produce a row for the same bucket at any
    resolution, and rows can be written as they close (the direct COPY path needs that) while
    memory stays bounded: the carried samples are at most one minute's, the kept rows at most
    an hour's 1-minute rows.

    ``unique`` turns False when that cannot hold, and the caller must then merge the channel's
    rows with grouping: an open minute of more than ``max_tail_values`` values (very fast
    sampling) is rolled up at once, and a sample older than a bucket already produced (a late
    sample within the backstep tolerance, at a batch edge) produces a second row for it.
    """

    def __init__(self, *, max_tail_values: int) -> None:
        items = sorted(RESOLUTIONS.items(), key=lambda kv: kv[1])
        self._base_name, self._base_w = items[0]
        self._coarse = items[1:]
        self._top_w = items[-1][1]
        for _, w in items:
            if w % self._base_w or self._top_w % w:
                raise ValueError(f"rollup widths: expected nested multiples of {self._base_w} s, found {w} s")
        self.max_tail_values = int(max_tail_values)
        self.unique = True
        self._tail_t: NDArray[np.int64] | None = None
        self._tail_v: NDArray[np.floating] | None = None
        self._open: list[Rollup] = []
        self._produced_until: int | None = None

    def push(self, t_ns: NDArray[np.int64], values: NDArray[np.floating], *, final: bool) -> dict[str, Rollup]:
        """Add one batch (times need not be sorted); return the rollups of the buckets it closed
        (all open ones when ``final``)."""
        t, v = np.asarray(t_ns, np.int64), values
        if self._tail_t is not None:
            t, v = np.concatenate([self._tail_t, t]), np.concatenate([self._tail_v, v])
            self._tail_t = self._tail_v = None
        if t.size > 1 and np.any(np.diff(t) < 0):
            o = np.argsort(t, kind="stable")
            t, v = t[o], v[o]
        if t.size and self._produced_until is not None and int(t[0]) < self._produced_until:
            self.unique = False
        w1 = self._base_w * NS
        if not final and t.size:
            minute = t // w1
            cut = int(np.searchsorted(minute, minute[-1], side="left"))
            if (t.size - cut) * v.shape[1] <= self.max_tail_values:
                self._tail_t, self._tail_v = t[cut:], v[cut:]
                t, v = t[:cut], v[:cut]
            else:
                self.unique = False
        base = rollup(t, v, width_s=self._base_w)
        out = {self._base_name: base}
        if base.bucket_ns.size:
            end = int(base.bucket_ns[-1]) + w1
            self._produced_until = end if self._produced_until is None else max(self._produced_until, end)
            self._open.append(base)
        closed = None
        if self._open:
            kept = _concat(self._open)
            if kept.bucket_ns.size > 1 and np.any(np.diff(kept.bucket_ns) < 0):
                kept = _take(kept, np.argsort(kept.bucket_ns, kind="stable"))
            if final or self._tail_t is None:
                closed, self._open = kept, []
            else:
                wt = self._top_w * NS
                open_from = int(self._tail_t[0]) // wt * wt
                k = int(np.searchsorted(kept.bucket_ns, open_from, side="left"))
                closed = _take(kept, slice(0, k))
                self._open = [_take(kept, slice(k, None))] if k < kept.bucket_ns.size else []
        for name, w in self._coarse:
            out[name] = coarsen(closed, width_s=w) if closed is not None else _take(base, slice(0, 0))
        return out


def fresh_buckets(bucket_ns: NDArray[np.int64], width_s: int, starts: NDArray[np.int64],
                  ends: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Mask of the buckets ``[b, b + W)`` that meet none of the sorted disjoint closed intervals
    ``[starts, ends]`` (stored coverage)."""
    if starts.size == 0:
        return np.ones(bucket_ns.shape, dtype=bool)
    w = int(width_s) * NS
    i = np.searchsorted(starts, bucket_ns + w, side="left") - 1  # last interval starting before b + W
    ok = i >= 0
    return ~(ok & (ends[np.where(ok, i, 0)] >= bucket_ns))


_STATS = (("n", ">i8"), ("vmin", ">f8"), ("vmax", ">f8"), ("vsum", ">f8"), ("vsumsq", ">f8"),
          ("last_value", ">f8"), ("last_t_ns", ">i8"))


def _binary_rows(keys: list[tuple[str, str, object]], r: Rollup, kk: NDArray[np.intp], cc: NDArray[np.intp]) -> bytes:
    """PostgreSQL binary COPY rows (no header/trailer): the ``keys`` columns ``(name, big-endian
    dtype, values)`` followed by the statistics of cells ``(kk, cc)`` of ``r``; built as one numpy
    structured array (no per-row Python)."""
    cols = [(name, typ) for name, typ, _ in keys] + [("bucket", ">i8"), *_STATS]
    dt = np.dtype([("nf", ">i2")] + [f for name, typ in cols for f in ((f"len_{name}", ">i4"), (name, typ))])
    a = np.empty(kk.size, dtype=dt)
    a["nf"] = len(cols)
    for name, typ in cols:
        a[f"len_{name}"] = np.dtype(typ).itemsize
    for name, _, values in keys:
        a[name] = values
    a["bucket"] = r.bucket_ns[kk] // 1000 - _PG_EPOCH_US
    for name, _ in _STATS:
        a[name] = getattr(r, name)[kk, cc]
    return a.tobytes()


def _direct_rows(r: Rollup, point_ids: NDArray[np.int64], bucket_mask: NDArray[np.bool_]) -> bytes:
    """Binary COPY rows of ``rollup_<res>`` for the non-empty cells of the masked buckets, in
    (point, bucket) order (the primary key's, so index inserts stay local)."""
    cc, kk = np.nonzero(((r.n > 0) & bucket_mask[:, None]).T)
    return _binary_rows([("point", ">i4", point_ids[cc])], r, kk, cc)


_DIRECT_ROW_BYTES = 2 + 9 * 4 + 4 + 8 * 8
"""Size of one binary COPY row of ``rollup_1m`` [bytes]."""


class DirectConflict(RuntimeError):
    """A directly COPYed rollup row met an existing key (retry the file without the direct path)."""


def _copy_rows(r: Rollup, *, res: int, channel_id: int, bucket_mask: NDArray[np.bool_] | None = None) -> bytes:
    """Binary COPY rows of the staging table for the non-empty cells of ``r`` (of the masked buckets)."""
    cell = r.n > 0 if bucket_mask is None else (r.n > 0) & bucket_mask[:, None]
    kk, cc = np.nonzero(cell)
    return _binary_rows([("res", ">i2", res), ("chan", ">i4", channel_id), ("col", ">i4", cc)], r, kk, cc)


_STAGE_ROW_BYTES = 2 + 11 * 4 + 2 + 4 + 4 + 8 * 8
"""Size of one binary COPY row of the staging table [bytes]."""
_PENDING_LIMIT = 32 * 2**20
"""Staged rows held in memory before they are COPYed into the staging table [bytes]."""
_HEADER = b"PGCOPY\n\xff\r\n\x00" + (0).to_bytes(4, "big") + (0).to_bytes(4, "big")
_TRAILER = (-1).to_bytes(2, "big", signed=True)


class _CopyPipe:
    """A binary COPY into one table, fed through a bounded queue by a writer thread.

    The caller's thread computes the next rows while the writer thread waits on the socket
    (libpq and psycopg's wait release the GIL) and PostgreSQL inserts on another core. At most
    ``depth`` payloads wait in the queue, which bounds memory when the server is the slower.
    """

    def __init__(self, conn: Connection, statement: str, *, depth: int = 4) -> None:
        raw = conn.connection.driver_connection
        self._cursor = raw.cursor()
        self._cm = self._cursor.copy(statement)
        self._copy = self._cm.__enter__()
        self._queue: queue.Queue[bytes | None] = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="canopy-rollup-copy", daemon=True)
        self._thread.start()
        self.write(_HEADER)

    def _run(self) -> None:
        try:
            while (data := self._queue.get()) is not None:
                self._copy.write(data)
        except BaseException as exc:  # handed to the caller's thread by close()
            self._error = exc
            while self._queue.get() is not None:
                pass

    def write(self, data: bytes) -> None:
        self._queue.put(data)

    def close(self, *, abort: BaseException | None = None) -> None:
        """End the COPY (commit its rows to the transaction) or, with ``abort``, cancel it.

        Raises
        ------
        psycopg.Error
            The server refused a row (e.g. a unique violation) or the connection failed.
        """
        self._queue.put(None)
        self._thread.join()
        try:
            err = abort or self._error
            if err is None:
                self._copy.write(_TRAILER)
                self._cm.__exit__(None, None, None)
            else:
                try:
                    self._cm.__exit__(type(err), err, err.__traceback__)
                except Exception:  # the COPY's own failure report; ``err`` is the cause
                    pass
                if abort is None:
                    raise err
        finally:
            self._cursor.close()


_DIRECT_PENDING_LIMIT = 4 * 2**20
"""Direct 15-minute and 1-hour rows held in memory before they are COPYed [bytes]."""
_COPY_COLUMNS = "(point_id, bucket, n, vmin, vmax, vsum, vsumsq, last_value, last_t_ns)"


class RollupStage:
    """Staging of one file's rollups inside the caller's transaction (see the module docstring)."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn
        self.rows = 0
        self._temp = False
        self.direct_rows: dict[str, int] = {name: 0 for name in RESOLUTIONS}
        self._pipe: _CopyPipe | None = None
        self._months: dict[str, set[str]] = {}
        self._partitioned: dict[str, bool] = {}
        self._pending: list[bytes] = []
        self._pending_bytes = 0
        self._direct_pending: dict[str, list[bytes]] = {}
        self._direct_pending_bytes = 0
        self._map: dict[int, list[int]] = {}

    def write(self, rolls: dict[str, Rollup], *, channel_id: int, point_ids: NDArray[np.int64] | None = None,
              coverage: tuple[NDArray[np.int64], NDArray[np.int64]] | None = None) -> int:
        """Write one channel's rollups (per resolution name); returns the rows written.

        With ``point_ids`` (the channel's columns are registered points, mapped already with
        :meth:`map_points`) and ``coverage`` (the zone's stored coverage as sorted disjoint
        ``(starts, ends)``), the rows of buckets outside that coverage take the direct path
        (module docstring), and the caller guarantees that no other write produces a row of
        the same bucket and point. The other rows are staged for :meth:`merge`.
        """
        direct = point_ids is not None and coverage is not None
        parts = []
        written = 0
        for name, r in rolls.items():
            if r.bucket_ns.size == 0:
                continue
            if direct:
                fresh = fresh_buckets(r.bucket_ns, RESOLUTIONS[name], *coverage)
                if fresh.any():
                    written += self._write_direct(name, r, np.asarray(point_ids, np.int64), fresh)
                if not fresh.all():
                    parts.append(_copy_rows(r, res=RES_CODES[name], channel_id=channel_id, bucket_mask=~fresh))
            else:
                parts.append(_copy_rows(r, res=RES_CODES[name], channel_id=channel_id))
        # Staged rows wait in memory (on the direct path they are the few rows at coverage
        # edges) so the direct COPY stays open and PostgreSQL keeps inserting.
        payload = b"".join(parts)
        if payload:
            self._pending.append(payload)
            self._pending_bytes += len(payload)
            if self._pending_bytes >= _PENDING_LIMIT:
                self._stage_pending()
        return written + len(payload) // _STAGE_ROW_BYTES

    def _stage_pending(self) -> None:
        if self._pending:
            payload = b"".join(self._pending)
            self._pending, self._pending_bytes = [], 0
            self._stage_payload(payload)

    # ---------------------------------------------------------------- direct COPY

    def _write_direct(self, name: str, r: Rollup, point_ids: NDArray[np.int64], mask: NDArray[np.bool_]) -> int:
        """Direct rows of ``rollup_<name>``: the 1-minute ones into the open COPY, the others
        (1/15 and 1/60 as many) held until :data:`_DIRECT_PENDING_LIMIT` and COPYed then."""
        table = f"rollup_{name}"
        ym = np.unique(r.bucket_ns[mask].astype("datetime64[ns]").astype("datetime64[M]").astype(np.int64))
        months = {datetime(1970 + int(m) // 12, int(m) % 12 + 1, 1, tzinfo=timezone.utc) for m in ym}
        if not {partition_name(table, m) for m in months} <= self._months.get(table, set()):
            self.pause()
            for other in RESOLUTIONS:  # all at once: the coarser rows of these months follow
                t = f"rollup_{other}"
                self._ensure_months(t, months, {partition_name(t, m) for m in months})
        payload = _direct_rows(r, point_ids, mask)
        if not payload:
            return 0
        m = len(payload) // _DIRECT_ROW_BYTES
        self.direct_rows[name] += m
        if name != "1m":
            self._direct_pending.setdefault(table, []).append(payload)
            self._direct_pending_bytes += len(payload)
            if self._direct_pending_bytes >= _DIRECT_PENDING_LIMIT:
                self._copy_direct_pending()
            return m
        if self._pipe is None:
            self._pipe = _CopyPipe(self.conn, f"COPY rollup_1m {_COPY_COLUMNS} FROM STDIN (FORMAT BINARY)")
        self._pipe.write(payload)
        return m

    def _copy_direct_pending(self) -> None:
        """COPY the held direct 15-minute and 1-hour rows."""
        if not self._direct_pending:
            return
        self.pause()
        pending, self._direct_pending, self._direct_pending_bytes = self._direct_pending, {}, 0
        for table, parts in pending.items():
            pipe = _CopyPipe(self.conn, f"COPY {table} {_COPY_COLUMNS} FROM STDIN (FORMAT BINARY)")
            for part in parts:
                pipe.write(part)
            self._close_pipe(pipe)

    def load_partitions(self) -> None:
        """Read which rollup tables are partitioned and their partitions, in one query (the
        ingest calls it before its scan, so the first direct rows need no catalogue query)."""
        rows = self.conn.execute(sa.text(
            "SELECT p.relname, p.relkind, c.relname FROM pg_class p "
            "LEFT JOIN pg_inherits i ON i.inhparent = p.oid LEFT JOIN pg_class c ON c.oid = i.inhrelid "
            "WHERE p.relnamespace = 'public'::regnamespace AND p.relname = ANY(:t)"),
            {"t": [f"rollup_{name}" for name in RESOLUTIONS]}).all()
        for parent, kind, child in rows:
            self._partitioned[parent] = kind == "p"
            self._months.setdefault(parent, set())
            if child is not None:
                self._months[parent].add(child)

    def _ensure_months(self, table: str, months: set[datetime], names: set[str]) -> None:
        """Make sure ``table`` has the partitions ``names`` of the month starts ``months``."""
        if table not in self._partitioned:
            self.load_partitions()
        if not self._partitioned.get(table, False):
            self._months[table] = self._months.get(table, set()) | names
            return
        if not names <= self._months[table]:
            create_partitions(self.conn, table=table, months=months)
            self._months[table] |= names

    @staticmethod
    def _close_pipe(pipe: _CopyPipe) -> None:
        import psycopg

        try:
            pipe.close()
        except psycopg.errors.UniqueViolation as exc:
            raise DirectConflict(f"direct rollup COPY: {exc}") from exc

    def pause(self) -> None:
        """End the open direct COPY, if any (before any other statement on the connection).

        Raises
        ------
        DirectConflict
            A direct row met an existing key; the transaction is aborted.
        """
        pipe, self._pipe = self._pipe, None
        if pipe is not None:
            self._close_pipe(pipe)

    def abort(self, exc: BaseException) -> None:
        """Cancel the open direct COPY (the ingest failed; the caller rolls back)."""
        pipe, self._pipe = self._pipe, None
        if pipe is not None:
            pipe.close(abort=exc)

    def add_many(self, batches: list[tuple[NDArray[np.int64], NDArray[np.floating], int]]) -> int:
        """Roll up many time-sorted ``(t_ns, values, channel_id)`` batches at every resolution and
        stage them in one COPY (the live fold's per-zone batches); returns the number of staged
        rows. No two batches may share a channel when :meth:`merge` is called with ``unique``."""
        payload = b"".join(_copy_rows(r, res=RES_CODES[name], channel_id=ch)
                           for t, v, ch in batches for name, r in rollups(t, v).items())
        return self._stage_payload(payload)

    def _temp_tables(self) -> None:
        """The staging and point-map tables, created when the first staged row needs them (a file
        whose rows all take the direct path creates neither)."""
        if self._temp:
            return
        self.conn.execute(sa.text(
            f"CREATE TEMP TABLE {_STAGE} (res smallint, chan int, col int, bucket timestamptz, n bigint, "
            "vmin float8, vmax float8, vsum float8, vsumsq float8, last_value float8, last_t_ns bigint) "
            "ON COMMIT DROP"))
        self.conn.execute(sa.text(f"CREATE TEMP TABLE {_MAP} (chan int, col int, point_id int) ON COMMIT DROP"))
        self._temp = True

    def _stage_payload(self, payload: bytes) -> int:
        if not payload:
            return 0
        self.pause()
        self._temp_tables()
        raw = self.conn.connection.driver_connection
        with raw.cursor() as cur:
            with cur.copy(f"COPY {_STAGE} FROM STDIN (FORMAT BINARY)") as cp:
                cp.write(_HEADER)
                cp.write(payload)
                cp.write(_TRAILER)
            staged = cur.rowcount
        self.rows += staged
        return staged

    def map_points_many(self, mapping: dict[int, list[int]]) -> None:
        """:meth:`map_points` for many channels (held until :meth:`merge` needs them, so that
        declaring a channel does not pause the direct COPY)."""
        for ch, ids in mapping.items():
            self._map[ch] = list(ids)

    def map_points(self, channel_id: int, point_ids: list[int]) -> None:
        """Declare that column ``i`` of ``channel_id`` is point ``point_ids[i]``."""
        self.map_points_many({channel_id: point_ids})

    def _write_map(self) -> None:
        if not self._map:
            return
        mapping, self._map = self._map, {}
        raw = self.conn.connection.driver_connection
        with raw.cursor() as cur:
            with cur.copy(f"COPY {_MAP} (chan, col, point_id) FROM STDIN") as cp:
                for ch, ids in mapping.items():
                    for i, pid in enumerate(ids):
                        cp.write_row((ch, i, pid))

    def merge(self, *, unique: bool = False) -> dict[str, int]:
        """Upsert the staged rollups into ``rollup_1m/15m/1h``; returns rows upserted per table.

        ``unique=True`` promises that no two staged rows share (point, bucket, resolution) (each
        channel staged by one :meth:`add` / :meth:`add_many` batch and no two channels mapped to
        the same point, as in the live ingest's flushes): the grouping step is skipped.
        """
        self.pause()
        self._copy_direct_pending()  # first: an upsert then merges into a direct row of its bucket, if any
        self._stage_pending()
        out: dict[str, int] = {}
        if self.rows == 0:
            return {f"rollup_{name}": self.direct_rows[name] for name in RESOLUTIONS}
        self._write_map()
        self.conn.execute(sa.text("SET LOCAL work_mem = '64MB'"))
        if unique:
            select = (f"SELECT m.point_id, s.bucket, s.n, s.vmin, s.vmax, s.vsum, s.vsumsq, s.last_value, s.last_t_ns "
                      f"FROM {_STAGE} s JOIN {_MAP} m ON m.chan = s.chan AND m.col = s.col WHERE s.res = :res")
        else:
                select = (f"SELECT m.point_id, s.bucket, sum(s.n), min(s.vmin), max(s.vmax), sum(s.vsum), "
                      f"sum(s.vsumsq), (array_agg(s.last_value ORDER BY s.last_t_ns DESC))[1], max(s.last_t_ns) "
                      f"FROM {_STAGE} s JOIN {_MAP} m ON m.chan = s.chan AND m.col = s.col WHERE s.res = :res "
                      "GROUP BY m.point_id, s.bucket")
        for name in RESOLUTIONS:
            table = f"rollup_{name}"
            ensure_partitions(self.conn, table=table, res_code=RES_CODES[name])
            r = self.conn.execute(sa.text(f"""
                INSERT INTO {table} AS r (point_id, bucket, n, vmin, vmax, vsum, vsumsq, last_value, last_t_ns)
                {select}
                ON CONFLICT (point_id, bucket) DO UPDATE SET
                    n = r.n + EXCLUDED.n,
                    vmin = LEAST(r.vmin, EXCLUDED.vmin),
                    vmax = GREATEST(r.vmax, EXCLUDED.vmax),
                    vsum = r.vsum + EXCLUDED.vsum,
                    vsumsq = r.vsumsq + EXCLUDED.vsumsq,
                    last_value = CASE WHEN EXCLUDED.last_t_ns >= r.last_t_ns THEN EXCLUDED.last_value
                                      ELSE r.last_value END,
                    last_t_ns = GREATEST(r.last_t_ns, EXCLUDED.last_t_ns)
            """), {"res": RES_CODES[name]})
            out[table] = r.rowcount + self.direct_rows[name]
        # No ANALYZE of the staging table or of new partitions in the ingest transaction (it cost
        # 15 % of a file's ingest): the statements on them are primary-key probes and hash joins
        # whose sizes the planner takes from the relations' physical size; autovacuum analyzes
        # new partitions after the commit.
        return out


def is_partitioned(conn: Connection, table: str) -> bool:
    """True when ``table`` is a natively partitioned table (False: TimescaleDB hypertable or plain)."""
    kind = conn.execute(sa.text(
        "SELECT c.relkind FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace "
        "WHERE n.nspname = 'public' AND c.relname = :t"), {"t": table}).scalar()
    return kind == "p"


def month_bounds(ts: datetime) -> tuple[datetime, datetime]:
    """First instant of ``ts``'s UTC month and of the next month."""
    ts = ts.astimezone(timezone.utc)
    lo = datetime(ts.year, ts.month, 1, tzinfo=timezone.utc)
    hi = datetime(ts.year + (ts.month == 12), ts.month % 12 + 1, 1, tzinfo=timezone.utc)
    return lo, hi


def partition_name(table: str, lo: datetime) -> str:
    """Name of ``table``'s partition for the month starting at ``lo``, e.g. ``rollup_1m_p2026_12``."""
    return f"{table}_p{lo.year:04d}_{lo.month:02d}"


def existing_partitions(conn: Connection, table: str) -> set[str]:
    """Names of ``table``'s partitions."""
    return set(conn.execute(sa.text(
        "SELECT c.relname FROM pg_inherits i JOIN pg_class c ON c.oid = i.inhrelid "
        "JOIN pg_class p ON p.oid = i.inhparent WHERE p.relname = :t"), {"t": table}).scalars())


def create_partitions(conn: Connection, *, table: str, months) -> list[str]:
    """Create ``table``'s monthly partitions for the UTC month starts ``months`` that do not exist;
    return the created names.

    A transaction-scoped advisory lock serialises concurrent creators; the DDL is part of the
    caller's (ingest) transaction, so a failed ingest leaves no new partition either.
    """
    conn.execute(sa.text("SELECT pg_advisory_xact_lock(hashtext('canopy.rollup_partitions'))"))
    existing = existing_partitions(conn, table)
    created = []
    for m in sorted(months):
        lo, hi = month_bounds(m)
        name = partition_name(table, lo)
        if name in existing:
            continue
        conn.execute(sa.text(
            f'CREATE TABLE {PARTITION_SCHEMA}."{name}" PARTITION OF public.{table} '
            f"FOR VALUES FROM ('{lo.isoformat()}') TO ('{hi.isoformat()}')"))
        existing.add(name)
        created.append(name)
    return created


def ensure_partitions(conn: Connection, *, table: str, res_code: int) -> list[str]:
    """Create the monthly partitions of ``table`` that the staged rows need; return the created names."""
    if not is_partitioned(conn, table):
        return []
    months = conn.execute(sa.text(
        f"SELECT DISTINCT date_trunc('month', bucket AT TIME ZONE 'UTC') FROM {_STAGE} WHERE res = :res"),
        {"res": res_code}).scalars().all()
    return create_partitions(conn, table=table, months=[m.replace(tzinfo=timezone.utc) for m in months])
