"""Site KPIs, ranking and fleet priors over HTTP and the CLI, on a real PostgreSQL server.

The four demo-fleet facilities are registered from the fleet file and two days of constructed
1-minute telemetry per zone go through the real ingest (archive, catalogue, rollups, alarms). The
signals are chosen so every KPI can be worked out by hand:

* every CT clamp reads 1000 W, every flow meter 2 L/min;
* air T is 24 °C and RH is set so that VPD - recipe target alternates minute by minute by ±a
  (σ = a exactly, always in the 0.15 kPa band): a = 0.05 kPa (FL, MI), 0.1 kPa (OH);
* Nevada is behind: each hour has 20 minutes at +0.3 kPa (out of band) then 40 minutes at ±0.05,
  so σ = sqrt((0.09 + 2 × 0.0025)/3 - 0.1²) = 0.1472 kPa, time in band 2/3, every excursion
  recovers 20 minutes after it starts; zone flower-a-01 also has 30 minutes at 31 °C, which an
  alarm rule (air_t_1 > 30 °C for 10 min) makes one alarm;
* FL zone grow-02 misses 144 minutes of day 1 (downtime 144 / (3 × 1440)).
"""

from __future__ import annotations

import json
import math
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from typer.testing import CliRunner

from backend.api.app import create_app
from fleet import benchmark as fb
from twin.control.relay import tune_loops
from twin.psychro import rh_for_vpd
from twin.sensors.measurement import point_infos
from twin.telemetry.writer import TelemetryWriter

T0 = int(datetime(2025, 6, 1, tzinfo=timezone.utc).timestamp())  # [s]
N = 2 * 1440  # minutes written per zone
DAY1 = {"start": "2025-06-01T00:00:00Z", "end": "2025-06-02T00:00:00Z"}
AMPL = {"demo-fl-lettuce": 0.05, "demo-mi-greenhouse": 0.05, "demo-oh-vertical": 0.1}
OTHER = {"co2": 800.0, "ppfd": 300.0, "vwc": 50.0, "sub_ec": 2.0, "sub_t": 22.0, "sol_ec": 2.0, "sol_ph": 5.8,
         "dp": 2.0, "leaf_t": 23.0, "power": 1000.0, "flow": 2.0}
GAP = slice(100, 244)  # minutes of FL grow-02 without data


def _err(fid: str) -> np.ndarray:
    i = np.arange(N)
    alt = np.where(i % 2 == 0, 1.0, -1.0)
    if fid == "demo-nv-flower":
        return np.where(i % 60 < 20, 0.3, 0.05 * alt)
    return AMPL[fid] * alt


def _write(entry, path: Path) -> None:
    spec = entry.facility
    with TelemetryWriter(path, facility_id=entry.id, fleet="demo-fleet", seed=0, generator_version="test",
                         spec_toml=entry.spec_toml) as w:
        for z in spec.zones:
            pts = z.sensor_points()
            w.add_zone(z.id, point_infos(pts))
            target, _ = fb.vpd_targets(spec.recipes[z.recipe], day_at_start=z.crop.day_at_start, cycle_start_s=T0,
                                       start_s=T0, n_minutes=N, time_zone=spec.location.time_zone)
            t_air = np.full(N, 24.0)
            if entry.id == "demo-nv-flower" and z.id == "flower-a-01":
                t_air[600:630] = 31.0
            rh = rh_for_vpd(t_air, target + _err(entry.id))
            vals = np.empty((N, len(pts)))
            for j, p in enumerate(pts):
                vals[:, j] = t_air if p.quantity == "air_t" else rh if p.quantity == "air_rh" else OTHER[p.quantity]
            t_ns = (T0 + 60 * np.arange(N, dtype=np.int64)) * 10**9
            keep = np.ones(N, bool)
            if entry.id == "demo-fl-lettuce" and z.id == "grow-02":
                keep[GAP] = False
            w.write_block(z.id, t_ns[keep], vals[keep].astype(np.float32))


