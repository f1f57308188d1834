"""``canopy bench viewer``: how fast the 3D view is built and follows live telemetry.

Figures
-------
``scene_build_s``
    Median wall time to build the facility's scene (:class:`viewer.scene3d.FacilityScene`: layout
    from the spec and every batched node) on a running Viser server, over ``--builds`` builds,
    for the 30-zone facility ``datasets/facilities/illinois-continental-120k.toml`` by default.
``scene_update_ms``
    Median wall time of one full recolour (:meth:`FacilityScene.update`) from a Frames snapshot.
``live_update_p50_ms``, ``live_update_p99_ms``
    End to end over ``--samples`` samples: a real Zenoh publisher (its own session, over loopback
    TCP) puts encoded zone samples (:func:`twin.telemetry.schema.encode_zone_sample`, the edge's
    attachment with the publish wall time) round-robin over the zones at ``--rate`` samples/s;
    the live view (:class:`viewer.live.LiveFeed`) decodes, aggregates and applies them to the
    scene; each latency is from the put's publish time to the return of the scene update that
    drew it.
``live_apply_p50_ms``, ``live_apply_p99_ms``
    Wall time of one applier pass (aggregate the samples that arrived, recolour the scene); the
    rest of a latency is transport and waiting for the CPU.
``browser_client``
    Whether a headless Chromium was connected to the view during the live run (the updates were
    then also sent to a real client); ``--no-browser``, no Chromium or no Playwright: false.
"""

from __future__ import annotations

import socket
import statistics
import time
from pathlib import Path

import numpy as np
import typer

from twin.figures import emit

__all__ = ["bench", "run_benchmark"]

DEFAULT_FACILITY = Path(__file__).resolve().parent.parent / "datasets" / "facilities" / "illinois-continental-120k.toml"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _live_run(view, fac, *, samples: int, rate: float) -> dict:
    import zenoh

    from twin.telemetry.keyspace import pack_attachment, telemetry_key, zenoh_config
    from twin.telemetry.schema import encode_zone_sample
    from viewer.live import LiveFeed

    ep = f"tcp/127.0.0.1:{_free_port()}"
    pub = zenoh.open(zenoh_config(listen=[ep]))
    feed = LiveFeed(view, connect=[ep])
    try:
        zones = [(z.id, z.sensor_points()) for z in fac.zones]
        keys = {z: telemetry_key(fac.id, z) for z, _ in zones}
        rng = np.random.default_rng(0)
        base = {"air_t": 23.0, "air_rh": 65.0, "co2": 800.0, "ppfd": 400.0, "power": 2000.0}
        # wait for the route: a probe sample per zone until the feed has seen one
        deadline = time.monotonic() + 10.0
        t_sim = 1_750_000_000 * 10**9
        seq = 0
        while feed.applied == 0 and time.monotonic() < deadline:
            z, pts = zones[0]
            vals = np.array([base.get(p.quantity, 1.0) for p in pts])
            pub.put(keys[z], encode_zone_sample(facility_id=fac.id, zone_id=z, t_ns=t_sim, sequence=seq,
                                                values=vals), attachment=pack_attachment(seq, time.time_ns()))
            seq += 1
            time.sleep(0.05)
        if feed.applied == 0:
            raise RuntimeError("live view: no sample arrived over loopback Zenoh within 10 s")
        feed.latencies_ms.clear()
        start_applied = feed.applied
        period = 1.0 / rate
        t_next = time.perf_counter()
        for k in range(samples):
            z, pts = zones[k % len(zones)]
            vals = np.array([base.get(p.quantity, 1.0) for p in pts]) * (1.0 + 0.05 * rng.standard_normal(len(pts)))
            t_sim += 10**9 // len(zones)
            now = time.perf_counter()
            if t_next > now:
                time.sleep(t_next - now)
            t_next += period
            pub.put(keys[z], encode_zone_sample(facility_id=fac.id, zone_id=z, t_ns=t_sim, sequence=seq,
                                                values=vals), attachment=pack_attachment(seq, time.time_ns()))
            seq += 1
        ok = feed.wait_applied(start_applied + samples, timeout=30.0)
        lat = np.array(feed.latencies_ms, dtype=np.float64)
        if not ok or lat.size < samples:
            raise RuntimeError(f"live view: {feed.applied - start_applied} of {samples} samples applied "
                               f"within 30 s (rejected: {dict(feed.rejected)})")
        return {"live_samples": int(lat.size), "live_rate_per_s": rate,
                "live_update_p50_ms": float(np.percentile(lat, 50)),
                "live_update_p99_ms": float(np.percentile(lat, 99)),
                "live_update_max_ms": float(lat.max()),
                "live_apply_p50_ms": float(np.percentile(np.array(feed.apply_ms), 50)),
                "live_apply_p99_ms": float(np.percentile(np.array(feed.apply_ms), 99)),
                "live_scene_updates": int(view.updates)}
    finally:
        feed.close()
        pub.close()


