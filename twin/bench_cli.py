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
        table.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
    console.print(table)
    for n in notes or []:
        console.print(n)


def twin(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    quick: bool = typer.Option(False, "--quick", help="3 days and 8 variants x 1 day instead of 30 days and 64 x 7"),
    synthetic: bool = typer.Option(False, "--synthetic", help="a synthetic 30-zone facility instead of the shipped Illinois one"),
    serial_batch: bool = typer.Option(False, "--serial-batch", help="run the batch on one core (default: numba threads on all cores)"),
) -> None:
    """Zone physics speed: a 30-zone facility for 30 days at the 10 s step with all equipment active
    (target <= 10 s wall on one core, < 1 GiB), and 64 variants for 7 days (target <= 60 s; numba threads
    over the variants unless --serial-batch)."""
    from twin.physics.bench import run_benchmark
    from twin.spec import load_facility
    from twin.spec.load import DATA_DIR

    fac = None if synthetic else load_facility(DATA_DIR / "illinois-continental-120k.toml")
    fig = run_benchmark(quick=quick, facility=fac, batch_threads="serial" if serial_batch else "parallel")
    fig["facility"] = "synthetic-30" if synthetic else "illinois-continental-120k"
    emit("canopy bench twin", fig, json_out=json_out,
         notes=["numba compile/cache load (compile_s) is excluded from the timed figures"])


def telemetry(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    hours: float = typer.Option(6.0, help="simulated hours of the demo-sized file (20 zones x 60 points at 1 Hz)"),
) -> None:
    """MCAP telemetry write and read/decode speed and bytes per point."""
    from twin.telemetry.bench import run_benchmark

    emit("canopy bench telemetry", run_benchmark(hours=hours), json_out=json_out)
