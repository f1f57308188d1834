"""``canopy bench ingest``: ingest throughput, raw-read baseline, memory, query latency.

1. Writes synthetic facility files shaped like the demo fleet's (6 zones × 300 points at 1 Hz;
   1 h each, or 10 min with ``--quick``) with :class:`twin.telemetry.writer.TelemetryWriter`:
   :data:`RUNS` consecutive files of one registered facility (3 with ``--quick``), as a
   system of record receives them, so each file after the first meets stored coverage at
   its first buckets.
2. Baseline, per file: reads and decodes it with the mcap library only
   (``make_reader(...).iter_messages`` + :func:`twin.telemetry.schema.decode_many` per channel).
3. Ingests it (verify, archive, index, roll up, COPY, merge, commit) into a fresh temporary
   database on the configured server (embedded PostgreSQL by default).
   ``ingest_points_per_s``, ``raw_read_points_per_s`` and ``ratio`` are the medians over the
   files (one run is at the mercy of a noisy neighbour on a shared 2-core machine);
   ``ratio_runs`` lists each file's ratio.
4. Ingests one week of one zone at 0.1 Hz and times 100 one-week, one-point, 1-minute queries
   through the HTTP API (in-process client): p99.

Printed figures: ``ingest_points_per_s``, ``raw_read_points_per_s``, ``ratio`` (ingest/raw),
``peak_rss_mib`` (the process's peak resident set), ``query_p99_ms``; and, unless ``--quick``
(which skips the 10-minute live run and says so in ``live_note``), ``live_lost`` and
``live_p99_s`` (publish → commit, from the publish time each edge put carries) from
:func:`backend.ingest.live.run_live_bench` (30 facilities × 1,800 points at 1 Hz over Zenoh on
loopback for 600 s; ``--live-seconds S`` runs a shorter live run, labelled by ``live_seconds``).
"""

from __future__ import annotations

import json
import resource
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from . import synth

T0 = 1_780_000_000 * 10**9
RUNS = 5
"""Files ingested (and read raw) per benchmark; the figures are the medians over them."""


def _raw_read(path: Path) -> tuple[int, float]:
    from mcap.reader import make_reader

    from twin.telemetry.schema import SCHEMA_NAME, decode_many

    t0 = time.perf_counter()
    per: dict[int, list[bytes]] = defaultdict(list)
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False):
            if schema is not None and schema.name == SCHEMA_NAME:
                per[channel.id].append(message.data)
    n = 0
    for msgs in per.values():
        _, v = decode_many(msgs)
        n += v.size
    return n, time.perf_counter() - t0


def _register_bench_facility(engine, zones: dict[str, int]) -> None:
    """The benchmark facility with its zones and points registered, as `canopy facility register`
    does for a fleet's facilities: the steady state of the system of record (files of unregistered
    zones register them from the file's facility.toml and take the staged path)."""
    from sqlalchemy.orm import Session

    from ..db.models import Facility, Point, Zone

    with Session(engine) as s:
        s.add(Facility(id="bench-fac", name="Bench", kind="indoor", latitude_deg=36.2, longitude_deg=-115.1,
                       elevation_m=610.0, timezone="UTC", climate_zone="hot-dry"))
        s.flush()
        for key, n in zones.items():
            zone = Zone(facility_id="bench-fac", key=key, name=key, floor_area_m2=200.0, volume_m3=800.0)
            zone.points = [Point(name=p.name, quantity=p.quantity, unit=p.unit, sensor=p.sensor, index=p.index)
                           for p in synth.catalogue(n)]
            s.add(zone)
        s.commit()


