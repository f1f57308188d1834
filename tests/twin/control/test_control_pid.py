"""Velocity-form PID (paper eqs. 10-11): increments, anti-windup, bumpless transfer."""

from __future__ import annotations

import math

import pytest

from twin.control.fopdt import FOPDT
from twin.control.pid import VelocityPID, gains_from_standard, gains_to_standard
from twin.errors import DomainError


def test_increment_matches_eq_10_by_hand() -> None:
    pid = VelocityPID(2.0, 0.5, 1.0, dt_s=1.0, u_min=-100, u_max=100, u0=0.0)
    errors = [1.0, 3.0, 2.0, -1.0]
    u = 0.0
    e1 = e2 = errors[0]
    for e in errors:
        du = 2.0 * (e - e1) + 0.5 * e + 1.0 * (e - 2 * e1 + e2)
        u += du
        assert pid.step(e, 0.0) == pytest.approx(u, abs=1e-12)
        e2, e1 = e1, e


def test_equals_positional_pi_when_unsaturated() -> None:
    # a velocity PI equals the positional sum Kp e + Ki sum(e) (difference form telescopes)
    kp, ki = 1.3, 0.2
    pid = VelocityPID(kp, ki, 0.0, dt_s=0.5, u_min=-1e6, u_max=1e6, u0=0.0)
    es = [math.sin(0.3 * k) + 0.1 * k for k in range(50)]
    s = 0.0
    for e in es:
        s += e
        assert pid.step(e, 0.0) == pytest.approx(kp * (e - es[0]) + ki * s, rel=1e-12, abs=1e-12)


def test_gain_conversion() -> None:
    kp, ki, kd = gains_from_standard(kp=2.0, ti_s=100.0, td_s=25.0, dt_s=5.0)
    assert (kp, ki, kd) == pytest.approx((2.0, 0.1, 10.0))
    assert gains_to_standard(kp=kp, ki=ki, kd=kd, dt_s=5.0) == pytest.approx((2.0, 100.0, 25.0))
    assert gains_from_standard(kp=1.0, ti_s=math.inf, td_s=0.0, dt_s=1.0)[1] == 0.0


def test_closed_loop_reaches_setpoint_without_offset() -> None:
    dt = 1.0
    plant = FOPDT(2.0, 60.0, 10.0, dt_s=dt)
    pid = VelocityPID(*gains_from_standard(kp=1.0, ti_s=60.0, td_s=0.0, dt_s=dt), dt_s=dt,
                      u_min=0.0, u_max=10.0, u0=0.0)
    y = 0.0
    for _ in range(2000):
        y = plant.step(pid.step(5.0, y))
    assert y == pytest.approx(5.0, abs=1e-6)
    assert pid.u == pytest.approx(2.5, abs=1e-6)  # static gain 2 -> u = 2.5


@pytest.mark.parametrize("direction", ["direct", "reverse"])
def test_anti_windup_leaves_limit_within_one_sample(direction: str) -> None:
    sgn = 1.0 if direction == "direct" else -1.0
    pid = VelocityPID(0.5, 0.2, 0.1, dt_s=1.0, u_min=0.0, u_max=1.0, direction=direction, u0=0.0)
    # long saturation: large positive error for 1000 samples
    for _ in range(1000):
        u = pid.step(10.0 * sgn, 0.0)
    assert u == 1.0
    # error changes sign now: the very next output must be below the limit
    u_next = pid.step(-0.1 * sgn, 0.0)
    assert u_next < 1.0
    # a positional PI with an unguarded integral would have wound up to 0.2*1000*10 = 2000
    # above the limit and stayed saturated for ~20000 samples


def test_conditional_integration_drops_only_pushing_increment() -> None:
    pid = VelocityPID(0.0, 1.0, 0.0, dt_s=1.0, u_min=0.0, u_max=1.0, u0=0.9)
    assert pid.step(1.0, 0.0) == 1.0  # 0.9 + 1.0 saturates -> clipped at the limit
    assert pid.step(1.0, 0.0) == 1.0  # would push further: dropped, stays at the limit
    assert pid.step(-0.25, 0.0) == pytest.approx(0.75)  # off the limit by the full increment


def test_bumpless_gain_change() -> None:
    pid = VelocityPID(1.0, 0.05, 0.0, dt_s=1.0, u_min=-100.0, u_max=100.0, u0=0.0)
    for _ in range(20):
        u_before = pid.step(3.0, 1.0)  # constant error e = 2
    pid.set_gains(10.0, 0.1, 5.0)
    u_after = pid.step(3.0, 1.0)
    # velocity form: only the new integral increment Ki*e; a positional form would jump by
    # (10 - 1) * 2 = 18
    assert u_after - u_before == pytest.approx(0.1 * 2.0, abs=1e-12)


def test_bumpless_manual_to_auto() -> None:
    pid = VelocityPID(2.0, 0.1, 0.5, dt_s=1.0, u_min=0.0, u_max=10.0, u0=0.0)
    pid.set_mode("manual", u_manual=4.0)
    for k in range(30):
        assert pid.step(5.0, 4.0 + 0.01 * k) == 4.0  # manual output held; history tracked
    pid.set_mode("auto")
    e_prev, e = 5.0 - (4.0 + 0.29), 5.0 - 4.30
    e_prev2 = 5.0 - 4.28
    u = pid.step(5.0, 4.30)
    expected = 4.0 + 2.0 * (e - e_prev) + 0.1 * e + 0.5 * (e - 2 * e_prev + e_prev2)
    assert u == pytest.approx(expected, abs=1e-12)
    assert abs(u - 4.0) < 0.1


def test_manual_output_clipped_and_validation() -> None:
    pid = VelocityPID(1.0, 0.1, 0.0, dt_s=1.0, u_min=0.0, u_max=1.0)
    pid.set_mode("manual", u_manual=5.0)
    assert pid.u == 1.0
    with pytest.raises(DomainError, match="u_manual"):
        pid.set_mode("manual")
    with pytest.raises(DomainError, match="u_min < u_max"):
        VelocityPID(1.0, 0.0, 0.0, dt_s=1.0, u_min=1.0, u_max=0.0)
    with pytest.raises(DomainError, match="direction"):
        VelocityPID(1.0, 0.0, 0.0, dt_s=1.0, u_min=0.0, u_max=1.0,
                    direction="up")  # type: ignore[arg-type]
    with pytest.raises(DomainError, match="kp"):
        pid.set_gains(-1.0, 0.0, 0.0)
    with pytest.raises(DomainError, match="pv"):
        pid.step(1.0, float("nan"))
