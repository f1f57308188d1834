"""A headless Chromium page on a view (the browser test and ``canopy bench viewer``).

Uses Playwright's Python API with the system Chromium (``/usr/bin/chromium`` or ``$CHROMIUM``);
it never downloads a browser. WebGL runs on the software rasteriser (SwiftShader).
"""

from __future__ import annotations

import contextlib
import os
import shutil
from typing import Iterator

__all__ = ["CHROMIUM_ARGS", "browser_available", "chromium_path", "headless_page"]

CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
]


def chromium_path() -> str | None:
    """The Chromium executable, or None when there is none."""
    return os.environ.get("CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")


def browser_available() -> bool:
    """Whether a headless page can be opened: Chromium found and Playwright (a test extra) installed."""
    import importlib.util

    return chromium_path() is not None and importlib.util.find_spec("playwright") is not None


@contextlib.contextmanager
def headless_page(url: str, *, width: int = 1280, height: int = 800, timeout_s: float = 30.0) -> Iterator:
    """A Playwright page with ``url`` loaded and its console errors collected in ``page.errors``."""
    from playwright.sync_api import sync_playwright

    exe = chromium_path()
    if exe is None:
        raise RuntimeError("chromium: expected a Chromium executable on PATH or in $CHROMIUM, found none")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.errors = []  # type: ignore[attr-defined]
            page.on("console", lambda m: m.type == "error" and page.errors.append(m.text))
            page.on("pageerror", lambda e: page.errors.append(str(e)))
            page.set_default_timeout(timeout_s * 1000)
            page.goto(url, wait_until="load")
            yield page
        finally:
            browser.close()