@pytest.fixture(scope="module")
def world(engine, tmp_path_factory, ingested_demo_fleet):
    """The demo fleet registered, one file per facility ingested; tables emptied afterwards."""
    with ingested_demo_fleet(engine, tmp_path_factory.mktemp("sites"), lambda e, p, _k: _write(e, p)) as w:
        yield w


@pytest.fixture(scope="module")
def client(world, engine, tmp_path_factory, request):
    from backend.config import get_settings

    mp = pytest.MonkeyPatch()
    mp.setenv("CANOPY_HOME", str(tmp_path_factory.mktemp("home")))
    get_settings.cache_clear()
    app = create_app(engine)
    app.state.archive = world["store"]
    with TestClient(app) as c:
        yield c
    mp.undo()
    get_settings.cache_clear()


def _site(doc: dict, fid: str) -> dict:
    (s,) = [x for x in doc["sites"] if x["facility_id"] == fid]
    return s


# ------------------------------------------------------------------------------------- KPIs


def test_kpis_of_the_florida_site_equal_the_hand_computed_values(client, world):
    r = client.get("/api/v1/sites/kpis", params={**DAY1, "facility": "demo-fl-lettuce"})
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["minutes"] == 1440 and len(doc["sites"]) == 1
    s = _site(doc, "demo-fl-lettuce")
    area = 3 * 186.0
    # 6 CT clamps per room, 1 kW each for 24 h, over 7 metered classes (lights, cooling, heating,
    # dehum, the humidifiers of the sizing, fans, pump; twin.sensors.truth.ct_circuits): 5 clamps
    # carry an HVAC class, one of them on a panel shared with a non-HVAC class
    assert s["hvac_kwh_m2"] == pytest.approx(3 * 5 * 24.0 / area, rel=1e-6)
    assert s["energy_kwh_m2"] == pytest.approx(3 * 6 * 24.0 / area, rel=1e-6)
    assert s["hvac_includes_shared_panel"] is True
    assert s["water_l_m2"] == pytest.approx(3 * 2.0 * 1440 / area, rel=1e-6)
    assert s["vpd_sigma_kpa"] == pytest.approx(0.05, abs=2e-4)
    assert s["vpd_in_band"] == 1.0 and s["recovery_min"] is None and s["excursions"] == 0
    assert s["downtime"] == pytest.approx(144 / (3 * 1440))
    assert s["alarms_per_zone_month"] == 0.0
    assert s["crop"] == "lettuce" and s["climate_zone"] == "1A" and s["energy_per_gram"] is None
    assert any("energy_per_gram" in n for n in s["notes"])
    # degree days: Erbs normals of Miami for 1 June, and the normalised energy follows
    from twin.weather.normals import station_normals

    n = station_normals("FL-miami")
    dd = fb.normal_degree_days((n.t_max_c + n.t_min_c) / 2, start_s=T0, end_s=T0 + 86_400)
    assert s["cdd"] == pytest.approx(dd["cdd"]) and s["cdd"] > 5 and s["hdd"] < 0.5
    assert s["hvac_kwh_m2_per_1000dd"] == pytest.approx(s["hvac_kwh_m2"] / (dd["hdd"] + dd["cdd"]) * 1000)
    # cost: every minute's 6 kWh/60 at the tariff's local price, an independent loop, plus water
    from zoneinfo import ZoneInfo

    tariff = world["fleet"].entry("demo-fl-lettuce").facility.tariff
    tz = ZoneInfo("America/New_York")
    cost = 0.0
    for i in range(1440):
        lt = datetime.fromtimestamp(T0 + 60 * i, tz=tz)
        cost += 6.0 / 60 * tariff.price_usd_kwh(hour=lt.hour, weekday=lt.weekday() < 5, month=lt.month)
    cost = 3 * cost + 3 * 2.0 * 1440 / 1000 * tariff.water_usd_m3
    assert s["energy_cost_usd_m2"] == pytest.approx(cost / area, rel=1e-6)
    z = {x["zone"]: x for x in s["zone_kpis"]}
    assert z["grow-02"]["minutes_with_data"] == 1440 - 144 and z["grow-01"]["downtime"] == 0.0


