"""Anomaly alarms against a real PostgreSQL server: the detectors' input from the rollups, storing
detections (idempotent, repeat suppression, acknowledgement kept, validation), rule alarms left as
they are, the API, the CLI and the Zenoh publish on loopback.

The detectors here are small test detectors that compute their detections from the data they are
given (:func:`threshold_detector`: runs of 1-minute means above a limit), so a wrong grid or a
wrong mean changes what they find; the expected alarms are worked out by hand from the minutes
each test writes.
"""

from __future__ import annotations

import json
import sys
import types
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from backend import alarms as al
from backend.anomaly import data as ad
from backend.anomaly import service
from backend.anomaly.store import BadDetection, anomaly_summary, store_detections
from backend.api.app import create_app
from backend.db.models import Facility, Point, Zone
from backend.db.models_alarms import ANOMALY_CATEGORIES, Alarm
from backend.errors import UnknownFacility
from backend.ingest.errors import UnknownZone
from backend.ingest.rollup import month_bounds, partition_name
from fleet.anomaly.types import CATEGORIES, Detection, ZoneMinutes
from twin.telemetry.keyspace import alarm_key

MIN = 60 * 10**9
T0 = (1_780_000_000 // 60 + 1) * MIN  # a minute start, 2026-05-28T20:27:00Z [ns]
N = 4  # samples per rollup row: a power of two, so that vsum / n gives the mean back exactly
REPO = Path(__file__).resolve().parents[2]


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


def _minutes(conn, point_id: int, means, *, first: int = 0) -> None:
    """Rollup rows of minutes ``first, first + 1, ...`` after T0 with the given means (None/NaN: no row)."""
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
        "n = EXCLUDED.n, vsum = EXCLUDED.vsum, vsumsq = EXCLUDED.vsumsq"), rows)


def threshold_detector(quantity: str, high: float, *, category: str = "environmental", name: str = "test-high",
                       critical_above: float | None = None):
    """A test detector: each run of consecutive minutes whose mean of a ``quantity`` point is above
    ``high`` is one Detection of that point (end None when the run reaches the last grid row);
    score = the run's highest mean, critical when that is above ``critical_above``."""

    def detect(zones: list[ZoneMinutes]) -> list[Detection]:
        out = []
        for z in zones:
            for j in z.columns(quantity):
                above = np.nan_to_num(z.values[:, j], nan=-np.inf) > high
                edges = np.diff(np.concatenate(([0], above.astype(np.int8), [0])))
                for s, e in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
                    peak = float(np.max(z.values[s:e, j]))
                    p = z.points[j].name
                    out.append(Detection(
                        facility_id=z.facility_id, zone_id=z.zone_id, category=category, detector=name,
                        start_ns=int(z.t_ns[s]), end_ns=None if e == z.t_ns.size else int(z.t_ns[e]),
                        severity="critical" if critical_above is not None and peak > critical_above else "warning",
                        score=peak, threshold=high, points=(p,), top_points=((p, 1.0),),
                        explanation=f"{p} above {high:g} for {e - s} min", evidence={"minutes": int(e - s),
                                                                                       "peak": np.float64(peak)}))
        return out

    return detect


def _det(**kw) -> Detection:
    base = dict(facility_id="gh-a", zone_id="bay-1", category="sensor_drift", detector="d", start_ns=T0,
                end_ns=T0 + 10 * MIN, severity="warning", score=5.0, threshold=3.0, points=("air_t_1",),
                top_points=(("air_t_1", 1.0),), explanation="x", evidence={})
    base.update(kw)
    return Detection(**base)


def _rows(conn, source: str | None = None) -> list[tuple]:
    q = sa.select(Alarm.__table__).order_by(Alarm.id)
    if source is not None:
        q = q.where(Alarm.source == source)
    return conn.execute(q).all()


