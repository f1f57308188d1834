"""``canopy bench whatif``: a 30-day what-if of the shipped 30-zone facility (Illinois,
``illinois-continental-120k``) through the path users run.

Runs against the database the settings select: registers the shipped spec file if the facility
is not registered yet (``canopy facility register``), then times :func:`backend.whatif.launch_whatif`
(``whatif_wall_s``: validation, the stored queued row, both arms on the twin, progress updates,
the stored result) and, beside it, :func:`twin.whatif.run_whatif` alone on the same spec
(``twin_wall_s``; members split over processes as the backend does, ``workers=None``). The proposal raises every stage's day VPD target by 0.1 kPa. ``--members N``
adds N-1 parameter sets to the twin-only run (envelope UA scaled 0.8..1.2: the cost of an
ensemble). Numba compilation is loaded by a short untimed run first.

Then the truth-known calibration case of :mod:`backend.calibration_bench` with its defaults (a
1-zone Nevada room, 7 days of stored telemetry, 3 held out), unless ``--no-calibration``: its
figures (``calibrate_wall_s``, ``rmse_*``, ``relerr_*``, ...) are added under the same names.
"""

from __future__ import annotations

import resource
import time

import typer

from twin.figures import emit

FACILITY = "illinois-continental-120k"
START_NS = 1_751_328_000 * 10**9  # 2025-07-01T00:00Z


def _cpu() -> float:
    """CPU time of this process and its finished children (the member processes) [s]."""
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + ch.ru_utime + ch.ru_stime


def _proposal(spec):
    rec = next(iter(sorted({z.recipe for z in spec.zones if z.recipe})))
    cur = spec.recipes[rec]
    d = cur.model_dump(mode="json", by_alias=True)
    for s in d["stages"]:
        s["vpd_day_kpa"] = round(s["vpd_day_kpa"] + 0.1, 3)
    return cur, d


def bench(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    days: float = typer.Option(30.0, "--days", min=0.01, max=365, help="simulated days"),
    members: int = typer.Option(1, "--members", min=1, max=64, help="parameter sets of the twin-only run"),
    calibration: bool = typer.Option(True, "--calibration/--no-calibration",
                                     help="also the truth-known calibration case (canopy bench calibrate's defaults)"),
    calibration_days: float = typer.Option(10.0, "--calibration-days", min=2.0, max=31.0,
                                           help="simulated days of the calibration case (training + held-out)"),
    calibration_heldout_days: float = typer.Option(3.0, "--calibration-heldout-days", min=0.5, max=14.0,
                                                   help="held-out days of the calibration case"),
    series_overhead: bool = typer.Option(False, "--series-overhead/--no-series-overhead",
                                         help="also time run_whatif without its series (twin_noseries_wall_s)"),
) -> None:
    """What-if speed: `launch_whatif` on the registered 30-zone facility for 30 days (target <= 30 s on
    2 cores), and the twin-only `run_whatif` beside it; then (unless --no-calibration) the truth-known
    calibration case of `canopy bench calibrate`: calibrate_wall_s, held-out rmse_air_t_c, rmse_rh_pct,
    rmse_co2_ppm and the recovered parameters' relative errors (relerr_*)."""
    import numpy as np
    from sqlalchemy.orm import Session

    from twin.physics.facility import params_from_facility
    from twin.spec import Recipe
    from twin.spec.load import DATA_DIR
    from twin.whatif import run_whatif

    from .catalog import register_file
    from .db import migrate
    from .db.engine import get_engine
    from .whatif import launch_whatif, registered_spec

    engine = get_engine()
    migrate.check_migrated(engine)
    with Session(engine) as s:
        register_file(s, DATA_DIR / f"{FACILITY}.toml")
        s.commit()
        spec = registered_spec(s, FACILITY)
    cur, prop = _proposal(spec)
    run_whatif(spec, Recipe.model_validate(prop), current=cur, start_s=START_NS / 1e9, days=0.05, seed=0)
    t0, c0 = time.perf_counter(), _cpu()
    run = launch_whatif(engine, FACILITY, prop, days=days, seed=0, start_ns=START_NS, created_by="bench",
                        calibration=None)
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    fig: dict = {"facility": FACILITY, "zones": float(len(spec.zones)), "days": days,
                 "whatif_status": run.status, "whatif_wall_s": wall, "whatif_cpu_s": cpu}
    if run.status != "done":
        fig["whatif_error"] = run.error
    ref = (run.result or {}).get("series")
    if ref:
        fig.update(whatif_series_bytes=float(ref["bytes"]), whatif_series_rows=float(ref["rows"]),
                   whatif_series_period_s=float(ref["period_s"]))
    ens = None
    if members > 1:
        ua = params_from_facility(spec).params.ua_envelope_w_k
        ens = [{"ua_envelope_w_k": (ua * f).tolist()} for f in np.linspace(0.8, 1.2, members - 1)]
    t0, c0 = time.perf_counter(), _cpu()
    res = run_whatif(spec, Recipe.model_validate(prop), current=cur, start_s=START_NS / 1e9, days=days, seed=0,
                     ensemble=ens, workers=None)
    twin_wall, twin_cpu = time.perf_counter() - t0, _cpu() - c0
    if res.series is not None:
        from .whatif_series import encode

        t1 = time.perf_counter()
        encode(res.series, facility_id=FACILITY)
        fig["series_encode_s"] = time.perf_counter() - t1
    if series_overhead:
        t1, c1 = time.perf_counter(), _cpu()
        run_whatif(spec, Recipe.model_validate(prop), current=cur, start_s=START_NS / 1e9, days=days, seed=0,
                   ensemble=ens, workers=None, series_period_s=None)
        fig["twin_noseries_wall_s"], fig["twin_noseries_cpu_s"] = time.perf_counter() - t1, _cpu() - c1
    fig.update(twin_wall_s=twin_wall, twin_cpu_s=twin_cpu,
               twin_members=float(members), twin_batch=res.batch["mode"],
               twin_zones_per_environment=float(res.batch["zones_per_environment"]),
               twin_processes=float(res.batch.get("processes", 1)),
               energy_cost_diff=res.metrics["energy_cost"]["diff"]["value"])
    notes = ["whatif_*: backend.whatif.launch_whatif (the CLI/API path, nominal twin: no calibration), "
             "twin_*: twin.whatif.run_whatif alone",
             "*_cpu_s: CPU time of the process and its member processes (a machine shared with other work "
             "inflates wall, not CPU, time)",
             "whatif_series_*: the stored series of both arms (backend.whatif_series); series_encode_s: their "
             "Parquet encoding; twin_noseries_wall_s (--series-overhead): run_whatif without series"]
    if calibration:
        from .calibration_bench import measure

        cfig, cnotes = measure(days=calibration_days, heldout_days=calibration_heldout_days)
        fig.update(cfig)
        notes += [f"calibration: {n}" for n in cnotes]
    emit("canopy bench whatif", fig, json_out=json_out, notes=notes)
