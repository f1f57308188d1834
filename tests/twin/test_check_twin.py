"""check_twin over every shipped facility (Gymnasium-style environment checker)."""

from __future__ import annotations

import numpy as np
import pytest

from backend.demo import shipped_facilities
from twin.sim.check import check_twin
from twin.spec import load_facility


@pytest.mark.parametrize("path", shipped_facilities(), ids=lambda p: p.stem)
def test_every_shipped_facility_passes_check_twin(path):
    problems = check_twin(load_facility(path), hours=2.0)
    assert problems == [], "\n".join(f"{p.check}: {p.message}" for p in problems)


def test_check_twin_detects_a_broken_budget(monkeypatch):
    """The checker can fail: drop one flow from the heat budget and it must complain."""
    from twin.physics import zone

    original = zone.SimResult.heat_budget

    def broken(self):
        b = original(self)
        b["residual_j"] = b["residual_j"] + 0.01 * b["throughput_j"]
        return b

    monkeypatch.setattr(zone.SimResult, "heat_budget", broken)
    path = next(p for p in shipped_facilities() if p.stem == "small-indoor-farm")
    problems = check_twin(load_facility(path), hours=1.0)
    assert [p.check for p in problems] == ["conservation"]
    assert "heat budget" in problems[0].message
