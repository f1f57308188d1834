"""GET /api/v1/facilities/{id}/frames and viewer.client.fetch_frames over real HTTP on 127.0.0.1:
what was ingested comes back (raw and 1-minute rollups), with catalogue, VPD and alarms."""

from __future__ import annotations

import threading
from datetime import datetime, timezone

import numpy as np
import pytest
import uvicorn
from sqlalchemy.orm import Session

from backend import alarms as al
from backend.api.app import create_app
from backend.api.frames import pick_resolution
from backend.archive import LocalStore
from backend.db.models import Facility, Point, Zone
from backend.ingest import ingest_file
from twin import psychro
from viewer.client import FramesError, fetch_frames
from viewer.sample_files import sample_catalogue, write_sample_telemetry

pytestmark = pytest.mark.network

FAC = "viewer-fac"
ZONES = ["bay-1", "bay-2"]
T0 = 1_780_000_020 * 10**9  # a whole minute
N = 360  # 1 h at 10 s


def iso(t_ns: int) -> str:
    return datetime.fromtimestamp(t_ns / 1e9, tz=timezone.utc).isoformat()


@pytest.fixture
def api(committed_engine, tmp_path, free_port, wait_for):
    with Session(committed_engine) as s:
        s.add(Facility(id=FAC, name="V", kind="indoor", latitude_deg=41.9, longitude_deg=-87.6, elevation_m=180.0,
                       timezone="UTC", climate_zone="5A"))
        s.flush()
        for z in ZONES:
            zone = Zone(facility_id=FAC, key=z, name=z, floor_area_m2=100.0, volume_m3=400.0)
            zone.points = [Point(name=p.name, quantity=p.quantity, unit=p.unit, sensor=p.sensor, index=p.index)
                           for p in sample_catalogue()]
            s.add(zone)
        s.commit()
    with committed_engine.begin() as conn:  # every 1-min air_t mean of bay-2 is above -50 degC: an alarm
        al.create_rule(conn, al.RuleSpec(name="bay-2 hot", quantity="air_t", unit="degC", high=-50.0, delay_s=0,
                                         severity="critical", facility_id=FAC, zone_key="bay-2"))
    path = tmp_path / "sample.mcap"
    written = write_sample_telemetry(path, facility_id=FAC, zones=ZONES, t0_ns=T0, n=N, nan_every=7)
    store = LocalStore(tmp_path / "archive")
    res = ingest_file(path, engine=committed_engine, store=store)
    assert res.status == "ingested"
    app = create_app(committed_engine)
    app.state.archive = store
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off"))
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    assert wait_for(lambda: server.started, 10.0), "uvicorn did not start within 10 s"
    try:
        yield {"url": f"http://127.0.0.1:{port}", "written": written}
    finally:
        server.should_exit = True
        th.join(timeout=10)


def test_raw_frames_hold_every_ingested_sample(api):
    fr = fetch_frames(api["url"], FAC, T0, T0 + N * 10 * 10**9, resolution="raw")
    t, v = api["written"]["bay-1"]
    assert fr.zone_ids == ZONES and fr.n == N
    assert np.array_equal(fr.t_ns, t)
    cat = sample_catalogue()
    for z in ZONES:
        t, v = api["written"][z]
        for p in cat:
            np.testing.assert_array_equal(fr.points[(z, p.name)], v[:, p.index].astype(np.float64))
    t, v = api["written"]["bay-2"]
    j = ZONES.index("bay-2")
    air_t = np.nanmean(v[:, [0, 1]].astype(np.float64), axis=1)  # air_t_2 has dropouts: mean of what is there
    np.testing.assert_allclose(fr.values["air_t"][:, j], air_t, rtol=1e-12)
    np.testing.assert_allclose(fr.values["power"][:, j], v[:, 7].astype(float) + v[:, 8], rtol=1e-12)
    rh = v[:, [2, 3]].astype(np.float64).mean(axis=1)
    np.testing.assert_allclose(fr.values["vpd"][:, j], psychro.vpd_air_kpa(air_t, rh), rtol=1e-12)
    assert fr.units["vpd"] == "kPa" and fr.units["air_t"] == "degC"
    assert fr.quality["air_t"].shape == (N, 2)
    assert np.isnan(fr.vpd_target_kpa).all()  # no spec given


