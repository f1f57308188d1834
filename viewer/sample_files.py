"""Small Canopy telemetry files with the twin's point names, for the viewer's tests and docs.

:func:`write_sample_telemetry` writes zones of air temperature, RH, CO2, PPFD, leaf temperature
and two CT-clamp power points as the fleet generator names them (``air_t_1``, ``power_2``...),
with smooth seeded signals: enough to exercise the viewers' reductions (zone mean, VPD, power
per circuit) in milliseconds, where the twin would take seconds.
"""

from __future__ import annotations

import os

import numpy as np
from numpy.typing import NDArray

from twin.telemetry.schema import PointInfo
from twin.telemetry.writer import TelemetryWriter

__all__ = ["SAMPLE_POINTS", "sample_catalogue", "write_sample_telemetry"]

SAMPLE_POINTS: tuple[tuple[str, str, str, float, float], ...] = (
    ("air_t_1", "air_t", "degC", 24.0, 2.0), ("air_t_2", "air_t", "degC", 24.5, 2.0),
    ("air_rh_1", "air_rh", "%", 60.0, 8.0), ("air_rh_2", "air_rh", "%", 62.0, 8.0),
    ("co2_1", "co2", "ppm", 900.0, 150.0), ("ppfd_1", "ppfd", "umol/m2/s", 600.0, 400.0),
    ("leaf_t_1", "leaf_t", "degC", 23.0, 2.0),
    ("power_1", "power", "W", 8000.0, 3000.0), ("power_2", "power", "W", 2500.0, 1000.0),
)
"""(name, quantity, unit, mean, amplitude) of each point of a sample zone."""


def sample_catalogue() -> list[PointInfo]:
    return [PointInfo(index=i, name=n, quantity=q, unit=u, sensor="sample", interface=f"sample:{i}", accuracy=0.1)
            for i, (n, q, u, _, _) in enumerate(SAMPLE_POINTS)]


def write_sample_telemetry(path: str | os.PathLike[str], *, facility_id: str, zones: list[str], t0_ns: int,
                           n: int, period_s: int = 10, seed: int = 0, nan_every: int = 0,
                           spec_toml: bytes | None = None) -> dict[str, tuple[NDArray[np.int64], NDArray[np.float32]]]:
    """Write ``n`` samples every ``period_s`` seconds from ``t0_ns`` of each zone; returns what
    was written, ``{zone: (t_ns, values (n, points))}``. ``nan_every`` > 0 blanks every that-many
    sample of ``air_t_2`` (a dropout)."""
    rng = np.random.default_rng(seed)
    t = int(t0_ns) + np.arange(n, dtype=np.int64) * int(period_s) * 10**9
    phase = 2 * np.pi * (t / 1e9 % 86_400) / 86_400
    out = {}
    with TelemetryWriter(path, facility_id=facility_id, fleet="sample", seed=seed, generator_version="viewer-sample",
                         spec_toml=spec_toml) as w:
        for k, z in enumerate(zones):
            cols = [m + a * np.sin(phase + 0.3 * k + 0.1 * i) + rng.normal(0, 0.01 * a, n)
                    for i, (_, _, _, m, a) in enumerate(SAMPLE_POINTS)]
            v = np.stack(cols, axis=1).astype(np.float32)
            if nan_every:
                v[::nan_every, 1] = np.nan
            w.add_zone(z, sample_catalogue())
            w.write_block(z, t, v)
            out[z] = (t, v)
    return out
