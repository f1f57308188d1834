"""Calibrating a greenhouse compartment imported from a climate computer's legacy CSV export.

End to end through the CLI (``canopy facility register``, ``canopy ingest --csv``, ``canopy
calibrate run``) on a truth-known export: compartment 1 of the Venlo glass greenhouse simulated by
the zone physics with scaled air -> cover convection (the glazing is the compartment's cover
node: ``cover_h_in_scale`` x1.3, in place of a room's envelope UA), capacitance, infiltration
and pipe conductance (:mod:`twin.calibration.greenhouse_case`), sampled every 10 minutes and
written in the messy legacy format (decimal commas, local time, a preamble, cp1252, a sentinel, an all-zero dropout
row, a 3-hour logger gap) **without the lamp column** (the compartment has lamps) and without any
CO2 dosing channel (it has a CO2 tank).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from twin.calibration.greenhouse_case import MAP_TOML, one_compartment_spec, simulate_compartment, write_export

FID = "gh-compartment"
START_S = 1759708800.0  # 2025-10-06T00:00:00Z (no DST change in the window)
TRAIN_DAYS, HELDOUT_DAYS = 7, 3


@pytest.fixture(scope="module")
def case(new_database, tmp_path_factory):
    from backend.db import migrate
    from backend.db.engine import make_engine
    from twin.spec.load import load_facility

    url = new_database()
    engine = make_engine(url)
    migrate.upgrade(engine)
    engine.dispose()
    d = tmp_path_factory.mktemp("gh-legacy")
    spec = d / "gh-compartment.toml"
    spec.write_bytes(one_compartment_spec(FID))
    fac = load_facility(spec)
    run = simulate_compartment(fac, start_s=START_S, days=TRAIN_DAYS + HELDOUT_DAYS)
    export = write_export(run, d / "export-2025-10.csv")
    short = write_export({k: (v[:60] if isinstance(v, np.ndarray) else v) for k, v in run.items()},
                         d / "short.csv", gap=None, dropout_row=None, sentinel_row=None)
    (d / "map.toml").write_text(MAP_TOML, encoding="utf-8")
    return {"url": url, "dir": d, "spec": spec, "run": run, "export": export, "short": short}


def _cli(case, monkeypatch, args, archive="archive"):
    from backend.cli import app
    from backend.config import get_settings

    monkeypatch.setenv("DATABASE_URL", case["url"])
    monkeypatch.setenv("CANOPY_ARCHIVE_DIR", str(case["dir"] / archive))
    monkeypatch.delenv("CANOPY_ARCHIVE_URL", raising=False)
    get_settings.cache_clear()
    runner = CliRunner(mix_stderr=False) if "mix_stderr" in CliRunner.__init__.__code__.co_varnames else CliRunner()
    try:
        return runner.invoke(app, args)
    finally:
        get_settings.cache_clear()


def test_export_is_messy_and_lacks_the_lamp_channel(case):
    raw = case["export"].read_bytes()
    text = raw.decode("cp1252")
    assert text.startswith("Export klimaatcomputer") and "Belichting" not in text
    assert "-214748000" in text and ";0;0;0;0;0;0;0;0" in text and "," in text.splitlines()[3]
    assert len(text.splitlines()) == 2 + 1440 - 18  # preamble, header, 10 days of rows less the 3 h gap


@pytest.mark.slow
def test_import_then_calibrate_names_the_unidentified_and_recovers_the_rest(case, monkeypatch):
    r = _cli(case, monkeypatch, ["facility", "register", str(case["spec"])])
    assert r.exit_code == 0, r.output
    r = _cli(case, monkeypatch, ["ingest", "--csv", str(case["export"]), "--facility", FID,
                                 "--map", str(case["dir"] / "map.toml")])
    assert r.exit_code == 0, r.output
    assert "recorded channels (values / missing)" in r.stdout
    assert "compartment-1/pipe_t_c: 1421 / 1" in r.stdout  # 1440 rows - 18 gap = 1422, 1 all-zero dropout row
    r = _cli(case, monkeypatch, ["calibrate", "run", "--facility", FID, "--spec", str(case["spec"]),
                                 "--heldout-days", str(HELDOUT_DAYS), "--json"])
    assert r.exit_code == 0, r.output
    cal = json.loads(r.stdout)
    rep = cal["report"]
    assert rep["replay"].startswith("open loop") and rep["sample_period_s"] == 600
    # the lamps and the CO2 tank have no channel: named, with the parameter and the channel
    why = {u["param"]: u["why"] for u in cal["unidentified"]}
    assert "light_power_w[compartment-1]" in why and "'light_frac'" in why["light_power_w[compartment-1]"]
    assert {m["channel"] for m in rep["missing_actuators"]} == {"light_frac", "co2_frac"}
    assert [c["channel"] for c in rep["dropped_channels"]] == ["co2_ppm[compartment-1]"]
    assert "light_power_w" not in cal["params"]  # held at the spec value, not fitted
    # every parameter reported identified is closer to the truth than the (perturbed) spec start
    truth = case["run"]["truth"]
    identified = [p for p in rep["fitted"] if p not in why]
    # the glazed compartment's heat loss is fitted on the cover path, not as envelope UA
    assert truth["cover_h_in_scale"] == [pytest.approx(1.3)]
    assert {"cover_h_in_scale[compartment-1]", "heat_cap_w[compartment-1]"} <= set(identified), why
    assert "ua_envelope_w_k" not in cal["params"] and "screen_ua_reduction" not in cal["params"]
    assert "screen_air_exchange[compartment-1]" in rep["fitted"]
    for label in identified:
        name = label.split("[")[0]
        spec, fit = rep["spec"][name][0], cal["params"][name][0]
        true = truth.get(name, [spec])[0]
        if name in truth:  # perturbed: closer than the start, at least half of its error removed
            assert abs(fit - true) < 0.5 * abs(spec - true), (label, spec, fit, true)
        # and the reported uncertainty is honest: the truth lies within 2 posterior sd (ln p)
        assert abs(np.log(fit / true)) < 2 * rep["rel_sd"][label], (label, fit, true, rep["rel_sd"][label])
    # held-out days: the fitted twin beats the spec twin on air T
    held, held_spec = cal["errors"]["heldout"], cal["errors"]["heldout_spec"]
    assert held["air_t_c"]["n"] > 400 and held["air_t_c"]["rmse"] < 0.5 < held_spec["air_t_c"]["rmse"]
    # the human-readable run prints the same per-parameter verdicts
    r = _cli(case, monkeypatch, ["calibrate", "show", str(cal["id"])])
    assert r.exit_code == 0, r.output
    assert "not identified: light_power_w[compartment-1]" in r.stdout


def test_too_little_data_is_a_clear_error(case, monkeypatch):
    from backend.db.engine import make_engine
    from sqlalchemy import text

    fid = FID + "-short"
    spec = case["dir"] / "short.toml"
    spec.write_bytes(one_compartment_spec(fid))
    assert _cli(case, monkeypatch, ["facility", "register", str(spec)], "archive-short").exit_code == 0
    r = _cli(case, monkeypatch, ["ingest", "--csv", str(case["short"]), "--facility", fid,
                                 "--map", str(case["dir"] / "map.toml")], "archive-short")
    assert r.exit_code == 0, r.output
    r = _cli(case, monkeypatch, ["calibrate", "run", "--facility", fid, "--spec", str(spec), "--heldout-days", "0.1"],
             "archive-short")
    assert r.exit_code == 2
    out = " ".join((r.stdout + (r.stderr if hasattr(r, "stderr") else "")).split())
    assert "too few samples" in out and "expected at least 96" in out and "import a longer export" in out, out
    eng = make_engine(case["url"])
    with eng.connect() as c:
        assert c.execute(text("SELECT count(*) FROM calibrations WHERE facility_id = :f"), {"f": fid}).scalar() == 0
    eng.dispose()
    # the wrong spec file is refused by name
    r = _cli(case, monkeypatch, ["calibrate", "run", "--facility", fid, "--spec", str(case["spec"])], "archive-short")
    assert r.exit_code == 2 and "is not the file facility" in " ".join((r.stdout + getattr(r, "stderr", "")).split())


def _catalogue():
    from backend.ingest.legacy.mapping import Catalogue, CatPoint, CatZone

    pts = (CatPoint("air_t_1", "air_t", "degC", "x", 0), CatPoint("air_rh_1", "air_rh", "%", "x", 1),
           CatPoint("co2_1", "co2", "ppm", "x", 2))
    return Catalogue(FID, "America/Detroit", {"compartment-1": CatZone(1, "compartment-1", "Compartment 1", pts)})


@pytest.mark.parametrize("table, message", [
    ('[records."Buitentemp [°C]"]\nzone = "compartment-1"\nchannel = "outdoor_t_c"',
     r"records\.\"Buitentemp \[°C\]\"\.channel: expected one of .*\(a site channel: leave zone out\), "
     r"found 'outdoor_t_c'"),
    ('[records."Afd 1 Raamstand [%]"]\nchannel = "vent_open"',
     r"\.channel: expected one of \['outdoor_rh_pct', .*\] \(a zone channel: set zone\), found 'vent_open'"),
    ('[records."Afd 1 Raamstand [%]"]\nzone = "kas-9"\nchannel = "vent_open"',
     r"\.zone: expected a zone of facility 'gh-compartment' \(\['compartment-1'\]\) or no zone"),
    ('[records."Afd 1 Raamstand [%]"]\nzone = "compartment-1"\nchannel = "vent_open"\nscale = 0',
     r"\.scale: expected a finite number other than 0, found 0"),
    ('[records."Afd 1 Kasluchttemp [°C]"]\nchannel = "outdoor_t_c"', r"is mapped twice"),
    ('[records."Buitentemp [°C]"]\nchannel = "outdoor_t_c"\n[records."Afd 1 Buistemp [°C]"]\nchannel = "outdoor_t_c"',
     r"channel site/outdoor_t_c is already fed by column 'Buitentemp \[°C\]'"),
    ('[records."Afd 1 Raamstand [%]"]\nzone = "compartment-1"\nchannel = "vent_open"\nunit = "%"',
     r"\.unit: unknown key; expected one of \['channel', 'offset', 'scale', 'zone'\]"),
])
def test_record_tables_are_checked_by_name(tmp_path, table, message):
    from backend.ingest.legacy import MappingError
    from backend.ingest.legacy.mapping import load_mapping

    head = MAP_TOML.split("[records.")[0]
    p = tmp_path / "map.toml"
    p.write_text(head + table + "\n", encoding="utf-8")
    with pytest.raises(MappingError, match=message):
        load_mapping(p, _catalogue())


def test_suggested_records_uncommented_are_a_valid_mapping(case, tmp_path):
    import tomllib

    from backend.ingest.legacy.mapping import load_mapping, suggest_map

    text = suggest_map([case["export"]], _catalogue())
    block = text.split("uncomment the ones to keep:\n")[1].split("\n# Columns of the other")[0]
    assert '# [records."Afd 1 Buistemp [°C]"]\n# zone = "compartment-1"\n# channel = "pipe_t_c"' in block
    assert '# [records."Afd 1 Raamstand [%]"]\n# zone = "compartment-1"\n# channel = "vent_open"\n# scale = 0.01' in block
    assert '# [records."Straling buiten [W/m²]"]\n# channel = "solar_w_m2"' in block
    lines = text.split("uncomment the ones to keep:\n")[0].splitlines()
    p = tmp_path / "m.toml"
    p.write_text("\n".join(lines + [ln[2:] for ln in block.splitlines()]) + "\n", encoding="utf-8")
    m = load_mapping(p, _catalogue())
    assert {(r.zone, r.channel, r.scale) for r in m.records} == {
        ("compartment-1", "vent_open", 0.01), ("compartment-1", "screen_pos", 0.01),
        ("compartment-1", "pipe_t_c", 1.0), (None, "outdoor_t_c", 1.0), (None, "solar_w_m2", 1.0)}
    assert tomllib.loads(p.read_text(encoding="utf-8"))["columns"]["Afd 1 RV [%]"]["point"] == "air_rh_1"
