"""Equipment protection: compressor min run/off, interlocks, sensor failsafe."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.control.protection import CompressorGuard, Failsafe, Interlock
from twin.errors import DomainError


def _on_off_intervals(times: list[float], states: list[bool]) -> list[tuple[bool, float]]:
    out, start = [], times[0]
    for i in range(1, len(states)):
        if states[i] != states[i - 1]:
            out.append((states[i - 1], times[i] - start))
            start = times[i]
    return out


def test_defaults_are_paper_values() -> None:
    g = CompressorGuard()
    assert (g.min_run_s, g.min_off_s) == (300.0, 180.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_min_run_and_off_under_chattering_demand(seed: int) -> None:
    rng = np.random.default_rng(seed)
    g = CompressorGuard()
    dt = 5.0
    times = [k * dt for k in range(4000)]
    demand = rng.random(len(times)) < 0.5  # chatters every 5 s
    states = [g.step(bool(d), time_s=t) for d, t in zip(demand, times, strict=True)]
    intervals = _on_off_intervals(times, states)
    assert len(intervals) > 20  # it does cycle
    for on, length in intervals[1:]:  # the first off interval precedes any start
        assert length >= (300.0 if on else 180.0)
    assert g.starts == sum(1 for i in range(1, len(states)) if states[i] and not states[i - 1]) + (
        1 if states[0] else 0)


def test_guard_follows_slow_demand_exactly() -> None:
    g = CompressorGuard()
    assert g.step(True, time_s=0.0)  # may start at once
    assert g.step(False, time_s=100.0)  # held on: min run not over
    assert not g.step(False, time_s=300.0)
    assert not g.step(True, time_s=400.0)  # held off: only 100 s off
    assert g.step(True, time_s=480.0)
    with pytest.raises(DomainError, match="time_s"):
        g.step(True, time_s=10.0)


def test_interlock_never_both_on_random() -> None:
    rng = np.random.default_rng(7)
    il = Interlock()
    for _ in range(5000):
        d = rng.random(4) * (rng.random(4) < 0.6)
        out = il.step(heat=d[0], cool=d[1], humidify=d[2], dehumidify=d[3])
        assert out.heat == 0.0 or out.cool == 0.0
        assert out.humidify == 0.0 or out.dehumidify == 0.0
        # non-conflicting demands pass through unchanged
        if d[0] == 0 or d[1] == 0:
            assert (out.heat, out.cool) == (d[0], d[1])
    assert il.conflicts > 0


def test_interlock_priority() -> None:
    il = Interlock()
    out = il.step(heat=0.5, cool=0.5, humidify=0.3, dehumidify=0.3)
    assert (out.heat, out.cool, out.humidify, out.dehumidify) == (0.0, 0.5, 0.0, 0.3)
    il = Interlock(thermal_priority="heat", moisture_priority="humidify")
    out = il.step(heat=0.5, cool=0.5, humidify=0.3, dehumidify=0.3)
    assert (out.heat, out.cool, out.humidify, out.dehumidify) == (0.5, 0.0, 0.3, 0.0)
    # incumbent keeps running: heating already on, a cooling request is refused
    il = Interlock()
    il.step(heat=0.4, cool=0.0, humidify=0.0, dehumidify=0.0)
    out = il.step(heat=0.4, cool=0.9, humidify=0.0, dehumidify=0.0)
    assert (out.heat, out.cool) == (0.4, 0.0)
    with pytest.raises(DomainError, match="heat"):
        il.step(heat=1.5, cool=0.0, humidify=0.0, dehumidify=0.0)


def test_failsafe_holds_outputs_and_alarms_on_nan_and_stale() -> None:
    fs = Failsafe(sensors=("t_air", "rh"), stale_timeout_s=60.0, safe_default={"heat": 0.0})
    out, al = fs.step(time_s=0.0, readings={"t_air": (22.0, 0.0), "rh": (60.0, 0.0)},
                      outputs={"heat": 0.3})
    assert out == {"heat": 0.3} and al == []
    # NaN temperature: the controller proposes 1.0, the failsafe holds 0.3 and alarms once
    for t in (10.0, 20.0, 30.0):
        out, al = fs.step(time_s=t, readings={"t_air": (math.nan, t), "rh": (60.0, t)},
                          outputs={"heat": 1.0})
        assert out == {"heat": 0.3}
        assert fs.active
        assert len(al) == (1 if t == 10.0 else 0)
    assert fs.alarms[0].sensor == "t_air" and fs.alarms[0].kind == "nan"
    # recovery: clear record, outputs pass through
    out, al = fs.step(time_s=40.0, readings={"t_air": (22.0, 40.0), "rh": (60.0, 40.0)},
                      outputs={"heat": 0.6})
    assert out == {"heat": 0.6} and [a.kind for a in al] == ["clear"]
    # stale RH: last sample at 40 s, now 101 s
    out, al = fs.step(time_s=101.0, readings={"t_air": (22.0, 101.0), "rh": (60.0, 40.0)},
                      outputs={"heat": 0.9})
    assert out == {"heat": 0.6} and al[0].kind == "stale" and al[0].sensor == "rh"
    # missing sensor counts as stale
    fs2 = Failsafe(sensors=("t_air",), stale_timeout_s=5.0, safe_default={"heat": 0.0})
    out, al = fs2.step(time_s=0.0, readings={}, outputs={"heat": 1.0})
    assert out == {"heat": 0.0} and al[0].kind == "stale"
