"""The web pages in a real Chromium against the real app and a registered fleet with telemetry
(tests/web/conftest.py): each page loads with no console error and no request to another host,
the Fleet page shows the API's KPI numbers, the zone page draws its plots, the navigation is
reachable by keyboard and an API's refusal is shown on the page in the API's words."""

from __future__ import annotations

import httpx
import pytest

pytestmark = [pytest.mark.browser, pytest.mark.network]

DAY = {"start": "2025-06-01T00:00:00Z", "end": "2025-06-02T00:00:00Z"}
ZONE = "/ui/sites/demo-nv-flower/zones/flower-a-01"
PAGES = {  # the Fleet page is loaded (and checked the same way) by its own test below
    "site": "/ui/sites/demo-fl-lettuce",
    "zone": ZONE,
    "compare": "/ui/compare?site=demo-fl-lettuce&site=demo-nv-flower",
    "alarms": "/ui/alarms",
    "login": "/login",
}


def _settled(page) -> None:
    """Wait until no page module is still loading (every 'Loading…' placeholder replaced)."""
    page.wait_for_load_state("networkidle", timeout=60_000)
    page.wait_for_function("() => !document.body.innerText.includes('Loading')", timeout=60_000)


@pytest.mark.parametrize("name", list(PAGES))
def test_page_loads_without_console_errors(page, name):
    r = page.goto(PAGES[name])
    assert r.status == 200
    _settled(page)
    assert page.locator("nav[aria-label=Main] a", has_text="Fleet").count() == 1
    assert page.locator(".error").count() == 0, page.locator(".error").all_inner_texts()
    page.console.check()


def test_home_redirects_to_the_fleet_page(page):
    r = page.goto("/", wait_until="commit")
    assert r.status == 200 and r.request.redirected_from.url.endswith("/")
    assert page.url.endswith("/ui/fleet")


@pytest.mark.slow  # the KPI and ranking routes take seconds on 2 busy cores
def test_fleet_page_lists_every_facility_with_its_kpi_numbers(page, live_server):
    kpis = httpx.get(f"{live_server}/api/v1/sites/kpis", params=DAY, timeout=60).json()
    ranking = httpx.get(f"{live_server}/api/v1/sites/ranking", params=DAY, timeout=60).json()
    r = page.goto("/ui/fleet")
    assert r.status == 200
    _settled(page)
    assert page.locator(".error").count() == 0, page.locator(".error").all_inner_texts()
    page.console.check()  # no console error, exception or off-host request while it loaded
    rows = page.locator("#fleet-kpis tbody tr")
    assert sorted(rows.evaluate_all("rs => rs.map(r => r.dataset.facility)")) == sorted(
        s["facility_id"] for s in kpis["sites"])
    rank = {r["facility_id"]: r for r in ranking["ranking"]}
    for s in kpis["sites"]:
        row = page.locator(f"#fleet-kpis tr[data-facility='{s['facility_id']}']")
        cell = lambda k: row.locator(f"td[data-kpi='{k}']").inner_text()  # noqa: E731
        assert cell("energy_kwh_m2") == f"{s['energy_kwh_m2']:.2f}"
        assert cell("vpd_sigma_kpa") == f"{s['vpd_sigma_kpa']:.3f}"
        assert cell("vpd_in_band") == f"{100 * s['vpd_in_band']:.1f} %"
        assert cell("alarms") == str(s["alarms"])
        r = rank[s["facility_id"]]
        assert row.locator("td").first.inner_text() == str(r["rank"])
        assert ", ".join(r["peer_group"]["peers"]) in row.inner_text()
        for reason in r["reasons"]:  # folded away under "behind on N" until opened
            assert reason in row.text_content()
        if r["reasons"]:
            assert row.locator("td.reasons summary").inner_text() == f"behind on {len(r['behind_on'])}"
    nv = page.locator("#fleet-kpis tr[data-facility='demo-nv-flower'] td[data-kpi='alarms']").inner_text()
    assert nv == "1"  # the 30 minutes at 31 °C: one alarm of rule nv-hot
    # drill-down: the site link, and a zone link from the site's trend card
    page.wait_for_selector("#fleet-trends article[data-facility='demo-nv-flower'] summary")
    page.locator("#fleet-trends article[data-facility='demo-nv-flower'] summary").click()
    page.locator("#fleet-trends article[data-facility='demo-nv-flower'] a", has_text="flower-a-01").click()
    page.wait_for_url("**/ui/sites/demo-nv-flower/zones/flower-a-01?*")
    _settled(page)
    assert page.locator("#zone-plots figure canvas").count() == 4


def _series_pixels(page, selector: str) -> list[int]:
    """For each canvas under ``selector``: how many of its pixels are coloured (a series' line;
    uPlot draws axes, grid and labels in greys)."""
    return page.locator(selector).evaluate_all("""cs => cs.map(c => {
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0;
        for (let i = 0; i < d.length; i += 4)
            if (d[i + 3] > 200 && Math.max(d[i], d[i + 1], d[i + 2]) - Math.min(d[i], d[i + 1], d[i + 2]) > 50) n++;
        return n; })""")


