"""Throughput and size benchmark of the telemetry format (not a test; prints figures):
``canopy bench telemetry`` (:func:`bench`).

``python -m twin.telemetry.bench [--zones 20 --points 60 --hours 6]`` writes a demo-sized
file (default 20 zones × 60 points × 1 Hz × 6 h = 25.9 M point values), then measures:

* ``write_points_per_s``: encoding + MCAP writing (zstd chunks, indexes, summary);
* ``read_points_per_s``: :meth:`TelemetryFile.read_zones` for all zones (chunk index seek,
  CRC check, zstd, vectorised gather and decode);
* ``mcap_lib_read_points_per_s``: the mcap library's ``iter_messages`` (CRCs validated) plus
  :func:`decode_many` per zone, the baseline the cloud ingest's throughput is compared against
  (``canopy bench ingest``);
* ``bytes_per_point``: file size / number of point values;
* ``validate_s``: :func:`check_file` over the whole file.

The synthetic signals are smooth diurnal curves plus sensor noise, quantised to 0.01 units as a
Modbus register with scale 100 would deliver them; bytes per point depend on that (pure random
float32 values do not compress below ~4 bytes per point).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import typer

from twin.telemetry.reader import open_telemetry
from twin.telemetry.schema import PointInfo, decode_many
from twin.telemetry.validate import check_file
from twin.telemetry.writer import TelemetryWriter, telemetry_topic

T0_NS = 1_735_689_600_000_000_000  # 2025-01-01T00:00:00Z
_KINDS = [("air_temperature", "degC", 0.2), ("relative_humidity", "%", 2.0), ("co2", "ppm", 30.0),
          ("ppfd", "umol/m2/s", 5.0), ("substrate_moisture", "%", 1.0)]


def _zone_signals(rng: np.random.Generator, n: int, p: int, period_s: float) -> np.ndarray:
    t = np.arange(n, dtype=np.float64)
    base = rng.uniform(10.0, 800.0, size=p)
    amp = rng.uniform(0.5, 5.0, size=p)
    phase = rng.uniform(0.0, 2 * np.pi, size=p)
    noise = rng.uniform(0.02, 0.2, size=p)
    v = base + amp * np.sin(2 * np.pi * t[:, None] / period_s + phase) + noise * rng.standard_normal((n, p))
    return (np.round(v * 100.0) / 100.0).astype(np.float32)


def run_benchmark(*, zones: int = 20, points: int = 60, hours: float = 6.0, seed: int = 0,
                  workdir: str | Path | None = None) -> dict[str, Any]:
    """Run the benchmark; returns a dict of figures (see module docstring for keys)."""
    rng = np.random.default_rng(seed)
    n = int(round(hours * 3600))
    cats = [
        [PointInfo(index=i, name=f"{_KINDS[i % 5][0]}_{i}", quantity=_KINDS[i % 5][0], unit=_KINDS[i % 5][1],
                   sensor="synthetic", interface=f"modbus-tcp:unit=1,reg={30001 + i}", accuracy=_KINDS[i % 5][2])
         for i in range(points)]
        for _ in range(zones)
    ]
    data = [_zone_signals(rng, n, points, 86_400.0) for _ in range(zones)]
    t = T0_NS + np.arange(n, dtype=np.int64) * 1_000_000_000
    tmp = tempfile.TemporaryDirectory(dir=workdir)
    path = Path(tmp.name) / "bench.mcap"
    total = zones * points * n
    try:
        t0 = time.perf_counter()
        with TelemetryWriter(path, facility_id="bench", fleet="bench", seed=seed, generator_version="bench") as w:
            for z in range(zones):
                w.add_zone(f"z{z:02d}", cats[z])
            block = 600  # write as a simulator would: 10 min of every zone at a time
            for a in range(0, n, block):
                for z in range(zones):
                    w.write_block(f"z{z:02d}", t[a : a + block], data[z][a : a + block])
        write_s = time.perf_counter() - t0
        size = path.stat().st_size

        t0 = time.perf_counter()
        with open_telemetry(path) as f:
            got = f.read_zones()
            for z in range(zones):
                b = got[f"z{z:02d}"]
                if not (np.array_equal(b.t_ns, t) and np.array_equal(b.values, data[z])):
                    raise AssertionError(f"zone z{z:02d}: read-back differs from what was written")
        read_s = time.perf_counter() - t0

        from mcap.reader import make_reader

        t0 = time.perf_counter()
        per: dict[str, list[bytes]] = {}
        with open(path, "rb") as fh:
            for _, ch, msg in make_reader(fh, validate_crcs=True).iter_messages(log_time_order=False):
                per.setdefault(ch.topic, []).append(msg.data)
        for z in range(zones):
            decode_many(per[telemetry_topic("bench", f"z{z:02d}")])
        lib_s = time.perf_counter() - t0
        del per

        t0 = time.perf_counter()
        problems = check_file(path, canopy="require")
        validate_s = time.perf_counter() - t0
    finally:
        tmp.cleanup()
    return {
        "zones": zones, "points_per_zone": points, "samples_per_zone": n, "point_values": total,
        "messages": zones * n, "file_bytes": size, "bytes_per_point": size / total,
        "write_s": write_s, "write_points_per_s": total / write_s,
        "read_s": read_s, "read_points_per_s": total / read_s,
        "mcap_lib_read_s": lib_s, "mcap_lib_read_points_per_s": total / lib_s,
        "validate_s": validate_s, "validate_problems": len(problems),
    }


def main(argv: list[str] | None = None) -> None:
    """Command-line entry: print :func:`run_benchmark` as one JSON object."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--zones", type=int, default=20)
    ap.add_argument("--points", type=int, default=60)
    ap.add_argument("--hours", type=float, default=6.0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    print(json.dumps(run_benchmark(zones=a.zones, points=a.points, hours=a.hours, seed=a.seed), indent=1))


def bench(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    hours: float = typer.Option(6.0, help="simulated hours of the demo-sized file (20 zones x 60 points at 1 Hz)"),
) -> None:
    """MCAP telemetry write and read/decode speed and bytes per point (``canopy bench telemetry``)."""
    from twin.figures import emit

    emit("canopy bench telemetry", run_benchmark(hours=hours), json_out=json_out)


if __name__ == "__main__":
    main()
