"""``canopy sites ...``: site KPIs and the peer ranking on stored telemetry (:mod:`backend.sites`).

Errors a user can cause (a bad window, an unknown facility) print one red line and exit with
status 2.
"""

from __future__ import annotations

import json
from contextlib import contextmanager

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from .cli_common import iso_time, migrated_engine

app = typer.Typer(help="Site benchmarking: KPIs per site and the ranking against peer groups.", no_args_is_help=True)
console = Console(soft_wrap=True)


@contextmanager
def _context():
    """The migrated engine's connection and the archive; backend errors become one red line, exit 2."""
    from .archive.store import open_store
    from .config import get_settings

    with migrated_engine() as engine:
        store = open_store(get_settings())
        with engine.connect() as conn:
            yield conn, store


def _n(v, fmt: str = ".3g") -> str:
    return "" if v is None else format(v, fmt)


@app.command("kpis")
def kpis_cmd(
    start: str = typer.Option(..., "--from", help="window start, ISO 8601 (whole minute)"),
    end: str = typer.Option(..., "--to", help="window end (exclusive), ISO 8601"),
    facility: str | None = typer.Option(None, "--facility", help="one facility id (default: all)"),
    as_json: bool = typer.Option(False, "--json", help="print the JSON document the API returns"),
) -> None:
    """KPIs per site for a window (HVAC energy per m² and per degree day, cost, water, VPD, alarms...)."""
    from . import sites

    s, e = iso_time(start, "--from"), iso_time(end, "--to")
    with _context() as (conn, store):
        doc = sites.clean(sites.kpis(conn, store, start=s, end=e, facility=facility))
    if as_json:
        print(json.dumps(doc))
        return
    t = Table(title=f"site KPIs {doc['start']} .. {doc['end']}")
    t.add_column("facility", no_wrap=True)
    for col in ("HVAC kWh/m²", "per 1000 DD", "USD/m²", "L/m²", "VPD σ kPa", "in band", "recovery min",
                "alarms /zone-mo", "down"):
        t.add_column(col, justify="right")
    for x in doc["sites"]:
        t.add_row(x["facility_id"], _n(x["hvac_kwh_m2"]), _n(x["hvac_kwh_m2_per_1000dd"]),
                  _n(x["energy_cost_usd_m2"]), _n(x["water_l_m2"]), _n(x["vpd_sigma_kpa"]), _n(x["vpd_in_band"], ".0%"),
                  _n(x["recovery_min"]), _n(x["alarms_per_zone_month"]), _n(x["downtime"], ".1%"))
    Console(width=max(console.width, 140)).print(t)


@app.command("rank")
def rank_cmd(
    start: str = typer.Option(..., "--from", help="window start, ISO 8601 (whole minute)"),
    end: str = typer.Option(..., "--to", help="window end (exclusive), ISO 8601"),
    as_json: bool = typer.Option(False, "--json", help="print the JSON document the API returns"),
) -> None:
    """Rank the sites against their peer groups and say why a site is behind."""
    from . import sites

    s, e = iso_time(start, "--from"), iso_time(end, "--to")
    with _context() as (conn, store):
        doc = sites.clean(sites.ranking(conn, store, start=s, end=e))
    if as_json:
        print(json.dumps(doc))
        return
    for line in sites.ranking_lines(doc):
        console.print(escape(line), highlight=False)
