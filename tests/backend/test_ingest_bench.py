"""`canopy bench ingest --memory-gb`: the large-file writer and the child-process memory figure."""

from __future__ import annotations

import numpy as np

from backend.ingest import synth
from backend.ingest.bench import T0, run_memory_bench
from twin.telemetry.reader import open_telemetry


def test_write_large_reaches_the_size_block_by_block(tmp_path):
    f = tmp_path / "big.mcap"
    n = synth.write_large(f, facility_id="fac", zones={"a": 3, "b": 2}, t0_ns=T0, target_bytes=200_000,
                          block_samples=100)
    assert f.stat().st_size >= 200_000 and n % 100 == 0
    with open_telemetry(f) as tf:
        b = tf.read_zone_batch("b", T0, T0 + n * 10**9)
    assert b.t_ns.tolist() == (T0 + np.arange(n, dtype=np.int64) * 10**9).tolist()


def test_memory_bench_ingests_every_value_in_a_child_process():
    out = run_memory_bench(gigabytes=0.003)
    assert out["memory_file_gb"] >= 0.003
    assert out["memory_values"] % 1800 == 0 and out["memory_values"] > 0  # 6 zones x 300 points per sample
    assert 50 < out["memory_peak_rss_mib"] < 4096  # the child's own peak, not this process's
    assert out["memory_ingest_points_per_s"] == out["memory_values"] / out["memory_ingest_s"]


def test_quick_bench_reports_medians_over_consecutive_files():
    from backend.ingest.bench import run_bench

    out = run_bench(quick=True, skip_live=True)
    assert out["runs"] == 3 and len(out["ratio_runs"]) == 3
    assert out["values"] == 6 * 300 * 600
    assert out["ratio"] == out["raw_read_s"] / out["ingest_s"]
    assert min(out["ratio_runs"]) <= out["ratio"] <= max(out["ratio_runs"])
    assert out["ingest_points_per_s"] == out["values"] / out["ingest_s"]
    assert out["query_p99_ms"] > 0 and out["live_lost"] is None and "--skip-live" in out["live_note"]
    assert out["ingest_cpu_s"] > 0 and out["raw_read_cpu_s"] > 0 and out["quality_checks"] is True
    # generated demo-fleet files (4 facilities, 9 zones, 1 Hz for half an hour), read raw and ingested
    assert out["fleet_file_count"] == 4 and out["fleet_file_hours"] == 0.5
    assert out["fleet_file_values"] == 1800 * sum(len(z.sensor_points()) for e in _demo().entries
                                                  for z in e.facility.zones)
    assert out["fleet_file_ratio"] == out["fleet_file_raw_read_s"] / out["fleet_file_ingest_s"]
    assert out["fleet_file_points_per_s"] == out["fleet_file_values"] / out["fleet_file_ingest_s"]
    assert len(out["fleet_file_ratio_runs"]) == 4 and out["fleet_file_ingest_cpu_s"] > 0


def _demo():
    from backend.demo import DEMO_FLEET
    from twin.spec.fleet import load_fleet

    return load_fleet(DEMO_FLEET)


def test_fleet_files_are_generated_once_and_reused(tmp_path):
    from backend.ingest.bench import fleet_files

    first = fleet_files(0.01, cache_root=tmp_path)
    assert [f.name for f in first] == sorted(f"{e.id}.mcap" for e in _demo().entries)
    stamp = [f.stat().st_mtime_ns for f in first]
    again = fleet_files(0.01, cache_root=tmp_path)
    assert again == first and [f.stat().st_mtime_ns for f in again] == stamp
    assert len(list(tmp_path.iterdir())) == 1  # no partial folder left behind
