"""The Gymnasium-style facility environment and its runners."""

from __future__ import annotations

import numpy as np
import pytest

from twin.control.replay import ActionSeries, OpenLoopPolicy
from twin.errors import SimulationError, SpecError
from twin.physics import ACTION_NAMES
from twin.sim import Disturbance, FacilityEnv
from twin.sim.runner import ConstantPolicy, read_parquet, run_episode, write_parquet
from twin.spec.load import DATA_DIR, load_facility
from twin.weather.solar import diffuse_split

A = {n: i for i, n in enumerate(ACTION_NAMES)}
SMALL = load_facility(DATA_DIR / "small-indoor-farm.toml")
GREENHOUSE = load_facility(DATA_DIR / "glass-greenhouse.toml")


def _env(fac=SMALL, **kw):
    kw.setdefault("days", 0.25)
    return FacilityEnv(fac, start_utc="2025-07-01T00:00:00Z", seed=3, **kw)


def _actions(env, **channels):
    a = np.zeros((env.n_zones, len(ACTION_NAMES)))
    for k, v in channels.items():
        a[:, A[k]] = v
    return a


def test_reset_and_step_shapes_and_episode_end():
    env = _env(days=1 / 24)
    obs, info = env.reset(seed=3)
    assert info["zone_ids"] == env.zone_ids and env.n_zones == len(SMALL.zones)
    for k in ("t_air_c", "rh_pct", "co2_ppm", "vpd_air_kpa", "vpd_leaf_kpa", "ppfd_umol_m2_s"):
        assert obs[k].shape == (env.n_zones,)
    assert obs["time_s"] == env.start_s
    n = 0
    truncated = False
    while not truncated:
        obs, reward, terminated, truncated, info = env.step(_actions(env, light_frac=0.5))
        n += 1
        assert np.isfinite(reward) and not terminated
    assert n == 60  # one hour at 60 s
    with pytest.raises(SimulationError, match="episode over"):
        env.step(_actions(env))
    res = env.results()
    assert res["t_air_c"].shape == (60, env.n_zones) and res["actions"].shape == (60, env.n_zones, 10)
    assert np.all(np.diff(res["time_s"]) == 60.0)


def test_step_before_reset_and_bad_actions_are_clear_errors():
    env = _env()
    with pytest.raises(SimulationError, match="before reset"):
        env.step(_actions(env))
    env.reset()
    with pytest.raises(SimulationError, match=r"expected shape \(3, 10\)"):
        env.step(np.zeros((2, 10)))
    bad = _actions(env)
    bad[1, A["cool_frac"]] = 1.5
    with pytest.raises(SimulationError, match="cool_frac"):
        env.step(bad)


def test_constructor_validation():
    with pytest.raises(SpecError, match="multiple of dt_s"):
        _env(control_period_s=15.0)
    with pytest.raises(SpecError, match="disturbance zone"):
        _env(disturbances=[Disturbance(kind="door_open", zone="nowhere", start_s=0, duration_s=60)])


def test_deterministic_for_a_seed_and_seed_matters():
    def run(seed):
        env = _env(days=0.1)
        return run_episode(env, ConstantPolicy(_actions(env, light_frac=1.0, fan_frac=0.3)), seed=seed)

    a, b, c = run(1), run(1), run(2)
    np.testing.assert_array_equal(a["t_air_c"], b["t_air_c"])
    np.testing.assert_array_equal(a["rh_pct"], b["rh_pct"])
    assert not np.array_equal(a["t_air_c"], c["t_air_c"])  # other weather


def test_heating_warms_and_cooling_cools_relative_to_doing_nothing():
    def final_t(**ch):
        env = _env(days=1 / 24)
        return run_episode(env, ConstantPolicy(_actions(env, **ch)), seed=0)["t_air_c"][-1]

    idle, heat, cool = final_t(), final_t(heat_frac=1.0), final_t(cool_frac=1.0)
    assert np.all(heat > idle + 0.5) and np.all(cool < idle - 0.5)


def test_equipment_trip_removes_the_equipment_for_its_window():
    zone = SMALL.zones[0].id
    trip = Disturbance(kind="equipment_trip", zone=zone, start_s=0.0, duration_s=1800.0, magnitude=1.0,
                       channel="cool_frac")
    env = _env(days=1 / 24, disturbances=[trip])
    res = run_episode(env, ConstantPolicy(_actions(env, cool_frac=1.0)), seed=0)
    e = res["e_cooling_kwh"][:, 0]
    assert e[29] == pytest.approx(0.0, abs=1e-9)  # tripped for the first 30 min
    assert e[-1] > 0.0  # back afterwards
    assert res["actions"][10, 0, A["cool_frac"]] == 0.0 and res["actions"][40, 0, A["cool_frac"]] == 1.0


