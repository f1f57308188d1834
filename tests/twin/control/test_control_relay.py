"""Relay auto-tuning on FOPDT plants against the exact closed forms (the FOPDT step response and its
ultimate point, where the phase is −180°), and the relay method's describing-function error measured on them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.control.fopdt import FOPDT, fopdt_ultimate, relay_limit_cycle
from twin.control.pid import VelocityPID
from twin.control.relay import RelayTuner, TuningError, autotune

RATIOS = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0)
K, T, H, BIAS = 2.0, 10.0, 0.2, 0.5


def _tune(ratio: float, *, dt_div: float = 200.0, hysteresis: float = 0.0, **kw: object):
    ell = T * ratio
    dt = min(ell, T) / dt_div
    plant = FOPDT(K, T, ell, dt_s=dt, y0=K * BIAS, u0=BIAS)
    return autotune(plant.step, pv0=plant.y, setpoint=K * BIAS, bias=BIAS, amplitude=H,
                    dt_s=dt, hysteresis=hysteresis, max_time_s=1e5, **kw), ell


@pytest.fixture(scope="module")
def grid() -> dict:
    """Relay experiments over the L/T grid (about 0.1 s in all)."""
    return {r: _tune(r) for r in RATIOS}


def test_fopdt_step_response_is_exact() -> None:
    # unit step at t=0: y(t) = K(1 - exp(-(t-L)/T)) for t >= L, a fractional dead time
    dt, ell = 0.3, 1.75
    plant = FOPDT(1.5, 4.0, ell, dt_s=dt)
    for k in range(1, 60):
        y = plant.step(1.0)
        t = k * dt
        ref = 0.0 if t <= ell else 1.5 * (1.0 - math.exp(-(t - ell) / 4.0))
        assert y == pytest.approx(ref, abs=1e-12)


def test_ultimate_point_satisfies_phase_and_gain_condition() -> None:
    ku, tu = fopdt_ultimate(gain=2.0, time_constant_s=10.0, dead_time_s=3.0)
    w = 2 * math.pi / tu
    # loop gain Ku G(jw) = -1 exactly at the ultimate point
    g = 2.0 * np.exp(-1j * w * 3.0) / (1j * w * 10.0 + 1.0)
    assert ku * g == pytest.approx(-1.0 + 0j, abs=1e-10)


def test_ultimate_point_makes_p_loop_marginally_stable() -> None:
    # closed loop with P gain Ku oscillates with constant amplitude; 0.9 Ku decays, 1.1 Ku grows
    k, t_c, ell, dt = 1.0, 5.0, 2.0, 0.005
    ku, tu = fopdt_ultimate(gain=k, time_constant_s=t_c, dead_time_s=ell)
    amps = {}
    for f in (0.9, 1.0, 1.1):
        plant = FOPDT(k, t_c, ell, dt_s=dt)
        y, ys = 0.0, []
        for _ in range(int(12 * tu / dt)):
            y = plant.step(f * ku * (1.0 - y))
            ys.append(y)
        a = np.asarray(ys)
        n = int(tu / dt)
        amps[f] = (np.ptp(a[-n:]), np.ptp(a[-4 * n : -3 * n]))
    assert amps[1.0][0] == pytest.approx(amps[1.0][1], rel=0.02)
    assert amps[0.9][0] < 0.5 * amps[0.9][1]
    assert amps[1.1][0] > 2.0 * amps[1.1][1]


@pytest.mark.parametrize("ratio", RATIOS)
def test_relay_grid(grid: dict, ratio: float) -> None:
    res, ell = grid[ratio]
    period, amp = relay_limit_cycle(gain=K, time_constant_s=T, dead_time_s=ell, relay_amplitude=H)
    ku, tu = fopdt_ultimate(gain=K, time_constant_s=T, dead_time_s=ell)
    assert res.tu_s == pytest.approx(period, rel=0.02)
    assert res.amplitude == pytest.approx(amp, rel=0.02)
    assert res.tu_s == pytest.approx(tu, rel=0.05)
    assert res.ku_model == pytest.approx(ku, rel=0.05)
    assert res.tu_model_s == pytest.approx(tu, rel=0.05)
    assert res.model.dead_time_ratio == pytest.approx(ratio, rel=0.05)
    # tuning time: accepted after the start-up period plus 3 agreeing ones
    assert 3 * period * 0.98 <= res.tuning_time_s <= 6 * period


def test_describing_function_error_table(grid: dict) -> None:
    """Print the describing-function Ku error per L/T (run pytest with -s to see it)."""
    print("\nL/T    Ku_true   Ku_DF=4h/(pi a)   DF error   fitted-model error   tuning time [s]")
    errs = []
    for r in RATIOS:
        res, ell = grid[r]
        ku, _ = fopdt_ultimate(gain=K, time_constant_s=T, dead_time_s=ell)
        err, err_m = res.ku_df / ku - 1.0, res.ku_model / ku - 1.0
        errs.append(abs(err))
        print(f"{r:<6g} {ku:9.4f} {res.ku_df:12.4f}   {100 * err:+8.2f} %   {100 * err_m:+8.4f} %"
              f"   {res.tuning_time_s:10.2f}")
    # the describing function is known to be off by 10-20 % on FOPDT plants
    assert 0.10 < max(errs) < 0.25


@pytest.mark.parametrize("ratio", [0.5, 2.0])
def test_relay_with_measurement_noise(ratio: float) -> None:
    # noise sigma ~1 % of the oscillation amplitude, hysteresis 4 sigma above it
    ell, sd = T * ratio, 0.002
    dt = min(ell, T) / 100
    rng = np.random.default_rng(0)
    plant = FOPDT(K, T, ell, dt_s=dt, y0=K * BIAS, u0=BIAS)
    res = autotune(lambda u: plant.step(u) + rng.normal(0.0, sd), pv0=plant.y,
                   setpoint=K * BIAS, bias=BIAS, amplitude=H, dt_s=dt, hysteresis=4 * sd,
                   tolerance=0.05, max_time_s=1e4)
    ku, tu = fopdt_ultimate(gain=K, time_constant_s=T, dead_time_s=ell)
    assert res.ku_model == pytest.approx(ku, rel=0.05)
    assert res.tu_model_s == pytest.approx(tu, rel=0.05)


def test_relay_with_hysteresis_and_fractional_dead_time() -> None:
    eps = 0.05
    ell = 3.0
    dt = ell / 157.3  # dead time not a multiple of the sample
    plant = FOPDT(K, T, ell, dt_s=dt, y0=K * BIAS, u0=BIAS)
    res = autotune(plant.step, pv0=plant.y, setpoint=K * BIAS, bias=BIAS, amplitude=H,
                   dt_s=dt, hysteresis=eps)
    period, amp = relay_limit_cycle(gain=K, time_constant_s=T, dead_time_s=ell,
                                    relay_amplitude=H, hysteresis=eps)
    ku, tu = fopdt_ultimate(gain=K, time_constant_s=T, dead_time_s=ell)
    assert res.tu_s == pytest.approx(period, rel=0.02)
    assert res.amplitude == pytest.approx(amp, rel=0.02)
    assert res.ku_model == pytest.approx(ku, rel=0.05)
    assert res.model.gain == pytest.approx(K, rel=0.05)


def test_reverse_acting_plant() -> None:
    # cooling-like plant: more output lowers the process value
    ell, dt = 2.0, 0.01
    plant = FOPDT(-K, T, ell, dt_s=dt, y0=-K * BIAS, u0=BIAS)
    res = autotune(plant.step, pv0=plant.y, setpoint=-K * BIAS, bias=BIAS, amplitude=H,
                   dt_s=dt, direction="reverse")
    ku, _ = fopdt_ultimate(gain=K, time_constant_s=T, dead_time_s=ell)
    assert res.ku_model == pytest.approx(ku, rel=0.05)
    assert res.kp > 0


def test_tuner_is_a_step_object_and_returns_bias_when_done() -> None:
    ell, dt = 2.0, 0.01
    plant = FOPDT(K, T, ell, dt_s=dt, y0=K * BIAS, u0=BIAS)
    tuner = RelayTuner(setpoint=K * BIAS, bias=BIAS, amplitude=H, dt_s=dt)
    pv, outs = plant.y, set()
    while not tuner.done:
        u = tuner.step(pv)
        if not tuner.done:
            outs.add(round(u, 12))
        pv = plant.step(u)
    assert outs == {round(BIAS + H, 12), round(BIAS - H, 12)}
    assert tuner.result is not None
    assert tuner.step(pv) == BIAS


def test_no_oscillation_raises() -> None:
    # a relay too small to leave the hysteresis band never switches
    plant = FOPDT(K, T, 1.0, dt_s=0.1, y0=K * BIAS, u0=BIAS)
    with pytest.raises(TuningError, match="sustained oscillation"):
        autotune(plant.step, pv0=plant.y, setpoint=K * BIAS, bias=BIAS, amplitude=0.01,
                 dt_s=0.1, hysteresis=1.0, max_time_s=500.0)


def _step_iae(res, *, ell: float, dt: float) -> float:
    pid = VelocityPID(*res.pid_gains(dt_s=dt), dt_s=dt, u_min=-5.0, u_max=5.0, u0=0.0)
    plant = FOPDT(1.0, T, ell, dt_s=dt)
    y, iae = 0.0, 0.0
    for _ in range(int(20 * (ell + T) / dt)):
        y = plant.step(pid.step(1.0, y))
        iae += abs(1.0 - y) * dt
    assert abs(1.0 - y) < 1e-2  # settled
    return iae


@pytest.mark.parametrize(("ratio", "expected"), [(0.2, "ziegler_nichols"), (3.0, "simc")])
def test_auto_rule_picks_the_better_rule(ratio: float, expected: str) -> None:
    ell, dt = T * ratio, 0.1
    iae = {}
    for rule in ("auto", "ziegler_nichols", "simc"):
        plant = FOPDT(1.0, T, ell, dt_s=dt, y0=BIAS, u0=BIAS)
        res = autotune(plant.step, pv0=plant.y, setpoint=BIAS, bias=BIAS, amplitude=H,
                       dt_s=dt, rule=rule, max_time_s=1e5)
        if rule == "auto":
            assert res.rule == expected, res.reason
            assert "L/T" in res.reason
        iae[rule] = _step_iae(res, ell=ell, dt=dt)
    other = "simc" if expected == "ziegler_nichols" else "ziegler_nichols"
    assert iae["auto"] == pytest.approx(iae[expected])
    assert iae[expected] < iae[other]
