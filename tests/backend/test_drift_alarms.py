"""Migration 0012 on a database that already holds rule and anomaly alarms and an L3 action, and
the CHECKs that keep a zone-less alarm to the drift kind (the drift path itself is tested with a
real edge in test_workflow_deploy.py)."""

from __future__ import annotations

import pytest
import sqlalchemy as sa
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from backend import alarms as al, recipes, workflow
from backend.drift import store_drift_alarms
from backend.principal import Principal

T0 = 1_780_000_000 * 10**9
MIN = 60 * 10**9
ROOT = Principal("root", {"admin": None})


def _seed_0011(c) -> None:
    """A facility, a zone with a point, a rule alarm, an anomaly alarm and an L3 action, in raw SQL
    (the ORM models are those of the head revision)."""
    c.execute(sa.text("INSERT INTO facilities (id, name, kind, latitude_deg, longitude_deg, elevation_m, timezone, "
                      "climate_zone) VALUES ('mg', 'mg', 'indoor', 36, -115, 600, 'UTC', 'x')"))
    zid = c.execute(sa.text("INSERT INTO zones (facility_id, key, name, floor_area_m2, volume_m3) "
                            "VALUES ('mg', 'bay-1', 'bay-1', 100, 400) RETURNING id")).scalar_one()
    pid = c.execute(sa.text("INSERT INTO points (zone_id, name, quantity, unit, sensor, index) "
                            "VALUES (:z, 'air_t_1', 'air_temperature', 'degC', 's', 0) RETURNING id"),
                    {"z": zid}).scalar_one()
    rid = c.execute(sa.text("INSERT INTO alarm_rules (name, quantity, unit, high, delay_s, severity) "
                            "VALUES ('warm', 'air_temperature', 'degC', 30, 600, 'critical') RETURNING id")).scalar_one()
    c.execute(sa.text("INSERT INTO alarms (rule_id, point_id, facility_id, zone_id, start_ns, end_ns, peak, "
                      "limit_crossed, state) VALUES (:r, :p, 'mg', :z, :s, :e, 31.5, 'high', 'cleared')"),
              {"r": rid, "p": pid, "z": zid, "s": T0, "e": T0 + 12 * MIN})
    c.execute(sa.text("INSERT INTO alarms (source, facility_id, zone_id, start_ns, state, category, detector, "
                      "severity, score, threshold, points, explanation, evidence, last_seen_ns) VALUES "
                      "('anomaly', 'mg', :z, :s, 'active', 'sensor_drift', 'd', 'warning', 5, 3, "
                      "ARRAY['air_t_1'], 'x', '{}'::jsonb, :l)"), {"z": zid, "s": T0, "l": T0 + MIN})
    c.execute(sa.text("INSERT INTO autonomous_actions (facility_id, parameter, old_value, new_value, reason, "
                      "confidence) VALUES ('mg', 'stages[1].t_max_c', 25, 26, 'heat', 0.8)"))


def _snapshot(c) -> dict:
    return {t: [dict(r) for r in c.execute(sa.text(f"SELECT * FROM {t} ORDER BY id")).mappings()]
            for t in ("alarms", "autonomous_actions")}


