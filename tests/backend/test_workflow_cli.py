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
