"""``canopy twin ...``: the facility twin from the command line."""

from __future__ import annotations

import json

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(help="The facility twin: psychrometrics, specs, simulation.", no_args_is_help=True)
console = Console()


@app.command()
def vpd(
    t_air_c: float = typer.Option(..., "--t", help="air temperature [°C]"),
    rh_pct: float = typer.Option(..., "--rh", help="relative humidity [%]"),
    t_leaf_c: float = typer.Option(None, "--t-leaf", help="leaf temperature [°C] for leaf VPD"),
    at_t_c: list[float] = typer.Option([], "--same-vpd-at", help="temperatures [°C] at which to print the RH keeping this VPD"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Vapour pressure deficit of an air state (paper eqs. 1-3) and the RH that keeps it at other temperatures (eq. 5; the issues call it eq. 7)."""
    from . import psychro

    out = {
        "t_air_c": t_air_c,
        "rh_pct": rh_pct,
        "e_s_kpa": float(psychro.saturation_vapour_pressure_kpa(t_air_c)),
        "vpd_air_kpa": float(psychro.vpd_air_kpa(t_air_c, rh_pct)),
        "dew_point_c": float(psychro.dew_point_c(t_air_c, rh_pct)),
    }
    if t_leaf_c is not None:
        out["vpd_leaf_kpa"] = float(psychro.vpd_leaf_kpa(t_leaf_c, t_air_c, rh_pct))
    out["same_vpd"] = [
        {"t_c": t, "rh_pct": float(psychro.rh_for_vpd(t, out["vpd_air_kpa"]))} for t in at_t_c
    ]
    if as_json:
        print(json.dumps(out))
        return
    table = Table("quantity", "value", "unit", title=f"{t_air_c:g} °C, {rh_pct:g} % RH")
    table.add_row("saturation vapour pressure", f"{out['e_s_kpa']:.4f}", "kPa")
    table.add_row("air VPD", f"{out['vpd_air_kpa']:.4f}", "kPa")
    if "vpd_leaf_kpa" in out:
        table.add_row(f"leaf VPD (leaf {t_leaf_c:g} °C)", f"{out['vpd_leaf_kpa']:.4f}", "kPa")
    table.add_row("dew point", f"{out['dew_point_c']:.2f}", "°C")
    for row in out["same_vpd"]:
        table.add_row(f"RH for same VPD at {row['t_c']:g} °C", f"{row['rh_pct']:.2f}", "%")
    console.print(table)
