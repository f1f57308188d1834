"""Edge control library: the controllers the simulated (and a real) edge runs.

Blocks in the python-control style: each has named ``inputs``, ``outputs`` and parameters,
and a ``step`` method called once per control period. Pure Python + numpy; no numba.

* :mod:`twin.control.pid` - velocity-form PID, paper eqs. (10)-(11)
* :mod:`twin.control.relay` - relay auto-tuning (Åström-Hägglund), FOPDT fit, ZN/SIMC/Cohen-Coon
* :mod:`twin.control.nn_tuner` - 7-3-3 neural gain self-tuning, eqs. (12)-(13)
* :mod:`twin.control.decomposition` - energy-optimal VPD decomposition, eqs. (6)-(9); cascade
* :mod:`twin.control.protection` - compressor guard, interlock, failsafe
* :mod:`twin.control.fopdt` - exact discrete FOPDT plant and its closed forms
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
    t_for_rh_star,
)
from twin.control.fopdt import FOPDT, fopdt_ultimate, relay_limit_cycle
from twin.control.nn_tuner import NeuralGainTuner, SelfTuningPID
from twin.control.pid import VelocityPID, gains_from_standard, gains_to_standard
from twin.control.protection import (
    AlarmRecord,
    CompressorGuard,
    Failsafe,
    Interlock,
    InterlockOutput,
)
from twin.control.relay import (
    FopdtFit,
    RelayTuner,
    RelayTuneResult,
    TuningError,
    autotune,
    cohen_coon_pid,
    fit_fopdt_from_limit_cycle,
    simc_pi,
    ziegler_nichols_pid,
)

__all__ = [
    "FOPDT",
    "AlarmRecord",
    "CascadeVPD",
    "CompressorGuard",
    "DecompositionResult",
    "EnergyCoefficients",
    "Failsafe",
    "FopdtFit",
    "InfeasibleVPDError",
    "Interlock",
    "InterlockOutput",
    "NeuralGainTuner",
    "RelayTuneResult",
    "RelayTuner",
    "SelfTuningPID",
    "TuningError",
    "VelocityPID",
    "autotune",
    "cohen_coon_pid",
    "energy_cost",
    "fit_fopdt_from_limit_cycle",
    "fopdt_ultimate",
    "gains_from_standard",
    "gains_to_standard",
    "relay_limit_cycle",
    "rh_star_pct",
    "simc_pi",
    "solve_decomposition",
    "t_for_rh_star",
    "ziegler_nichols_pid",
]
