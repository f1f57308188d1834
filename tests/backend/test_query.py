"""Telemetry query API (rollups, raw from the archive, CSV/Parquet) and coverage/gap reports."""

from __future__ import annotations

import csv
import io
from datetime import datetime, timezone

import numpy as np
import pyarrow.parquet as pq
import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session

from backend.api.app import create_app
from backend.archive import LocalStore
from backend.db.models import Facility
from backend.ingest import ingest_file, synth

T0 = 1_780_000_020 * 10**9  # a whole minute: 2026-05-28T20:27:00Z
FAC = "gh-1"
SPEC = synth.spec_toml({"bay-1": (500.0, 2500.0)})
H = 3600 * 10**9


def iso(t_ns: int) -> str:
    return datetime.fromtimestamp(t_ns / 1e9, tz=timezone.utc).isoformat()


@pytest.fixture
def world(committed_engine, tmp_path):
    """Three files of one zone: A covers hour 0-1, B hour 0.5-1.5 (overlap with A), C hour 3-4."""
    with Session(committed_engine) as s:
        s.add(Facility(id=FAC, name="G", kind="greenhouse", latitude_deg=0.0, longitude_deg=0.0, elevation_m=0.0,
                       timezone="UTC", climate_zone="x"))
        s.commit()
    store = LocalStore(tmp_path / "archive")
    t = T0 + np.arange(4 * 3600, dtype=np.int64) * 10**9
    v = synth.signals(n_points=3, t_ns=t, seed=5, nan_fraction=0.03)
    sel = {"a": slice(0, 3600), "b": slice(1800, 5400), "c": slice(3 * 3600, 4 * 3600)}
    for name, sl in sel.items():
        p = tmp_path / f"{name}.mcap"
        synth.write_arrays(p, facility_id=FAC, data={"bay-1": (t[sl], v[sl])}, spec=SPEC, chunk_size=16 * 1024)
        ingest_file(p, engine=committed_engine, store=store)
    mask = np.zeros(t.size, bool)
    for sl in sel.values():
        mask[sl] = True
    app = create_app(committed_engine)
    app.state.archive = store
    with TestClient(app) as c:
        with committed_engine.connect() as conn:
            zone_id = conn.execute(sa.text("SELECT id FROM zones WHERE key = 'bay-1'")).scalar()
            pid = conn.execute(sa.text("SELECT id FROM points WHERE name = :n"), {"n": synth.catalogue(3)[1].name}).scalar()
        yield {"client": c, "t": t[mask], "v": v[mask], "zone_id": zone_id, "point_id": pid,
               "name": synth.catalogue(3)[1].name}


def test_raw_query_reads_the_union_of_samples_from_the_archive(world):
    c, t, v = world["client"], world["t"], world["v"]
    lo, hi = T0 + H // 4, T0 + int(3.5 * H)
    r = c.get("/api/v1/telemetry", params={"point": f"{FAC}/bay-1/{world['name']}", "start": iso(lo), "end": iso(hi),
                                           "resolution": "raw"})
    assert r.status_code == 200, r.text
    body = r.json()
    sel = (t >= lo) & (t < hi)
    cols = body["columns"]
    assert cols["t_ns"] == t[sel].tolist()
    expect = [None if np.isnan(x) else float(x) for x in v[sel, 1]]
    assert cols["value"] == expect
    assert body["n"] == int(sel.sum()) and body["point"]["unit"] == "%"
    assert cols["t"][0] == iso(int(t[sel][0])).replace("+00:00", ".000Z")


def test_rollup_query_matches_numpy_on_the_union(world):
    c, t, v = world["client"], world["t"], world["v"]
    r = c.get("/api/v1/telemetry", params={"point": str(world["point_id"]), "start": iso(T0 - H), "end": iso(T0 + 5 * H),
                                           "resolution": "15m"})
    cols = r.json()["columns"]
    b = t // (900 * 10**9)
    keys = np.unique(b)
    x = v[:, 1].astype(np.float64)
    ref_n = [int(np.count_nonzero(~np.isnan(x[b == k]))) for k in keys]
    ref_mean = [float(np.nanmean(x[b == k])) for k in keys]
    ref_std = [float(np.nanstd(x[b == k])) for k in keys]
    assert cols["t_ns"] == (keys * 900 * 10**9).tolist()
    assert cols["count"] == ref_n
    np.testing.assert_allclose(cols["mean"], ref_mean, rtol=1e-12)
    np.testing.assert_allclose(cols["std"], ref_std, rtol=1e-6)
    np.testing.assert_array_equal(cols["min"], [np.nanmin(x[b == k]) for k in keys])


