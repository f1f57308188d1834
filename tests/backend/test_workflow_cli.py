"""``canopy recipe`` and ``canopy approval`` through typer's CliRunner, with a real API token
(backend.auth) on a database of their own."""

from __future__ import annotations

import pytest
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from backend import auth
from backend.cli_approval import app as approval_app
from backend.cli_recipe import app as recipe_app
from backend.config import get_settings
from backend.db import migrate
from backend.db.engine import make_engine
from backend.db.models import Facility

FAC = "cli-fac"
PW = "correct horse battery"


@pytest.fixture
def tokens(new_database, monkeypatch):
    url = new_database()
    eng = make_engine(url)
    migrate.upgrade(eng)
    with Session(eng) as s, s.begin():
        s.add(Facility(id=FAC, name=FAC, kind="indoor", latitude_deg=36.0, longitude_deg=-115.0, elevation_m=600.0,
                       timezone="UTC", climate_zone="hot-dry"))
        s.flush()
        auth.add_user(s, "ana", PW, [("agronomist", FAC)])
        auth.add_user(s, "bob", PW, [("approver", FAC)])
        toks = {n: auth.make_token(s, n, "cli") for n in ("ana", "bob")}
    eng.dispose()
    monkeypatch.setenv("DATABASE_URL", url)
    get_settings.cache_clear()
    yield toks
    from backend.db.engine import get_engine

    get_engine().dispose()  # the commands' process-wide engine: close its connections to this database
    get_settings.cache_clear()


def _run(app, args, token=None, ok=True):
    r = CliRunner().invoke(app, args + ([] if token is None else ["--token", token]), env={"COLUMNS": "200"})
    if ok:
        assert r.exit_code == 0, r.output
    return r


def test_recipe_and_approval_commands(tokens):
    ana, bob = tokens["ana"], tokens["bob"]
    r = _run(recipe_app, ["list"], ok=False)
    assert r.exit_code == 2 and "no identity" in r.output
    assert "lettuce-butterhead version 1 stored" in _run(recipe_app, ["import"], ana).output
    assert "identical to the latest version 1" in _run(recipe_app, ["import"], ana).output
    assert "lettuce-butterhead" in _run(recipe_app, ["list"], ana).output
    r = _run(recipe_app, ["assign", FAC, "lettuce-butterhead", "--reason", "start"], ana, ok=False)
    assert r.exit_code == 2 and "role approver required" in r.output
    assert "runs lettuce-butterhead@1" in _run(recipe_app, ["assign", FAC, "lettuce-butterhead", "--reason", "start"],
                                               bob).output
    r = _run(recipe_app, ["propose", FAC, "--set", "stages[1].vpd_day_kpa=9"], ana, ok=False)
    assert r.exit_code == 2 and "stages[1].vpd_day_kpa" in r.output and "found 9" in r.output
    r = _run(recipe_app, ["propose", FAC, "--set", "stages[1].vpd_day_kpa=1.0"], ana)
    assert "proposal 1 (draft)" in r.output and "stages[1].vpd_day_kpa: 0.9 -> 1.0" in r.output
    r = _run(approval_app, ["approve", "1", "--reason", "ok"], bob, ok=False)
    assert r.exit_code == 2 and "is 'draft'; approve needs state 'simulated'" in r.output
    assert "the approval queue is empty" in _run(approval_app, ["queue"], bob).output
    r = _run(approval_app, ["show", "1"], bob)
    assert "draft" in r.output and "proposal.created" in r.output
    cy = _run(recipe_app, ["cycle", "start", FAC], ana)
    assert "cycle 1 started" in cy.output
    r = _run(recipe_app, ["cycle", "complete", "1", "--yield", "3000", "--quality", "A"], ana)
    assert "has 1 documented cycle(s) (L4 needs 3)" in r.output
    assert "rejected" in _run(approval_app, ["reject", "1", "--reason", "not this season"], bob).output