def test_zone_page_draws_t_rh_vpd_and_co2_with_units(page):
    page.goto(ZONE)
    _settled(page)
    figs = page.locator("#zone-plots figure")
    assert figs.locator("figcaption").all_inner_texts() == [
        "Air temperature [°C]", "Relative humidity [%]", "VPD [kPa]", "CO₂ [ppm]"]
    pixels = _series_pixels(page, "#zone-plots figure canvas")
    assert len(pixels) == 4 and min(pixels) > 200, pixels  # a drawn line, not an empty frame
    label = figs.first.get_attribute("aria-label")
    assert "1440 points from 2025-06-01 00:00 to 2025-06-01 23:59 UTC" in label
    assert "1m rollups" in page.locator("#zone-status").inner_text()
    assert "100.0 %" in page.locator("#zone-coverage").inner_text()


def test_zone_page_of_a_window_without_data_says_so_instead_of_plotting(page):
    page.goto(f"{ZONE}?start=2024-01-01T00:00&end=2024-01-02T00:00")
    _settled(page)
    assert page.locator("#zone-plots figure").count() == 4
    assert page.locator("#zone-plots canvas").count() == 0
    assert page.locator("#zone-plots .empty").count() == 4


def test_compare_page_overlays_the_chosen_sites(page):
    page.goto(PAGES["compare"])
    _settled(page)
    heads = page.locator("#compare-kpis thead th").all_inner_texts()
    assert heads == ["KPI", "demo-fl-lettuce", "demo-nv-flower"]
    vpd = page.locator("#compare-plots figure").first
    assert vpd.locator("figcaption").inner_text().startswith("VPD")
    legend = vpd.locator(".u-legend").inner_text()
    assert "demo-fl-lettuce" in legend and "demo-nv-flower" in legend
    assert min(_series_pixels(page, "#compare-plots canvas")) > 200


def test_alarm_page_shows_the_rule_alarm_and_every_anomaly_category(page, live_server):
    summary = httpx.get(f"{live_server}/api/v1/anomalies/summary", timeout=10).json()
    page.goto("/ui/alarms?source=rule")
    _settled(page)
    cats = page.locator("#anomaly-summary tbody tr").evaluate_all("rs => rs.map(r => r.dataset.category)")
    assert cats == list(summary["categories"])
    rows = page.locator("#alarm-table tbody tr")
    assert rows.count() == 1
    text = rows.first.inner_text()
    assert "demo-nv-flower" in text and "flower-a-01" in text and "nv-hot" in text and "31.00 degC" in text
    assert page.locator("select[name=source]").input_value() == "rule"
    page.goto("/ui/alarms?source=anomaly")
    _settled(page)
    assert page.locator("#alarm-table tbody tr").count() == 0
    assert page.locator("#alarm-status").inner_text() == "No alarm matches these filters."


def test_alarm_page_shows_a_facility_level_drift_alarm_with_its_rollback(page, engine):
    """A drift alarm has no zone: the list renders it (zone cell "whole facility"), with the live
    KPI against its band and a link to roll the proposal back; the rows are removed afterwards."""
    import sqlalchemy as sa
    from sqlalchemy.orm import Session

    from backend import recipes, workflow
    from backend.db.models_alarms import Alarm
    from backend.db.models_workflow import FacilityRecipe, Proposal, RecipeVersion
    from backend.drift import store_drift_alarms
    from backend.principal import Principal

    fac, root = "demo-nv-flower", Principal("root", {"admin": None})
    with Session(engine) as s, s.begin():
        recipes.import_library(s, root)
        recipes.assign(s, root, fac, "lettuce-butterhead", reason="drift alarm page test")
        body = recipes.current_recipe(s, fac).body
        body = {**body, "stages": [dict(st) for st in body["stages"]]}
        body["stages"][1]["vpd_day_kpa"] = 1.0
        p = workflow.propose(s, root, fac, body)
        p.state = "deployed"
        pid = p.id
        ((_, aid),) = store_drift_alarms(s, proposal_id=pid, facility_id=fac, whatif_id=1, since_ns=10**18,
                                         checked_ns=10**18 + 3_600 * 10**9,
                                         outside=[{"kpi": "t_mean_c", "live": 24.05, "band": [20.5, 23.5]}])
    try:
        page.goto("/ui/alarms?source=drift")
        _settled(page)
        rows = page.locator("#alarm-table tbody tr")
        assert rows.count() == 1
        cells = rows.first.locator("td").all_inner_texts()
        assert cells[2:5] == [fac, "whole facility", "drift"]
        assert "recipe_drift: t_mean_c 24" in cells[5] and f"roll back proposal {pid}" in cells[5]
        assert cells[7] == "24.05 °C vs [20.50, 23.50]"
        assert rows.first.locator(f"a[data-rollback='{pid}']").get_attribute("href") == f"/ui/approvals/{pid}"
        page.goto("/ui/alarms")  # every source together: the zone-less row among the rule alarm's
        _settled(page)
        assert page.locator(f"#alarm-table tbody tr[data-alarm='{aid}']").count() == 1
        assert page.locator("#alarm-table tbody tr").count() == 2
    finally:
        with Session(engine) as s, s.begin():
            s.execute(sa.delete(Alarm).where(Alarm.id == aid))
            s.execute(sa.delete(Proposal).where(Proposal.id == pid))
            s.execute(sa.delete(FacilityRecipe).where(FacilityRecipe.facility_id == fac))
            s.execute(sa.delete(RecipeVersion))


