"""Reads of simulated runs: accelerated edge telemetry stored apart from real time.

The live ingest files samples whose telemetry attachment declares a simulated timebase
(``twin.telemetry.timebase``: ``canopy edge run --speed N``) under the run, in ``sim_runs`` and
``sim_samples`` (migration ``0005_sim_runs``), never in the facility's coverage or rollup tables.
This module lists a facility's runs and reads one point of a run: raw samples, or rollups
computed from them on the fly with the same reduction as the rollup tables
(:func:`backend.ingest.rollup.rollup`; a run is bounded by how long its edge ran, so the raw
samples of the window are read and reduced per query).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import sqlalchemy as sa
from numpy.typing import NDArray
from sqlalchemy.engine import Connection

from ..db.models import Facility
from ..db.models_ingest import RESOLUTIONS, SimRun, SimSample
from ..errors import NotFound
from .query import BadQuery, PointRef, packed_point_samples
from .rollup import rollup


def list_runs(conn: Connection, facility_id: str) -> list[dict[str, Any]]:
    """The facility's simulated runs, oldest first (:class:`NotFound` for an unknown facility)."""
    if conn.execute(sa.select(Facility.id).where(Facility.id == facility_id)).scalar() is None:
        raise NotFound(f"unknown facility {facility_id!r}")
    rows = conn.execute(sa.select(SimRun.run_key, SimRun.facility_id, SimRun.speed, SimRun.sim_epoch_ns,
                                  SimRun.wall_epoch_ns, SimRun.start_ns, SimRun.end_ns, SimRun.n_samples,
                                  SimRun.first_seen_at, SimRun.last_seen_at)
                        .where(SimRun.facility_id == facility_id).order_by(SimRun.first_seen_at, SimRun.id)).all()
    return [dict(run=r.run_key, facility_id=r.facility_id, speed=r.speed, sim_epoch_ns=r.sim_epoch_ns,
                 wall_epoch_ns=r.wall_epoch_ns, start_ns=r.start_ns, end_ns=r.end_ns, n_samples=r.n_samples,
                 first_seen_at=r.first_seen_at, last_seen_at=r.last_seen_at) for r in rows]


def resolve_run(conn: Connection, facility_id: str, run: str) -> int:
    """Row id of run ``run`` (the edge's 32-hex-digit run id) of ``facility_id``."""
    if len(run) != 32 or any(c not in "0123456789abcdef" for c in run):
        raise BadQuery(f"run: expected a run id of 32 lowercase hex digits (GET /api/v1/facilities/"
                       f"{facility_id}/runs lists them), found {run!r}")
    rid = conn.execute(sa.select(SimRun.id).where(SimRun.facility_id == facility_id, SimRun.run_key == run)).scalar()
    if rid is None:
        raise NotFound(f"unknown simulated run {run!r} of facility {facility_id!r}")
    return int(rid)


def read_run_raw(conn: Connection, run_id: int, point: PointRef, *, start_ns: int,
                 end_ns: int) -> dict[str, NDArray]:
    """One point's samples ``start_ns <= t < end_ns`` (simulated time) of a run: ``t_ns, value, quality``."""
    rows = conn.execute(sa.select(SimSample.n_samples, SimSample.n_points, SimSample.t_ns, SimSample.vals,
                                  SimSample.quality)
                        .where(SimSample.run_id == run_id, SimSample.zone_id == point.zone_id,
                               SimSample.start_ns < end_ns, SimSample.end_ns >= start_ns)
                        .order_by(SimSample.start_ns)).all()
    t, v, q = packed_point_samples(rows, point, start_ns=start_ns, end_ns=end_ns)
    o = np.argsort(t, kind="stable")
    return {"t_ns": t[o], "value": v[o], "quality": q[o]}


def read_run_rollups(conn: Connection, run_id: int, point: PointRef, *, resolution: Literal["1m", "15m", "1h"],
                     start_ns: int, end_ns: int) -> dict[str, NDArray]:
    """Buckets of a run's point, the columns of :func:`backend.ingest.query.read_rollups`.

    Buckets that start in ``[start_ns, end_ns)`` hold every sample of the run in them (the
    window is widened to whole buckets before reading, as the rollup tables hold whole buckets).
    """
    w = RESOLUTIONS[resolution] * 1_000_000_000
    lo = start_ns // w * w
    hi = -(-end_ns // w) * w
    raw = read_run_raw(conn, run_id, point, start_ns=lo, end_ns=hi)
    r = rollup(raw["t_ns"], raw["value"].astype(np.float64).reshape(-1, 1), width_s=RESOLUTIONS[resolution])
    keep = (r.bucket_ns >= start_ns) & (r.bucket_ns < end_ns) & (r.n[:, 0] > 0)  # as stored: non-empty cells
    n = r.n[keep, 0].astype(np.int64)
    vsum, vsumsq = r.vsum[keep, 0], r.vsumsq[keep, 0]
    mean = vsum / np.maximum(n, 1)
    var = np.maximum(vsumsq / np.maximum(n, 1) - mean * mean, 0.0)
    return {"t_ns": r.bucket_ns[keep].astype(np.int64), "count": n, "mean": mean, "std": np.sqrt(var),
            "min": r.vmin[keep, 0], "max": r.vmax[keep, 0], "last": r.last_value[keep, 0],
            "last_t_ns": r.last_t_ns[keep, 0].astype(np.int64)}
