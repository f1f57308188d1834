"""``check_twin``: an environment checker in the spirit of Gymnasium's ``check_env``.

Run over every shipped facility by the tests (and by ``canopy twin check``). It checks that the
twin is deterministic for a seed, that its outputs have the documented shapes and units and stay
physical, that cumulative meters never run backwards, and that the physics conserves heat, water
and CO2 (storage change equals the sum of the independently accumulated flows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.physics import ACTION_NAMES, OUTPUTS, ZoneWeather, simulate
from twin.physics.facility import params_from_facility
from twin.sim.env import FacilityEnv
from twin.sim.runner import ConstantPolicy, run_episode

#: Largest budget residual accepted, as a fraction of the budget's throughput (0.1 %: energy and mass balances must close to
#: within a tenth of a percent, well below any sensor's accuracy).
BUDGET_TOLERANCE = 1e-3


@dataclass(frozen=True)
class Problem:
    check: str
    message: str


def _mixed_actions(n_zones: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(0.0, 1.0, size=(n_zones, len(ACTION_NAMES)))


def check_twin(facility, *, hours: float = 6.0, seed: int = 0, start_utc: str = "2025-07-01T00:00:00Z") -> list[Problem]:
    """Return the problems found (empty when the twin passes)."""
    problems: list[Problem] = []
    days = hours / 24.0

    def episode():
        env = FacilityEnv(facility, start_utc=start_utc, days=days, seed=seed)
        return env, run_episode(env, ConstantPolicy(_mixed_actions(env.n_zones, seed)), seed=seed)

    env, a = episode()
    _, b = episode()
    n = a["time_s"].size
    for ch in OUTPUTS:
        if ch.name not in a:
            problems.append(Problem("outputs", f"output {ch.name!r} missing"))
            continue
        if a[ch.name].shape != (n, env.n_zones):
            problems.append(Problem("shapes", f"{ch.name}: expected ({n}, {env.n_zones}), found {a[ch.name].shape}"))
        if not ch.unit:
            problems.append(Problem("units", f"{ch.name}: no unit"))
        if not np.array_equal(a[ch.name], b[ch.name]):
            problems.append(Problem("determinism", f"{ch.name} differs between two runs with seed {seed}"))
        if not np.all(np.isfinite(a[ch.name])):
            problems.append(Problem("finite", f"{ch.name} has NaN or inf"))
    ranges = {"rh_pct": (0.0, 100.0 + 1e-9), "t_air_c": (-40.0, 70.0), "co2_ppm": (0.0, 1e5), "vwc_m3_m3": (0.0, 1.0)}
    for name, (lo, hi) in ranges.items():
        v = a[name]
        if v.min() < lo or v.max() > hi:
            problems.append(Problem("range", f"{name}: expected within [{lo}, {hi}], found [{v.min():.4g}, {v.max():.4g}]"))
    for name in [c.name for c in OUTPUTS if c.name.startswith("e_") or c.name == "water_use_l"]:
        if np.any(np.diff(a[name], axis=0) < -1e-9):
            problems.append(Problem("meters", f"{name}: a cumulative meter decreased"))

    # conservation, on the physics with the facility's own parameters
    fp = params_from_facility(facility)
    n_steps = int(hours * 360)
    rng = np.random.default_rng(seed)
    weather = ZoneWeather(np.full(n_steps, 31.0) + rng.normal(0, 2, n_steps).cumsum() * 0.01,
                          np.full(n_steps, 35.0), np.full(n_steps, 3.0),
                          np.full((n_steps, fp.params.n_zones), 150.0))
    res = simulate(fp.params, weather, _mixed_actions(fp.params.n_zones, seed + 1), adjacency=fp.adjacency)
    for label, budget, key in (("heat", res.heat_budget(), "j"), ("water", res.water_budget(), "kg"),
                               ("co2", res.co2_budget(), "kg")):
        resid = np.abs(budget[f"residual_{key}"])
        through = np.maximum(budget[f"throughput_{key}"], 1e-12)
        worst = float(np.max(resid / through))
        if worst > BUDGET_TOLERANCE:
            problems.append(Problem("conservation", f"{label} budget residual {worst:.2e} of throughput "
                                                    f"(tolerance {BUDGET_TOLERANCE:g})"))
    return problems
