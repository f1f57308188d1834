"""``canopy twin ...``: the facility twin from the command line."""

from __future__ import annotations

import json
from pathlib import Path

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


@app.command()
def simulate(
    facility: Path = typer.Option(..., "--facility", exists=True, dir_okay=False, help="facility spec TOML"),
    days: float = typer.Option(1.0, min=0.001, max=366, help="simulated days"),
    out: Path = typer.Option(Path("run.parquet"), help="output Parquet file (one row per sample and zone: zone state, "
                             "actuator fractions, outdoor weather; replayable with --controller open-loop --actions)"),
    controller: str = typer.Option("baseline", help="baseline | cascade | open-loop"),
    actions: Path = typer.Option(None, exists=True, dir_okay=False,
                                 help="recorded actuator signals (CSV/Parquet) for --controller open-loop"),
    start: str = typer.Option("2025-07-01T00:00:00Z", help="start time (ISO 8601, UTC)"),
    seed: int = typer.Option(0, help="seed of weather and forecast errors"),
    control_period_s: float = typer.Option(60.0, help="control period [s] (physics step is 10 s)"),
    weather: Path = typer.Option(None, "--weather", dir_okay=False,
                                 help="weather file: .epw (EnergyPlus), .csv (TMY3, or the Canopy weather CSV: "
                                      "time,t_air_c,rh_pct,ghi_w_m2,wind_m_s[,t_sky_c,co2_ppm]; docs/weather.md); "
                                      "default: generated from the facility's climate normals with --seed"),
) -> None:
    """Simulate a facility under a controller and write columnar results with units."""
    import math
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from .sim import FacilityEnv
    from .sim.policies import make_policy
    from .sim.runner import run_episode, write_parquet
    from .spec import load_facility

    from .errors import DomainError
    from .weather.series import to_epoch_s

    try:
        start_s = to_epoch_s(start)
    except ValueError:
        raise DomainError(f"--start: expected an ISO 8601 time such as 2025-07-01T00:00:00Z, found {start!r}") from None
    spec = load_facility(facility)
    series = None
    if weather is not None:
        from .weather.files import load_weather

        end_s = start_s + math.ceil(days * 86400.0 / control_period_s) * control_period_s  # as FacilityEnv
        loc = spec.location
        series = load_weather(weather, start_s=start_s, end_s=end_s, latitude_deg=loc.latitude_deg,
                              longitude_deg=loc.longitude_deg, elevation_m=loc.elevation_m)
        if series.t_sky_c is not None:
            console.print(f"note: {weather}: column t_sky_c is checked but not used (the zone physics has no "
                          "long-wave exchange with the sky)")
    env = FacilityEnv(spec, start_utc=start_s, days=days, seed=seed, control_period_s=control_period_s,
                      weather=series)
    policy = make_policy(controller, env, actions_path=actions)
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.percentage:>5.1f} %"),
                  TimeRemainingColumn(), console=console) as bar:
        task = bar.add_task(f"{spec.id} ({env.n_zones} zones, {days:g} d, {controller})", total=env.n_control)
        res = run_episode(env, policy, seed=seed, progress=lambda k, n: bar.update(task, completed=k))
    write_parquet(res, out, facility_id=spec.id, meta={"canopy.controller": controller, "canopy.seed": seed,
                                                       "canopy.start": start, "canopy.days": days,
                                                       "canopy.weather": str(weather) if weather else "normals"})
    e = {k: float(res[k][-1].sum()) for k in ("e_hvac_kwh", "e_lights_kwh", "water_use_l")}
    console.print(f"wrote {out}: {res['time_s'].size} samples x {env.n_zones} zones in {res['wall_s']:.1f} s; "
                  f"HVAC {e['e_hvac_kwh']:.0f} kWh, lights {e['e_lights_kwh']:.0f} kWh, water {e['water_use_l']:.0f} L, "
                  f"cost ${res['cost_usd']:.0f}")
