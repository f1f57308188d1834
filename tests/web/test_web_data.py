"""The pages' server side without a browser: the window and resolution a page picks, the
page-data routes (zone climate, site trend) against the telemetry API's own numbers, the page
responses (status, error text, security headers, navigation) and the vendored assets."""

from __future__ import annotations

import hashlib
import re
import tomllib
from datetime import datetime, timezone
from fnmatch import fnmatch
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.web import STATIC_DIR
from backend.web.data import BadPageQuery, page_window, resolution_for
from backend.web.pages import CSP, NAV
from twin.psychro import vpd_air_kpa

pytestmark = pytest.mark.network

ROOT = Path(__file__).resolve().parents[2]
WEB = ROOT / "backend" / "web"


@pytest.mark.parametrize("span_s, res", [(60, "1m"), (2 * 86_400, "1m"), (2 * 86_400 + 60, "15m"),
                                         (31 * 86_400, "15m"), (31 * 86_400 + 60, "1h"), (366 * 86_400, "1h")])
def test_resolution_keeps_every_window_under_nine_thousand_buckets(span_s, res):
    assert resolution_for(span_s) == res
    bucket_s = {"1m": 60, "15m": 900, "1h": 3600}[res]
    assert span_s / bucket_s <= 8_784


def test_default_window_is_the_stored_data_and_bad_bounds_name_the_field(web_world, engine):
    with engine.connect() as conn:
        w = page_window(conn, None, None)
        assert (w.start, w.end) == (datetime(2025, 6, 1, tzinfo=timezone.utc), datetime(2025, 6, 2, tzinfo=timezone.utc))
        assert (w.start_param, w.end_param, w.resolution, w.defaulted) == (
            "2025-06-01T00:00:00Z", "2025-06-02T00:00:00Z", "1m", True)
        assert w.form_value("end") == "2025-06-02T00:00"
        w = page_window(conn, "2025-05-01T00:00", None)  # given text goes to the API unchanged
        assert (w.start_param, w.resolution) == ("2025-05-01T00:00", "1h")
        with pytest.raises(BadPageQuery, match=r"^start: expected an ISO 8601 date-time .* found 'June'$"):
            page_window(conn, "June", None)
        with pytest.raises(BadPageQuery, match=r"^end: expected a time after start 2025-06-02T00:00:00Z, found 2025-06-01T00:00:00Z$"):
            page_window(conn, "2025-06-02T00:00Z", "2025-06-01T00:00Z")
        with pytest.raises(BadPageQuery, match=r"^window: expected at most 3660 days, found 3661 days$"):
            page_window(conn, "2015-01-01T00:00Z", "2025-01-09T00:00Z")


def _zone_id(base: str, fac: str, key: str) -> int:
    (z,) = [z for z in httpx.get(f"{base}/api/v1/facilities/{fac}/zones", timeout=10).json() if z["key"] == key]
    return z["id"]


def _api_mean(base: str, zone_id: int, quantity: str, params: dict, resolution: str) -> np.ndarray:
    pts = [p for p in httpx.get(f"{base}/api/v1/zones/{zone_id}/points", timeout=10).json() if p["quantity"] == quantity]
    cols = [httpx.get(f"{base}/api/v1/telemetry", params={**params, "point": p["id"], "resolution": resolution},
                      timeout=30).json()["columns"]["mean"] for p in pts]
    return np.mean(np.array(cols, dtype=float), axis=0)


@pytest.mark.parametrize("params, resolution, n", [
    ({"start": "2025-06-01T00:00:00Z", "end": "2025-06-02T00:00:00Z"}, "1m", 1440),
    ({"start": "2025-05-15T00:00:00Z", "end": "2025-06-14T00:00:00Z"}, "15m", 96),
    ({"start": "2025-01-01T00:00:00Z", "end": "2026-01-01T00:00:00Z"}, "1h", 24)])