def test_nevada_kpis_recovery_alarms_and_the_shared_clamp_split(client):
    s = _site(client.get("/api/v1/sites/kpis", params=DAY1).json(), "demo-nv-flower")
    assert s["vpd_sigma_kpa"] == pytest.approx(math.sqrt((0.09 + 2 * 0.0025) / 3 - 0.01), abs=5e-4)
    assert s["vpd_in_band"] == pytest.approx(2 / 3, abs=1e-3)
    assert s["recovery_min"] == 20.0 and s["excursions"] == 2 * 24
    assert s["alarms"] == 1 and s["alarms_per_zone_month"] == pytest.approx(1 / (2 / 30))
    # 8 clamps per zone: lights x2, cooling x2, dehum x2, fans, pump -> 5 HVAC clamps of 1 kW
    assert s["hvac_kwh_m2"] == pytest.approx(2 * 5 * 24.0 / 500.0, rel=1e-6)
    z = _site(client.get("/api/v1/sites/kpis", params=DAY1).json(), "demo-oh-vertical")
    # OH propagation: the 4th clamp is a shared sub-panel (dehum, humidifier, fans, pump), counted as HVAC
    assert z["hvac_includes_shared_panel"] is True


def test_a_half_year_window_is_read_from_the_hourly_rollups(client):
    """Over 92 days the KPIs come from rollup_1h: energy, water and downtime are the same sums on
    whole hours (the two stored days, the rest filled with the observed mean power), the VPD
    statistics are those of hourly means, and the recovery rule (minutes) is not applied."""
    days = 184  # 2025-03-01 .. 2025-09-01
    half = {"start": "2025-03-01T00:20:00Z", "end": "2025-09-01T00:00:00Z"}
    r = client.get("/api/v1/sites/kpis", params=half)
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["resolution"] == "1h" and doc["minutes"] == days * 1440
    assert doc["start"] == "2025-03-01T00:00:00Z" and doc["end"] == "2025-09-01T00:00:00Z"
    assert any("hourly rollups" in n for n in doc["notes"]) and any("widened to whole hours" in n for n in doc["notes"])
    fl = _site(doc, "demo-fl-lettuce")
    area = 3 * 186.0
    # every clamp reads 1 kW whenever it reads: 1 kW over the whole window (the fill), by hand
    assert fl["energy_kwh_m2"] == pytest.approx(3 * 6 * 24.0 * days / area, rel=1e-6)
    assert fl["water_l_m2"] == pytest.approx(3 * 2.0 * 1440 * days / area, rel=1e-6)
    # grow-02 misses 01:40-04:04 of day 1: hours 02 and 03 hold no sample at all
    assert fl["downtime"] == pytest.approx(1 - (3 * 48 - 2) * 60 / (3 * days * 1440))
    # FL's error alternates +-0.05 kPa minute by minute: hourly means are on target
    assert fl["vpd_sigma_kpa"] < 0.01 and fl["vpd_in_band"] == 1.0
    assert fl["recovery_min"] is None and fl["excursions"] is None
    assert any(n.startswith("recovery_min: needs minute data") for n in fl["notes"])
    nv = _site(doc, "demo-nv-flower")
    # 20 min at +0.3 and 40 min at +-0.05 make every hourly mean +0.1 kPa: constant, in the band
    assert nv["vpd_sigma_kpa"] < 0.01 and nv["vpd_in_band"] == 1.0
    assert nv["alarms"] == 1 and nv["alarms_per_zone_month"] == pytest.approx(1 / (2 * days / 30))
    rk = client.get("/api/v1/sites/ranking", params=half)
    assert rk.status_code == 200 and rk.json()["resolution"] == "1h"
    assert {row["facility_id"] for row in rk.json()["ranking"]} >= {"demo-fl-lettuce", "demo-nv-flower"}