def test_csv_and_parquet_carry_the_same_columns(world):
    c = world["client"]
    params = {"point": str(world["point_id"]), "start": iso(T0), "end": iso(T0 + H), "resolution": "1m"}
    j = c.get("/api/v1/telemetry", params=params).json()["columns"]
    r = c.get("/api/v1/telemetry", params=params | {"format": "csv"})
    assert r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert len(rows) == 60 == len(j["t_ns"])
    assert [int(x["count"]) for x in rows] == j["count"]
    assert [float(x["mean"]) for x in rows] == j["mean"]
    r = c.get("/api/v1/telemetry", params=params | {"format": "parquet"})
    table = pq.read_table(io.BytesIO(r.content))
    assert table.column("count").to_pylist() == j["count"]
    assert table.column("mean").to_pylist() == j["mean"]
    assert table.schema.metadata[b"unit"] == b"%"


def test_query_errors(world):
    c = world["client"]
    base = {"start": iso(T0), "end": iso(T0 + H)}
    r = c.get("/api/v1/telemetry", params=base | {"point": "gh-1/bay-1/nope"})
    assert r.status_code == 404 and "gh-1/bay-1/nope" in r.json()["detail"]
    r = c.get("/api/v1/telemetry", params=base | {"point": "not/a-valid"})
    assert r.status_code == 422 and "expected an integer id or 'facility/zone/name'" in r.json()["detail"]
    r = c.get("/api/v1/telemetry", params={"point": "1", "start": iso(T0 + H), "end": iso(T0)})
    assert r.status_code == 422 and "expected a time after start" in r.json()["detail"]
    r = c.get("/api/v1/telemetry", params=base | {"point": "1", "resolution": "5m"})
    assert r.status_code == 422


def test_coverage_and_gap_report(world):
    c = world["client"]
    r = c.get(f"/api/v1/zones/{world['zone_id']}/coverage")
    body = r.json()
    last = T0 + (4 * 3600 - 1) * 10**9
    assert [(i["start_ns"], i["end_ns"]) for i in body["intervals"]] == [(T0, T0 + (5400 - 1) * 10**9),
                                                                         (T0 + 3 * H, last)]
    assert body["gaps"] == [{"start_ns": T0 + (5400 - 1) * 10**9, "end_ns": T0 + 3 * H}]
    span = last - T0
    assert body["covered_fraction"] == pytest.approx(1 - (3 * H - (5400 - 1) * 10**9) / span)
    r = c.get(f"/api/v1/zones/{world['zone_id']}/coverage", params={"start": iso(T0 - H), "end": iso(T0 + 5 * H)})
    gaps = r.json()["gaps"]
    assert gaps[0] == {"start_ns": T0 - H, "end_ns": T0} and gaps[-1] == {"start_ns": last, "end_ns": T0 + 5 * H}
    assert c.get("/api/v1/zones/99999/coverage").status_code == 404


def test_facility_coverage_and_zone_events(world, committed_engine):
    c = world["client"]
    r = c.get(f"/api/v1/facilities/{FAC}/coverage")
    assert r.status_code == 200 and [z["zone_id"] for z in r.json()] == [world["zone_id"]]
    assert r.json()[0]["gaps"] == c.get(f"/api/v1/zones/{world['zone_id']}/coverage").json()["gaps"]
    assert c.get("/api/v1/facilities/atlantis/coverage").status_code == 404
    # no sender flags and no fault labels in these files; the server's checks find the runs of >= 3
    # missing samples (3 % of the values are NaN at random) and nothing else
    server = c.get(f"/api/v1/zones/{world['zone_id']}/events").json()
    assert server and {(e["kind"], e["code"], e["detail"]["source"]) for e in server} == {("quality", "stale", "server")}
    assert all(e["sample_count"] >= 3 for e in server)

    def no_server(events: list[dict]) -> list[dict]:
        return [e for e in events if e["detail"].get("source") != "server"]

    with committed_engine.begin() as conn:
        oid = conn.execute(sa.text("SELECT min(id) FROM archive_objects")).scalar()
        conn.execute(sa.text("INSERT INTO ingest_events (object_id, zone_id, kind, code, start_ns, end_ns, detail) "
                             "VALUES (:o, :z, 'fault', 'stuck', :s, :e, '{}')"),
                     {"o": oid, "z": world["zone_id"], "s": T0, "e": T0 + H})
    ev = c.get(f"/api/v1/zones/{world['zone_id']}/events", params={"kind": "fault", "start": iso(T0 + H // 2)}).json()
    assert [(e["code"], e["start_ns"], e["end_ns"]) for e in ev] == [("stuck", T0, T0 + H)]
    assert no_server(c.get(f"/api/v1/zones/{world['zone_id']}/events", params={"start": iso(T0 + 2 * H)}).json()) == []
    assert no_server(c.get(f"/api/v1/zones/{world['zone_id']}/events", params={"kind": "quality"}).json()) == []