def test_zone_climate_is_the_zone_mean_of_the_rollups_with_vpd_from_twin_psychro(live_server, params, resolution, n):
    zid = _zone_id(live_server, "demo-nv-flower", "flower-a-01")
    doc = httpx.get(f"{live_server}/ui/data/zones/{zid}/climate", params=params, timeout=30).json()
    assert doc["resolution"] == resolution and len(doc["t"]) == n
    s = {x["key"]: x for x in doc["series"]}
    assert [(k, s[k]["unit"]) for k in s] == [("air_t", "°C"), ("air_rh", "%"), ("vpd", "kPa"), ("co2", "ppm")]
    t = np.array(s["air_t"]["values"])
    rh = np.array(s["air_rh"]["values"])
    np.testing.assert_allclose(t, _api_mean(live_server, zid, "air_t", params, resolution), atol=1e-4)
    np.testing.assert_allclose(rh, _api_mean(live_server, zid, "air_rh", params, resolution), atol=1e-4)
    np.testing.assert_allclose(np.array(s["vpd"]["values"]), vpd_air_kpa(t, rh), atol=2e-4)
    if resolution == "1m":
        assert max(t) == pytest.approx(31.0, abs=1e-4)  # the hot half hour is in the 1-minute means
        assert doc["t"][0] == int(datetime(2025, 6, 1, tzinfo=timezone.utc).timestamp())


def test_site_trend_is_the_mean_over_its_zones(live_server):
    day = {"start": "2025-06-01T00:00:00Z", "end": "2025-06-02T00:00:00Z"}
    zones = httpx.get(f"{live_server}/api/v1/facilities/demo-fl-lettuce/zones", timeout=10).json()
    per_zone = [{x["key"]: x["values"] for x in httpx.get(f"{live_server}/ui/data/zones/{z['id']}/climate",
                                                          params=day, timeout=30).json()["series"]} for z in zones]
    doc = httpx.get(f"{live_server}/ui/data/facilities/demo-fl-lettuce/trend", params=day, timeout=30).json()
    assert doc["zones"] == 3 and doc["zone_keys"] == [z["key"] for z in zones] and len(doc["t"]) == 1440
    for x in doc["series"]:
        np.testing.assert_allclose(x["values"], np.mean([z[x["key"]] for z in per_zone], axis=0), atol=2e-4)


def test_page_data_routes_refuse_unknown_ids_and_bad_windows_in_the_apis_shape(live_server):
    r = httpx.get(f"{live_server}/ui/data/zones/999999/climate", timeout=10)
    assert (r.status_code, r.json()) == (404, {"detail": "unknown zone id 999999", "error": "NotFound"})
    r = httpx.get(f"{live_server}/ui/data/zones/99999999999/climate", timeout=10)
    assert r.status_code == 404
    r = httpx.get(f"{live_server}/ui/data/facilities/nope/trend", timeout=10)
    assert (r.status_code, r.json()["detail"]) == (404, "unknown facility 'nope'")
    r = httpx.get(f"{live_server}/ui/data/facilities/demo-fl-lettuce/trend", params={"start": "soon"}, timeout=10)
    assert r.status_code == 422 and r.json()["detail"].startswith("start: expected an ISO 8601 date-time")


def test_pages_are_sent_with_a_self_only_content_security_policy(live_server):
    r = httpx.get(f"{live_server}/ui/fleet", timeout=10)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert r.headers["content-security-policy"] == CSP and "script-src 'self';" in CSP
    assert not re.search(r"(src|href)=\"(https?:)?//", r.text)  # nothing from another origin


@pytest.mark.parametrize("path, status, message", [
    ("/ui/fleet?start=June", 422, "start: expected an ISO 8601 date-time such as 2025-06-01T00:00Z, found &#39;June&#39;"),
    ("/ui/sites/demo-fl-lettuce?start=2025-06-02T00:00&end=2025-06-01T00:00", 422, "end: expected a time after start"),
    ("/ui/sites/demo-fl-lettuce/zones/nope", 404, "unknown zone &#39;nope&#39; of facility &#39;demo-fl-lettuce&#39;"),
    ("/ui/compare?site=demo-fl-lettuce&site=nope", 422, "site: expected registered facility ids (demo-fl-lettuce, "
                                                        "demo-mi-greenhouse, demo-nv-flower, demo-oh-vertical), found &#39;nope&#39;"),
])
def test_a_page_with_a_bad_parameter_says_which_and_why(live_server, path, status, message):
    r = httpx.get(f"{live_server}{path}", timeout=10)
    assert r.status_code == status
    assert '<div class="error" role="alert">' in r.text and message in r.text


def test_login_follows_only_paths_on_this_server(live_server):
    for given, kept in [("/ui/alarms?x=1", "/ui/alarms?x=1"), ("//evil.example/", "/"), ("https://evil.example/", "/"),
                        ("/\\evil.example", "/")]:
        r = httpx.get(f"{live_server}/login", params={"next": given}, timeout=10)
        assert f'data-next="{kept.replace("&", "&amp;")}"' in r.text, given


