"""Zone physics: lumped per-zone heat, vapour, CO2, canopy and substrate balances (numba kernel).

Public API
----------
- :class:`ZoneParams`, :data:`PARAM_SPECS`, :class:`Adjacency` -- parameters with units and sources
- :data:`ACTIONS`, :data:`OUTPUTS`, :data:`FLOWS` -- channel layouts (names carry units)
- :class:`ZoneWeather`, :func:`initial_state`, :class:`ZoneModel`, :func:`simulate`,
  :class:`SimResult` -- running the model and reading columnar results and budgets
- :func:`params_from_facility` -- adapter from the facility spec (``twin.spec``)

Equations and sources: ``docs/physics.md``.
"""

from twin.physics.facility import FacilityParams, params_from_facility
from twin.physics.layout import (
    ACTION_NAMES,
    ACTIONS,
    FLOW_NAMES,
    FLOWS,
    OUTPUT_NAMES,
    OUTPUTS,
    STATE_NAMES,
    Channel,
)
from twin.physics.params import PARAM_NAMES, PARAM_SPECS, Adjacency, ParamSpec, ZoneParams
from twin.physics.zone import (
    DEFAULT_DT_S,
    SimResult,
    ZoneModel,
    ZoneWeather,
    initial_state,
    simulate,
)

__all__ = [
    "ACTIONS",
    "ACTION_NAMES",
    "FLOWS",
    "FLOW_NAMES",
    "OUTPUTS",
    "OUTPUT_NAMES",
    "STATE_NAMES",
    "Channel",
    "PARAM_NAMES",
    "PARAM_SPECS",
    "ParamSpec",
    "ZoneParams",
    "Adjacency",
    "DEFAULT_DT_S",
    "SimResult",
    "ZoneModel",
    "ZoneWeather",
    "initial_state",
    "simulate",
    "FacilityParams",
    "params_from_facility",
]
