"""The shared zone-response model: its data, training against persistence, determinism, embedding, file format."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from fleet.models.data import FEATURE_NAMES, TARGET_NAMES, fleet_series, persistence
from fleet.models.zone_response import ModelFileError, TrainConfig, ZoneResponseModel, evaluate, train
from twin.errors import SpecError

DEMO = Path(__file__).resolve().parents[2] / "datasets" / "fleets" / "demo-fleet.toml"
#: the two demo facilities whose twins run fastest (no MuJoCo scene)
FAST = ["demo-fl-lettuce", "demo-nv-flower"]


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="module")
def series():
    return fleet_series(DEMO, days=2.0, facilities=FAST, cache=False)


def test_series_shapes_and_targets_follow_the_state(series):
    for s in series:
        nz = len(s.zone_ids)
        assert s.x.shape == (nz, 576, len(FEATURE_NAMES)) and s.y.shape == (nz, 576, len(TARGET_NAMES))
        assert np.all(np.diff(s.t_s) == 300.0)
        # the state change target is the next step's state minus this one's
        np.testing.assert_allclose(s.y[:, :-1, :3], s.x[:, 1:, :3] - s.x[:, :-1, :3], atol=1e-3)
        # the power target over [t_k, t_k+1) is the next step's "previous step" power summed over classes
        p0 = FEATURE_NAMES.index("p_heating_w_m2")
        np.testing.assert_allclose(s.y[:, :-1, 3], s.x[:, 1:, p0:p0 + 7].sum(-1), rtol=1e-4, atol=1e-3)
        # persistence predicts no change and the last power
        pb = persistence(s.x)
        assert np.all(pb[..., :3] == 0) and np.allclose(pb[..., 3], s.x[..., p0:p0 + 7].sum(-1))
        # lights follow the recipe: some steps on, some off
        a_light = s.x[..., FEATURE_NAMES.index("a_light")]
        assert a_light.max() > 0.3 and a_light.min() < 0.05


def test_trained_model_beats_persistence_on_held_out_day(series):
    tr = [s.days(0, 1.5) for s in series]
    va = [s.days(1.5, 2) for s in series]
    # 60 epochs: at 25 the CO2-change skill varied 0.70-1.07 over seeds 3-5 once the controllers
    # kept their bands inside the recipe bounds (under-trained); at 60 it is 0.69-0.88 over seeds 3-8
    model, rec = train(tr, TrainConfig(epochs=60, seed=3))
    assert rec["epochs"] == 60 and rec["loss"][-1] < rec["loss"][0]
    ev = evaluate(model, va)
    for k in TARGET_NAMES:
        assert ev["skill"][k] < 1.0, (k, ev)  # every target better than the naive baseline
    assert ev["val_error"] < 0.9
    untrained = ZoneResponseModel.new(tr, TrainConfig(seed=3))
    assert evaluate(untrained, va)["val_error"] > ev["val_error"]


def test_same_seed_same_weights_hash(series):
    tr = [s.days(0, 1) for s in series]
    a, _ = train(tr, TrainConfig(epochs=3, seed=11))
    b, _ = train(tr, TrainConfig(epochs=3, seed=11))
    c, _ = train(tr, TrainConfig(epochs=3, seed=12))
    assert a.sha256() == b.sha256()
    assert a.sha256() != c.sha256()


def test_per_facility_embedding_shape_and_new_row(series):
    model = ZoneResponseModel.new(series, TrainConfig(emb_dim=5, seed=0))
    w = model.net.emb.weight
    assert tuple(w.shape) == (2, 5)
    assert model.facility_ids == FAST
    i = model.net.add_facility()
    assert i == 2 and tuple(model.net.emb.weight.shape) == (3, 5)
    torch.testing.assert_close(model.net.emb.weight[2], w.mean(0))
    # the embedding matters: the same features give different predictions per facility
    model.facility_ids.append("new")
    x = series[0].flat()[0][:50]
    model.net.emb.weight.data[2] += 1.0
    assert not np.allclose(model.predict(x, FAST[0]), model.predict(x, "new"))
    with pytest.raises(SpecError, match="not a facility of this model"):
        model.predict(x, "elsewhere")


def test_file_round_trip_and_damaged_files(series, tmp_path):
    model, _ = train([s.days(0, 1) for s in series], TrainConfig(epochs=2, seed=1))
    p = tmp_path / "m.bin"
    sha = model.save(p)
    back = ZoneResponseModel.load(p)
    assert back.sha256() == sha
    x = series[1].flat()[0]
    assert np.array_equal(back.predict(x, FAST[1]), model.predict(x, FAST[1]))
    data = p.read_bytes()
    with pytest.raises(ModelFileError, match="magic"):
        ZoneResponseModel.from_bytes(b"XXXXXXXX" + data[8:])
    with pytest.raises(ModelFileError, match="truncated"):
        ZoneResponseModel.from_bytes(data[:-7])
    with pytest.raises(ModelFileError, match="bytes after"):
        ZoneResponseModel.from_bytes(data + b"\0\0\0\0")


def test_residual_model_adds_the_twin_prediction(series):
    tr = [s.days(0, 1) for s in series]
    with pytest.raises(SpecError, match="twin's prediction"):
        train(tr, TrainConfig(epochs=1), residual=True)
    for s in tr:
        s.base = persistence(s.x)  # a stand-in base predictor with the twin prediction's shape
    model, _ = train(tr, TrainConfig(epochs=2, seed=0), residual=True)
    x = tr[0].flat()[0][:20]
    b1 = np.zeros((20, 4), np.float32)
    b2 = np.ones((20, 4), np.float32) * 2.5
    np.testing.assert_allclose(model.predict(x, FAST[0], base=b2) - model.predict(x, FAST[0], base=b1), b2, atol=1e-5)
    with pytest.raises(SpecError, match="base"):
        model.predict(x, FAST[0])
    back = ZoneResponseModel.from_bytes(model.to_bytes())
    assert back.residual


def test_input_errors():
    with pytest.raises(SpecError, match=r"days: expected a number > 0, found -1"):
        fleet_series(DEMO, days=-1, facilities=FAST[:1], cache=False)
    with pytest.raises(SpecError, match=r"facility 'nowhere' is not in the fleet; expected one of \['demo-oh-vertical'"):
        fleet_series(DEMO, days=1, facilities=["nowhere"])
    with pytest.raises(SpecError, match=r"epochs: expected an integer >= 0, found -2"):
        TrainConfig(epochs=-2)
    with pytest.raises(SpecError, match=r"lr: expected > 0"):
        TrainConfig(lr=0)
