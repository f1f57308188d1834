"""``canopy bench sites``: how long benchmarking and the priors take on the stored data.

Runs against the database and archive the settings select (whatever telemetry is stored; e.g.
after ``canopy demo`` or ``canopy ingest`` of a generated fleet): the KPIs of every facility and
the ranking for ``--from``/``--to``, then the three priors (PID for ``--equipment-model``, VPD for
``--crop``/``--stage``, seasonal for ``--climate-zone``). Each is timed twice: ``*_wall_s`` the
first call (the PID prior's first call includes the relay tuning and writes the cache),
``*_again_wall_s`` the second. ``zone_minutes`` is the number of zone-minutes in the window.
Nothing is extrapolated.
"""

from __future__ import annotations

import time
from datetime import datetime, timezone

import typer


def _time(text: str) -> datetime:
    dt = datetime.fromisoformat(text)
    return dt if dt.tzinfo is not None else dt.replace(tzinfo=timezone.utc)


def bench(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    start: str = typer.Option(..., "--from", help="window start, ISO 8601 (whole minute)"),
    end: str = typer.Option(..., "--to", help="window end (exclusive), ISO 8601"),
    equipment_model: str = typer.Option("rtu-10ton-gas", "--equipment-model", help="model of the PID prior"),
    crop: str = typer.Option("lettuce", "--crop", help="crop of the VPD prior"),
    stage: str = typer.Option("grow-out", "--stage", help="stage of the VPD prior"),
    climate_zone: str = typer.Option("5A", "--climate-zone", help="climate zone of the seasonal prior"),
) -> None:
    """Wall time of site KPIs, the ranking and the fleet priors on the stored telemetry."""
    from twin.figures import emit

    from . import sites
    from .archive.store import open_store
    from .db.engine import get_engine

    s, e = _time(start), _time(end)
    engine = get_engine()
    store = open_store()
    fig: dict = {}
    with engine.connect() as conn:
        def timed(name, fn):
            t0 = time.perf_counter()
            out = fn()
            fig[f"{name}_wall_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            fn()
            fig[f"{name}_again_wall_s"] = time.perf_counter() - t0
            return out

        k = timed("kpis", lambda: sites.kpis(conn, store, start=s, end=e))
        r = timed("ranking", lambda: sites.ranking(conn, store, start=s, end=e))
        timed("pid_prior", lambda: sites.pid_prior(conn, store, equipment_model=equipment_model))
        v = timed("vpd_prior", lambda: sites.vpd_prior(conn, store, crop=crop, stage=stage))
        timed("seasonal_prior", lambda: sites.seasonal_prior(conn, store, climate_zone=climate_zone))
    fig["facilities"] = len(k["sites"])
    fig["zones"] = sum(x["zones"] for x in k["sites"])
    fig["zone_minutes"] = fig["zones"] * k["minutes"]
    fig["ranked"] = len(r["ranking"])
    fig["vpd_prior_zone_days"] = v.get("zone_days_read")
    emit("canopy bench sites", fig, json_out=json_out,
         notes=[f"window {k['start']} .. {k['end']}; stored data of the configured database"])
