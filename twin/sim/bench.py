"""``canopy bench twin`` (:func:`twin`: the zone physics kernel, :mod:`twin.physics.workload`, and
the closed loop) and ``canopy bench control`` (:func:`control`: the before/after study of
:mod:`twin.sim.study`).

Closed-loop speed: what ``canopy twin simulate --controller cascade`` costs.

The kernel figure of :mod:`twin.physics.workload` drives the bare zone physics with random
commands. A user's run is more work per control period: the environment
(:class:`twin.sim.FacilityEnv`: weather slice, disturbances, MuJoCo mechanisms and ray-cast
light for greenhouses, recording, reward), the recipe runtime, the cascade's decomposition,
PID loops, protection and pre-cooling. :func:`closed_loop` runs exactly the simulate command's
path - :func:`twin.spec.load_facility`, :class:`~twin.sim.FacilityEnv` with the command's
defaults, :func:`twin.control.select.make_policy` (which relay-tunes the loops on the twin) and
:func:`twin.sim.runner.run_episode` - without the progress bar and the Parquet file.

Timed figures: ``wall_s`` and ``cpu_s`` (process CPU time, which a loaded machine does not
inflate) of ``run_episode`` (reset, with the generated weather, plus every control period),
and ``setup_s`` (building the policy: the relay tuning). Numba compilation (or loading it from
the on-disk cache) is done by a short untimed run first, as for the kernel figure.
"""

from __future__ import annotations

import time
from pathlib import Path

import typer

from twin.errors import SpecError
from twin.figures import emit

__all__ = ["closed_loop", "control", "twin"]

#: Defaults of ``canopy twin simulate``.
START = "2025-07-01T00:00:00Z"
CONTROL_PERIOD_S = 60.0


def _run(spec, *, days: float, controller: str, seed: int) -> dict:
    from twin.control.select import make_policy
    from twin.sim import FacilityEnv
    from twin.sim.runner import run_episode

    t0 = time.perf_counter()
    env = FacilityEnv(spec, start_utc=START, days=days, seed=seed, control_period_s=CONTROL_PERIOD_S)
    policy = make_policy(controller, env)
    setup = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    res = run_episode(env, policy, seed=seed)
    return {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "setup_s": setup,
            "zones": env.n_zones, "steps": env.n_control, "cost_usd": float(res["cost_usd"])}


def closed_loop(facility: str | Path, *, days: float = 30.0, controller: str = "cascade",
                seed: int = 0) -> dict:
    """Time one ``canopy twin simulate`` run of ``facility`` (a spec TOML) for ``days``.

    Returns ``wall_s``, ``cpu_s``, ``setup_s``, ``zones``, ``steps`` (control periods),
    ``cost_usd`` (a check that the run did something), or ``error`` (the one-line reason) when
    the facility cannot be simulated under ``controller``.
    """
    from twin.spec import load_facility

    spec = load_facility(facility)
    try:
        _run(spec, days=0.02, controller=controller, seed=seed)  # compile / load caches, untimed
        return _run(spec, days=days, controller=controller, seed=seed)
    except SpecError as exc:
        return {"error": str(exc)}