def test_keyboard_reaches_every_nav_link_and_follows_one(page):
    page.goto("/ui/alarms")
    _settled(page)
    seen = []
    for _ in range(12):
        page.keyboard.press("Tab")
        seen.append(page.evaluate("() => document.activeElement.textContent.trim()"))
        if seen[-1] == "Alarms":
            break
    assert seen[:5] == ["Skip to content", "Canopy", "Fleet", "Sites compare", "Alarms"]
    style = page.evaluate("() => getComputedStyle(document.activeElement).outlineStyle")
    assert style != "none"  # the focused link is visibly marked
    page.keyboard.press("Shift+Tab")
    assert page.evaluate("() => document.activeElement.textContent.trim()") == "Sites compare"
    page.keyboard.press("Enter")
    page.wait_for_url("**/ui/compare")
    assert page.locator("nav a[aria-current=page]").inner_text() == "Sites compare"
    assert page.locator("#compare-hint").inner_text() == "Choose two or more sites above to compare them."


def test_api_refusal_is_shown_with_the_apis_message(page, live_server):
    bad = {"start": "2025-06-01T00:00:30Z", "end": DAY["end"]}  # the KPI API wants whole minutes
    api = httpx.get(f"{live_server}/api/v1/sites/kpis", params=bad, timeout=10)
    assert api.status_code == 422
    page.goto("/ui/fleet?start=2025-06-01T00:00:30Z&end=2025-06-02T00:00:00Z")
    page.wait_for_selector("#fleet-status .error")
    panel = page.locator("#fleet-status .error")
    assert panel.get_attribute("role") == "alert"
    assert page.locator("#fleet-status .error-detail").inner_text() == api.json()["detail"]
    assert "HTTP 422" in panel.inner_text()
    page.console.expect("status of 422")
    # the trends do not need the KPIs: all four sites are still drawn
    page.wait_for_function("() => document.querySelectorAll('#fleet-trends article canvas').length == 8")


def test_a_year_on_the_fleet_page_draws_hourly_trends_and_its_kpis_from_the_hourly_rollups(page, live_server):
    year = {"start": "2025-01-01T00:00:00Z", "end": "2026-01-01T00:00:00Z"}
    api = httpx.get(f"{live_server}/api/v1/sites/kpis", params=year, timeout=60)
    assert api.status_code == 200, api.text
    assert api.json()["resolution"] == "1h" and api.json()["minutes"] == 365 * 1440
    page.goto("/ui/fleet?start=2025-01-01T00:00:00Z&end=2026-01-01T00:00:00Z")
    _settled(page)
    assert page.locator("#fleet-kpis tbody tr").count() == 4
    assert "hourly rollups" in page.locator("#fleet-window-note").inner_text()
    page.wait_for_function("() => document.querySelectorAll('#fleet-trends article canvas').length == 8")
    captions = page.locator("#fleet-trends figcaption").all_inner_texts()
    assert captions[:2] == ["VPD (1h) [kPa]", "Air temperature (1h) [°C]"]


def test_unknown_site_and_bad_filter_are_shown_with_the_apis_message(page, live_server):
    page.goto("/ui/sites/no-such-site")
    page.wait_for_selector("#site-info .error")
    assert page.locator("#site-info .error-detail").inner_text() == "unknown facility 'no-such-site'"
    page.console.expect("status of 404")
    api = httpx.get(f"{live_server}/api/v1/alarms", params={"limit": "0"}, timeout=10).json()
    page.goto("/ui/alarms?limit=0")
    page.wait_for_selector("#alarm-status .error")
    detail = page.locator("#alarm-status .error-detail").inner_text()
    assert detail.startswith("limit: ") and api["detail"][0]["msg"] in detail
    page.console.expect("status of 422")


def test_login_page_shows_the_apis_refusal(page, live_server):
    api = httpx.post(f"{live_server}/api/v1/auth/login", json={"name": "nobody", "password": "wrong"}, timeout=10)
    assert api.status_code >= 400
    page.goto("/login?next=/ui/alarms")
    page.get_by_label("Name").fill("nobody")
    page.get_by_label("Password").fill("wrong")
    page.get_by_role("button", name="Log in").click()
    page.wait_for_selector("#login-status .error")
    assert page.locator("#login-status .error-detail").inner_text() == api.json()["detail"]
    assert page.url.endswith("/login?next=/ui/alarms")  # stayed on the form
    page.console.expect(f"status of {api.status_code}")


def test_login_form_names_the_missing_field_without_asking_the_api(page):
    page.goto("/login")
    requests = []
    page.on("request", lambda r: requests.append(r.url))
    page.get_by_role("button", name="Log in").click()
    assert page.locator("#login-status .error").inner_text() == "name: enter your log-in name"
    assert not [u for u in requests if "/api/" in u]