def test_migration_keeps_rule_and_anomaly_alarms_and_downgrade_drops_only_drift(new_database):
    from alembic import command

    from backend.db import migrate
    from backend.db.engine import make_engine

    eng = make_engine(new_database())
    try:
        migrate.upgrade(eng, "0011_whatif_runs")
        with eng.begin() as c:
            _seed_0011(c)
            old = _snapshot(c)
        migrate.upgrade(eng)
        with eng.begin() as c:
            new = _snapshot(c)
            for t, rows in old.items():  # every old column's value as it was; the new columns NULL
                assert [{k: v for k, v in r.items() if k in rows[0]} for r in new[t]] == rows
            assert {(r["proposal_id"], r["kpi"]) for r in new["alarms"]} == {(None, None)}
            assert [(r["edge_status"], r["undo_edge_status"]) for r in new["autonomous_actions"]] == [(None, None)]
            assert sorted(a["source"] for a in al.list_alarms(c)) == ["anomaly", "rule"]
        with Session(eng) as s, s.begin():
            recipes.import_library(s, ROOT)
            recipes.assign(s, ROOT, "mg", "lettuce-butterhead", reason="x")
            body = recipes.current_recipe(s, "mg").body
            body = {**body, "stages": [dict(st) for st in body["stages"]]}
            body["stages"][1]["vpd_day_kpa"] = 1.0
            prop = workflow.propose(s, Principal("ana", {"agronomist": None}), "mg", body)
            (ev,) = store_drift_alarms(s, proposal_id=prop.id, facility_id="mg", whatif_id=1, since_ns=T0,
                                       checked_ns=T0 + 60 * MIN,
                                       outside=[{"kpi": "t_mean_c", "live": 25.0, "band": [20.5, 23.5]}])
            assert ev[0] == "raised"
        with eng.begin() as c:
            assert sorted(a["source"] for a in al.list_alarms(c, facility_id="mg")) == ["anomaly", "drift", "rule"]
            acked = al.acknowledge(c, ev[1], by="op")  # a zone-less alarm is acknowledged like any other
            assert (acked["source"], acked["zone_id"], acked["ack_by"]) == ("drift", None, "op")
        cfg = migrate.alembic_config(eng)
        with eng.begin() as c:
            cfg.attributes["connection"] = c
            command.downgrade(cfg, "0011_whatif_runs")
        with eng.connect() as c:
            assert _snapshot(c) == old
            cols = dict(c.execute(sa.text("SELECT column_name, is_nullable FROM information_schema.columns "
                                          "WHERE table_name = 'alarms'")).all())
        assert cols["zone_id"] == "NO" and "proposal_id" not in cols and "kpi" not in cols
        assert migrate.upgrade(eng)[1] == migrate.head_revision()  # and up again
    finally:
        eng.dispose()


@pytest.fixture
def conn(committed_engine):
    with committed_engine.begin() as c:
        c.execute(sa.text("INSERT INTO facilities (id, name, kind, latitude_deg, longitude_deg, elevation_m, "
                          "timezone, climate_zone) VALUES ('ck', 'ck', 'indoor', 36, -115, 600, 'UTC', 'x')"))
        zid = c.execute(sa.text("INSERT INTO zones (facility_id, key, name, floor_area_m2, volume_m3) "
                                "VALUES ('ck', 'bay-1', 'bay-1', 100, 400) RETURNING id")).scalar_one()
    with Session(committed_engine) as s, s.begin():
        recipes.import_library(s, ROOT)
        recipes.assign(s, ROOT, "ck", "lettuce-butterhead", reason="x")
        body = recipes.current_recipe(s, "ck").body
        body = {**body, "stages": [dict(st) for st in body["stages"]]}
        body["stages"][1]["vpd_day_kpa"] = 1.0
        pid = workflow.propose(s, Principal("ana", {"agronomist": None}), "ck", body).id
    with committed_engine.connect() as c:
        yield c, zid, pid
        c.rollback()


def _insert(c, **values):
    from backend.db.models_alarms import Alarm

    with c.begin_nested():
        c.execute(sa.insert(Alarm).values(**{"facility_id": "ck", "start_ns": T0, "state": "active", **values}))


DRIFT = dict(source="drift", category="recipe_drift", severity="warning", limit_crossed="high", explanation="x",
             evidence={}, kpi="t_mean_c")


def test_only_a_drift_alarm_may_lack_a_zone(conn):
    c, zid, pid = conn
    _insert(c, proposal_id=pid, **DRIFT)  # zone-less drift: admitted
    for bad in ({"source": "anomaly", "category": "sensor_drift", "detector": "d", "severity": "warning", "score": 1.0,
                 "threshold": 0.5, "points": ["p"], "evidence": {}, "last_seen_ns": T0 + MIN},  # no zone
                {**DRIFT, "proposal_id": pid, "zone_id": zid, "kpi": "rh_mean_pct"},  # a drift with a zone
                {**DRIFT, "kpi": "rh_mean_pct"},  # a drift naming no proposal
                {"source": "anomaly", "zone_id": zid, "category": "recipe_drift", "detector": "d",
                 "severity": "warning", "score": 1.0, "threshold": 0.5, "points": ["p"], "evidence": {},
                 "last_seen_ns": T0 + MIN}):  # an anomaly passing as a drift
        with pytest.raises(IntegrityError, match="ck_alarms_kind"):
            _insert(c, **bad)
    with pytest.raises(IntegrityError, match="uq_alarms_drift"):  # one per proposal and KPI
        _insert(c, proposal_id=pid, **{**DRIFT, "start_ns": T0 + MIN})