def twin(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    quick: bool = typer.Option(False, "--quick", help="3 days and 8 variants x 1 day instead of 30 days and 64 x 7"),
    synthetic: bool = typer.Option(False, "--synthetic", help="a synthetic 30-zone facility instead of the shipped Illinois one"),
    serial_batch: bool = typer.Option(False, "--serial-batch", help="run the batch on one core (default: numba threads on all cores)"),
    part: str = typer.Option("all", "--part",
                             help="all | kernel | closed-loop: the kernel figures, the closed-loop runs users get "
                                  "(canopy twin simulate --controller cascade), or both"),
    closed_loop_days: float = typer.Option(None, "--closed-loop-days", min=0.01, max=366,
                                           help="simulated days of each closed-loop run (default 30, 3 with --quick)"),
) -> None:
    """Zone physics speed: a 30-zone facility for 30 days at the 10 s step with all equipment active
    (target <= 10 s wall on one core, < 1 GiB), and 64 variants for 7 days (target <= 60 s; numba threads
    over the variants unless --serial-batch). Then the closed loop users run: `canopy twin simulate
    --controller cascade` on the 30-zone Illinois facility for 30 days (closed_loop_wall_s, target
    <= 10 s) and on the glass greenhouse (5 zones, MuJoCo vents/screens and ray-cast light) for 30 days
    (greenhouse_closed_loop_wall_s); --quick makes those 3 days."""
    from twin.physics.workload import run_benchmark
    from twin.spec import load_facility
    from twin.spec.load import DATA_DIR

    if part not in ("all", "kernel", "closed-loop"):
        raise typer.BadParameter(f"expected all, kernel or closed-loop, found {part!r}", param_hint="--part")
    fig: dict = {}
    notes = ["numba compile/cache load (compile_s, and an untimed short closed-loop run) is excluded from the "
             "timed figures",
             "*_cpu_s: process CPU time of the same run (a machine shared with other work inflates wall, "
             "not CPU, time)"]
    if part in ("all", "kernel"):
        fac = None if synthetic else load_facility(DATA_DIR / "illinois-continental-120k.toml")
        fig = run_benchmark(quick=quick, facility=fac, batch_threads="serial" if serial_batch else "parallel")
        fig["facility"] = "synthetic-30" if synthetic else "illinois-continental-120k"
    if part in ("all", "closed-loop"):
        days = closed_loop_days if closed_loop_days is not None else (3.0 if quick else 30.0)
        for prefix, stem in (("closed_loop", "illinois-continental-120k"),
                             ("greenhouse_closed_loop", "glass-greenhouse")):
            r = closed_loop(DATA_DIR / f"{stem}.toml", days=days, controller="cascade")
            fig[f"{prefix}_facility"] = stem
            fig[f"{prefix}_days"] = days
            if "error" in r:
                fig[f"{prefix}_wall_s"] = None
                fig[f"{prefix}_error"] = r["error"]
                notes.append(f"{prefix}: NOT MEASURED - {stem} cannot be simulated: {r['error']}")
                continue
            fig[f"{prefix}_wall_s"] = r["wall_s"]
            fig[f"{prefix}_cpu_s"] = r["cpu_s"]
            fig[f"{prefix}_setup_s"] = r["setup_s"]
            fig[f"{prefix}_zones"] = float(r["zones"])
            fig[f"{prefix}_steps_per_s"] = r["steps"] / r["wall_s"]
        notes.append("closed_loop*: `canopy twin simulate --controller cascade` minus the Parquet file; wall_s/cpu_s "
                     "time run_episode (reset + every 60 s control period), setup_s the policy's relay tuning")
    emit("canopy bench twin", fig, json_out=json_out, notes=notes)


def control(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    days: float = typer.Option(30.0, "--days", help="simulated days per fault-free run"),
    ablation_days: float = typer.Option(7.0, "--ablation-days",
                                        help="simulated days of each ablation run"),
    recovery_days: float = typer.Option(7.0, "--recovery-days",
                                        help="simulated days of each disturbed (recovery) run"),
    seed: int = typer.Option(0, "--seed", help="weather and forecast seed"),
    workers: int = typer.Option(2, "--workers", min=1, help="worker processes for the runs"),
    mpc: bool = typer.Option(False, "--mpc", help="also the twin-in-the-loop MPC on every case (timed "
                                                  "separately: mpc_wall_s; about 10 min more on 2 cores)"),
) -> None:
    """Baseline (with its deadband sweep: the energy / VPD-σ frontier), cascade and
    cascade-twin-cost on Nevada, Illinois and Florida, summer and winter: fault-free runs for
    energy, VPD σ, in-bounds and alarms, disturbed runs (door-open, cooling trip) for recovery,
    savings at equal VPD σ and σ reductions at equal energy against the baseline frontier; with
    --mpc the twin-in-the-loop MPC too (its own fault-free and recovery runs, mpc_wall_s)."""
    from twin.sim.study import format_table, run_study, to_json

    extra = None
    if mpc:
        from twin.sim.mpc_study import study_factory

        extra = {"mpc": study_factory}
    result = run_study(days=days, seed=seed, ablation_days=ablation_days,
                       recovery_days=recovery_days, workers=workers, extra_controllers=extra)
    typer.echo(to_json(result) if json_out else format_table(result))
