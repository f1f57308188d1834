"""backend.whatif, its API and CLI: stored what-if runs of a registered small indoor facility."""

from __future__ import annotations

import json

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from backend.api.app import create_app
from backend.catalog import register_file
from backend.db.models_twin import Calibration, WhatIfRun
from backend.errors import NotFound
from backend.whatif import BadWhatIf, get_whatif, heldout_rmse, launch_whatif
from twin.spec import load_facility
from twin.spec.load import DATA_DIR

FAC = "small-indoor-farm"
START_NS = 1_751_328_000 * 10**9


@pytest.fixture
def registered(committed_engine):
    with Session(committed_engine) as s:
        register_file(s, DATA_DIR / f"{FAC}.toml")
        s.commit()
    return committed_engine


def _proposal(dv: float = 0.2) -> dict:
    cur = load_facility(DATA_DIR / f"{FAC}.toml").recipes["lettuce-butterhead"]
    d = cur.model_dump(mode="json", by_alias=True)
    for st in d["stages"]:
        st["vpd_day_kpa"] = round(st["vpd_day_kpa"] + dv, 3)
    return d


def _count(engine) -> int:
    with engine.connect() as c:
        return c.execute(sa.select(sa.func.count()).select_from(WhatIfRun)).scalar_one()


@pytest.mark.slow
def test_launch_stores_a_done_run_with_its_inputs(registered):
    run = launch_whatif(registered, FAC, _proposal(), days=0.25, seed=3, start_ns=START_NS, created_by="tester",
                        calibration="latest")
    assert run.status == "done" and run.progress == 1.0 and run.error is None and run.finished_at is not None
    assert run.calibration_id is None  # no calibration stored: the spec twin
    assert run.twin_version and run.horizon_days == 0.25 and run.seed == 3
    inp = run.inputs
    for k in ("spec_sha256", "current_recipe_sha256", "proposed_recipe_sha256", "weather_sha256"):
        assert isinstance(inp[k], str) and len(inp[k]) == 64, k
    assert inp["current_recipe_sha256"] != inp["proposed_recipe_sha256"]
    r = run.result
    assert r["metrics"]["vpd_mean_kpa"]["diff"]["value"] > 0 and r["metrics"]["rh_mean_pct"]["diff"]["value"] < 0
    assert r["weather_sha256"] == inp["weather_sha256"]
    with Session(registered) as s:
        again = get_whatif(s, run.id)
        assert again.result == r
    # a re-run with the same inputs is identical, input hashes included
    rerun = launch_whatif(registered, FAC, _proposal(), days=0.25, seed=3, start_ns=START_NS, created_by="tester")
    assert rerun.id != run.id and rerun.inputs == inp
    strip = lambda d: {k: v for k, v in d.items() if k != "wall_s"}  # noqa: E731
    assert strip(rerun.result) == strip(r)
    # ... the stored series too: the same bytes under the same archive key
    assert len(r["series"]["sha256"]) == 64 and rerun.result["series"]["sha256"] == r["series"]["sha256"]


def test_calibration_parameters_are_used_and_a_bad_one_fails_the_run(registered):
    spec = load_facility(DATA_DIR / f"{FAC}.toml")
    n = len(spec.zones)
    with Session(registered) as s:
        good = Calibration(facility_id=FAC, version=1, train_start_ns=0, train_end_ns=10, code_version="t",
                           params={"ua_envelope_w_k": [150.0] * n},
                           ensemble=[{"ua_envelope_w_k": [100.0] * n}, {"ua_envelope_w_k": [250.0] * n}],
                           errors={"heldout": {"air_t_c": {"rmse": 0.4}, "rh_pct": {"rmse": 2.5}}})
        bad = Calibration(facility_id=FAC, version=2, train_start_ns=0, train_end_ns=10, code_version="t",
                          params={"ua_envelope_w_k": [150.0] * (n + 1)}, status="retired")
        s.add_all([good, bad])
        s.commit()
        good_id, bad_id = good.id, bad.id
    run = launch_whatif(registered, FAC, _proposal(), days=0.2, seed=0, start_ns=START_NS, created_by="t")
    assert run.status == "done" and run.calibration_id == good_id  # latest *ready* one
    assert run.inputs["calibration_version"] == 1 and len(run.inputs["calibration_sha256"]) == 64
    assert run.result["members"] == 3
    assert run.result["confidence"]["calibration_factor"] == pytest.approx(1 - max(0.4 / 2, 2.5 / 5))
    failed = launch_whatif(registered, FAC, _proposal(), days=0.2, seed=0, start_ns=START_NS, created_by="t",
                           calibration=bad_id)
    assert failed.status == "failed" and failed.result is None
    assert "ua_envelope_w_k" in failed.error and f"{n} per-zone values" in failed.error


