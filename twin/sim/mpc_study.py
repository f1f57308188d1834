"""The MPC rows of the before/after study: the twin-in-the-loop economic MPC
(:mod:`twin.control.mpc`) on the study's facility x season cases.

Each case runs :func:`twin.sim.study.run_episode` with ``controller="mpc"`` and a
``policy_factory`` that builds :class:`twin.control.mpc.MPCPolicy` on the episode's environment,
with the same relay-tuned gains, seed, weather, forecast errors and disturbances as the baseline
and cascade rows of :func:`twin.sim.study.run_study`, so the rows compare one to one. The metrics
are the study's (:class:`twin.sim.study.RunMetrics`).

The cases are independent, so they run in ``workers`` processes (default 2, the two cores the
wall-time target is stated for); ``mpc_wall_s`` is the wall time of all of them, gain tuning
included.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict

from twin.control.mpc import make_mpc_policy
from twin.control.relay import tune_loops
from twin.sim.study import SEASON_START, _load, _map, _pool, run_episode

__all__ = ["run_mpc_case", "run_mpc_cases", "study_factory"]


def study_factory(env, *, facility, gains, control_period_s):
    """The MPC as an extra controller of :func:`twin.sim.study.run_study` (``canopy bench control
    --mpc``): the default MPC on the study's relay-tuned ``gains``; module-level, so the study's
    worker processes can unpickle it."""
    return make_mpc_policy(env, gains=gains, facility=facility)


def run_mpc_case(facility: str, season: str, *, days: float = 30.0, seed: int = 0,
                 control_period_s: float = 120.0, disturbances: Sequence | None = None,
                 horizon_h: float = 6.0, n_candidates: int = 12, iterations: int = 2) -> dict:
    """One MPC case: ``asdict(RunMetrics)`` plus ``solves`` (outer-layer solves) and
    ``model_dt_s`` (the step of the MPC's predictive physics)."""
    fac = _load(facility)
    gains = tune_loops(fac, control_period_s=control_period_s)
    made: list = []

    def factory(env):
        pol = make_mpc_policy(env, gains=gains, horizon_h=horizon_h, n_candidates=n_candidates,
                              iterations=iterations, seed=seed)
        made.append(pol)
        return pol

    res = run_episode(fac, controller="mpc", gains=gains, start=SEASON_START[season], days=days,
                      seed=seed, control_period_s=control_period_s, disturbances=disturbances,
                      season=season, facility_label=facility, policy_factory=factory)
    row = asdict(res.metrics)
    row["solves"] = made[0].n_solves
    row["model_dt_s"] = made[0].model.dt_s
    return row


def _case(args: tuple) -> dict:
    facility, season, kw = args
    return run_mpc_case(facility, season, **kw)


def run_mpc_cases(
    *,
    facilities: Sequence[str] = ("nevada", "illinois", "florida"),
    seasons: Sequence[str] = ("summer", "winter"),
    days: float = 30.0,
    seed: int = 0,
    control_period_s: float = 120.0,
    disturbances: Sequence | None = None,
    workers: int = 2,
    horizon_h: float = 6.0,
    n_candidates: int = 12,
    iterations: int = 2,
) -> dict:
    """Run the MPC on every facility x season case; returns ``{"rows", "mpc_wall_s",
    "settings"}`` (rows in facility, season order, ``controller == "mpc"``)."""
    t0 = time.perf_counter()
    kw = {"days": days, "seed": seed, "control_period_s": control_period_s,
          "disturbances": disturbances, "horizon_h": horizon_h, "n_candidates": n_candidates,
          "iterations": iterations}
    cases = [(f, s, kw) for f in facilities for s in seasons]
    with _pool(min(workers, len(cases))) as pool:  # the study's spawn pool and task map
        rows = _map(cases, _case, pool=pool)
    return {"rows": rows, "mpc_wall_s": time.perf_counter() - t0,
            "settings": {"days": days, "seed": seed, "control_period_s": control_period_s,
                         "workers": workers, "horizon_h": horizon_h,
                         "n_candidates": n_candidates, "iterations": iterations}}
