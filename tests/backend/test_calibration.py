"""backend.calibration: calibrate a facility from its stored telemetry, versioned rows, errors, CLI.

One small simulated facility (1 zone, 0.5 days of 60 s telemetry with perturbed true parameters)
is generated, registered and ingested per module into the session database; the fits use short
windows and one parameter so that the file stays fast."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from backend.calibration import (BadCalibrationRequest, calibrate_facility, get_calibration, latest_calibration,
                                 list_calibrations)
from backend.db.models_twin import Calibration
from backend.errors import NotFound, UnknownFacility

ROOT = Path(__file__).resolve().parents[2]
NS = 1_000_000_000
MIN = 60 * NS
FID = "calib-b"


@pytest.fixture(scope="module")
def stored(new_database, tmp_path_factory):
    """The facility registered and its telemetry ingested, in a database of its own (its June 2025
    rollup partitions would otherwise show in the session database that test_ingest inspects)."""
    from backend.archive import LocalStore
    from backend.db import migrate
    from backend.db.engine import make_engine

    engine = make_engine(new_database())
    migrate.upgrade(engine)
    from backend.catalog import register_spec_toml
    from backend.ingest import ingest_file
    from twin.calibration.truth import generate_truth_known
    from twin.spec.fleet import load_fleet

    d = tmp_path_factory.mktemp("calib-backend")
    tpl = (ROOT / "datasets" / "facilities" / "nevada-desert-40k.toml").as_posix()
    (d / "fleet.toml").write_text(f'name = "t"\nseed = 9\nstart_utc = "2025-06-02T00:00:00Z"\n\n[[facilities]]\n'
                                  f'id = "{FID}"\ntemplate = "{tpl}"\nzones = 1\ncrop = "cannabis"\n')
    entry = load_fleet(d / "fleet.toml").entries[0]
    path, truth = generate_truth_known(entry, days=0.5, out_dir=d / "out")
    store = LocalStore(d / "archive")
    with Session(engine) as s, s.begin():
        register_spec_toml(s, entry.spec_toml, source="test", replace=True)
    ingest_file(path, engine=engine, store=store, source="cli")
    t0 = int(round(entry.start_utc.timestamp())) * NS
    yield engine, store, t0, truth
    engine.dispose()


@pytest.mark.slow
def test_round_trip_versions(stored):
    engine, store, t0, _ = stored
    kw = dict(train_from_ns=t0, train_to_ns=t0 + 6 * 60 * MIN, heldout_days=0.1, params=["cool_cop_rated"],
              store=store, max_nfev=1, spinup_h=1.0)
    first = calibrate_facility(engine, FID, **kw)
    second = calibrate_facility(engine, FID, seed=1, **kw)
    assert (first.version, second.version) == (1, 2)
    with Session(engine) as s:
        latest = latest_calibration(s, FID)
        assert latest is not None and latest.id == second.id and latest.version == 2
        rows = list_calibrations(s, FID)
        assert [r.version for r in rows] == [2, 1]
        got = get_calibration(s, first.id)
        assert list(got.params) == ["cool_cop_rated"] and len(got.params["cool_cop_rated"]) == 1
        assert got.params["cool_cop_rated"][0] > 0
        assert len(got.ensemble) == 16
        held = got.errors["heldout"]
        assert held["air_t_c"]["n"] > 0 and np.isfinite(held["air_t_c"]["rmse"])
        assert got.heldout_start_ns == t0 + 6 * 60 * MIN and got.heldout_end_ns > got.heldout_start_ns
        assert "seed" in got.report["weather"] and got.report["sample_period_s"] == 60
        assert got.code_version and (got.git_commit is None or len(got.git_commit) == 40)
        with pytest.raises(NotFound, match="no calibration with id 999999"):
            get_calibration(s, 999999)
        assert latest_calibration(s, "no-such-site") is None
    with Session(engine) as s, s.begin():
        s.execute(sa.delete(Calibration).where(Calibration.facility_id == FID))


def test_request_errors(stored):
    engine, store, t0, _ = stored
    with pytest.raises(UnknownFacility, match="facility_id: expected a registered facility"):
        calibrate_facility(engine, "no-such-site", train_from_ns=t0, train_to_ns=t0 + 600 * MIN, store=store)
    before = t0 - 10 * 86_400 * NS
    with pytest.raises(BadCalibrationRequest, match="no air T, RH, CO2 or power data"):
        calibrate_facility(engine, FID, train_from_ns=before, train_to_ns=before + 600 * MIN, heldout_days=0,
                           store=store)
    with pytest.raises(BadCalibrationRequest, match="too few samples: 60 recorded minutes"):
        calibrate_facility(engine, FID, train_from_ns=t0 - 60 * MIN * 23, train_to_ns=t0 + 60 * MIN, heldout_days=0,
                           store=store)
    with pytest.raises(BadCalibrationRequest, match="heldout_days: expected a number of days in"):
        calibrate_facility(engine, FID, train_from_ns=t0, train_to_ns=t0 + 600 * MIN, heldout_days=-1, store=store)
    with pytest.raises(BadCalibrationRequest, match="no data in the 1 held-out days"):
        calibrate_facility(engine, FID, train_from_ns=t0, train_to_ns=t0 + 12 * 60 * MIN, heldout_days=1,
                           store=store)
    with pytest.raises(BadCalibrationRequest, match=r"spinup_h: expected hours in \[0, 48\], found 100"):
        calibrate_facility(engine, FID, train_from_ns=t0, train_to_ns=t0 + 600 * MIN, spinup_h=100, store=store)
    with pytest.raises(BadCalibrationRequest, match="minute starts"):
        calibrate_facility(engine, FID, train_from_ns=t0 + 1, train_to_ns=t0 + 600 * MIN, store=store)
    with pytest.raises(BadCalibrationRequest, match="params: unknown parameter 'uaa'"):
        calibrate_facility(engine, FID, train_from_ns=t0, train_to_ns=t0 + 600 * MIN, heldout_days=0,
                           params=["uaa"], store=store)
    with Session(engine) as s:
        assert list_calibrations(s, FID) == []  # nothing stored by a refused request


def test_a_facility_whose_spec_is_neither_shipped_nor_archived_is_refused_by_name(stored):
    """The spec lookup is backend.whatif.registered_spec's: a facility registered from a spec that
    no shipped file has (its hash differs) and no archived telemetry carries cannot be calibrated."""
    from backend.catalog import register_spec_toml

    engine, store, t0, _ = stored
    raw = (ROOT / "datasets" / "facilities" / "nevada-desert-40k.toml").read_text(encoding="utf-8")
    spec = raw.replace('id = "nevada-desert-40k"', 'id = "calib-unarchived"', 1)
    assert spec != raw
    with Session(engine) as s, s.begin():
        register_spec_toml(s, spec.encode(), source="test")
    with pytest.raises(BadCalibrationRequest, match=r"facility 'calib-unarchived': the spec it was registered from "
                       r"\(sha256 [0-9a-f]{64}\) is neither a shipped spec file nor attached to its archived telemetry"):
        calibrate_facility(engine, "calib-unarchived", train_from_ns=t0, train_to_ns=t0 + 600 * MIN, heldout_days=0,
                           store=store)


@pytest.mark.slow
def test_cli_list_show_and_errors(stored, monkeypatch):
    from backend.cli_calibrate import app
    from backend.config import get_settings

    engine, store, t0, _ = stored
    cal = calibrate_facility(engine, FID, train_from_ns=t0, train_to_ns=t0 + 6 * 60 * MIN, heldout_days=0,
                             params=["cool_cop_rated"], store=store, max_nfev=1, spinup_h=1.0)
    monkeypatch.setenv("DATABASE_URL", engine.url.render_as_string(hide_password=False))
    monkeypatch.setenv("CANOPY_ARCHIVE_DIR", str(store.root))
    monkeypatch.delenv("CANOPY_ARCHIVE_URL", raising=False)
    get_settings.cache_clear()
    try:
        runner = CliRunner(mix_stderr=False) if "mix_stderr" in CliRunner.__init__.__code__.co_varnames else CliRunner()
        # run over all stored data (12 h) but the last 0.1 day, progress on stderr
        r = runner.invoke(app, ["run", "--facility", FID, "--heldout-days", "0.1", "--params", "cool_cop_rated",
                                "--max-nfev", "1", "--spinup-h", "1", "--json"])
        assert r.exit_code == 0, r.output
        ran = json.loads(r.stdout)
        assert ran["version"] == 2 and ran["train_start_ns"] == t0 and ran["errors"]["heldout"]["air_t_c"]["n"] > 0
        assert "replay" in r.stderr
        r = runner.invoke(app, ["list", "--facility", FID, "--json"])
        assert r.exit_code == 0, r.output
        rows = json.loads(r.stdout)
        assert [x["version"] for x in rows] == [2, 1] and rows[1]["id"] == cal.id
        r = runner.invoke(app, ["show", str(cal.id), "--json"])
        assert r.exit_code == 0, r.output
        d = json.loads(r.stdout)
        assert d["params"]["cool_cop_rated"] == cal.params["cool_cop_rated"] and len(d["ensemble"]) == 16
        r = runner.invoke(app, ["show", str(cal.id)])
        assert r.exit_code == 0 and "cool_cop_rated" in r.stdout
        r = runner.invoke(app, ["list", "--facility", "no-such-site"])
        assert r.exit_code == 2 and "expected a registered facility" in r.output
        r = runner.invoke(app, ["show", "999999"])
        assert r.exit_code == 2 and "no calibration with id 999999" in r.output
        r = runner.invoke(app, ["run", "--facility", "no-such-site", "--from", "2025-06-02T00:00:00Z",
                                "--to", "2025-06-02T10:00:00Z"])
        assert r.exit_code == 2 and "expected a registered facility" in r.output
        r = runner.invoke(app, ["run", "--facility", FID, "--from", "yesterday", "--to", "2025-06-02T10:00:00Z"])
        assert r.exit_code == 2 and "ISO 8601" in r.output
    finally:
        get_settings.cache_clear()
        with Session(engine) as s, s.begin():
            s.execute(sa.delete(Calibration).where(Calibration.facility_id == FID))
