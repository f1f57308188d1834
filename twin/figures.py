"""Printing benchmark figures: one table, or one JSON object with ``--json`` (every
``canopy bench`` command)."""

from __future__ import annotations

import json
import os

from rich.console import Console
from rich.table import Table

__all__ = ["emit"]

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
