"""A stored what-if run's time series: kept in the archive under their hash, served by
``GET /api/v1/whatif/{id}/frames`` in the frames shape, loaded by ``canopy view --whatif`` into
the what-if overlay (current arm on the slider, proposed arm side by side or as a difference)."""

from __future__ import annotations

import hashlib
import io
import json
import re
import threading

import numpy as np
import pyarrow.parquet as pq
import pytest
import sqlalchemy as sa
import uvicorn
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from backend import whatif_series as ws
from backend.api.app import create_app
from backend.archive import LocalStore
from backend.catalog import register_file
from backend.db.models_twin import WhatIfRun
from backend.whatif import create_whatif, launch_whatif
from twin.spec import load_facility
from twin.spec.load import DATA_DIR
from twin.whatif import SERIES_CLIMATE, SERIES_POWER
from viewer.client import FramesError, fetch_whatif_frames

pytestmark = pytest.mark.network

FAC = "small-indoor-farm"
START_NS = 1_751_328_000 * 10**9
DAYS = 0.25
DV = 0.2  # the proposal raises every stage's day VPD target by 0.2 kPa


def _proposal() -> dict:
    cur = load_facility(DATA_DIR / f"{FAC}.toml").recipes["lettuce-butterhead"]
    d = cur.model_dump(mode="json", by_alias=True)
    for st in d["stages"]:
        st["vpd_day_kpa"] = round(st["vpd_day_kpa"] + DV, 3)
    return d


@pytest.fixture(scope="module")
def world(engine, tmp_path_factory):
    import socket
    import time

    from backend import auth

    tmp = tmp_path_factory.mktemp("whatif-view")
    with Session(engine) as s:
        register_file(s, DATA_DIR / f"{FAC}.toml")
        register_file(s, DATA_DIR / "glass-greenhouse.toml")
        auth.add_user(s, "ana-view", "correct horse battery", [("agronomist", FAC)])
        auth.add_user(s, "other-view", "correct horse battery", [("agronomist", "glass-greenhouse")])
        tok = auth.make_token(s, "ana-view", "t")
        other = auth.make_token(s, "other-view", "t")
        s.commit()
    store = LocalStore(tmp / "archive")
    run = launch_whatif(engine, FAC, _proposal(), days=DAYS, seed=3, start_ns=START_NS, created_by="ana-view",
                        calibration=None, store=store)
    assert run.status == "done", run.error
    queued = create_whatif(engine, FAC, _proposal(), days=DAYS, seed=3, start_ns=START_NS, created_by="ana-view",
                           calibration=None)
    app = create_app(engine)
    app.state.archive = store
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = int(sock.getsockname()[1])
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off"))
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    deadline = time.monotonic() + 10.0
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.05)
    assert server.started, "uvicorn did not start within 10 s"
    try:
        yield {"url": f"http://127.0.0.1:{port}", "run": run, "store": store, "token": tok, "other": other,
               "queued": queued, "engine": engine, "spec": load_facility(DATA_DIR / f"{FAC}.toml")}
    finally:
        server.should_exit = True
        th.join(timeout=10)


