"""Vectorised rollups and their bulk write (COPY into a staging table, then one merge).

A rollup of one point over one bucket ``[b, b + W)`` holds the count ``n`` of non-missing
samples, ``min``, ``max``, ``sum``, ``sum of squares`` and the last value with its time. These
combine exactly over any union of disjoint sample sets (counts, sums and sums of squares add;
min/max take the extreme; ``last`` is the one with the larger time), so partial rollups of
several batches or files merge without reading samples again. Mean and standard deviation over
any window follow from them:

.. math::  \\bar x = S_1 / n, \\qquad \\sigma^2 = S_2 / n - \\bar x^2 \\quad \\text{(population)}

Buckets are aligned to the Unix epoch (``b = floor(t / W) W``).

The write path per file: :meth:`RollupStage.add` turns each batch's rollups into PostgreSQL's
binary COPY format with numpy (no per-value or per-row Python) and streams it into a temporary
staging table keyed by (MCAP channel, column); :meth:`RollupStage.merge` maps columns to point
ids, groups the staged rows and upserts them with ``INSERT ... ON CONFLICT DO UPDATE``, creating
missing monthly partitions first. Everything runs in the caller's transaction.

Direct path (files of registered zones): the 1-minute rows of buckets that no stored coverage
interval of the zone touches cannot exist yet (rollups are only ever written for samples
inside committed coverage, in the same transaction), so they are streamed straight into
``rollup_1m`` by one binary COPY that stays open while the scan goes on: PostgreSQL inserts
them while Python parses the next chunk. Only the rows of buckets at the edges of stored
coverage, and the few 15-minute and 1-hour rows, go through the staging table and the upsert.
Should a direct row meet an existing key anyway, the COPY fails with a unique violation,
:class:`DirectConflict` is raised and the caller retries the file with the direct path off.
"""

from __future__ import annotations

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
        starts = np.zeros(0, dtype=np.intp)
    else:
        starts = np.concatenate(([0], np.flatnonzero(np.diff(b)) + 1))
    valid = ~np.isnan(v)
    if starts.size == 0:
        z = np.zeros((0, v.shape[1]))
        return Rollup(np.zeros(0, np.int64), z.astype(np.int64), z, z, z, z, z, z.astype(np.int64))
    v0 = np.where(valid, v, 0.0)
    n = np.add.reduceat(valid, starts, axis=0, dtype=np.int64)
    vsum = np.add.reduceat(v0, starts, axis=0)
    vsumsq = np.add.reduceat(v0 * v0, starts, axis=0)
    vmin = np.fmin.reduceat(v, starts, axis=0)
    vmax = np.fmax.reduceat(v, starts, axis=0)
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


