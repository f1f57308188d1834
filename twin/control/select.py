"""Choosing a controller for the twin: by name (``canopy twin simulate --controller``,
:func:`make_policy`) and the controller of a generated facility (:func:`make_controller`, the
fleet files and the live edge source), with :class:`SubsetPolicy` for facilities where only some
zones are controlled.

The environment argument is a :class:`twin.sim.FacilityEnv`; only its ``facility``,
``zone_ids``, ``control_period_s`` and ``forecast`` are read (this module does not import the
simulation, which sits above control).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from twin.errors import SpecError
from twin.physics import ACTION_NAMES

__all__ = ["CONTROLLERS", "SubsetPolicy", "make_controller", "make_policy"]

CONTROLLERS = ("baseline", "cascade", "mpc", "open-loop")


def make_policy(name: str, env: Any, *, actions_path: str | Path | None = None, facility: Any = None):
    """The policy called ``name`` for ``env``: ``baseline`` (static setpoints, independent loops),
    ``cascade`` (the paper's VPD cascade), ``mpc`` (the cascade with its outer setpoint layer chosen
    by the twin-in-the-loop economic MPC, :mod:`twin.control.mpc`) or ``open-loop`` (replay
    ``actions_path``).

    ``facility`` (default ``env.facility``) is the facility whose recipes and equipment the
    policy follows (a live source whose recipes changed since the environment was built)."""
    if name == "open-loop":
        if actions_path is None:
            raise SpecError("--controller open-loop needs --actions FILE (CSV/Parquet of recorded actuator signals)")
        from twin.control.replay import ActionSeries, OpenLoopPolicy

        return OpenLoopPolicy(ActionSeries.from_file(actions_path, zone_ids=env.zone_ids))
    if actions_path is not None:
        raise SpecError(f"--actions is only used with --controller open-loop, not {name!r}")
    if name in ("baseline", "cascade"):
        from twin.control.policies import make_zone_policy

        # loops are relay-tuned on the facility's own zone physics at the env's control period
        return make_zone_policy(name, env.facility if facility is None else facility, zone_ids=env.zone_ids,
                                control_period_s=env.control_period_s, forecast=env.forecast)
    if name == "mpc":
        from twin.control.mpc import make_mpc_policy

        return make_mpc_policy(env, facility=env.facility if facility is None else facility)
    from difflib import get_close_matches

    hint = get_close_matches(name, CONTROLLERS, n=1)
    raise SpecError(f"controller: expected one of {list(CONTROLLERS)}, found {name!r}"
                    + (f"; did you mean {hint[0]!r}?" if hint else ""))


def make_controller(env: Any, *, facility: Any = None) -> Any:
    """The controller of a generated facility: the baseline controller.

    ``make_policy("baseline", env)`` when it accepts the facility; otherwise
    :class:`twin.control.policies.BaselinePolicy` with the loop gains of the relay auto-tuning
    (:func:`twin.control.relay.tune_loops`) on the zones that follow a recipe, wrapped by
    :class:`SubsetPolicy`: zones without a recipe (a headhouse) get all actions 0
    (unconditioned, floating with the weather and their neighbours).

    ``facility`` (default ``env.facility``) is the facility whose recipes the controller follows.
    """
    fac = env.facility if facility is None else facility
    try:
        return make_policy("baseline", env, facility=fac)
    except SpecError:  # zones without a recipe (a headhouse): run the baseline on the others
        from twin.control.policies import BaselinePolicy
        from twin.control.relay import tune_loops

        ids = [z.id for z in fac.zones if z.recipe]
        if not ids:
            raise SpecError(f"facility {fac.id!r}: expected at least one zone with a recipe, found none") from None
        gains = tune_loops(fac, control_period_s=env.control_period_s, zone_ids=ids)
        inner = BaselinePolicy(fac, gains=gains, zone_ids=ids, control_period_s=env.control_period_s)
        return inner if ids == list(env.zone_ids) else SubsetPolicy(inner, all_ids=env.zone_ids, ids=ids)


class SubsetPolicy:
    """Run ``inner`` on the zones ``ids`` of an environment with zones ``all_ids``; the other
    zones get all actions 0. Per-zone observation arrays are sliced, scalars passed through."""

    def __init__(self, inner: Any, *, all_ids: Sequence[str], ids: Sequence[str]) -> None:
        self.inner = inner
        self.n = len(all_ids)
        self.sel = np.array([list(all_ids).index(z) for z in ids], dtype=np.int64)

    def act(self, obs: dict) -> np.ndarray:
        sub = {k: (v[self.sel] if isinstance(v, np.ndarray) and v.shape[:1] == (self.n,) else v)
               for k, v in obs.items()}
        a = np.zeros((self.n, len(ACTION_NAMES)))
        a[self.sel] = self.inner.act(sub)
        return a

    def __getattr__(self, name: str) -> Any:  # e.g. the inner policy's runtime, for recipes
        return getattr(self.inner, name)
