"""The agronomist's, the approver's and the 3D-view pages in a real Chromium against the real app on
a database of its own (one server for the module): the shipped small-indoor-farm registered, its
recipe library, three documented cycles, an agronomist, an approver and a user without roles, and
a live edge agent on 127.0.0.1 that acknowledges deployments over Zenoh.

An agronomist logs in, edits a recipe field, submits a proposal (a bad value is shown at its field in
the API's words), launches a 0.1-day what-if and sees its result plotted; an approver approves a
simulated proposal from the queue, deploys it and rolls it back (the edge's acks shown); a user
without the approver role is refused with the rule; every new page loads without a console error."""

from __future__ import annotations

import copy
import socket
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from sqlalchemy.orm import Session

pytestmark = [pytest.mark.browser, pytest.mark.network]

DATA = Path(__file__).resolve().parents[2] / "datasets" / "facilities"
FAC = "small-indoor-farm"
PW = "correct horse battery"
NS = 10**9
START_NS = 1_751_328_000 * NS
VIEWER = "http://127.0.0.1:8093"


class _Source:
    def next_sample(self, t_ns: int) -> dict:
        return {"z1": np.array([21.0])}

    def apply_recipe(self, recipe) -> None:
        pass


@pytest.fixture(scope="module")
def world(new_database, serve_app, tmp_path_factory, monkeypatch_module):
    """The app on its own database with users, cycles, a simulated proposal and a live edge."""
    import zenoh

    from backend import auth, recipes, workflow
    from backend.api.app import create_app
    from backend.catalog import register_file
    from backend.config import get_settings
    from backend.db import migrate
    from backend.db.engine import make_engine
    from backend.principal import Principal
    from twin.edge import EdgeAgent
    from twin.telemetry.keyspace import zenoh_config
    from twin.telemetry.schema import PointInfo

    monkeypatch_module.setenv("CANOPY_VIEWER_URL", VIEWER)
    get_settings.cache_clear()
    eng = make_engine(new_database())
    migrate.upgrade(eng)
    ana = Principal("ana", {"agronomist": frozenset({FAC})})
    with Session(eng) as s, s.begin():
        register_file(s, DATA / f"{FAC}.toml")
        root = Principal("root", {"admin": None})
        recipes.import_library(s, root)
        recipes.assign(s, root, FAC, "lettuce-butterhead", reason="commissioning")
        for i in range(3):
            c = recipes.start_cycle(s, ana, FAC, started_ns=START_NS - (3 - i) * 40 * 86_400 * NS)
            recipes.complete_cycle(s, ana, c.id, yield_g_m2=2800 + 50 * i, quality="A",
                                   ended_ns=START_NS - (3 - i) * 40 * 86_400 * NS + 35 * 86_400 * NS)
        auth.add_user(s, "ana", PW, [("agronomist", FAC)])
        auth.add_user(s, "bob", PW, [("approver", FAC)])
        auth.add_user(s, "cid", PW, [])
        base = copy.deepcopy(recipes.current_recipe(s, FAC).body)
    proposed = copy.deepcopy(base)
    proposed["stages"][0]["vpd_day_kpa"] = round(base["stages"][0]["vpd_day_kpa"] + 0.1, 3)
    with Session(eng, expire_on_commit=False) as s, s.begin():
        p1 = workflow.propose(s, ana, FAC, proposed, note="seedling VPD up")
    p1 = workflow.simulate(eng, ana, p1.id, days=0.1, seed=2)
    assert p1.state == "simulated", p1.error
    with Session(eng) as s:
        run1 = workflow.latest_whatif(s, p1.id).id

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    agent = EdgeAgent(FAC, {"z1": [PointInfo(index=0, name="t", quantity="air_t", unit="degC")]}, _Source(),
                      session_config=zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]),
                      buffer_dir=tmp_path_factory.mktemp("edge"), current_recipe=recipes.validate_recipe(base),
                      t0_ns=START_NS)
    agent.start()
    cloud = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    end = time.monotonic() + 5
    while time.monotonic() < end and not cloud.info.peers_zid():
        time.sleep(0.02)
    app = create_app(eng)
    app.state.zenoh_session = cloud
    server, thread, url = serve_app(app)
    try:
        yield {"url": url, "engine": eng, "p1": p1.id, "run1": run1, "base": base}
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        cloud.close()
        agent.close()
        eng.dispose()
        get_settings.cache_clear()


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