def test_run_stores_both_arms_of_every_zone_under_their_hash(world):
    run, store, spec = world["run"], world["store"], world["spec"]
    ref = run.result["series"]
    assert "series_error" not in run.result
    data = store.local_path(ref["sha256"]).read_bytes()
    assert hashlib.sha256(data).hexdigest() == ref["sha256"] and len(data) == ref["bytes"]
    assert ref["key"] == f"sha256/{ref['sha256'][:2]}/{ref['sha256'][2:]}.mcap"
    table, meta = ws.load(store, ref["sha256"])
    zones = [z.id for z in spec.zones]
    assert meta["zones"] == zones == ref["zones"]
    assert meta["arms"] == {"current": "lettuce-butterhead", "proposed": "lettuce-butterhead"}
    n_t = int(round(DAYS * 86400 / 900))  # 15-minute means over the horizon
    assert meta["n_times"] == n_t and meta["period_s"] == 900.0
    per_zone = [n for n, _, _ in SERIES_CLIMATE] + [f"power_{c}" for c, _ in SERIES_POWER]
    for z in zones:  # every zone carries every series
        assert [p["point"] for p in meta["points"] if p["zone"] == z] == per_zone
    arm = table.column("arm").to_numpy()
    assert table.num_rows == 2 * len(per_zone) * len(zones) * n_t == ref["rows"]
    assert (arm == 0).sum() == (arm == 1).sum()
    cols = {k: table.column(k).to_numpy() for k in ("arm", "point", "t_ns", "value", "count")}
    assert ws.values_sha256(cols) == ref["values_sha256"] == meta["values_sha256"]
    assert cols["count"].sum() == 2 * len(per_zone) * len(zones) * DAYS * 1440  # every 60 s period, once
    pts = {(p["zone"], p["point"]): p["index"] for p in meta["points"]}

    def series(a: str, z: str, point: str) -> np.ndarray:
        sel = (cols["arm"] == ws.ARMS.index(a)) & (cols["point"] == pts[(z, point)])
        assert np.all(np.diff(cols["t_ns"][sel]) == 900 * 10**9) and cols["t_ns"][sel][0] == START_NS
        return cols["value"][sel]

    # energy conservation: the series' power x period sums to the run's whole-run energy metrics
    m = run.result["metrics"]
    for a in ws.ARMS:
        total = sum(series(a, z, f"power_{c}").sum() * 900.0 for z in run.result["zones"] for c, _ in SERIES_POWER)
        assert total / 3.6e6 == pytest.approx(m["total_kwh"][a]["value"], rel=1e-9)
        lamps = sum(series(a, z, "power_lights").sum() * 900.0 for z in run.result["zones"])
        assert lamps / 3.6e6 == pytest.approx(m["lamp_kwh"][a]["value"], rel=1e-9)
    # the proposed arm's target is the proposal's: +0.2 kPa while lights are on, unchanged at night,
    # in the zones that follow the recipe; a zone on another recipe keeps its target
    for z in zones:
        d = series("proposed", z, "vpd_target") - series("current", z, "vpd_target")
        if z in run.result["zones"]:
            assert d.max() == pytest.approx(DV, abs=1e-9) and d.min() >= -1e-9
            assert series("proposed", z, "vpd").mean() > series("current", z, "vpd").mean()
        else:
            assert np.allclose(d, 0.0)
    # air RH is a percentage and CO2 a plausible concentration (not energy or a mix-up of columns)
    assert 30 < series("current", zones[0], "air_rh").mean() < 95
    assert 300 < series("current", zones[0], "co2").mean() < 2000


