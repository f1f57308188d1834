"""Generate a simulated facility's telemetry file from the twin, and a whole fleet in parallel.

:func:`generate_facility` runs one facility's twin under its controller
(:class:`twin.sim.controlled.ControlledTwin`, :func:`twin.control.select.make_controller`) with
the equipment and process faults of its seeded fault schedule
(:func:`twin.sensors.faults.draw_fault_schedule`) acting on the physics, maps the twin's state
onto every Table I point (:mod:`twin.sensors.truth`), turns true values into
readings (:class:`twin.sensors.SensorSimulator`: bias, noise, quantisation, sensor faults) and
writes one MCAP file per facility (:class:`twin.telemetry.TelemetryWriter`: catalogue in channel
metadata, spec attachment, metadata record, ground-truth labels on ``/faults``), in blocks of
:data:`BLOCK_S` samples per zone (no per-sample Python work in the generator).

How faults act on the physics
-----------------------------
``door_open``
    :class:`twin.sim.env.Disturbance` ``door_open`` with :data:`DOOR_ACH` extra air changes.
``equipment_trip``
    ``Disturbance`` ``equipment_trip`` of the tripped equipment's action channel, magnitude 1.
``equipment_degradation`` (capacity)
    The equipment's action is multiplied by the fault's capacity multiplier at the start of
    each control period (output = fraction × capacity, so this is a lower capacity at the same
    command; the controller sees the slower setpoint achievement).
``equipment_degradation`` (cop)
    The equipment's electric power on its CT clamps is divided by the COP multiplier
    (:func:`twin.sensors.truth.physics_truth`); the heat delivered is unchanged.
``irrigation_anomaly``
    The irrigation valve duty is multiplied by the volume multiplier (clogged emitters < 1,
    leak > 1, clipped at a fully open valve): an abnormal dry-back.
Sensor faults (drift, stuck, spike, dropout, failed co-located sensor) change readings only.

Equipment in fault labels is named by the action channel it drives (``cool_frac``,
``heat_frac``, ``dehum_frac``, ``fan_frac``, ``humid_frac``).

Timing: the environment starts one control period before the telemetry so that a physics sample
exists at the first telemetry time; telemetry samples are ``start + j`` seconds,
``j = 0 .. days × 86 400 - 1``, holding the latest 10 s physics sample (``docs/fleet.md``); with
``sample_period_s = P`` they are ``start + j × P`` seconds, ``j = 0 .. ⌊days × 86 400 / P⌋ - 1``
(fault start times snapped to the same grid), for long runs at e.g. 60 s polling.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from twin.errors import SimulationError, SpecError
from twin.spec.fleet import FleetEntry, load_fleet
from twin.physics import ACTION_NAMES
from twin.physics.facility import params_from_facility
from twin.physics.layout import A_IRR
from twin.sensors.faults import Fault, FaultRates, disturbance_series, draw_fault_schedule
from twin.sensors.measurement import point_infos
from twin.sensors.simulate import SensorSimulator
from twin.sensors.truth import hold, power_classes_present, sample_periods, zone_truth
from twin.sim.controlled import CONTROL_PERIOD_S, ControlledTwin
from twin.sim.env import Disturbance, FacilityEnv
from twin.spec.sensors import SensorPoint
from twin.telemetry.writer import TelemetryWriter

__all__ = ["BLOCK_S", "DOOR_ACH", "GENERATOR_VERSION", "FacilityRun", "generate_facility",
           "generate_fleet", "zone_equipment_channels", "facility_faults", "simulate_facility"]

GENERATOR_VERSION = "canopy-fleetgen/0.1"
BLOCK_S = 3600
"""Telemetry samples per zone per write block [s of 1 Hz samples]."""
DOOR_ACH = 10.0
"""Extra air changes of an open loading-dock door [1/h]: 5-20 ACH for a room of a few hundred m³
(ASHRAE Handbook Fundamentals 2021 ch. 16); our mid value."""
NS_PER_S = 1_000_000_000
_A = {n: i for i, n in enumerate(ACTION_NAMES)}
#: Action channel -> power class of :data:`twin.sensors.truth.POWER_CLASSES`.
CHANNEL_CLASS = {"cool_frac": "cooling", "heat_frac": "heating", "dehum_frac": "dehum",
                 "humid_frac": "humidifier", "fan_frac": "fans"}
_CLASS_CHANNEL = {v: k for k, v in CHANNEL_CLASS.items()}


def zone_equipment_channels(params: dict, zone: int) -> list[str]:
    """Action channels of a zone's trippable/degradable equipment (heating, cooling, dehum,
    humidifier, fans), from its physics parameters (classes with rated power/capacity > 0)."""
    present = set(power_classes_present(params, zone))
    if float(np.asarray(params["heat_cap_w"]).reshape(-1)[zone]) > 0:
        present.add("heating")  # a boiler trips too, though it is on no CT clamp
    chans = [ch for ch, cls in CHANNEL_CLASS.items() if cls in present]
    return chans or ["fan_frac"]


def facility_faults(entry: FleetEntry, params: dict, *, start_ns: int, end_ns: int,
                    rates: FaultRates | None = None, sample_period_s: float = 1.0,
                    extra_faults: Mapping[str, Sequence[Fault]] | None = None) -> dict[str, list[Fault]]:
    """Each zone's fault schedule over ``[start_ns, end_ns)`` (seeded by the entry's seed;
    ``rates`` default :class:`twin.sensors.FaultRates`; start times snapped to the
    ``sample_period_s`` grid), plus the planted ``extra_faults`` per zone id (checked: known zone,
    window inside the run, points of the zone)."""
    out = {}
    for i, z in enumerate(entry.facility.zones):
        out[z.id] = draw_fault_schedule(
            zone_id=z.id, points=z.sensor_points(), start_ns=start_ns, end_ns=end_ns, seed=entry.seed,
            equipment=zone_equipment_channels(params, i), rates=rates, sample_period_s=sample_period_s)
    for zid, fl in (extra_faults or {}).items():
        if zid not in out:
            raise SpecError(f"extra_faults: zone {zid!r} is not in facility {entry.id!r}; expected one of {list(out)}")
        names = {p.point for p in entry.facility.zone(zid).sensor_points()}
        for f in fl:
            if f.zone_id != zid:
                raise SpecError(f"extra_faults[{zid!r}]: fault {f.fault_id!r} names zone {f.zone_id!r}")
            if not (start_ns <= f.start_ns < end_ns):
                raise SpecError(f"extra_faults[{zid!r}]: fault {f.fault_id!r} starts at {f.start_ns} ns, outside "
                                f"the run [{start_ns}, {end_ns})")
            bad = [p for p in f.points if p not in names]
            if bad:
                raise SpecError(f"extra_faults[{zid!r}]: fault {f.fault_id!r}: points {bad} are not in the zone")
        out[zid] = sorted([*out[zid], *fl], key=lambda f: (f.start_ns, f.fault_id))
    return out


@dataclass
class FacilityRun:
    """The physics of one generated facility: true values per zone at the 10 s samples.

    Built by :func:`simulate_facility`.
    """

    env: FacilityEnv
    """The environment, after the run."""
    sample_t_s: NDArray[np.float64]
    """Physics sample times (m,) [s]."""
    truth: dict[str, NDArray[np.float64]]
    """:func:`twin.sensors.truth.physics_truth` of the run, arrays (m, n_zones)."""
    circuits: dict[str, list[dict[str, float]]]
    """Per zone id, :func:`twin.sensors.truth.ct_circuits` of its CT clamps."""
    faults: dict[str, list[Fault]]
    """Per zone id, its fault schedule."""
    points: dict[str, Sequence[SensorPoint]]
    """Per zone id, its Table I points."""
    start_ns: int
    """First telemetry time [ns since the Unix epoch]."""
    n_samples: int
    """Telemetry samples per zone (one per ``sample_period_s``)."""
    params: dict
    """The facility's zone parameters as a dict."""
    sim_wall_s: float
    """Wall time of the simulation [s]."""
    sample_period_s: int = 1
    """Telemetry sample period [s]."""

    def zone_true(self, zone_id: str, t_s: np.ndarray) -> np.ndarray:
        """True values of a zone's points at telemetry times ``t_s`` [s], shape (k, n_points)."""
        i = self.env.zone_ids.index(zone_id)
        sel = slice(*np.searchsorted(self.sample_t_s, [t_s[0] + 1e-9, t_s[-1] + 1e-9], side="right") + [-1, 0])
        part = {k: v[sel] for k, v in self.truth.items()}
        vals = zone_truth(self.points[zone_id], part, zone=i, circuits=self.circuits[zone_id])
        return hold(self.sample_t_s[sel], vals, t_s=t_s)


