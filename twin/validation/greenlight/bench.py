"""``canopy bench greenlight``: Canopy's twin side by side with GreenLight on the validation weeks.

Prints a per-case table (open loop: GreenLight's actuators replayed in Canopy; closed loop: each
model under its own control) and, with ``--json``, one object with the worst case of each target
figure and ``cases`` (the per-case rows of :func:`compare.compare_case`). Targets for later physics
work (reported, not enforced): open-loop air-T RMSE <= 1.0 K, RH RMSE <= 5 %RH, heating within 10 %;
closed-loop heating within 15 %, air-T RMSE <= 1.5 K.

GreenLight runs in its own venv (created on first use: ``.venv-greenlight``, see :mod:`env`), a week
takes minutes there; its outputs are cached under ``.gl/cache`` (``--fresh`` reruns them).
"""

from __future__ import annotations

import json

import typer

from twin.errors import SimulationError, SpecError

__all__ = ["bench", "summarise", "TARGETS"]

TARGETS = {"open_loop_air_t_rmse_c_max": 1.0, "open_loop_rh_rmse_pct_max": 5.0, "open_loop_heating_err_pct_max": 10.0,
           "closed_loop_heating_err_pct_max": 15.0, "closed_loop_air_t_rmse_c_max": 1.5}


def _max(vals):
    vals = [v for v in vals if v is not None]
    return max(vals) if vals else None


def summarise(rows: list[dict]) -> dict:
    """The worst case of each target figure over ``rows`` (None where no row of that mode)."""
    ol = [r for r in rows if r["mode"] == "open-loop"]
    cl = [r for r in rows if r["mode"] == "closed-loop"]

    def abs_err(r, k):
        e = r[k]["err_pct"]
        return None if e is None else abs(e)
    fig = {
        "open_loop_air_t_rmse_c_max": _max(r["air_t_c"]["rmse"] for r in ol),
        "open_loop_rh_rmse_pct_max": _max(r["rh_pct"]["rmse"] for r in ol),
        "open_loop_heating_err_pct_max": _max(abs_err(r, "heating_mj_m2") for r in ol),
        "closed_loop_heating_err_pct_max": _max(abs_err(r, "heating_mj_m2") for r in cl),
        "closed_loop_air_t_rmse_c_max": _max(r["air_t_c"]["rmse"] for r in cl),
    }
    fig["targets"] = dict(TARGETS)
    fig["targets_met"] = {k: (None if fig[k] is None else bool(fig[k] <= t)) for k, t in TARGETS.items()}
    return fig


def _table(rows: list[dict]) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table("case", "mode", "heat MJ/m2 C / GL (err %)", "lamp MJ/m2 C / GL", "transp kg/m2 C / GL",
              "air T mean C / GL [min..max]", "T RMSE / bias K", "RH mean C / GL", "RH RMSE / bias", "CO2 mean C / GL",
              title="canopy bench greenlight (C = Canopy, GL = GreenLight; hourly, spin-up day excluded)")

    def e(v):
        return "n/a" if v is None else f"{v:+.1f}"
    for r in rows:
        h, l, tr, a, rh, c = (r[k] for k in ("heating_mj_m2", "lamp_mj_m2", "transpiration_kg_m2", "air_t_c", "rh_pct",
                                             "co2_ppm"))
        t.add_row(r["case"], r["mode"], f"{h['canopy']:.2f} / {h['greenlight']:.2f} ({e(h['err_pct'])})",
                  f"{l['canopy']:.2f} / {l['greenlight']:.2f}", f"{tr['canopy']:.3f} / {tr['greenlight']:.3f}",
                  f"{a['canopy']['mean']:.1f} / {a['greenlight']['mean']:.1f} [{a['canopy']['min']:.1f}..{a['canopy']['max']:.1f} / "
                  f"{a['greenlight']['min']:.1f}..{a['greenlight']['max']:.1f}]",
                  f"{a['rmse']:.2f} / {a['bias']:+.2f}", f"{rh['canopy']['mean']:.0f} / {rh['greenlight']['mean']:.0f}",
                  f"{rh['rmse']:.1f} / {rh['bias']:+.1f}", f"{c['canopy']['mean']:.0f} / {c['greenlight']['mean']:.0f}")
    Console(width=220).print(t)


def bench(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    cases: list[str] = typer.Option(None, "--cases", help="cases to run (repeat or comma-separate): "
                                    "cold-lamps, maritime, hot-desert (default all)"),
    modes: str = typer.Option("open-loop,closed-loop", "--modes", help="open-loop, closed-loop or both"),
    days: float = typer.Option(None, "--days", min=0.05, max=8.0, help="simulated days of each case (default 8: "
                               "1 spin-up + 7 compared)"),
    spinup_h: float = typer.Option(24.0, "--spinup-h", min=0.0, max=168.0, help="hours left out at the start"),
    fresh: bool = typer.Option(False, "--fresh", help="rerun GreenLight even where a cached run exists"),
) -> None:
    """Canopy's twin vs GreenLight (Katzin 2021, 4 ha Venlo greenhouse) on three weather weeks: energy,
    air T / RH / CO2 and transpiration, open loop (GreenLight's actuators replayed) and closed loop
    (GreenLight's control rules ported to a Canopy policy)."""
    from twin.validation.greenlight.compare import MODES, compare_case
    from twin.validation.greenlight.env import GreenLightUnavailable
    from twin.validation.greenlight.weather import CASES

    names = [c.strip() for item in (cases or list(CASES)) for c in item.split(",") if c.strip()]
    bad = [n for n in names if n not in CASES]
    if bad:
        raise typer.BadParameter(f"expected among {sorted(CASES)}, found {bad}", param_hint="--cases")
    mode_list = tuple(m.strip() for m in modes.split(",") if m.strip())
    badm = [m for m in mode_list if m not in MODES]
    if badm or not mode_list:
        raise typer.BadParameter(f"expected open-loop and/or closed-loop, found {modes!r}", param_hint="--modes")
    if days is not None and spinup_h * 3600.0 >= days * 86400.0:
        raise typer.BadParameter(f"expected fewer spin-up hours than the run's {days * 24:g} h, found {spinup_h:g}",
                                 param_hint="--spinup-h")
    rows = []
    try:
        for n in names:
            rows += compare_case(n, modes=mode_list, days=days, spinup_s=spinup_h * 3600.0, fresh=fresh)
    except GreenLightUnavailable as exc:
        typer.echo(f"canopy bench greenlight: {exc}", err=True)
        raise typer.Exit(2) from None
    except (SpecError, SimulationError) as exc:
        typer.echo(f"canopy bench greenlight: {exc}", err=True)
        raise typer.Exit(1) from None
    fig = summarise(rows)
    fig["cases"] = rows
    if json_out:
        print(json.dumps(fig, default=float))
        return
    _table(rows)
    from rich.console import Console

    con = Console()
    for k, t in TARGETS.items():
        v = fig[k]
        con.print(f"{k}: {'not measured' if v is None else f'{v:.3g}'} (target <= {t:g})")


if __name__ == "__main__":  # python -m twin.validation.greenlight.bench
    typer.run(bench)
