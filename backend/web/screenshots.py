"""Small PNG screenshots of the key web pages, for the documentation (``docs/img/``).

Run against a server with data (``canopy demo`` fills the default database; then ``canopy serve``)::

    python -m backend.web.screenshots --base-url http://127.0.0.1:8000 --out docs/img
    CANOPY_SCREENSHOT_PASSWORD=... python -m backend.web.screenshots --user demo-approver --only whatif

The agronomist's and approver's pages read routes that need a log-in: with ``--user`` (password
from ``CANOPY_SCREENSHOT_PASSWORD``, never on the command line) the script logs in and also
captures Recipes, the recipe editor, Approvals and, when the user sees a proposal with a finished what-if, that
proposal and its what-if result; ``--only`` captures just the named pages.

It drives Debian's Chromium (``chromium`` on PATH) through Playwright (a test extra, like the
browser tests), picks the first facility with zones for the Site and Zone pages and the first two
for Compare, waits until each page has loaded its data and saves the viewport as
``<page>.png``. A page that shows an error panel or logs a console error, or a PNG over
:data:`MAX_BYTES`, is an error (exit code 1): the pictures show the pages working.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path
from urllib.parse import quote, urlencode

import httpx

#: Largest PNG the documentation keeps [bytes].
MAX_BYTES = 150_000

#: Browser arguments of the test harness (tests/web/conftest.py): no network beyond the server.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


class ScreenshotError(RuntimeError):
    """A page could not be captured as it should look; the message says which and why."""


#: Environment variable holding the ``--user``'s password.
PASSWORD_ENV = "CANOPY_SCREENSHOT_PASSWORD"


def login(base_url: str, user: str, password: str) -> dict[str, str]:
    """The session cookies of ``user`` (``POST /api/v1/auth/login``); ScreenshotError if refused."""
    r = httpx.post(f"{base_url}/api/v1/auth/login", json={"name": user, "password": password}, timeout=30)
    if r.status_code != 200:
        raise ScreenshotError(f"log-in of {user!r} refused (HTTP {r.status_code}): {r.text[:300]}")
    return dict(r.cookies)


def pages(base_url: str, *, window: dict[str, str] | None = None,
          cookies: dict[str, str] | None = None) -> dict[str, str]:
    """Name -> path of each page to capture, chosen from the server's catalogue (and, with a
    logged-in user's ``cookies``, from the proposals that user sees)."""
    facilities = httpx.get(f"{base_url}/api/v1/facilities", timeout=30).raise_for_status().json()
    with_zones = []
    for f in facilities:
        zones = httpx.get(f"{base_url}/api/v1/facilities/{quote(f['id'], safe='')}/zones", timeout=30).json()
        if zones:
            with_zones.append((f["id"], zones))
    if not with_zones:
        raise ScreenshotError(f"{base_url} has no facility with zones: register and ingest some first (canopy demo)")
    q = ("?" + urlencode(window)) if window else ""
    fac, zones = with_zones[0]
    out = {"fleet": f"/ui/fleet{q}", "site": f"/ui/sites/{quote(fac, safe='')}{q}",
           "zone": f"/ui/sites/{quote(fac, safe='')}/zones/{quote(zones[0]['key'], safe='')}{q}"}
    if len(with_zones) >= 2:
        sites = urlencode([("site", with_zones[0][0]), ("site", with_zones[1][0]), *(window or {}).items()])
        out["compare"] = f"/ui/compare?{sites}"
    out["alarms"] = "/ui/alarms"
    out["login"] = "/login"
    out["scene"] = "/ui/scene"
    if cookies is not None:
        out["recipes"] = "/ui/recipes"
        out["approvals"] = "/ui/approvals"
        for f in facilities:  # the editor of the first facility running a recipe the user may read
            fid = quote(f["id"], safe="")
            r = httpx.get(f"{base_url}/api/v1/facilities/{fid}/recipe", cookies=cookies, timeout=30)
            if r.status_code == 200 and r.json()["current"]:
                out["propose"] = f"/ui/facilities/{fid}/propose"
                break
        props = httpx.get(f"{base_url}/api/v1/proposals", cookies=cookies, timeout=30).raise_for_status().json()
        simulated = [p for p in props if p.get("whatif") and p["whatif"]["status"] == "done"]
        if simulated:
            p = simulated[-1]
            out["proposal"] = f"/ui/proposals/{p['id']}"
            out["whatif"] = f"/ui/whatif/{p['whatif']['id']}"
    return out


