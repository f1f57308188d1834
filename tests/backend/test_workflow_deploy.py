"""Deploy and roll back approved proposals to a real edge agent over a real Zenoh session on 127.0.0.1.

The edge (``twin.edge.EdgeAgent``) listens on a loopback port with scouting off and enforces a
stricter operator envelope (CO2 <= 1100 ppm) than the cloud's default, so a recipe the cloud
accepts can be refused at the edge; the test sees the edge's own reason."""

from __future__ import annotations

import copy
import time

import pytest
import sqlalchemy as sa
from sqlalchemy.orm import Session

from backend import audit, recipes, workflow
from backend.db import migrate
from backend.db.engine import make_engine
from backend.db.models import Facility
from backend.db.models_twin import WhatIfRun
from backend.db.models_workflow import RecipeVersion
from backend.principal import AccessRefused, Principal
from twin.control.guardrails import Guardrails
from twin.telemetry.keyspace import zenoh_config

FAC = "wf-edge"
ANA = Principal("ana", {"agronomist": frozenset({FAC})})
BOB = Principal("bob", {"approver": frozenset({FAC})})
NS = 10**9


@pytest.fixture(scope="module")
def _db(new_database):
    """One migrated database for the module; each test starts from the same rows (see ``eng``)."""
    e = make_engine(new_database())
    migrate.upgrade(e)
    yield e
    e.dispose()


@pytest.fixture
def eng(_db):
    """Two facilities running lettuce-butterhead version 1, wf-edge with three documented cycles.
    Rows of earlier tests are deleted first (the audit log, append-only, keeps growing: tests
    look at their own proposals' entries)."""
    e = _db
    with Session(e) as s, s.begin():
        s.execute(sa.delete(Facility).where(Facility.id.in_([FAC, "wf-silent"])))  # cascades to their rows
        s.execute(sa.delete(RecipeVersion))
        for fid in (FAC, "wf-silent"):
            s.add(Facility(id=fid, name=fid, kind="indoor", latitude_deg=36.0, longitude_deg=-115.0,
                           elevation_m=600.0, timezone="UTC", climate_zone="hot-dry"))
        s.flush()
        recipes.import_library(s, ANA)
        recipes.assign(s, BOB, FAC, "lettuce-butterhead", reason="commissioning")
        recipes.assign(s, Principal("root", {"admin": None}), "wf-silent", "lettuce-butterhead", reason="x")
        for i in range(3):
            c = recipes.start_cycle(s, ANA, FAC, started_ns=(1_700_000_000 + i * 100) * NS)
            recipes.complete_cycle(s, ANA, c.id, yield_g_m2=3000, quality="A", ended_ns=(1_700_000_050 + i * 100) * NS)
    yield e


@pytest.fixture
def edge(edge_link, eng):
    with Session(eng) as s:
        base = recipes.validate_recipe(recipes.current_recipe(s, FAC).body)
    with edge_link(FAC, base, guardrails=Guardrails(co2_max_ppm=1100)) as (agent, _src, cloud, _port):
        yield agent, cloud


def _approved(eng, facility=FAC, **stage1):
    with Session(eng, expire_on_commit=False) as s, s.begin():
        body = copy.deepcopy(recipes.current_recipe(s, facility).body)
        body["stages"][1].update(stage1)
        who = ANA if facility == FAC else Principal("ana", {"agronomist": None})
        p = workflow.propose(s, who, facility, body)
        p.state = "simulating"
        s.add(WhatIfRun(facility_id=facility, proposal_id=p.id, calibration_id=None,
                        twin_version=workflow.current_twin_version(), seed=0, start_ns=1, horizon_days=7.0,
                        status="done", created_by="ana",
                        result={"metrics": {"rh_mean_pct": {"proposed": {"value": 68.0, "lo": 66.0, "hi": 70.0}}},
                                "band": {"t_mean_c": [21.0, 23.0], "vpd_std_kpa": [0.0, 0.2]}}))
        s.flush()
        workflow.sync_simulation(s, p)
        if facility == FAC:
            workflow.approve(s, BOB, p.id, "twin agrees")
        else:
            p.state = "approved"
    return p.id


def _kinds(eng, pid):
    with Session(eng) as s:
        return [e.kind for e in reversed(audit.entries(s, subject=f"proposal:{pid}"))]


