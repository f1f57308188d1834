"""The view in a real browser: headless Chromium loads it, the WebGL canvas shows the zones'
colours (not a blank canvas) and the page logs no console error."""

from __future__ import annotations

import base64
import io
import time

import numpy as np
import pytest

from viewer.app import FacilityView, load_facility_spec
from viewer.browser import browser_available, headless_page
from viewer.frames import Frames

pytestmark = [pytest.mark.browser, pytest.mark.network, pytest.mark.slow,
              pytest.mark.skipif(not browser_available(), reason="no Chromium or no Playwright here")]


Y0, Y1, X0, X1 = 160, 430, 70, 440  # below the notification (top left), above the axes gizmo
# (bottom left), left of the control panel (right) of an 800 x 500 shot


def _dry_mask(png: bytes) -> np.ndarray:
    """Dry-red pixels of the middle left of a shot."""
    from PIL import Image

    im = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)[Y0:Y1, X0:X1]
    r, g, b = im[..., 0], im[..., 1], im[..., 2]
    return (r > 140) & (r - g > 90) & (r - b > 70)


def _dry_pixels(png: bytes) -> int:
    return int(_dry_mask(png).sum())


@pytest.mark.timeout(120)
def test_view_renders_zone_colours_without_console_errors():
    fac = load_facility_spec("small-indoor-farm")
    z = [zz.id for zz in fac.zones]
    t0 = 1_750_000_000 * 10**9
    fr = Frames(fac.id, np.array([t0, t0 + 60 * 10**9]), z, {"vpd": np.full((2, 3), 1.0)},
                vpd_target_kpa=np.full((2, 3), 1.0))
    view = FacilityView(fac, fr, port=0, env_map=False)
    try:
        with headless_page(view.url, width=800, height=500, timeout_s=60) as page:
            page.wait_for_selector("canvas", timeout=60_000)
            deadline = time.monotonic() + 30
            while not view.server.get_clients() and time.monotonic() < deadline:
                time.sleep(0.1)
            assert view.server.get_clients(), "the page did not connect to the view's websocket"
            cdp = page.context.new_cdp_session(page)

            def shot() -> bytes:
                return base64.b64decode(cdp.send("Page.captureScreenshot", {"format": "png"})["data"])

            time.sleep(1.0)
            before = _dry_pixels(shot())  # every zone on target: near-white, no dry red
            # the first zone far above target: the dry colour must appear in the canvas
            dry = Frames(fac.id, np.array([t0]), z, {"vpd": np.array([[3.0, 1.0, 1.0]])},
                         vpd_target_kpa=np.full((1, 3), 1.0))
            from viewer.app import _Prepared

            view.scene.update(_Prepared(dry, fac, view.zone_ids).snapshot(0))
            after = 0
            deadline = time.monotonic() + 30
            while after < 150 and time.monotonic() < deadline:
                time.sleep(0.5)
                png = shot()
                after = _dry_pixels(png)
            assert before < 50, before
            assert after >= 150, after
            # clicking the red zone in the canvas selects it (click ray -> zone box)
            ys, xs = np.nonzero(_dry_mask(png))
            page.mouse.click(int(np.median(xs)) + X0, int(np.median(ys)) + Y0)
            deadline = time.monotonic() + 15
            # the click handler sets `selected` and then writes the readout (on viser's thread):
            # wait for both
            while (view.selected is None or f"Zone {z[0]}" not in view.readout.content) \
                    and time.monotonic() < deadline:
                time.sleep(0.1)
            assert view.selected == z[0]
            assert f"Zone {z[0]}" in view.readout.content
            assert page.errors == [], page.errors
    finally:
        view.stop()


@pytest.mark.timeout(120)
def test_what_if_difference_overlay_is_drawn_in_the_canvas():
    """A what-if view (current arm on the slider, proposed as the overlay, started in "difference"
    as ``canopy view --whatif --whatif-display difference`` does): the zone where the proposal is
    drier than the current recipe shows the dry colour, though the current arm is on target."""
    fac = load_facility_spec("small-indoor-farm")
    z = [zz.id for zz in fac.zones]
    t0 = 1_750_000_000 * 10**9
    t = np.array([t0, t0 + 900 * 10**9])
    cur = Frames(fac.id, t, z, {"vpd": np.full((2, 3), 1.0)}, vpd_target_kpa=np.full((2, 3), 1.0))
    prop = Frames(fac.id, t, z, {"vpd": np.array([[3.0, 1.0, 1.0]] * 2)}, vpd_target_kpa=np.full((2, 3), 1.0))
    view = FacilityView(fac, cur, port=0, env_map=False, compare=prop, overlay="difference")
    try:
        with headless_page(view.url, width=800, height=500, timeout_s=60) as page:
            page.wait_for_selector("canvas", timeout=60_000)
            deadline = time.monotonic() + 30
            while not view.server.get_clients() and time.monotonic() < deadline:
                time.sleep(0.1)
            assert view.server.get_clients(), "the page did not connect to the view's websocket"
            cdp = page.context.new_cdp_session(page)
            dry = 0
            deadline = time.monotonic() + 30
            while dry < 150 and time.monotonic() < deadline:
                time.sleep(0.5)
                dry = _dry_pixels(base64.b64decode(cdp.send("Page.captureScreenshot", {"format": "png"})["data"]))
            assert dry >= 150, dry
            # the overlay off: the current arm alone, on target, no dry colour
            view.overlay.value = False
            view.show_frame(view.index)
            clear = dry
            deadline = time.monotonic() + 30
            while clear >= 50 and time.monotonic() < deadline:
                time.sleep(0.5)
                clear = _dry_pixels(base64.b64decode(cdp.send("Page.captureScreenshot", {"format": "png"})["data"]))
            assert clear < 50, clear
            assert page.errors == [], page.errors
    finally:
        view.stop()
