"""``canopy fleet ...`` with the backend's commands: ``train`` and ``models`` added to :mod:`fleet.cli`.

``fleet`` may not import ``backend``, so this module takes ``fleet.cli.app`` and adds the two
commands that need the database and the archive; the ``canopy.commands`` entry point ``fleet``
names this module's ``app``.

``canopy fleet train [--kind zone_response] [--fleet FILE] [--days N] [--val-days N] [--seed S]
[--epochs E] [--facility ID ...] [--json]`` runs a training job (the same job the API runs,
:class:`backend.model_training.JobManager`) with a progress bar and registers the model;
``canopy fleet models [--kind K] [--json]`` lists the registry.
"""

from __future__ import annotations

import json
import time
from datetime import datetime, timezone
from pathlib import Path

import typer
from rich.table import Table

from fleet.cli import app, console, err_console

from .cli_common import backend_errors, checked_engine, fail
from .model_training import DEFAULT_FLEET

__all__ = ["app"]


def _backend():
    """(engine, store) of the settings; backend errors become one red line and exit status 2."""
    from .archive.store import open_store

    with backend_errors():
        return checked_engine(), open_store()


@app.command("train")
def train_cmd(
    kind: str = typer.Option("zone_response", "--kind",
                             help="model kind: zone_response (the fleet file's twin runs) or anomaly_autoencoder "
                                  "(the stored 1-minute rollups)"),
    fleet: Path = typer.Option(DEFAULT_FLEET, "--fleet", help="zone_response: fleet TOML file whose twin runs make "
                                                            "the training data"),
    days: float = typer.Option(None, "--days", help="zone_response: simulated days per facility (default 3); "
                                                   "anomaly_autoencoder: stored baseline days before --to (default 14)"),
    val_days: float = typer.Option(1.0, "--val-days", help="zone_response: held-out validation days at the end [day]"),
    to: str = typer.Option(None, "--to", help="anomaly_autoencoder: end of the baseline window, ISO 8601 "
                                            "(default: the end of the stored telemetry)"),
    seed: int = typer.Option(0, "--seed", help="weights and batch order (same seed, same weights hash)"),
    epochs: int = typer.Option(None, "--epochs", help="training epochs (default 30; anomaly_autoencoder 6)"),
    facility: list[str] = typer.Option([], "--facility", help="only these facilities (repeatable)"),
    as_json: bool = typer.Option(False, "--json", help="print the registered row as one JSON object"),
) -> None:
    """Train a model on the fleet's simulated data and register it (a background job with a progress bar)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from .model_training import JobManager, TrainRequest, check_request

    from .model_training import DEFAULT_DAYS, DEFAULT_EPOCHS

    end_ns = None
    if to is not None:
        from datetime import datetime as _dt

        try:
            t = _dt.fromisoformat(to.replace("Z", "+00:00"))
        except ValueError:
            fail(f"--to: expected an ISO 8601 time, found {to!r}")
        if t.tzinfo is None:
            t = t.replace(tzinfo=timezone.utc)
        end_ns = int(round(t.timestamp())) * 10**9
    req = TrainRequest(kind=kind, fleet=str(fleet), days=DEFAULT_DAYS.get(kind, 3.0) if days is None else days,
                       val_days=val_days, seed=seed, epochs=DEFAULT_EPOCHS.get(kind, 30) if epochs is None else epochs,
                       facilities=tuple(facility), end_ns=end_ns)
    with backend_errors():
        check_request(req)
    engine, store = _backend()
    jobs = JobManager(engine, store)
    job = jobs.submit(req)
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                  TimeElapsedColumn(), console=err_console, disable=as_json, transient=False) as bar:
        task = bar.add_task(f"train {kind}", total=1.0)
        while job.state in ("queued", "running"):
            bar.update(task, completed=job.progress, description=f"train {kind}: {job.message}"[:70])
            time.sleep(0.1)
        bar.update(task, completed=job.progress, description=f"train {kind}: {job.message}"[:70])
    jobs.shutdown()
    if job.state != "succeeded":
        fail(job.error or "training failed")
    row = job.result
    if as_json:
        print(json.dumps(row))
        return
    m = row["metrics"]
    console.print(f"registered {row['kind']} v{row['version']} sha256 {row['weights_sha256'][:16]}… "
                  f"({row['size_bytes']} B, {len(row['facilities'])} facilities)")
    if row["kind"] == "anomaly_autoencoder":
        console.print(f"{m['zones']} zones, {m['zone_minutes']} zone-minutes of baseline; threshold {m['threshold']:.4g} "
                      f"(calibrated to {m['false_alarm_target_per_zone_month']:g} alarms per zone-month on the "
                      f"held-out end), training {m['train_wall_s']:.1f} s")
        return
    console.print(f"validation error {m['val_error']:.3f} (mean RMSE / persistence RMSE; < 1 beats persistence), "
                  f"training {m['train_wall_s']:.1f} s")


@app.command("models")
def models_cmd(
    kind: str = typer.Option(None, "--kind", help="only this kind"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """List the model registry: kind, version, creation time, data window, seed, metrics, weights hash."""
    from .models_registry import list_models

    engine, _ = _backend()
    with backend_errors():
        rows = list_models(engine, kind=kind)
    if as_json:
        print(json.dumps({"models": rows}))
        return
    table = Table("kind", "v", "data window (UTC)", "fac.", "seed", "val err", "sha256", "status",
                  title=f"model registry ({len(rows)} versions)")

    def day(ns):
        return "" if ns is None else datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).strftime("%Y-%m-%d")

    for r in rows:
        ve = r["metrics"].get("val_error")
        table.add_row(r["kind"], str(r["version"]), f"{day(r['data_start_ns'])}…{day(r['data_end_ns'])}",
                      str(len(r["facilities"])), "" if r["seed"] is None else str(r["seed"]),
                      "" if ve is None else f"{ve:.3f}", r["weights_sha256"][:8], r["status"])
    console.print(table)
