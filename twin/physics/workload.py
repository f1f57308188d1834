"""Speed workload of the zone physics kernel (the kernel figures of ``canopy bench twin``,
:func:`twin.sim.bench.twin`).

Case 1: a 30-zone facility, 30 simulated days at the 10 s step, every piece of equipment
commanded (seeded random fractions, a new command every 5 min), diurnal weather and sun,
partitions between neighbouring zones. Case 2: 64 parameter variants of that facility for
7 days. Numba compilation (or loading from the on-disk cache) is timed separately on a tiny run
and excluded from the figures. ``quick=True`` shortens both cases (3 days, 8 variants x 1 day)
for tests; the figures it reports are then for those shorter runs.
"""

from __future__ import annotations

import os
import time

import numpy as np
import psutil

from twin.physics.params import Adjacency, ZoneParams
from twin.physics.zone import DEFAULT_DT_S, ZoneModel, ZoneWeather, initial_state

__all__ = ["run_benchmark", "benchmark_facility"]

_CTRL_HOLD_STEPS = 30  # 5 min between commands


def benchmark_facility(*, n_zones: int = 30, seed: int = 0) -> tuple[ZoneParams, Adjacency]:
    """A synthetic facility: zones of 50-400 m2 in a row, each sharing a partition with the next."""
    rng = np.random.default_rng(seed)
    area = rng.uniform(50.0, 400.0, n_zones)
    params = ZoneParams(
        n_zones,
        floor_area_m2=area,
        volume_m3=area * 4.0,
        crop_area_m2=area * 0.75,
        ua_envelope_w_k=area * 0.6,
        vent_area_m2=np.where(np.arange(n_zones) % 3 == 0, area * 0.1, 0.0),
        heat_kind=np.arange(n_zones) % 3,
        hum_kind=np.arange(n_zones) % 2,
        heat_cap_w=area * 100.0,
        cool_cap_w=area * 150.0,
        light_power_w=area * 45.0,
        sub_volume_m3=area * 0.01,
        irr_flow_m3_s=area * 1e-6,
    )
    edges = [(i, i + 1, 0.5 * 4.0 * 10.0) for i in range(n_zones - 1)]
    return params, Adjacency.build(edges, n_zones=n_zones)


def _weather(n_steps: int, n_zones: int, seed: int) -> ZoneWeather:
    rng = np.random.default_rng(seed)
    t = np.arange(n_steps) * DEFAULT_DT_S
    day = 2.0 * np.pi * t / 86400.0
    t_out = 12.0 + 9.0 * np.sin(day - 2.0)
    rh = np.clip(55.0 - 25.0 * np.sin(day - 2.0), 5.0, 100.0)
    wind = np.full(n_steps, 3.0)
    sun = np.clip(850.0 * np.sin(day - np.pi / 2.0), 0.0, None)
    solar = np.outer(sun, rng.uniform(0.0, 0.7, n_zones))
    return ZoneWeather(t_out, rh, wind, solar)


