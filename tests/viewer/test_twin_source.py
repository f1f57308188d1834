"""Frames from a twin run: the zone aggregates are the points' means (sums for power), VPD and its
target are derived, sensor flags come through."""

from __future__ import annotations

import numpy as np
import pytest

from twin.errors import SpecError
from twin.psychro import vpd_air_kpa
from viewer.app import load_facility_spec
from viewer.twin_source import aggregate, frames_from_twin

START_S = 1_750_032_000.0  # 2025-06-16 00:00 UTC


def test_aggregate_means_sums_and_ors():
    v = np.array([[20.0, 22.0, np.nan, 100.0, 50.0]])
    q = np.array([[0, 2, 1, 0, 8]], dtype=np.uint8)
    groups = {"air_t": np.array([0, 1, 2]), "power": np.array([3, 4])}
    vals, qual = aggregate(v, q, groups)
    assert vals["air_t"][0] == pytest.approx(21.0)  # NaN point left out
    assert vals["power"][0] == pytest.approx(150.0)
    assert qual["air_t"][0] == 3 and qual["power"][0] == 8
    allnan, _ = aggregate(np.array([[np.nan, np.nan]]), None, {"co2": np.array([0, 1])})
    assert np.isnan(allnan["co2"][0])


@pytest.mark.slow  # ~6 s alone, mostly importing the twin's physics stack
def test_frames_from_twin_small_farm():
    fac = load_facility_spec("small-indoor-farm")
    fr = frames_from_twin(fac, days=0.02, start_s=START_S, period_s=60.0)
    assert fr.zone_ids == [z.id for z in fac.zones]
    assert fr.n == 29 and (np.diff(fr.t_ns) == 60 * 10**9).all() and fr.t_ns[0] == int(START_S) * 10**9
    for q in ("air_t", "air_rh", "co2", "power", "vpd"):
        assert fr.values[q].shape == (fr.n, 3)
        assert np.isfinite(fr.values[q]).mean() > 0.9, q
    z = fac.zones[1]
    t_pts = [p.point for p in z.sensor_points() if p.quantity == "air_t"]
    mean = np.nanmean(np.stack([fr.points[(z.id, p)] for p in t_pts]), axis=0)
    np.testing.assert_allclose(fr.values["air_t"][:, 1], mean)
    np.testing.assert_allclose(fr.values["vpd"], vpd_air_kpa(fr.values["air_t"], fr.values["air_rh"], check=False))
    assert np.isfinite(fr.vpd_target_kpa).all() and ((fr.vpd_target_kpa >= 0.2) & (fr.vpd_target_kpa <= 3.0)).all()
    assert fr.units["vpd"] == "kPa" and fr.units["air_t"] == "degC"
    assert set(fr.quality) >= {"air_t", "co2"}
    with pytest.raises(SpecError, match=r"twin_days: expected in \(0, 30\] day, found 0"):
        frames_from_twin(fac, days=0)
    with pytest.raises(SpecError, match="period_s: expected a multiple of 10 s"):
        frames_from_twin(fac, days=0.01, period_s=15)