def test_deploy_gets_the_edge_ack_and_rollback_restores_the_base(eng, edge):
    agent, cloud = edge
    pid = _approved(eng, vpd_day_kpa=1.0)
    p = workflow.deploy(eng, BOB, pid, zenoh_session=cloud, timeout_s=10)
    assert p.state == "deployed" and p.ack["accepted"] is True and p.ack["recipe_id"] == "lettuce-butterhead"
    assert agent.current_recipe.stages[1].vpd_day_kpa == 1.0
    with Session(eng) as s:
        cur = recipes.current_recipe(s, FAC)
        assert (cur.version, cur.id) == (2, p.deployed_version_id)
        assert audit.verify(s).ok
    assert _kinds(eng, pid) == ["proposal.created", "proposal.simulated", "proposal.approved", "proposal.deployed"]
    with pytest.raises(workflow.IllegalTransition, match="is 'deployed'; deploy needs state 'approved'"):
        workflow.deploy(eng, BOB, pid, zenoh_session=cloud, timeout_s=2)

    with pytest.raises(workflow.ApprovalRefused, match="reason required"):
        workflow.rollback(eng, BOB, pid, "", zenoh_session=cloud)
    p = workflow.rollback(eng, BOB, pid, "yield risk", zenoh_session=cloud, timeout_s=10)
    assert p.state == "rolled_back" and agent.current_recipe.stages[1].vpd_day_kpa == 0.9
    with Session(eng) as s:
        assert recipes.current_recipe(s, FAC).version == 1
        assert audit.verify(s).ok
    assert _kinds(eng, pid)[-1] == "proposal.rolled_back"


def test_recipe_the_edge_refuses_is_reported_with_the_edges_reason(eng, edge):
    agent, cloud = edge
    pid = _approved(eng, co2_ppm=1200)  # inside the cloud's envelope (1500), outside this edge's (1100)
    with pytest.raises(workflow.EdgeRefused, match=r"edge refused .*co2_ppm expected <= 1100") as e:
        workflow.deploy(eng, BOB, pid, zenoh_session=cloud, timeout_s=10)
    assert e.value.ack["accepted"] is False
    with Session(eng) as s:
        p = workflow.get_proposal(s, pid)
        assert p.state == "approved" and p.ack["accepted"] is False and "1100" in p.error
        assert recipes.current_recipe(s, FAC).version == 1
        assert s.execute(sa.select(sa.func.count()).select_from(RecipeVersion)
                         .where(RecipeVersion.recipe_id == "lettuce-butterhead")).scalar_one() == 1
    assert agent.current_recipe.stages[1].co2_ppm == 1000
    assert _kinds(eng, pid)[-1] == "proposal.deploy_refused"


def test_no_ack_changes_nothing(eng, edge):
    _agent, cloud = edge
    pid = _approved(eng, facility="wf-silent", vpd_day_kpa=1.0)  # no edge answers for this facility
    with Session(eng) as s:
        head = audit.verify(s).head_seq
    t0 = time.monotonic()
    with pytest.raises(workflow.NoAck, match="no acknowledgement .* within 1.5 s; nothing was changed"):
        workflow.deploy(eng, BOB.__class__("root", {"admin": None}), pid, zenoh_session=cloud, timeout_s=1.5)
    assert 1.4 < time.monotonic() - t0 < 5
    with Session(eng) as s:
        assert audit.verify(s).head_seq == head
        assert workflow.get_proposal(s, pid).state == "approved"
        assert recipes.current_recipe(s, "wf-silent").version == 1