def test_endpoint_serves_each_arm_in_the_frames_shape_and_refuses_bad_runs(world):
    import httpx

    url, run = world["url"], world["run"]
    h = {"Authorization": f"Bearer {world['token']}"}
    got = {}
    for a in ws.ARMS:
        r = httpx.get(f"{url}/api/v1/whatif/{run.id}/frames", params={"arm": a}, headers=h, timeout=30)
        assert r.status_code == 200, r.text
        assert r.headers["content-type"] == "application/vnd.apache.parquet"
        t = pq.read_table(io.BytesIO(r.content))
        assert t.column_names == ["point", "t_ns", "value", "count"]  # the frames endpoint's columns
        meta = json.loads(t.schema.metadata[b"canopy.frames"])
        assert meta["facility_id"] == FAC and meta["resolution"] == "15m" and meta["alarms"] == []
        assert meta["whatif"]["arm"] == a and meta["whatif"]["series_sha256"] == run.result["series"]["sha256"]
        got[a] = t
    assert got["current"].num_rows == got["proposed"].num_rows
    assert not np.array_equal(got["current"].column("value").to_numpy(), got["proposed"].column("value").to_numpy())
    j = httpx.get(f"{url}/api/v1/whatif/{run.id}/frames", params={"arm": "proposed", "format": "json",
                  "start": "2025-07-01T01:00:00Z", "end": "2025-07-01T02:00:00Z"}, headers=h, timeout=30).json()
    assert j["n"] == 4 * len(j["points"]) and set(j["columns"]["t_ns"]) == {START_NS + k * 900 * 10**9
                                                                              for k in range(4, 8)}

    # fewer, coarser rows for a plot: 3 stored periods merged (count-weighted), one quantity
    c = httpx.get(f"{url}/api/v1/whatif/{run.id}/frames", params={"arm": "proposed", "format": "json",
                  "quantity": "air_rh", "max_buckets": 10}, headers=h, timeout=30).json()
    assert c["resolution"] == "45m"
    pts = [p["index"] for p in c["points"] if p["quantity"] == "air_rh"]
    assert sorted(set(c["columns"]["point"])) == pts and c["n"] == len(pts) * 8 and set(c["columns"]["count"]) == {45}
    full = got["proposed"]
    sel = full.column("point").to_numpy() == pts[0]
    want = full.column("value").to_numpy()[sel].reshape(8, 3).mean(axis=1)
    have = [v for p, v in zip(c["columns"]["point"], c["columns"]["value"]) if p == pts[0]]
    np.testing.assert_allclose(have, want, rtol=1e-12)

    def refused(rid, params=None, headers=h):
        r = httpx.get(f"{url}/api/v1/whatif/{rid}/frames", params=params or {}, headers=headers, timeout=30)
        return r.status_code, r.json()["detail"]

    assert refused(987654) == (404, "what-if run 987654 does not exist")
    code, msg = refused(world["queued"])
    assert code == 409 and f"what-if run {world['queued']} is queued" in msg
    code, msg = refused(run.id, {"quantity": "wind"})
    assert code == 422 and "quantity: expected some of" in msg and "['wind']" in msg
    code, msg = refused(run.id, {"arm": "both"})
    assert code == 422 and "arm" in json.dumps(msg)
    code, msg = refused(run.id, headers={"Authorization": f"Bearer {world['other']}"})
    assert code == 403 and "a role on facility 'small-indoor-farm' required" in msg
    assert httpx.get(f"{url}/api/v1/whatif/{run.id}/frames", timeout=30).status_code == 401
    # a run stored without series (before they were kept): a specific refusal
    with world["engine"].begin() as conn:
        res = dict(run.result)
        res.pop("series")
        old = conn.execute(sa.insert(WhatIfRun).values(
            facility_id=FAC, twin_version="t", seed=0, start_ns=START_NS, horizon_days=DAYS, inputs={},
            status="done", progress=1.0, result=res, created_by="ana-view").returning(WhatIfRun.id)).scalar_one()
    code, msg = refused(old)
    assert code == 404 and f"what-if run {old} has no stored time series" in msg and "run the what-if again" in msg


def test_tampered_series_are_refused(world, tmp_path):
    """The archive object is read back against its hash: an edited file is not served."""
    import httpx

    run, store = world["run"], world["store"]
    path = store.local_path(run.result["series"]["sha256"])
    orig = path.read_bytes()
    try:
        path.chmod(0o644)
        path.write_bytes(orig[:-9] + bytes([orig[-9] ^ 1]) + orig[-8:])
        r = httpx.get(f"{world['url']}/api/v1/whatif/{run.id}/frames",
                      headers={"Authorization": f"Bearer {world['token']}"}, timeout=30)
        assert r.status_code == 503 and "expected content with sha256" in r.json()["detail"]
    finally:
        path.write_bytes(orig)