def _check_period(sample_period_s: float) -> int:
    """The telemetry sample period as whole seconds (1 .. 3600), or a :class:`SpecError`."""
    try:
        p = float(sample_period_s)
    except (TypeError, ValueError):
        raise SpecError(f"sample_period_s: expected a number of seconds, found {sample_period_s!r}") from None
    if not (p >= 1 and p <= 3600 and p == int(p)):
        raise SpecError(f"sample_period_s: expected a whole number of seconds in 1..3600, found {sample_period_s!r}")
    return int(p)


def simulate_facility(entry: FleetEntry, *, days: float, progress: Callable[[float], None] | None = None,
                      rates: FaultRates | None = None, sample_period_s: float = 1.0,
                      extra_faults: Mapping[str, Sequence[Fault]] | None = None,
                      param_overrides: Mapping[str, Any] | None = None) -> FacilityRun:
    """Run the facility's twin for ``days`` [day] from its start with its faults (drawn with
    ``rates``, plus the planted ``extra_faults`` per zone id); see the module docstring.
    ``param_overrides`` (parameter name -> scalar or per-zone value) makes the simulated building
    differ from its spec (truth-known calibration, :mod:`twin.calibration.truth`); the telemetry
    file still carries the spec.
    ``sample_period_s`` [s] is the telemetry sample period (whole seconds); the physics is the
    same for every period. ``progress(fraction)`` is called every simulated hour."""
    t_wall = time.perf_counter()
    if not days > 0:
        raise SpecError(f"days: expected > 0, found {days}")
    tel_period = _check_period(sample_period_s)
    fac = entry.facility
    start_s = entry.start_utc.timestamp()
    start_ns = int(round(start_s)) * NS_PER_S
    # 1 s: the samples of the rounded length; longer periods: only samples inside the simulated days
    n_samples = int(round(days * 86_400)) if tel_period == 1 else int(np.floor(days * 86_400 / tel_period + 1e-9))
    if n_samples < 1:
        raise SpecError(f"days: {days} day is shorter than one sample period of {tel_period} s")
    end_ns = start_ns + n_samples * tel_period * NS_PER_S
    cp = CONTROL_PERIOD_S
    params = params_from_facility(fac).params.as_dict()
    for name, value in (param_overrides or {}).items():
        if name not in params:
            raise SpecError(f"param_overrides: unknown parameter {name!r}")
        params[name] = np.broadcast_to(np.asarray(value, dtype=float), (len(fac.zones),)).copy()
    faults = facility_faults(entry, params, start_ns=start_ns, end_ns=end_ns, rates=rates,
                             sample_period_s=float(tel_period), extra_faults=extra_faults)
    dist: list[Disturbance] = []
    for z, fl in faults.items():
        for f in fl:
            s0 = f.start_ns / NS_PER_S - (start_s - cp)
            dur = (f.end_ns - f.start_ns) / NS_PER_S
            if f.kind == "door_open":
                dist.append(Disturbance(kind="door_open", zone=z, start_s=s0, duration_s=dur, magnitude=DOOR_ACH))
            elif f.kind == "equipment_trip":
                dist.append(Disturbance(kind="equipment_trip", zone=z, start_s=s0, duration_s=dur,
                                        magnitude=1.0, channel=f.params["equipment"]))
    twin = ControlledTwin(fac, start_s=start_s, days=days, seed=entry.seed, disturbances=dist, params=params,
                          param_overrides=dict(param_overrides) if param_overrides else None)
    env = twin.env
    nz = env.n_zones
    # per-control-period action multipliers (capacity degradation, irrigation anomalies)
    t_ctrl_ns = ((env.start_s + np.arange(env.n_control) * cp) * NS_PER_S).astype(np.int64)
    mult = np.ones((env.n_control, nz, len(ACTION_NAMES)))
    n_samp = env.n_control * env.steps_per_control // env.record_every
    t_samp_ns = ((env.start_s + (np.arange(n_samp) + 1) * env.record_every * env.dt_s) * NS_PER_S).astype(np.int64)
    cop = {c: np.ones((n_samp, nz)) for c in CHANNEL_CLASS.values()}
    for i, z in enumerate(env.zone_ids):
        for f in faults[z]:
            if f.kind == "equipment_degradation":
                if f.params["target"] == "capacity":
                    mult[:, i, _A[f.params["equipment"]]] *= disturbance_series(t_ctrl_ns, [f]).capacity_multiplier
                else:
                    cop[CHANNEL_CLASS[f.params["equipment"]]][:, i] *= disturbance_series(t_samp_ns, [f]).cop_multiplier
            elif f.kind == "irrigation_anomaly":
                mult[:, i, A_IRR] *= disturbance_series(t_ctrl_ns, [f]).irrigation_multiplier
    done = False
    k = 0
    per_hour = int(round(3600 / cp))
    while not done:
        done = twin.step(mult[k])
        k += 1
        if progress is not None and k % per_hour == 0:
            progress(0.5 * k / env.n_control)
    res = env.results()
    t = np.asarray(res["time_s"], dtype=float)
    if t.size != n_samp:
        raise SimulationError(f"expected {n_samp} physics samples, found {t.size}")
    period = sample_periods(t, start_s=env.start_s, control_period_s=cp, n_control=env.n_control)
    period_t = period * cp  # relative to the env start, as Disturbance.active sees it
    door = np.zeros((t.size, nz), dtype=bool)
    for d in dist:
        if d.kind == "door_open":
            door[:, env.zone_ids.index(d.zone)] |= (period_t >= d.start_s) & (period_t < d.start_s + d.duration_s)
    _, truth = twin.truth(door_open=door, cop_multiplier=cop, res=res)
    return FacilityRun(env=env, sample_t_s=t, truth=truth, circuits=twin.circuits, faults=faults, points=twin.points,
                       start_ns=start_ns, n_samples=n_samples, params=params,
                       sim_wall_s=time.perf_counter() - t_wall, sample_period_s=tel_period)


