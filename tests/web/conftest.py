"""Real-browser harness for the web pages: Debian's Chromium driven by Playwright, the real app
served by uvicorn on a loopback port, and a small registered fleet with ingested telemetry.

* ``browser``: one headless Chromium for the session (``/usr/bin/chromium``, never a downloaded
  one); the tests are skipped, with the reason, only when no ``chromium`` is on PATH.
* ``web_world``: the demo fleet (``datasets/fleets/demo-fleet.toml``) registered and one day of
  constructed 1-minute telemetry per zone ingested (archive, rollups, a rule alarm); the tables are
  emptied afterwards.
* ``live_server``: ``create_app(engine)`` on ``127.0.0.1:<free port>`` in a thread (start and stop
  bounded); its base URL.
* ``page``: a fresh page whose console errors, uncaught exceptions and requests to any other host
  are collected; a test fails if any is left unclaimed (``page.console.expect(pattern)`` claims the
  ones a test causes on purpose).
"""

from __future__ import annotations

import re
import shutil
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import pytest

from backend.db.engine import make_engine

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]

T0 = int(datetime(2025, 6, 1, tzinfo=timezone.utc).timestamp())  # [s]
MINUTES = 1440  # one day of 1-minute samples per zone
HOT = slice(600, 630)  # minutes of demo-nv-flower/flower-a-01 at 31 °C (one rule alarm)
OTHER = {"co2": 800.0, "ppfd": 300.0, "vwc": 50.0, "sub_ec": 2.0, "sub_t": 22.0, "sol_ec": 2.0, "sol_ph": 5.8,
         "dp": 2.0, "leaf_t": 23.0, "power": 1000.0, "flow": 2.0}


def _write(entry, path: Path, k: int) -> None:
    """One day per zone: air T with a diurnal swing (site k a little warmer), RH so that VPD
    follows the recipe target plus a site-specific offset, CO2 rising by day, the rest constant."""
    from fleet import benchmark as fb
    from twin.psychro import rh_for_vpd
    from twin.sensors.measurement import point_infos
    from twin.telemetry.writer import TelemetryWriter

    spec = entry.facility
    minute = np.arange(MINUTES)
    with TelemetryWriter(path, facility_id=entry.id, fleet="demo-fleet", seed=0, generator_version="test-web",
                         spec_toml=entry.spec_toml) as w:
        for zi, z in enumerate(spec.zones):
            pts = z.sensor_points()
            w.add_zone(z.id, point_infos(pts))
            target, _ = fb.vpd_targets(spec.recipes[z.recipe], day_at_start=z.crop.day_at_start, cycle_start_s=T0,
                                       start_s=T0, n_minutes=MINUTES, time_zone=spec.location.time_zone)
            t_air = 23.0 + 0.5 * k + 2.0 * np.sin(2 * np.pi * minute / 1440.0) + 0.1 * zi
            if entry.id == "demo-nv-flower" and z.id == "flower-a-01":
                t_air[HOT] = 31.0
            rh = rh_for_vpd(t_air, target + 0.03 * (k + 1) * np.where(minute % 2 == 0, 1.0, -1.0))
            co2 = 700.0 + 200.0 * (np.sin(2 * np.pi * minute / 1440.0) > 0)
            vals = np.empty((MINUTES, len(pts)))
            for j, p in enumerate(pts):
                vals[:, j] = (t_air if p.quantity == "air_t" else rh if p.quantity == "air_rh"
                              else co2 if p.quantity == "co2" else OTHER[p.quantity])
            t_ns = (T0 + 60 * minute.astype(np.int64)) * 10**9
            w.write_block(z.id, t_ns, vals.astype(np.float32))


@pytest.fixture(scope="package")
def db_url(clone_database):
    """One database for the pages' package (``web_world`` is package-scoped)."""
    with clone_database() as url:
        yield url


@pytest.fixture(scope="package")
def engine(db_url):
    eng = make_engine(db_url)
    yield eng
    eng.dispose()


@pytest.fixture(scope="package")
def web_world(engine, tmp_path_factory, ingested_demo_fleet):
    """The demo fleet with one day of telemetry; ``{"store", "fleet", "start", "end"}``."""
    with ingested_demo_fleet(engine, tmp_path_factory.mktemp("web"), _write, also_truncate=("model_registry",)) as w:
        yield {"store": w["store"], "fleet": w["fleet"], "start": "2025-06-01T00:00:00Z", "end": "2025-06-02T00:00:00Z"}


