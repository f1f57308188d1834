"""``FacilityEnv`` is a Gymnasium environment: Gymnasium's own checker passes on it."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from twin.sim import FacilityEnv
from twin.spec.load import DATA_DIR, load_facility

#: The checker warnings the environment gives by design: its site-wide observations (time,
#: local hour, outdoor conditions, price) are Python floats, not 0-d numpy arrays.
SCALAR_NOTES = ("was expecting a numpy array, actual type: <class 'float'>", "Casting input x to numpy array")


def _env() -> FacilityEnv:
    fac = load_facility(DATA_DIR / "small-indoor-farm.toml")
    return FacilityEnv(fac, start_utc="2025-07-01T00:00:00Z", days=0.05, seed=0)


def test_check_env_passes():
    env = _env()
    assert isinstance(env, gym.Env)
    assert env.action_space.shape == (env.n_zones, 10)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    other = sorted({str(w.message) for w in caught if not any(n in str(w.message) for n in SCALAR_NOTES)})
    assert other == []


@pytest.mark.filterwarnings("ignore:.*Casting input x to numpy array:UserWarning")
def test_spaces_hold_what_reset_and_step_return():
    env = _env()
    obs, info = env.reset(seed=3)
    assert obs in env.observation_space
    assert list(obs) == list(env.observation_space.spaces)
    env.action_space.seed(3)
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert obs in env.observation_space
        assert isinstance(reward, float) and terminated is False
    assert env.action_space.contains(np.full((env.n_zones, 10), 0.5))
