"""The model registry on a real PostgreSQL server: registration, versions, archived weights,
loading, the training job through the API and the CLI, and the validation errors."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa
import torch
from fastapi.testclient import TestClient
from typer.testing import CliRunner

from backend import models_registry as reg
from backend.api.app import create_app
from backend.archive.store import LocalStore, sha256_file
from backend.errors import NotFound
from backend.model_training import TrainRequest, check_request, train_and_register
from fleet.models.data import fleet_series
from fleet.models.zone_response import TrainConfig, train

DEMO = Path(__file__).resolve().parents[2] / "datasets" / "fleets" / "demo-fleet.toml"
FAST = "demo-nv-flower"  # the demo facility whose twin runs fastest
#: a small training request: 3 h of one facility, the last hour held out
SMALL = dict(fleet=str(DEMO), days=0.125, val_days=1 / 24, epochs=3, facilities=(FAST,))


@pytest.fixture(autouse=True)
def _one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture
def registry(committed_engine, tmp_path, monkeypatch):
    """(engine, archive) with an empty registry, emptied again afterwards; simulated series cached in tmp_path."""
    monkeypatch.setenv("CANOPY_CACHE_DIR", str(tmp_path / "cache"))
    with committed_engine.begin() as c:
        c.execute(sa.text("TRUNCATE model_registry RESTART IDENTITY"))
    yield committed_engine, LocalStore(tmp_path / "archive")
    with committed_engine.begin() as c:
        c.execute(sa.text("TRUNCATE model_registry RESTART IDENTITY"))


@pytest.fixture(scope="module")
def small_model(tmp_path_factory):
    torch.set_num_threads(1)
    data = fleet_series(DEMO, days=0.125, facilities=[FAST], cache=False)
    model, _ = train(data, TrainConfig(epochs=2, seed=5))
    path = tmp_path_factory.mktemp("model") / "zr.bin"
    model.save(path)
    return model, path, data


def test_register_list_versions_hash_and_load(registry, small_model):
    engine, store = registry
    model, path, data = small_model
    a = reg.register(engine, store, kind="zone_response", path=path, seed=5, metrics={"val_error": 0.5},
                     facilities=[FAST], data_start_ns=1, data_end_ns=2)
    b = reg.register(engine, store, kind="zone_response", path=path, seed=5)
    c = reg.register(engine, store, kind="anomaly_autoencoder", path=path)
    assert (a["version"], b["version"], c["version"]) == (1, 2, 1)  # versions per kind
    assert a["metrics"] == {"val_error": 0.5} and a["facilities"] == [FAST] and a["status"] == "ready"
    assert a["code_version"] and (a["git_commit"] is None or len(a["git_commit"]) == 40)
    # the weights hash is the archived file's
    assert sha256_file(store.local_path(a["weights_sha256"]))[0] == a["weights_sha256"] == model.sha256()
    assert a["archive_key"] == f"sha256/{a['weights_sha256'][:2]}/{a['weights_sha256'][2:]}.mcap"
    rows = reg.list_models(engine)
    assert [(r["kind"], r["version"]) for r in rows] == [("anomaly_autoencoder", 1), ("zone_response", 1),
                                                         ("zone_response", 2)]
    assert [r["version"] for r in reg.list_models(engine, kind="zone_response")] == [1, 2]
    assert reg.get_model(engine, "zone_response")["version"] == 2  # latest
    loaded, row = reg.load_model(engine, store, "zone_response", 1)
    x = data[0].flat()[0]
    assert row["version"] == 1 and np.array_equal(loaded.predict(x, FAST), model.predict(x, FAST))
    # a retired version is no longer the latest
    reg.set_status(engine, "zone_response", 2, "retired")
    assert reg.get_model(engine, "zone_response")["version"] == 1
    with pytest.raises(NotFound, match=r"model 'zone_response': no version 9 in the registry"):
        reg.get_model(engine, "zone_response", 9)
    with pytest.raises(NotFound, match="no ready version"):
        reg.get_model(engine, "nothing_here")
    with pytest.raises(reg.BadModelRequest, match=r"kind: expected lowercase letters"):
        reg.register(engine, store, kind="Zone Response", path=path)
    with pytest.raises(reg.BadModelRequest, match=r"path: expected a model file"):
        reg.register(engine, store, kind="zone_response", path=path.parent / "missing.bin")
    with pytest.raises(reg.BadModelRequest, match=r"status: expected one of \['ready', 'retired'\]"):
        reg.set_status(engine, "zone_response", 1, "gone")
    assert len(reg.list_models(engine)) == 3  # rejected requests stored nothing


def test_archived_file_changed_is_refused(registry, small_model):
    engine, store = registry
    _, path, _ = small_model
    row = reg.register(engine, store, kind="zone_response", path=path)
    p = store.local_path(row["weights_sha256"])
    p.chmod(0o644)
    p.write_bytes(p.read_bytes()[:-4] + b"\0\0\0\1")
    from backend.archive.store import ArchiveIntegrityError

    with pytest.raises(ArchiveIntegrityError, match="hashes to"):
        reg.load_model(engine, store, "zone_response")


def test_same_seed_same_registered_weights(registry):
    engine, store = registry
    a = train_and_register(engine, store, TrainRequest(seed=4, **SMALL))
    b = train_and_register(engine, store, TrainRequest(seed=4, **SMALL))
    assert (a["version"], b["version"]) == (1, 2)
    assert a["weights_sha256"] == b["weights_sha256"]
    assert a["metrics"]["val_error"] == b["metrics"]["val_error"]
    assert a["facilities"] == [FAST] and a["seed"] == 4
    assert a["data_end_ns"] - a["data_start_ns"] == int(0.125 * 86_400) * 10**9
    assert set(a["metrics"]["skill"]) == {"d_t_air_c", "d_rh_pct", "d_co2_ppm", "power_w_m2"}


@pytest.mark.parametrize("field,value,message", [
    ("kind", "forest", r"kind: expected one of \['zone_response', 'anomaly_autoencoder'\] \(trainable kinds\), found 'forest'"),
    ("days", 0, r"days: expected a number of days in \(0, 60\], found 0"),
    ("days", 1000, r"days: expected a number of days in \(0, 60\], found 1000"),
    ("val_days", 0.5, r"val_days: expected less than days \(0.125\), found 0.5"),
    ("epochs", 0, r"epochs: expected an integer in \[1, 500\], found 0"),
    ("seed", -1, r"seed: expected an integer in \[0, 2\*\*63\), found -1"),
    ("fleet", "/nonexistent.toml", r"fleet: expected a fleet TOML file, found '/nonexistent.toml'"),
    ("facilities", ("nowhere",), r"facilities: 'nowhere' is not in demo-fleet.toml"),
])
def test_request_validation(field, value, message):
    with pytest.raises(reg.BadModelRequest, match=message):
        check_request(TrainRequest(**{**SMALL, field: value}))


def test_api_training_job_runs_to_completion(registry):
    engine, store = registry
    app = create_app(engine)
    app.state.archive = store
    with TestClient(app) as client:
        body = {**SMALL, "fleet": "demo-fleet", "facilities": [FAST], "seed": 1}
        r = client.post("/api/v1/models/train", json=body)
        assert r.status_code == 202, r.text
        job = r.json()
        assert job["state"] in ("queued", "running") and r.headers["location"] == f"/api/v1/models/jobs/{job['id']}"
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            job = client.get(f"/api/v1/models/jobs/{job['id']}").json()
            if job["state"] not in ("queued", "running"):
                break
            time.sleep(0.2)
        assert job["state"] == "succeeded", job
        assert job["progress"] == 1.0 and job["model"]["version"] == 1
        listed = client.get("/api/v1/models").json()
        assert [(m["kind"], m["version"]) for m in listed] == [("zone_response", 1)]
        one = client.get("/api/v1/models/zone_response/1").json()
        assert one["weights_sha256"] == job["model"]["weights_sha256"]
        assert client.get("/api/v1/models/zone_response/latest").json()["version"] == 1
        # serving: the registered model's predictions equal the loaded file's
        model, _ = reg.load_model(engine, store, "zone_response", 1)
        x = fleet_series(DEMO, days=0.125, facilities=[FAST])[0].flat()[0][:5]
        r = client.post("/api/v1/models/zone_response/latest/predict", json={"facility_id": FAST, "x": x.tolist()})
        assert r.status_code == 200, r.text
        assert r.json()["targets"] == ["d_t_air_c", "d_rh_pct", "d_co2_ppm", "power_w_m2"]
        np.testing.assert_allclose(r.json()["y"], model.predict(x, FAST), rtol=1e-6)
        r = client.post("/api/v1/models/zone_response/1/predict", json={"facility_id": FAST, "x": [[1.0] * 31]})
        assert r.status_code == 422 and "x[0]: expected 32 features" in r.json()["detail"]
        r = client.post("/api/v1/models/zone_response/1/predict", json={"facility_id": "elsewhere", "x": x.tolist()})
        assert r.status_code == 422 and "facility_id: expected one of ['demo-nv-flower']" in r.json()["detail"]
        # errors
        r = client.post("/api/v1/models/train", json={**body, "kind": "forest"})
        assert r.status_code == 422 and "kind: expected one of ['zone_response', 'anomaly_autoencoder']" in r.json()["detail"]
        r = client.post("/api/v1/models/train", json={**body, "days": -2})
        assert r.status_code == 422 and "days: expected a number of days in (0, 60], found -2" in r.json()["detail"]
        r = client.post("/api/v1/models/train", json={**body, "days": "many"})
        assert r.status_code == 422
        r = client.post("/api/v1/models/train", json={**body, "fleet": "/etc/passwd"})
        assert r.status_code == 422 and "fleet: expected one of ['demo-fleet', 'paper-fleet']" in r.json()["detail"]
        r = client.get("/api/v1/models/zone_response/7")
        assert r.status_code == 404 and "no version 7" in r.json()["detail"]
        r = client.get("/api/v1/models/zone_response/seven")
        assert r.status_code == 422 and "version: expected an integer >= 1 or 'latest'" in r.json()["detail"]
        r = client.get("/api/v1/models/jobs/0123")
        assert r.status_code == 404 and "no such job" in r.json()["detail"]
        assert len(client.get("/api/v1/models").json()) == 1  # rejected requests registered nothing


def test_cli_train_and_models(registry, db_url, tmp_path, monkeypatch, request):
    engine, _ = registry
    from backend.cli_fleet import app

    monkeypatch.setenv("DATABASE_URL", db_url)
    monkeypatch.setenv("CANOPY_ARCHIVE_DIR", str(tmp_path / "cli-archive"))
    from backend.config import get_settings

    get_settings.cache_clear()  # the process-wide settings were read before these variables were set
    request.addfinalizer(get_settings.cache_clear)
    runner = CliRunner()
    args = ["train", "--fleet", str(DEMO), "--days", "0.125", "--val-days", str(1 / 24), "--epochs", "2",
            "--facility", FAST, "--seed", "9", "--json"]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    row = json.loads(r.stdout.strip().splitlines()[-1])
    assert row["kind"] == "zone_response" and row["version"] == 1 and row["seed"] == 9
    assert (tmp_path / "cli-archive" / row["archive_key"]).is_file()
    r = runner.invoke(app, ["models", "--json"])
    assert r.exit_code == 0, r.output
    assert [m["weights_sha256"] for m in json.loads(r.stdout)["models"]] == [row["weights_sha256"]]
    r = runner.invoke(app, ["models"])
    assert r.exit_code == 0 and "zone_response" in r.stdout
    r = runner.invoke(app, ["train", "--kind", "forest"])
    assert r.exit_code == 2 and "kind: expected one of ['zone_response', 'anomaly_autoencoder']" in r.output
    r = runner.invoke(app, ["train", "--days", "0"])
    assert r.exit_code == 2 and "days: expected a number of days in (0, 60], found 0" in r.output
    assert len(reg.list_models(engine)) == 1
    # the fleet commands of fleet.cli are still there
    assert runner.invoke(app, ["list", "--fleet", str(DEMO), "--json"]).exit_code == 0