def serve(app, *, start_timeout_s: float = 20.0):
    """Run ``app`` with uvicorn on a free loopback port in a daemon thread; returns (server, thread, base URL)."""
    import socket

    import uvicorn

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    # lifespan off: the app's shutdown disposes its engine, which is the session's shared one
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, name=f"uvicorn-{port}", daemon=True)
    thread.start()
    deadline = time.monotonic() + start_timeout_s
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            server.should_exit = True
            raise RuntimeError(f"uvicorn did not start on 127.0.0.1:{port} within {start_timeout_s} s")
        time.sleep(0.02)
    return server, thread, f"http://127.0.0.1:{port}"


@pytest.fixture(scope="package")
def live_server(web_world, engine):
    """The real app on a loopback port, reading ``web_world``'s archive; its base URL."""
    from backend.api.app import create_app

    app = create_app(engine)
    app.state.archive = web_world["store"]
    server, thread, base = serve(app)
    yield base
    server.should_exit = True
    thread.join(timeout=10)
    assert not thread.is_alive(), "uvicorn did not stop within 10 s"


@pytest.fixture(scope="session")
def browser():
    """Headless Debian Chromium through Playwright (no browser download)."""
    exe = shutil.which("chromium")
    if exe is None:
        pytest.skip("chromium is not installed (apt-get install chromium; `make test` does it when run as root)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=exe, headless=True, args=CHROMIUM_ARGS, timeout=30_000)
        yield b
        b.close()


class ConsoleWatch:
    """Console errors, uncaught page exceptions and off-host requests of one page."""

    def __init__(self, page, base_host: str) -> None:
        self.problems: list[str] = []
        self._host = base_host
        page.on("console", self._console)
        page.on("pageerror", lambda exc: self.problems.append(f"uncaught exception: {exc}"))
        page.on("request", self._request)

    def _console(self, msg) -> None:
        if msg.type == "error":
            loc = msg.location or {}
            self.problems.append(f"console error: {msg.text} ({loc.get('url', '')})")

    def _request(self, req) -> None:
        host = urlsplit(req.url).hostname
        if req.url.startswith(("data:", "blob:", "about:")) or host == self._host:
            return
        self.problems.append(f"request to another host: {req.url}")

    def expect(self, pattern: str) -> list[str]:
        """Claim (remove and return) the problems matching ``pattern``; at least one must match."""
        rx = re.compile(pattern)
        hit = [p for p in self.problems if rx.search(p)]
        assert hit, f"expected a console message matching {pattern!r}; got {self.problems}"
        self.problems = [p for p in self.problems if p not in hit]
        return hit

    def check(self) -> None:
        assert not self.problems, "the page reported:\n" + "\n".join(self.problems)


@pytest.fixture
def page(browser, live_server):
    ctx = browser.new_context(viewport={"width": 1280, "height": 900}, base_url=live_server)
    ctx.set_default_timeout(30_000)  # the KPI routes take seconds on 2 busy cores
    pg = ctx.new_page()
    pg.console = ConsoleWatch(pg, urlsplit(live_server).hostname)
    yield pg
    try:
        pg.console.check()
    finally:
        ctx.close()


@pytest.fixture(scope="session")
def serve_app():
    """:func:`serve` for a module's own app (one with a database of its own)."""
    return serve


@pytest.fixture
def page_at(browser):
    """``page_at(base_url)``: a fresh page on that server, watched like ``page``; every page it
    made is checked (no unclaimed console error, exception or off-host request) and closed after."""
    made = []

    def make(base_url: str):
        ctx = browser.new_context(viewport={"width": 1280, "height": 900}, base_url=base_url)
        ctx.set_default_timeout(30_000)
        pg = ctx.new_page()
        pg.console = ConsoleWatch(pg, urlsplit(base_url).hostname)
        made.append((ctx, pg))
        return pg

    yield make
    try:
        for _ctx, pg in made:
            pg.console.check()
    finally:
        for ctx, _pg in made:
            ctx.close()
