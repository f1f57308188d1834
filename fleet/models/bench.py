"""``canopy bench models``: the shared zone-response model and its transfer to a held-out facility.

Runs :func:`fleet.models.transfer.run_transfer_benchmark` (protocol in that module): the fleet
prior's training wall time and validation error against persistence, and per held-out
facility the epochs and training wall time to the target validation error with and without the
fleet prior (``transfer_speedup``, ``time_reduction``), against the paper's "60–70 % faster".
"""

from __future__ import annotations

from pathlib import Path

import typer

from .transfer import DEMO_FLEET, run_transfer_benchmark


def bench(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    fleet: Path = typer.Option(DEMO_FLEET, "--fleet", help="fleet TOML file"),
    facility: list[str] = typer.Option([], "--facility", help="only these facilities form the fleet (repeatable)"),
    holdout: list[str] = typer.Option([], "--holdout", help="facilities held out in turn (default: every one)"),
    fleet_days: float = typer.Option(6.0, "--fleet-days", help="training days per fleet facility [day]"),
    few_days: float = typer.Option(2.0, "--few-days", help="training days of the new facility [day]"),
    val_days: float = typer.Option(2.0, "--val-days", help="held-out validation days at the end [day]"),
    fleet_epochs: int = typer.Option(30, "--fleet-epochs", help="epochs of the fleet prior"),
    max_epochs: int = typer.Option(40, "--max-epochs", help="epochs of scratch and fine-tune runs"),
    seed: int = typer.Option(0, "--seed", help="weights and batch order"),
    threads: int = typer.Option(1, "--threads", help="torch threads"),
) -> None:
    """Fleet zone-response model: training wall time, validation error vs persistence, transfer speed-up."""
    from rich.console import Console

    from twin.errors import TwinError
    from twin.figures import emit

    err = Console(stderr=True)
    try:
        fig = run_transfer_benchmark(fleet_path=fleet, facilities=facility or None, holdout=holdout or None,
                                     fleet_days=fleet_days, few_days=few_days, val_days=val_days,
                                     fleet_epochs=fleet_epochs, max_epochs=max_epochs, seed=seed, threads=threads,
                                     progress=None if json_out else (lambda m: err.print(m)))
    except TwinError as exc:
        err.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2)
    rows = fig.pop("per_facility")
    skill = fig.pop("fleet_val_skill")
    notes = [f"fleet prior skill (RMSE / persistence RMSE): " + ", ".join(f"{k} {v:.3f}" for k, v in skill.items())]
    for r in rows:
        notes.append(f"  {r['facility']}: target {r['target_val_error']:.3f}; scratch {r['scratch_epochs']} epochs, "
                     f"fine-tune {r['finetune_epochs']} (zero-shot {r['zero_shot_val_error']:.3f}); best scratch "
                     f"{r['scratch_best_val_error']:.3f}, best fine-tune {r['finetune_best_val_error']:.3f}")
    if json_out:
        fig["fleet_val_skill"] = skill
        fig["per_facility"] = rows
    emit("canopy bench models", fig, json_out=json_out, notes=notes)
