"""Neural self-tuning PID (eqs. 12-13, Sec. III-D): bounds, reproducibility, tracking."""

from __future__ import annotations

import numpy as np
import pytest

from twin.control.fopdt import FOPDT
from twin.control.nn_tuner import NeuralGainTuner, SelfTuningPID
from twin.control.pid import VelocityPID
from twin.control.relay import autotune
from twin.errors import DomainError

K, T, L, DT = 2.0, 60.0, 12.0, 1.0


@pytest.fixture(scope="module")
def relay_gains() -> tuple[float, float, float]:
    plant = FOPDT(K, T, L, dt_s=DT, y0=K * 0.5, u0=0.5)
    res = autotune(plant.step, pv0=plant.y, setpoint=K * 0.5, bias=0.5, amplitude=0.3, dt_s=DT)
    return res.pid_gains(dt_s=DT)


def _tuner(k0, *, lr: float, seed: int = 0) -> NeuralGainTuner:
    return NeuralGainTuner(k0=k0, k_max=[3 * k for k in k0], delta_max=[0.5 * k for k in k0],
                           learning_rate=lr, seed=seed, input_scale=[1, 1, 1, 1, 2, 2, 1])


def _square_wave_iae(ctrl, *, n: int = 3000) -> float:
    plant = FOPDT(K, T, L, dt_s=DT)
    y, iae = 0.0, 0.0
    for k in range(n):
        sp = 1.0 if (k // 500) % 2 == 0 else 0.4
        y = plant.step(ctrl.step(sp, y))
        iae += abs(sp - y) * DT
    return iae


def test_initial_gains_equal_relay_gains(relay_gains) -> None:
    tun = _tuner(relay_gains, lr=0.05, seed=3)
    x = np.array([0.3, 0.2, 0.1, 0.1, 1.0, 0.7, 0.4])
    assert tun.forward(x) == pytest.approx(np.asarray(relay_gains), rel=1e-12)
    st = SelfTuningPID(_tuner(relay_gains, lr=0.0), dt_s=DT, u_min=0, u_max=1, u0=0)
    assert st.gains == pytest.approx(relay_gains)


def test_zero_learning_rate_equals_fixed_pid(relay_gains) -> None:
    fixed = VelocityPID(*relay_gains, dt_s=DT, u_min=0, u_max=1, u0=0)
    st = SelfTuningPID(_tuner(relay_gains, lr=0.0), dt_s=DT, u_min=0, u_max=1, u0=0)
    assert _square_wave_iae(st) == pytest.approx(_square_wave_iae(fixed), rel=1e-12)


def test_seeded_runs_reproduce(relay_gains) -> None:
    a = SelfTuningPID(_tuner(relay_gains, lr=0.05, seed=11), dt_s=DT, u_min=0, u_max=1, u0=0)
    b = SelfTuningPID(_tuner(relay_gains, lr=0.05, seed=11), dt_s=DT, u_min=0, u_max=1, u0=0)
    c = SelfTuningPID(_tuner(relay_gains, lr=0.05, seed=12), dt_s=DT, u_min=0, u_max=1, u0=0)
    ia, ib, ic = _square_wave_iae(a, n=800), _square_wave_iae(b, n=800), _square_wave_iae(c, n=800)
    assert ia == ib
    assert ia != ic


def test_gains_never_leave_bounds_in_long_random_run(relay_gains) -> None:
    k0 = np.asarray(relay_gains)
    tun = _tuner(relay_gains, lr=1.0, seed=5)  # aggressive learning to hit the bounds
    st = SelfTuningPID(tun, dt_s=DT, u_min=0.0, u_max=1.0, u0=0.0)
    rng = np.random.default_rng(9)
    plant = FOPDT(K, T, L, dt_s=DT)
    y, touched = 0.0, np.zeros(3, dtype=bool)
    sp = 1.0
    for k in range(6000):
        if k % 150 == 0:
            sp = rng.uniform(0.0, 2.0)
        y = plant.step(st.step(sp, y + rng.normal(0, 0.01)))
        g = np.asarray(st.gains)
        assert np.all(g >= k0 - 0.5 * k0 - 1e-12)
        assert np.all(g <= k0 + 0.5 * k0 + 1e-12)
        touched |= np.isclose(g, k0 + 0.5 * k0) | np.isclose(g, k0 - 0.5 * k0)
    assert touched.any()  # the run does push gains to their bounds


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tracking_error_does_not_grow_vs_fixed_relay_gains(relay_gains, seed: int) -> None:
    fixed = VelocityPID(*relay_gains, dt_s=DT, u_min=0, u_max=1, u0=0)
    st = SelfTuningPID(_tuner(relay_gains, lr=0.02, seed=seed), dt_s=DT, u_min=0, u_max=1, u0=0)
    iae_fixed = _square_wave_iae(fixed)
    iae_nn = _square_wave_iae(st)
    assert iae_nn <= iae_fixed


def test_validation(relay_gains) -> None:
    with pytest.raises(DomainError, match="k_max"):
        NeuralGainTuner(k0=relay_gains, k_max=relay_gains, delta_max=[0, 0, 0], learning_rate=0.1)
    with pytest.raises(DomainError, match="input_scale"):
        NeuralGainTuner(k0=relay_gains, k_max=[3 * k for k in relay_gains], delta_max=[0, 0, 0],
                        learning_rate=0.1, input_scale=[1, 2])