def _login(page, name: str) -> None:
    r = page.context.request.post("/api/v1/auth/login", data={"name": name, "password": PW})
    assert r.ok, r.text()


def _settled(page) -> None:
    page.wait_for_load_state("networkidle", timeout=60_000)
    page.wait_for_function("() => !document.body.innerText.includes('Loading')", timeout=20_000)


@pytest.mark.slow  # ~8 s: eight pages, each waiting for its API calls
def test_every_new_page_loads_without_console_errors_and_lights_its_nav(world, page_at):
    page = page_at(world["url"])
    _login(page, "bob")
    pages = {"/ui/recipes": "Recipes", "/ui/recipes/lettuce-butterhead": "Recipes",
             f"/ui/facilities/{FAC}/propose": "Recipes", f"/ui/proposals/{world['p1']}": "Recipes",
             f"/ui/whatif/{world['run1']}": "Recipes", "/ui/approvals": "Approvals",
             f"/ui/approvals/{world['p1']}": "Approvals", "/ui/scene": "3D view"}
    for path, nav in pages.items():
        r = page.goto(path)
        assert r.status == 200, path
        _settled(page)
        assert page.locator(".error").count() == 0, (path, page.locator(".error").all_inner_texts())
        assert page.locator("nav a[aria-current=page]").inner_text() == nav, path
        page.console.check()
    assert page.locator("nav .nav-off").count() == 0  # Recipes, Approvals and 3D view are links now
    cmd = page.locator(f"#scene article[data-facility='{FAC}'] pre").first.inner_text()
    assert cmd.startswith(f"canopy view --facility {FAC} --from ") and " --to " in cmd
    assert page.locator(f"#scene article[data-facility='{FAC}']").get_by_text("canopy export rerun").count() == 1
    assert page.locator("#viewer-url").get_attribute("href") == VIEWER


def test_a_page_whose_own_parameter_is_bad_says_which(world):
    for path, status, message in [
            ("/ui/facilities/nope/propose", 404, "unknown facility &#39;nope&#39;; registered: small-indoor-farm"),
            ("/ui/proposals/abc", 422, "proposal id: expected a whole number 1..9223372036854775807, found "
                                       "&#39;abc&#39;"),
            ("/ui/approvals/0", 422, "proposal id: expected a whole number"),
            ("/ui/whatif/-1", 422, "what-if run id: expected a whole number")]:
        r = httpx.get(f"{world['url']}{path}", timeout=10)
        assert r.status_code == status, path
        assert '<div class="error" role="alert">' in r.text and message in r.text, (path, r.text[-800:])