def run_benchmark(*, facility: Path = DEFAULT_FACILITY, builds: int = 5, samples: int = 300,
                  rate: float = 30.0, browser: bool = True) -> dict:
    """Measure the figures of the module docstring; returns them as a dict."""
    import viser

    from viewer.app import FacilityView, load_facility_spec, quiet_stdout
    from viewer.browser import browser_available, headless_page
    from viewer.scene3d import FacilityScene
    from viewer.twin_source import zone_frames

    if builds < 1 or samples < 200 or not 0 < rate <= 1000:
        raise typer.BadParameter(f"expected --builds >= 1, --samples >= 200, --rate in (0, 1000]; found "
                                 f"{builds}, {samples}, {rate}")
    fac = load_facility_spec(facility)
    with quiet_stdout():
        server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    times = []
    try:
        for k in range(builds):
            t0 = time.perf_counter()
            sc = FacilityScene(server, fac, root=f"/b{k}")
            times.append(time.perf_counter() - t0)
            sc.remove()
    finally:
        with quiet_stdout():
            server.stop()
    fig: dict = {"facility": fac.id, "zones": len(fac.zones), "scene_build_s": statistics.median(times)}
    view = FacilityView(fac, None, port=_free_port(), env_map=False)
    try:
        fig["sensors"] = view.scene.n_sensors
        # a full recolour from a Frames snapshot (one frame, synthetic values)
        n = 2
        per_zone = {}
        for z in fac.zones:
            pts = z.sensor_points()
            per_zone[z.id] = (np.tile([[23.0 if p.quantity == "air_t" else 60.0 for p in pts]], (n, 1)),
                              np.zeros((n, len(pts)), dtype=np.uint8))
        fr = zone_frames(fac, np.array([0, 60 * 10**9]), per_zone)
        from viewer.app import _Prepared

        snap = _Prepared(fr, fac, view.zone_ids).snapshot(0)
        ut = []
        for _ in range(50):
            t0 = time.perf_counter()
            view.scene.update(snap)
            ut.append(time.perf_counter() - t0)
        fig["scene_update_ms"] = 1e3 * statistics.median(ut)
        fig["browser_client"] = False
        if browser and browser_available():
            with headless_page(view.url, width=480, height=300) as page:
                page.wait_for_selector("canvas", timeout=30_000)
                deadline = time.monotonic() + 30.0
                while not view.server.get_clients() and time.monotonic() < deadline:
                    time.sleep(0.1)
                fig["browser_client"] = bool(view.server.get_clients())
                fig.update(_live_run(view, fac, samples=samples, rate=rate))
                fig["browser_console_errors"] = len(page.errors)
        else:
            fig.update(_live_run(view, fac, samples=samples, rate=rate))
    finally:
        view.stop()
    return fig


def bench(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    facility: Path = typer.Option(DEFAULT_FACILITY, "--facility", help="facility TOML (default the 30-zone one)"),
    builds: int = typer.Option(5, "--builds", help="scene builds to take the median of"),
    samples: int = typer.Option(300, "--samples", help="live samples (>= 200)"),
    rate: float = typer.Option(30.0, "--rate", help="live samples per second (30 zones at 1 Hz: 30)"),
    browser: bool = typer.Option(True, "--browser/--no-browser", help="connect a headless Chromium during the live run"),
) -> None:
    """3D view: scene build time of the 30-zone facility and live update latency from a Zenoh
    put to the scene update (p50/p99 over >= 200 samples), with a headless browser connected."""
    fig = run_benchmark(facility=facility, builds=builds, samples=samples, rate=rate, browser=browser)
    emit("canopy bench viewer", fig, json_out=json_out,
         notes=["live_update_*: publish wall time (attachment) -> return of the scene update that drew the sample",
                "scene_build_s: median FacilityScene build (layout + batched nodes) on a running server"])
