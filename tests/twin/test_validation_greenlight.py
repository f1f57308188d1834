"""GreenLight validation harness (twin.validation.greenlight): mapping, metrics, weather weeks,
the ported control rules, replay, the bench command's input checks, and (slow) the whole harness."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from twin.errors import SpecError
from twin.physics import ACTION_NAMES
from twin.physics.facility import params_from_facility
from twin.validation.greenlight import compare, mapping, policy, weather
from twin.validation.greenlight.bench import bench, summarise
from twin.validation.greenlight.env import GreenLightUnavailable, ensure_venv
from twin.validation.greenlight.reference import GreenLightRun

A = {n: i for i, n in enumerate(ACTION_NAMES)}


@pytest.mark.parametrize("name", sorted(weather.CASES))
def test_mapping_gives_greenlights_greenhouse(name):
    case = weather.CASES[name]
    fac = mapping.greenlight_facility(case)
    z = fac.zones[0]
    assert z.floor_area_m2 == 4e4 and z.envelope.glazing_area_m2 == 4.84e4
    assert fac.location.latitude_deg == case.latitude_deg and fac.location.time_zone == case.time_zone
    p = params_from_facility(fac).params.as_dict()
    # GreenLight's capacities: pBoil 1.2e7 W, aRoof 4676 m2, thetaLampMax 200/3 W/m2, phiExtCo2 2.056e5 mg/s
    assert p["heat_cap_w"][0] == pytest.approx(1.2e7)
    assert p["vent_area_m2"][0] == pytest.approx(4676.0)
    assert p["light_power_w"][0] == pytest.approx(200.0 / 3.0 * 4e4)
    assert p["light_efficacy_umol_j"][0] == pytest.approx(0.55 * 5.4, rel=1e-3)
    assert p["co2_cap_kg_s"][0] == pytest.approx(0.2056)
    assert p["vent_cd"][0] == pytest.approx(0.75) and p["vent_cw"][0] == pytest.approx(0.09)
    # every mapped row appears in the documented table
    table = mapping.mapping_table()
    assert all(f"`{r.field}`" in table for r in mapping.MAPPING)


def test_mapping_takes_greenlights_lai():
    fac = mapping.greenlight_facility(weather.CASES["maritime"], lai_points=[(0.0, 0.2), (8.0, 0.6)])
    assert fac.zones[0].crop.lai_points[-1] == (8.0, 0.6)


def test_metrics_on_hand_made_arrays():
    a = np.array([1.0, 2.0, 3.0, 4.0])
    b = np.array([2.0, 2.0, 5.0, 4.0])
    assert compare.rmse(a, b) == pytest.approx(math.sqrt((1 + 0 + 4 + 0) / 4))
    assert compare.bias(a, b) == pytest.approx(-0.75)
    assert compare.rmse(np.array([1.0, np.nan]), np.array([1.5, 3.0])) == pytest.approx(0.5)
    assert compare.error_pct(110.0, 100.0) == pytest.approx(10.0)
    assert compare.error_pct(90.0, 100.0) == pytest.approx(-10.0)
    assert compare.error_pct(1.0, 0.0) is None
    with pytest.raises(SpecError, match="equal shapes"):
        compare.rmse(a, b[:3])
    # a ramp v = t: hourly means are the window mid-points, the integral t^2/2
    t = np.array([0.0, 7200.0])
    assert compare.window_means(t, t, 0.0, 2) == pytest.approx([1800.0, 5400.0])
    assert compare.integral(t, t, 0.0, 3600.0) == pytest.approx(3600.0 ** 2 / 2)


def test_summary_takes_the_worst_case():
    def row(mode, t_rmse, heat_err):
        return {"mode": mode, "air_t_c": {"rmse": t_rmse}, "rh_pct": {"rmse": 2.0},
                "heating_mj_m2": {"err_pct": heat_err}}
    s = summarise([row("open-loop", 0.5, -12.0), row("open-loop", 2.0, 3.0), row("closed-loop", 1.0, None)])
    assert s["open_loop_air_t_rmse_c_max"] == 2.0
    assert s["open_loop_heating_err_pct_max"] == 12.0
    assert s["closed_loop_heating_err_pct_max"] is None
    assert s["targets_met"]["open_loop_air_t_rmse_c_max"] is False
    assert s["targets_met"]["closed_loop_air_t_rmse_c_max"] is True


def test_table_prints_every_row(capsys):
    from twin.validation.greenlight.bench import _table

    st = {"mean": 20.0, "min": 18.0, "max": 22.0}
    row = {"case": "maritime", "mode": "closed-loop",
           "heating_mj_m2": {"canopy": 12.7, "greenlight": 16.0, "err_pct": -20.3},
           "lamp_mj_m2": {"canopy": 30.2, "greenlight": 30.2, "err_pct": 0.0},
           "transpiration_kg_m2": {"canopy": 6.7, "greenlight": 5.5, "err_pct": 20.2},
           "air_t_c": {"canopy": st, "greenlight": st, "rmse": 1.17, "bias": -0.62},
           "rh_pct": {"canopy": st, "greenlight": st, "rmse": 13.4, "bias": 10.4},
           "co2_ppm": {"canopy": st, "greenlight": st, "rmse": 43.0, "bias": -24.0}}
    _table([row, {**row, "case": "hot-desert", "heating_mj_m2": {"canopy": 0.0, "greenlight": 0.0, "err_pct": None}}])
    out = capsys.readouterr().out
    assert "maritime" in out and "-20.3" in out and "hot-desert" in out and "n/a" in out


@pytest.mark.parametrize("name", sorted(weather.CASES))
def test_weather_weeks_parse_and_cover_the_run(name):
    from twin.weather.files import load_weather

    case = weather.CASES[name]
    w = load_weather(case.path, start_s=case.start_s, end_s=case.start_s + case.days * 86400.0,
                     latitude_deg=case.latitude_deg, longitude_deg=case.longitude_deg, elevation_m=case.elevation_m)
    assert w.time_s[0] <= case.start_s and w.time_s[-1] >= case.start_s + case.days * 86400.0
    assert w.t_sky_c is not None and w.co2_ppm is not None
    if name == "cold-lamps":
        assert w.t_air_c.mean() < 2.0
    if name == "hot-desert":
        assert w.t_air_c.max() > 35.0 and w.rh_pct.mean() < 40.0
    text = case.path.read_text(encoding="utf-8")
    assert "source:" in text  # each file says where it comes from


def test_greenlight_weather_input_round_trips(tmp_path):
    case = weather.CASES["maritime"]
    series = weather.read_case_weather(case)
    p = weather.greenlight_weather_csv(series, case, tmp_path / "gl.csv", days=2.0)
    lines = p.read_text(encoding="utf-8").splitlines()
    assert lines[0].startswith("Time,tOut,vpOut,co2Out") and lines[2].startswith("s,")
    d = np.loadtxt(p, delimiter=",", skiprows=3)
    assert d[0, 0] == 0.0 and d[-1, 0] == 2 * 86400.0
    w = series.at(case.start_s + d[:, 0])
    assert 100 * d[:, 2] / weather.sat_vp_pa(d[:, 1]) == pytest.approx(w.rh_pct, abs=1e-4)
    ppm = 8.3144598e6 * (d[:, 1] + 273.15) * d[:, 3] * 1e-6 / (101325 * 44.01e-3)  # GreenLight's co2dens2ppm
    assert ppm == pytest.approx(w.co2_ppm, rel=1e-6)
    day0 = d[:, 0] < 86400.0
    assert d[day0, 8] == pytest.approx(np.full(day0.sum(), d[0, 8]))  # one sum per day
    assert d[0, 8] == pytest.approx(d[day0, 7][:-0 or None].sum() * 300e-6, rel=1e-6)


def test_control_rules_follow_greenlight():
    assert policy.proportional(19.0, 19.5, -1.0, 0.0, 1.0) == pytest.approx(0.5)  # mid-band at sp + band/2
    assert policy.proportional(20.5, 19.5, -1.0, 0.0, 1.0) < 0.011
    night = dict(t_out_c=0.0, ghi_w_m2=0.0, hour=20.0, day_rad_sum_mj_m2=2.0)
    cold = policy.greenlight_rules(t_air_c=np.array([15.0]), rh_pct=np.array([70.0]), co2_ppm=np.array([400.0]), **night)
    assert cold["uBoil"][0] > 0.99 and cold["uRoof"][0] < 0.01 and cold["uThScr"][0] > 0.99
    assert cold["heatSetPoint"][0] == pytest.approx(18.5) and cold["uLamp"][0] == 0.0  # lamps off after 18:00
    hot = policy.greenlight_rules(t_air_c=np.array([30.0]), rh_pct=np.array([70.0]), co2_ppm=np.array([1200.0]),
                                  t_out_c=25.0, ghi_w_m2=600.0, hour=13.0, day_rad_sum_mj_m2=20.0)
    assert hot["uBoil"][0] < 0.01 and hot["uRoof"][0] > 0.9 and hot["uThScr"][0] < 0.01 and hot["uExtCo2"][0] < 0.01
    lamp = policy.greenlight_rules(t_air_c=np.array([19.0]), rh_pct=np.array([80.0]), co2_ppm=np.array([500.0]),
                                   t_out_c=0.0, ghi_w_m2=0.0, hour=6.0, day_rad_sum_mj_m2=2.0)
    assert lamp["uLamp"][0] == pytest.approx(1.0, abs=1e-3) and lamp["heatSetPoint"][0] == pytest.approx(19.5)
    assert lamp["uExtCo2"][0] > 0.99  # day inside (lamps): dose to 1000 ppm
    pol = policy.GreenLightRulesPolicy(start_s=0.0, day_rad_sum=np.array([2.0]), irrigation_frac=0.3)
    a = pol.act({"time_s": 6 * 3600.0, "t_air_c": np.array([15.0]), "rh_pct": np.array([70.0]),
                 "co2_ppm": np.array([400.0]), "t_out_c": 0.0, "ghi_w_m2": 0.0})
    assert a.shape == (1, len(ACTION_NAMES)) and a[0, A["heat_frac"]] > 0.99 and a[0, A["irrigation_frac"]] == 0.3


def test_replay_actions_average_greenlights_signals():
    case = weather.CASES["cold-lamps"]
    t = case.start_s + np.array([0.0, 120.0])
    cols = {k: np.zeros(2) for k in ("hBoilPipe", "uRoof", "uThScr", "uLamp", "uExtCo2", "mvCanAir")}
    cols["hBoilPipe"] = np.array([0.0, 600.0])  # W/m2, ramp: mean over [0, 60) s is 150
    cols["uLamp"] = np.array([1.0, 1.0])
    gl = GreenLightRun(case, t, cols, {}, None)
    s = compare.replay_actions(gl, start_s=case.start_s, n_periods=2, period_s=60.0, heat_cap_w=1.2e7, irr_flow_m3_s=0.04)
    assert s.actions.shape == (2, 1, len(ACTION_NAMES))
    assert s.actions[0, 0, A["heat_frac"]] == pytest.approx(150.0 * 4e4 / 1.2e7, rel=1e-3)
    assert s.actions[1, 0, A["heat_frac"]] == pytest.approx(min(1.0, 450.0 * 4e4 / 1.2e7), rel=1e-3)
    assert np.all(s.actions[:, 0, A["light_frac"]] == 1.0)


def test_bench_rejects_bad_input():
    app = typer.Typer()
    app.command()(bench)
    r = CliRunner().invoke(app, ["--cases", "tundra"])
    assert r.exit_code != 0 and "tundra" in r.output and "cold-lamps" in r.output
    r = CliRunner().invoke(app, ["--modes", "sideways"])
    assert r.exit_code != 0 and "sideways" in r.output
    r = CliRunner().invoke(app, ["--days", "0.5", "--spinup-h", "12"])
    assert r.exit_code != 0 and "spin-up" in r.output


def test_venv_creation_failure_is_one_clear_error(tmp_path):
    with pytest.raises(GreenLightUnavailable, match="venv"):
        ensure_venv(tmp_path / "v", python="/bin/false", timeout_s=30)


def test_compare_checks_its_arguments():
    with pytest.raises(SpecError, match="case: expected one of"):
        compare.compare_case("tundra")
    with pytest.raises(SpecError, match="spinup_s"):
        compare.compare_case("maritime", days=1.0, spinup_s=86400.0)


#: The two tests that run GreenLight itself create its virtual environment first (pip downloads
#: GreenLight and numpy < 2: about 2 min on a clean clone, then ~20-60 s per run). They run when
#: CANOPY_TEST_GREENLIGHT=1; the default suite checks the mapping, the weather files and the
#: metrics without GreenLight (docs/validation.md, "Tests").
needs_greenlight = pytest.mark.skipif(os.environ.get("CANOPY_TEST_GREENLIGHT") != "1",
                                      reason="runs GreenLight in its own venv: set CANOPY_TEST_GREENLIGHT=1")


@pytest.mark.slow
@needs_greenlight
def test_whole_harness_two_hours():
    """GreenLight (its own venv) and Canopy on the first 2 h of the cold week, both modes: 20 s measured
    with a fresh GreenLight run (up to ~60 s on a loaded 2-core machine: GreenLight's model loading is
    ~10-60 s); creating the venv first adds ~2 min. Skips only if the venv cannot be created."""
    try:
        ensure_venv()
    except GreenLightUnavailable as exc:
        pytest.skip(f"GreenLight environment cannot be created (no network?): {exc}")
    rows = compare.compare_case("cold-lamps", days=2.0 / 24.0, spinup_s=0.0, fresh=True)  # GreenLight really runs
    assert [r["mode"] for r in rows] == ["open-loop", "closed-loop"]
    ol = rows[0]
    # the lamps are replayed exactly: the same electric energy in both models
    assert ol["lamp_mj_m2"]["greenlight"] > 0.3  # 66.7 W/m2 for ~1.5 h after the 00:00 ramp
    assert ol["lamp_mj_m2"]["err_pct"] == pytest.approx(0.0, abs=2.0)
    for r in rows:
        assert r["hours"] == 2 and np.isfinite(r["air_t_c"]["rmse"]) and r["heating_mj_m2"]["greenlight"] > 0
        assert 0 < r["rh_pct"]["canopy"]["mean"] <= 100 and r["co2_ppm"]["greenlight"]["max"] > 400


@pytest.mark.slow
@needs_greenlight
def test_shipped_weeks_regenerate_from_their_sources(tmp_path):
    """The three files are what write_weeks makes from GreenLight's Bleiswijk data and the generator
    (needs the venv for the data file; ~2 s once it exists)."""
    try:
        ensure_venv()
    except GreenLightUnavailable as exc:
        pytest.skip(f"GreenLight environment cannot be created (no network?): {exc}")
    written = weather.write_weeks(tmp_path)
    assert len(written) == 3
    for p in written:
        assert p.read_bytes() == (weather.WEATHER_DIR / p.name).read_bytes(), p.name
