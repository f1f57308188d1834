"""GET /api/v1/audit?subject=...: one subject's trail, oldest first, for a caller with a role on the
subject's facility; 401 without a caller, 403 naming the rule, 404 an unknown row, 422 a bad subject."""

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
from backend.principal import Principal

FAC, OTHER = "audit-fac", "audit-other"
PW = "correct horse battery"


@pytest.fixture(scope="module")
def api(new_database):
    eng = make_engine(new_database())
    migrate.upgrade(eng)
    with Session(eng) as s, s.begin():
        for f in (FAC, OTHER):
            s.add(Facility(id=f, name=f, kind="indoor", latitude_deg=36.0, longitude_deg=-115.0, elevation_m=600.0,
                           timezone="UTC", climate_zone="hot-dry"))
        s.flush()
        root = Principal("root", {"admin": None})
        recipes.import_library(s, root)
        recipes.assign(s, root, FAC, "lettuce-butterhead", reason="commissioning")
        ana = Principal("ana", {"agronomist": frozenset({FAC})})
        body = copy.deepcopy(recipes.current_recipe(s, FAC).body)
        body["stages"][1]["co2_ppm"] = 900
        p = workflow.propose(s, ana, FAC, body, note="less CO2")
        workflow.reject(s, Principal("bob", {"approver": frozenset({FAC})}), p.id, "keep CO2")
        pid = p.id
        auth.add_user(s, "ana", PW, [("agronomist", FAC)])
        auth.add_user(s, "oli", PW, [("fleet_manager", OTHER)])
        tok = {n: {"Authorization": f"Bearer {auth.make_token(s, n, 'ci')}"} for n in ("ana", "oli")}
    with TestClient(create_app(eng)) as c:
        yield c, tok, pid
    eng.dispose()


def test_a_proposals_trail_oldest_first_for_a_role_on_its_facility(api):
    c, tok, pid = api
    r = c.get("/api/v1/audit", params={"subject": f"proposal:{pid}"}, headers=tok["ana"])
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["facility_id"] == FAC and [e["kind"] for e in d["entries"]] == ["proposal.created", "proposal.rejected"]
    assert [e["actor"] for e in d["entries"]] == ["ana", "bob"] and d["entries"][1]["payload"]["reason"] == "keep CO2"
    assert d["entries"][1]["prev_hash"] == d["entries"][0]["hash"]  # consecutive in the chain
    # the same entries the proposal route embeds
    assert [e["seq"] for e in c.get(f"/api/v1/proposals/{pid}", headers=tok["ana"]).json()["audit"]] == [
        e["seq"] for e in d["entries"]]
    assert len(c.get("/api/v1/audit", params={"subject": f"proposal:{pid}", "limit": 1},
                     headers=tok["ana"]).json()["entries"]) == 1
    fac = c.get("/api/v1/audit", params={"subject": f"facility:{FAC}"}, headers=tok["ana"]).json()
    assert [e["kind"] for e in fac["entries"]] == ["recipe.assigned"]
    rec = c.get("/api/v1/audit", params={"subject": "recipe:lettuce-butterhead@1"}, headers=tok["oli"])
    assert rec.status_code == 200 and rec.json()["facility_id"] is None  # recipes belong to no facility


def test_refusals_name_the_rule_the_row_or_the_allowed_forms(api):
    c, tok, pid = api
    assert c.get("/api/v1/audit", params={"subject": f"proposal:{pid}"}).status_code == 401
    r = c.get("/api/v1/audit", params={"subject": f"proposal:{pid}"}, headers=tok["oli"])
    assert r.status_code == 403 and f"refused by rule 'a role on facility '{FAC}' required'" in r.json()["detail"]
    r = c.get("/api/v1/audit", params={"subject": "proposal:999"}, headers=tok["ana"])
    assert r.status_code == 404 and r.json()["detail"] == "subject 'proposal:999': no proposal 999 is stored"
    r = c.get("/api/v1/audit", params={"subject": "facility:nope"}, headers=tok["ana"])
    assert r.status_code == 404 and "unknown facility 'nope'" in r.json()["detail"]
    r = c.get("/api/v1/audit", params={"subject": "proposal:x"}, headers=tok["ana"])
    assert r.status_code == 422 and r.json()["detail"].startswith("subject: expected proposal:<id>")
    assert "found 'proposal:x'" in r.json()["detail"]
    r = c.get("/api/v1/audit", params={"subject": f"proposal:{pid}", "limit": 0}, headers=tok["ana"])
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "limit"]
