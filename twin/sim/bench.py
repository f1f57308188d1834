"""Closed-loop speed: what ``canopy twin simulate --controller cascade`` costs (part of
``canopy bench twin``).

The kernel figure of :mod:`twin.physics.bench` drives the bare zone physics with random
commands. A user's run is more work per control period: the environment
(:class:`twin.sim.FacilityEnv`: weather slice, disturbances, MuJoCo mechanisms and ray-cast
light for greenhouses, recording, reward), the recipe runtime, the cascade's decomposition,
PID loops, protection and pre-cooling. :func:`closed_loop` runs exactly the simulate command's
path - :func:`twin.spec.load_facility`, :class:`~twin.sim.FacilityEnv` with the command's
defaults, :func:`twin.control.select.make_policy` (which relay-tunes the loops on the twin) and
:func:`twin.sim.runner.run_episode` - without the progress bar and the Parquet file.

Timed figures: ``wall_s`` and ``cpu_s`` (process CPU time, which a loaded machine does not
inflate) of ``run_episode`` (reset, with the generated weather, plus every control period),
and ``setup_s`` (building the policy: the relay tuning). Numba compilation (or loading it from
the on-disk cache) is done by a short untimed run first, as for the kernel figure.
"""

from __future__ import annotations

import time
from pathlib import Path

from twin.errors import SpecError

__all__ = ["closed_loop"]

#: Defaults of ``canopy twin simulate``.
START = "2025-07-01T00:00:00Z"
CONTROL_PERIOD_S = 60.0


def _run(spec, *, days: float, controller: str, seed: int) -> dict:
    from twin.sim import FacilityEnv
    from twin.control.select import make_policy
    from twin.sim.runner import run_episode

    t0 = time.perf_counter()
    env = FacilityEnv(spec, start_utc=START, days=days, seed=seed, control_period_s=CONTROL_PERIOD_S)
    policy = make_policy(controller, env)
    setup = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    res = run_episode(env, policy, seed=seed)
    return {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "setup_s": setup,
            "zones": env.n_zones, "steps": env.n_control, "cost_usd": float(res["cost_usd"])}


def closed_loop(facility: str | Path, *, days: float = 30.0, controller: str = "cascade",
                seed: int = 0) -> dict:
    """Time one ``canopy twin simulate`` run of ``facility`` (a spec TOML) for ``days``.

    Returns ``wall_s``, ``cpu_s``, ``setup_s``, ``zones``, ``steps`` (control periods),
    ``cost_usd`` (a check that the run did something), or ``error`` (the one-line reason) when
    the facility cannot be simulated under ``controller``.
    """
    from twin.spec import load_facility

    spec = load_facility(facility)
    try:
        _run(spec, days=0.02, controller=controller, seed=seed)  # compile / load caches, untimed
        return _run(spec, days=days, controller=controller, seed=seed)
    except SpecError as exc:
        return {"error": str(exc)}