def test_nav_links_the_pages_an_app_has_and_greys_out_the_others(engine):
    from fastapi import FastAPI

    from backend.web.pages import router as pages_router

    bare = FastAPI()  # the fleet manager's pages only: the other parts' nav entries are greyed out
    bare.include_router(pages_router)
    with TestClient(bare) as c:
        html = c.get("/login").text
        assert '<a href="/ui/fleet">Fleet</a>' in html
        assert '<span class="nav-off" aria-disabled="true" title="not part of this server yet">Recipes</span>' in html
    assert [n.label for n in NAV] == ["Fleet", "Sites compare", "Alarms", "Recipes", "Approvals", "3D view"]
    app = create_app(engine)  # the whole app has every page: every entry is a link
    with TestClient(app) as c:
        html = c.get("/ui/alarms").text
        assert '<a href="/ui/fleet">Fleet</a>' in html and '<a href="/ui/alarms" aria-current="page">Alarms</a>' in html
        for href, label in (("/ui/recipes", "Recipes"), ("/ui/approvals", "Approvals"), ("/ui/scene", "3D view")):
            assert f'<a href="{href}">{label}</a>' in html
        assert "nav-off" not in html
        # without a session cookie: the log-in link, and no call to /api/v1/auth/me
        assert 'data-auth-me="0"' in html and "Log in</a>" in html
        c.cookies.set("canopy_session", "abc")
        assert 'data-auth-me="1"' in c.get("/ui/fleet").text  # a cookie: the page asks who it is


def test_vendored_uplot_matches_its_readme_and_is_installed_as_package_data():
    readme = (STATIC_DIR / "vendor" / "uplot" / "README.md").read_text()
    listed = dict((name, digest) for digest, name in re.findall(r"^([0-9a-f]{64})  (\S+)$", readme, flags=re.M))
    assert sorted(listed) == ["LICENSE", "uPlot.esm.js", "uPlot.min.css"]
    for name, digest in listed.items():
        assert hashlib.sha256((STATIC_DIR / "vendor" / "uplot" / name).read_bytes()).hexdigest() == digest, name
    assert "version 1.6.32" in readme and "MIT" in readme
    patterns = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["backend.web"]
    shipped = [p for p in WEB.rglob("*") if p.is_file() and p.suffix in (".html", ".css", ".js", ".md", "")
               and "__pycache__" not in p.parts]
    for p in shipped:
        rel = p.relative_to(WEB).as_posix()
        assert any(fnmatch(rel, pat) and rel.count("/") == pat.count("/") for pat in patterns), rel


def test_every_asset_a_template_or_module_names_is_served(live_server):
    names = set()
    for p in list((WEB / "templates").glob("*.html")):
        names |= set(re.findall(r'"(/ui/static/[^"]+)"', p.read_text()))
    for p in (STATIC_DIR / "js").glob("*.js"):
        text = p.read_text()
        # nothing fetched from elsewhere (the SVG namespace is a name, never requested)
        assert not re.search(r"https?://", text.replace('"http://www.w3.org/2000/svg"', "")), p.name
        names |= {f"/ui/static/js/{m}" for m in re.findall(r'from "\./([^"]+)"', text)}
        names |= {"/ui/static/" + m for m in re.findall(r'from "\.\./([^"]+)"', text)}
    assert "/ui/static/vendor/uplot/uPlot.esm.js" in names and len(names) > 10
    for n in sorted(names):
        assert httpx.get(f"{live_server}{n}", timeout=10).status_code == 200, n


def test_bench_web_times_what_each_page_asks_for(web_world, db_url, monkeypatch):
    import json

    import typer
    from typer.testing import CliRunner

    from backend.config import get_settings
    from backend.web.bench import bench

    monkeypatch.setenv("DATABASE_URL", db_url)
    monkeypatch.setenv("CANOPY_ARCHIVE_DIR", str(web_world["store"].root))
    get_settings.cache_clear()
    app = typer.Typer()
    app.command()(bench)
    try:
        r = CliRunner().invoke(app, ["--from", web_world["start"], "--to", web_world["end"], "--json"])
    finally:
        get_settings.cache_clear()
    assert r.exit_code == 0, r.output
    fig = json.loads(r.output)
    assert fig["resolution"] == "1m" and fig["zone_buckets"] == 1440 and fig["facilities"] == 4
    assert fig["fleet_requests"] == 3 + 4 and fig["zone_requests"] == 3
    for page in ("fleet", "site", "zone", "alarms"):
        assert fig[f"{page}_wall_s"] > 0 and fig[f"{page}_again_wall_s"] > 0 and fig[f"{page}_bytes"] > 1000
        assert fig[f"{page}_refused"] == 0
