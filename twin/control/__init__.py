"""Edge control library: the controllers the simulated (and a real) edge runs.

Blocks in the python-control style: each has named ``inputs``, ``outputs`` and parameters,
and a ``step`` method called once per control period. Where the zone policies run a block over
all zones at once, its array form sits beside the scalar block in the same module and is tested
against it; the policies' per-period arithmetic is compiled (:mod:`twin.control.fast`).

* :mod:`twin.control.pid` - velocity-form PID, paper eqs. (10)-(11) (``VelocityPID``;
  ``VecVelocityPID`` on arrays)
* :mod:`twin.control.relay` - relay auto-tuning (Åström-Hägglund), FOPDT fit, ZN/SIMC/Cohen-Coon;
  ``tune_loops`` runs it on the twin's zones (``LoopGains``)
* :mod:`twin.control.nn_tuner` - 7-3-3 neural gain self-tuning, eqs. (12)-(13)
* :mod:`twin.control.decomposition` - energy-optimal VPD decomposition, eqs. (6)-(9); cascade;
  the air-mode solver over many zones and its α coefficients (``solve_decomposition_air``,
  ``energy_coefficients``)
* :mod:`twin.control.twin_cost` - the decomposition priced by the zone's own balances (lamp and
  solar gains, transpiration, economiser, dehumidifier reheat, COP at the outdoor conditions):
  the ``cascade-twin-cost`` (``CascadePolicy(cost_model="twin")``)
* :mod:`twin.control.protection` - compressor guard, interlock, failsafe (and their ``Vec*``
  array forms)
* :mod:`twin.control.equipment` - per-zone equipment facts read from the facility spec
* :mod:`twin.control.fast` - the compiled per-period kernels of the zone policies
* :mod:`twin.control.fopdt` - exact discrete FOPDT plant and its closed forms
* :mod:`twin.control.recipe_runtime` - stage schedule and IF/THEN/ELSE rules of the recipes
* :mod:`twin.control.precool` - predictive pre-cooling / load shifting (forecast + tariff)
* :mod:`twin.control.policies` - baseline and cascade zone policies for the twin
* :mod:`twin.control.select` - choosing a controller for the twin (by name, a generated facility's)
* :mod:`twin.control.replay` - open-loop replay of recorded actuator signals

The before/after study runs the simulation and so sits above control: :mod:`twin.sim.study`
(``canopy bench control``).

Action arrays are indexed with :mod:`twin.physics.layout`'s ``A_*`` columns; the zone physics
itself runs only when loops are tuned or equipment is read from a facility. ``select`` and
``replay`` are used through their modules.
"""

from __future__ import annotations

from twin.control.decomposition import (
    CascadeVPD,
    DecompositionResult,
    EnergyCoefficients,
    InfeasibleVPDError,
    energy_cost,
    rh_star_pct,
    solve_decomposition,
    solve_decomposition_air,
    t_for_rh_star,
)
from twin.control.fopdt import FOPDT, fopdt_ultimate, relay_limit_cycle
from twin.control.nn_tuner import NeuralGainTuner, SelfTuningPID
from twin.control.pid import VelocityPID, gains_from_standard, gains_to_standard
from twin.control.policies import BaselinePolicy, CascadePolicy
from twin.control.precool import PreCooling
from twin.control.protection import (
    AlarmRecord,
    CompressorGuard,
    Failsafe,
    Interlock,
    InterlockOutput,
)
from twin.control.recipe_runtime import (
    RecipeRuntime,
    ZoneTargets,
    combine_actions,
    compile_condition,
    nominal_setpoints,
)
from twin.control.relay import (
    FopdtFit,
    LoopGains,
    RelayTuner,
    RelayTuneResult,
    TuningError,
    autotune,
    cohen_coon_pid,
    fit_fopdt_from_limit_cycle,
    simc_pi,
    tune_loops,
    ziegler_nichols_pid,
)

__all__ = [
    "FOPDT",
    "AlarmRecord",
    "BaselinePolicy",
    "CascadePolicy",
    "CascadeVPD",
    "CompressorGuard",
    "DecompositionResult",
    "EnergyCoefficients",
    "Failsafe",
    "FopdtFit",
    "InfeasibleVPDError",
    "Interlock",
    "InterlockOutput",
    "LoopGains",
    "NeuralGainTuner",
    "PreCooling",
    "RecipeRuntime",
    "ZoneTargets",
    "RelayTuneResult",
    "RelayTuner",
    "SelfTuningPID",
    "TuningError",
    "VelocityPID",
    "autotune",
    "cohen_coon_pid",
    "combine_actions",
    "compile_condition",
    "energy_cost",
    "fit_fopdt_from_limit_cycle",
    "fopdt_ultimate",
    "gains_from_standard",
    "gains_to_standard",
    "nominal_setpoints",
    "relay_limit_cycle",
    "rh_star_pct",
    "simc_pi",
    "solve_decomposition",
    "solve_decomposition_air",
    "t_for_rh_star",
    "tune_loops",
    "ziegler_nichols_pid",
]