def generate_facility(
    entry: FleetEntry,
    *,
    days: float,
    out_dir: str | os.PathLike[str],
    seed: int | None = None,
    progress: Callable[[float], None] | None = None,
    compression: str = "zstd",
    rates: FaultRates | None = None,
    sample_period_s: float = 1.0,
    extra_faults: Mapping[str, Sequence[Fault]] | None = None,
    param_overrides: Mapping[str, Any] | None = None,
) -> Path:
    """Simulate one facility and write its telemetry file ``<out_dir>/<facility id>.mcap``.

    Parameters
    ----------
    entry : FleetEntry
        The facility (from :func:`twin.spec.fleet.load_fleet`).
    days : float
        Simulated days of 1 Hz telemetry [day].
    out_dir : path
        Output folder (created).
    seed : int, optional
        Replaces the entry's seed (weather, sensors, faults); default the entry's.
    progress : callable, optional
        ``progress(fraction_done)``.
    compression : {"zstd", "lz4", "none"}
    rates : FaultRates, optional
        Fault rates of the schedule (default :class:`twin.sensors.FaultRates`;
        :meth:`twin.sensors.FaultRates.none` for fault-free data).
    sample_period_s : int
        Telemetry sample period [s], a whole number 1..3600 (default 1: 1 Hz). Each sample is a
        reading of the twin's state at that time (same physics, sensors and faults); a longer
        period writes fewer samples, e.g. 60 s for weeks of data for the anomaly detectors.
    extra_faults : mapping of zone id to list of Fault, optional
        Faults planted on top of the drawn schedule (tests, benchmarks), written as labels too.
    param_overrides : mapping, optional
        True zone parameters differing from the spec (:func:`simulate_facility`).

    Returns
    -------
    Path of the file (written as ``.part`` and renamed when complete).
    """
    if seed is not None:
        from dataclasses import replace

        entry = replace(entry, seed=int(seed))
    run = simulate_facility(entry, days=days, progress=progress, rates=rates, sample_period_s=sample_period_s,
                            extra_faults=extra_faults, param_overrides=param_overrides)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{entry.id}.mcap"
    part = path.with_suffix(".mcap.part")
    zones = list(run.env.zone_ids)
    sims = {z: SensorSimulator(run.points[z], zone_id=z, seed=entry.seed, faults=run.faults[z]) for z in zones}
    start_s = run.start_ns // NS_PER_S
    period = run.sample_period_s
    with TelemetryWriter(part, facility_id=entry.id, fleet=entry.fleet, seed=entry.seed,
                         generator_version=GENERATOR_VERSION, spec_toml=entry.spec_toml,
                         compression=compression) as w:
        for z in zones:
            w.add_zone(z, point_infos(run.points[z]))
        for z in zones:
            for f in run.faults[z]:
                w.add_fault(f.to_label())
        for j0 in range(0, run.n_samples, BLOCK_S):
            j = np.arange(j0, min(j0 + BLOCK_S, run.n_samples), dtype=np.int64)
            t_s = (start_s + j * period).astype(float)
            t_ns = (start_s + j * period) * NS_PER_S
            for z in zones:
                true = run.zone_true(z, t_s)
                values, quality = sims[z].read(t_ns, true)
                w.write_block(z, t_ns, values.astype(np.float32), quality=quality)
            if progress is not None:
                progress(0.5 + 0.5 * (j[-1] + 1) / run.n_samples)
    os.replace(part, path)
    return path


