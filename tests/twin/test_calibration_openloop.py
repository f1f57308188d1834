"""Open-loop replay of recorded greenhouse actuators (twin.calibration.openloop) and the fit's
handling of 10-minute records with gaps."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from twin.calibration.fit import _block_means
from twin.calibration.greenhouse_case import GLASS_SPEC, one_compartment_spec
from twin.calibration.openloop import OpenLoopReplay, RecordedInputs
from twin.errors import SpecError
from twin.physics.layout import A_HEAT, A_LIGHT, A_SCREEN, A_VENT

T0 = 1759708800.0  # 2025-10-06T00:00:00Z


@pytest.fixture(scope="module")
def facility(tmp_path_factory):
    from twin.spec.load import load_facility

    p = tmp_path_factory.mktemp("gh") / "gh.toml"
    p.write_bytes(one_compartment_spec())
    return load_facility(p)


def _inputs(n: int, **zone):
    t = T0 + 600.0 * np.arange(n)
    return RecordedInputs(t, {"outdoor_t_c": np.full(n, 8.0), "solar_w_m2": np.zeros(n)},
                          {"compartment-1": zone})


def _initial(t_air: float = 18.0):
    return {"air_t_c": np.array([t_air]), "rh_pct": np.array([80.0]), "co2_ppm": np.array([420.0]),
            "t_mass_c": np.array([t_air])}


def test_pipe_temperature_becomes_heat_by_the_spec_pipe_law(facility):
    """heat_frac = (T_pipe - T_air,recorded) / (max_water_c - 20 °C): the pipe rail's conductance is
    rated at the boiler's max water temperature in a 20 °C room (EN 442), read here from the spec
    file itself, not from the parameter builder."""
    spec = tomllib.loads(GLASS_SPEC.read_text(encoding="utf-8"))
    pipe = next(e for e in spec["zones"][0]["equipment"] if e["template"] == "boiler-pipe-rail")
    max_water = pipe.get("max_water_c", 80.0)  # BoilerPipeHeating's default
    n = 6
    pipe_t = np.array([18.0, 30.0, 48.0, 78.0, 200.0, 40.0])  # 200: out of range -> a gap, interpolated over
    air = np.full((n * 10, 1), np.nan)
    air[::10, 0] = 18.0
    r = OpenLoopReplay(facility, inputs=_inputs(n, pipe_t_c=pipe_t), weather=_weather(facility, n), start_s=T0,
                       n_control=n * 10, initial=_initial(), air_t_record=air)
    heat = r.actions[::10, 0, A_HEAT]
    want = np.clip((np.array([18.0, 30.0, 48.0, 78.0, 59.0, 40.0]) - 18.0) / (max_water - 20.0), 0, 1)
    np.testing.assert_allclose(heat, want, atol=1e-9)
    # between samples the pipe temperature is interpolated (30 -> 48 at minute 15: 39 °C)
    assert r.actions[15, 0, A_HEAT] == pytest.approx((39.0 - 18.0) / (max_water - 20.0))


def _weather(facility, n):
    from twin.calibration.truth import generator_weather

    return generator_weather(facility, start_s=T0, days=n * 600 / 86400 + 0.01, seed=0)


def test_positions_interpolate_switches_hold_and_missing_equipment_is_listed(facility):
    n = 4
    r = OpenLoopReplay(facility, inputs=_inputs(n, vent_open=np.array([0.0, 0.5, np.nan, 0.1]),
                                                light_frac=np.array([0.0, 1.0, 1.0, 0.0])),
                       weather=_weather(facility, n), start_s=T0, n_control=n * 10, initial=_initial())
    vent = r.actions[:, 0, A_VENT]
    assert vent[5] == pytest.approx(0.25) and vent[10] == pytest.approx(0.5)
    assert vent[20] == pytest.approx(0.3)  # the NaN sample is a gap: 0.5 -> 0.1 over 20 minutes
    lamp = r.actions[:, 0, A_LIGHT]
    assert lamp[9] == 0.0 and lamp[10] == 1.0 and lamp[29] == 1.0 and lamp[30] == 0.0  # held, not interpolated
    assert np.all(r.actions[:, 0, A_SCREEN] == 0.0)  # not recorded: open
    missing = {ch: params for _, ch, _, params in r.missing()}
    assert set(missing) == {"screen_pos", "pipe_t_c", "co2_frac"}  # the zone has all three; no HVAC
    assert "heat_cap_w" in missing["pipe_t_c"]
    # the glazed zone's screen acts through its air passage in series with the cover node
    assert "screen_air_exchange" in missing["screen_pos"]
    equip = {ch: eq for _, ch, eq, _ in r.missing()}
    assert equip["screen_pos"] == "screen_under_cover"
    assert r.held_minutes["compartment-1/vent_open"] > 0
    assert any("outdoor_rh_pct: fallback weather" in x for x in r.notes)


def test_recorded_inputs_are_checked():
    t = T0 + 600.0 * np.arange(3)
    with pytest.raises(SpecError, match=r"inputs.zones\['z'\]: unknown channel 'vent'; expected one of"):
        RecordedInputs(t, {}, {"z": {"vent": np.zeros(3)}})
    with pytest.raises(SpecError, match=r"inputs.site: unknown channel 'pipe_t_c'"):
        RecordedInputs(t, {"pipe_t_c": np.zeros(3)})
    with pytest.raises(SpecError, match="at least 2 increasing sample times"):
        RecordedInputs(t[::-1])
    r = RecordedInputs(t, {"solar_w_m2": np.array([10.0, -5.0, 2000.0])})
    assert np.isnan(r.site["solar_w_m2"][1:]).all()  # outside the plausible range: gaps


def test_block_validity_follows_the_sample_period():
    """Hourly blocks of a 10-minute record: valid with at least 3 of its 6 samples; a gap (NaN)
    contributes to neither side of the mean."""
    m = 180
    x = np.full((m, 1), np.nan)
    x[::10, 0] = 20.0               # hour 0: 6 samples
    x[60:120:10, 0] = [21, 21, np.nan, np.nan, np.nan, 1e6]  # hour 1: 3 samples (one absurd but finite)
    x[120:180:10, 0] = [22, np.nan, np.nan, np.nan, np.nan, 22]  # hour 2: 2 samples
    mask = np.isfinite(x)
    model = np.full((m, 1), 5.0)
    model[mask[:, 0], 0] = 20.0
    mean, ok = _block_means(np.nan_to_num(x), mask, 60, 0, m, per_min=0.1)
    assert ok[:, 0].tolist() == [True, True, False]
    assert mean[0, 0] == 20.0 and mean[1, 0] == pytest.approx((21 + 21 + 1e6) / 3)
    mm, _ = _block_means(model, mask, 60, 0, m, per_min=0.1)
    assert mm[0, 0] == 20.0  # the model's unobserved minutes (5.0) do not enter the block mean
    _, ok1 = _block_means(np.nan_to_num(x), mask, 60, 0, m)  # as if every minute were expected: none valid
    assert not ok1.any()


def test_each_zone_fits_the_heat_loss_and_screen_parameters_that_act_in_it():
    """The glass greenhouse's glazed compartments (cover nodes: the glazing's U-value is not in
    ua_envelope_w_k, the screen shields the cover) fit the air -> cover convection and the
    screen's air passage; its unglazed zone keeps envelope UA and the screen's UA reduction.
    Checked against the spec file's own envelope (glazing area) and equipment, not the builder."""
    from twin.calibration.fit import OPEN_LOOP_PARAMS, zone_params
    from twin.calibration.openloop import acts_through
    from twin.physics.facility import params_from_facility
    from twin.spec.load import load_facility

    spec = tomllib.loads(GLASS_SPEC.read_text(encoding="utf-8"))
    fac = load_facility(GLASS_SPEC)
    p = params_from_facility(fac).params
    glazed = [z.get("envelope", {}).get("glazing_area_m2", 0.0) > 0 for z in spec["zones"]]
    assert any(glazed) and not all(glazed)
    for i, g in enumerate(glazed):
        names = zone_params(OPEN_LOOP_PARAMS, p, i)
        assert len(names) == len(OPEN_LOOP_PARAMS) and "c_mass_j_k" in names and "heat_cap_w" in names
        screen = acts_through(p, i)["screen_pos"]
        if g:
            assert "cover_h_in_scale" in names and "ua_envelope_w_k" not in names
            assert "screen_air_exchange" in names and "screen_ua_reduction" not in names
            assert screen[1] == "screen_under_cover" and "screen_air_exchange" in screen[2]
        else:
            assert names == list(OPEN_LOOP_PARAMS)
            assert screen[1] == "screen_ua_reduction" and "screen_air_exchange" not in screen[2]


def test_zone_params_substitute_only_where_there_is_a_cover_node():
    from twin.calibration.fit import zone_params
    from twin.physics import ZoneParams

    p = ZoneParams(2, cover_area_m2=np.array([0.0, 100.0]))
    both = ["ua_envelope_w_k", "cover_h_in_scale", "c_mass_j_k"]
    assert zone_params(both, p, 0) == both
    assert zone_params(both, p, 1) == ["cover_h_in_scale", "c_mass_j_k"]  # not listed twice