def take(base_url: str, out_dir: Path, *, width: int = 1100, height: int = 760,
         window: dict[str, str] | None = None, chromium: str | None = None, timeout_s: float = 60.0,
         user: str | None = None, password: str | None = None, only: list[str] | None = None) -> list[Path]:
    """Capture :func:`pages` of ``base_url`` into ``out_dir`` (logged in as ``user`` when given;
    just the ``only`` pages when given); returns the PNG paths."""
    from playwright.sync_api import sync_playwright

    exe = chromium or shutil.which("chromium")
    if exe is None:
        raise ScreenshotError("chromium is not installed (apt-get install chromium)")
    cookies = login(base_url, user, password or "") if user else None
    todo = pages(base_url, window=window, cookies=cookies)
    if only:
        missing = [n for n in only if n not in todo]
        if missing:
            raise ScreenshotError(f"--only: expected page names of this server ({', '.join(todo)}), found "
                                  f"{', '.join(missing)}" + ("" if user else " (the workflow pages need --user)"))
        todo = {n: todo[n] for n in only}
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, headless=True, args=CHROMIUM_ARGS)
        try:
            ctx = browser.new_context(viewport={"width": width, "height": height}, device_scale_factor=1,
                                      base_url=base_url)
            ctx.set_default_timeout(timeout_s * 1000)
            if cookies:
                ctx.add_cookies([{"name": k, "value": v, "url": base_url} for k, v in cookies.items()])
            for name, path in todo.items():
                page = ctx.new_page()
                errors: list[str] = []
                page.on("console", lambda m, e=errors: e.append(m.text) if m.type == "error" else None)
                page.on("pageerror", lambda exc, e=errors: e.append(str(exc)))
                page.goto(path)
                page.wait_for_load_state("networkidle")
                page.wait_for_function("() => !document.body.innerText.includes('Loading')")
                shown = page.locator(".error").all_inner_texts()
                if shown or errors:
                    raise ScreenshotError(f"{name} page {path}: {'; '.join(shown + errors)}")
                target = out_dir / f"{name}.png"
                page.screenshot(path=str(target), type="png")
                page.close()
                size = target.stat().st_size
                if size > MAX_BYTES:
                    raise ScreenshotError(f"{target}: expected at most {MAX_BYTES} bytes, found {size}; "
                                          "use a smaller --width/--height")
                written.append(target)
        finally:
            browser.close()
    return written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m backend.web.screenshots", description=__doc__.split("\n\n")[0])
    ap.add_argument("--base-url", default="http://127.0.0.1:8000", help="a running Canopy server (canopy serve)")
    ap.add_argument("--out", type=Path, default=Path("docs/img"), help="folder for the PNG files")
    ap.add_argument("--start", help="window start passed to the pages (default: their own, the last week of data)")
    ap.add_argument("--end", help="window end passed to the pages")
    ap.add_argument("--width", type=int, default=1100, help="viewport width [px], 320..2000")
    ap.add_argument("--height", type=int, default=760, help="viewport height [px], 240..2000")
    ap.add_argument("--user", help=f"log in as this user (password from ${PASSWORD_ENV}) to capture the workflow pages")
    ap.add_argument("--only", help="comma-separated page names to capture (default: all)")
    a = ap.parse_args(argv)
    password = os.environ.get(PASSWORD_ENV)
    if a.user and not password:
        print(f"error: --user: expected the password in ${PASSWORD_ENV}, found it unset", file=sys.stderr)
        return 2
    only = [n.strip() for n in a.only.split(",") if n.strip()] if a.only else None
    for field, v in (("--width", a.width), ("--height", a.height)):
        lo = 320 if field == "--width" else 240
        if not lo <= v <= 2000:
            print(f"error: {field}: expected {lo}..2000 px, found {v}", file=sys.stderr)
            return 2
    window = {k: v for k, v in (("start", a.start), ("end", a.end)) if v}
    try:
        paths = take(a.base_url.rstrip("/"), a.out, width=a.width, height=a.height, window=window or None,
                     user=a.user, password=password, only=only)
    except (ScreenshotError, httpx.HTTPError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    for p in paths:
        print(f"{p} ({p.stat().st_size // 1000} kB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