def test_bad_requests_store_nothing(registered):
    before = _count(registered)
    with pytest.raises(BadWhatIf, match=r"days: expected within \(0, 365\], found 0"):
        launch_whatif(registered, FAC, _proposal(), days=0, created_by="t")
    with pytest.raises(BadWhatIf, match=r"days: .*found 400"):
        launch_whatif(registered, FAC, _proposal(), days=400, created_by="t")
    bad = _proposal()
    bad["stages"][0]["vpd_day_kpa"] = 9.0
    with pytest.raises(BadWhatIf, match=r"proposed.stages.0.vpd_day_kpa"):
        launch_whatif(registered, FAC, bad, days=1, created_by="t")
    with pytest.raises(BadWhatIf, match=r"proposed.crop"):
        launch_whatif(registered, FAC, {**_proposal(), "id": "basil-x", "crop": "basil"}, days=1, created_by="t")
    with pytest.raises(BadWhatIf, match=r"zones: .*'nope'"):
        launch_whatif(registered, FAC, _proposal(), days=1, created_by="t", zones=["nope"])
    with pytest.raises(BadWhatIf, match=r"calibration: expected the id of a calibration"):
        launch_whatif(registered, FAC, _proposal(), days=1, created_by="t", calibration=123456)
    with pytest.raises(NotFound, match="'no-such-farm'"):
        launch_whatif(registered, "no-such-farm", _proposal(), days=1, created_by="t")
    assert _count(registered) == before


def _token(engine, name: str, roles) -> dict:
    from backend import auth

    with Session(engine) as s:
        auth.add_user(s, name, "correct horse battery", roles)
        tok = auth.make_token(s, name, "t")
        s.commit()
    return {"Authorization": f"Bearer {tok}"}


def test_api_round_trip(registered):
    ana = _token(registered, "ana-whatif", [("agronomist", FAC)])
    fm = _token(registered, "fm-whatif", [("fleet_manager", None)])
    with TestClient(create_app(registered)) as c:
        body = {"proposed": _proposal(), "days": 0.2, "seed": 1, "start_ns": START_NS}
        assert c.post(f"/api/v1/facilities/{FAC}/whatif", json=body).status_code == 401
        refused = c.post(f"/api/v1/facilities/{FAC}/whatif", json=body, headers=fm)
        assert refused.status_code == 403 and "role agronomist required" in refused.json()["detail"]
        c.headers.update(ana)
        r = c.post(f"/api/v1/facilities/{FAC}/whatif", json=body)
        assert r.status_code == 202, r.text
        run_id = r.json()["id"]
        assert r.headers["location"] == f"/api/v1/whatif/{run_id}"
        got = c.get(f"/api/v1/whatif/{run_id}")  # the background task has run by now
        assert got.status_code == 200
        body = got.json()
        assert body["status"] == "done" and body["progress"] == 1.0
        assert body["created_by"] == "ana-whatif"
        assert c.get(f"/api/v1/whatif/{run_id}", headers=fm).status_code == 200  # any role may read
        assert body["result"]["metrics"]["rh_mean_pct"]["diff"]["value"] < 0
        bad = c.post(f"/api/v1/facilities/{FAC}/whatif", json={"proposed": _proposal(), "days": -1})
        assert bad.status_code == 422 and "days" in bad.json()["detail"]
        nope = c.post("/api/v1/facilities/nope/whatif", json={"proposed": _proposal(), "days": 1})
        assert nope.status_code == 403  # outside the agronomist's scope: existence is not revealed
        admin = _token(registered, "admin-whatif", [("admin", None)])
        assert c.post("/api/v1/facilities/nope/whatif", json={"proposed": _proposal(), "days": 1},
                      headers=admin).status_code == 404
        assert c.get("/api/v1/whatif/987654321").status_code == 404


def test_cli_run_and_show(registered, db_url, monkeypatch, tmp_path):
    from backend.cli_whatif import app
    from backend.config import get_settings

    path = tmp_path / "proposed.json"
    path.write_text(json.dumps(_proposal()))
    monkeypatch.setenv("DATABASE_URL", db_url)
    get_settings.cache_clear()
    try:
        runner = CliRunner()
        res = runner.invoke(app, ["run", "--facility", FAC, "--proposed", str(path), "--days", "0.2", "--json"])
        assert res.exit_code == 0, res.output
        row = json.loads(res.stdout.strip().splitlines()[-1])
        assert row["status"] == "done"
        shown = runner.invoke(app, ["show", str(row["id"])])
        assert shown.exit_code == 0, shown.output
        assert "rh_mean_pct" in shown.stdout and "confidence" in shown.stdout and "L3 guardrails" in shown.stdout
        assert f"3D view: canopy view --facility {FAC} --whatif {row['id']}" in shown.stdout
        assert row["result"]["series"]["key"] in shown.stdout
        bad = runner.invoke(app, ["run", "--facility", FAC, "--proposed", str(path), "--days", "0"])
        assert bad.exit_code == 2 and "days" in bad.output
        assert runner.invoke(app, ["show", "999999"]).exit_code == 2
    finally:
        get_settings.cache_clear()


def test_heldout_rmse_reads_what_calibration_stores():
    import math

    # the layout twin.calibration.fit.calibrate stores: errors[window][channel] = {rmse, bias, n}
    errs = {"train": {"air_t_c": {"rmse": 9.0}}, "heldout": {"air_t_c": {"rmse": 0.5, "bias": 0.1},
                                                            "rh_pct": {"rmse": 3.0}, "co2_ppm": {"rmse": 40}}}
    assert heldout_rmse(errs) == {"t_air_c": 0.5, "rh_pct": 3.0}  # held-out, never the training figures
    assert heldout_rmse({"heldout": {"air_t_c": {"rmse": math.nan}}}) == {}
    assert heldout_rmse({"air_t_c": {"rmse": 0.2}}) == {} and heldout_rmse(None) == {}
