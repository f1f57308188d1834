"""A what-if run's time series: both arms, every zone, stored content-addressed in the archive.

:func:`twin.whatif.run_whatif` keeps the nominal member's series of the current and the proposed
arm (:attr:`twin.whatif.WhatIfResult.series`: 15-minute means of air T, RH, VPD, CO2, PPFD and
the controller's VPD target, and the mean power of each equipment class). :func:`encode` writes
them as one Parquet file (zstd) in the long layout of ``GET /api/v1/facilities/{id}/frames``
(:mod:`backend.api.frames`) plus an ``arm`` column:

=========  ========  ======================================================================
column     type      meaning
=========  ========  ======================================================================
``arm``    uint8     0 current, 1 proposed (:data:`ARMS`)
``point``  uint32    row of the catalogue (the same catalogue for both arms)
``t_ns``   int64     start of the averaging period [ns since the Unix epoch]
``value``  float64   the period's mean (power: energy in the period / its length [W])
``count``  int64     control periods (60 s) averaged
=========  ========  ======================================================================

Rows are in arm, then catalogue, then time order. The catalogue (``index, point_id (None),
zone, point, quantity, unit``; per zone ``air_t, air_rh, vpd, co2, ppfd, vpd_target`` and
``power_<class>`` of quantity ``power`` for each class of :data:`twin.whatif.SERIES_POWER`), the
zones, the arms' recipes, the period and the run's window are the file's key-value metadata
under ``canopy.whatif_series`` (JSON).

:func:`store` puts the file in the archive under its SHA-256 (the object's key is its hash, so
the key is the integrity check) and returns the reference the run's result keeps under
``series``: ``sha256``, ``key``, ``bytes``, ``values_sha256`` (the SHA-256 of the columns' raw
little-endian bytes in row order: the numbers themselves, independent of how Parquet encodes
them), ``period_s``, ``rows``, ``zones``, ``arms``. A re-run with the same inputs gives the
same ``values_sha256`` and, with the same pyarrow, the same file and ``sha256``.
"""

from __future__ import annotations

import hashlib
import io
import json
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .archive.store import ArchiveIntegrityError, check_sha256, object_key, put_bytes
from .errors import BackendError

if TYPE_CHECKING:
    from .archive.store import ObjectStore

__all__ = ["ARMS", "METADATA_KEY", "SeriesError", "catalogue", "encode", "load", "arm_columns", "store",
           "values_sha256"]

ARMS = ("current", "proposed")
METADATA_KEY = b"canopy.whatif_series"
FORMAT = "canopy.whatif_series/1"


class SeriesError(BackendError, ValueError):
    """A series that cannot be stored or read (names what was expected and found)."""


def catalogue(series: Mapping) -> list[dict]:
    """The points of a series, zone by zone (the facility's order): its climate quantities,
    then one ``power_<class>`` point per equipment class."""
    units = series["units"]
    arm = series["arms"]["current"]
    out: list[dict] = []
    for z in series["zones"]:
        for name in arm["values"]:
            out.append({"index": len(out), "point_id": None, "zone": z, "point": name, "quantity": name,
                        "unit": units[name]})
        for cls in arm["power_w"]:
            out.append({"index": len(out), "point_id": None, "zone": z, "point": f"power_{cls}",
                        "quantity": "power", "unit": units["power"]})
    return out


def _columns(series: Mapping) -> dict[str, np.ndarray]:
    zones = list(series["zones"])
    t_ns = np.rint(np.asarray(series["t_s"], dtype=np.float64) * 1e9).astype(np.int64)
    count = np.asarray(series["count"], dtype=np.int64)
    nb, nz = t_ns.size, len(zones)
    blocks = []
    for a in ARMS:
        arm = series["arms"][a]
        names = [*arm["values"]], [*arm["power_w"]]
        if names != ([*series["arms"]["current"]["values"]], [*series["arms"]["current"]["power_w"]]):
            raise SeriesError(f"series.arms.{a}: expected the quantities of the current arm, found {names}")
        arrs = [np.asarray(arm["values"][n], dtype=np.float64) for n in names[0]] + \
               [np.asarray(arm["power_w"][n], dtype=np.float64) for n in names[1]]
        for n, x in zip([*names[0], *names[1]], arrs):
            if x.shape != (nb, nz):
                raise SeriesError(f"series.arms.{a}.{n}: expected shape {(nb, nz)}, found {x.shape}")
        # (quantity, time, zone) -> (zone, quantity, time): catalogue-major, then time
        blocks.append(np.stack(arrs).transpose(2, 0, 1).reshape(-1, nb))
    n_pts = blocks[0].shape[0]
    return {
        "arm": np.repeat(np.arange(len(ARMS), dtype=np.uint8), n_pts * nb),
        "point": np.tile(np.repeat(np.arange(n_pts, dtype=np.uint32), nb), len(ARMS)),
        "t_ns": np.tile(t_ns, n_pts * len(ARMS)),
        "value": np.concatenate([b.ravel() for b in blocks]),
        "count": np.tile(count, n_pts * len(ARMS)),
    }


def values_sha256(cols: Mapping[str, np.ndarray]) -> str:
    """SHA-256 of the columns' little-endian bytes, in the order arm, point, t_ns, value, count."""
    h = hashlib.sha256()
    for name, dtype in (("arm", "<u1"), ("point", "<u4"), ("t_ns", "<i8"), ("value", "<f8"), ("count", "<i8")):
        h.update(name.encode())
        h.update(np.ascontiguousarray(np.asarray(cols[name]).astype(dtype, copy=False)).tobytes())
    return h.hexdigest()


