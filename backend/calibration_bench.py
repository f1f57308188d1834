"""``canopy bench calibrate``: the truth-known calibration case, timed on the path users run.

A simulated facility (``--template`` of ``datasets/facilities``, ``--zones`` zones, its
climate-normals station) is generated for ``--days`` days (default 10, 60 s samples, fault-free
unless ``--faults``) by the fleet generator with *perturbed* true parameters (UA x1.3, thermal
capacitance x0.8, infiltration x1.5 of the spec: :data:`twin.calibration.truth.DEFAULT_PERTURBATION`).

``--path db`` (default): the file is registered and ingested into the configured database and
archive (``canopy ingest``'s pipeline; facility id ``--facility-id``, replaced if present) and
calibrated with :func:`backend.calibration.calibrate_facility` from the spec defaults on the
first ``days - heldout`` days, held-out errors on the last ``--heldout-days`` (default 3).
``--path twin``: the same file read directly (:func:`twin.calibration.truth.observations_from_file`)
and :func:`twin.calibration.calibrate` (no database), labelled as such.

Figures: ``calibrate_wall_s`` (the calibration alone, not generation or ingest),
``generate_wall_s``, ``ingest_wall_s``, held-out ``rmse_*`` / ``bias_*`` per minute and of
15-minute means, the spec twin's held-out RMSE for comparison, energy errors, and per fitted
parameter with a known truth ``relerr_<name>[zone]`` = (fitted - true) / true, plus the list
of parameters reported as not identified. Nothing is tuned to the targets; nothing extrapolated.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import typer

NS = 1_000_000_000


def _fleet_toml(template: Path, *, fid: str, zones: int, start_utc: str, seed: int) -> str:
    from twin.spec.load import load_facility

    species = [z.crop.species for z in load_facility(template).zones[:zones] if z.crop is not None]
    crop = f'crop = "{species[0]}"\n' if species else ""
    return (f'name = "bench-calibrate"\nseed = {seed}\nstart_utc = "{start_utc}"\n\n[[facilities]]\n'
            f'id = "{fid}"\ntemplate = "{template.as_posix()}"\nzones = {zones}\n{crop}')


def measure(*, path: str = "db", template: str = "nevada-desert-40k", zones: int = 1, days: float = 10.0,
            heldout_days: float = 3.0, faults: bool = False, facility_id: str = "bench-calibrate",
            max_nfev: int = 12, start_utc: str = "2025-06-02T00:00:00Z") -> tuple[dict, list[str]]:
    """The truth-known calibration case (module docstring): its figures and notes.

    Also the calibration half of ``canopy bench whatif`` (:mod:`backend.whatif_bench`)."""
    import numpy as np

    from twin.calibration.truth import (DEFAULT_PERTURBATION, generate_truth_known, generator_weather,
                                        observations_from_file, recovery_errors)
    from twin.sensors.faults import FaultRates
    from twin.spec.fleet import load_fleet

    if path not in ("db", "twin"):
        raise typer.BadParameter(f"expected 'db' or 'twin', found {path!r}", param_hint="--path")
    if heldout_days >= days - 1:
        raise typer.BadParameter(f"expected fewer than days - 1 = {days - 1:g} held-out days, found {heldout_days:g}",
                                 param_hint="--heldout-days")
    root = Path(__file__).resolve().parents[1] / "datasets" / "facilities"
    tpl = root / f"{template}.toml"
    if not tpl.is_file():
        have = sorted(p.stem for p in root.glob("*.toml") if p.stem not in ("recipes", "equipment-templates"))
        raise typer.BadParameter(f"expected one of {have}, found {template!r}", param_hint="--template")
    fig: dict = {}
    notes: list[str] = []
    with tempfile.TemporaryDirectory(prefix="canopy-bench-calibrate-") as tmp:
        fleet_path = Path(tmp) / "fleet.toml"
        fleet_path.write_text(_fleet_toml(tpl, fid=facility_id, zones=zones, start_utc=start_utc, seed=20261217))
        entry = load_fleet(fleet_path).entries[0]
        t0 = time.perf_counter()
        mcap, _ = generate_truth_known(entry, days=days, out_dir=Path(tmp) / "out",
                                           rates=FaultRates() if faults else None, sample_period_s=60)
        fig["generate_wall_s"] = time.perf_counter() - t0
        start_ns = int(round(entry.start_utc.timestamp())) * NS
        n_min = int(round(days * 1440))
        train_to_ns = start_ns + (n_min - int(round(heldout_days * 1440))) * 60 * NS
        if path == "db":
            from sqlalchemy.orm import Session

            from .archive.store import open_store
            from .calibration import calibrate_facility
            from .catalog import register_spec_toml
            from .db import migrate
            from .db.engine import get_engine
            from .ingest import ingest_file

            engine = get_engine()
            migrate.check_migrated(engine)
            store = open_store()
            t0 = time.perf_counter()
            with Session(engine) as s, s.begin():
                register_spec_toml(s, entry.spec_toml, source=f"{fleet_path}: {facility_id}", replace=True)
            ingest_file(mcap, engine=engine, store=store, source="cli")
            fig["ingest_wall_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            cal = calibrate_facility(engine, facility_id, train_from_ns=start_ns, train_to_ns=train_to_ns,
                                     heldout_days=heldout_days, store=store, max_nfev=max_nfev)
            fig["calibrate_wall_s"] = time.perf_counter() - t0
            params, errors, unidentified, report = cal.params, cal.errors, cal.unidentified, cal.report
            zone_ids = [z.id for z in entry.facility.zones]
            fig["calibration_id"] = cal.id
            fig["calibration_version"] = cal.version
            notes.append("path: stored telemetry in PostgreSQL (rollup_1m), backend.calibration.calibrate_facility")
        else:
            from twin.calibration import calibrate

            obs, meta = observations_from_file(mcap, entry.facility)
            w = generator_weather(entry.facility, start_s=obs.t_s[0], days=days, seed=int(meta["seed"]))
            t0 = time.perf_counter()
            res = calibrate(entry.facility, obs, weather=w, heldout_days=heldout_days, max_nfev=max_nfev)
            fig["calibrate_wall_s"] = time.perf_counter() - t0
            params, errors, unidentified, report = res.params, res.errors, res.unidentified, res.report
            zone_ids = res.zone_ids
            notes.append("path: twin level (telemetry file read directly, no database)")
    held, spec = errors.get("heldout", {}), errors.get("heldout_spec", {})
    for key, short in (("air_t_c", "air_t_c"), ("rh_pct", "rh_pct"), ("co2_ppm", "co2_ppm")):
        for suffix in ("", "_15min"):
            e = held.get(key + suffix, {})
            fig[f"rmse_{short}{suffix}"] = e.get("rmse")
            fig[f"bias_{short}{suffix}"] = e.get("bias")
            fig[f"spec_rmse_{short}{suffix}"] = spec.get(key + suffix, {}).get("rmse")
    fig["rmse_energy_kwh_per_h"] = held.get("energy_kwh_per_h", {}).get("rmse")
    fig["bias_energy_kwh_per_h"] = held.get("energy_kwh_per_h", {}).get("bias")
    fig["energy_total_error_pct"] = held.get("energy_total", {}).get("error_pct")
    fig["spec_energy_total_error_pct"] = spec.get("energy_total", {}).get("error_pct")
    # true value of every fitted parameter: the spec's times its factor (1: not perturbed)
    from twin.calibration.truth import true_values

    known = true_values(entry.facility, {n: DEFAULT_PERTURBATION.get(n, 1.0) for n in params})
    for k, v in recovery_errors(params, {k: np.asarray(v) for k, v in known.items()}, zone_ids).items():
        fig[f"relerr_{k}"] = v
    for k, v in (report.get("rel_sd") or {}).items():
        fig[f"rel_sd_{k}"] = v
    fig["unidentified"] = ", ".join(u["param"] for u in unidentified) or "none"
    fig["replays"] = report.get("replays")
    fig["variants"] = report.get("variants")
    fig["nfev"] = report.get("nfev")
    notes += [f"truth: {DEFAULT_PERTURBATION} x spec; {template}, {zones} zone(s), {days:g} days of 60 s "
              f"telemetry ({'default faults' if faults else 'fault-free'}), {heldout_days:g} held out",
              "targets (issue): held-out air T RMSE <= 0.5 degC, RH <= 3 %RH, CO2 <= 50 ppm; *_15min: "
              "15-minute means (the minute errors include the replay's switching phase)"]
    notes += [f"not identified: {u['param']}: {u['why']}" for u in unidentified]
    return fig, notes



def measure_legacy_csv(*, days: float = 10.0, heldout_days: float = 3.0, max_nfev: int = 12,
                       facility_id: str = "bench-gh-csv", start_utc: str = "2025-10-06T00:00:00Z") -> tuple[dict, list[str]]:
    """The truth-known greenhouse export case (:mod:`twin.calibration.greenhouse_case`): compartment 1
    of the glass greenhouse simulated with scaled air -> cover convection (``cover_h_in_scale``:
    the glazing is a cover node), capacitance, infiltration and pipe conductance,
    written as a messy 10-minute climate-computer export without its lamp column (and, as usual, no
    CO2 dosing channel), imported with the legacy CSV importer into the configured database and
    calibrated from it (open-loop replay of the recorded vents, screen, pipe temperature, outdoor T
    and radiation)."""
    from datetime import datetime

    from sqlalchemy.orm import Session

    from twin.calibration.greenhouse_case import (MAP_TOML, PERTURBATION, one_compartment_spec,
                                                  simulate_compartment, write_export)
    from twin.spec.load import load_facility

    from .archive.store import open_store
    from .calibration import calibrate_facility
    from .catalog import register_spec_toml
    from .db import migrate
    from .db.engine import get_engine
    from .ingest.legacy import import_csv

    if heldout_days >= days - 1:
        raise typer.BadParameter(f"expected fewer than days - 1 = {days - 1:g} held-out days, found {heldout_days:g}",
                                 param_hint="--heldout-days")
    start_s = datetime.fromisoformat(start_utc.replace("Z", "+00:00")).timestamp()
    fig: dict = {}
    with tempfile.TemporaryDirectory(prefix="canopy-bench-calibrate-csv-") as tmp:
        d = Path(tmp)
        spec_path = d / f"{facility_id}.toml"
        spec_path.write_bytes(one_compartment_spec(facility_id))
        fac = load_facility(spec_path)
        t0 = time.perf_counter()
        run = simulate_compartment(fac, start_s=start_s, days=days)
        export = write_export(run, d / "export.csv")
        (d / "map.toml").write_text(MAP_TOML, encoding="utf-8")
        fig["generate_wall_s"] = time.perf_counter() - t0
        engine = get_engine()
        migrate.check_migrated(engine)
        store = open_store()
        t0 = time.perf_counter()
        with Session(engine) as s, s.begin():
            register_spec_toml(s, spec_path.read_bytes(), source=str(spec_path), replace=True)
        imp = import_csv([export], facility_id=facility_id, map_path=d / "map.toml", engine=engine, store=store)
        fig["import_wall_s"] = time.perf_counter() - t0
        fig["import_status"] = imp.status
        a = int(round(start_s)) * NS
        b = a + int(round((days - heldout_days) * 1440)) * 60 * NS
        t0 = time.perf_counter()
        cal = calibrate_facility(engine, facility_id, train_from_ns=a, train_to_ns=b, heldout_days=heldout_days,
                                 store=store, max_nfev=max_nfev, spec_path=str(spec_path))
        fig["calibrate_wall_s"] = time.perf_counter() - t0
    held, spec = cal.errors.get("heldout", {}), cal.errors.get("heldout_spec", {})
    for key in ("air_t_c", "rh_pct", "co2_ppm"):
        fig[f"rmse_{key}"] = held.get(key, {}).get("rmse")
        fig[f"bias_{key}"] = held.get(key, {}).get("bias")
        fig[f"spec_rmse_{key}"] = spec.get(key, {}).get("rmse")
    rep_ = cal.report
    for label in rep_.get("fitted", []):
        name = label.split("[")[0]
        true = run["truth"].get(name, rep_["spec"][name])[0]
        fig[f"relerr_{label}"] = cal.params[name][0] / true - 1.0
        fig[f"spec_relerr_{label}"] = rep_["spec"][name][0] / true - 1.0
        fig[f"rel_sd_{label}"] = rep_["rel_sd"][label]
    fig["unidentified"] = ", ".join(u["param"] for u in cal.unidentified) or "none"
    fig["replays"] = rep_.get("replays")
    fig["calibration_id"] = cal.id
    notes = [f"truth: {PERTURBATION} x spec; compartment 1 of glass-greenhouse, {days:g} days of 10-minute export "
             f"from {start_utc}, {heldout_days:g} held out; no lamp column, no CO2 dosing channel",
             "path: canopy ingest --csv (import_csv) into PostgreSQL, then calibrate_facility (open-loop replay)"]
    notes += [f"not identified: {u['param']}: {u['why']}" for u in cal.unidentified]
    notes += [f"residuals dropped: {c['channel']}: {c['why']}" for c in rep_.get("dropped_channels", [])]
    return fig, notes


def bench(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    case: str = typer.Option("simulated", "--case", help="simulated: a fleet-generator room (default); legacy-csv: a "
                                                        "greenhouse compartment's 10-minute export imported with "
                                                        "canopy ingest --csv (--template, --zones, --faults, "
                                                        "--path and --start do not apply)"),
    path: str = typer.Option("db", "--path", help="db: stored telemetry in PostgreSQL (users' path); twin: file only"),
    template: str = typer.Option("nevada-desert-40k", "--template", help="facility template in datasets/facilities"),
    zones: int = typer.Option(1, "--zones", min=1, max=8, help="zones of the simulated facility"),
    days: float = typer.Option(10.0, "--days", min=2.0, max=31.0, help="simulated days (training + held-out)"),
    heldout_days: float = typer.Option(3.0, "--heldout-days", min=0.5, max=14.0, help="held-out days at the end"),
    faults: bool = typer.Option(False, "--faults", help="the generator's default fault rates (default: none)"),
    facility_id: str = typer.Option("bench-calibrate", "--facility-id", help="facility id of the simulated site"),
    max_nfev: int = typer.Option(12, "--max-nfev", min=1, max=200, help="most optimiser iterations"),
    start_utc: str = typer.Option("2025-06-02T00:00:00Z", "--start", help="first simulated time, ISO 8601"),
) -> None:
    """Truth-known calibration: recovered parameters and held-out errors, with wall times."""
    from twin.figures import emit

    if case == "legacy-csv":
        fig, notes = measure_legacy_csv(days=days, heldout_days=heldout_days, max_nfev=max_nfev)
        emit("canopy bench calibrate --case legacy-csv", fig, json_out=json_out, notes=notes)
        return
    if case != "simulated":
        raise typer.BadParameter(f"expected 'simulated' or 'legacy-csv', found {case!r}", param_hint="--case")
    fig, notes = measure(path=path, template=template, zones=zones, days=days, heldout_days=heldout_days,
                         faults=faults, facility_id=facility_id, max_nfev=max_nfev, start_utc=start_utc)
    emit("canopy bench calibrate", fig, json_out=json_out, notes=notes)
