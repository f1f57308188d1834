"""The HTTP API against a real PostgreSQL server."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session

from backend.api.app import create_app
from backend.db import migrate
from backend.db.engine import make_engine
from backend.db.models import Facility, Point, Zone
from backend.errors import DatabaseNotMigrated


@pytest.fixture
def client(committed_engine):
    with TestClient(create_app(committed_engine)) as c:
        yield c


def _seed(engine) -> int:
    with Session(engine) as s:
        fac = Facility(id="gh-1", name="Glass greenhouse", kind="greenhouse", latitude_deg=41.9,
                       longitude_deg=-87.6, elevation_m=180.0, timezone="America/Chicago", climate_zone="continental")
        zone = Zone(key="bay-1", name="Bay 1", floor_area_m2=500.0, volume_m3=2500.0)
        zone.points = [Point(name="air_t_1", quantity="air_temperature", unit="degC", sensor="aspirated", index=0)]
        fac.zones.append(zone)
        s.add(fac)
        s.commit()
        return zone.id


def test_healthz_reports_database(client):
    r = client.get("/healthz")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ok"
    assert body["database"]["ok"] is True
    assert body["database"]["revision"] == migrate.head_revision()
    assert body["database"]["migrated"] is True


def test_openapi_docs_served(client):
    assert "swagger" in client.get("/docs").text.lower()
    paths = client.get("/openapi.json").json()["paths"]
    assert {"/healthz", "/api/v1/facilities", "/api/v1/facilities/{facility_id}/zones",
            "/api/v1/zones/{zone_id}/points"} <= set(paths)


def test_catalogue_routes(client, committed_engine):
    zone_id = _seed(committed_engine)
    assert [f["id"] for f in client.get("/api/v1/facilities").json()] == ["gh-1"]
    zones = client.get("/api/v1/facilities/gh-1/zones").json()
    assert [(z["key"], z["floor_area_m2"]) for z in zones] == [("bay-1", 500.0)]
    points = client.get(f"/api/v1/zones/{zone_id}/points").json()
    assert [(p["name"], p["unit"], p["index"]) for p in points] == [("air_t_1", "degC", 0)]


def test_unknown_facility_and_zone_are_404_with_the_name(client):
    r = client.get("/api/v1/facilities/atlantis/zones")
    assert r.status_code == 404 and "atlantis" in r.json()["detail"]
    r = client.get("/api/v1/zones/987654/points")
    assert r.status_code == 404 and "987654" in r.json()["detail"]
    assert client.get("/api/v1/zones/not-a-number/points").status_code == 422


def test_app_refuses_unmigrated_database(new_database):
    eng = make_engine(new_database())
    try:
        with pytest.raises(DatabaseNotMigrated, match="canopy db upgrade"):
            create_app(eng)
    finally:
        eng.dispose()


def test_healthz_degraded_when_database_unreachable(tmp_path):
    eng = make_engine(f"postgresql+psycopg://postgres@/canopy?host={tmp_path}")  # no server on this socket
    with TestClient(create_app(eng, check_schema=False)) as c:
        r = c.get("/healthz")
    assert r.status_code == 503
    assert r.json()["status"] == "degraded"
    assert r.json()["database"]["ok"] is False
