"""``canopy calibrate ...``: fit a facility's twin to its stored telemetry (:mod:`backend.calibration`).

``run`` fits and stores a new version (progress on stderr), ``list`` shows a facility's versions,
``show`` one calibration. Errors a user can cause (unknown facility, a bad window, no data, too
few samples) print one red line and exit with status 2.
"""

from __future__ import annotations

import json
from datetime import datetime, timezone

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from .cli_common import err_console, iso_time, migrated_engine, migrated_session

app = typer.Typer(help="Calibrated twins: fit a facility twin's physical parameters to its telemetry.",
                  no_args_is_help=True)
console = Console(soft_wrap=True)
NS = 1_000_000_000


def _time_ns(text: str, name: str) -> int:
    return int(round(iso_time(text, name).timestamp())) * NS


def _default_window(engine, facility: str, heldout_days: float) -> tuple[int, int]:
    """Training window when --from/--to are not given: all stored rollups of the facility but the
    last ``heldout_days`` days (at most 31 days in all)."""
    import sqlalchemy as sa

    from .calibration import DAY_NS, MINUTE_NS, BadCalibrationRequest

    with engine.connect() as conn:
        lo, hi = conn.execute(sa.text(
            "SELECT min(r.bucket), max(r.bucket) FROM rollup_1m r JOIN points p ON p.id = r.point_id "
            "JOIN zones z ON z.id = p.zone_id WHERE z.facility_id = :f"), {"f": facility}).one()
    if lo is None:
        raise BadCalibrationRequest(f"facility {facility!r}: no stored telemetry (rollup_1m is empty for it)")
    a = int(lo.timestamp()) * NS
    end = (int(hi.timestamp()) * NS // MINUTE_NS + 1) * MINUTE_NS
    a = max(a, end - 31 * DAY_NS)
    b = end - int(round(heldout_days * 1440)) * MINUTE_NS
    return a, b


@app.command("run")
def run(
    facility: str = typer.Option(..., "--facility", help="facility id"),
    start: str = typer.Option(None, "--from", help="training start, ISO 8601 (whole minute); default: first data"),
    end: str = typer.Option(None, "--to", help="training end (exclusive); default: last data minus the held-out days"),
    heldout_days: float = typer.Option(3.0, "--heldout-days", min=0.0, max=14.0,
                                       help="days after --to kept out of the fit for held-out errors"),
    params: str = typer.Option(None, "--params", help="comma-separated PARAM_SPECS names (default: UA, capacitance, "
                                                      "infiltration, cooling COP, stomatal resistance)"),
    seed: int = typer.Option(0, "--seed", min=0, help="seed of the ensemble draw"),
    max_nfev: int = typer.Option(12, "--max-nfev", min=1, max=200, help="most optimiser iterations"),
    spinup_h: float = typer.Option(6.0, "--spinup-h", min=0.0, max=48.0,
                                   help="hours at the start excluded from the fit (mass temperature, loops settle)"),
    spec: str = typer.Option(None, "--spec", help="the spec file the facility was registered from, when it is not "
                                                  "a shipped one (checked against the catalogue's sha256)"),
    json_out: bool = typer.Option(False, "--json", help="print the stored calibration as one JSON object"),
) -> None:
    """Fit the facility's twin to its stored telemetry and store a new calibration version.

    A facility imported from a greenhouse climate computer's export (``canopy ingest --csv`` with
    ``[records]`` for vents, screen, lamps, pipe temperature, outdoor T and radiation) is replayed
    open loop from those records; the report names every actuator the export lacks and the
    parameters it leaves unidentified."""
    from .calibration import calibrate_facility, calibration_dict

    names = [p.strip() for p in params.split(",") if p.strip()] if params else None
    with migrated_engine() as engine:
        if (start is None) != (end is None):
            raise typer.BadParameter("give both --from and --to, or neither", param_hint="--from/--to")
        if start is None:
            a, b = _default_window(engine, facility, heldout_days)
        else:
            a, b = _time_ns(start, "--from"), _time_ns(end, "--to")
        cal = calibrate_facility(engine, facility, train_from_ns=a, train_to_ns=b, heldout_days=heldout_days,
                                 params=names, seed=seed, max_nfev=max_nfev, spinup_h=spinup_h,
                                 progress=lambda m: err_console.print(escape(m)), spec_path=spec)
    d = calibration_dict(cal, full=True)
    if json_out:
        print(json.dumps(d, default=str))
        return
    _print(d)


def _print(d: dict) -> None:
    console.print(f"calibration {d['id']}: facility {d['facility_id']} version {d['version']} "
                  f"({d['code_version']}, {d['git_commit'] or 'no git commit'})")
    rep = d.get("report") or {}
    why = {u["param"]: u["why"] for u in d["unidentified"]}
    t = Table("parameter", "spec", "fitted", "sd", "identified", title="parameters (SI units)")
    zones = rep.get("zones") or []
    for k, v in d["params"].items():
        spec = rep.get("spec", {}).get(k, [None] * len(v))
        for i, x in enumerate(v):
            label = f"{k}[{zones[i]}]" if i < len(zones) else f"{k}[{i}]"
            sd = rep.get("sd", {}).get(label)
            t.add_row(label, _f(spec[i] if i < len(spec) else None), _f(x), _f(sd),
                      "no" if label in why else ("yes" if label in rep.get("fitted", []) else "not fitted"))
    console.print(t)
    for m in rep.get("missing_actuators", []):
        console.print(escape(f"missing actuator channel: {m['zone']}/{m['channel']} (zone has {m['equipment']}); "
                             f"replayed off; not fitted: {', '.join(m['params'])}"), highlight=False)
    for c in rep.get("dropped_channels", []):
        console.print(escape(f"residuals dropped: {c['channel']}: {c['why']}"), highlight=False)
    e = Table("quantity", "held-out RMSE", "bias", "spec twin RMSE", title="held-out errors")
    held, spec = d["errors"].get("heldout", {}), d["errors"].get("heldout_spec", {})
    for k, v in held.items():
        if "rmse" in v:
            e.add_row(k, _f(v["rmse"]), _f(v["bias"]), _f(spec.get(k, {}).get("rmse")))
        elif "error_pct" in v:
            e.add_row(k + " [%]", _f(v["error_pct"]), "", _f(spec.get(k, {}).get("error_pct")))
    console.print(e)
    for u in d["unidentified"]:
        console.print(escape(f"not identified: {u['param']}: {u['why']}"), highlight=False)


def _f(x) -> str:
    return "n/a" if x is None else f"{x:.4g}"


@app.command("list")
def list_(facility: str = typer.Option(..., "--facility", help="facility id"),
          json_out: bool = typer.Option(False, "--json", help="print a JSON list")) -> None:
    """A facility's calibrations, newest first."""
    from .calibration import calibration_dict, list_calibrations

    with migrated_session() as s:
        rows = [calibration_dict(c, full=False) for c in list_calibrations(s, facility)]
    if json_out:
        print(json.dumps(rows, default=str))
        return
    t = Table("id", "version", "created", "train from", "train to", "held-out T RMSE [°C]", "status",
              title=f"calibrations of {facility}")
    for r in rows:
        held = (r["errors"] or {}).get("heldout", {}).get("air_t_c", {})
        t.add_row(str(r["id"]), str(r["version"]), str(r["created_at"]),
                  datetime.fromtimestamp(r["train_start_ns"] / NS, tz=timezone.utc).isoformat(),
                  datetime.fromtimestamp(r["train_end_ns"] / NS, tz=timezone.utc).isoformat(),
                  _f(held.get("rmse")), r["status"])
    console.print(t)


@app.command("show")
def show(calibration_id: int = typer.Argument(..., help="calibration id", min=1),
         json_out: bool = typer.Option(False, "--json", help="print one JSON object")) -> None:
    """One calibration: fitted parameters, held-out errors, what could not be identified."""
    from .calibration import calibration_dict, get_calibration

    with migrated_session() as s:
        d = calibration_dict(get_calibration(s, calibration_id), full=True)
    if json_out:
        print(json.dumps(d, default=str))
        return
    _print(d)


if __name__ == "__main__":
    app()
