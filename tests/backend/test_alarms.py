"""Threshold alarms against a real PostgreSQL server: episodes, idempotency, filters, API, CLI.

Expected episodes are worked out by hand from the minute series each test writes (1-minute
rollup rows inserted directly), or counted with the control study's independent loop
(``twin.sim.study.alarm_episodes``).
"""

from __future__ import annotations

from datetime import datetime, timezone

import numpy as np
import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from backend import alarms as al
from backend.api.app import create_app
from backend.db.models import Facility, Point, Zone
from backend.db.models_alarms import Alarm, AlarmRule
from backend.ingest.rollup import month_bounds, partition_name
from twin.sim.study import alarm_episodes

MIN = 60 * 10**9
T0 = (1_780_000_000 // 60 + 1) * MIN  # a minute start, 2026-05-28T20:27:00Z [ns]
N = 4  # samples per rollup row: a power of two, so that vsum / n gives the mean back exactly


# ------------------------------------------------------------------------------------- helpers


def _facility(conn, fid: str, zones: dict[str, list[tuple[str, str, str]]]) -> dict[tuple[str, str], int]:
    """Register ``fid`` with zones of points ``(name, quantity, unit)``; return {(zone, point): point id}."""
    conn.execute(sa.insert(Facility).values(id=fid, name=fid, kind="greenhouse", latitude_deg=40.0,
                                            longitude_deg=-80.0, elevation_m=100.0, timezone="UTC",
                                            climate_zone="x"))
    ids = {}
    for key, points in zones.items():
        zid = conn.execute(sa.insert(Zone).values(facility_id=fid, key=key, name=key, floor_area_m2=100.0,
                                                  volume_m3=400.0).returning(Zone.id)).scalar_one()
        for i, (name, q, unit) in enumerate(points):
            ids[(key, name)] = conn.execute(sa.insert(Point).values(
                zone_id=zid, name=name, quantity=q, unit=unit, sensor="s", index=i).returning(Point.id)).scalar_one()
    return ids


def _zone_ids(conn) -> list[int]:
    return conn.execute(sa.select(Zone.id)).scalars().all()


def _minutes(conn, point_id: int, means, *, first: int = 0) -> None:
    """Rollup rows of minutes ``first, first + 1, ...`` after T0 with the given means (NaN: no row)."""
    rows = []
    for i, m in enumerate(means):
        if m is None or m != m:
            continue
        b = T0 + (first + i) * MIN
        rows.append({"p": point_id, "b": datetime.fromtimestamp(b / 1e9, tz=timezone.utc), "n": N, "lo": m, "hi": m,
                     "s": m * N, "s2": m * m * N, "last": m, "lt": b + 50 * 10**9})
    if not rows:
        return
    lo, hi = month_bounds(datetime.fromtimestamp(T0 / 1e9, tz=timezone.utc))
    conn.execute(sa.text(f'CREATE TABLE IF NOT EXISTS rollup_parts."{partition_name("rollup_1m", lo)}" '
                         f"PARTITION OF public.rollup_1m FOR VALUES FROM ('{lo.isoformat()}') TO ('{hi.isoformat()}')"))
    conn.execute(sa.text(
        "INSERT INTO rollup_1m (point_id, bucket, n, vmin, vmax, vsum, vsumsq, last_value, last_t_ns) "
        "VALUES (:p, :b, :n, :lo, :hi, :s, :s2, :last, :lt) ON CONFLICT (point_id, bucket) DO UPDATE SET "
        "n = EXCLUDED.n, vmin = EXCLUDED.vmin, vmax = EXCLUDED.vmax, vsum = EXCLUDED.vsum, "
        "vsumsq = EXCLUDED.vsumsq, last_value = EXCLUDED.last_value, last_t_ns = EXCLUDED.last_t_ns"), rows)


def _rule(conn, name="t-high", **kw) -> int:
    args = dict(name=name, quantity="air_temperature", unit="degC", high=30.0, delay_s=600)
    args.update(kw)
    return al.create_rule(conn, al.RuleSpec(**args))["id"]


def _alarms(conn, rule_id: int | None = None) -> list[tuple]:
    """(point_id, start minute, end minute or None, peak, limit, state) in start order."""
    q = sa.select(Alarm.point_id, Alarm.start_ns, Alarm.end_ns, Alarm.peak, Alarm.limit_crossed, Alarm.state)
    if rule_id is not None:
        q = q.where(Alarm.rule_id == rule_id)
    return [(p, (s - T0) // MIN, None if e is None else (e - T0) // MIN, pk, lim, st)
            for p, s, e, pk, lim, st in conn.execute(q.order_by(Alarm.point_id, Alarm.start_ns)).all()]


def _evaluate(conn, first: int, last: int, **kw) -> int:
    """Evaluate minutes ``first .. last`` (sample times inside them) of every zone."""
    return al.evaluate_alarms(conn, zone_ids=_zone_ids(conn), start_ns=T0 + first * MIN,
                              end_ns=T0 + last * MIN + 59 * 10**9, **kw)


@pytest.fixture
def conn(db_session):
    return db_session.connection()


@pytest.fixture
def gh(conn) -> dict[tuple[str, str], int]:
    return _facility(conn, "gh-a", {"bay-1": [("air_t_1", "air_temperature", "degC"),
                                              ("air_rh_1", "relative_humidity", "%")],
                                    "bay-2": [("air_t_1", "air_temperature", "degC")]})


# ------------------------------------------------------------------------------ the episode rule


def test_twelve_minutes_above_with_ten_minute_delay_is_one_episode_from_minute_0(conn, gh):
    p = gh[("bay-1", "air_t_1")]
    means = [30.5, 31.0, 32.5, 31.25, 33.75, 31.0, 30.25, 31.5, 32.0, 30.75, 31.0, 30.5] + [25.0] * 8
    _minutes(conn, p, means)
    rid = _rule(conn)
    assert _evaluate(conn, 0, 19) == 1
    assert _alarms(conn, rid) == [(p, 0, 12, 33.75, "high", "cleared")]


@pytest.mark.parametrize(("above", "expected"), [(8, 0), (9, 0), (10, 1), (11, 1)])
def test_delay_counts_whole_minutes(conn, gh, above, expected):
    p = gh[("bay-1", "air_t_1")]
    _minutes(conn, p, [31.0] * above + [29.0] * 5)
    rid = _rule(conn)
    _evaluate(conn, 0, above + 4)
    got = _alarms(conn, rid)
    assert len(got) == expected
    if expected:
        assert got == [(p, 0, above, 31.0, "high", "cleared")]


def test_minute_back_within_limits_ends_the_episode(conn, gh):
    p = gh[("bay-1", "air_t_1")]
    # 12 above, one at exactly the limit (within: the rule is "mean > high"), 12 above, then within
    _minutes(conn, p, [31.0] * 11 + [34.0] + [30.0] + [32.0] * 12 + [20.0])
    rid = _rule(conn)
    _evaluate(conn, 0, 25)
    assert _alarms(conn, rid) == [(p, 0, 12, 34.0, "high", "cleared"), (p, 13, 25, 32.0, "high", "cleared")]


def test_missing_minute_breaks_a_run(conn, gh):
    p = gh[("bay-1", "air_t_1")]
    _minutes(conn, p, [31.0] * 6 + [None] + [31.0] * 7 + [20.0])
    rid = _rule(conn)
    _evaluate(conn, 0, 14)
    assert _alarms(conn, rid) == []
    al.delete_rule(conn, rid)
    rid = _rule(conn, delay_s=360)  # 6 minutes: both runs qualify on their own
    _evaluate(conn, 0, 14)
    assert _alarms(conn, rid) == [(p, 0, 6, 31.0, "high", "cleared"), (p, 7, 14, 31.0, "high", "cleared")]


def test_low_limit_peak_is_the_lowest_mean_and_sides_are_separate_runs(conn, gh):
    p = gh[("bay-1", "air_t_1")]
    # 3 below, then straight to 2 above: two runs on different sides, delay 2 min
    _minutes(conn, p, [20.0, 14.5, 12.25, 14.0, 31.0, 30.5, 20.0])
    rid = _rule(conn, low=15.0, high=30.0, delay_s=120)
    _evaluate(conn, 0, 6)
    assert _alarms(conn, rid) == [(p, 1, 4, 12.25, "low", "cleared"), (p, 4, 6, 31.0, "high", "cleared")]


def test_zero_delay_fires_on_one_minute(conn, gh):
    p = gh[("bay-1", "air_t_1")]
    _minutes(conn, p, [20.0, 31.0, 20.0])
    rid = _rule(conn, delay_s=0)
    _evaluate(conn, 0, 2)
    assert _alarms(conn, rid) == [(p, 1, 2, 31.0, "high", "cleared")]


def test_run_at_the_end_of_the_data_stays_active_then_clears_in_place(conn, gh):
    p = gh[("bay-1", "air_t_1")]
    _minutes(conn, p, [20.0] * 3 + [31.0] * 12)
    rid = _rule(conn)
    assert _evaluate(conn, 0, 14) == 1
    assert _alarms(conn, rid) == [(p, 3, None, 31.0, "high", "active")]
    (aid,) = conn.execute(sa.select(Alarm.id)).scalars().all()
    al.acknowledge(conn, aid, by="ops")
    # the next data (as the next file or live fold would write it): still above, then back
    _minutes(conn, p, [35.0] * 3 + [20.0] * 2, first=15)
    assert _evaluate(conn, 15, 19) == 1
    assert _alarms(conn, rid) == [(p, 3, 18, 35.0, "high", "cleared")]
    row = conn.execute(sa.select(Alarm.id, Alarm.ack_by)).one()
    assert tuple(row) == (aid, "ops")  # the same row, acknowledgement kept


def test_evaluating_twice_writes_nothing(conn, gh):
    p, q = gh[("bay-1", "air_t_1")], gh[("bay-2", "air_t_1")]
    _minutes(conn, p, [31.0] * 12 + [20.0] * 3 + [31.0] * 11)
    _minutes(conn, q, [10.0] * 15)
    rid = _rule(conn, low=12.0)
    assert _evaluate(conn, 0, 25) == 3
    before = conn.execute(sa.select(Alarm.__table__)).all()
    assert _evaluate(conn, 0, 25) == 0
    assert _evaluate(conn, 5, 20) == 0
    assert conn.execute(sa.select(Alarm.__table__)).all() == before
    assert _alarms(conn, rid) == [(p, 0, 12, 31.0, "high", "cleared"), (p, 15, None, 31.0, "high", "active"),
                                  (q, 0, None, 10.0, "low", "active")]


def test_episode_crossing_the_window_start_is_found_whole(conn, gh):
    p = gh[("bay-1", "air_t_1")]
    _minutes(conn, p, [20.0] + [31.0] * 40 + [20.0])
    rid = _rule(conn)
    # only minutes 35..41 were "just written": the run began 34 minutes before the window
    assert _evaluate(conn, 35, 41) == 1
    assert _alarms(conn, rid) == [(p, 1, 41, 31.0, "high", "cleared")]
    assert _evaluate(conn, 0, 41) == 0


def test_window_by_window_equals_all_at_once(conn, gh):
    """Live folds: one minute at a time, with a partial last minute that a later fold changes."""
    p = gh[("bay-1", "air_t_1")]
    rng = np.random.default_rng(5)
    means = np.round(rng.choice([20.0, 31.0, 10.0], size=300, p=[0.3, 0.6, 0.1]) + rng.uniform(0, 1, 300), 2)
    means[rng.random(300) < 0.02] = np.nan
    r1 = _rule(conn, name="hi", low=12.0, high=30.0, delay_s=240)
    r2 = _rule(conn, name="hi0", high=30.5, delay_s=0)
    for i, m in enumerate(means.tolist()):
        if i % 7 == 3:  # this fold first writes a misleading partial minute, corrected by the next fold
            _minutes(conn, p, [25.0 if m > 30 else 33.0], first=i)
            _evaluate(conn, i, i)
        _minutes(conn, p, [m], first=i)
        _evaluate(conn, i, i)
    step = {r: _alarms(conn, r) for r in (r1, r2)}
    conn.execute(sa.delete(Alarm))
    _evaluate(conn, 0, 299)
    assert {r: _alarms(conn, r) for r in (r1, r2)} == step
    assert step[r1] and step[r2]


def test_episode_count_matches_the_control_study_loop(conn, gh):
    p = gh[("bay-1", "air_t_1")]
    rng = np.random.default_rng(11)
    bad = rng.random(2000) < 0.85
    _minutes(conn, p, np.where(bad, 31.0, 25.0).tolist() + [25.0])
    rid = _rule(conn)
    _evaluate(conn, 0, 2000)
    got = _alarms(conn, rid)
    assert len(got) == alarm_episodes(bad[:, None], delay_steps=10) > 5
    padded = np.append(bad, False)
    for _, s, e, _, _, _ in got:
        assert padded[s:e].all() and e - s >= 10 and not padded[e] and (s == 0 or not padded[s - 1])


def test_find_episodes_is_vectorised_over_a_long_series():
    t = T0 + np.arange(200_000, dtype=np.int64) * MIN
    m = np.where((np.arange(200_000) // 30) % 2 == 0, 31.0, 20.0)
    eps = al.find_episodes(t, m, low=None, high=30.0, delay_s=600, open_end=True)
    assert len(eps) == 3334  # 3333 full 30-minute runs, and the last 20 minutes, still going on
    assert eps[0] == al.Episode(T0, T0 + 30 * MIN, 31.0, "high")
    assert eps[-1] == al.Episode(int(t[-20]), None, 31.0, "high")


# -------------------------------------------------------------------------------------- filters


def test_rules_select_by_quantity_facility_zone_and_point(conn, gh, caplog):
    other = _facility(conn, "gh-b", {"bay-1": [("air_t_1", "air_temperature", "degC")]})
    everywhere = _rule(conn, name="all")
    only_b = _rule(conn, name="b", facility_id="gh-b")
    only_bay2 = _rule(conn, name="bay-2", zone_key="bay-2")
    rh = _rule(conn, name="rh", quantity="relative_humidity", unit="%", high=95.0)
    named = _rule(conn, name="named", point_name="air_t_1", facility_id="gh-a")
    off = _rule(conn, name="off", enabled=False)
    al._warned.clear()
    # a point registered after the rules, in another unit: evaluation skips it for the degC rules
    zb = conn.execute(sa.select(Zone.id).where(Zone.facility_id == "gh-b")).scalar_one()
    other["bay-1", "air_t_k"] = conn.execute(sa.insert(Point).values(
        zone_id=zb, name="air_t_k", quantity="air_temperature", unit="K", sensor="s", index=1)
        .returning(Point.id)).scalar_one()
    for pid in (*gh.values(), *other.values()):
        _minutes(conn, pid, [31.0] * 12 + [20.0])
    with caplog.at_level("WARNING", logger="backend.alarms"):
        _evaluate(conn, 0, 12)
    assert "alarm rule 'all' skips point gh-b/bay-1/air_t_k: expected unit 'degC' (the rule's), found 'K'" \
        in caplog.messages

    def points(rid):
        return sorted(a[0] for a in _alarms(conn, rid))

    a1, a2, b1 = gh[("bay-1", "air_t_1")], gh[("bay-2", "air_t_1")], other[("bay-1", "air_t_1")]
    assert points(everywhere) == sorted([a1, a2, b1])  # the K point's unit differs: skipped
    assert points(only_b) == [b1]
    assert points(only_bay2) == [a2]
    assert points(rh) == []  # 31 % is within its limit
    assert points(named) == sorted([a1, a2])
    assert points(off) == []
    assert al.evaluate_alarms(conn, zone_ids=_zone_ids(conn), start_ns=T0, end_ns=T0 + 12 * MIN,
                              rule_ids=[only_b]) == 0


def test_no_matching_rule_costs_one_query(conn, gh, engine):
    _minutes(conn, gh[("bay-1", "air_t_1")], [31.0] * 12)
    _rule(conn, name="other", facility_id="gh-a", zone_key="nowhere")
    statements = []

    def count(*args):
        statements.append(args[2])

    sa.event.listen(engine, "before_cursor_execute", count)
    try:
        assert _evaluate(conn, 0, 11) == 0
        n_with_zone_query = len(statements)
        assert al.evaluate_alarms(conn, zone_ids=[], start_ns=T0, end_ns=T0) == 0
    finally:
        sa.event.remove(engine, "before_cursor_execute", count)
    assert n_with_zone_query == 2  # _zone_ids() of the test, then the one rule/point query
    assert len(statements) == 2


def test_evaluation_after_file_ingest(committed_engine, tmp_path):
    """Rollups written by the real pipeline: 12 minutes at 31 °C from the first minute."""
    from backend.archive import LocalStore
    from backend.ingest import ingest_file, synth

    with Session(committed_engine) as s:
        s.add(Facility(id="gh-1", name="G", kind="greenhouse", latitude_deg=0.0, longitude_deg=0.0,
                       elevation_m=0.0, timezone="UTC", climate_zone="x"))
        s.commit()
    t = T0 + np.arange(20 * 60, dtype=np.int64) * 10**9  # 1 Hz, 20 minutes
    v = np.full((t.size, 2), 50.0)
    v[:, 0] = np.where(t < T0 + 12 * MIN, 31.0, 22.0) + np.where(np.arange(t.size) == 100, 8.0, 0.0)
    path = tmp_path / "a.mcap"
    synth.write_arrays(path, facility_id="gh-1", data={"bay-1": (t, v)},
                       spec=synth.spec_toml({"bay-1": (100.0, 400.0)}))
    res = ingest_file(path, engine=committed_engine, store=LocalStore(tmp_path / "arch"), source="cli")
    with committed_engine.begin() as c:
        rid = _rule(c, name="warm")
        zones = c.execute(sa.select(Zone.id).where(Zone.facility_id == "gh-1")).scalars().all()
        assert al.evaluate_alarms(c, zone_ids=zones, start_ns=int(t[0]), end_ns=int(t[-1])) == 1
        got = _alarms(c, rid)
        assert al.evaluate_alarms(c, zone_ids=zones, start_ns=int(t[0]), end_ns=int(t[-1])) == 0
    assert res.status == "ingested"
    # minute 1 holds the 8 K spike of sample 100: its mean is 31 + 8/60
    assert got == [(got[0][0], 0, 12, pytest.approx(31.0 + 8.0 / 60), "high", "cleared")]


# ------------------------------------------------------------------------------- rule checks


@pytest.mark.parametrize(("fields", "message"), [
    ({"low": 30.0, "high": 20.0}, "limits: expected low < high, found low=30.0 >= high=20.0 [degC]"),
    ({"low": 20.0, "high": 20.0}, "limits: expected low < high, found low=20.0 >= high=20.0 [degC]"),
    ({"high": None}, "limits: expected a low or a high limit (or both), found neither"),
    ({"delay_s": -1}, "delay_s: expected an integer number of seconds from 0 to 604800, found -1"),
    ({"severity": "urgent"}, "severity: expected one of 'warning', 'critical', found 'urgent'"),
    ({"name": ""}, "name: expected a non-empty text of at most 128 characters, found ''"),
    ({"high": float("inf")}, "high: expected a finite number [degC], found inf"),
])
def test_bad_rules_are_rejected_with_the_field_named(conn, fields, message):
    with pytest.raises(al.BadRule) as err:
        _rule(conn, **fields)
    assert str(err.value) == message
    assert conn.execute(sa.select(sa.func.count()).select_from(AlarmRule)).scalar() == 0


def test_unit_must_match_the_selected_points(conn, gh):
    with pytest.raises(al.BadRule, match=r"unit: expected 'degC' \(the unit of the 2 registered points the rule "
                                         r"selects\), found 'K'"):
        _rule(conn, unit="K")
    _facility(conn, "gh-k", {"z": [("t", "air_temperature", "K")]})
    with pytest.raises(al.BadRule, match=r"units 'K' \(1 points\), 'degC' \(2 points\); expected a selection with one"):
        _rule(conn)
    assert _rule(conn, name="kelvin", unit="K", high=303.15, facility_id="gh-k")
    assert al.create_rule(conn, al.RuleSpec(name="later", quantity="vpd", unit="kPa", high=1.6))["matched_points"] == 0


# ------------------------------------------------------------------------------------------ API


@pytest.fixture
def api(committed_engine):
    with committed_engine.begin() as c:
        ids = _facility(c, "gh-a", {"bay-1": [("air_t_1", "air_temperature", "degC")],
                                    "bay-2": [("air_t_1", "air_temperature", "degC")]})
    with TestClient(create_app(committed_engine)) as client:
        yield client, ids


def _stored(engine) -> tuple:
    with engine.connect() as c:
        return (c.execute(sa.select(AlarmRule.__table__).order_by(AlarmRule.id)).all(),
                c.execute(sa.select(Alarm.__table__).order_by(Alarm.id)).all())


RULE = {"name": "bay too warm", "quantity": "air_temperature", "unit": "degC", "high": 30.0, "delay_s": 600,
        "severity": "critical"}


@pytest.mark.parametrize(("patch", "status", "error", "detail"), [
    ({"low": 35.0}, 422, "BadRule", "limits: expected low < high, found low=35.0 >= high=30.0 [degC]"),
    ({"high": None}, 422, "BadRule", "limits: expected a low or a high limit (or both), found neither"),
    ({"delay_s": -60}, 422, "BadRule", "delay_s: expected an integer number of seconds from 0 to 604800, found -60"),
    ({"severity": "loud"}, 422, "BadRule", "severity: expected one of 'warning', 'critical', found 'loud'"),
    ({"facility_id": "atlantis"}, 422, "UnknownFacility",
     "facility_id: expected a registered facility, found 'atlantis'"),
    ({"unit": "degF"}, 422, "BadRule",
     "unit: expected 'degC' (the unit of the 2 registered points the rule selects), found 'degF'"),
    ({"name": "first"}, 409, "DuplicateRule", "name: expected a name no other rule has, found 'first' (rule exists)"),
])
def test_api_rejects_bad_rules_and_changes_nothing(api, committed_engine, patch, status, error, detail):
    client, _ = api
    assert client.post("/api/v1/alarm-rules", json={**RULE, "name": "first"}).status_code == 201
    before = _stored(committed_engine)
    r = client.post("/api/v1/alarm-rules", json={**RULE, **patch})
    assert r.status_code == status, r.text
    assert r.json() == {"detail": detail, "error": error}
    assert _stored(committed_engine) == before


def test_api_rule_crud(api):
    client, _ = api
    r = client.post("/api/v1/alarm-rules", json=RULE)
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["matched_points"] == 2 and body["severity"] == "critical" and body["enabled"] is True
    assert body["low"] is None and body["facility_id"] is None
    assert [x["name"] for x in client.get("/api/v1/alarm-rules").json()] == ["bay too warm"]
    assert client.delete(f"/api/v1/alarm-rules/{body['id']}").status_code == 204
    r = client.delete(f"/api/v1/alarm-rules/{body['id']}")
    assert r.status_code == 404 and r.json()["detail"] == f"unknown alarm rule id {body['id']}"
    assert client.get("/api/v1/alarm-rules").json() == []


def test_api_lists_filters_and_acknowledges_alarms(api, committed_engine):
    client, ids = api
    rid = client.post("/api/v1/alarm-rules", json=RULE).json()["id"]
    p1, p2 = ids[("bay-1", "air_t_1")], ids[("bay-2", "air_t_1")]
    with committed_engine.begin() as c:
        _minutes(c, p1, [31.0] * 12 + [20.0])           # cleared, minutes 0..12
        _minutes(c, p2, [20.0] * 30 + [32.0] * 10)      # active from minute 30
        assert _evaluate(c, 0, 39) == 2
        z2 = c.execute(sa.select(Point.zone_id).where(Point.id == p2)).scalar()
    everything = client.get("/api/v1/alarms").json()
    assert [(a["point"], a["state"]) for a in everything] == [("gh-a/bay-2/air_t_1", "active"),
                                                              ("gh-a/bay-1/air_t_1", "cleared")]
    a2, a1 = everything
    assert (a1["rule_id"], a1["rule_name"], a1["severity"], a1["limit_crossed"], a1["limit_value"]) == \
        (rid, "bay too warm", "critical", "high", 30.0)
    assert (a1["start_ns"], a1["end_ns"], a1["peak"], a1["unit"]) == (T0, T0 + 12 * MIN, 31.0, "degC")
    assert a1["start"] == "2026-05-28T20:27:00Z" and a2["end"] is None and a2["end_ns"] is None

    def ids_of(**params):
        r = client.get("/api/v1/alarms", params=params)
        assert r.status_code == 200, r.text
        return [a["id"] for a in r.json()]

    assert ids_of(state="active") == [a2["id"]]
    assert ids_of(state="cleared", facility="gh-a") == [a1["id"]]
    assert ids_of(zone=z2) == [a2["id"]]
    assert ids_of(start="2026-05-28T20:40:00Z") == [a2["id"]]      # a1 ended at 20:39
    assert ids_of(end="2026-05-28T20:57:00Z") == [a1["id"]]        # a2 starts at 20:57
    assert ids_of(start="2026-05-28T20:38:00", end="2026-05-28T20:58:00") == [a2["id"], a1["id"]]
    r = client.get("/api/v1/alarms", params={"facility": "atlantis"})
    assert r.status_code == 404 and r.json() == {"detail": "unknown facility 'atlantis'", "error": "NotFound"}
    assert client.get("/api/v1/alarms", params={"state": "open"}).status_code == 422

    r = client.post(f"/api/v1/alarms/{a2['id']}/ack", json={"by": "night shift"})
    assert r.status_code == 200, r.text
    assert r.json()["ack_by"] == "night shift" and r.json()["acknowledged_at"] is not None
    before = _stored(committed_engine)
    r = client.post(f"/api/v1/alarms/{a2['id']}/ack", json={"by": "day shift"})
    assert r.status_code == 409
    assert r.json()["detail"].startswith(f"alarm {a2['id']}: expected an unacknowledged alarm, found one "
                                         "acknowledged by 'night shift' at ")
    r = client.post("/api/v1/alarms/999999/ack", json={"by": "x"})
    assert r.status_code == 404 and r.json()["detail"] == "unknown alarm id 999999"
    assert client.post(f"/api/v1/alarms/{a1['id']}/ack", json={"by": ""}).status_code == 422
    assert _stored(committed_engine) == before
    assert client.delete(f"/api/v1/alarm-rules/{rid}").status_code == 204
    assert client.get("/api/v1/alarms").json() == []  # a rule's alarms go with it


def test_openapi_documents_the_alarm_routes(api):
    client, _ = api
    doc = client.get("/openapi.json").json()
    paths = doc["paths"]
    assert {"/api/v1/alarms", "/api/v1/alarms/{alarm_id}/ack", "/api/v1/alarm-rules",
            "/api/v1/alarm-rules/{rule_id}"} <= set(paths)
    assert {"201", "409", "422"} <= set(paths["/api/v1/alarm-rules"]["post"]["responses"])
    assert {"200", "404", "409"} <= set(paths["/api/v1/alarms/{alarm_id}/ack"]["post"]["responses"])
    assert {p["name"] for p in paths["/api/v1/alarms"]["get"]["parameters"]} == \
        {"facility", "zone", "state", "source", "category", "acknowledged", "start", "end", "limit"}
    props = doc["components"]["schemas"]["AlarmPublic"]["properties"]
    assert "[unit]" in props["peak"]["description"]
    assert doc["components"]["schemas"]["AlarmRuleCreate"]["properties"]["severity"]["enum"] == ["warning", "critical"]


# ------------------------------------------------------------------------------------------ CLI


def test_cli_rule_add_evaluate_list_ack(committed_engine, db_url, monkeypatch):
    from backend.cli import app
    from backend.config import get_settings
    from backend.db.models_ingest import ArchiveObject, ZoneCoverage

    with committed_engine.begin() as c:
        ids = _facility(c, "gh-a", {"bay-1": [("air_t_1", "air_temperature", "degC")]})
        p = ids[("bay-1", "air_t_1")]
        _minutes(c, p, [31.0] * 15 + [20.0])
        zid = c.execute(sa.select(Point.zone_id).where(Point.id == p)).scalar()
        oid = c.execute(sa.insert(ArchiveObject).values(
            sha256="0" * 64, facility_id="gh-a", kind="canopy", source="cli", size_bytes=1, message_count=1,
            channel_count=1).returning(ArchiveObject.id)).scalar_one()
        c.execute(sa.insert(ZoneCoverage).values(zone_id=zid, object_id=oid, start_ns=T0, end_ns=T0 + 16 * MIN - 1,
                                                 n_samples=960, period_ns=10**9))
    monkeypatch.setenv("DATABASE_URL", db_url)
    get_settings.cache_clear()
    runner = CliRunner()
    try:
        r = runner.invoke(app, ["alarm", "rule-add", "warm", "--quantity", "air_temperature", "--unit", "degC",
                                "--high", "30", "--delay", "600", "--severity", "critical"])
        assert r.exit_code == 0, r.output
        assert "selects 1 registered points" in r.output
        r = runner.invoke(app, ["alarm", "rule-add", "bad", "--quantity", "air_temperature", "--unit", "degC",
                                "--low", "30", "--high", "20"])
        assert r.exit_code == 2 and "limits: expected low < high, found low=30.0 >= high=20.0" in r.output
        r = runner.invoke(app, ["alarm", "rule-list", "--json"])
        assert r.exit_code == 0 and [x["name"] for x in __import__("json").loads(r.output)] == ["warm"]
        r = runner.invoke(app, ["alarm", "evaluate", "--facility", "gh-a"])
        assert r.exit_code == 0, r.output
        assert "1 alarm rows written; 0 alarms active" in r.output
        r = runner.invoke(app, ["alarm", "evaluate"])
        assert r.exit_code == 0 and "0 alarm rows written" in r.output
        r = runner.invoke(app, ["alarm", "list", "--json"])
        (a,) = __import__("json").loads(r.output)
        assert (a["point"], a["start_ns"], a["end_ns"], a["state"]) == ("gh-a/bay-1/air_t_1", T0, T0 + 15 * MIN,
                                                                        "cleared")
        r = runner.invoke(app, ["alarm", "list"])
        assert r.exit_code == 0 and "gh-a/bay-1/air_t_1" in r.output and "1 alarms" in r.output
        r = runner.invoke(app, ["alarm", "ack", str(a["id"]), "--by", "ops"])
        assert r.exit_code == 0 and "acknowledged by ops" in r.output
        r = runner.invoke(app, ["alarm", "ack", str(a["id"]), "--by", "ops"])
        assert r.exit_code == 2 and "expected an unacknowledged alarm" in r.output
        r = runner.invoke(app, ["alarm", "evaluate", "--facility", "atlantis"])
        assert r.exit_code == 2 and "unknown facility 'atlantis'" in r.output
    finally:
        get_settings.cache_clear()


def test_file_ingest_evaluates_the_rules_itself(committed_engine, tmp_path):
    """No explicit evaluate call: ``ingest_file`` runs the rules on what it just committed."""
    from backend.archive import LocalStore
    from backend.ingest import ingest_file, synth

    with Session(committed_engine) as s:
        s.add(Facility(id="gh-1", name="G", kind="greenhouse", latitude_deg=0.0, longitude_deg=0.0,
                       elevation_m=0.0, timezone="UTC", climate_zone="x"))
        s.commit()
    spec = synth.spec_toml({"bay-1": (100.0, 400.0)})
    store = LocalStore(tmp_path / "arch")
    t = T0 + np.arange(20 * 60, dtype=np.int64) * 10**9
    cool = np.full((t.size, 2), 22.0)
    first = tmp_path / "a.mcap"
    synth.write_arrays(first, facility_id="gh-1", data={"bay-1": (t, cool)}, spec=spec)
    assert ingest_file(first, engine=committed_engine, store=store).alarms_changed == 0
    with committed_engine.begin() as c:
        rid = _rule(c, name="warm")
    t2 = t + 20 * MIN
    warm = cool.copy()
    warm[:, 0] = np.where(t2 < T0 + 32 * MIN, 31.0, 22.0)  # minutes 20..31 above 30 °C
    second = tmp_path / "b.mcap"
    synth.write_arrays(second, facility_id="gh-1", data={"bay-1": (t2, warm)}, spec=spec)
    res = ingest_file(second, engine=committed_engine, store=store)
    assert res.alarms_changed == 1
    with committed_engine.connect() as c:
        assert _alarms(c, rid) == [(_alarms(c, rid)[0][0], 20, 32, 31.0, "high", "cleared")]
