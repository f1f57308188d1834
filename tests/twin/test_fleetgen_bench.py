"""``canopy bench fleet`` reports the full-fleet day figure only when it ran the full fleet for one day."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleet.bench import run_benchmark

DEMO = Path(__file__).resolve().parents[2] / "datasets" / "fleets" / "demo-fleet.toml"


def test_subset_is_said_and_not_extrapolated():
    fig = run_benchmark(days=0.002, facilities=1, workers=1, edge_seconds=0, fleet_path=DEMO)
    assert fig["paper_fleet_day_wall_s"] is None
    assert fig["note"].startswith("SUBSET/OTHER LENGTH: 1 of 4 facilities")
    assert fig["facilities_run"] == 1 and fig["point_samples"] == 60 * 173
    assert fig["points_per_s"] == pytest.approx(fig["point_samples"] / fig["wall_s"])
    assert 0.5 < fig["bytes_per_point"] < 8.0  # float32 values, compressed; plus catalogue/summary overhead
    assert fig["live_agents_cpu_cores"] is None


@pytest.mark.slow
def test_whole_fleet_for_one_day_is_reported(tmp_path):
    one = tmp_path / "one.toml"
    spec = (DEMO.parent.parent / "facilities" / "small-indoor-farm.toml").resolve()
    one.write_text(f'name = "one"\nseed = 1\nstart_utc = "2025-06-01T00:00:00Z"\n[[facilities]]\nid = "solo"\n'
                   f'spec = "{spec}"\ncrop = "lettuce"\n')
    fig = run_benchmark(days=1.0, facilities=0, workers=1, edge_seconds=0, fleet_path=one)
    assert fig["paper_fleet_day_wall_s"] == fig["wall_s"] > 0
    assert fig["point_samples"] == 60 * 86_400