def _memory_child(db_url: str, path: str, archive: str) -> None:
    """Child process of :func:`run_memory_bench`: ingest one file, print its peak RSS [MiB]."""
    from ..archive.store import LocalStore
    from ..db.engine import make_engine
    from .pipeline import ingest_file

    engine = make_engine(db_url)
    t0 = time.perf_counter()
    res = ingest_file(path, engine=engine, store=LocalStore(archive), source="cli")
    dt = time.perf_counter() - t0
    print(json.dumps({"values": res.values_rolled_up, "ingest_s": dt,
                      "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}), flush=True)
    engine.dispose()


def run_memory_bench(*, gigabytes: float) -> dict:
    """Peak resident memory of ingesting one ``gigabytes`` GB file (written block by block first),
    measured in a fresh child process so that nothing else of the benchmark counts."""
    import subprocess
    import sys


    from ..config import get_settings
    from ..db.engine import scratch_database

    zones = {f"room-{i}": 300 for i in range(6)}
    engine, drop_database = scratch_database("canopy_membench", get_settings())
    try:
        _register_bench_facility(engine, zones)
        url = engine.url.render_as_string(hide_password=False)
        with tempfile.TemporaryDirectory(prefix="canopy-membench-") as tmp:
            f = Path(tmp) / "large.mcap"
            w0 = time.perf_counter()
            n = synth.write_large(f, facility_id="bench-fac", zones=zones, t0_ns=T0, target_bytes=int(gigabytes * 1e9),
                                  spec=synth.spec_toml({z: (200.0, 800.0) for z in zones}))
            write_s = time.perf_counter() - w0
            size = f.stat().st_size
            r = subprocess.run([sys.executable, "-m", "backend.ingest.bench", "memory-child", url, str(f),
                                str(Path(tmp) / "archive")], capture_output=True, text=True,
                               cwd=str(Path(__file__).resolve().parents[2]))
            if r.returncode != 0:
                raise RuntimeError(f"memory bench child failed: {r.stderr[-2000:]}")
            child = json.loads(r.stdout.strip().splitlines()[-1])
        if child["values"] != n * sum(zones.values()):
            raise RuntimeError(f"memory bench: expected {n * sum(zones.values())} values rolled up, found "
                               f"{child['values']}")
        return {"memory_file_gb": size / 1e9, "memory_values": child["values"],
                "memory_peak_rss_mib": child["peak_rss_mib"], "memory_ingest_s": child["ingest_s"],
                "memory_ingest_points_per_s": child["values"] / child["ingest_s"], "memory_write_s": write_s}
    finally:
        drop_database()


def run_bench(*, quick: bool, live_seconds: float | None = None, skip_live: bool = False) -> dict:
    """Run the benchmark; return the figures (see the module docstring)."""
    from fastapi.testclient import TestClient

    from ..api.app import create_app
    from ..archive.store import LocalStore
    from ..config import get_settings
    from ..db.engine import scratch_database
    from .pipeline import ingest_file

    n_samples = 600 if quick else 3600
    reps = 3 if quick else RUNS
    zones = {f"room-{i}": 300 for i in range(6)}
    engine, drop_database = scratch_database("canopy_bench", get_settings())
    out: dict = {}
    try:
        _register_bench_facility(engine, zones)
        with tempfile.TemporaryDirectory(prefix="canopy-bench-") as tmp:
            tmpd = Path(tmp)
            spec = synth.spec_toml({z: (200.0, 800.0) for z in zones} | {"week": (100.0, 400.0)})
            store = LocalStore(tmpd / "archive")
            values = sum(zones.values()) * n_samples
            runs = []
            for i in range(reps):  # consecutive files of the facility: the system of record's steady state
                f = tmpd / f"fleet-{i}.mcap"
                synth.write_file(f, facility_id="bench-fac", zones=zones, t0_ns=T0 + i * n_samples * 10**9,
                                 n_samples=n_samples, seed=3 + i, spec=spec, chunk_size=4 << 20)
                file_mib = f.stat().st_size / 2**20
                n_raw, t_raw = _raw_read(f)
                t0 = time.perf_counter()
                res = ingest_file(f, engine=engine, store=store, source="cli")
                t_ing = time.perf_counter() - t0
                assert n_raw == values == res.values_rolled_up, (n_raw, values, res.values_rolled_up)
                runs.append((t_raw, t_ing))
                f.unlink()
            t_raw = float(np.median([r for r, _ in runs]))
            t_ing = float(np.median([w for _, w in runs]))
            week = tmpd / "week.mcap"
            synth.write_file(week, facility_id="bench-fac", zones={"week": 4}, t0_ns=T0, n_samples=7 * 8640,
                             period_s=10.0, seed=4, spec=spec)
            ingest_file(week, engine=engine, store=store, source="cli")
            app = create_app(engine)
            app.state.archive = store
            lat = []
            with TestClient(app) as client:
                params = {"point": "bench-fac/week/air_te_0", "start": "2026-05-28T20:00:00Z",
                          "end": "2026-06-04T20:00:00Z", "resolution": "1m"}
                for i in range(110):
                    q0 = time.perf_counter()
                    r = client.get("/api/v1/telemetry", params=params)
                    dt = time.perf_counter() - q0
                    if r.status_code != 200 or r.json()["n"] < 10_000:
                        raise RuntimeError(f"bench query: expected 200 with >= 10000 buckets, found {r.status_code}")
                    if i >= 10:  # warm-up excluded
                        lat.append(dt)
            out = {
                "ingest_points_per_s": values / t_ing,
                "raw_read_points_per_s": values / t_raw,
                "ratio": t_raw / t_ing,
                "ratio_runs": [r / w for r, w in runs],
                "runs": reps,
                "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                "query_p99_ms": float(np.percentile(np.array(lat) * 1e3, 99)),
                "live_lost": None,
                "live_p99_s": None,
                "live_note": "--quick: the 10-minute live run was skipped",
                "values": values,
                "file_mib": file_mib,
                "ingest_s": t_ing,
                "raw_read_s": t_raw,
                "quick": quick,
            }
    finally:
        drop_database()
    if skip_live:
        out["live_note"] = "--skip-live: the live run was skipped"
    elif not quick or live_seconds is not None:
        from .live import run_live_bench

        live = run_live_bench(facilities=30, points=1800, seconds=600, quick_seconds=live_seconds)
        out.update(live)
        out["live_note"] = (f"{live['live_seconds']:g} s live run"
                            + (" (shorter than the 600 s of issue #6)" if live["live_seconds"] < 600 else ""))
    return out


def bench(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    quick: bool = typer.Option(False, "--quick", help="10 minutes of data instead of 1 hour; no live run"),
    live_seconds: float = typer.Option(None, "--live-seconds", help="run the live benchmark for this many seconds "
                                                                      "instead of 600 (also with --quick)"),
    skip_live: bool = typer.Option(False, "--skip-live", help="no live run (file and query figures only)"),
    memory_gb: float = typer.Option(None, "--memory-gb", min=0.01, max=100.0,
                                    help="also write a file of this many GB and report the peak memory of "
                                         "ingesting it (issue #6: 5)"),
) -> None:
    """Ingest throughput vs. raw mcap read, peak memory, 1-week query p99, live Zenoh loss and p99 latency."""
    figures = run_bench(quick=quick, live_seconds=live_seconds, skip_live=skip_live)
    if memory_gb is not None:
        figures.update(run_memory_bench(gigabytes=memory_gb))
    if json_out:
        typer.echo(json.dumps(figures))
        return
    t = Table(title="canopy bench ingest")
    t.add_column("figure")
    t.add_column("value", justify="right")
    for k, v in figures.items():
        if isinstance(v, list):
            v = ", ".join(f"{x:.3f}" if isinstance(x, float) else str(x) for x in v)
        t.add_row(k, "null" if v is None else (f"{v:,.3f}" if isinstance(v, float) else str(v)))
    Console().print(t)


if __name__ == "__main__":
    import sys

    if len(sys.argv) == 5 and sys.argv[1] == "memory-child":
        _memory_child(sys.argv[2], sys.argv[3], sys.argv[4])
    else:
        raise SystemExit("usage: python -m backend.ingest.bench memory-child DATABASE_URL FILE ARCHIVE_DIR")
