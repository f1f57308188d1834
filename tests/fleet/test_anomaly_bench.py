"""``canopy bench anomaly`` as a function: one small run prints one JSON object with the figures."""

from __future__ import annotations

import json
from pathlib import Path

from fleet.anomaly.bench import bench

DEMO = Path(__file__).resolve().parents[2] / "datasets" / "fleets" / "demo-fleet.toml"


def test_bench_prints_the_figures_as_one_json_object(tmp_path, capsys):
    # the transfer part (fleet.models.transfer, tested on its own) is skipped: it simulates 8 paper facilities
    bench(json_=True, days=1.0, facilities=1, eval_days=0.5, epochs=1, threads=1, workers=1,
          cache=str(tmp_path), fleet=str(DEMO), transfer_facilities=0)
    out = json.loads(capsys.readouterr().out)
    for k in ("f1", "precision", "recall", "per_category", "false_alarms_per_zone_month", "drift_delay_h_median",
              "train_wall_s", "score_facility_day_s", "note", "csv_score_wall_s", "csv_event_recall"):
        assert k in out, k
    assert set(out["per_category"]) == {"sensor_drift", "equipment_degradation", "environmental", "irrigation"}
    assert out["facilities"] == 1 and out["zones"] == 3 and out["train_wall_s"] > 0
    assert out["note"].startswith("SUBSET")
    assert out["score_facility_day_s"] > 0 and out["false_alarms_per_zone_month"] >= 0
    # half a scored day is one per-day call: cold (baseline statistics derived), no warm call
    assert out["score_facility_day_cold_s"] > 0 and out["score_facility_day_warm_s"] is None
    assert 0 < out["csv_score_wall_s"] < 120 and out["csv_rows"] == 10_000 and "transfer_speedup" not in out
    # the generated data is cached: a second run generates nothing
    bench(json_=True, days=1.0, facilities=1, eval_days=0.5, epochs=1, threads=1, workers=1,
          cache=str(tmp_path), fleet=str(DEMO), transfer_facilities=0)
    assert json.loads(capsys.readouterr().out)["generated_runs"] == 0