def test_ranking_says_nevada_is_behind_on_vpd_against_its_indoor_peers(client):
    r = client.get("/api/v1/sites/ranking", params=DAY1)
    assert r.status_code == 200, r.text
    rows = {x["facility_id"]: x for x in r.json()["ranking"]}
    nv = rows["demo-nv-flower"]
    # 3B / indoor / cannabis and indoor / cannabis have no other member: fall back to facility type
    assert nv["peer_group"]["level"] == "facility type"
    assert sorted(nv["peer_group"]["peers"]) == ["demo-fl-lettuce", "demo-oh-vertical"]
    assert nv["behind_on"][:1] == ["vpd_sigma_kpa"] or "vpd_sigma_kpa" in nv["behind_on"]
    (why,) = [x for x in nv["reasons"] if "VPD σ" in x]
    assert "demo-fl-lettuce" in why and "demo-oh-vertical" in why and "peer median 0.075" in why
    # σ 0.147 against the median of 0.05 and 0.1: (0.1472 - 0.075)/0.075 = 96 % above
    comp = {c["kpi"]: c for c in nv["comparisons"]}
    assert comp["vpd_sigma_kpa"]["gap"] == pytest.approx((0.14720 - 0.075) / 0.075, abs=0.01)
    assert "vpd_in_band" in nv["behind_on"] and "recovery_min" not in nv["behind_on"]
    assert rows["demo-mi-greenhouse"]["peer_group"]["level"] == "whole fleet"
    (alarm,) = [x for x in nv["reasons"] if "alarms" in x]
    assert alarm.startswith("demo-nv-flower: alarms 15 per zone-month is above its peer median 0 (2 peers")
    # Ohio and Florida are each other's only peers (indoor lettuce; a vertical farm is an indoor room):
    # Ohio's June has few degree days, so its normalised HVAC energy is behind Florida's
    oh = rows["demo-oh-vertical"]
    assert oh["peer_group"] == {"level": "facility type and crop", "key": ["indoor", "lettuce"],
                                "peers": ["demo-fl-lettuce"]}
    assert oh["behind_on"][0] == "hvac_kwh_m2_per_1000dd" and oh["reasons"][0].startswith(
        "demo-oh-vertical: HVAC energy ")
    assert [r["rank"] for r in sorted(rows.values(), key=lambda r: r["score"])] == [1, 2, 3, 4]
    assert rows["demo-mi-greenhouse"]["rank"] < nv["rank"]


# ------------------------------------------------------------------------------- validation


@pytest.mark.parametrize(("params", "status", "words"), [
    ({"start": "2025-06-02T00:00:00Z", "end": "2025-06-01T00:00:00Z"}, 422, "expected end after start"),
    ({"start": "2025-06-01T00:00:30Z", "end": "2025-06-02T00:00:00Z"}, 422, "whole minutes"),
    ({"start": "2015-01-01T00:00:00Z", "end": "2025-06-02T00:00:00Z"}, 422, "at most 3660 days"),
    ({**DAY1, "facility": "atlantis"}, 404, "found 'atlantis'"),
    ({"start": "yesterday", "end": "2025-06-02T00:00:00Z"}, 422, "start"),
])
def test_kpi_window_and_facility_errors(client, params, status, words):
    r = client.get("/api/v1/sites/kpis", params=params)
    assert r.status_code == status, r.text
    assert words in json.dumps(r.json())


def test_ranking_rejects_a_reversed_window(client):
    r = client.get("/api/v1/sites/ranking", params={"start": DAY1["end"], "end": DAY1["start"]})
    assert r.status_code == 422 and r.json()["error"] == "BadQuery"


# ----------------------------------------------------------------------------------- priors


