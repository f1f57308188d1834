"""Live mode: a sample put on a real Zenoh session reaches the scene; bad puts are refused."""

from __future__ import annotations

import numpy as np
import pytest

from twin.telemetry.keyspace import pack_attachment, telemetry_key, zenoh_config
from twin.telemetry.schema import QUALITY_STALE, encode_zone_sample
from viewer.app import FacilityView, load_facility_spec
from viewer.live import LiveFeed
from viewer.scene3d import DRY_COLOR, NO_DATA_COLOR

pytestmark = pytest.mark.network

T0 = 1_750_000_000 * 10**9


def test_published_sample_is_applied_to_the_scene(free_port, wait_for):
    import time

    import zenoh

    fac = load_facility_spec("small-indoor-farm")
    ep = f"tcp/127.0.0.1:{free_port()}"
    pub = zenoh.open(zenoh_config(listen=[ep]))
    view = FacilityView(fac, None, port=0)
    feed = LiveFeed(view, connect=[ep])
    try:
        zone = fac.zones[1]
        pts = zone.sensor_points()
        # hot and dry air: VPD far above any recipe's target
        vals = np.array([{"air_t": 30.0, "air_rh": 25.0, "ppfd": 500.0, "power": 100.0}.get(p.quantity, 1.0)
                         for p in pts])
        qual = np.array([QUALITY_STALE if p.point == "air_t_1" else 0 for p in pts], dtype=np.uint8)
        key = telemetry_key(fac.id, zone.id)

        def put(seq, v=vals, k=key, q=qual):
            pub.put(k, encode_zone_sample(facility_id=fac.id, zone_id=k.split("/")[2], t_ns=T0 + seq * 10**9,
                                          sequence=seq, values=v, quality=q),
                    attachment=pack_attachment(seq, time.time_ns()))

        seq = 0
        deadline = time.monotonic() + 10
        while feed.applied == 0 and time.monotonic() < deadline:  # until the route is up
            put(seq)
            seq += 1
            wait_for(lambda: feed.applied > 0, 0.2)
        assert feed.applied > 0
        c = view.scene.zone_colors
        assert (c[1] == DRY_COLOR).all()
        assert (c[0] == NO_DATA_COLOR).all() and (c[2] == NO_DATA_COLOR).all()  # nothing heard yet
        assert feed.values["air_t"][1] == pytest.approx(30.0)
        assert view.current.t_ns == T0 + (seq - 1) * 10**9
        sens = np.asarray(view.scene.sensors.colors)
        stale = (view.scene.sensor_zone == 1) & (view.scene.sensor_quantity == "air_t")
        assert (sens[stale] == (255, 171, 0)).all()  # the zone's air_t OR-ed flags: stale
        assert feed.latencies_ms and max(feed.latencies_ms) < 5_000
        # refused: a values count that is not the zone's catalogue, a zone not in the spec
        n_ok = feed.applied
        put(seq, v=vals[:-1], q=qual[:-1])
        pub.put(f"canopy/{fac.id}/ghost/telemetry", b"\x00")
        pub.put(key, b"\xff\xff")
        assert wait_for(lambda: sum(feed.rejected.values()) == 3, 5.0), dict(feed.rejected)
        assert set(feed.rejected) == {"catalogue", "zone", "payload"}
        assert feed.applied == n_ok
        view.select_zone(zone.id)
        assert "T: 30.00" in view.readout.content
        # an anomaly alarm on the alarm key puts a marker over its zone
        import json

        from twin.telemetry.keyspace import alarm_key

        assert not np.asarray(view.scene.alarms.batched_scales).any()
        pub.put(alarm_key(fac.id), json.dumps({"event": "raised", "alarm": {
            "zone_id": zone.id, "start_ns": view.current.t_ns - 60 * 10**9}}).encode())
        assert wait_for(lambda: np.asarray(view.scene.alarms.batched_scales)[1] > 0, 5.0)
        pub.put(alarm_key(fac.id), b"not json")
        assert wait_for(lambda: feed.rejected["alarm"] == 1, 5.0)
    finally:
        feed.close()
        pub.close()
        view.stop()


def test_edge_agent_telemetry_draws_every_zone(tmp_path, free_port, wait_for):
    """The real publisher: an edge agent (diurnal source, simulated at 60x) over loopback Zenoh."""
    import threading

    from twin.edge.cli import build_agent

    fac = load_facility_spec("small-indoor-farm")
    ep = f"tcp/127.0.0.1:{free_port()}"
    agent = build_agent(fac, buffer_dir=tmp_path / "buf", speed=60.0, listen=[ep], source="diurnal")
    stop = threading.Event()
    th = threading.Thread(target=agent.run, kwargs={"duration_s": 20.0, "stop_event": stop}, daemon=True)
    th.start()
    view = FacilityView(fac, None, port=0)
    feed = None
    try:
        feed = LiveFeed(view, connect=[ep])
        assert wait_for(lambda: len(feed.last_applied_seq) == 3, 15.0), (feed.applied, dict(feed.rejected))
        assert not feed.rejected
        assert np.isfinite(feed.values["vpd"]).all()
        assert not (view.scene.zone_colors == NO_DATA_COLOR).all(axis=1).any()  # every zone drawn
    finally:
        stop.set()
        th.join(timeout=10)
        if feed is not None:
            feed.close()
        view.stop()
