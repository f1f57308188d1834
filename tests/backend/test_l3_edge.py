"""L3 changes reach the edge: a real ``twin.edge.EdgeAgent`` over a real Zenoh session on 127.0.0.1.

The edge runs the L3 autonomy level (it bounds each recipe against the one it runs, the paper's
table) and a stricter operator envelope than the cloud's default: air temperature bounds at most
26 °C. lettuce-butterhead's stage 1 allows 25 °C, so an L3 step to 25.5 °C is inside both, and a
step to 26.5 °C (inside the cloud's ±2 °C) is refused by this edge with its own reason."""

from __future__ import annotations

import time

import pytest
import sqlalchemy as sa
from sqlalchemy.orm import Session

from backend import audit, autonomy, recipes
from backend.db import migrate
from backend.db.engine import make_engine
from backend.db.models import Facility
from backend.db.models_workflow import AutonomousAction, RecipeVersion
from backend.principal import Principal
from twin.control.guardrails import Guardrails

FAC = "l3-edge"
SILENT = "l3-silent"
ANA = Principal("ana", {"agronomist": frozenset({FAC, SILENT})})
BOB = Principal("bob", {"approver": frozenset({FAC, SILENT})})
NS = 10**9


@pytest.fixture(scope="module")
def _db(new_database):
    e = make_engine(new_database())
    migrate.upgrade(e)
    yield e
    e.dispose()


@pytest.fixture
def eng(_db):
    e = _db
    with Session(e) as s, s.begin():
        s.execute(sa.delete(Facility).where(Facility.id.in_([FAC, SILENT])))  # cascades to their actions
        s.execute(sa.delete(RecipeVersion))
        for fid in (FAC, SILENT):
            s.add(Facility(id=fid, name=fid, kind="indoor", latitude_deg=36.0, longitude_deg=-115.0,
                           elevation_m=600.0, timezone="UTC", climate_zone="hot-dry"))
        s.flush()
        recipes.import_library(s, ANA)
        for fid in (FAC, SILENT):
            recipes.assign(s, BOB, fid, "lettuce-butterhead", reason="commissioning")
    yield e


@pytest.fixture
def edge(edge_link, eng):
    with Session(eng) as s:
        base = recipes.validate_recipe(recipes.current_recipe(s, FAC).body)
    assert base.stages[1].t_max_c == 25.0
    with edge_link(FAC, base, guardrails=Guardrails(t_max_c=26.0, autonomy="L3")) as (agent, _src, cloud, _port):
        yield agent, cloud


def _kinds(eng, aid):
    with Session(eng) as s:
        return [e.kind for e in reversed(audit.entries(s, subject=f"l3:{aid}"))]


def test_l3_change_reaches_the_edge_and_undo_republishes_the_recipe(eng, edge):
    agent, cloud = edge
    a = autonomy.apply_and_publish(eng, "system", FAC, "stages[1].t_max_c", 25.5, reason="cooling saturated",
                                   confidence=0.8, zenoh_session=cloud, timeout_s=10)
    assert a.edge_status == "acked" and a.edge["ack"]["accepted"] is True
    assert a.edge["recipe_id"] == "lettuce-butterhead"
    # the edge runs the recipe with the override, every other setpoint as the recipe has it
    assert agent.current_recipe.stages[1].t_max_c == 25.5
    assert agent.current_recipe.stages[1].t_min_c == 18.0 and agent.current_recipe.stages[0].t_max_c != 25.5
    d = autonomy.action_dict(a)
    assert d["edge"]["status"] == "acked" and d["undo_edge"] is None
    assert _kinds(eng, a.id) == ["l3.setpoint_changed", "l3.edge_acked"]

    u = autonomy.undo_and_publish(eng, ANA, a.id, reason="back to recipe", zenoh_session=cloud, timeout_s=10)
    assert u.undone_at is not None and u.undo_edge_status == "acked"
    assert agent.current_recipe.stages[1].t_max_c == 25.0
    assert _kinds(eng, a.id)[-2:] == ["l3.undone", "l3.undo_edge_acked"]
    with Session(eng) as s:
        assert autonomy.effective_body(s, FAC) == recipes.current_recipe(s, FAC).body
        assert audit.verify(s).ok


def test_l3_change_the_edge_refuses_is_stored_with_its_reason_and_not_in_force(eng, edge):
    agent, cloud = edge
    a = autonomy.apply_and_publish(eng, ANA, FAC, "stages[1].t_max_c", 26.5, reason="heat wave", confidence=0.7,
                                   zenoh_session=cloud, timeout_s=10)
    assert a.edge_status == "refused" and a.edge["ack"]["accepted"] is False
    assert "t_max_c expected <= 26.0" in a.edge["reason"]
    assert agent.current_recipe.stages[1].t_max_c == 25.0  # the edge kept what it ran
    with Session(eng) as s:
        stored = s.get(AutonomousAction, a.id)
        assert stored.edge_status == "refused" and "26.0" in stored.edge["reason"]
        # not in force: the effective value is the recipe's, and it cannot be undone
        assert autonomy.effective_value(s, FAC, "stages[1].t_max_c", 25.0) == 25.0
        assert autonomy.effective_body(s, FAC)["stages"][1]["t_max_c"] == 25.0
        e = audit.entries(s, subject=f"l3:{a.id}")[0]
        assert e.kind == "l3.edge_refused" and "26.0" in e.payload["reason"]
    from backend.errors import Conflict

    with pytest.raises(Conflict, match="the edge refused it"):
        autonomy.undo_and_publish(eng, ANA, a.id, zenoh_session=cloud, timeout_s=2)
    # a step the edge takes still goes through, bounded against the recipe, not the refused value
    b = autonomy.apply_and_publish(eng, ANA, FAC, "stages[1].t_max_c", 25.8, reason="milder", confidence=0.7,
                                   zenoh_session=cloud, timeout_s=10)
    assert (b.edge_status, b.old_value) == ("acked", 25.0) and agent.current_recipe.stages[1].t_max_c == 25.8


def test_no_edge_answer_keeps_the_logged_change_and_says_so(eng, edge):
    _agent, cloud = edge
    t0 = time.monotonic()
    a = autonomy.apply_and_publish(eng, "system", SILENT, "stages[1].rh_max_pct", 78.0, reason="humid",
                                   confidence=0.6, zenoh_session=cloud, timeout_s=1.5)
    assert 1.4 < time.monotonic() - t0 < 5
    assert a.edge_status == "no_ack" and a.edge["ack"] is None
    assert "no acknowledgement" in a.edge["detail"] and "within 1.5 s" in a.edge["detail"]
    with Session(eng) as s:
        (stored,) = autonomy.list_actions(s, SILENT)
        assert (stored.id, stored.new_value, stored.edge_status) == (a.id, 78.0, "no_ack")
        assert autonomy.effective_value(s, SILENT, "stages[1].rh_max_pct", 80.0) == 78.0  # still logged, in force
        assert [e.kind for e in reversed(audit.entries(s, subject=f"l3:{a.id}"))] == \
            ["l3.setpoint_changed", "l3.edge_no_ack"]


def test_zone_scoped_change_is_logged_but_not_published(eng, edge):
    agent, cloud = edge
    a = autonomy.apply_and_publish(eng, "system", FAC, "stages[1].t_max_c", 25.5, reason="bay 1 hot",
                                   confidence=0.8, zone_id="z1", zenoh_session=cloud, timeout_s=2)
    assert a.edge_status == "not_sent" and "zone-scoped" in a.edge["detail"]
    assert agent.current_recipe.stages[1].t_max_c == 25.0