def test_pid_prior_aggregates_the_tuned_loops_of_the_model(client, world):
    r = client.get("/api/v1/priors/pid", params={"equipment_model": "rtu-10ton-gas"})
    assert r.status_code == 200, r.text
    doc = r.json()
    kp = []
    for fid in ("demo-fl-lettuce", "demo-nv-flower"):
        g = tune_loops(world["fleet"].entry(fid).facility)
        kp += [float(k) for k, ok in zip(g.kp["cool"], g.tuned["cool"], strict=True) if ok]
    cool = doc["loops"]["cool"]
    assert cool["available"] and cool["zones"] == len(kp) == 5
    assert cool["kp"]["median"] == pytest.approx(float(np.median(kp)))
    assert cool["facilities"] == ["demo-fl-lettuce", "demo-nv-flower"]
    assert doc["loops"]["cool"]["kp"]["q25"] <= cool["kp"]["median"] <= cool["kp"]["q75"]
    # cached: a second request gives the same numbers from $CANOPY_HOME/priors
    assert client.get("/api/v1/priors/pid", params={"equipment_model": "rtu-10ton-gas"}).json() == doc
    from backend.config import get_settings

    assert list((get_settings().home_dir / "priors").glob("pid-*.json"))


def test_pid_prior_of_the_sized_humidifiers_and_404s_an_unknown_model(client):
    # the humidifiers sized to the design loads (docs/facility-spec.md, "Sizing") pass the relay
    # experiment in some zones; a model none of whose loops passed is refused with the reason
    # (fleet.priors.aggregate_pid, tests/fleet/test_benchmark.py)
    hum = client.get("/api/v1/priors/pid", params={"equipment_model": "humidifier-ultrasonic-5kg"}).json()
    h = hum["loops"]["hum"]
    assert h["available"] is True and h["zones"] >= 1 and h["kp"]["min"] <= h["kp"]["median"] <= h["kp"]["max"]
    r = client.get("/api/v1/priors/pid", params={"equipment_model": "warp-core"})
    assert r.status_code == 404 and "rtu-10ton-gas" in r.json()["detail"]
    assert client.get("/api/v1/priors/pid", params={"equipment_model": " "}).status_code == 422
    assert client.get("/api/v1/priors/pid").status_code == 422


def test_vpd_prior_takes_the_best_lettuce_seedling_day(client):
    r = client.get("/api/v1/priors/vpd", params={"crop": "lettuce", "stage": "seedling"})
    assert r.status_code == 200, r.text
    doc = r.json()
    # candidates: OH propagation (σ 0.1), FL grow-01, grow-02 (gap: 90 % covered), grow-03 (σ 0.05)
    assert doc["available"] and doc["candidates"] == 4 and doc["selected"] == 1
    (best,) = doc["days"]
    assert best["facility_id"] == "demo-fl-lettuce" and best["sigma_kpa"] == pytest.approx(0.05, abs=2e-4)
    # ±a alternating around the target: each hour's median VPD is the target
    prof, tgt = np.array(doc["hour_of_day_vpd_kpa"]), np.array(doc["hour_of_day_target_kpa"])
    assert np.allclose(prof, tgt, atol=2e-3) and set(np.round(tgt, 3)) == {0.5, 0.7}


def test_vpd_prior_errors_and_a_stage_without_data(client):
    r = client.get("/api/v1/priors/vpd", params={"crop": "kale", "stage": "seedling"})
    assert r.status_code == 404 and "lettuce" in r.json()["detail"]
    r = client.get("/api/v1/priors/vpd", params={"crop": "lettuce", "stage": "bolting"})
    assert r.status_code == 404 and "grow-out" in r.json()["detail"]
    doc = client.get("/api/v1/priors/vpd", params={"crop": "cannabis", "stage": "flush"}).json()
    assert doc["available"] is False and "flush" in doc["reason"]


