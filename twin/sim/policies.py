"""Controller selection for the twin's runners and CLI (``--controller``)."""

from __future__ import annotations

from pathlib import Path

from twin.errors import SpecError
from twin.sim.env import FacilityEnv
from twin.sim.runner import ActionSeries, OpenLoopPolicy

CONTROLLERS = ("baseline", "cascade", "open-loop")


def make_policy(name: str, env: FacilityEnv, *, actions_path: str | Path | None = None):
    """The policy called ``name`` for ``env``: ``baseline`` (static setpoints, independent loops),
    ``cascade`` (the paper's VPD cascade) or ``open-loop`` (replay ``actions_path``)."""
    if name == "open-loop":
        if actions_path is None:
            raise SpecError("--controller open-loop needs --actions FILE (CSV/Parquet of recorded actuator signals)")
        return OpenLoopPolicy(ActionSeries.from_file(actions_path, zone_ids=env.zone_ids))
    if actions_path is not None:
        raise SpecError(f"--actions is only used with --controller open-loop, not {name!r}")
    if name in ("baseline", "cascade"):
        from twin.control.policies import make_policy as make_zone_policy

        # loops are relay-tuned on the facility's own zone physics at the env's control period
        return make_zone_policy(name, env.facility, zone_ids=env.zone_ids, control_period_s=env.control_period_s,
                                forecast=env.forecast)
    from difflib import get_close_matches

    hint = get_close_matches(name, CONTROLLERS, n=1)
    raise SpecError(f"controller: expected one of {list(CONTROLLERS)}, found {name!r}"
                    + (f"; did you mean {hint[0]!r}?" if hint else ""))
