"""The workflow over HTTP with real users and API tokens (backend.auth), on a database of its own:
403 names the rule, 409 the state, 422 the field; the queue, the audit trail and the L2/L3 routes."""

from __future__ import annotations

import copy

import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session

from backend import auth, recipes, workflow
from backend.api.app import create_app
from backend.db import migrate
from backend.db.engine import make_engine
from backend.db.models import Facility
from backend.db.models_twin import WhatIfRun
from backend.principal import Principal

FAC = "api-fac"
PW = "correct horse battery"


@pytest.fixture(scope="module")
def api(new_database):
    """One database and app for the module (the tests touch disjoint rows: either order works)."""
    eng = make_engine(new_database())
    migrate.upgrade(eng)
    with Session(eng) as s, s.begin():
        s.add(Facility(id=FAC, name=FAC, kind="indoor", latitude_deg=36.0, longitude_deg=-115.0, elevation_m=600.0,
                       timezone="UTC", climate_zone="hot-dry"))
        s.flush()
        root = Principal("root", {"admin": None})
        recipes.import_library(s, root)
        recipes.assign(s, root, FAC, "lettuce-butterhead", reason="commissioning")
        auth.add_user(s, "ana", PW, [("agronomist", FAC)])
        auth.add_user(s, "bob", PW, [("approver", FAC)])
        auth.add_user(s, "cat", PW, [("agronomist", FAC), ("approver", FAC)])
        tok = {n: {"Authorization": f"Bearer {auth.make_token(s, n, 'ci')}"} for n in ("ana", "bob", "cat")}
    with TestClient(create_app(eng)) as c:
        yield c, tok, eng
    eng.dispose()


def _body(c, h, **stage1):
    cur = c.get(f"/api/v1/facilities/{FAC}/recipe", headers=h).json()["current"]["body"]
    b = copy.deepcopy(cur)
    b["stages"][1].update(stage1)
    return b


def _simulated_by_run(eng, pid):
    """What a finished what-if leaves behind (its run row), then the proposal moves on when read."""
    with Session(eng) as s, s.begin():
        p = workflow.get_proposal(s, pid)
        p.state = "simulating"
        s.add(WhatIfRun(facility_id=FAC, proposal_id=pid, calibration_id=None,
                        twin_version=workflow.current_twin_version(), seed=0, start_ns=1, horizon_days=7.0,
                        status="done", created_by="ana", result={}))


def test_proposal_approval_over_http(api):
    c, tok, eng = api
    assert c.get("/api/v1/approvals/queue").status_code == 401
    r = c.post(f"/api/v1/facilities/{FAC}/proposals", json={"proposed": _body(c, tok["ana"], vpd_day_kpa=7)},
               headers=tok["ana"])
    assert r.status_code == 422 and "stages[1].vpd_day_kpa" in r.json()["detail"] and "found 7" in r.json()["detail"]
    r = c.post(f"/api/v1/facilities/{FAC}/proposals", json={"proposed": _body(c, tok["ana"], vpd_day_kpa=1.0)},
               headers=tok["bob"])
    assert r.status_code == 403 and "role agronomist required" in r.json()["detail"]
    r = c.post(f"/api/v1/facilities/{FAC}/proposals", json={"proposed": _body(c, tok["cat"], vpd_day_kpa=1.0)},
               headers=tok["cat"])
    assert r.status_code == 201, r.text
    pid = r.json()["id"]
    assert r.json()["diff"] == [{"path": "stages[1].vpd_day_kpa", "old": 0.9, "new": 1.0, "change": "changed"}]
    r = c.post(f"/api/v1/proposals/{pid}/approve", json={"reason": "ok"}, headers=tok["bob"])
    assert r.status_code == 409 and "is 'draft'" in r.json()["detail"]

    _simulated_by_run(eng, pid)
    assert c.get(f"/api/v1/proposals/{pid}", headers=tok["bob"]).json()["state"] == "simulated"
    r = c.post(f"/api/v1/proposals/{pid}/simulate", json={"days": 0}, headers=tok["cat"])
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "days"]
    r = c.post(f"/api/v1/proposals/{pid}/approve", json={"reason": "ok"}, headers=tok["cat"])
    assert r.status_code == 403 and "no self-approval" in r.json()["detail"]
    r = c.post(f"/api/v1/proposals/{pid}/approve", json={"reason": "ok"}, headers=tok["bob"])
    assert r.status_code == 403 and "L4 eligibility" in r.json()["detail"]
    q = c.get("/api/v1/approvals/queue", headers=tok["bob"]).json()
    assert [x["id"] for x in q] == [pid] and "L4 eligibility" in q[0]["blocked_by"]

    for i in range(3):
        cy = c.post(f"/api/v1/facilities/{FAC}/cycles", json={"started_ns": (1_700_000_000 + i * 100) * 10**9},
                    headers=tok["ana"])
        assert cy.status_code == 201, cy.text
        done = c.post(f"/api/v1/cycles/{cy.json()['id']}/complete",
                      json={"yield_g_m2": 3100, "quality": "A", "ended_ns": (1_700_000_050 + i * 100) * 10**9},
                      headers=tok["ana"])
        assert done.status_code == 200, done.text
    assert c.get(f"/api/v1/facilities/{FAC}/cycles", headers=tok["bob"]).json()["complete_cycles"] == 3
    r = c.post(f"/api/v1/proposals/{pid}/approve", json={"reason": "twin agrees"}, headers=tok["bob"])
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["state"] == "approved" and [e["kind"] for e in d["audit"]] == [
        "proposal.created", "proposal.simulated", "proposal.approved"]
    r = c.post(f"/api/v1/proposals/{pid}/simulate", json={"days": 3}, headers=tok["cat"])
    assert r.status_code == 409 and "is 'approved'" in r.json()["detail"]


