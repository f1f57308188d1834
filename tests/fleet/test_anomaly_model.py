"""The fleet autoencoder: deterministic from its seed, saved and loaded whole, scoring zones of
different point counts, with a missing point and with gaps; environmental detections from it."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from fleet.anomaly.detect import detect_environmental
from fleet.anomaly.features import FEATURES, feature_matrix, fit_norm
from fleet.anomaly.model import FleetAutoencoder, calibrate_threshold, train_fleet_autoencoder
from fleet.anomaly.types import ZoneMinutes


@pytest.fixture(scope="module")
def model(vertical):
    return train_fleet_autoencoder(list(vertical.baseline.values()), seed=3, epochs=2)


def test_training_is_deterministic_from_the_seed(vertical, model):
    again = train_fleet_autoencoder(list(vertical.baseline.values()), seed=3, epochs=2)
    for (k, a), (_, b) in zip(model.net.state_dict().items(), again.net.state_dict().items()):
        assert torch.equal(a, b), k
    assert again.threshold == model.threshold
    other = train_fleet_autoencoder(list(vertical.baseline.values()), seed=4, epochs=2)
    assert not torch.equal(other.net.state_dict()["enc.0.weight"], model.net.state_dict()["enc.0.weight"])


def test_save_and_load_give_the_same_scores(vertical, model, tmp_path):
    z = vertical.faulty_eval[0]
    p = tmp_path / "ae.pt"
    model.save(p)
    back = FleetAutoencoder.load(p)
    assert back.facilities == model.facilities and back.threshold == model.threshold
    np.testing.assert_array_equal(back.score(z)[0], model.score(z)[0])
    buf = io.BytesIO(model.to_bytes())
    assert FleetAutoencoder.load(buf).threshold == model.threshold
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a model")
    with pytest.raises(ValueError, match="not a Canopy fleet autoencoder"):
        FleetAutoencoder.load(bad)


def test_threshold_meets_its_false_alarm_target_on_the_held_out_data(model):
    assert np.isfinite(model.threshold) and model.threshold > 0
    assert model.meta["holdout_minutes"] > 0
    # the calibration: the lowest threshold whose events stay within the rate
    rng = np.random.default_rng(0)
    s = [rng.gamma(2.0, 1.0, 30 * 1440)]  # one zone-month of scores
    t = calibrate_threshold(s, target=2.0)
    from fleet.anomaly.model import alarm_runs

    assert len(alarm_runs(s[0] > t)) <= 2
    assert len(alarm_runs(s[0] > np.quantile(s[0], 0.999))) > 2  # a lower one would not
    assert t < s[0].max()


def test_zones_of_different_point_counts_share_one_layout(vertical):
    by = {z.zone_id: z for z in vertical.faulty_eval}
    assert len(by["propagation"].points) != len(by["grow-a"].points)
    for z in by.values():
        x, m = feature_matrix(z, fit_norm(z))
        assert x.shape == (z.t_ns.size, len(FEATURES)) and m.shape == x.shape
    # propagation has no leaf temperature: masked out, not zero-filled as data
    x, m = feature_matrix(by["propagation"], fit_norm(by["propagation"]))
    assert m[:, FEATURES.index("leaf_t")].sum() == 0


def test_scores_degrade_gracefully_with_a_missing_point_and_gaps(vertical, model):
    z = next(z for z in vertical.faulty_eval if z.zone_id == "grow-a")
    s_full, _, _ = model.score(z)
    vals = z.values.copy()
    vals[:, [i for i, p in enumerate(z.points) if p.quantity == "leaf_t"]] = np.nan  # a point missing
    vals[100:160] = np.nan  # a one-hour gap of the whole zone
    vals[400:700, 0] = np.nan  # one sensor silent for 5 h
    gz = ZoneMinutes(z.facility_id, z.zone_id, z.t_ns, vals, z.points, z.context)
    s, err, m = model.score(gz)
    assert np.all(np.isnan(s[100:160]))  # nothing to score in the gap
    ok = np.r_[0:100, 160:s.size]
    assert np.all(np.isfinite(s[ok]))
    assert np.all(m[:, FEATURES.index("leaf_t")] == 0)
    # the rest of the zone scores much as before
    assert np.nanmedian(s[ok]) < 3 * np.nanmedian(s_full) + 1e-6
    # a facility the model never saw scores with the fleet's "unknown" embedding
    new = ZoneMinutes("new-site", z.zone_id, z.t_ns, z.values, z.points, z.context)
    assert model.facility_index("new-site") == 0
    assert np.all(np.isfinite(model.score(new)[0]))


def test_environmental_detections_name_the_top_points(vertical, model):
    z = next(z for z in vertical.faulty_eval if z.zone_id == "grow-b")
    for d in detect_environmental(z, model, baseline=vertical.baseline["grow-b"]):
        assert d.category == "environmental" and d.score > d.threshold
        assert d.top_points and all(p in {q.name for q in z.points} for p, _ in d.top_points)


def test_training_refuses_zones_too_short_and_empty_input(vertical):
    z = vertical.faulty_eval[0]
    short = ZoneMinutes(z.facility_id, z.zone_id, z.t_ns[:50], z.values[:50], z.points,
                        {k: v[:50] for k, v in z.context.items()})
    with pytest.raises(ValueError, match="minutes"):
        train_fleet_autoencoder([short])
    with pytest.raises(ValueError):
        train_fleet_autoencoder([])