def _actions(n_steps: int, n_zones: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n_ctrl = -(-n_steps // _CTRL_HOLD_STEPS)
    return rng.uniform(0.05, 0.95, (n_ctrl, 1, n_zones, 10))


def _rss_mib() -> float:
    return psutil.Process(os.getpid()).memory_info().rss / 2**20


def _vm_hwm_bytes() -> int | None:
    """``VmHWM`` of ``/proc/self/status`` [B]: the peak resident set of this process's address
    space since its ``exec``. Unlike ``ru_maxrss``, which Linux carries across ``fork`` + ``exec``
    (a child started by a 1 GiB parent reports at least 1 GiB), it counts only this program."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def run_benchmark(*, quick: bool = False, facility=None, batch_threads: str = "parallel") -> dict[str, float]:
    """Time the kernel; return the figures (wall times in s, memory in MiB).

    ``facility``: a ``twin.spec.Facility`` (e.g. the shipped 30-zone Illinois site) whose zones,
    partitions, equipment envelopes and HVAC curves replace the synthetic facility; the seeded
    commands and weather are the same.

    Returns
    -------
    dict
        ``single_wall_s`` (30 zones x 30 days) and ``single_cpu_s`` (its process CPU time, the
        figure that a loaded machine does not inflate), ``single_sim_s_per_wall_s``, ``steps_per_s``
        (facility steps per wall second), ``zone_steps_per_s``, ``batch_wall_s`` (64 variants x 7
        days), ``batch_cpu_s``, ``batch_sim_s_per_wall_s``, ``peak_rss_mib`` (process peak
        resident memory, the RSS high-water mark where the OS reports it), ``compile_s`` (JIT
        compile or cache load, excluded from the others), and the case sizes.
    """
    days_single, n_var, days_batch = (3, 8, 1) if quick else (30, 64, 7)
    if facility is None:
        params, adj = benchmark_facility(n_zones=30)
    else:  # a shipped facility spec (e.g. the 30-zone Illinois site)
        from twin.physics.facility import params_from_facility

        fp = params_from_facility(facility)
        params, adj = fp.params, fp.adjacency
    n_zones = params.n_zones

    # compile (or load from cache) outside the timed region
    t0 = time.perf_counter()
    warm = ZoneModel(params, adjacency=adj)
    w_small = _weather(4, n_zones, 1)
    warm.advance(_actions(4, n_zones, 2), w_small, hold_steps=_CTRL_HOLD_STEPS)
    if batch_threads == "parallel":
        warm_p = ZoneModel(ZoneParams.stack([ZoneParams(n_zones, **params.as_dict())] * 2), adjacency=adj,
                           threads="parallel")
        warm_p.advance(_actions(4, n_zones, 2), w_small, hold_steps=_CTRL_HOLD_STEPS)
    compile_s = time.perf_counter() - t0

    n1 = int(days_single * 86400 / DEFAULT_DT_S)
    w1 = _weather(n1, n_zones, 1)
    a1 = _actions(n1, n_zones, 2)
    model = ZoneModel(params, adjacency=adj, state=initial_state(params, t_air_c=22.0))
    t0, c0 = time.perf_counter(), time.process_time()
    out1, _ = model.advance(a1, w1, hold_steps=_CTRL_HOLD_STEPS, record_every=30)
    single, single_cpu = time.perf_counter() - t0, time.process_time() - c0
    del out1, w1, a1

    n2 = int(days_batch * 86400 / DEFAULT_DT_S)
    rng = np.random.default_rng(7)
    variants = []
    for _ in range(n_var):
        p = ZoneParams(n_zones, **params.as_dict())
        p.set("ua_envelope_w_k", p.ua_envelope_w_k * rng.uniform(0.5, 1.5))
        p.set("cool_shr", rng.uniform(0.6, 0.9))
        variants.append(p)
    batch = ZoneParams.stack(variants)
    w2 = _weather(n2, n_zones, 3)
    a2 = _actions(n2, n_zones, 4)
    bm = ZoneModel(batch, adjacency=adj, state=initial_state(batch, t_air_c=22.0), threads=batch_threads)
    t0, c0 = time.perf_counter(), time.process_time()
    out2, _ = bm.advance(a2, w2, hold_steps=_CTRL_HOLD_STEPS, record_every=180)
    batch_wall, batch_cpu = time.perf_counter() - t0, time.process_time() - c0
    del out2

    mem = psutil.Process(os.getpid()).memory_info()
    peak = getattr(mem, "peak_wset", None)  # Windows
    if peak is None:
        peak = _vm_hwm_bytes()  # Linux: this address space's high-water mark
    if peak is None:
        try:
            import resource

            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: KiB
        except ImportError:  # pragma: no cover - non-POSIX
            peak = mem.rss
    return {
        "single_wall_s": single,
        "single_cpu_s": single_cpu,
        "single_sim_s_per_wall_s": n1 * DEFAULT_DT_S / single,
        "steps_per_s": n1 / single,
        "zone_steps_per_s": n1 * n_zones / single,
        "batch_wall_s": batch_wall,
        "batch_cpu_s": batch_cpu,
        "batch_sim_s_per_wall_s": n_var * n2 * DEFAULT_DT_S / batch_wall,
        "peak_rss_mib": float(peak) / 2**20,
        "rss_mib": _rss_mib(),
        "compile_s": compile_s,
        "n_zones": float(n_zones),
        "single_days": float(days_single),
        "batch_variants": float(n_var),
        "batch_days": float(days_batch),
        "batch_threads": batch_threads,
        "dt_s": DEFAULT_DT_S,
    }


if __name__ == "__main__":  # pragma: no cover
    import json

    print(json.dumps(run_benchmark(), indent=2))