def _spans(conn) -> list[tuple]:
    """(points, start minute, end minute or None, state, repeat_count) of the anomaly alarms, by start."""
    return [(tuple(p), (s - T0) // MIN, None if e is None else (e - T0) // MIN, st, rc)
            for p, s, e, st, rc in conn.execute(
                sa.select(Alarm.points, Alarm.start_ns, Alarm.end_ns, Alarm.state, Alarm.repeat_count)
                .where(Alarm.source == "anomaly").order_by(Alarm.start_ns)).all()]


@pytest.fixture
def conn(db_session):
    return db_session.connection()


@pytest.fixture
def gh(conn) -> dict[tuple[str, str], int]:
    return _facility(conn, "gh-a", {"bay-1": [("air_t_1", "air_temperature", "degC"),
                                              ("air_rh_1", "relative_humidity", "%")],
                                    "bay-2": [("air_t_1", "air_temperature", "degC")]})


def _store(conn, zones_window: tuple[int, int], detect, **kw) -> dict:
    """Load the facility over minutes [a, b), run ``detect``, store (as the service does, in ``conn``)."""
    a, b = zones_window
    zones = ad.facility_minutes(conn, "gh-a", T0 + a * MIN, T0 + b * MIN)
    ends = {("gh-a", z.zone_id): ad.data_end_ns(z) for z in zones}
    return store_detections(conn, detect(zones), data_end_ns=ends, **kw)


# ------------------------------------------------------------------------------------- loader


def test_loader_equals_the_raw_samples_minute_means_of_an_ingested_file(committed_engine, tmp_path):
    from backend.archive import LocalStore
    from backend.ingest import ingest_file, synth

    with Session(committed_engine) as s:
        s.add(Facility(id="gh-1", name="G", kind="greenhouse", latitude_deg=0.0, longitude_deg=0.0,
                       elevation_m=0.0, timezone="UTC", climate_zone="x"))
        s.commit()
    rng = np.random.default_rng(3)
    # 1 Hz from 17 s into minute 0 to minute 25; no samples in minutes 8..10 (a gap)
    t = T0 + 17 * 10**9 + np.arange(25 * 60 - 17, dtype=np.int64) * 10**9
    t = t[(t < T0 + 8 * MIN) | (t >= T0 + 11 * MIN)]
    v = np.column_stack([20 + rng.normal(0, 1, t.size), 60 + rng.normal(0, 5, t.size),
                         800 + rng.normal(0, 50, t.size)]).astype(np.float32)
    path = tmp_path / "a.mcap"
    synth.write_arrays(path, facility_id="gh-1", data={"bay-1": (t, v)},
                       spec=synth.spec_toml({"bay-1": (100.0, 400.0)}))
    assert ingest_file(path, engine=committed_engine, store=LocalStore(tmp_path / "arch")).status == "ingested"

    with committed_engine.connect() as c:
        zm = ad.zone_minutes(c, "gh-1", "bay-1", T0 + 30 * 10**9, T0 + 30 * MIN)  # start inside minute 0
        (fz,) = ad.facility_minutes(c, "gh-1", T0 + 30 * 10**9, T0 + 30 * MIN)
    assert zm.t_ns[0] == T0 and zm.t_ns.size == 30 and np.all(np.diff(zm.t_ns) == MIN)
    assert [(p.name, p.quantity, p.unit) for p in zm.points] == \
        [("air_te_0", "air_temperature", "degC"), ("relati_1", "relative_humidity", "%"), ("co2_2", "co2", "ppm")]
    minute = (t - T0) // MIN
    expected = np.full((30, 3), np.nan)
    for m in np.unique(minute):
        expected[m] = v[minute == m].astype(np.float64).mean(axis=0)
    assert np.isnan(zm.values[8:11]).all() and np.isnan(zm.values[25:]).all()
    np.testing.assert_allclose(zm.values, expected, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(fz.values, zm.values)
    assert ad.data_end_ns(zm) == T0 + 25 * MIN
    # co2 in ppm is a Table I quantity (NDIR, ±50 ppm); the synthetic air_temperature is not
    assert (zm.points[2].accuracy, zm.points[2].accuracy_kind) == (50.0, "absolute")
    assert np.isnan(zm.points[0].accuracy) and zm.points[0].role == ""


def test_point_metadata_comes_from_the_registered_spec(db_session):
    """Accuracy and supply/drain role of each point of a shipped spec equal its sensor_points()."""
    from backend.catalog import register_file
    from twin.spec import load_facility

    path = REPO / "datasets/facilities/florida-subtropical.toml"
    spec = load_facility(path)
    register_file(db_session, path)
    conn = db_session.connection()
    zs = ad.facility_minutes(conn, spec.id, T0, T0 + 5 * MIN)
    assert [z.zone_id for z in zs] == sorted(z.id for z in spec.zones)
    roles = set()
    for z in zs:
        want = {p.point: p for p in next(s for s in spec.zones if s.id == z.zone_id).sensor_points()}
        assert [p.name for p in z.points] == list(want)
        for p in z.points:
            w = want[p.name]
            assert (p.quantity, p.unit, p.accuracy, p.accuracy_kind, p.role) == \
                (w.quantity, w.unit, w.accuracy, {"abs": "absolute", "rel": "relative"}[w.accuracy_kind], w.role)
            roles.add(p.role)
        assert np.isnan(z.values).all() and z.values.shape == (5, len(want))
    assert {"supply", "drain", ""} <= roles


def test_loader_validates_facility_zone_and_window(conn, gh):
    with pytest.raises(UnknownFacility, match=r"^facility_id: expected a registered facility, found 'atlantis'$"):
        ad.zone_minutes(conn, "atlantis", "bay-1", T0, T0 + MIN)
    with pytest.raises(UnknownZone, match=r"^zone_id: expected a zone of facility 'gh-a' \('bay-1', 'bay-2'\), "
                                          r"found 'bay-9'$"):
        ad.zone_minutes(conn, "gh-a", "bay-9", T0, T0 + MIN)
    with pytest.raises(ad.BadWindow, match=r"^window: expected start < end, found start_ns=\d+ >= end_ns=\d+$"):
        ad.facility_minutes(conn, "gh-a", T0 + MIN, T0)
    with pytest.raises(ad.BadWindow, match=r"^window: expected at most 31 days, found 32 days$"):
        ad.facility_minutes(conn, "gh-a", T0, T0 + 32 * 86_400 * 10**9)
    _minutes(conn, gh[("bay-2", "air_t_1")], [21.0, None, 23.0])
    z2 = ad.zone_minutes(conn, "gh-a", "bay-2", T0, T0 + 3 * MIN)
    assert z2.values[:, 0].tolist()[0::2] == [21.0, 23.0] and np.isnan(z2.values[1, 0])


# ------------------------------------------------------------------------------------ storing


def test_storing_the_same_detections_twice_writes_nothing(conn, gh):
    p = gh[("bay-1", "air_t_1")]
    _minutes(conn, p, [20.0] * 5 + [31.0, 32.0, 33.0] + [20.0] * 10)
    detect = threshold_detector("air_temperature", 30.0)
    first = _store(conn, (0, 18), detect)
    assert (first["detections"], len(first["inserted"]), first["extended"], first["unchanged"]) == (1, 1, [], 0)
    (a,) = first["alarms"]
    assert (a["source"], a["category"], a["detector"], a["points"], a["score"], a["threshold"]) == \
        ("anomaly", "environmental", "test-high", ["air_t_1"], 33.0, 30.0)
    assert (a["start_ns"], a["end_ns"], a["state"], a["last_seen_ns"], a["severity"]) == \
        (T0 + 5 * MIN, T0 + 8 * MIN, "cleared", T0 + 8 * MIN, "warning")
    assert a["rule_id"] is None and a["point"] is None and a["peak"] is None
    assert a["evidence"]["top_points"] == [{"point": "air_t_1", "share": 1.0}]
    assert a["evidence"]["detail"] == {"minutes": 3, "peak": 33.0}
    assert a["evidence"]["window"]["start"] == "2026-05-28T20:32:00Z"
    before = _rows(conn)
    again = _store(conn, (0, 18), detect)
    assert (again["inserted"], again["extended"], again["unchanged"], again["alarms"]) == ([], [], 1, [])
    assert _rows(conn) == before


def test_repeats_within_an_hour_extend_the_alarm_later_ones_raise_a_new_one(conn, gh):
    p = gh[("bay-1", "air_t_1")]
    # above 30 in minutes 0..9, 30..39 (20 min later: a repeat) and 150..159 (110 min after: new)
    means = [20.0] * 170
    for a, b, v in ((0, 10, 31.0), (30, 40, 35.0), (150, 160, 32.0)):
        means[a:b] = [v] * (b - a)
    _minutes(conn, p, means)
    res = _store(conn, (0, 170), threshold_detector("air_temperature", 30.0, critical_above=34.0))
    assert res["detections"] == 3 and len(res["inserted"]) == 2 and res["extended"] == []
    assert _spans(conn) == [(("air_t_1",), 0, 40, "cleared", 1), (("air_t_1",), 150, 160, "cleared", 0)]
    first = al.get_alarm(conn, res["inserted"][0])
    assert (first["score"], first["severity"]) == (35.0, "critical")  # the repeat was worse: it wins
    assert first["evidence"]["window"]["start_ns"] == T0 + 30 * MIN
    # with no suppression every run is its own alarm (another detector name: other alarms)
    res0 = _store(conn, (0, 170), threshold_detector("air_temperature", 30.0, name="nosup"), suppress_s=0)
    assert len(res0["inserted"]) == 3
    # a detection of the other point of the zone is another identity: not folded into these
    _minutes(conn, gh[("bay-1", "air_rh_1")], [90.0] * 10)
    r = _store(conn, (0, 170), threshold_detector("relative_humidity", 80.0))
    assert len(r["inserted"]) == 1 and r["unchanged"] == 0
    with pytest.raises(BadDetection, match=r"^suppress_s: expected an integer number of seconds from 0 to 604800"):
        store_detections(conn, [], suppress_s=-1)


def test_acknowledgement_persists_across_redetection(conn, gh):
    p = gh[("bay-1", "air_t_1")]
    _minutes(conn, p, [20.0] * 40 + [31.0] * 20)  # above from minute 40 to the last stored minute (59)
    detect = threshold_detector("air_temperature", 30.0)
    r1 = _store(conn, (0, 60), detect)
    (aid,) = r1["inserted"]
    assert _spans(conn) == [(("air_t_1",), 40, None, "active", 0)]
    assert al.get_alarm(conn, aid)["last_seen_ns"] == T0 + 60 * MIN
    al.acknowledge(conn, aid, by="night shift")
    with pytest.raises(al.AlreadyAcknowledged):
        al.acknowledge(conn, aid, by="day shift")
    # the next hour: still above until minute 70, then back
    _minutes(conn, p, [33.0] * 10 + [20.0] * 50, first=60)
    r2 = _store(conn, (60, 120), detect)
    assert (r2["inserted"], r2["extended"]) == ([], [aid])
    assert _spans(conn) == [(("air_t_1",), 40, 70, "cleared", 1)]
    a = al.get_alarm(conn, aid)
    assert a["ack_by"] == "night shift" and a["acknowledged_at"] is not None and a["score"] == 33.0
    # the first window detected again (its open detection reaches minute 60 < 70): nothing changes
    before = _rows(conn)
    assert _store(conn, (0, 60), detect)["unchanged"] == 1
    assert _rows(conn) == before
    # a recurrence two hours after the alarm cleared raises a new, unacknowledged alarm
    _minutes(conn, p, [32.0] * 5 + [20.0], first=190)
    r3 = _store(conn, (120, 196), detect)
    assert len(r3["inserted"]) == 1 and al.get_alarm(conn, r3["inserted"][0])["ack_by"] is None


@pytest.mark.parametrize(("patch", "error", "message"), [
    ({"facility_id": "atlantis"}, UnknownFacility,
     "detections[1].facility_id: expected a registered facility, found 'atlantis'"),
    ({"zone_id": "bay-9"}, UnknownZone,
     "detections[1].zone_id: expected a zone of facility 'gh-a' ('bay-1', 'bay-2'), found 'bay-9'"),
    ({"category": "weather"}, BadDetection,
     "detections[1].category: expected one of 'sensor_drift', 'equipment_degradation', 'environmental', "
     "'irrigation', found 'weather'"),
    ({"severity": "loud"}, BadDetection, "detections[1].severity: expected one of 'warning', 'critical', found 'loud'"),
    ({"points": ("air_t_9",), "top_points": ()}, BadDetection,
     "detections[1]: expected names of points of zone gh-a/bay-1, found unknown point 'air_t_9'"),
    ({"points": ()}, BadDetection, "detections[1].points: expected a non-empty list of point names, found ()"),
    ({"end_ns": T0 + 100 * MIN}, BadDetection,
     f"detections[1].end_ns: expected null or an integer time after start_ns={T0 + 100 * MIN} [ns], "
     f"found {T0 + 100 * MIN}"),
    ({"score": float("nan")}, BadDetection, "detections[1].score: expected a finite number, found nan"),
    ({"evidence": {"fit": {"model": object()}}}, BadDetection,
     "detections[1].evidence.fit.model: expected JSON values (numbers, text, lists, mappings, numpy arrays), "
     "found object"),
    ({"detector": ""}, BadDetection, "detections[1].detector: expected a non-empty text of at most 64 characters, "
                                     "found ''"),
])
def test_bad_detections_are_rejected_with_the_field_named_and_nothing_is_stored(conn, gh, patch, error, message):
    with pytest.raises(error) as err:
        store_detections(conn, [_det(), _det(**{"start_ns": T0 + 100 * MIN, "end_ns": T0 + 110 * MIN, **patch})])
    assert str(err.value) == message
    assert _rows(conn) == []


def test_categories_agree_with_the_detectors_contract():
    assert ANOMALY_CATEGORIES == CATEGORIES


def test_rule_alarms_are_unaffected_and_the_kinds_are_kept_apart(conn, gh):
    p = gh[("bay-1", "air_t_1")]
    _minutes(conn, p, [31.0] * 12 + [20.0] * 8)
    rid = al.create_rule(conn, al.RuleSpec(name="warm", quantity="air_temperature", unit="degC", high=30.0))["id"]
    zones = conn.execute(sa.select(Zone.id)).scalars().all()
    assert al.evaluate_alarms(conn, zone_ids=zones, start_ns=T0, end_ns=T0 + 20 * MIN - 1) == 1
    rule_rows = _rows(conn, "rule")
    (r,) = rule_rows
    assert (r.source, r.repeat_count, r.category, r.severity, r.points, r.last_seen_ns) == \
        ("rule", 0, None, None, None, None)
    res = _store(conn, (0, 20), threshold_detector("air_temperature", 30.0))
    assert len(res["inserted"]) == 1
    assert _rows(conn, "rule") == rule_rows
    assert al.evaluate_alarms(conn, zone_ids=zones, start_ns=T0, end_ns=T0 + 20 * MIN - 1) == 0  # still in step
    assert _rows(conn, "rule") == rule_rows
    both = al.list_alarms(conn, facility_id="gh-a")
    assert sorted(a["source"] for a in both) == ["anomaly", "rule"]
    rule = next(a for a in both if a["source"] == "rule")
    assert (rule["rule_name"], rule["severity"], rule["point"], rule["peak"], rule["limit_value"]) == \
        ("warm", "warning", "gh-a/bay-1/air_t_1", 31.0, 30.0)
    assert [a["source"] for a in al.list_alarms(conn, source="rule")] == ["rule"]
    assert [a["category"] for a in al.list_alarms(conn, category="environmental")] == ["environmental"]
    with pytest.raises(al.BadRule, match="category: expected one of 'sensor_drift'"):
        al.list_alarms(conn, category="weather")
    # the CHECK: an anomaly row cannot carry a rule, a rule row cannot carry a category
    zid = rule["zone_id"]
    for values in ({"source": "anomaly", "rule_id": rid, "category": "environmental", "detector": "d",
                    "severity": "warning", "score": 1.0, "threshold": 0.5, "points": ["air_t_1"], "evidence": {},
                    "last_seen_ns": T0 + MIN},
                   {"source": "rule", "rule_id": rid, "point_id": p, "peak": 31.0, "limit_crossed": "high",
                    "category": "environmental"}):
        with pytest.raises(IntegrityError, match="ck_alarms_kind"):
            with conn.begin_nested():
                conn.execute(sa.insert(Alarm).values(facility_id="gh-a", zone_id=zid, start_ns=T0 + 500 * MIN,
                                                     end_ns=T0 + 501 * MIN, state="cleared", **values))
    # deleting the rule takes its alarms, not the anomalies
    al.delete_rule(conn, rid)
    assert [a["source"] for a in al.list_alarms(conn)] == ["anomaly"]


def test_migration_keeps_stored_rule_alarms_and_downgrade_drops_only_anomalies(new_database):
    from alembic import command

    from backend.db import migrate
    from backend.db.engine import make_engine

    eng = make_engine(new_database())
    try:
        migrate.upgrade(eng, "0005_sim_runs")
        with eng.begin() as c:
            _facility(c, "gh-a", {"bay-1": [("air_t_1", "air_temperature", "degC")]})
            rid = c.execute(sa.text("INSERT INTO alarm_rules (name, quantity, unit, high, delay_s, severity) "
                                    "VALUES ('warm', 'air_temperature', 'degC', 30, 600, 'critical') "
                                    "RETURNING id")).scalar_one()
            c.execute(sa.text("INSERT INTO alarms (rule_id, point_id, facility_id, zone_id, start_ns, end_ns, peak, "
                              "limit_crossed, state) SELECT :r, p.id, 'gh-a', p.zone_id, :s, :e, 31.5, 'high', "
                              "'cleared' FROM points p"), {"r": rid, "s": T0, "e": T0 + 12 * MIN})
            old = c.execute(sa.text("SELECT * FROM alarms")).mappings().one()
        migrate.upgrade(eng)
        with eng.begin() as c:
            (a,) = al.list_alarms(c)
            assert (a["source"], a["rule_name"], a["severity"], a["peak"], a["limit_value"], a["repeat_count"]) == \
                ("rule", "warm", "critical", 31.5, 30.0, 0)
            assert {k: v for k, v in c.execute(sa.text("SELECT * FROM alarms")).mappings().one().items()
                    if k in old} == dict(old)
            store_detections(c, [_det(points=("air_t_1",))])
            assert sorted(x["source"] for x in al.list_alarms(c)) == ["anomaly", "rule"]
        cfg = migrate.alembic_config(eng)
        with eng.begin() as c:
            cfg.attributes["connection"] = c
            command.downgrade(cfg, "0005_sim_runs")
        with eng.connect() as c:
            assert dict(c.execute(sa.text("SELECT * FROM alarms")).mappings().one()) == dict(old)
            nullable = dict(c.execute(sa.text("SELECT column_name, is_nullable FROM information_schema.columns "
                                              "WHERE table_name = 'alarms'")).all())
        assert nullable["rule_id"] == nullable["point_id"] == nullable["peak"] == "NO" and "source" not in nullable
    finally:
        eng.dispose()


def test_summary_counts_by_category(conn, gh):
    _minutes(conn, gh[("bay-1", "air_t_1")], [31.0] * 5 + [20.0] * 200 + [31.0] * 5)
    _minutes(conn, gh[("bay-2", "air_t_1")], [31.0] * 3)  # then no data: the run ends at minute 3
    _store(conn, (0, 210), threshold_detector("air_temperature", 30.0, category="sensor_drift"))
    al.acknowledge(conn, _store(conn, (0, 3), threshold_detector("air_temperature", 30.0,
                                                                 category="irrigation"))["inserted"][0], by="x")
    got = anomaly_summary(conn, facility_id="gh-a")
    assert got["categories"]["sensor_drift"] == {"total": 3, "active": 1, "unacknowledged": 3}
    assert got["categories"]["irrigation"]["unacknowledged"] == 1 and got["categories"]["irrigation"]["total"] == 2
    assert got["categories"]["environmental"] == {"total": 0, "active": 0, "unacknowledged": 0}
    assert set(got["categories"]) == set(CATEGORIES) and got["total"] == 5


# ---------------------------------------------------------------------------------- service


@pytest.fixture
def fac(committed_engine):
    with committed_engine.begin() as c:
        ids = _facility(c, "gh-a", {"bay-1": [("air_t_1", "air_temperature", "degC"),
                                              ("air_rh_1", "relative_humidity", "%")],
                                    "bay-2": [("air_t_1", "air_temperature", "degC")]})
        _minutes(c, ids[("bay-1", "air_t_1")], [20.0] * 10 + [31.0] * 5 + [20.0] * 45)
        _minutes(c, ids[("bay-2", "air_t_1")], [20.0] * 50 + [36.0] * 10)  # still above at the end
    return ids


def test_service_detects_stores_and_reports(committed_engine, fac):
    detect = threshold_detector("air_temperature", 30.0, critical_above=35.0)
    res = service.detect_and_store(committed_engine, "gh-a", T0, T0 + 60 * MIN, detect=detect)
    assert (res["zones"], res["minutes"], res["minutes_with_data"], res["detections"]) == (2, 60, 120, 2)
    assert len(res["inserted"]) == 2 and res["published"] == 0
    by_zone = {a["zone_key"]: a for a in res["alarms"]}
    assert (by_zone["bay-1"]["start_ns"], by_zone["bay-1"]["end_ns"]) == (T0 + 10 * MIN, T0 + 15 * MIN)
    assert (by_zone["bay-2"]["state"], by_zone["bay-2"]["severity"], by_zone["bay-2"]["last_seen_ns"]) == \
        ("active", "critical", T0 + 60 * MIN)
    again = service.detect_and_store(committed_engine, "gh-a", T0, T0 + 60 * MIN, detect=detect)
    assert (again["inserted"], again["extended"], again["unchanged"]) == ([], [], 2)

    def wrong(zones):
        return [_det(start_ns=T0 + 300 * MIN, end_ns=None, points=("nope",), top_points=())]

    with pytest.raises(service.DetectorOutputError, match=r"^detector output: detections\[0\]: expected names of "
                                                          r"points of zone gh-a/bay-1, found unknown point 'nope'$"):
        service.detect_and_store(committed_engine, "gh-a", T0, T0 + 60 * MIN, detect=wrong)
    with committed_engine.connect() as c:
        assert c.execute(sa.select(sa.func.count()).select_from(Alarm)).scalar() == 2


def test_default_detector_is_imported_at_call_time(committed_engine, fac, monkeypatch, tmp_path):
    calls = []
    mod = types.ModuleType("fleet.anomaly.detect")

    def detect_facility(zones, model=None, baseline=None):
        calls.append((len(zones), model))
        return threshold_detector("air_temperature", 30.0)(zones)

    mod.detect_facility = detect_facility
    monkeypatch.setitem(sys.modules, "fleet.anomaly.detect", mod)
    model = object()  # a loaded model is passed through as it is
    res = service.detect_and_store(committed_engine, "gh-a", T0, T0 + 60 * MIN, model=model)
    assert calls == [(2, model)] and len(res["inserted"]) == 2
    with pytest.raises(service.DetectorUnavailable, match="model: expected a loadable fleet.anomaly.model."
                                                          "FleetAutoencoder file, found '.*missing.pt'"):
        service.detect_and_store(committed_engine, "gh-a", T0, T0 + 60 * MIN, model=tmp_path / "missing.pt")
    monkeypatch.setitem(sys.modules, "fleet.anomaly.detect", None)  # makes the import fail
    with pytest.raises(service.DetectorUnavailable, match="fleet.anomaly.detect.detect_facility cannot be imported"):
        service.detect_and_store(committed_engine, "gh-a", T0, T0 + 60 * MIN)


def test_default_detection_shares_the_detectors_baseline_cache(committed_engine, fac):
    """The product path (default detector, stored 14-day baseline) keeps the baseline statistics in
    the detectors' process-wide cache: the same window again derives nothing, another baseline
    window or a changed stored minute inside it is derived afresh."""
    from fleet.anomaly.baseline import BASELINE_CACHE

    BASELINE_CACHE.clear()
    w = (T0 + 40 * MIN, T0 + 60 * MIN)
    first = service.detect_and_store(committed_engine, "gh-a", *w)
    assert (BASELINE_CACHE.misses, BASELINE_CACHE.hits) == (2, 0)  # two zones with stored baseline minutes
    again = service.detect_and_store(committed_engine, "gh-a", *w)
    assert (BASELINE_CACHE.misses, BASELINE_CACHE.hits) == (2, 2)
    assert again["detections"] == first["detections"]
    service.detect_and_store(committed_engine, "gh-a", T0 + 45 * MIN, T0 + 60 * MIN)  # the baseline window moved
    assert (BASELINE_CACHE.misses, BASELINE_CACHE.hits) == (4, 2)
    with committed_engine.begin() as c:  # a late rollup inside the first baseline window, zone bay-1 only
        _minutes(c, fac[("bay-1", "air_t_1")], [21.0], first=5)
    service.detect_and_store(committed_engine, "gh-a", *w)
    assert (BASELINE_CACHE.misses, BASELINE_CACHE.hits) == (5, 3)


# ------------------------------------------------------------------------------------- Zenoh


def test_new_alarms_are_published_on_the_facility_alarm_key(committed_engine, fac, free_port, wait_for):
    import zenoh

    from twin.telemetry.keyspace import zenoh_config

    assert alarm_key("gh-a") == "canopy/gh-a/alarm"
    port = free_port()
    got: list[tuple[str, bytes]] = []
    sub_session = zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    pub = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        probes: list[str] = []

        def on_sample(s) -> None:
            k = str(s.key_expr)
            (probes if k == "canopy/probe/alarm" else got).append((k, s.payload.to_bytes()))

        sub = sub_session.declare_subscriber("canopy/*/alarm", on_sample)
        # wait until the subscription is known to the publisher: probe puts until one arrives
        assert wait_for(lambda: pub.put("canopy/probe/alarm", b"{}") or bool(probes), 10, 0.1)
        res = service.detect_and_store(committed_engine, "gh-a", T0, T0 + 60 * MIN,
                                       detect=threshold_detector("air_temperature", 30.0), session=pub)
        assert res["published"] == 2
        assert wait_for(lambda: len(got) >= 2, 10)
        msgs = [(k, json.loads(b)) for k, b in got]
        assert {k for k, _ in msgs} == {"canopy/gh-a/alarm"}
        assert sorted((m["event"], m["alarm"]["id"], m["alarm"]["zone_key"]) for _, m in msgs) == \
            sorted(("raised", a["id"], a["zone_key"]) for a in res["alarms"])
        assert all(m["alarm"]["category"] == "environmental" and m["alarm"]["source"] == "anomaly" for _, m in msgs)
        # the next fold of bay-2 (still above) extends its alarm: published as "extended"
        got.clear()
        with committed_engine.begin() as c:
            _minutes(c, fac[("bay-2", "air_t_1")], [37.0] * 5, first=60)
        res2 = service.detect_and_store(committed_engine, "gh-a", T0 + 30 * MIN, T0 + 90 * MIN,
                                        detect=threshold_detector("air_temperature", 30.0), session=pub)
        assert len(res2["extended"]) == 1 and res2["inserted"] == []
        assert wait_for(lambda: len(got) >= 1, 10)
        m = json.loads(got[0][1])
        assert (m["event"], m["alarm"]["id"], m["alarm"]["last_seen_ns"], m["alarm"]["repeat_count"]) == \
            ("extended", res2["extended"][0], T0 + 65 * MIN, 1)
        sub.undeclare()
    finally:
        pub.close()
        sub_session.close()


# --------------------------------------------------------------------------------------- API


@pytest.fixture
def api(committed_engine, fac):
    app = create_app(committed_engine, anomaly_detect=threshold_detector("air_temperature", 30.0,
                                                                         category="equipment_degradation"))
    with TestClient(app) as client:
        yield client


def test_api_detect_list_filter_ack_and_summary(api, committed_engine, fac):
    r = api.post("/api/v1/facilities/gh-a/anomalies/detect",
                 json={"start": "2026-05-28T20:27:00Z", "end": "2026-05-28T21:27:00Z"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert (body["detections"], len(body["inserted"]), body["minutes"]) == (2, 2, 60)
    assert {a["zone_key"]: a["state"] for a in body["alarms"]} == {"bay-1": "cleared", "bay-2": "active"}
    with committed_engine.begin() as c:  # a rule alarm next to them
        al.create_rule(c, al.RuleSpec(name="warm", quantity="air_temperature", unit="degC", high=30.0, delay_s=240))
        assert al.evaluate_alarms(c, zone_ids=c.execute(sa.select(Zone.id)).scalars().all(), start_ns=T0,
                                  end_ns=T0 + 60 * MIN - 1) == 2
        z1 = c.execute(sa.select(Zone.id).where(Zone.key == "bay-1")).scalar()

    def get(**params):
        r = api.get("/api/v1/alarms", params=params)
        assert r.status_code == 200, r.text
        return r.json()

    assert sorted(a["source"] for a in get()) == ["anomaly", "anomaly", "rule", "rule"]
    anomalies = get(source="anomaly")
    assert {a["category"] for a in anomalies} == {"equipment_degradation"}
    assert all(a["rule_id"] is None and a["points"] == ["air_t_1"] for a in anomalies)
    assert [a["source"] for a in get(source="rule", zone=z1)] == ["rule"]
    assert [a["zone_key"] for a in get(category="equipment_degradation", state="active")] == ["bay-2"]
    assert get(category="irrigation") == []
    assert api.get("/api/v1/alarms", params={"category": "weather"}).status_code == 422
    assert api.get("/api/v1/alarms", params={"source": "ml"}).status_code == 422

    bay2 = next(a for a in anomalies if a["zone_key"] == "bay-2")
    r = api.post(f"/api/v1/alarms/{bay2['id']}/ack", json={"by": "ops"})
    assert r.status_code == 200 and r.json()["ack_by"] == "ops" and r.json()["category"] == "equipment_degradation"
    r = api.post(f"/api/v1/alarms/{bay2['id']}/ack", json={"by": "ops"})
    assert r.status_code == 409 and r.json()["error"] == "AlreadyAcknowledged"
    assert [a["id"] for a in get(acknowledged="true")] == [bay2["id"]]
    assert len(get(acknowledged="false")) == 3

    s = api.get("/api/v1/anomalies/summary", params={"facility": "gh-a"}).json()
    assert s["categories"]["equipment_degradation"] == {"total": 2, "active": 1, "unacknowledged": 1}
    assert (s["total"], s["active"], s["unacknowledged"]) == (2, 1, 1)
    r = api.get("/api/v1/anomalies/summary", params={"facility": "atlantis"})
    assert r.status_code == 404 and r.json() == {"detail": "unknown facility 'atlantis'", "error": "NotFound"}

    # detecting again: nothing new; the acknowledged alarm stays acknowledged
    r = api.post("/api/v1/facilities/gh-a/anomalies/detect",
                 json={"start": "2026-05-28T20:27:00Z", "end": "2026-05-28T21:27:00Z"})
    assert r.json()["inserted"] == [] and r.json()["unchanged"] == 2
    assert get(source="anomaly", acknowledged="true")[0]["ack_by"] == "ops"


def test_api_detect_validation(api, committed_engine):
    with committed_engine.connect() as c:
        before = _rows(c)
    r = api.post("/api/v1/facilities/atlantis/anomalies/detect", json={"start": "2026-05-28T20:27:00Z",
                                                                     "end": "2026-05-28T21:27:00Z"})
    assert r.status_code == 404 and r.json() == {"detail": "unknown facility 'atlantis'", "error": "NotFound"}
    r = api.post("/api/v1/facilities/gh-a/anomalies/detect", json={"start": "2026-05-28T21:27:00Z",
                                                                 "end": "2026-05-28T20:27:00Z"})
    assert r.status_code == 422 and r.json()["error"] == "BadWindow"
    assert r.json()["detail"].startswith("window: expected start < end, found start_ns=")
    r = api.post("/api/v1/facilities/gh-a/anomalies/detect", json={"start": "2026-05-28T20:27:00Z"})
    assert r.status_code == 422 and r.json() == {
        "detail": "window: facility 'gh-a' has no stored telemetry to default to; give start and end",
        "error": "BadWindow"}
    r = api.post("/api/v1/facilities/gh-a/anomalies/detect", json={"start": "yesterday", "end": "today"})
    assert r.status_code == 422
    with committed_engine.connect() as c:
        assert _rows(c) == before
    paths = api.get("/openapi.json").json()["paths"]
    assert {"404", "422", "503"} <= set(paths["/api/v1/facilities/{facility_id}/anomalies/detect"]["post"]["responses"])
    assert "/api/v1/anomalies/summary" in paths


def test_api_without_a_loadable_detector_is_503(committed_engine, fac, monkeypatch):
    monkeypatch.setitem(sys.modules, "fleet.anomaly.detect", None)
    with TestClient(create_app(committed_engine)) as client:
        r = client.post("/api/v1/facilities/gh-a/anomalies/detect",
                        json={"start": "2026-05-28T20:27:00Z", "end": "2026-05-28T21:27:00Z"})
    assert r.status_code == 503 and r.json()["error"] == "DetectorUnavailable"


# --------------------------------------------------------------------------------------- CLI


def test_cli_detect_and_list(committed_engine, fac, db_url, monkeypatch):
    from backend.cli import app
    from backend.config import get_settings
    from backend.db.models_ingest import ArchiveObject, ZoneCoverage

    mod = types.ModuleType("fleet.anomaly.detect")
    mod.detect_facility = lambda zones, model=None, baseline=None: threshold_detector(
        "air_temperature", 30.0, category="sensor_drift")(zones)
    monkeypatch.setitem(sys.modules, "fleet.anomaly.detect", mod)
    with committed_engine.begin() as c:  # coverage: the default window ends at its end
        oid = c.execute(sa.insert(ArchiveObject).values(
            sha256="0" * 64, facility_id="gh-a", kind="canopy", source="cli", size_bytes=1, message_count=1,
            channel_count=1).returning(ArchiveObject.id)).scalar_one()
        for zid in c.execute(sa.select(Zone.id)).scalars():
            c.execute(sa.insert(ZoneCoverage).values(zone_id=zid, object_id=oid, start_ns=T0,
                                                     end_ns=T0 + 60 * MIN - 1, n_samples=3600, period_ns=10**9))
    monkeypatch.setenv("DATABASE_URL", db_url)
    monkeypatch.delenv("CANOPY_ZENOH_CONNECT", raising=False)
    monkeypatch.delenv("CANOPY_ZENOH_LISTEN", raising=False)
    get_settings.cache_clear()
    runner = CliRunner()
    try:
        r = runner.invoke(app, ["alarm", "detect", "--facility", "gh-a", "--json"])
        assert r.exit_code == 0, r.output
        res = json.loads(r.output)
        assert (res["start_ns"], res["end_ns"], len(res["inserted"])) == (T0 + 60 * MIN - 86_400 * 10**9,
                                                                          T0 + 60 * MIN, 2)
        r = runner.invoke(app, ["alarm", "detect", "--facility", "gh-a", "--from", "2026-05-28T20:27:00Z",
                                "--to", "2026-05-28T21:27:00Z"])
        assert r.exit_code == 0, r.output
        assert "2 detections, 0 new alarms, 0 extended, 2 already known; 0 published" in r.output
        r = runner.invoke(app, ["alarm", "list", "--source", "anomaly"])
        assert r.exit_code == 0, r.output
        assert "anomaly sensor_drift (test-high) gh-a/bay-1 [air_t_1]: score 31 > 30" in r.output
        assert "2 alarms" in r.output
        r = runner.invoke(app, ["alarm", "list", "--category", "irrigation"])
        assert r.exit_code == 0 and "0 alarms" in r.output
        r = runner.invoke(app, ["alarm", "detect", "--facility", "gh-a", "--from", "2026-05-28T21:27:00Z",
                                "--to", "2026-05-28T20:27:00Z"])
        assert r.exit_code == 2 and "window: expected start < end" in r.output
        r = runner.invoke(app, ["alarm", "detect", "--facility", "atlantis"])
        assert r.exit_code == 2 and "--facility: unknown facility 'atlantis'" in r.output
    finally:
        get_settings.cache_clear()


def test_cli_detect_publishes_when_the_settings_name_an_endpoint(committed_engine, fac, db_url, monkeypatch,
                                                                  free_port, wait_for):
    import zenoh

    from backend.anomaly.publish import open_session
    from backend.cli import app
    from backend.config import get_settings
    from twin.telemetry.keyspace import zenoh_config

    assert open_session() is None  # no endpoint: nothing to publish to
    mod = types.ModuleType("fleet.anomaly.detect")
    mod.detect_facility = lambda zones, model=None, baseline=None: threshold_detector("air_temperature", 30.0)(zones)
    monkeypatch.setitem(sys.modules, "fleet.anomaly.detect", mod)
    port = free_port()
    got: list[dict] = []
    listener = zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    sub = listener.declare_subscriber("canopy/gh-a/alarm", lambda s: got.append(json.loads(s.payload.to_bytes())))
    monkeypatch.setenv("DATABASE_URL", db_url)
    monkeypatch.setenv("CANOPY_ZENOH_CONNECT", json.dumps([f"tcp/127.0.0.1:{port}"]))
    get_settings.cache_clear()
    try:
        r = CliRunner().invoke(app, ["alarm", "detect", "--facility", "gh-a", "--from", "2026-05-28T20:27:00Z",
                                     "--to", "2026-05-28T21:27:00Z", "--json"])
        assert r.exit_code == 0, r.output
        res = json.loads(r.output)
        assert res["published"] == 2
        assert wait_for(lambda: len(got) >= 2, 10), got
        assert sorted(m["alarm"]["id"] for m in got) == sorted(res["inserted"])
    finally:
        get_settings.cache_clear()
        sub.undeclare()
        listener.close()

