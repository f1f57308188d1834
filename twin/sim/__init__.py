"""Simulation: the facility environment (a Gymnasium environment), runners, the twin under its
controller as sensor truth (:mod:`twin.sim.controlled`), the before/after study and the twin's
benchmarks."""

from twin.sim.env import N_ACTIONS, Disturbance, FacilityEnv, RewardWeights

__all__ = ["Disturbance", "FacilityEnv", "N_ACTIONS", "RewardWeights"]
