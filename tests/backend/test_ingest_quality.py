"""Server-side data-quality checks: closed-form unit cases for every check,
episodes across batch boundaries, and the user's path on a generated fleet file with injected
faults: ``canopy ingest FILE`` then ``GET /api/v1/facilities/{id}/events`` (recall against the
fault labels, precision on the same facility without faults, no duplicates on re-ingest)."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from backend.api.app import create_app
from backend.archive import LocalStore
from backend.ingest.quality import QualityPolicy, ZoneQuality, gap_events, p_repeat, point_limits
from twin.telemetry.schema import PointInfo

NS = 10**9
T0 = 1_780_000_000 * NS
BATCHINGS = (None, 7, 64, 333)
"""Rows per push: the whole array at once, then pieces that cut episodes at many places."""


def _pt(i: int, *, quantity="air_t", unit="degC", interface="Modbus RTU resolution 0.01 degC", accuracy=0.1,
        kind="absolute") -> PointInfo:
    return PointInfo(index=i, name=f"{quantity}_{i}", quantity=quantity, unit=unit, sensor="t", interface=interface,
                     accuracy=accuracy, accuracy_kind=kind)


def _events(points, t, v, rows=None, **policy):
    q = ZoneQuality(points, policy=QualityPolicy(**policy))
    step = rows or t.size
    for i in range(0, t.size, step):
        q.push(t[i:i + step], v[i:i + step])
    return sorted(((e["code"], e["col"], e["start_ns"], e["end_ns"], e["sample_count"]) for e in q.events()))


def _each_batching(points, t, v, **policy):
    """Events of every batching; asserts they are identical and returns them."""
    got = [_events(points, t, v, rows, **policy) for rows in BATCHINGS]
    for g in got[1:]:
        assert g == got[0]
    return got[0]


def _ramp(n: int, step: float, base: float, period: int = 97) -> np.ndarray:
    """A reading that changes at every sample (never two equal in a row): base + step * (k mod period)."""
    return base + step * (np.arange(n) % period)


# ------------------------------------------------------------------------------ catalogue limits


def test_limits_come_from_the_interface_text_then_table_i():
    pts = [_pt(0), _pt(1, quantity="sub_t", interface="4-20 mA 0..50 degC", accuracy=0.5),
           _pt(2, quantity="power", unit="W", interface="4-20 mA 0..100000 W", accuracy=0.01, kind="relative"),
           _pt(3, quantity="air_temperature", interface="sim:3", accuracy=0.5),
           _pt(4, quantity="ppfd", unit="umol/m2/s", interface="MQTT float32", accuracy=0.05, kind="relative")]
    lim = point_limits(pts, QualityPolicy(analog_adc_bits=12))
    assert lim.lo.tolist()[:3] == [-20.0, 0.0, 0.0] and lim.hi.tolist()[:3] == [60.0, 50.0, 100000.0]
    assert np.isnan(lim.lo[3]) and lim.lo[4] == 0.0 and lim.hi[4] == 2500.0  # Table I spans (paper units)
    assert lim.range_source == ("Table I transmitter span", "interface span", "interface span", "none",
                                "Table I transmitter span")
    assert lim.step_abs[0] == 0.01 and lim.step_abs[1] == pytest.approx(50 / 4095)
    assert lim.step_abs[2] == pytest.approx(100000 / 4095) and lim.step_abs[4] == 0.0
    assert (lim.step_abs[3], lim.step_rel[3]) == (0.5, 0.0)  # nothing stated: the accuracy
    assert (lim.acc_abs[2], lim.acc_rel[2]) == (0.0, 0.01)


def test_repeat_probability_matches_a_direct_integration():
    rng = np.random.default_rng(5)
    q, sigma = 0.01, 0.03
    x = rng.uniform(0, q, 200_000)  # the steady value's place in its step
    a = np.floor((x + rng.normal(0, sigma, x.size)) / q)
    b = np.floor((x + rng.normal(0, sigma, x.size)) / q)
    assert float(p_repeat(np.array(q), np.array(sigma))) == pytest.approx(np.mean(a == b), abs=0.003)
    assert float(p_repeat(np.array(0.0), np.array(1.0))) == 0.0  # no quantisation: never equal
    assert float(p_repeat(np.array(1.0), np.array(0.0))) == 1.0  # no noise: always equal


# ------------------------------------------------------------------------------ stuck


def test_stuck_needs_the_improbable_run_length_and_a_minute():
    n = 1200
    t = T0 + np.arange(n, dtype=np.int64) * NS
    v = np.stack([_ramp(n, 0.01, 20.0), _ramp(n, 37.0, 5000.0, 50)], axis=1).astype(np.float32)
    v[100:200, 0] = v[100, 0]  # 100 readings held (99 s): stuck
    v[400:430, 0] = v[400, 0]  # 30 readings (29 s): too short
    v[600:1100, 1] = 0.0  # relative-accuracy sensor at 0 (pump off): stated noise 0, never stuck
    v[300:500, 1] = 5001.5  # held at 5 kW for 200 readings: stuck
    v[1150:1175, 1] = 5001.5  # 25 readings: short of the run length its noise demands
    pts = [_pt(0), _pt(1, quantity="power", unit="W", interface="4-20 mA 0..100000 W", accuracy=0.01, kind="relative")]
    got = _each_batching(pts, t, v)
    assert got == [("stuck", 0, int(t[100]), int(t[199]), 100), ("stuck", 1, int(t[300]), int(t[499]), 200)]
    # closed form of the run length: P(equal)^(N-1) <= 1e-9, sigma = 0.5 * u_c, step = interface / ADC step
    q = ZoneQuality(pts)
    q.push(t, v)
    det = {e["col"]: e["detail"] for e in q.events()}
    for col, sigma, step in ((0, 0.5 * 0.1 / 2, 0.01), (1, 0.5 * 0.01 * 5001.5 / 2, 100000 / 4095)):
        r = step / (sigma * math.sqrt(2))
        p = math.erf(r / math.sqrt(2)) - 2 / (r * math.sqrt(2 * math.pi)) * (1 - math.exp(-r * r / 2))
        need = max(5, math.ceil(1 + math.log(1e-9) / math.log(p)))
        assert det[col]["p_repeat"] == pytest.approx(p, rel=1e-3) and det[col]["min_readings"] == need
        assert det[col]["source"] == "server" and det[col]["min_duration_s"] == 60.0
    assert det[0]["min_readings"] == 11 and det[1]["min_readings"] == 30 and det[1]["value"] == 5001.5


# ------------------------------------------------------------------------------ out of range


def test_out_of_range_episodes_against_the_points_range():
    n = 600
    t = T0 + np.arange(n, dtype=np.int64) * NS
    v = np.stack([_ramp(n, 0.01, 20.0), _ramp(n, 0.013, 20.0)], axis=1).astype(np.float32)
    v[50:60, 0] = 61.5  # above Table I's 60 degC
    v[300, 0] = -25.0  # below -20
    v[200:203, 1] = 55.0  # above the interface span 0..50
    v[598:, 1] = -1.0  # below, to the end of the file
    pts = [_pt(0), _pt(1, quantity="sub_t", interface="4-20 mA 0..50 degC", accuracy=0.5)]
    got = _each_batching(pts, t, v)
    assert [g for g in got if g[0] == "out_of_range"] == [
        ("out_of_range", 0, int(t[50]), int(t[59]), 10), ("out_of_range", 0, int(t[300]), int(t[300]), 1),
        ("out_of_range", 1, int(t[200]), int(t[202]), 3), ("out_of_range", 1, int(t[598]), int(t[599]), 2)]
    q = ZoneQuality(pts)
    q.push(t, v)
    ev = [e for e in q.events() if e["code"] == "out_of_range"]
    assert [e["detail"]["worst_excess"] for e in ev] == [pytest.approx(1.5), pytest.approx(5.0), 5.0, 1.0]
    assert (ev[0]["detail"]["low"], ev[0]["detail"]["high"]) == (-20.0, 60.0)


# ------------------------------------------------------------------------------ stale and gap


def test_stale_when_missing_longer_than_three_intervals():
    n = 900
    t = T0 + np.arange(n, dtype=np.int64) * 10 * NS  # 0.1 Hz: expected interval 10 s
    v = _ramp(n, 0.01, 20.0).astype(np.float32)[:, None].repeat(2, axis=1)
    v[0:3, 0] = np.nan  # at the file's start: missing 40 s (one interval assumed before) > 30 s
    v[100:102, 0] = np.nan  # 2 missing: 30 s between valid readings, not more than 3 intervals
    v[200:203, 0] = np.nan  # 3 missing: 40 s
    v[400:480, 1] = np.nan  # 80 missing, across batches
    v[896:, 1] = np.nan  # to the end
    got = _each_batching([_pt(0), _pt(1)], t, v)
    assert got == [("stale", 0, int(t[0]), int(t[2]), 3), ("stale", 0, int(t[200]), int(t[202]), 3),
                   ("stale", 1, int(t[400]), int(t[479]), 80), ("stale", 1, int(t[896]), int(t[899]), 4)]
    q = ZoneQuality([_pt(0), _pt(1)])
    q.push(t, v)
    det = [e["detail"] for e in q.events()]
    assert [d["missing_s"] for d in det] == [40.0, 40.0, 810.0, 50.0]
    assert det[0]["expected_interval_s"] == 10.0 and det[0]["threshold_s"] == 30.0


def test_gaps_are_the_breaks_between_coverage_intervals():
    ev = gap_events([(T0, T0 + 99 * NS, 100, NS), (T0 + 200 * NS, T0 + 299 * NS, 100, NS)], gap_factor=3.0)
    assert [(e["code"], e["col"], e["start_ns"], e["end_ns"], e["sample_count"]) for e in ev] == [
        ("gap", -1, T0 + 99 * NS, T0 + 200 * NS, 0)]
    assert ev[0]["detail"]["missing_samples"] == 100 and ev[0]["detail"]["duration_s"] == 101.0


# ------------------------------------------------------------------------------ spike


def test_spikes_are_short_departures_and_steps_are_not():
    n = 1000
    t = T0 + np.arange(n, dtype=np.int64) * NS
    v = _ramp(n, 0.001, 20.0, 50).astype(np.float32)[:, None].repeat(2, axis=1)
    # threshold for a = 0.1 degC: 8 * u_c + 2 * step = 8 * 0.05 + 2 * 0.001 (the data's step) = 0.402
    v[100, 0] += 1.0  # one sample
    v[300:303, 0] -= 2.0  # three samples
    v[500:504, 0] += 2.0  # four samples: a level change, not a spike
    v[700:, 0] += 1.0  # a step that stays
    v[800, 0] += 0.3  # below the threshold
    for k in (6, 63, 64, 65, 332, 334, 335):  # around the batch edges of the batchings
        v[k, 1] += 0.9
    got = _each_batching([_pt(0), _pt(1)], t, v)
    want = [("spike", 0, int(t[100]), int(t[100]), 1), ("spike", 0, int(t[300]), int(t[302]), 3)]
    # spikes of column 1 within 3 intervals of each other merge into one episode
    want += [("spike", 1, int(t[6]), int(t[6]), 1), ("spike", 1, int(t[63]), int(t[65]), 3),
             ("spike", 1, int(t[332]), int(t[335]), 4)]
    assert got == sorted(want)


def test_a_held_stretch_does_not_lower_the_noise_estimate():
    """A point of unknown accuracy (the observed noise alone sets the spike threshold) held for
    most of a batch: the noise of the rest of the batch is no spike; a real one still is."""
    rng = np.random.default_rng(0)
    n = 3000
    t = T0 + np.arange(n, dtype=np.int64) * NS
    v = rng.normal(0, 1, (n, 1)).astype(np.float32)
    v[100, 0] += 50.0
    v[500:900, 0] = 3.0  # 400 equal readings: most of the batch of 700 that holds them
    v[2000, 0] += 20.0
    pts = [PointInfo(index=0, name="x", quantity="unknown", unit="u")]  # no accuracy, no interface, no range
    for rows in (700, 1000, None):
        got = _events(pts, t, v, rows)
        assert [g for g in got if g[0] == "spike"] == [("spike", 0, int(t[100]), int(t[100]), 1),
                                                        ("spike", 0, int(t[2000]), int(t[2000]), 1)]
        assert not [g for g in got if g[0] == "stuck"]  # unknown accuracy: no stuck check


def test_every_check_on_one_zone_is_independent_of_batching():
    """Noise, faults of every kind and a stretch of coarse readings, cut into batches anywhere."""
    rng = np.random.default_rng(11)
    n, p = 4000, 6
    t = T0 + np.arange(n, dtype=np.int64) * NS
    v = (20.0 + np.round(rng.normal(0, 0.035, (n, p)) / 0.01) * 0.01).astype(np.float32)
    v[1000:1300, 2] = v[1000, 2]
    v[2000:2100, 3] = np.nan
    v[2500, 4] += 2.0
    v[3000:3010, 5] = 70.0
    base = _events([_pt(i) for i in range(p)], t, v)
    assert {g[0] for g in base} == {"stuck", "stale", "spike", "out_of_range"}
    for rows in (1, 5, 97, 1024):
        assert _events([_pt(i) for i in range(p)], t, v, rows) == base


# ------------------------------------------------------------------------------ the user's path

HOURS = 0.5
#: Sensor faults only, often, so that half an hour of three zones holds many of each kind [1/day per zone].
FAULTY = dict(rate_per_day={"drift": 0.0, "stuck": 48.0, "spike": 300.0, "dropout": 150.0, "failed_sensor": 0.0,
                            "equipment_degradation": 0.0, "irrigation_anomaly": 0.0, "door_open": 0.0,
                            "equipment_trip": 0.0},
              duration_s={"stuck": (120.0, 600.0), "spike": (1.0, 3.0), "dropout": (5.0, 120.0)})
MATCH = {"stuck": "stuck", "dropout": "stale", "spike": "spike"}


@pytest.fixture
def own_partitions(committed_engine):
    """Rollup partitions this test creates (the fleet files are of 2025-06) are dropped after it,
    so that other tests see the partitions they expect."""
    q = sa.text("SELECT c.relname FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace "
                "WHERE n.nspname = 'rollup_parts' AND c.relkind = 'r'")
    with committed_engine.connect() as conn:
        before = set(conn.execute(q).scalars())
    yield committed_engine
    with committed_engine.begin() as conn:
        for name in sorted(set(conn.execute(q).scalars()) - before):
            conn.execute(sa.text(f'DROP TABLE rollup_parts."{name}"'))


@pytest.fixture(scope="module")
def fleet_files(tmp_path_factory):
    from twin.fleetgen import generate_facility
    from twin.spec.fleet import load_fleet
    from twin.sensors import FaultRates

    entry = load_fleet(Path(__file__).resolve().parents[2] / "datasets" / "fleets" / "demo-fleet.toml").entry(
        "demo-oh-vertical")
    out = tmp_path_factory.mktemp("quality-fleet")
    faulty = generate_facility(entry, days=HOURS / 24, out_dir=out / "faulty", rates=FaultRates(**FAULTY))
    clean_rates = FaultRates(rate_per_day={k: 0.0 for k in FAULTY["rate_per_day"]})
    clean = generate_facility(entry, days=HOURS / 24, out_dir=out / "clean", rates=clean_rates)
    return entry, faulty, clean


def _cli_ingest(db_url, tmp_path, monkeypatch, path):
    from backend.cli import app
    from backend.config import get_settings

    monkeypatch.setenv("DATABASE_URL", db_url)
    monkeypatch.setenv("CANOPY_HOME", str(tmp_path / "home"))
    get_settings.cache_clear()
    try:
        r = CliRunner().invoke(app, ["ingest", str(path), "--archive", str(tmp_path / "arch")])
    finally:
        get_settings.cache_clear()
    assert r.exit_code == 0, r.output
    return r.output


def _register(engine, entry):
    from backend.catalog import register_facility

    with Session(engine) as s:
        register_facility(s, entry.facility, spec_sha256=hashlib.sha256(entry.spec_toml).hexdigest(), replace=True)
        s.commit()


def _api_events(engine, tmp_path, facility, **params):
    app = create_app(engine)
    app.state.archive = LocalStore(tmp_path / "arch")
    with TestClient(app) as c:
        r = c.get(f"/api/v1/facilities/{facility}/events", params=params)
    assert r.status_code == 200, r.text
    return r.json()


def test_injected_faults_are_found_and_a_clean_file_gives_none(fleet_files, own_partitions, committed_engine, db_url,
                                                                tmp_path, monkeypatch):
    from twin.telemetry import open_telemetry

    entry, faulty, clean = fleet_files
    _register(committed_engine, entry)
    out = _cli_ingest(db_url, tmp_path, monkeypatch, faulty)
    assert "server quality checks:" in out
    events = _api_events(committed_engine, tmp_path, entry.id, kind="quality", source="server")
    assert events and {e["source"] for e in events} == {"server"}
    # labels that changed the readings (a spike clipped at a span limit, a hold of a pump reading 0
    # are not in the data): the readings differ from the same facility generated without faults
    with open_telemetry(faulty) as f, open_telemetry(clean) as g:
        labels = [x for x in f.faults if x.kind in MATCH]
        visible = []
        for lab in labels:
            a, b = f.read_zone_batch(lab.zone_id), g.read_zone_batch(lab.zone_id)
            col = [p.name for p in f.catalogues[lab.zone_id]].index(lab.points[0])
            win = (a.t_ns >= lab.start_ns) & (a.t_ns < lab.end_ns)
            assert np.array_equal(a.values[~win, col], b.values[~win, col], equal_nan=True) or any(
                o is not lab and o.zone_id == lab.zone_id and o.points == lab.points for o in labels)
            if not np.array_equal(a.values[win, col], b.values[win, col], equal_nan=True):
                visible.append(lab)
    assert {lab.kind for lab in visible} == set(MATCH) and len(visible) >= 20

    def overlaps(e, lab):
        return (e["zone_key"] == lab.zone_id and e["point_name"] in lab.points and e["start_ns"] < lab.end_ns
                and e["end_ns"] >= lab.start_ns)

    missed = [lab for lab in visible if not any(e["code"] == MATCH[lab.kind] and overlaps(e, lab) for e in events)]
    assert not missed, [(m.kind, m.zone_id, m.points, m.params) for m in missed]
    false = [e for e in events if not any(overlaps(e, lab) for lab in labels)]
    assert not false, false[:5]
    e = next(e for e in events if e["code"] == "stuck")
    assert e["detail"]["min_readings"] >= 5 and e["sample_count"] >= e["detail"]["min_readings"]
    assert e["start"].endswith("Z") and e["point_id"] is not None
    # re-ingest of the same file adds nothing
    before = _api_events(committed_engine, tmp_path, entry.id)
    assert "already ingested" in _cli_ingest(db_url, tmp_path, monkeypatch, faulty)
    assert _api_events(committed_engine, tmp_path, entry.id) == before
    # the facility without faults: no server-side finding
    _cli_ingest(db_url, tmp_path, monkeypatch, _shifted(clean, tmp_path, days=1))
    after = _api_events(committed_engine, tmp_path, entry.id, kind="quality", source="server")
    assert [e for e in after if e["start_ns"] > faulty_end(faulty)] == []


def faulty_end(path) -> int:
    from twin.telemetry import open_telemetry

    with open_telemetry(path) as f:
        return max(int(f.read_zone_batch(z).t_ns[-1]) for z in f.zones)


def _shifted(path: Path, tmp_path: Path, *, days: int) -> Path:
    """The same file's samples ``days`` later (a new stretch of the zones' time lines)."""
    from twin.telemetry import open_telemetry
    from twin.telemetry.writer import TelemetryWriter

    out = tmp_path / f"shifted-{days}.mcap"
    with open_telemetry(path) as f, TelemetryWriter(out, facility_id=f.facility_id, fleet="t", seed=0,
                                                    generator_version="t", spec_toml=f.spec_toml) as w:
        for z in f.zones:
            b = f.read_zone_batch(z)
            w.add_zone(z, f.catalogues[z])
            w.write_block(z, b.t_ns + days * 86_400 * NS, b.values, quality=b.quality)
    return out


def test_a_second_file_of_the_same_samples_repeats_no_event(fleet_files, own_partitions, committed_engine, db_url,
                                                             tmp_path, monkeypatch):
    """Another encoding of samples already stored (a re-export, a backfill) is ingested, and the
    server's findings on the time line it repeats are not recorded twice (the sender's flags are
    recorded per file, as before)."""
    entry, faulty, _ = fleet_files
    _register(committed_engine, entry)
    _cli_ingest(db_url, tmp_path, monkeypatch, faulty)
    first = _api_events(committed_engine, tmp_path, entry.id, kind="quality", source="server")
    assert first
    copy = _shifted(faulty, tmp_path, days=0)
    assert copy.read_bytes() != faulty.read_bytes()
    assert "ingested" in _cli_ingest(db_url, tmp_path, monkeypatch, copy)
    assert _api_events(committed_engine, tmp_path, entry.id, kind="quality", source="server") == first
    # filters and errors of the route
    sender = _api_events(committed_engine, tmp_path, entry.id, source="sender")
    assert sender and {(e["source"], e["kind"]) for e in sender} == {("sender", "quality")}
    assert all("source" not in e["detail"] for e in sender)
    z = entry.facility.zones[0].id
    some = _api_events(committed_engine, tmp_path, entry.id, zone=z, code="spike")
    assert some and {(e["zone_key"], e["code"]) for e in some} == {(z, "spike")}
    app = create_app(committed_engine)
    with TestClient(app) as c:
        assert c.get("/api/v1/facilities/nowhere/events").status_code == 404
        assert c.get(f"/api/v1/facilities/{entry.id}/events", params={"zone": "nope"}).status_code == 404
        r = c.get(f"/api/v1/facilities/{entry.id}/events", params={"start": "2025-06-02T00:00:00Z",
                                                                   "end": "2025-06-01T00:00:00Z"})
        assert r.status_code == 422 and "end: expected a time after start" in r.json()["detail"]
        assert c.get(f"/api/v1/facilities/{entry.id}/events", params={"source": "nobody"}).status_code == 422


def test_a_hole_in_a_file_is_a_zone_gap_event(own_partitions, committed_engine, tmp_path, monkeypatch, db_url):
    from backend.db.models import Facility
    from backend.ingest import synth

    with Session(committed_engine) as s:
        s.add(Facility(id="gq-1", name="G", kind="greenhouse", latitude_deg=0.0, longitude_deg=0.0, elevation_m=0.0,
                       timezone="UTC", climate_zone="x"))
        s.commit()
    t = T0 + np.concatenate((np.arange(100), np.arange(160, 300))).astype(np.int64) * NS
    v = np.random.default_rng(1).normal(20.0, 1.0, (t.size, 3)).astype(np.float32)
    path = tmp_path / "hole.mcap"
    synth.write_arrays(path, facility_id="gq-1", data={"bay": (t, v)}, spec=synth.spec_toml({"bay": (10.0, 30.0)}))
    _cli_ingest(db_url, tmp_path, monkeypatch, path)
    ev = _api_events(committed_engine, tmp_path, "gq-1", code="gap")
    assert [(e["point_id"], e["start_ns"], e["end_ns"], e["sample_count"]) for e in ev] == [
        (None, T0 + 99 * NS, T0 + 160 * NS, 0)]
    assert ev[0]["detail"]["missing_samples"] == 60 and ev[0]["zone_key"] == "bay"
    with committed_engine.connect() as conn:
        assert conn.execute(sa.text("SELECT count(*) FROM ingest_events WHERE code <> 'gap'")).scalar() == 0