def test_agronomist_edits_a_field_submits_a_proposal_and_sees_the_whatif_plotted(world, page_at):
    page = page_at(world["url"])
    page.goto(f"/login?next=/ui/facilities/{FAC}/propose")
    page.get_by_label("Name").fill("ana")
    page.get_by_label("Password").fill(PW)
    page.get_by_role("button", name="Log in").click()
    page.wait_for_url(f"**/ui/facilities/{FAC}/propose")
    page.wait_for_selector("#recipe-form:not([hidden])")
    vpd = page.locator("input[data-path='stages[1].vpd_day_kpa']")
    assert vpd.input_value() == str(world["base"]["stages"][1]["vpd_day_kpa"])
    # a value outside the range: the API's message appears next to that field, nothing is stored
    vpd.fill("7")
    page.get_by_role("button", name="Submit proposal").click()
    page.wait_for_selector("#propose-status .error")
    err = page.locator(".field-error[data-error-for='stages[1].vpd_day_kpa']")
    assert err.is_visible() and "found 7" in err.inner_text() and "0.2 <= x <= 3.0" in err.inner_text()
    assert vpd.get_attribute("aria-invalid") == "true"
    assert "HTTP 422" in page.locator("#propose-status .error").inner_text()
    page.console.expect("status of 422")
    # a valid edit: the proposal page shows its field-by-field diff
    vpd.fill("1.0")
    page.get_by_label("Note for the approver").fill("drier grow-out")
    page.get_by_role("button", name="Submit proposal").click()
    page.wait_for_url("**/ui/proposals/*")
    pid = int(page.url.rsplit("/", 1)[1])
    _settled(page)
    row = page.locator("#proposal-diff-table tr[data-path='stages[1].vpd_day_kpa']")
    assert row.locator("td.old").inner_text() == str(world["base"]["stages"][1]["vpd_day_kpa"])
    assert row.locator("td.new").inner_text() == "1"
    assert page.locator("#proposal-state").inner_text() == "draft"
    # the what-if launcher: a short horizon, the progress bar, then the result link
    page.get_by_label("Horizon [day]").fill("0.1")
    page.get_by_label("Seed").fill("3")
    page.get_by_role("button", name="Run what-if").click()
    page.wait_for_selector("#whatif-progress:not([hidden])")
    page.wait_for_selector("#whatif-result-link", timeout=120_000)
    assert page.locator("#proposal-state").inner_text() == "simulated"
    kinds = page.locator("#audit-table tbody tr").evaluate_all("rs => rs.map(r => r.dataset.kind)")
    assert kinds == ["proposal.created", "proposal.simulating", "proposal.simulated"]
    page.locator("#whatif-result-link").click()
    page.wait_for_url("**/ui/whatif/*")
    page.wait_for_selector("#run-result:not([hidden])")
    run = httpx.get(f"{world['url']}/api/v1/proposals/{pid}", cookies=dict(
        (c["name"], c["value"]) for c in page.context.cookies()), timeout=10).json()["whatif"]
    assert run["status"] == "done" and run["seed"] == 3 and run["horizon_days"] == 0.1
    figs = page.locator("#run-plots figure")
    captions = figs.locator("figcaption").all_inner_texts()
    assert captions[:2] == ["Mean VPD [kPa]", "Mean RH [%]"] and "Energy cost [USD]" in captions
    assert page.locator("#run-plots svg circle.value-current").count() == len(captions)
    assert page.locator("#run-plots svg circle.value-proposed").count() == len(captions)
    rh = run["result"]["metrics"]["rh_mean_pct"]
    label = page.locator("#run-plots figure[data-metric='rh_mean_pct'] svg").get_attribute("aria-label")
    assert f"proposed {rh['proposed']['value']:.2f}" in label
    cell = page.locator("#kpi-table tr[data-metric='rh_mean_pct'] td[data-arm='diff']").inner_text()
    assert cell.startswith(f"{rh['diff']['value']:.3f} [")
    assert page.locator("#guardrail-table").get_by_text("vpd_day_kpa").count() == 1
    score = run["result"]["confidence"]["score"]
    assert page.locator("#confidence dd[data-field='score']").inner_text() == f"{score:.3f}"
    assert page.locator("#viewer-link").get_attribute("href") == f"{VIEWER}/"
    # the run's stored series: plotted over time for both arms, and the command that opens them in 3D
    assert len(run["result"]["series"]["sha256"]) == 64 and "series_error" not in run["result"]
    page.wait_for_selector("#run-series figure svg polyline.line-proposed")
    series = page.locator("#run-series figure")
    assert series.locator("figcaption").all_inner_texts() == [
        "Air temperature [°C]", "Relative humidity [%]", "VPD [kPa]", "CO₂ [ppm]", "Power, all equipment [kW]"]
    assert page.locator("#run-series polyline.line-current").count() == 5
    assert int(page.locator("#run-series figure[data-quantity='vpd'] polyline.line-proposed").get_attribute(
        "points").count(",")) == round(0.1 * 96)  # one vertex per 15-minute mean
    assert "15-minute means" in page.locator("#series-note").inner_text()
    assert page.locator("#viewer-command").inner_text() == (
        f"canopy view --facility {FAC} --whatif {run['id']} --api {world['url'].rstrip('/')}")