def _rollups(eng, start_ns, t_c, rh_pct, minutes=10):
    """Minute rollups of one air-T and one RH point (one sample a minute) from ``start_ns``."""
    from datetime import datetime, timezone

    from backend.db.models import Point, Zone
    from backend.ingest.rollup import create_partitions

    with Session(eng) as s, s.begin():
        z = s.execute(sa.select(Zone).where(Zone.facility_id == FAC, Zone.key == "z1")).scalars().first()
        if z is None:
            z = Zone(facility_id=FAC, key="z1", name="z1", floor_area_m2=10.0, volume_m3=30.0)
            s.add(z)
            s.flush()
            s.add_all([Point(zone_id=z.id, name="t", quantity="air_t", unit="degC", sensor="", index=0),
                       Point(zone_id=z.id, name="rh", quantity="air_rh", unit="%", sensor="", index=1)])
            s.flush()
        pts = {p.quantity: p.id for p in s.execute(sa.select(Point).where(Point.zone_id == z.id)).scalars()}
        t0 = (start_ns // (60 * NS) + 1) * 60 * NS
        buckets = [datetime.fromtimestamp((t0 + i * 60 * NS) / NS, timezone.utc) for i in range(minutes)]
        conn = s.connection()
        create_partitions(conn, table="rollup_1m",
                          months={b.replace(day=1, hour=0, minute=0, second=0, microsecond=0) for b in buckets})
        for i, b in enumerate(buckets):
            for q, v in (("air_t", t_c + 0.1 * (i % 2)), ("air_rh", rh_pct)):
                conn.execute(sa.text("INSERT INTO rollup_1m (point_id, bucket, n, vmin, vmax, vsum, vsumsq, "
                                     "last_value, last_t_ns) VALUES (:p, :b, 1, :v, :v, :v, :v * :v, :v, :t)"),
                             {"p": pts[q], "b": b, "v": v, "t": int(b.timestamp() * NS)})


def test_drift_after_deploy_offers_rollback_when_live_kpis_leave_the_band(eng, edge):
    _agent, cloud = edge
    pid = _approved(eng, vpd_day_kpa=1.0)
    workflow.deploy(eng, BOB, pid, zenoh_session=cloud, timeout_s=10)
    now = time.time_ns()
    _rollups(eng, now, 22.0, 68.0)
    ok = workflow.check_drift(eng, pid)
    assert ok["offers_rollback"] is False and ok["kpis"]["t_mean_c"] == pytest.approx(22.05)
    assert ok["kpis"]["minutes"] == 10 and ok["kpis"]["vpd_std_kpa"] < 0.02
    _rollups(eng, now + 10 * 60 * NS, 26.0, 68.0)  # a hot spell after it: the mean leaves [21, 23]
    bad = workflow.check_drift(eng, pid)
    assert bad["offers_rollback"] is True and [o["kpi"] for o in bad["outside"]] == ["t_mean_c"]
    assert bad["band"]["t_mean_c"] == [20.5, 23.5] and bad["band"]["rh_mean_pct"] == [63.0, 73.0]
    with Session(eng) as s:
        assert workflow.get_proposal(s, pid).drift["offers_rollback"] is True
    assert _kinds(eng, pid)[-1] == "proposal.drift_detected"


def test_simulate_that_cannot_run_returns_to_draft_with_the_error(eng):
    # wf-edge has no registered facility spec, so the what-if cannot run (whichever the reason
    # the what-if module gives, or its absence); the proposal must not stay 'simulating'
    with Session(eng, expire_on_commit=False) as s, s.begin():
        body = copy.deepcopy(recipes.current_recipe(s, FAC).body)
        body["stages"][1]["vpd_day_kpa"] = 1.0
        pid = workflow.propose(s, ANA, FAC, body).id
    with pytest.raises(AccessRefused, match="role agronomist required"):
        workflow.simulate(eng, BOB, pid, days=1, seed=0)
    with pytest.raises(workflow.ProposalInvalid, match="days: expected a horizon within"):
        workflow.simulate(eng, ANA, pid, days=0)
    p = workflow.simulate(eng, ANA, pid, days=1, seed=0)
    assert p.state == "draft" and p.error
    kinds = _kinds(eng, pid)
    assert kinds[:2] == ["proposal.created", "proposal.simulating"] and kinds[-1] == "proposal.simulation_failed"
    with Session(eng) as s:
        assert audit.verify(s).ok


# ------------------------------------------------------------------------------- drift alarms


def _drift_alarms(eng):
    from backend import alarms as al

    with eng.connect() as c:
        return al.list_alarms(c, facility_id=FAC, source="drift")


def test_drift_alarm_is_stored_once_published_and_offers_the_rollback(eng, edge, free_port, wait_for):
    import json

    import zenoh
    from fastapi.testclient import TestClient

    from backend.api.app import create_app

    _agent, cloud = edge
    pid = _approved(eng, vpd_day_kpa=1.0)
    workflow.deploy(eng, BOB, pid, zenoh_session=cloud, timeout_s=10)
    now = time.time_ns()
    _rollups(eng, now, 22.0, 68.0)
    # within the band: no alarm
    ok = workflow.check_drift(eng, pid, publish=False)
    assert ok["outside"] == [] and ok["alarms"] == [] and _drift_alarms(eng) == []

    port = free_port()
    got: list[dict] = []
    probes: list[bytes] = []
    listener = zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    pub = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        listener.declare_subscriber(
            "canopy/*/alarm", lambda s: (probes if str(s.key_expr) == "canopy/probe/alarm" else got).append(
                (str(s.key_expr), json.loads(s.payload.to_bytes()))))
        assert wait_for(lambda: pub.put("canopy/probe/alarm", b"{}") or bool(probes), 10, 0.1)
        _rollups(eng, now + 10 * 60 * NS, 26.0, 68.0)  # a hot spell: the mean 24.05 °C leaves [20.5, 23.5]
        bad = workflow.check_drift(eng, pid, zenoh_session=pub)
        assert [o["kpi"] for o in bad["outside"]] == ["t_mean_c"] and bad["published"] == 1
        (a,) = _drift_alarms(eng)
        assert bad["raised"] == [a["id"]] and [x["id"] for x in bad["alarms"]] == [a["id"]]
        assert (a["source"], a["category"], a["zone_id"], a["zone_key"], a["kpi"], a["proposal_id"]) == \
            ("drift", "recipe_drift", None, None, "t_mean_c", pid)
        assert a["state"] == "active" and a["limit_crossed"] == "high" and a["severity"] == "warning"
        ev = a["evidence"]
        assert ev["proposal_id"] == pid and ev["kpi"] == "t_mean_c" and ev["predicted_band"] == [20.5, 23.5]
        assert ev["live"] == pytest.approx(24.05) and ev["whatif_id"] == bad["whatif_id"]
        assert ev["window"]["start_ns"] == bad["since_ns"] and ev["window"]["end_ns"] > ev["window"]["start_ns"]
        assert a["rollback"] == {"proposal_id": pid, "api": f"POST /api/v1/proposals/{pid}/rollback",
                                 "cli": f"canopy approval rollback {pid} --reason TEXT"}
        assert wait_for(lambda: len(got) >= 1, 10)
        ((key, msg),) = got
        assert key == f"canopy/{FAC}/alarm" and msg["event"] == "raised" and msg["alarm"]["id"] == a["id"]
        assert msg["alarm"]["evidence"]["proposal_id"] == pid

        # the same check again: no second alarm, the repeat counted, nothing published
        again = workflow.check_drift(eng, pid, zenoh_session=pub)
        assert again["raised"] == [] and again["published"] == 0
        (a2,) = _drift_alarms(eng)
        assert a2["id"] == a["id"] and a2["repeat_count"] == 1 and a2["evidence"]["latest"]["live"] == \
            pytest.approx(24.05)
        time.sleep(0.3)
        assert len(got) == 1
    finally:
        pub.close()
        listener.close()

    # the alarm list of the API shows it (a facility-level alarm: no zone) with its rollback
    with TestClient(create_app(eng)) as c:
        r = c.get(f"/api/v1/alarms?facility={FAC}&source=drift")
        assert r.status_code == 200, r.text
        (la,) = r.json()
        assert la["zone_id"] is None and la["zone_key"] is None and la["rollback"]["proposal_id"] == pid
        assert [x["source"] for x in c.get(f"/api/v1/alarms?facility={FAC}").json()] == ["drift"]

    # the approver rolls back from the alarm through the ordinary rollback: the alarm clears
    p = workflow.rollback(eng, BOB, a["rollback"]["proposal_id"], "drift alarm: too hot", zenoh_session=cloud,
                          timeout_s=10)
    assert p.state == "rolled_back"
    (a3,) = _drift_alarms(eng)
    assert a3["state"] == "cleared" and a3["end_ns"] > a3["start_ns"] and a3["rollback"] is None
    with Session(eng) as s:
        e = audit.entries(s, subject=f"proposal:{pid}")[0]
        assert e.kind == "proposal.rolled_back" and e.payload["drift_alarms_cleared"] == [a["id"]]
        assert audit.verify(s).ok


def test_drift_alarm_severity_is_critical_a_band_width_off(eng, edge):
    _agent, cloud = edge
    pid = _approved(eng, vpd_day_kpa=1.0)
    workflow.deploy(eng, BOB, pid, zenoh_session=cloud, timeout_s=10)
    _rollups(eng, time.time_ns(), 27.0, 68.0)  # 27.05 °C: 3.55 °C above [20.5, 23.5], more than its 3 °C width
    res = workflow.check_drift(eng, pid, publish=False)
    (a,) = res["alarms"]
    assert a["severity"] == "critical" and a["limit_crossed"] == "high"
