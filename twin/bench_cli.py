"""``canopy bench twin`` and ``canopy bench telemetry``: the twin's benchmarks.

Each prints a table of its figures, or one JSON object with ``--json``. Figures are measured on
the machine that runs the command; the machine's core count is printed with them.
"""

from __future__ import annotations

import json
import os

import typer
from rich.console import Console
from rich.table import Table

console = Console()


def emit(title: str, figures: dict, *, json_out: bool, notes: list[str] | None = None) -> None:
    """Print benchmark figures as a table or as one JSON object (adds ``cpu_count``)."""
    figures = {**figures, "cpu_count": os.cpu_count()}
    if json_out:
        print(json.dumps(figures, default=float))
        return
    table = Table("figure", "value", title=title)
    for k, v in figures.items():
        if k.endswith("_cpu_s") and k[:-6] + "_wall_s" in figures:
            continue  # printed beside its wall time
        cpu = figures.get(k[:-7] + "_cpu_s") if k.endswith("_wall_s") else None
        val = f"{v:.4g}" if isinstance(v, float) else ("not measured" if v is None else str(v))
        if isinstance(cpu, float):
            val += f" (cpu {cpu:.4g})"
        table.add_row(k, val)
    console.print(table)
    for n in notes or []:
        console.print(n)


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
    from twin.physics.bench import run_benchmark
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
        from twin.sim.bench import closed_loop as run_closed_loop

        days = closed_loop_days if closed_loop_days is not None else (3.0 if quick else 30.0)
        for prefix, stem in (("closed_loop", "illinois-continental-120k"),
                             ("greenhouse_closed_loop", "glass-greenhouse")):
            r = run_closed_loop(DATA_DIR / f"{stem}.toml", days=days, controller="cascade")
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


def telemetry(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    hours: float = typer.Option(6.0, help="simulated hours of the demo-sized file (20 zones x 60 points at 1 Hz)"),
) -> None:
    """MCAP telemetry write and read/decode speed and bytes per point."""
    from twin.telemetry.bench import run_benchmark

    emit("canopy bench telemetry", run_benchmark(hours=hours), json_out=json_out)