def test_approver_approves_from_the_queue_deploys_and_rolls_back_with_the_edges_acks(world, page_at):
    page = page_at(world["url"])
    _login(page, "bob")
    page.goto("/ui/approvals")
    _settled(page)
    row = page.locator(f"#queue-table tr[data-proposal='{world['p1']}']")
    assert "stages[0].vpd_day_kpa" in row.inner_text() and "ana" in row.inner_text()
    assert row.locator("td").last.inner_text() == "nothing: ready"
    assert f"what-if run {world['run1']}" in row.inner_text()
    row.get_by_role("link", name=f"Proposal {world['p1']}").click()
    page.wait_for_url(f"**/ui/approvals/{world['p1']}")
    _settled(page)
    # the reason is required: the API's rule is shown
    page.get_by_role("button", name="Approve").click()
    page.wait_for_selector("#decide-status .error")
    assert "reason required" in page.locator("#decide-status .error-detail").inner_text()
    page.console.expect("status of 403")
    page.get_by_label("Reason (required)").fill("drier seedlings at equal energy in the twin")
    page.get_by_role("button", name="Approve").click()
    page.wait_for_selector("#decide-done")
    assert page.locator("#proposal-state").inner_text() == "approved"
    page.get_by_role("button", name="Deploy").click()
    page.wait_for_selector("#deploy-done", timeout=30_000)
    assert page.locator("#proposal-state").inner_text() == "deployed"
    assert '"accepted":true' in page.locator("#deploy-done").inner_text()
    page.wait_for_function("() => document.querySelectorAll('#audit-table tbody tr').length == 5")
    kinds = page.locator("#audit-table tbody tr").evaluate_all("rs => rs.map(r => r.dataset.kind)")
    assert kinds == ["proposal.created", "proposal.simulating", "proposal.simulated", "proposal.approved",
                     "proposal.deployed"]
    # rolling back needs a reason too
    page.get_by_role("button", name="Roll back").click()
    page.wait_for_selector("#deploy-status .error")
    assert "reason required" in page.locator("#deploy-status .error-detail").inner_text()
    page.console.expect("status of 403")
    page.get_by_label("Rollback reason").fill("seedlings stretched")
    page.get_by_role("button", name="Roll back").click()
    page.wait_for_selector("#deploy-done", timeout=30_000)
    assert page.locator("#proposal-state").inner_text() == "rolled_back"
    assert '"accepted":true' in page.locator("#deploy-done").inner_text()
    assert page.locator("#audit-table tbody tr").last.get_attribute("data-kind") == "proposal.rolled_back"


def test_a_user_without_the_approver_role_is_refused_with_the_rule(world, page_at):
    page = page_at(world["url"])
    _login(page, "ana")
    page.goto(f"/ui/approvals/{world['p1']}")
    _settled(page)
    # by keyboard: focus the reason, type it, Enter sends the form's first action (Approve)
    page.get_by_label("Reason (required)").focus()
    page.keyboard.type("looks fine")
    page.keyboard.press("Enter")
    page.wait_for_selector("#decide-status .error")
    detail = page.locator("#decide-status .error-detail").inner_text()
    assert "refused by rule 'role approver required on facility 'small-indoor-farm''" in detail
    assert "HTTP 403" in page.locator("#decide-status .error").inner_text()
    page.console.expect("status of 403")
    # a user with no role at all: the recipe page shows the API's refusal, not a broken page
    page2 = page_at(world["url"])
    _login(page2, "cid")
    page2.goto("/ui/recipes")
    _settled(page2)
    cell = page2.locator(f"#facility-table tr[data-facility='{FAC}'] .error-detail").inner_text()
    assert "refused by rule 'role fleet_manager required" in cell
    page2.console.expect("status of 403")
    page3 = page_at(world["url"])  # no session: the API's 401 and a log-in link
    page3.goto("/ui/approvals")
    page3.wait_for_selector("#queue-status .error")
    assert page3.locator("#queue-status .error a", has_text="Log in").count() == 1
    page3.console.expect("status of 401")


@pytest.mark.slow  # ~10 s: a Chromium in a subprocess
def test_screenshots_of_the_workflow_pages_log_in_first(world, tmp_path):
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    names = "recipes,propose,approvals,proposal,whatif,scene"

    def run(*args, password=None):
        env = {**os.environ, "PYTHONPATH": str(root)}
        env.pop("CANOPY_SCREENSHOT_PASSWORD", None)
        if password:
            env["CANOPY_SCREENSHOT_PASSWORD"] = password
        return subprocess.run([sys.executable, "-m", "backend.web.screenshots", "--base-url", world["url"], "--out",
                               str(tmp_path), "--width", "1000", "--height", "700", *args], cwd=root, env=env,
                              capture_output=True, text=True, timeout=240)

    r = run("--only", names)
    assert r.returncode == 1 and "--only: expected page names" in r.stderr and "need --user" in r.stderr
    r = run("--user", "bob", "--only", names)
    assert r.returncode == 2 and "CANOPY_SCREENSHOT_PASSWORD" in r.stderr
    r = run("--user", "bob", "--only", names, password="wrong password here")
    assert r.returncode == 1 and "log-in of 'bob' refused (HTTP 401)" in r.stderr
    assert not list(tmp_path.iterdir())
    r = run("--user", "bob", "--only", names, password=PW)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f"{n}.png" for n in names.split(","))
    for p in tmp_path.iterdir():
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and 5_000 < len(data) <= 150_000, (p.name, len(data))