def encode(series: Mapping, *, facility_id: str, run_id: int | None = None) -> tuple[bytes, dict]:
    """The Parquet file of ``series`` (:attr:`twin.whatif.WhatIfResult.series`) and its metadata."""
    cols = _columns(series)
    t_ns = np.rint(np.asarray(series["t_s"], dtype=np.float64) * 1e9).astype(np.int64)
    period_ns = int(round(float(series["period_s"]) * 1e9))
    meta = {"format": FORMAT, "facility_id": facility_id, "period_s": float(series["period_s"]),
            "start_ns": int(t_ns[0]) if t_ns.size else 0,
            "end_ns": int(t_ns[-1]) + period_ns if t_ns.size else 0, "n_times": int(t_ns.size),
            "zones": list(series["zones"]), "points": catalogue(series),
            "arms": {a: series["arms"][a]["recipe"] for a in ARMS}, "values_sha256": values_sha256(cols)}
    table = pa.table({k: pa.array(v) for k, v in cols.items()},
                     metadata={METADATA_KEY: json.dumps(meta, sort_keys=True, separators=(",", ":")).encode()})
    buf = io.BytesIO()
    # byte-stream split lets zstd see the floats' exponent bytes together (smaller files)
    pq.write_table(table, buf, compression="zstd", use_dictionary=["arm", "point", "t_ns", "count"],
                   use_byte_stream_split=["value"], write_statistics=False)
    return buf.getvalue(), meta


def store(archive: ObjectStore, series: Mapping, *, facility_id: str) -> dict:
    """Put the series in the archive; the reference a run's result keeps (module docstring)."""
    data, meta = encode(series, facility_id=facility_id)
    sha = put_bytes(archive, data, suffix=".parquet")
    return {"sha256": sha, "key": object_key(sha), "bytes": len(data), "format": FORMAT,
            "values_sha256": meta["values_sha256"], "period_s": meta["period_s"],
            "rows": int(len(meta["points"]) * meta["n_times"] * len(ARMS)),
            "n_times": meta["n_times"], "zones": meta["zones"], "arms": meta["arms"],
            "start_ns": meta["start_ns"], "end_ns": meta["end_ns"]}


def load(archive: ObjectStore, sha256: str) -> tuple[pa.Table, dict]:
    """The stored series ``sha256``: its table and metadata, the content checked against the hash.

    Raises :class:`~backend.archive.store.ArchiveError` when the object is missing and
    :class:`~backend.archive.store.ArchiveIntegrityError` when it does not hash to its key."""
    check_sha256(sha256)
    with archive.open(sha256) as fh:
        data = fh.read()
    found = hashlib.sha256(data).hexdigest()
    if found != sha256:
        raise ArchiveIntegrityError(f"archive object {object_key(sha256)}: expected content with sha256 {sha256}, "
                                    f"found {found}")
    table = pq.read_table(io.BytesIO(data))
    raw = (table.schema.metadata or {}).get(METADATA_KEY)
    if raw is None:
        raise SeriesError(f"archive object {object_key(sha256)}: expected Parquet metadata "
                          f"{METADATA_KEY.decode()!r}, found none (not a what-if series)")
    return table, json.loads(raw)


def arm_columns(table: pa.Table, arm: str, *, start_ns: int | None = None, end_ns: int | None = None,
                points: list[int] | None = None, max_buckets: int | None = None) -> tuple[dict[str, np.ndarray], int]:
    """One arm's rows in ``[start_ns, end_ns)`` as the frames endpoint's columns (``point,
    t_ns, value, count``), catalogue then time order, and how many stored periods each row
    averages (1, or ``k`` when coarsened).

    ``points``: only these catalogue rows. ``max_buckets``: at most this many times per point:
    ``k = ceil(n / max_buckets)`` consecutive periods are merged into one row (the count-weighted
    mean, so power stays energy / time; labelled by the first period's start)."""
    if arm not in ARMS:
        raise SeriesError(f"arm: expected one of {', '.join(ARMS)}, found {arm!r}")
    a = table.column("arm").to_numpy()
    t = table.column("t_ns").to_numpy()
    keep = a == ARMS.index(arm)
    if start_ns is not None:
        keep &= t >= int(start_ns)
    if end_ns is not None:
        keep &= t < int(end_ns)
    pt = table.column("point").to_numpy()
    if points is not None:
        keep &= np.isin(pt, np.asarray(points, dtype=pt.dtype))
    out: dict[str, Any] = {"point": pt[keep].astype(np.uint32), "t_ns": t[keep].astype(np.int64),
                           "value": table.column("value").to_numpy()[keep].astype(np.float64),
                           "count": table.column("count").to_numpy()[keep].astype(np.int64)}
    n_pts = np.unique(out["point"]).size
    m = out["point"].size // n_pts if n_pts else 0
    if not max_buckets or m <= max_buckets:
        return out, 1
    k = -(-m // int(max_buckets))
    nb = -(-m // k)
    pad = nb * k - m

    def grid(x: np.ndarray, fill) -> np.ndarray:
        g = x.reshape(n_pts, m)
        return np.concatenate([g, np.full((n_pts, pad), fill, dtype=g.dtype)], axis=1).reshape(n_pts, nb, k)

    c = grid(out["count"], 0)
    v = grid(out["value"], 0.0)
    tot = c.sum(axis=2)
    with np.errstate(invalid="ignore"):
        mean = np.where(tot > 0, (np.nan_to_num(v) * c).sum(axis=2) / np.maximum(tot, 1), np.nan)
    # a merged period with a NaN member (no value) stays NaN
    mean = np.where(np.isnan(v).any(axis=2), np.nan, mean)
    return {"point": grid(out["point"], 0)[:, :, 0].ravel(), "t_ns": grid(out["t_ns"], 0)[:, :, 0].ravel(),
            "value": mean.ravel(), "count": tot.ravel()}, k