def test_one_minute_frames_are_the_ingested_means(api):
    fr = fetch_frames(api["url"], FAC, T0, T0 + N * 10 * 10**9, resolution="1m")
    t, v = api["written"]["bay-1"]
    minute = (t - T0) // (60 * 10**9)
    assert fr.n == 60 and np.array_equal(fr.t_ns, T0 + np.arange(60) * 60 * 10**9)
    co2 = np.array([v[minute == m, 4].astype(np.float64).mean() for m in range(60)])
    np.testing.assert_allclose(fr.points[("bay-1", "co2_1")], co2, rtol=1e-9)
    np.testing.assert_allclose(fr.values["co2"][:, 0], co2, rtol=1e-9)


def test_alarms_of_the_window_come_with_the_frames(api):
    fr = fetch_frames(api["url"], FAC, T0, T0 + N * 10 * 10**9)  # auto: 1 min for an hour
    assert fr.n == 60
    assert fr.alarms, "the rule's alarm is in the window"
    a = fr.alarms[0]
    assert a.zone_id == "bay-2" and a.severity == "critical" and a.t_ns == T0
    assert "bay-2 hot" in a.message
    before = fetch_frames(api["url"], FAC, T0 - 2 * 3600 * 10**9, T0 - 3600 * 10**9)
    assert before.n == 0 and before.alarms == []


def test_auto_resolution_keeps_within_the_bucket_budget():
    day = 86_400 * 10**9
    assert pick_resolution(day, 2000) == "1m"
    assert pick_resolution(10 * day, 2000) == "15m"
    assert pick_resolution(365 * day, 2000) == "1h"
    assert pick_resolution(day, 10) == "1h"


def test_json_answer_names_the_resolution_used(api):
    import httpx

    r = httpx.get(f"{api['url']}/api/v1/facilities/{FAC}/frames",
                  params={"start": iso(T0), "end": iso(T0 + 10 * 86_400 * 10**9), "format": "json"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["resolution"] == "15m" and body["requested_resolution"] == "auto"
    assert [p["point"] for p in body["points"][:3]] == ["air_t_1", "air_t_2", "air_rh_1"]
    assert body["points"][0]["zone"] == "bay-1" and body["points"][0]["unit"] == "degC"
    assert body["n"] == len(body["columns"]["t_ns"]) > 0


def test_bad_requests_are_refused_with_the_reason(api):
    import httpx

    url = api["url"]
    with pytest.raises(FramesError, match="404: unknown facility 'nope'"):
        fetch_frames(url, "nope", T0, T0 + 10**9)
    r = httpx.get(f"{url}/api/v1/facilities/{FAC}/frames", params={"start": iso(T0 + 10**9), "end": iso(T0)})
    assert r.status_code == 422 and "end: expected a time after start" in r.json()["detail"]
    r = httpx.get(f"{url}/api/v1/facilities/{FAC}/frames",
                  params={"start": iso(T0), "end": iso(T0 + 2 * 86_400 * 10**9), "resolution": "raw"})
    assert r.status_code == 422 and "raw window: expected at most 24 h" in r.json()["detail"]
    with pytest.raises(FramesError, match="run: expected a run id of 32 lowercase hex digits"):
        fetch_frames(url, FAC, T0, T0 + 10**9, run="xyz")
    with pytest.raises(FramesError, match="resolution: expected one of"):
        fetch_frames(url, FAC, T0, T0 + 10**9, resolution="5m")
    with pytest.raises(FramesError, match="end_ns: expected after start_ns"):
        fetch_frames(url, FAC, T0, T0)


def test_unreachable_api_is_a_frames_error(free_port):
    with pytest.raises(FramesError, match="api_url: could not get"):
        fetch_frames(f"http://127.0.0.1:{free_port()}", FAC, T0, T0 + 10**9, timeout_s=2)
