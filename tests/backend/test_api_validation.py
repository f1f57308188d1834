"""HTTP validation: ids beyond the integer range, reversed coverage windows,
self-hosted API docs, and form uploads to the raw-bytes endpoint; against a real PostgreSQL server."""

from __future__ import annotations

import re

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session

from backend.api.app import create_app
from backend.archive import LocalStore
from backend.db.models import Facility
from backend.ingest import synth

T0 = 1_780_000_000 * 10**9
FAC = "gh-val"
SPEC = synth.spec_toml({"bay-1": (500.0, 2500.0)})


@pytest.fixture
def store(tmp_path) -> LocalStore:
    return LocalStore(tmp_path / "archive")


@pytest.fixture
def client(committed_engine, store):
    with Session(committed_engine) as s:
        s.add(Facility(id=FAC, name="Validation greenhouse", kind="greenhouse", latitude_deg=41.9,
                       longitude_deg=-87.6, elevation_m=180.0, timezone="America/Chicago", climate_zone="5A"))
        s.commit()
    app = create_app(committed_engine)
    app.state.archive = store
    with TestClient(app, raise_server_exceptions=False) as c:
        yield c


def _upload(client, tmp_path) -> int:
    p = tmp_path / "a.mcap"
    synth.write_file(p, facility_id=FAC, zones={"bay-1": 4}, t0_ns=T0, n_samples=1200, spec=SPEC, seed=3)
    r = client.post("/api/v1/ingest/mcap", params={"name": "a.mcap"}, content=p.read_bytes())
    assert r.status_code == 201, r.text
    return client.get(f"/api/v1/facilities/{FAC}/zones").json()[0]["id"]


HUGE = [2**31, 2**63 - 1, 2**63, 10**30]


@pytest.mark.parametrize("n", HUGE)
@pytest.mark.parametrize("method, template", [
    ("GET", "/api/v1/zones/{n}/points"),
    ("GET", "/api/v1/zones/{n}/coverage"),
    ("GET", "/api/v1/zones/{n}/events"),
    ("GET", "/api/v1/telemetry?point={n}&start=2026-05-28T00:00:00Z&end=2026-05-29T00:00:00Z"),
    ("DELETE", "/api/v1/alarm-rules/{n}"),
    ("GET", "/api/v1/alarms?zone_id={n}"),
])
def test_ids_beyond_the_integer_range_are_client_errors(client, method, template, n):
    r = client.request(method, template.format(n=n))
    assert r.status_code in (200, 404, 422), (r.status_code, r.text)
    if r.status_code == 404:
        assert str(n) in r.json()["detail"]
    if template.startswith("/api/v1/zones/{n}/points") or "/coverage" in template or "point=" in template:
        assert r.status_code == 404  # no row can have such an id: unknown, like any other missing id


def test_reversed_coverage_window_is_422_with_a_message(client, tmp_path):
    zone_id = _upload(client, tmp_path)
    ok = client.get(f"/api/v1/zones/{zone_id}/coverage")
    assert ok.status_code == 200 and ok.json()["covered_fraction"] == pytest.approx(1.0)
    start, end = "2026-05-28T22:00:00Z", "2026-05-28T21:00:00Z"
    for url in (f"/api/v1/zones/{zone_id}/coverage", f"/api/v1/facilities/{FAC}/coverage"):
        r = client.get(url, params={"start": start, "end": end})
        assert r.status_code == 422, r.text
        assert "end: expected a time after start" in r.json()["detail"] and "21:00" in r.json()["detail"]
        r = client.get(url, params={"start": start, "end": start})  # empty window
        assert r.status_code == 422
    # a start after the data with the end left to default (the last covered sample) is reversed too
    r = client.get(f"/api/v1/zones/{zone_id}/coverage", params={"start": "2030-01-01T00:00:00Z"})
    assert r.status_code == 422 and "give both start and end" in r.json()["detail"]
    # a forward window that half-covers the data is not 100 %
    t_mid = (T0 + 600 * 10**9) // 10**9
    r = client.get(f"/api/v1/zones/{zone_id}/coverage",
                   params={"start": _iso(t_mid), "end": _iso(t_mid + 1200)})
    assert r.status_code == 200 and r.json()["covered_fraction"] == pytest.approx(0.5, abs=0.01)


def _iso(t_s: int) -> str:
    from datetime import datetime, timezone

    return datetime.fromtimestamp(t_s, tz=timezone.utc).isoformat()


def test_docs_load_only_local_assets(client):
    r = client.get("/docs")
    assert r.status_code == 200
    html = r.text
    refs = re.findall(r"""(?:src|href)\s*=\s*['"]([^'"]+)['"]""", html)
    assert refs, html
    assert not [u for u in refs if "//" in u], f"remote references in /docs: {refs}"
    assert "cdn" not in html.lower()
    needed = {"/static/swagger-ui/swagger-ui-bundle.js": "javascript", "/static/swagger-ui/swagger-ui.css": "css"}
    assert set(needed) <= set(refs)
    for url in refs:
        a = client.get(url)
        assert a.status_code == 200, url
    for url, kind in needed.items():
        a = client.get(url)
        assert kind in a.headers["content-type"] and len(a.content) > 100_000
    assert b"SwaggerUIBundle" in client.get("/static/swagger-ui/swagger-ui-bundle.js").content
    # the page's script loads the schema from this server too
    assert "'/openapi.json'" in html or '"/openapi.json"' in html
    assert client.get("/openapi.json").status_code == 200
    assert client.get("/redoc").status_code == 404  # it would need a CDN; /docs is the documentation


def test_multipart_upload_to_the_raw_endpoint_says_raw_bytes(client, committed_engine, tmp_path):
    p = tmp_path / "a.mcap"
    synth.write_file(p, facility_id=FAC, zones={"bay-1": 4}, t0_ns=T0, n_samples=60, spec=SPEC, seed=4)
    r = client.post("/api/v1/ingest/mcap", files={"file": ("a.mcap", p.read_bytes(), "application/octet-stream")})
    assert r.status_code == 415, r.text
    body = r.json()
    assert "expected the raw MCAP bytes" in body["detail"] and "multipart/form-data" in body["detail"]
    assert "curl --data-binary @FILE.mcap" in body["detail"] and "/api/v1/ingest/mcap?name=FILE.mcap" in body["detail"]
    with committed_engine.connect() as c:
        assert c.execute(sa.text("SELECT count(*) FROM archive_objects")).scalar() == 0
    # the same file as raw bytes is accepted
    r = client.post("/api/v1/ingest/mcap", content=p.read_bytes(), headers={"Content-Type": "application/octet-stream"})
    assert r.status_code == 201, r.text
