"""Re-record ``closed_loop_reference.npz`` (the stored runs of ``test_control_fast.py``).

Run only when the controllers' behaviour changes on purpose, and say why in the commit:

    PYTHONPATH=$PWD python tests/twin/control/data/record_closed_loop_reference.py

Each run is ``canopy twin simulate``'s path (``FacilityEnv`` from 2025-07-01T00:00Z, seed 0,
60 s control period, ``make_policy``, ``twin.sim.runner.run_episode``) on the pre-sizing specs in
``tests/twin/data/pre-sizing``; stored: every 5th sample of T, RH, CO2 and cumulative HVAC
energy per zone, every action, the cost and the total reward.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from twin.control.select import make_policy
from twin.sim import FacilityEnv
from twin.sim.runner import run_episode
from twin.spec import load_facility

HERE = Path(__file__).resolve().parent
PRE_SIZING = HERE.parents[1] / "data" / "pre-sizing"
RUNS = (("nevada-desert-40k", "cascade", 0.5), ("nevada-desert-40k", "baseline", 0.25),
        ("small-indoor-farm", "cascade", 0.5))


def main() -> None:
    out: dict[str, np.ndarray] = {}
    for fac_name, ctrl, days in RUNS:
        fac = load_facility(PRE_SIZING / f"{fac_name}.toml")
        env = FacilityEnv(fac, start_utc="2025-07-01T00:00:00Z", days=days, seed=0,
                          control_period_s=60.0)
        res = run_episode(env, make_policy(ctrl, env), seed=0)
        key = f"{fac_name}__{ctrl}"
        for name in ("t_air_c", "rh_pct", "co2_ppm", "e_hvac_kwh"):
            out[f"{key}__{name}"] = np.asarray(res[name])[::5]
        out[f"{key}__actions"] = np.asarray(res["actions"])
        out[f"{key}__cost_usd"] = np.float64(res["cost_usd"])
        out[f"{key}__reward"] = np.float64(res["total_reward"])
    np.savez_compressed(HERE / "closed_loop_reference.npz", **out)


if __name__ == "__main__":
    main()