def _worker(entry: FleetEntry, days: float, out_dir: str, queue: Any, sample_period_s: float = 1.0,
            rates: FaultRates | None = None) -> tuple[str, str, float, int]:
    t0 = time.perf_counter()

    def report(frac: float) -> None:
        if queue is not None:
            queue.put((entry.id, frac))

    p = generate_facility(entry, days=days, out_dir=out_dir, progress=report, sample_period_s=sample_period_s,
                          rates=rates)
    return entry.id, str(p), time.perf_counter() - t0, p.stat().st_size


def generate_fleet(
    fleet_path: str | os.PathLike[str],
    *,
    days: float,
    out_dir: str | os.PathLike[str],
    workers: int = 2,
    facilities: Sequence[str] | None = None,
    show_progress: bool = True,
    sample_period_s: float = 1.0,
    rates: FaultRates | None = None,
) -> list[dict[str, Any]]:
    """Generate every facility of a fleet file (or the ids in ``facilities``) with a process pool
    of ``workers`` processes and a rich progress bar per facility; ``sample_period_s`` and
    ``rates`` as in :func:`generate_facility`.

    Returns
    -------
    list of dict
        Per facility: ``facility_id``, ``path``, ``wall_s``, ``bytes``, ``points``, ``samples``.
    """
    fleet = load_fleet(fleet_path)
    entries = list(fleet.entries)
    if facilities:
        entries = [fleet.entry(f) for f in facilities]
    if workers < 1:
        raise SpecError(f"workers: expected >= 1, found {workers}")
    out: list[dict[str, Any]] = []
    period = _check_period(sample_period_s)
    n_samples = int(round(days * 86_400)) if period == 1 else int(np.floor(days * 86_400 / period + 1e-9))
    info = {e.id: e for e in entries}

    def record(fid: str, path: str, wall: float, size: int) -> None:
        out.append({"facility_id": fid, "path": path, "wall_s": wall, "bytes": size,
                    "points": info[fid].n_points, "samples": n_samples})

    if workers == 1:
        from rich.progress import Progress

        with Progress(disable=not show_progress) as bar:
            for e in entries:
                task = bar.add_task(e.id, total=1.0)
                t0 = time.perf_counter()
                p = generate_facility(e, days=days, out_dir=out_dir, sample_period_s=period, rates=rates,
                                      progress=lambda f, task=task: bar.update(task, completed=f))
                record(e.id, str(p), time.perf_counter() - t0, p.stat().st_size)
        return out
    import multiprocessing as mp

    from rich.progress import Progress

    ctx = mp.get_context("spawn")
    with ctx.Manager() as manager, Progress(disable=not show_progress) as bar:
        queue = manager.Queue()
        tasks = {e.id: bar.add_task(e.id, total=1.0) for e in entries}
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futs = [pool.submit(_worker, e, days, str(out_dir), queue, period, rates) for e in entries]
            pending = set(futs)
            while pending:
                while not queue.empty():
                    fid, frac = queue.get()
                    bar.update(tasks[fid], completed=frac)
                done = {f for f in pending if f.done()}
                for f in done:
                    fid, path, wall, size = f.result()
                    bar.update(tasks[fid], completed=1.0)
                    record(fid, path, wall, size)
                pending -= done
                if pending:
                    time.sleep(0.2)
    order = {e.id: i for i, e in enumerate(entries)}
    out.sort(key=lambda d: order[d["facility_id"]])
    return out
