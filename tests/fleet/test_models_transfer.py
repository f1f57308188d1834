"""The transfer benchmark: its fields agree with its own curves and its stated target rule."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from fleet.models.transfer import run_transfer_benchmark
from twin.errors import SpecError

DEMO = Path(__file__).resolve().parents[2] / "datasets" / "fleets" / "demo-fleet.toml"
FAST = ["demo-fl-lettuce", "demo-nv-flower"]


@pytest.fixture(scope="module")
def result():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return run_transfer_benchmark(fleet_path=DEMO, facilities=FAST, holdout=["demo-nv-flower"], fleet_days=1.0,
                                      few_days=0.5, val_days=0.5, fleet_epochs=6, max_epochs=8, seed=2, cache=False)
    finally:
        torch.set_num_threads(old)


def _first(curve, target):
    return next((i for i, v in enumerate(curve) if v <= target), None)


def test_fields_follow_the_curves_and_the_rule(result):
    assert result["facilities"] == 2 and result["held_out"] == 1
    (row,) = result["per_facility"]
    assert row["facility"] == "demo-nv-flower"
    s, f = row["scratch_curve"], row["finetune_curve"]
    assert len(s) == len(f) == 9  # epoch 0 .. max_epochs
    assert row["scratch_best_val_error"] == min(s[1:])
    assert row["target_val_error"] == pytest.approx(1.1 * row["scratch_best_val_error"])
    target = row["target_val_error"]
    assert row["scratch_epochs"] == _first(s, target) and row["scratch_epochs"] >= 1  # scratch reaches its own target
    assert row["scratch_wall_s"] == row["scratch_wall_curve_s"][row["scratch_epochs"]] > 0
    assert row["zero_shot_val_error"] == f[0]
    fe = row["finetune_epochs"]
    assert fe == _first(f, target)
    if fe is None:
        assert row["transfer_speedup"] is None and result["transfer_speedup"] == 0.0
        assert result["paper_claim_holds"] is False
    else:
        assert row["transfer_speedup"] == pytest.approx(row["scratch_epochs"] / max(fe, 1))
        assert result["transfer_speedup"] == pytest.approx(row["transfer_speedup"])
        ft_wall = row["finetune_wall_curve_s"][fe]
        assert row["finetune_wall_s"] == ft_wall and (fe > 0 or ft_wall == 0.0)
        assert row["time_reduction"] == pytest.approx(1 - ft_wall / row["scratch_wall_s"])
    assert 0 < result["fleet_val_error"] < 1.5
    assert set(result["fleet_val_skill"]) == {"d_t_air_c", "d_rh_pct", "d_co2_ppm", "power_w_m2"}
    assert "1.1 x the best validation error" in result["target_rule"]


def test_bad_arguments_are_named():
    with pytest.raises(SpecError, match=r"few_days: expected a number of days > 0, found 0"):
        run_transfer_benchmark(fleet_path=DEMO, few_days=0)
    with pytest.raises(SpecError, match=r"target_factor: expected >= 1, found 0.5"):
        run_transfer_benchmark(fleet_path=DEMO, target_factor=0.5)
    with pytest.raises(SpecError, match=r"holdout: facility 'x' is not in the fleet"):
        run_transfer_benchmark(fleet_path=DEMO, facilities=FAST, holdout=["x"], fleet_days=0.1, few_days=0.05,
                               val_days=0.05, cache=False)
