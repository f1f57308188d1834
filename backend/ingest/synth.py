"""Synthetic Canopy telemetry files for the ingest benchmark and tests.

Values are smooth diurnal-looking signals plus seeded noise; they exercise the pipeline, they
do not model a greenhouse (the twin does that).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from twin.telemetry.schema import PointInfo
from twin.telemetry.writer import TelemetryWriter

_QUANTITIES = (("air_temperature", "degC", 22.0, 3.0), ("relative_humidity", "%", 65.0, 10.0),
               ("co2", "ppm", 800.0, 200.0), ("par", "umol/m2/s", 400.0, 300.0))


def catalogue(n_points: int) -> list[PointInfo]:
    """A catalogue of ``n_points`` points cycling through temperature, RH, CO2 and PAR."""
    out = []
    for i in range(n_points):
        q, unit, _, _ = _QUANTITIES[i % len(_QUANTITIES)]
        out.append(PointInfo(index=i, name=f"{q[:6]}_{i}", quantity=q, unit=unit, sensor="synthetic",
                             interface=f"sim:{i}", accuracy=0.5))
    return out


def spec_toml(zones: dict[str, tuple[float, float]]) -> bytes:
    """A minimal ``facility.toml`` with ``[[zones]]`` (id, name, floor_area_m2 [m²], volume_m3 [m³])."""
    parts = []
    for key, (area, vol) in zones.items():
        parts.append(f'[[zones]]\nid = "{key}"\nname = "Zone {key}"\nfloor_area_m2 = {area}\nvolume_m3 = {vol}\n')
    return "\n".join(parts).encode()


@dataclass
class ZoneData:
    """Samples written for one zone: ``t_ns`` (n,), ``values`` (n, p) float32, ``quality`` (n, p)."""

    t_ns: NDArray[np.int64]
    values: NDArray[np.float32]
    quality: NDArray[np.uint8]


def signals(*, n_points: int, t_ns: NDArray[np.int64], seed: int, nan_fraction: float = 0.0) -> NDArray[np.float32]:
    """Deterministic values for the given times: a daily sine per point plus noise (float32)."""
    rng = np.random.default_rng(seed)
    day = 86_400e9
    base = np.array([_QUANTITIES[i % 4][2] for i in range(n_points)])
    amp = np.array([_QUANTITIES[i % 4][3] for i in range(n_points)])
    phase = rng.uniform(0, 2 * np.pi, n_points)
    v = base + amp * np.sin(2 * np.pi * (t_ns[:, None] / day) + phase) + rng.normal(0, 0.1, (t_ns.size, n_points)) * amp
    if nan_fraction:
        v[rng.random(v.shape) < nan_fraction] = np.nan
    return v.astype(np.float32)


def write_file(
    path: str | Path,
    *,
    facility_id: str,
    zones: dict[str, int],
    t0_ns: int,
    n_samples: int,
    period_s: float = 1.0,
    seed: int = 0,
    spec: bytes | None = None,
    compression: str = "zstd",
    chunk_size: int = 1 << 20,
    nan_fraction: float = 0.0,
    stale_every: int = 0,
) -> dict[str, ZoneData]:
    """Write a Canopy telemetry file; return what was written per zone.

    Parameters
    ----------
    zones : dict of str to int
        Zone id -> number of points.
    t0_ns : int
        First sample time [ns since the Unix epoch].
    n_samples : int
        Samples per zone.
    period_s : float
        Sample spacing [s].
    stale_every : int
        When > 0, every ``stale_every``-th sample of point 0 carries the STALE flag.
    """
    t = t0_ns + (np.arange(n_samples, dtype=np.int64) * int(period_s * 1e9))
    out: dict[str, ZoneData] = {}
    with TelemetryWriter(path, facility_id=facility_id, fleet="synthetic", seed=seed, generator_version="bench",
                         spec_toml=spec, chunk_size=chunk_size, compression=compression) as w:
        for k, (zone, n_points) in enumerate(zones.items()):
            w.add_zone(zone, catalogue(n_points))
            v = signals(n_points=n_points, t_ns=t, seed=seed * 1000 + k, nan_fraction=nan_fraction)
            q = np.zeros(v.shape, np.uint8)
            if stale_every:
                q[::stale_every, 0] |= 0x02
            w.write_block(zone, t, v, quality=q)
            q[np.isnan(v)] |= 0x01
            out[zone] = ZoneData(t_ns=t, values=v, quality=q)
    return out


def write_arrays(
    path: str | Path,
    *,
    facility_id: str,
    data: dict[str, tuple[NDArray[np.int64], NDArray[np.floating]]],
    spec: bytes | None = None,
    compression: str = "zstd",
    chunk_size: int = 1 << 20,
) -> None:
    """Write given samples: zone id -> ``(t_ns (n,), values (n, p))``, catalogue from :func:`catalogue`."""
    with TelemetryWriter(path, facility_id=facility_id, fleet="synthetic", seed=0, generator_version="test",
                         spec_toml=spec, chunk_size=chunk_size, compression=compression) as w:
        for zone, (t, v) in data.items():
            w.add_zone(zone, catalogue(v.shape[1]))
            if len(t):
                w.write_block(zone, np.asarray(t, np.int64), np.asarray(v, np.float32))


def write_large(path: str | Path, *, facility_id: str, zones: dict[str, int], t0_ns: int, target_bytes: int,
                block_samples: int = 600, seed: int = 0, spec: bytes | None = None,
                chunk_size: int = 4 << 20) -> int:
    """Write a file of at least ``target_bytes`` [bytes] block by block (memory does not grow with
    the file: each block is ``block_samples`` samples of every zone); returns the samples per zone."""
    n = 0
    with TelemetryWriter(path, facility_id=facility_id, fleet="synthetic", seed=seed, generator_version="bench",
                         spec_toml=spec, chunk_size=chunk_size) as w:
        for zone, n_points in zones.items():
            w.add_zone(zone, catalogue(n_points))
        p = Path(path)
        while True:
            t = t0_ns + (n + np.arange(block_samples, dtype=np.int64)) * 1_000_000_000
            for k, (zone, n_points) in enumerate(zones.items()):
                w.write_block(zone, t, signals(n_points=n_points, t_ns=t, seed=seed * 1000 + k + n))
            n += block_samples
            if p.stat().st_size >= target_bytes:
                break
    return n
