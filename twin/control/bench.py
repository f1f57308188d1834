"""``canopy bench control``: the before/after study of :mod:`twin.control.study`.

The lead wires :func:`bench` into the CLI as ``canopy bench control``. Without ``--json`` it
prints the table (paper Tables IV-VI shape) and the mechanism lines; with ``--json`` one JSON
object with ``wall_s`` and ``rows`` (facility, season, controller, hvac_kwh, energy_cost,
water_l, vpd_sigma_kpa, recovery_min, alarms_per_month, conflict_min, and more), plus
``ablation``, ``settings`` and ``tuning``.
"""

from __future__ import annotations

import typer

from twin.control.study import format_table, run_study, to_json

__all__ = ["bench"]


def bench(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    days: float = typer.Option(30.0, "--days", help="simulated days per run"),
    ablation_days: float = typer.Option(7.0, "--ablation-days",
                                        help="simulated days of each ablation run"),
    seed: int = typer.Option(0, "--seed", help="weather and forecast seed"),
) -> None:
    """Baseline vs cascade on Nevada, Illinois and Florida, summer and winter."""
    result = run_study(days=days, seed=seed, ablation_days=ablation_days)
    typer.echo(to_json(result) if json_out else format_table(result))