def test_l3_and_drift_commands_reach_a_real_edge(tokens, edge_link, monkeypatch):
    """``canopy recipe l3`` publishes to a real EdgeAgent over Zenoh (CANOPY_ZENOH_CONNECT), prints
    its answer, and ``canopy approval drift`` stores the drift alarm and prints the rollback."""
    import time
    from datetime import datetime, timezone

    import sqlalchemy as sa

    from backend import recipes, workflow
    from backend.alarms import list_alarms
    from backend.cli_alarm import app as alarm_app
    from backend.db.models import Point, Zone
    from backend.db.models_twin import WhatIfRun
    from backend.ingest.rollup import create_partitions
    from backend.principal import Principal
    from twin.control.guardrails import Guardrails

    ana, bob = tokens["ana"], tokens["bob"]
    _run(recipe_app, ["import"], ana)
    _run(recipe_app, ["assign", FAC, "lettuce-butterhead", "--reason", "start"], bob)
    eng = make_engine(get_settings().database_url)
    with Session(eng) as s:
        base = recipes.validate_recipe(recipes.current_recipe(s, FAC).body)

    with edge_link(FAC, base, guardrails=Guardrails(t_max_c=26.0), cloud=False) as (agent, _src, _cloud, port):
        monkeypatch.setenv("CANOPY_ZENOH_CONNECT", f'["tcp/127.0.0.1:{port}"]')
        get_settings.cache_clear()
        try:
            r = _run(recipe_app, ["l3", "apply", FAC, "stages[1].t_max_c", "25.5", "--reason", "cooling saturated",
                                  "--confidence", "0.8"], ana)
            assert "L3 action 1 stages[1].t_max_c 25 -> 25.5 logged: the edge accepted lettuce-butterhead" in r.output
            assert agent.current_recipe.stages[1].t_max_c == 25.5
            r = _run(recipe_app, ["l3", "apply", FAC, "stages[1].t_max_c", "26.5", "--reason", "heat wave",
                                  "--confidence", "0.8"], ana, ok=False)
            assert r.exit_code == 1 and "the edge REFUSED lettuce-butterhead" in r.output
            assert "t_max_c expected <= 26.0" in r.output and agent.current_recipe.stages[1].t_max_c == 25.5
            r = _run(recipe_app, ["l3", "list", FAC], bob)
            assert "refused: " in r.output and "acked" in r.output
            r = _run(recipe_app, ["l3", "undo", "1", "--reason", "cooler"], ana)
            assert "L3 action 1 stages[1].t_max_c undone, back to 25: the edge accepted" in r.output
            assert agent.current_recipe.stages[1].t_max_c == 25.0

            # a deployed proposal whose live mean temperature leaves its band
            with Session(eng, expire_on_commit=False) as s, s.begin():
                for i in range(3):
                    c = recipes.start_cycle(s, Principal("ana", {"agronomist": None}), FAC,
                                            started_ns=(1_700_000_000 + i * 100) * 10**9)
                    recipes.complete_cycle(s, Principal("ana", {"agronomist": None}), c.id, yield_g_m2=3000,
                                           quality="A", ended_ns=(1_700_000_050 + i * 100) * 10**9)
                body = recipes.current_recipe(s, FAC).body
                body = {**body, "stages": [dict(st) for st in body["stages"]]}
                body["stages"][1]["vpd_day_kpa"] = 1.0
                p = workflow.propose(s, Principal("ana", {"agronomist": None}), FAC, body)
                p.state = "simulating"
                s.add(WhatIfRun(facility_id=FAC, proposal_id=p.id, calibration_id=None,
                                twin_version=workflow.current_twin_version(), seed=0, start_ns=1, horizon_days=7.0,
                                status="done", created_by="ana", result={"band": {"t_mean_c": [21.0, 23.0]}}))
                s.flush()
                workflow.sync_simulation(s, p)
                workflow.approve(s, Principal("bob", {"approver": None}), p.id, "twin agrees")
            pid = p.id
            assert "deployed; the edge accepted" in _run(approval_app, ["deploy", str(pid)], bob).output
            with Session(eng) as s, s.begin():
                z = Zone(facility_id=FAC, key="z1", name="z1", floor_area_m2=10.0, volume_m3=30.0)
                s.add(z)
                s.flush()
                pt = Point(zone_id=z.id, name="t", quantity="air_t", unit="degC", sensor="", index=0)
                s.add(pt)
                s.flush()
                t0 = (time.time_ns() // 60_000_000_000 + 1) * 60_000_000_000
                buckets = [datetime.fromtimestamp(t0 / 1e9 + 60 * i, timezone.utc) for i in range(5)]
                conn = s.connection()
                create_partitions(conn, table="rollup_1m", months={b.replace(day=1, hour=0, minute=0, second=0,
                                                                              microsecond=0) for b in buckets})
                for b in buckets:
                    conn.execute(sa.text("INSERT INTO rollup_1m (point_id, bucket, n, vmin, vmax, vsum, vsumsq, "
                                         "last_value, last_t_ns) VALUES (:p, :b, 1, 26, 26, 26, 676, 26, :t)"),
                                 {"p": pt.id, "b": b, "t": int(b.timestamp() * 1e9)})
            r = _run(approval_app, ["drift", str(pid)], ana, ok=False)
            assert r.exit_code == 1 and "outside" in r.output and "drift alarm 1 (warning, new)" in r.output
            assert f"roll back: canopy approval rollback {pid} --reason TEXT" in r.output
            r = _run(approval_app, ["drift", str(pid)], ana, ok=False)
            assert "already raised, 1 repeats" in r.output
            with eng.connect() as c:
                (a,) = list_alarms(c, facility_id=FAC)
            assert (a["source"], a["kpi"], a["proposal_id"], a["zone_key"]) == ("drift", "t_mean_c", pid, None)
            r = _run(alarm_app, ["list", "--facility", FAC])
            assert f"drift {FAC} (facility) proposal {pid} (deployed): t_mean_c 26" in r.output
            assert f"roll back: canopy approval rollback {pid}" in r.output
            assert "rolled back" in _run(approval_app, ["rollback", str(pid), "--reason", "drift"], bob).output
            assert "(cleared" in _run(alarm_app, ["list", "--facility", FAC]).output
        finally:
            eng.dispose()
