"""The MPC rows of the before/after study: the twin-in-the-loop economic MPC
(:mod:`twin.control.mpc`) as an extra controller of :func:`twin.sim.study.run_study`.

``run_study(extra_controllers={"mpc": study_factory})`` (``canopy bench control --mpc``) runs
the MPC on every facility x season case with the same relay-tuned gains, seed, weather, forecast
errors and protocol as the baseline and cascade rows (fault-free runs for energy, VPD σ,
in-bounds and alarms; separate disturbed runs for recovery), in the study's worker processes,
timed on their own (``mpc_wall_s``). The rows are the study's (:class:`twin.sim.study.RunMetrics`,
with ``solves`` and ``model_dt_s`` of the MPC). There is no second way to get MPC rows.

A shorter or cheaper MPC (tests, sensitivity runs) is a partial of :func:`study_factory`, e.g.
``functools.partial(study_factory, horizon_h=2.0, n_candidates=4, iterations=1)`` (picklable, so
it runs in the worker processes too).
"""

from __future__ import annotations

from twin.control.mpc import make_mpc_policy

__all__ = ["study_factory"]


def study_factory(env, *, facility, gains, control_period_s, horizon_h: float = 6.0,
                  n_candidates: int = 12, iterations: int = 2, seed: int = 0):
    """The MPC as an extra controller of :func:`twin.sim.study.run_study`: the MPC on the study's
    relay-tuned ``gains`` (``horizon_h`` [h], ``n_candidates`` x ``iterations`` cross-entropy
    search, ``seed``; defaults: :func:`twin.control.mpc.make_mpc_policy`'s). Module-level, so the
    study's worker processes can unpickle it (and partials of it)."""
    return make_mpc_policy(env, gains=gains, facility=facility, horizon_h=horizon_h,
                           n_candidates=n_candidates, iterations=iterations, seed=seed)