def test_door_open_exchanges_air_with_outdoors():
    zone = SMALL.zones[0].id
    door = Disturbance(kind="door_open", zone=zone, start_s=0.0, duration_s=3600.0, magnitude=20.0)
    plain = run_episode(_env(days=1 / 24), ConstantPolicy(np.zeros((3, 10))), seed=0)
    opened = run_episode(_env(days=1 / 24, disturbances=[door]), ConstantPolicy(np.zeros((3, 10))), seed=0)
    assert opened["ach_per_h"][:, 0].mean() > plain["ach_per_h"][:, 0].mean() + 19.0
    np.testing.assert_allclose(opened["ach_per_h"][:, 1:], plain["ach_per_h"][:, 1:])


def test_greenhouse_vents_move_with_their_travel_time_and_sun_reaches_the_canopy():
    env = _env(GREENHOUSE, days=1.0)
    obs, _ = env.reset(seed=0)
    a = _actions(env, vent_open=1.0)
    obs, *_ = env.step(a)
    first = env.results()["actions"][0][:, A["vent_open"]]
    has_vents = env._has_mech["vent"]
    assert has_vents.any()
    assert np.all(first[has_vents] > 0.0) and np.all(first[has_vents] < 1.0)  # still travelling after 60 s
    for _ in range(10):
        env.step(a)
    assert np.all(env.results()["actions"][-1][has_vents, A["vent_open"]] > 0.99)
    while env.time_s < env.start_s + 20 * 3600:  # into the afternoon (UTC-6 -> local midday ~18 UTC)
        env.step(a)
    res = env.results()
    assert res["ppfd_umol_m2_s"][:, has_vents].max() > 100.0  # daylight through the glazing


def test_open_loop_replay_matches_the_same_constant_actions(tmp_path):
    env = _env(days=0.05)
    a = _actions(env, light_frac=0.7, heat_frac=0.2)
    csv = tmp_path / "actions.csv"
    lines = ["time_s,zone,light_frac,heat_frac"] + [f"{env.start_s},{z},0.7,0.2" for z in env.zone_ids]
    csv.write_text("\n".join(lines) + "\n")
    series = ActionSeries.from_file(csv, zone_ids=env.zone_ids)
    replay = run_episode(_env(days=0.05), OpenLoopPolicy(series), seed=0)
    const = run_episode(_env(days=0.05), ConstantPolicy(a), seed=0)
    np.testing.assert_array_equal(replay["t_air_c"], const["t_air_c"])


def test_open_loop_file_errors(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,zone,heat_frac\n0,ghost-zone,0.5\n")
    with pytest.raises(SpecError, match="unknown zones"):
        ActionSeries.from_file(bad, zone_ids=["a"])
    bad.write_text("time_s,zone,heat_frac\n0,a,1.5\n")
    with pytest.raises(SpecError, match="heat_frac"):
        ActionSeries.from_file(bad, zone_ids=["a"])
    bad.write_text("time_s,zone,warp_drive\n0,a,0.5\n")
    with pytest.raises(SpecError, match="unknown columns"):
        ActionSeries.from_file(bad, zone_ids=["a"])


def test_parquet_round_trip(tmp_path):
    env = _env(days=0.02)
    res = run_episode(env, ConstantPolicy(_actions(env, light_frac=1.0)), seed=0)
    path = write_parquet(res, tmp_path / "run.parquet", facility_id=SMALL.id, meta={"canopy.seed": 0})
    cols, md = read_parquet(path)
    assert md["canopy.facility_id"] == SMALL.id and '"t_air_c": "degC"' in md["canopy.units"]
    n = res["time_s"].size
    assert cols["t_air_c"].shape == (n * env.n_zones,)
    np.testing.assert_array_equal(cols["t_air_c"].reshape(n, env.n_zones), res["t_air_c"])
    assert list(cols["zone"][: env.n_zones]) == env.zone_ids


@pytest.mark.parametrize("ghi, zenith, doy", [(800, 30, 180), (300, 60, 10), (50, 80, 100), (120, 45, 300)])
def test_erbs_split_matches_pvlib(ghi, zenith, doy):
    import pvlib

    t_s = 1735689600.0 + (doy - 1) * 86400.0  # 2025-01-01 + doy
    dni, dhi = diffuse_split(ghi, zenith, t_s)
    ref = pvlib.irradiance.erbs(ghi, zenith, doy)
    assert dhi == pytest.approx(float(ref["dhi"]), rel=0.01, abs=1.0)
    assert dni == pytest.approx(float(ref["dni"]), rel=0.01, abs=1.0)
    # closure: GHI = DHI + DNI cos z
    assert dhi + dni * np.cos(np.radians(zenith)) == pytest.approx(ghi, rel=1e-9)