class RollupStage:
    """Staging of one file's rollups inside the caller's transaction (see the module docstring)."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn
        self.rows = 0
        conn.execute(sa.text(
            f"CREATE TEMP TABLE {_STAGE} (res smallint, chan int, col int, bucket timestamptz, n bigint, "
            "vmin float8, vmax float8, vsum float8, vsumsq float8, last_value float8, last_t_ns bigint) "
            "ON COMMIT DROP"))
        conn.execute(sa.text(f"CREATE TEMP TABLE {_MAP} (chan int, col int, point_id int) ON COMMIT DROP"))
        self.direct_rows = 0
        self._copy_cm = None
        self._copy = None
        self._cursor = None
        self._months: set[str] | None = None
        self._pending: list[bytes] = []
        self._pending_bytes = 0

    def add(self, t_ns: NDArray[np.int64], values: NDArray[np.floating], *, channel_id: int,
            point_ids: NDArray[np.int64] | None = None, coverage: tuple[NDArray[np.int64], NDArray[np.int64]] | None = None
            ) -> int:
        """Roll up one time-sorted batch of a channel at every resolution and COPY it in.

        With ``point_ids`` (the channel's columns are registered points, mapped already with
        :meth:`map_points`) and ``coverage`` (the zone's stored coverage as sorted disjoint
        ``(starts, ends)``), the 1-minute rows of buckets outside that coverage take the direct
        path (module docstring). The caller guarantees that no two batches of a channel share a
        bucket. Returns the number of rows written (staged or direct).
        """
        if point_ids is None or coverage is None:
            return self.add_many([(t_ns, values, channel_id)])
        rolls = rollups(t_ns, values)
        parts = []
        written = 0
        for name, r in rolls.items():
            if name == "1m":
                fresh = fresh_buckets(r.bucket_ns, RESOLUTIONS[name], *coverage)
                if fresh.any():
                    written += self._write_direct(r, np.asarray(point_ids, np.int64), fresh)
                parts.append(_copy_rows(r, res=RES_CODES[name], channel_id=channel_id, bucket_mask=~fresh))
            else:
                parts.append(_copy_rows(r, res=RES_CODES[name], channel_id=channel_id))
        # Staged rows wait in memory (they are ~7 % of the 1-minute rows) so the direct COPY
        # stays open and PostgreSQL keeps inserting while the scan goes on.
        payload = b"".join(parts)
        self._pending.append(payload)
        self._pending_bytes += len(payload)
        n = len(payload) // _STAGE_ROW_BYTES
        if self._pending_bytes >= _PENDING_LIMIT:
            self._stage_pending()
        return written + n

    def _stage_pending(self) -> None:
        if self._pending:
            payload = b"".join(self._pending)
            self._pending, self._pending_bytes = [], 0
            self._stage_payload(payload)

    # ---------------------------------------------------------------- direct COPY

    def _write_direct(self, r: Rollup, point_ids: NDArray[np.int64], mask: NDArray[np.bool_]) -> int:
        ym = np.unique(r.bucket_ns[mask].astype("datetime64[ns]").astype("datetime64[M]").astype(np.int64))
        months = {datetime(1970 + int(m) // 12, int(m) % 12 + 1, 1, tzinfo=timezone.utc) for m in ym}
        names = {partition_name("rollup_1m", m) for m in months}
        if self._months is None or not names <= self._months:
            self.pause()
            self._ensure_months(months, names)
        payload = _direct_rows(r, point_ids, mask)
        if not payload:
            return 0
        if self._copy is None:
            raw = self.conn.connection.driver_connection
            self._cursor = raw.cursor()
            self._copy_cm = self._cursor.copy(
                "COPY rollup_1m (point_id, bucket, n, vmin, vmax, vsum, vsumsq, last_value, last_t_ns) "
                "FROM STDIN (FORMAT BINARY)")
            self._copy = self._copy_cm.__enter__()
            self._copy.write(_HEADER)
        self._copy.write(payload)
        m = len(payload) // _DIRECT_ROW_BYTES
        self.direct_rows += m
        return m

    def _ensure_months(self, months: set[datetime], names: set[str]) -> None:
        """Make sure ``rollup_1m`` has the partitions ``names`` of the month starts ``months``."""
        if not is_partitioned(self.conn, "rollup_1m"):
            self._months = names | (self._months or set())
            return
        if self._months is None:
            self._months = existing_partitions(self.conn, "rollup_1m")
        if not names <= self._months:
            create_partitions(self.conn, table="rollup_1m", months=months)
            self._months |= names

    def pause(self) -> None:
        """End the open direct COPY, if any (before any other statement on the connection).

        Raises
        ------
        DirectConflict
            A direct row met an existing key; the transaction is aborted.
        """
        if self._copy is None:
            return
        import psycopg

        cp, cm, cur = self._copy, self._copy_cm, self._cursor
        self._copy = self._copy_cm = self._cursor = None
        try:
            cp.write(_TRAILER)
            cm.__exit__(None, None, None)
        except psycopg.errors.UniqueViolation as exc:
            raise DirectConflict(f"direct rollup COPY: {exc}") from exc
        finally:
            cur.close()

    def add_many(self, batches: list[tuple[NDArray[np.int64], NDArray[np.floating], int]]) -> int:
        """:meth:`add` for many ``(t_ns, values, channel_id)`` batches in one COPY (the live
        ingest's many small per-zone batches); returns the number of staged rows."""
        payload = b"".join(_copy_rows(r, res=RES_CODES[name], channel_id=ch)
                           for t, v, ch in batches for name, r in rollups(t, v).items())
        return self._stage_payload(payload)

    def _stage_payload(self, payload: bytes) -> int:
        if not payload:
            return 0
        self.pause()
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
        """:meth:`map_points` for many channels in one COPY."""
        self.pause()
        raw = self.conn.connection.driver_connection
        with raw.cursor() as cur:
            with cur.copy(f"COPY {_MAP} (chan, col, point_id) FROM STDIN") as cp:
                for ch, ids in mapping.items():
                    for i, pid in enumerate(ids):
                        cp.write_row((ch, i, pid))

    def map_points(self, channel_id: int, point_ids: list[int]) -> None:
        """Declare that column ``i`` of ``channel_id`` is point ``point_ids[i]``."""
        self.map_points_many({channel_id: point_ids})

    def merge(self, *, unique: bool = False) -> dict[str, int]:
        """Upsert the staged rollups into ``rollup_1m/15m/1h``; returns rows upserted per table.

        ``unique=True`` promises that no two staged rows share (point, bucket, resolution) (each
        channel staged by one :meth:`add` / :meth:`add_many` batch and no two channels mapped to
        the same point, as in the live ingest's flushes): the grouping step is skipped.
        """
        self.pause()
        self._stage_pending()
        out: dict[str, int] = {}
        if self.rows == 0:
            return {f"rollup_{name}": self.direct_rows if name == "1m" else 0 for name in RESOLUTIONS}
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
            out[table] = r.rowcount + (self.direct_rows if name == "1m" else 0)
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
