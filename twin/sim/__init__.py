"""Simulation: the Gymnasium-style facility environment, batch and open-loop runners."""

from twin.sim.env import N_ACTIONS, Disturbance, FacilityEnv, RewardWeights

__all__ = ["Disturbance", "FacilityEnv", "N_ACTIONS", "RewardWeights"]