def test_seasonal_prior_of_3b(client):
    r = client.get("/api/v1/priors/seasonal", params={"climate_zone": "3B"})
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["stations"] == ["NV-las-vegas"] and doc["facilities"] == ["demo-nv-flower"]
    june = doc["months"][5]
    assert june["hvac_kwh_m2_day"] == pytest.approx(5 * 24 / 1000 * 1000 / 250.0, rel=1e-6)
    assert june["cdd"] > 300 and june["outdoor_t_c"] > 25
    assert doc["months_without_data"] == [1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12]
    assert doc["months"][0]["hvac_kwh_m2_day"] is None and doc["months"][0]["hdd"] > 100
    r = client.get("/api/v1/priors/seasonal", params={"climate_zone": "7"})
    assert r.status_code == 404 and "3B" in r.json()["detail"]
    assert client.get("/api/v1/priors/seasonal", params={"climate_zone": "tropical"}).status_code == 422


# -------------------------------------------------------------------------------------- CLI


def test_cli_kpis_and_rank(world, db_url, monkeypatch):
    from backend.cli_sites import app
    from backend.config import get_settings

    monkeypatch.setenv("DATABASE_URL", db_url)
    monkeypatch.setenv("CANOPY_ARCHIVE_DIR", str(world["store"].root))
    get_settings.cache_clear()
    runner = CliRunner()
    try:
        r = runner.invoke(app, ["kpis", "--from", DAY1["start"], "--to", DAY1["end"], "--facility", "demo-fl-lettuce",
                                "--json"])
        assert r.exit_code == 0, r.output
        (s,) = json.loads(r.output)["sites"]
        assert s["hvac_kwh_m2"] == pytest.approx(3 * 5 * 24.0 / 558.0, rel=1e-6)  # as in the API test above
        r = runner.invoke(app, ["rank", "--from", DAY1["start"], "--to", DAY1["end"]])
        assert r.exit_code == 0, r.output
        assert "demo-nv-flower: VPD σ" in r.output
        r = runner.invoke(app, ["kpis", "--from", DAY1["end"], "--to", DAY1["start"]])
        assert r.exit_code == 2 and "expected end after start" in r.output
        r = runner.invoke(app, ["rank", "--from", "noon", "--to", DAY1["end"]])
        assert r.exit_code == 2 and "ISO 8601" in r.output
    finally:
        get_settings.cache_clear()




def test_bench_sites_reports_the_timings_and_sizes(world, db_url, monkeypatch):
    import typer

    from backend.config import get_settings
    from backend.sites_bench import bench

    monkeypatch.setenv("DATABASE_URL", db_url)
    monkeypatch.setenv("CANOPY_ARCHIVE_DIR", str(world["store"].root))
    get_settings.cache_clear()
    app = typer.Typer()
    app.command()(bench)
    try:
        r = CliRunner().invoke(app, ["--from", DAY1["start"], "--to", DAY1["end"], "--json"])
    finally:
        get_settings.cache_clear()
    assert r.exit_code == 0, r.output
    fig = json.loads(r.output)
    assert (fig["facilities"], fig["zones"], fig["zone_minutes"], fig["ranked"]) == (4, 11, 11 * 1440, 4)
    assert all(fig[f"{k}_wall_s"] > 0 for k in ("kpis", "ranking", "pid_prior", "vpd_prior", "seasonal_prior"))


def test_a_facility_without_stored_spec_or_data_says_what_is_missing(client, engine, register_facility):
    # last in the module: it adds a fifth facility to the catalogue (no files, no spec, no samples)
    register_facility(engine, "bare", {"room": 2})
    s = _site(client.get("/api/v1/sites/kpis", params={**DAY1, "facility": "bare"}).json(), "bare")
    assert s["downtime"] == 1.0 and s["hvac_kwh_m2"] is None and s["vpd_sigma_kpa"] is None
    assert s["energy_cost_usd_m2"] is None and s["hdd"] is None and s["crop"] is None
    assert any("carries the spec it was registered from" in n for n in s["notes"])
    assert any("no weather station" in n for n in s["notes"])
    r = client.get("/api/v1/sites/ranking", params=DAY1).json()
    assert r["facilities_without_data"] == ["bare"] and "bare" not in {x["facility_id"] for x in r["ranking"]}
