"""``canopy bench fleet``: generating the paper fleet's telemetry, and the live agents' CPU.

Targets: one simulated day of the whole paper fleet (``datasets/fleets/paper-fleet.toml``)
at 1 s sampling in at most 10 minutes on 2 cores; 30 live agents at 1 Hz with 1,800 points each
on at most one core (:func:`twin.edge.workload.run_benchmark`).

``paper_fleet_day_wall_s`` is reported only when the whole fleet was generated for exactly one
day; a run of a subset (``--facilities N``: the first N facilities) or of other ``--days`` reports
it as null and says so in ``note``, with the measured wall time, rates and the per-facility
figures (``per_facility``: points, wall seconds) from which scaling can be judged. Nothing is
extrapolated.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import typer

PAPER_FLEET = Path(__file__).resolve().parents[1] / "datasets" / "fleets" / "paper-fleet.toml"


def run_benchmark(*, days: float = 1.0, facilities: int = 0, workers: int = 2, edge_seconds: float = 10.0,
                  fleet_path: Path = PAPER_FLEET, show_progress: bool = False) -> dict[str, Any]:
    """Generate ``days`` of the fleet (the first ``facilities`` facilities; 0 = all) with
    ``workers`` processes into a temporary folder and measure it; then the live-agent benchmark
    for ``edge_seconds`` (0 = skip). See the module docstring for the figures."""
    from twin.fleetgen.generate import generate_fleet
    from twin.spec.fleet import load_fleet

    fl = load_fleet(fleet_path)
    ids = [e.id for e in fl.entries]
    chosen = ids if facilities <= 0 else ids[:facilities]
    full = len(chosen) == len(ids)
    with tempfile.TemporaryDirectory(prefix="canopy-fleet-bench-") as d:
        t0 = time.perf_counter()
        res = generate_fleet(fleet_path, days=days, out_dir=d, workers=workers,
                             facilities=None if full else chosen, show_progress=show_progress)
        wall = time.perf_counter() - t0
    points = sum(r["points"] * r["samples"] for r in res)
    size = sum(r["bytes"] for r in res)
    exact = full and abs(days - 1.0) < 1e-12
    fig: dict[str, Any] = {
        "paper_fleet_day_wall_s": wall if exact else None,
        "wall_s": wall,
        "facilities_run": len(chosen),
        "facilities_in_fleet": len(ids),
        "days": days,
        "workers": workers,
        "points_in_run": sum(r["points"] for r in res),
        "point_samples": points,
        "points_per_s": points / wall,
        "bytes_per_point": size / points if points else 0.0,
        "bytes": size,
        "note": ("the whole paper fleet for one day" if exact else
                 f"SUBSET/OTHER LENGTH: {len(chosen)} of {len(ids)} facilities for {days:g} days; the "
                 "full-fleet one-day wall time was not measured and is not extrapolated"),
        "per_facility": [{"id": r["facility_id"], "points": r["points"], "wall_s": round(r["wall_s"], 2)}
                         for r in res],
    }
    if edge_seconds > 0:
        from twin.edge.workload import run_benchmark as edge_bench

        e = edge_bench(seconds=edge_seconds)
        fig["live_agents_cpu_cores"] = e["live_agents_cpu_cores"]
        fig["live_agents"] = e["n_agents"]
        fig["live_agent_points"] = e["points_per_agent"]
    else:
        fig["live_agents_cpu_cores"] = None
    return fig


def bench(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    days: float = typer.Option(1.0, "--days", help="simulated days per facility"),
    facilities: int = typer.Option(0, "--facilities", help="only the first N facilities (0 = the whole fleet)"),
    workers: int = typer.Option(2, "--workers", help="worker processes"),
    edge_seconds: float = typer.Option(10.0, "--edge-seconds", help="wall seconds of the live-agent benchmark (0 = skip)"),
) -> None:
    """Paper-fleet telemetry generation (target: 1 day of the whole fleet at 1 s in <= 10 min on
    2 cores) and live-agent CPU (target: 30 agents x 1,800 points at 1 Hz on <= 1 core)."""
    from twin.figures import emit

    fig = run_benchmark(days=days, facilities=facilities, workers=workers, edge_seconds=edge_seconds,
                        show_progress=not json_out)
    per = fig.pop("per_facility")
    notes = [fig["note"]] + [f"  {p['id']}: {p['points']} points, {p['wall_s']} s" for p in per]
    if json_out:
        fig["per_facility"] = per
    emit("canopy bench fleet", fig, json_out=json_out, notes=notes)
