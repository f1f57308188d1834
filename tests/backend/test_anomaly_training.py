"""The fleet autoencoder on the product path: trained on stored 1-minute rollups, registered, and
picked up by detection as the default model, with the stored days before the window as baseline
(real PostgreSQL, a generated facility file at 60 s polling through the real ingest)."""

from __future__ import annotations

from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa
import torch
from sqlalchemy.orm import Session

from backend.anomaly import service
from backend.archive import LocalStore
from backend.catalog import register_facility
from backend.ingest import ingest_file
from backend.model_training import TrainRequest, check_request, train_and_register
from backend.models_registry import BadModelRequest, list_models, load_model
from twin.fleetgen.generate import generate_facility
from twin.spec.fleet import load_fleet

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "datasets" / "fleets" / "demo-fleet.toml"
FID = "demo-oh-vertical"
NS_DAY = 86_400 * 10**9


@pytest.fixture(scope="module")
def mcap(tmp_path_factory) -> Path:
    entry = load_fleet(DEMO).entry(FID)
    return generate_facility(entry, days=2, out_dir=tmp_path_factory.mktemp("fleet"), sample_period_s=60)


@pytest.fixture
def own_engine(new_database):
    """A database of its own: the June 2025 partitions this ingest creates must not show in the
    session database that other ingest tests inspect."""
    from backend.db import migrate
    from backend.db.engine import make_engine

    eng = make_engine(new_database())
    migrate.upgrade(eng)
    yield eng
    eng.dispose()


@pytest.fixture
def stored(own_engine, mcap, tmp_path, monkeypatch):
    import hashlib

    from backend.config import get_settings

    committed_engine = own_engine

    monkeypatch.setenv("CANOPY_ARCHIVE_DIR", str(tmp_path / "archive"))
    get_settings.cache_clear()
    entry = load_fleet(DEMO).entry(FID)
    with Session(committed_engine) as s:
        register_facility(s, entry.facility, spec_sha256=hashlib.sha256(entry.spec_toml).hexdigest(), replace=True)
        s.commit()
    store = LocalStore(tmp_path / "archive")
    assert ingest_file(mcap, engine=committed_engine, store=store).status == "ingested"
    yield committed_engine, store, entry
    get_settings.cache_clear()


def test_autoencoder_trains_on_stored_rollups_registers_and_is_the_default_for_detection(stored):
    torch.set_num_threads(1)
    engine, store, entry = stored
    t0 = int(entry.start_utc.timestamp()) * 10**9
    req = TrainRequest(kind="anomaly_autoencoder", days=1.5, epochs=1, seed=3, end_ns=t0 + int(1.5 * NS_DAY))
    row = train_and_register(engine, store, req)
    assert (row["kind"], row["version"], row["facilities"]) == ("anomaly_autoencoder", 1, [FID])
    assert (row["data_start_ns"], row["data_end_ns"]) == (t0, t0 + int(1.5 * NS_DAY))
    assert row["metrics"]["zones"] == len(entry.facility.zones) and row["metrics"]["threshold"] > 0
    assert row["metrics"]["zone_minutes"] == len(entry.facility.zones) * int(1.5 * 1440)
    again = train_and_register(engine, store, req)  # same rollups, seed and epochs: same weights
    assert again["version"] == 2 and again["weights_sha256"] == row["weights_sha256"]
    other = train_and_register(engine, store, TrainRequest(kind="anomaly_autoencoder", days=1.5, epochs=1, seed=4,
                                                           end_ns=req.end_ns))
    assert other["weights_sha256"] != row["weights_sha256"]
    model, got = load_model(engine, store, "anomaly_autoencoder")
    assert got["version"] == 3 and model.facilities == [FID]
    assert [r["version"] for r in list_models(engine, kind="anomaly_autoencoder")] == [1, 2, 3]

    # detection on the last half day: the latest registered model and the stored day and a half before as baseline
    seen = {}
    import fleet.anomaly.detect as det

    real = det.detect_facility

    def spy(zones, model=None, baseline=None):
        seen["model"], seen["baseline"] = model, baseline
        return real(zones, model, baseline)

    det.detect_facility = spy
    try:
        res = service.detect_and_store(engine, FID, req.end_ns, t0 + 2 * NS_DAY)
    finally:
        det.detect_facility = real
    assert seen["model"].facilities == [FID] and seen["model"].threshold == model.threshold
    assert sorted(seen["baseline"]) == sorted(z.id for z in entry.facility.zones)
    b = next(iter(seen["baseline"].values()))
    assert int(b.t_ns[0]) == req.end_ns - 14 * NS_DAY and int(b.t_ns[-1]) == req.end_ns - 60 * 10**9  # 14 days back
    stored_rows = ~np.all(np.isnan(b.values), axis=1)
    assert not stored_rows[b.t_ns < t0].any() and stored_rows[b.t_ns >= t0].mean() > 0.95  # the data it holds
    assert res["minutes"] == 720 and res["detections"] == len(res["inserted"]) + len(res["extended"]) + res["unchanged"]


def test_training_requests_are_checked(stored):
    engine, store, _ = stored
    with pytest.raises(BadModelRequest, match=r"days: expected at most 31 days of stored baseline"):
        check_request(TrainRequest(kind="anomaly_autoencoder", days=40))
    with pytest.raises(BadModelRequest, match=r"facilities: unknown facility 'atlantis'"):
        train_and_register(engine, store, TrainRequest(kind="anomaly_autoencoder", days=1, facilities=("atlantis",)))
    with pytest.raises(BadModelRequest, match=r"no stored 1-minute rollups in the baseline window"):
        train_and_register(engine, store, TrainRequest(kind="anomaly_autoencoder", days=1, end_ns=10**18))
    assert list_models(engine, kind="anomaly_autoencoder") == []