def test_recipes_l3_and_l2_over_http(api):
    c, tok, _eng = api
    body = _body(c, tok["ana"], co2_ppm=900)
    r = c.post("/api/v1/recipes", json={"recipe": body, "reason": "less CO2"}, headers=tok["ana"])
    assert r.status_code == 201 and r.json()["version"] == 2
    r = c.post("/api/v1/recipes", json={"recipe": body}, headers=tok["ana"])
    assert r.status_code == 200 and r.json()["created"] is False
    d = c.get("/api/v1/recipes/lettuce-butterhead/diff?from=1&to=2", headers=tok["bob"]).json()
    assert d["diff"] == [{"path": "stages[1].co2_ppm", "old": 1000, "new": 900, "change": "changed"}]
    assert c.get("/api/v1/recipes/lettuce-butterhead/versions/9", headers=tok["bob"]).status_code == 404

    r = c.post(f"/api/v1/facilities/{FAC}/l3-actions", headers=tok["ana"],
               json={"parameter": "stages[1].photoperiod_h", "new_value": 17, "reason": "x", "confidence": 0.9})
    assert r.status_code == 403 and "photoperiod may never be modified" in r.json()["detail"]
    r = c.post(f"/api/v1/facilities/{FAC}/l3-actions", headers=tok["ana"],
               json={"parameter": "stages[1].t_max_c", "new_value": 26, "reason": "heat", "confidence": 0.9})
    assert r.status_code == 201 and r.json()["old_value"] == 25.0
    # logged, and the response says why it did not reach an edge (this app has no Zenoh endpoint)
    assert r.json()["edge"]["status"] == "not_sent" and "Zenoh" in r.json()["edge"]["detail"]
    r = c.post(f"/api/v1/l3-actions/{r.json()['id']}/undo", json={"reason": "cooler now"}, headers=tok["ana"])
    assert r.status_code == 200 and r.json()["undone_by"] == "ana"
    assert r.json()["undo_edge"]["status"] == "not_sent"

    r = c.post(f"/api/v1/facilities/{FAC}/recommendations", headers=tok["ana"],
               json={"change": {"parameter": "stages[1].vpd_day_kpa", "value": 1.0}, "confidence": 0.6,
                     "evidence": {"analogous_cycles": 5}})
    assert r.status_code == 201, r.text
    rid = r.json()["recommendation"]["id"]
    assert "based on 5 analogous cycle(s)" in c.get(f"/api/v1/recommendations/{rid}/why", headers=tok["bob"]).json()["why"]
    assert c.post(f"/api/v1/recommendations/{rid}/dismiss", json={"reason": "no"}, headers=tok["ana"]).status_code == 200
    r = c.post(f"/api/v1/facilities/{FAC}/recommendations", headers=tok["ana"],
               json={"change": {"parameter": "stages[1].vpd_day_kpa", "value": 1.0}, "confidence": 0.55,
                     "evidence": {"analogous_cycles": 5}})
    assert r.status_code == 200 and r.json()["suppressed"] is True and r.json()["threshold"] == pytest.approx(0.6)
