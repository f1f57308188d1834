"""The compiled closed-loop path gives the trajectories of the numpy code it replaced.

Two references:

* the numpy code kept beside the compiled one (``act_reference``, ``targets_reference``,
  ``solve_decomposition_air_reference``), run in lock-step on the same observations;
* ``data/closed_loop_reference.npz``: actions, outputs, cost and reward of three short runs
  (``canopy twin simulate``'s path) recorded with the code as it was *before* the fast path
  existed (commit ad33149, the parent of the change), on the facility specs of that time (kept
  in ``tests/twin/data/pre-sizing/``), so a change of the environment, the
  runtime or the kernel glue that the lock-step comparison cannot see still shows. Re-recorded
  once since, on purpose, by ``data/record_closed_loop_reference.py`` (which reproduces the
  ad33149 file bit for bit on the code before the change) when the controllers' bands were put
  inside the recipe bounds (twin.control.bands: new setpoints and switch points, branch
  ``ctrlbounds``).

The stored runs match to the last bit on the x86-64 machines this project runs on; numpy's
AVX-512 ``exp``/``log`` may differ from libm's by an ulp, hence the 1e-9 tolerance there.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from twin.control.decomposition import solve_decomposition_air, solve_decomposition_air_reference
from twin.control.fast import es_kpa
from twin.control.policies import BaselinePolicy, CascadePolicy
from twin.control.relay import tune_loops
from twin.control.precool import PreCooling
from twin.sim import FacilityEnv
from twin.sim.runner import read_parquet
from twin.psychro import saturation_vapour_pressure_kpa
from twin.spec import load_facility

DATA = Path(__file__).resolve().parents[3] / "datasets" / "facilities"
REF = Path(__file__).resolve().parent / "data" / "closed_loop_reference.npz"
# The facility specs the stored runs were recorded with: the shipped specs as they were before
# their equipment was sized to the design loads (twin.physics.sizing, docs/facility-spec.md
# "Sizing"); the stored runs are of that equipment.
PRE_SIZING = Path(__file__).resolve().parents[1] / "data" / "pre-sizing"


def _reference() -> dict[str, np.ndarray]:
    """The recorded arrays, read and the file closed (an NpzFile left open warns when collected)."""
    with np.load(REF) as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def nevada():
    return load_facility(DATA / "nevada-desert-40k.toml")


@pytest.fixture(scope="module")
def nevada_gains(nevada):
    return tune_loops(nevada, control_period_s=60.0)


def _policy(kind, fac, gains, env, **kw):
    if kind == "baseline":
        return BaselinePolicy(fac, gains=gains, zone_ids=env.zone_ids, control_period_s=60.0)
    return CascadePolicy(fac, gains=gains, zone_ids=env.zone_ids, control_period_s=60.0,
                         forecast=env.forecast, **kw)


@pytest.mark.parametrize("kind, kw", [
    ("baseline", {}),
    ("cascade", {"precool": "on"}),
    ("cascade", {"vpd_float": False, "economiser": "dry_bulb"}),
])
def test_compiled_act_matches_numpy_reference(nevada, nevada_gains, kind, kw):
    """Lock-step over 6 h of a summer afternoon (pre-cooling, then coasting through the
    on-peak start; a sensor lost for 10 min in two zones, so the failsafe path runs): the same
    actions to the last bit, the same protection counters."""
    env = FacilityEnv(nevada, start_utc="2025-07-01T17:00:00Z", days=0.25, seed=3)
    kw = dict(kw)
    if kw.pop("precool", None):
        kw["precool"] = PreCooling(nevada.tariff, time_zone=nevada.location.time_zone)
    fast = _policy(kind, nevada, nevada_gains, env, **kw)
    if "precool" in kw:  # its own instance: the planner caches per hour
        kw["precool"] = PreCooling(nevada.tariff, time_zone=nevada.location.time_zone)
    ref = _policy(kind, nevada, nevada_gains, env, **kw)
    obs, _ = env.reset(seed=3)
    n_heat = n_cool = 0
    for k in range(env.n_control):
        o = dict(obs)
        if 100 <= k < 110:
            o["t_air_c"] = o["t_air_c"].copy()
            o["t_air_c"][0] = np.nan
            o["rh_pct"] = o["rh_pct"].copy()
            o["rh_pct"][3] = np.nan
        a = fast.act(o)
        b = ref.act_reference(o)
        np.testing.assert_array_equal(a, b, err_msg=f"period {k}")
        n_heat += int((a[:, 0] > 0).sum())
        n_cool += int((a[:, 1] > 0).sum())
        obs, *_ = env.step(a)
    for f, r in ((fast.guard_cool, ref.guard_cool), (fast.guard_dehum, ref.guard_dehum)):
        np.testing.assert_array_equal(f.starts, r.starts)
        np.testing.assert_array_equal(f.on, r.on)
    np.testing.assert_array_equal(fast.interlock.conflicts, ref.interlock.conflicts)
    np.testing.assert_array_equal(fast.failsafe.alarms, ref.failsafe.alarms)
    np.testing.assert_array_equal(fast.pid.u, ref.pid.u)
    assert fast.failsafe.alarms.sum() == 2  # one per lost sensor episode
    if kind == "cascade" and fast.precool is not None:
        assert fast.precool.mode == "coast" and fast._shift_cache is not None
    assert n_cool > 0  # the run exercised the loops (a summer afternoon in Nevada)
    assert fast.guard_cool.starts.sum() > 0


def test_compiled_es_equals_psychro():
    """The kernels' copy of eq. (1) (``fast.es_kpa``) is twin.psychro's over 0-50 degC, scalar
    and array form. The compiled copy calls libm's ``exp``, numpy its own SIMD ``exp``, whose
    last bits depend on the CPU's vector extensions: equal on some machines, up to 2 ulp apart on
    others (this project's VMs have shown both), so the bound is 4 ulp (a relative 1e-15, far
    below any physical meaning; a wrong constant or formula is off by 1e-3 or more)."""
    t = np.linspace(0.0, 50.0, 5001)
    got = np.array([es_kpa(float(x)) for x in t])
    np.testing.assert_array_max_ulp(got, saturation_vapour_pressure_kpa(t), maxulp=4)
    np.testing.assert_array_max_ulp(
        got, np.array([saturation_vapour_pressure_kpa(float(x)) for x in t]), maxulp=4)


def test_compiled_decomposition_matches_numpy_reference():
    rng = np.random.default_rng(11)
    n = 20000
    kw = dict(
        vpd_target_kpa=rng.uniform(0.3, 2.0, n), t_cur_c=rng.uniform(5, 38, n),
        rh_cur_pct=rng.uniform(15, 100, n), t_min_c=rng.uniform(12, 22, n),
        t_max_c=rng.uniform(22, 33, n), rh_min_pct=rng.uniform(25, 60, n),
        rh_max_pct=rng.uniform(60, 100, n), alpha_heat=rng.uniform(0, 2, n),
        alpha_cool=rng.uniform(0, 2, n), alpha_dehum=rng.choice([0.0, 0.05, 0.3, 1.0], n),
        alpha_hum=rng.uniform(0, 1, n))
    a, b = solve_decomposition_air(**kw), solve_decomposition_air_reference(**kw)
    assert a.feasible.any() and (~a.feasible).any()
    np.testing.assert_array_equal(a.feasible, b.feasible)
    np.testing.assert_allclose(a.t_c, b.t_c, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.rh_pct, b.rh_pct, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.cost, b.cost, rtol=0, atol=1e-12, equal_nan=True)
    one = solve_decomposition_air(**{k: v[0] for k, v in kw.items()})  # scalars keep shape ()
    assert one.t_c.shape == () and float(one.t_c) == pytest.approx(float(a.t_c[0]), abs=1e-9)


def test_cached_targets_match_numpy_reference(nevada, nevada_gains):
    """A day of targets (stage hours, rule periods, day/night and irrigation events)."""
    env = FacilityEnv(nevada, start_utc="2025-07-01T00:00:00Z", days=1.0, seed=0)
    pol = _policy("baseline", nevada, nevada_gains, env)
    other = _policy("baseline", nevada, nevada_gains, env)
    obs, _ = env.reset(seed=0)
    irrigating = 0
    for _ in range(env.n_control):
        a, b = pol.runtime.targets(obs), other.runtime.targets_reference(obs)
        for f in a.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
        irrigating += int((a.irrigation_frac > 0).sum())
        obs, *_ = env.step(pol.act(obs))
    assert irrigating > 0


@pytest.mark.parametrize("fac, ctrl, days", [("nevada-desert-40k", "cascade", 0.5),
                                             ("nevada-desert-40k", "baseline", 0.25),
                                             ("small-indoor-farm", "cascade", 0.5)])
def test_simulate_reproduces_the_runs_recorded_before_the_fast_path(tmp_path, fac, ctrl, days):
    """``canopy twin simulate`` (the user's path) against the stored pre-change runs."""
    from twin.cli import app

    ref = _reference()
    key = f"{fac}__{ctrl}"
    out = tmp_path / "run.parquet"
    r = CliRunner().invoke(app, ["simulate", "--facility", str(PRE_SIZING / f"{fac}.toml"),
                                 "--days", str(days), "--controller", ctrl, "--out", str(out)])
    assert r.exit_code == 0, r.output
    cols, _ = read_parquet(out)
    n_z = len(np.unique(cols["zone"]))
    for name in ("t_air_c", "rh_pct", "co2_ppm", "e_hvac_kwh"):
        got = cols[name].reshape(-1, n_z)[::5]
        np.testing.assert_allclose(got, ref[f"{key}__{name}"], rtol=1e-9, atol=1e-9, err_msg=name)
    assert f"cost ${float(ref[f'{key}__cost_usd']):.0f}" in " ".join(r.output.split())


def test_bench_twin_rejects_an_unknown_part():
    from backend.cli import app

    r = CliRunner().invoke(app, ["bench", "twin", "--part", "gpu"])
    assert r.exit_code != 0
    assert "expected all, kernel or closed-loop, found 'gpu'" in " ".join(r.output.split())


def test_bench_twin_reports_the_closed_loop_figures():
    """``canopy bench twin --json`` (console-script app) carries the closed-loop figures: wall
    and CPU time of the 30-zone cascade run and of the glass greenhouse (with its headhouse, a
    zone without a crop held in its setpoint band)."""
    from backend.cli import app

    r = CliRunner().invoke(app, ["bench", "twin", "--json", "--part", "closed-loop",
                                 "--closed-loop-days", "0.05"])
    assert r.exit_code == 0, r.output
    fig = json.loads(r.output.strip().splitlines()[-1])
    assert "single_wall_s" not in fig  # --part closed-loop (the kernel figure: test_physics_bench)
    assert fig["closed_loop_facility"] == "illinois-continental-120k"
    assert fig["closed_loop_zones"] == 30 and fig["closed_loop_days"] == 0.05
    assert fig["closed_loop_wall_s"] > 0 and fig["closed_loop_cpu_s"] > 0
    assert fig["closed_loop_steps_per_s"] == pytest.approx(72 / fig["closed_loop_wall_s"])
    assert fig["greenhouse_closed_loop_facility"] == "glass-greenhouse"
    assert fig["greenhouse_closed_loop_zones"] == 5
    assert fig["greenhouse_closed_loop_wall_s"] > 0 and fig["greenhouse_closed_loop_cpu_s"] > 0


def test_episode_cost_reward_and_actions_match_the_recorded_run():
    """The library path under ``canopy twin simulate``: every action of the run, its cost and
    its total reward as recorded before the fast path (cost and reward to 1e-12 relative: the
    summation order of the meters is part of what is compared)."""
    from twin.control.select import make_policy
    from twin.sim.runner import run_episode

    ref = _reference()
    fac = load_facility(PRE_SIZING / "nevada-desert-40k.toml")
    env = FacilityEnv(fac, start_utc="2025-07-01T00:00:00Z", days=0.25, seed=0)
    res = run_episode(env, make_policy("baseline", env), seed=0)
    key = "nevada-desert-40k__baseline"
    np.testing.assert_allclose(res["actions"], ref[f"{key}__actions"], rtol=0, atol=1e-9)
    assert res["cost_usd"] == pytest.approx(float(ref[f"{key}__cost_usd"]), rel=1e-12)
    assert res["total_reward"] == pytest.approx(float(ref[f"{key}__reward"]), rel=1e-12)
