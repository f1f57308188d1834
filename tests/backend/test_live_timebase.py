"""Declared timebases and per-message rejection in the live ingest, on the user's path.

* ``canopy edge run --speed 60`` (the README's command, the console script)
  into ``canopy ingest-live run``: the accelerated samples are stored as a simulated run
  (queryable over HTTP with ``run=``), they fill none of the facility's real-time coverage or
  rollups, and a real-time run afterwards is accepted; an undeclared sample far in the future is
  refused with a reason that says how to declare.
* 100 good samples and 1 malformed message, over the real Mosquitto and over
  Zenoh, into ``canopy ingest-live run``: 100 committed, the 1 rejected with its reason.

Real Zenoh on 127.0.0.1 (explicit endpoints, scouting off), real PostgreSQL, real Mosquitto.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from backend.ingest.live.ingest import port_open
from twin.telemetry.schema import encode_block, make_layout

ROOT = Path(__file__).resolve().parents[2]
SPEC = "datasets/facilities/small-indoor-farm.toml"
FAC = "small-indoor-farm"
NS = 1_000_000_000
CANOPY = str(Path(sys.executable).parent / "canopy")

pytestmark = pytest.mark.network


def _env(db_url: str, tmp_path: Path) -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(ROOT), DATABASE_URL=db_url, CANOPY_ARCHIVE_DIR=str(tmp_path / "archive"))


class IngestCli:
    """``canopy ingest-live run --listen ... --json`` in its own process, stopped with Ctrl-C."""

    def __init__(self, env: dict[str, str], port: int, *extra: str) -> None:
        self.p = subprocess.Popen([CANOPY, "ingest-live", "run", "--listen", f"tcp/127.0.0.1:{port}",
                                   "--flush-interval", "0.2", "--fold-interval", "0.5", "--json", *extra],
                                  cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert self.p.stdout is not None
        line = self.p.stdout.readline()  # bounded: EOF if the command fails to start
        if not line.startswith("live ingest:"):
            self.p.kill()
            raise AssertionError(f"ingest-live did not start: {line!r} {self.p.communicate(timeout=10)}")

    def stop(self) -> dict:
        self.p.send_signal(signal.SIGINT)
        try:
            out, err = self.p.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            self.p.kill()
            out, err = self.p.communicate(timeout=10)
        assert self.p.returncode == 0, err[-3000:]
        self.stderr = err
        return json.loads(out.strip().splitlines()[-1])

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            self.p.communicate(timeout=10)


def _edge(env: dict[str, str], port: int, speed: str, buffer_dir: Path, duration: str) -> int:
    """``canopy edge run`` (the README's command, dialling the ingest); returns messages published."""
    r = subprocess.run([CANOPY, "edge", "run", "--facility", SPEC, "--speed", speed, "--duration", duration,
                        "--connect", f"tcp/127.0.0.1:{port}", "--buffer-dir", str(buffer_dir)],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    m = re.search(r"(\d+) messages published", r.stderr)
    assert m, r.stderr[-2000:]
    return int(m.group(1))


def _real_time_rows(engine) -> dict[str, int]:
    with engine.connect() as conn:
        return {t: int(conn.execute(sa.text(q)).scalar()) for t, q in {
            "zone_coverage": "SELECT count(*) FROM zone_coverage",
            "rollup_1m": "SELECT count(*) FROM rollup_1m",
            "live_samples": "SELECT count(*) FROM live_samples",
            "archive_objects": "SELECT count(*) FROM archive_objects"}.items()}


def test_accelerated_edge_is_stored_as_a_simulated_run_and_a_real_time_run_after_it_is_accepted(
        committed_engine, db_url, tmp_path: Path, free_port) -> None:
    from backend.api.app import create_app

    env = _env(db_url, tmp_path)
    r = subprocess.run([CANOPY, "facility", "register", SPEC], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    buf = tmp_path / "edge-buffer"  # one buffer folder for both runs, as the README's default
    port = free_port()
    ing = IngestCli(env, port)
    try:
        published = _edge(env, port, "60", buf, "5")
        time.sleep(1.0)
        s1 = ing.stop()
    finally:
        ing.kill()
    # the accelerated samples are committed, as a simulated run; none is dropped as clock skew
    assert s1["rejected"] == {}, s1
    assert s1["simulated_committed"] == s1["committed"] >= published - 3 * 5, (published, s1)  # at most the
    # first few puts before the subscription reached the edge are lost (Zenoh routes a put once it knows it)
    assert len(s1["simulated_runs"]) == 1 and s1["backfill_requests"] == 0, s1
    run = next(iter(s1["simulated_runs"])).split("/")[1]
    # ... and they fill none of the facility's real-time coverage, rollups, live rows or archive
    assert _real_time_rows(committed_engine) == {"zone_coverage": 0, "rollup_1m": 0, "live_samples": 0,
                                                 "archive_objects": 0}
    with committed_engine.connect() as conn:
        row = conn.execute(sa.text("SELECT run_key, speed, n_samples, start_ns, end_ns FROM sim_runs")).one()
        zones = conn.execute(sa.text("SELECT key FROM zones WHERE facility_id = :f ORDER BY key"),
                             {"f": FAC}).scalars().all()
        point = conn.execute(sa.text("SELECT p.name FROM points p JOIN zones z ON z.id = p.zone_id "
                                     "WHERE z.key = :z AND p.index = 0"), {"z": zones[0]}).scalar()
    assert (row.run_key, row.speed, row.n_samples) == (run, 60.0, s1["committed"])
    # 5 wall seconds at 60x: ~300 simulated seconds, stamped ahead of the wall clock
    assert 200 * NS <= row.end_ns - row.start_ns <= 400 * NS and row.end_ns > time.time_ns(), row
    # the run is queryable over HTTP, apart from the facility's (empty) real-time data
    iso = lambda ns: np.datetime_as_string(np.datetime64(ns, "ns"), unit="s") + "Z"  # noqa: E731
    q = {"point": f"{FAC}/{zones[0]}/{point}", "start": iso(row.start_ns), "end": iso(row.end_ns + NS)}
    per_zone = s1["committed"] // len(zones)
    with TestClient(create_app(committed_engine)) as c:
        runs = c.get(f"/api/v1/facilities/{FAC}/runs").json()
        assert [(x["run"], x["speed"], x["n_samples"]) for x in runs] == [(run, 60.0, s1["committed"])]
        raw = c.get("/api/v1/telemetry", params={**q, "resolution": "raw", "run": run}).json()
        assert raw["run"] == run and abs(raw["n"] - per_zone) <= 5, (raw["n"], per_zone)
        t = np.array(raw["columns"]["t_ns"])
        assert (np.diff(t) == NS).all()  # consecutive 1 s simulated samples
        whole = {**q, "start": iso(row.start_ns // (60 * NS) * 60 * NS), "end": iso(row.end_ns + 60 * NS)}
        m1 = c.get("/api/v1/telemetry", params={**whole, "resolution": "1m", "run": run}).json()  # whole minutes
        assert sum(m1["columns"]["count"]) == raw["n"] and 4 <= m1["n"] <= 7, m1["n"]
        v = np.array([x for x in raw["columns"]["value"] if x is not None])
        assert sum(m1["columns"]["mean"][i] * m1["columns"]["count"][i] for i in range(m1["n"])) == \
            pytest.approx(v.sum(), rel=1e-9)
        assert c.get("/api/v1/telemetry", params={**q, "resolution": "raw"}).json()["n"] == 0  # real time: none
        bad = c.get("/api/v1/telemetry", params={**q, "run": "not-a-run"})
        assert bad.status_code == 422 and "32 lowercase hex digits" in bad.json()["detail"]
        assert c.get("/api/v1/telemetry", params={**q, "run": uuid.uuid4().hex}).status_code == 404
    # a real-time run of the same facility afterwards is accepted: nothing is "already covered"
    port = free_port()
    ing = IngestCli(env, port)
    try:
        published2 = _edge(env, port, "1", buf, "4")
        time.sleep(1.0)
        s2 = ing.stop()
    finally:
        ing.kill()
    assert s2["rejected"] == {} and s2["already_covered"] == 0 and s2["simulated_committed"] == 0, s2
    assert s2["committed"] + s2["backfilled"] >= published2 - 3 * 2 and s2["committed"] > 0, (published2, s2)
    rows = _real_time_rows(committed_engine)
    assert rows["zone_coverage"] >= len(zones) and rows["rollup_1m"] > 0, rows
    with committed_engine.connect() as conn:
        end = conn.execute(sa.text("SELECT max(end_ns) FROM zone_coverage")).scalar()
        assert end <= time.time_ns()  # real time: the coverage ends now, not an hour ahead
    # the simulated run buffered apart, so the real edge's history never served simulated samples
    assert (buf / "simulated").is_dir() and list(buf.glob(f"{FAC}_*.mcap")), sorted(buf.iterdir())


def test_undeclared_future_samples_are_refused_with_how_to_declare(committed_engine, db_url, tmp_path: Path,
                                                                   free_port, register_facility) -> None:
    import zenoh

    from twin.telemetry.keyspace import pack_attachment, zenoh_config
    from twin.telemetry.timebase import Timebase

    facs = ("tb-undeclared", "tb-badtb", "tb-ahead")
    for f in facs:
        register_facility(committed_engine, f, {"z1": 3}, **ONE_ZONE)
    port = free_port()
    ing = IngestCli(_env(db_url, tmp_path), port)
    now = time.time_ns()
    t0 = now + 3600 * NS  # an hour ahead
    # a declared run at 60x anchored now: an hour ahead is 60 simulated minutes; its tolerance is
    # 300 s x 60 = 5 h, so 10 h ahead of its declared clock is skew
    run = Timebase.new(speed=60.0, sim_epoch_ns=now, wall_epoch_ns=now)
    bad = bytearray(pack_attachment(0, now, run))
    bad[12:16] = b"XXXX"
    atts = {"tb-undeclared": lambda k: int(k).to_bytes(4, "little") + time.time_ns().to_bytes(8, "little"),
            "tb-badtb": lambda k: bytes(bad), "tb-ahead": lambda k: pack_attachment(k, time.time_ns(), run)}
    sess = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        pubs = {f: sess.declare_publisher(f"canopy/{f}/z1/telemetry", congestion_control=zenoh.CongestionControl.BLOCK)
                for f in facs}
        time.sleep(1.0)  # the subscription reaches the publisher
        for k in range(20):
            for f in facs:
                lay = make_layout(facility_id=f, zone_id="z1", n_points=3)
                t = t0 + k * NS if f != "tb-ahead" else now + 36_000 * NS + k * NS
                m = encode_block(lay, t_ns=np.array([t]), sequence=np.array([k]), values=np.ones((1, 3)))
                pubs[f].put(m.tobytes(), attachment=atts[f](k))
        time.sleep(1.0)
        s = ing.stop()
    finally:
        ing.kill()
        sess.close()
    assert s["committed"] == 0 and s["rejected"] == {"clock_skew": 40, "timebase": 20}, s
    assert "expected magic b'CTB1'" in s["rejected_reasons"]["timebase"], s
    err = ing.stderr
    why = next(line for line in err.splitlines() if "tb-undeclared/z1" in line)
    assert "after the server clock" in why and "must declare its timebase" in why and "--speed N" in why, why
    why = next(line for line in err.splitlines() if "tb-ahead/z1" in line)
    assert f"simulated run {run.run_id}" in why and "after its declared clock (speed 60" in why, why
    with committed_engine.connect() as conn:
        assert conn.execute(sa.text("SELECT count(*) FROM sim_samples")).scalar() == 0
    assert _real_time_rows(committed_engine)["zone_coverage"] == 0


# ------------------------------------------------------------------ one bad message


ONE_ZONE = dict(latitude_deg=1.0, longitude_deg=1.0, elevation_m=1.0, climate_zone="x", floor_area_m2=10.0,
                volume_m3=30.0)
"""Facility and zone fields of the one-zone facilities below (``register_facility(..., {"z1": n}, **ONE_ZONE)``)."""


def _good(fac: str, k: int, t0: int) -> bytes:
    lay = make_layout(facility_id=fac, zone_id="z1", n_points=3)
    return encode_block(lay, t_ns=np.array([t0 + k * NS]), sequence=np.array([k]),
                        values=np.array([[1.0, 2.0, 3.0]]) * (k + 1)).tobytes()


def _assert_100_committed_1_rejected(engine, s: dict, fac: str) -> None:
    assert s["committed"] == 100, s
    assert s["rejected"] == {"decode": 1}, s
    assert "canopy.ZoneTelemetry" in s["rejected_reasons"]["decode"] and f"{fac}/z1" in s["rejected_reasons"]["decode"]
    with engine.connect() as conn:
        n, total = conn.execute(sa.text(
            "SELECT sum(r.n), sum(r.vsum) FROM rollup_1m r JOIN points p ON p.id = r.point_id "
            "JOIN zones z ON z.id = p.zone_id WHERE z.facility_id = :f AND p.index = 2"), {"f": fac}).one()
    assert n == 100 and total == pytest.approx(sum(3.0 * (k + 1) for k in range(100)))


def test_one_malformed_mqtt_message_is_rejected_alone_and_the_rest_commit(committed_engine, db_url,
                                                                          tmp_path: Path, free_port,
                                                                          register_facility) -> None:
    if not port_open("127.0.0.1", 1883):
        pytest.skip("no MQTT broker listens on 127.0.0.1:1883 (start Mosquitto to run this test)")
    import paho.mqtt.client as mqtt

    fac = f"tb-mqtt-{uuid.uuid4().hex[:8]}"  # the broker is shared: a topic of this test only
    register_facility(committed_engine, fac, {"z1": 3}, **ONE_ZONE)
    t0 = (time.time_ns() // NS - 600) * NS
    ing = IngestCli(_env(db_url, tmp_path), free_port(), "--mqtt", "127.0.0.1:1883", "--facility", fac,
                    "--flush-interval", "2")  # one flush (mostly) takes all 101 messages
    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"canopy-tb-{uuid.uuid4().hex[:8]}")
    c.connect("127.0.0.1", 1883)
    c.loop_start()
    try:
        time.sleep(1.0)  # the ingest's subscription is acknowledged before it prints its first line
        for k in range(100):
            c.publish(f"canopy/{fac}/z1/telemetry", _good(fac, k, t0), qos=1).wait_for_publish(5)
            if k == 50:
                c.publish(f"canopy/{fac}/z1/telemetry", b"\x0a\x05garbage", qos=1).wait_for_publish(5)
        time.sleep(3.0)  # the next flush
        s = ing.stop()
    finally:
        ing.kill()
        c.loop_stop()
        c.disconnect()
    assert s["by_transport"] == {"mqtt": 101}, s
    _assert_100_committed_1_rejected(committed_engine, s, fac)


def test_one_malformed_zenoh_message_is_rejected_alone_and_the_rest_commit(committed_engine, db_url,
                                                                           tmp_path: Path, free_port,
                                                                           register_facility) -> None:
    import zenoh

    from twin.telemetry.keyspace import zenoh_config

    fac = "tb-zenoh"
    register_facility(committed_engine, fac, {"z1": 3}, **ONE_ZONE)
    t0 = (time.time_ns() // NS - 600) * NS
    port = free_port()
    ing = IngestCli(_env(db_url, tmp_path), port, "--flush-interval", "2")
    sess = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        pub = sess.declare_publisher(f"canopy/{fac}/z1/telemetry", congestion_control=zenoh.CongestionControl.BLOCK)
        time.sleep(1.5)  # the subscription reaches the publisher
        for k in range(100):
            pub.put(_good(fac, k, t0))
            if k == 50:
                pub.put(b"\x0a\x05garbage")
        time.sleep(3.0)
        s = ing.stop()
    finally:
        ing.kill()
        sess.close()
    assert s["by_transport"] == {"zenoh": 101}, s
    _assert_100_committed_1_rejected(committed_engine, s, fac)