def test_viewer_loads_the_run_into_its_overlay(world):
    from viewer.app import FacilityView
    from viewer.scene3d import vpd_colors

    spec, run = world["spec"], world["run"]
    cur, prop, info = fetch_whatif_frames(world["url"], run.id, token=world["token"], facility_id=FAC, spec=spec)
    zones = [z.id for z in spec.zones]
    assert cur.zone_ids == prop.zone_ids == zones and cur.n == prop.n == int(DAYS * 96)
    assert np.array_equal(cur.t_ns, prop.t_ns) and cur.t_ns[0] == START_NS
    assert info["run_id"] == run.id and info["series_sha256"] == run.result["series"]["sha256"]
    j = [zones.index(z) for z in run.result["zones"]]
    # the proposed arm's own target (its recipe's), not the spec's current one
    d = prop.vpd_target_kpa[:, j] - cur.vpd_target_kpa[:, j]
    assert d.max() == pytest.approx(DV, abs=1e-9)
    assert np.nanmean(prop.values["vpd"][:, j]) > np.nanmean(cur.values["vpd"][:, j])
    assert "vpd_target" not in prop.values and prop.units["power"] == "W"
    # zone power is the sum of the classes' mean power
    z0 = zones[0]
    classes = sum(cur.points[(z0, f"power_{c}")] for c, _ in SERIES_POWER)
    np.testing.assert_allclose(cur.values["power"][:, 0], classes, rtol=1e-12)
    v = FacilityView(spec, cur, port=0, compare=prop, overlay="side by side", note=f"what-if run {run.id}")
    try:
        assert v.overlay.value is True and v.overlay_mode.value == "side by side"
        assert v.whatif is not None and v.whatif.frame.visible  # drawn at frame 0 from the start
        k = int(np.nanargmax(d.max(axis=1)))  # a frame where the targets differ
        v.show_frame(k)
        assert v.compare.frames is prop and v.compare.frames.at(int(cur.t_ns[k])) == k
        # side by side: the copy is coloured by the proposed arm against its own target, the
        # facility by the current arm against its own
        np.testing.assert_array_equal(v.whatif.zone_colors, vpd_colors(prop.values["vpd"][k], prop.vpd_target_kpa[k]))
        np.testing.assert_array_equal(v.scene.zone_colors, vpd_colors(cur.values["vpd"][k], cur.vpd_target_kpa[k]))
        v.overlay_mode.value = "difference"
        v.show_frame(k)
        assert not v.whatif.frame.visible and "proposed − current VPD" in v.legend_note.content
        np.testing.assert_array_equal(v.scene.zone_colors, vpd_colors(prop.values["vpd"][k], cur.values["vpd"][k]))
        assert f"what-if run {run.id}" in v.title.content
    finally:
        v.stop()
    with pytest.raises(FramesError, match="answered 404: what-if run 987654 does not exist"):
        fetch_whatif_frames(world["url"], 987654, token=world["token"], facility_id=FAC)
    with pytest.raises(FramesError, match="answered 401"):
        fetch_whatif_frames(world["url"], run.id, token=None, facility_id=FAC)
    with pytest.raises(FramesError, match="expected frames of facility 'glass-greenhouse'"):
        fetch_whatif_frames(world["url"], run.id, token=world["token"], facility_id="glass-greenhouse")
    with pytest.raises(ValueError, match="overlay: expected one of"):
        FacilityView(spec, cur, port=0, overlay="side by side")


def test_cli_view_whatif(world):
    from viewer.cli import app

    runner = CliRunner()
    run = world["run"]
    r = runner.invoke(app, ["--facility", FAC, "--whatif", str(run.id), "--api", world["url"], "--token",
                            world["token"], "--port", "0", "--no-block", "--whatif-display", "difference"])
    assert r.exit_code == 0, r.output
    assert (f"what-if run {run.id}: current lettuce-butterhead vs proposed lettuce-butterhead (15-min means)"
            in r.output)
    assert run.result["series"]["sha256"] in r.output and f"{int(DAYS * 96)} frames" in r.output
    bad = runner.invoke(app, ["--facility", FAC, "--whatif", "987654", "--api", world["url"], "--token",
                              world["token"], "--no-block"])
    text = " ".join(re.sub(r"[│╭╮╰╯─]", " ", bad.output).split())
    assert bad.exit_code == 2 and "what-if run 987654 does not exist" in text
    both = runner.invoke(app, ["--facility", FAC, "--whatif", "1", "--twin-days", "1", "--no-block"])
    assert both.exit_code == 2 and "['--twin-days', '--whatif']" in " ".join(
        re.sub(r"[│╭╮╰╯─]", " ", both.output).split())
