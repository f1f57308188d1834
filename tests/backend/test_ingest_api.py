"""Upload route and ``canopy ingest`` against a real PostgreSQL server."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from backend.api.app import create_app
from backend.archive import LocalStore
from backend.db.models import Facility
from backend.db.models_ingest import INGEST_TABLES
from backend.ingest import synth

T0 = 1_780_000_000 * 10**9
FAC = "gh-1"
SPEC = synth.spec_toml({"bay-1": (500.0, 2500.0), "bay-2": (250.0, 1000.0)})


@pytest.fixture
def store(tmp_path) -> LocalStore:
    return LocalStore(tmp_path / "archive")


@pytest.fixture
def client(committed_engine, store):
    with Session(committed_engine) as s:
        s.add(Facility(id=FAC, name="Glass greenhouse", kind="greenhouse", latitude_deg=41.9, longitude_deg=-87.6,
                       elevation_m=180.0, timezone="America/Chicago", climate_zone="continental"))
        s.commit()
    app = create_app(committed_engine)
    app.state.archive = store
    with TestClient(app) as c:
        yield c


def _file(tmp_path: Path, name="a.mcap", **kw) -> Path:
    args = dict(facility_id=FAC, zones={"bay-1": 4}, t0_ns=T0, n_samples=1200, spec=SPEC, seed=2)
    args.update(kw)
    p = tmp_path / name
    synth.write_file(p, **args)
    return p


def _state(engine, store: LocalStore) -> dict:
    import sqlalchemy as sa

    with engine.connect() as conn:
        counts = {t: conn.execute(sa.text(f"SELECT count(*) FROM {t}")).scalar()
                  for t in (*INGEST_TABLES, "zones", "points")}
    return {"counts": counts, "files": sorted(p.relative_to(store.root).as_posix()
                                              for p in store.root.rglob("*") if p.is_file())}


def _chunks(data: bytes, size: int = 64 * 1024):
    for i in range(0, len(data), size):
        yield data[i:i + size]


def test_upload_new_then_duplicate(client, committed_engine, store, tmp_path):
    data = _file(tmp_path).read_bytes()
    r = client.post("/api/v1/ingest/mcap", params={"name": "a.mcap"}, content=_chunks(data),
                    headers={"content-type": "application/octet-stream"})
    assert r.status_code == 201, r.text
    body = r.json()
    assert (body["status"], body["kind"], body["facility_id"], body["message_count"]) == ("ingested", "canopy", FAC, 1200)
    assert body["size_bytes"] == len(data) and store.exists(body["sha256"])
    before = _state(committed_engine, store)
    r2 = client.post("/api/v1/ingest/mcap", content=data)
    assert r2.status_code == 200 and r2.json()["status"] == "already_ingested"
    assert "already ingested" in r2.json()["message"]
    assert _state(committed_engine, store) == before
    obj = client.get(f"/api/v1/archive/objects/{body['sha256']}").json()
    assert obj["original_name"] == "a.mcap" and obj["source"] == "upload"
    assert [c["topic"] for c in obj["channels"]] == ["/faults", "/gh-1/bay-1/telemetry"]
    assert client.get(f"/api/v1/archive/objects/{'0' * 64}").status_code == 404


@pytest.mark.parametrize("case, status, error, pattern", [
    ("empty", 400, "EmptyFile", r"file is empty \(0 bytes\)"),
    ("truncated", 400, "TruncatedFile", r"record length \d+ expects bytes up to \d+, file ends at byte"),
    ("corrupt", 400, "CorruptFile", r"Chunk record #\d+ at byte offset \d+: Chunk CRC check failed"),
    ("facility", 422, "UnknownFacility", r"facility 'nowhere' is not in the catalogue"),
    ("future", 422, "ClockSkew", r"after the server clock"),
])
def test_bad_uploads_get_4xx_and_change_nothing(client, committed_engine, store, tmp_path, case, status, error, pattern):
    import re
    import time

    client.post("/api/v1/ingest/mcap", content=_file(tmp_path, "seed.mcap").read_bytes())  # something stored
    before = _state(committed_engine, store)
    if case == "empty":
        data = b""
    elif case == "truncated":
        data = _file(tmp_path, t0_ns=T0 + 10**13).read_bytes()
        data = data[: len(data) // 2]
    elif case == "corrupt":
        raw = bytearray(_file(tmp_path, t0_ns=T0 + 10**13, compression="none").read_bytes())
        raw[len(raw) // 3] ^= 0xFF
        data = bytes(raw)
    elif case == "facility":
        data = _file(tmp_path, facility_id="nowhere").read_bytes()
    else:
        data = _file(tmp_path, t0_ns=time.time_ns() + 86_400 * 10**9, n_samples=10).read_bytes()
    r = client.post("/api/v1/ingest/mcap", content=data)
    assert r.status_code == status, r.text
    assert r.json()["error"] == error and re.search(pattern, r.json()["detail"]), r.json()
    assert _state(committed_engine, store) == before
    assert list(store.tmp_dir.iterdir()) == []


def test_catalogue_conflict_is_409(client, committed_engine, store, tmp_path):
    import numpy as np

    client.post("/api/v1/ingest/mcap", content=_file(tmp_path, "seed.mcap").read_bytes())
    from twin.telemetry.schema import PointInfo
    from twin.telemetry.writer import TelemetryWriter

    p = tmp_path / "conflict.mcap"
    with TelemetryWriter(p, facility_id=FAC, fleet="", seed=0, generator_version="t", spec_toml=SPEC) as w:
        w.add_zone("bay-1", [PointInfo(index=0, name=synth.catalogue(1)[0].name, quantity="air_temperature", unit="K")])
        w.write("bay-1", T0 + 10**13, np.array([293.0]))
    before = _state(committed_engine, store)
    r = client.post("/api/v1/ingest/mcap", content=p.read_bytes())
    assert r.status_code == 409 and r.json()["error"] == "CatalogueConflict"
    assert "expected index/unit/quantity 0/'degC'/'air_temperature' (registered), found 0/'K'" in r.json()["detail"]
    assert _state(committed_engine, store) == before


def test_openapi_documents_the_routes(client):
    spec = client.get("/openapi.json").json()
    paths = spec["paths"]
    assert {"/api/v1/ingest/mcap", "/api/v1/telemetry", "/api/v1/zones/{zone_id}/coverage",
            "/api/v1/archive/objects/{sha256}", "/api/v1/facilities/{facility_id}/coverage",
            "/api/v1/zones/{zone_id}/events", "/api/v1/facilities/{facility_id}/runs"} <= set(paths)
    post = paths["/api/v1/ingest/mcap"]["post"]
    assert "application/octet-stream" in post["requestBody"]["content"]
    assert {"200", "201", "400", "409", "422"} <= set(post["responses"])
    params = {p["name"] for p in paths["/api/v1/telemetry"]["get"]["parameters"]}
    assert params == {"point", "start", "end", "resolution", "format", "run"}


def test_cli_ingests_a_folder_with_one_line_per_file(committed_engine, db_url, tmp_path, monkeypatch):
    from backend.cli import app
    from backend.config import get_settings

    with Session(committed_engine) as s:
        s.add(Facility(id=FAC, name="G", kind="greenhouse", latitude_deg=0.0, longitude_deg=0.0, elevation_m=0.0,
                       timezone="UTC", climate_zone="x"))
        s.commit()
    src = tmp_path / "in"
    (src / "sub").mkdir(parents=True)
    good = _file(src, "good.mcap")
    (src / "sub" / "copy.mcap").write_bytes(good.read_bytes())
    (src / "sub" / "bad.mcap").write_bytes(good.read_bytes()[:1000])
    monkeypatch.setenv("DATABASE_URL", db_url)
    monkeypatch.setenv("CANOPY_HOME", str(tmp_path / "home"))
    get_settings.cache_clear()
    try:
        r = CliRunner().invoke(app, ["ingest", str(src), "--archive", str(tmp_path / "arch")])
    finally:
        get_settings.cache_clear()
    out = r.output
    assert r.exit_code == 2, out
    assert "ok " in out and "good.mcap" in out and "ingested: canopy gh-1, 1200 messages" in out
    assert "dup " in out and "copy.mcap" in out and "already ingested" in out
    assert "rejected" in out and "bad.mcap: TruncatedFile:" in out
    assert "2 of 3 files ingested or already present, 1 rejected" in out
    assert len(list(LocalStore(tmp_path / "arch").keys())) == 1
