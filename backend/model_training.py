"""Training a registered model as a background job (``canopy fleet train``, ``POST /api/v1/models/train``).

:func:`check_request` validates a request; :func:`train_and_register` simulates the fleet's
training data (:func:`fleet.models.data.fleet_series`: the twin's true 5-minute series per zone;
for ``zone_response``), trains the kind's model with the request's seed,
evaluates it on the held-out last ``val_days`` of every facility against persistence, writes the
model file and registers it (:func:`backend.models_registry.register`). The fleet anomaly
autoencoder (``anomaly_autoencoder``) trains instead on the **stored** 1-minute rollups of the
facilities (:func:`backend.anomaly.data.facility_minutes`): the ``days`` (default 14, the
paper's rolling baseline) before ``end_ns`` are taken as normal operation, and its threshold is
calibrated on their held-out end (``docs/anomaly.md``). The same request (fleet
file, days, seed, epochs) gives the same model file and so the same ``weights_sha256``.

:class:`JobManager` runs requests on worker threads, one at a time per manager, and keeps each
job's state (``queued``, ``running``, ``succeeded``, ``failed``), progress fraction, message,
registered row or error in memory (a restarted service forgets its jobs; the registry keeps the
models).
"""

from __future__ import annotations

import tempfile
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
from sqlalchemy.engine import Engine

from .archive.store import ObjectStore
from .models_registry import BadModelRequest, register

__all__ = ["TRAINABLE", "DEFAULT_FLEET", "TrainRequest", "check_request", "train_and_register", "JobManager"]

DEFAULT_FLEET = Path(__file__).resolve().parents[1] / "datasets" / "fleets" / "demo-fleet.toml"
TRAINABLE = ("zone_response", "anomaly_autoencoder")
STORED_KINDS = ("anomaly_autoencoder",)
"""Kinds trained on the stored 1-minute rollups (the others on the fleet file's simulated runs)."""
AE_MAX_DAYS = 31.0
"""Longest baseline the autoencoder trains on [day] (one load of the rollups, ``backend.anomaly.data``)."""
MAX_DAYS = 60.0
"""Largest simulated training period accepted [day] (a bound on a request's work, not physics)."""
MAX_EPOCHS = 500
DEFAULT_EPOCHS = {"zone_response": 30, "anomaly_autoencoder": 6}
DEFAULT_DAYS = {"zone_response": 3.0, "anomaly_autoencoder": 14.0}


@dataclass(frozen=True)
class TrainRequest:
    """kind; fleet file; simulated days per facility [day]; validation days at the end [day]; seed; epochs; only these facilities."""

    kind: str = "zone_response"
    fleet: str = str(DEFAULT_FLEET)
    days: float = 3.0
    val_days: float = 1.0
    seed: int = 0
    epochs: int = 30
    facilities: tuple[str, ...] = ()
    end_ns: int | None = None
    """Stored-data kinds: end of the baseline window [ns] (None: the end of the stored coverage);
    the window is the ``days`` before it, the held-out calibration part its last ``val_days``
    share is decided by the model (``fleet.anomaly.model.HOLDOUT_FRACTION``)."""


def check_request(req: TrainRequest) -> TrainRequest:
    """Raise :class:`BadModelRequest` naming the first invalid field (value and what is allowed)."""
    if req.kind not in TRAINABLE:
        raise BadModelRequest(f"kind: expected one of {list(TRAINABLE)} (trainable kinds), found {req.kind!r}")
    for name in ("days", "val_days"):
        v = getattr(req, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0 < v <= MAX_DAYS):
            raise BadModelRequest(f"{name}: expected a number of days in (0, {MAX_DAYS:g}], found {v!r}")
    if req.kind in STORED_KINDS:
        pass  # the held-out calibration share is the model's (no val_days)
    elif not req.val_days < req.days:
        raise BadModelRequest(f"val_days: expected less than days ({req.days:g}), found {req.val_days!r}")
    if req.kind not in STORED_KINDS and req.days - req.val_days < 600 / 86_400:
        raise BadModelRequest(f"days: expected at least 10 minutes of training data before the {req.val_days:g} "
                              f"validation days, found {req.days!r}")
    if isinstance(req.seed, bool) or not isinstance(req.seed, int) or not (0 <= req.seed < 2**63):
        raise BadModelRequest(f"seed: expected an integer in [0, 2**63), found {req.seed!r}")
    if isinstance(req.epochs, bool) or not isinstance(req.epochs, int) or not (1 <= req.epochs <= MAX_EPOCHS):
        raise BadModelRequest(f"epochs: expected an integer in [1, {MAX_EPOCHS}], found {req.epochs!r}")
    if req.kind in STORED_KINDS:
        if req.days > AE_MAX_DAYS:
            raise BadModelRequest(f"days: expected at most {AE_MAX_DAYS:g} days of stored baseline for "
                                  f"{req.kind}, found {req.days!r}")
        if req.end_ns is not None and (isinstance(req.end_ns, bool) or not isinstance(req.end_ns, int)):
            raise BadModelRequest(f"end: expected a time, found {req.end_ns!r}")
        return req
    p = Path(req.fleet)
    if not p.is_file():
        raise BadModelRequest(f"fleet: expected a fleet TOML file, found {req.fleet!r} (no such file)")
    from twin.errors import TwinError
    from twin.spec.fleet import load_fleet

    try:
        fl = load_fleet(p)
    except TwinError as exc:
        raise BadModelRequest(f"fleet: {exc}") from None
    ids = [e.id for e in fl.entries]
    for f in req.facilities:
        if f not in ids:
            raise BadModelRequest(f"facilities: {f!r} is not in {p.name}; expected some of {ids}")
    return req


def train_and_register(engine: Engine, store: ObjectStore, req: TrainRequest, *,
                       progress: Callable[[float, str], None] | None = None) -> dict:
    """Simulate, train, evaluate, archive and register (see the module notes); returns the row."""
    check_request(req)
    say = progress or (lambda f, m: None)
    if req.kind == "anomaly_autoencoder":
        return _train_autoencoder(engine, store, req, say)
    from fleet.models.data import STEP_S, fleet_series
    from fleet.models.zone_response import TrainConfig, evaluate, train

    t0 = time.perf_counter()
    data = fleet_series(req.fleet, days=req.days, facilities=list(req.facilities) or None,
                        progress=lambda fid, i, n: say(0.4 * i / max(n, 1), f"simulating {fid}" if fid else "data ready"))
    data_wall = time.perf_counter() - t0
    cut = req.days - req.val_days
    tr = [d.days(0, cut) for d in data]
    va = [d.days(cut, req.days) for d in data]
    cfg = TrainConfig(epochs=req.epochs, seed=req.seed)
    model, rec = train(tr, cfg, progress=lambda ep, n, loss: say(0.4 + 0.55 * ep / n, f"epoch {ep}/{n} loss {loss:.4f}"))
    ev = evaluate(model, va)
    start_ns = int(round(min(d.t_s[0] for d in data) * 1e9))
    end_ns = int(round(max(d.t_s[-1] for d in data) * 1e9)) + STEP_S * 10**9
    model.meta = {"fleet": Path(req.fleet).name, "days": req.days, "val_days": req.val_days}
    say(0.97, "registering")
    with tempfile.TemporaryDirectory(prefix="canopy-train-") as d:
        path = Path(d) / f"{req.kind}.bin"
        model.save(path)
        metrics = {"val_error": ev["val_error"], "rmse": ev["rmse"], "persistence_rmse": ev["persistence_rmse"],
                   "skill": ev["skill"], "val_samples": ev["n"], "train_loss": rec["loss"][-1],
                   "train_wall_s": rec["train_wall_s"], "data_wall_s": data_wall}
        params = {"fleet": Path(req.fleet).name, "days": req.days, "val_days": req.val_days, "epochs": req.epochs,
                  "hidden": cfg.hidden, "emb_dim": cfg.emb_dim, "lr": cfg.lr, "batch": cfg.batch}
        row = register(engine, store, kind=req.kind, path=path, seed=req.seed, metrics=metrics, params=params,
                       facilities=[x.facility_id for x in data], data_start_ns=start_ns, data_end_ns=end_ns)
    say(1.0, f"registered {req.kind} v{row['version']}")
    return row


def _train_autoencoder(engine: Engine, store: ObjectStore, req: TrainRequest,
                       say: Callable[[float, str], None]) -> dict:
    """The fleet anomaly autoencoder on the stored 1-minute rollups of ``req.facilities`` (default:
    every facility with stored telemetry) over the ``days`` before ``end_ns`` (default: the end of
    the stored coverage), as normal operation; archived and registered with its threshold."""
    import sqlalchemy as sa

    from fleet.anomaly.model import FALSE_ALARM_TARGET, HOLDOUT_FRACTION, train_fleet_autoencoder

    from .anomaly.data import facility_minutes
    from .db.models import Facility, Zone
    from .db.models_ingest import ZoneCoverage

    with engine.connect() as conn:
        known = set(conn.execute(sa.select(Facility.id)).scalars())
        for f in req.facilities:
            if f not in known:
                raise BadModelRequest(f"facilities: unknown facility {f!r}; expected some of {sorted(known)}")
        ends = dict(conn.execute(sa.select(Zone.facility_id, sa.func.max(ZoneCoverage.end_ns))
                                 .join(ZoneCoverage, ZoneCoverage.zone_id == Zone.id).group_by(Zone.facility_id)).all())
        fids = list(req.facilities) or sorted(ends)
        fids = [f for f in fids if ends.get(f) is not None]
        if not fids:
            raise BadModelRequest("facilities: none of them has stored telemetry to train on (ingest some first)")
        end_ns = req.end_ns if req.end_ns is not None else max(int(ends[f]) + 1 for f in fids)
        start_ns = end_ns - int(round(req.days * 86_400)) * 10**9
        zones = []
        for i, f in enumerate(fids):
            say(0.3 * i / len(fids), f"loading {f}")
            zones += [z for z in facility_minutes(conn, f, start_ns, end_ns) if z.values.size
                      and not np.all(np.isnan(z.values))]
    if not zones:
        raise BadModelRequest("window: no stored 1-minute rollups in the baseline window")
    t0 = time.perf_counter()
    model = train_fleet_autoencoder(zones, seed=req.seed, epochs=req.epochs,
                                    progress=lambda f: say(0.3 + 0.65 * f, f"training {f:.0%}"))
    wall = time.perf_counter() - t0
    say(0.97, "registering")
    with tempfile.TemporaryDirectory(prefix="canopy-train-") as d:
        path = Path(d) / f"{req.kind}.bin"
        model.save(path)
        metrics = {"threshold": float(model.threshold), "train_wall_s": wall, "zones": len(zones),
                   "zone_minutes": int(sum(z.t_ns.size for z in zones)),
                   "false_alarm_target_per_zone_month": FALSE_ALARM_TARGET, "holdout_fraction": HOLDOUT_FRACTION}
        params = {"source": "stored rollup_1m", "days": req.days, "epochs": req.epochs}
        row = register(engine, store, kind=req.kind, path=path, seed=req.seed, metrics=metrics, params=params,
                       facilities=sorted({z.facility_id for z in zones}), data_start_ns=start_ns, data_end_ns=end_ns)
    say(1.0, f"registered {req.kind} v{row['version']}")
    return row


@dataclass
class Job:
    id: str
    request: TrainRequest
    state: str = "queued"
    progress: float = 0.0
    message: str = ""
    result: dict | None = None
    error: str | None = None
    created_s: float = field(default_factory=time.time)
    finished_s: float | None = None

    def public(self) -> dict[str, Any]:
        return {"id": self.id, "kind": self.request.kind, "state": self.state, "progress": round(self.progress, 4),
                "message": self.message, "model": self.result, "error": self.error,
                "request": {"fleet": Path(self.request.fleet).name, "days": self.request.days,
                            "val_days": self.request.val_days, "seed": self.request.seed,
                            "epochs": self.request.epochs, "facilities": list(self.request.facilities)}}


class JobManager:
    """Training jobs on one worker thread (jobs run one after another)."""

    def __init__(self, engine: Engine, store: ObjectStore) -> None:
        self.engine = engine
        self.store = store
        self._jobs: dict[str, Job] = {}
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="canopy-train")

    def submit(self, req: TrainRequest) -> Job:
        check_request(req)
        job = Job(id=uuid.uuid4().hex, request=req)
        with self._lock:
            self._jobs[job.id] = job
        self._pool.submit(self._run, job)
        return job

    def _run(self, job: Job) -> None:
        job.state = "running"

        def prog(f: float, msg: str) -> None:
            job.progress = max(job.progress, min(1.0, f))
            job.message = msg

        try:
            job.result = train_and_register(self.engine, self.store, job.request, progress=prog)
            job.state = "succeeded"
        except Exception as exc:  # noqa: BLE001 - a job reports its failure instead of raising into the pool
            job.error = f"{type(exc).__name__}: {exc}"
            job.state = "failed"
        finally:
            job.finished_s = time.time()

    def get(self, job_id: str) -> Job:
        from .errors import NotFound

        with self._lock:
            job = self._jobs.get(job_id)
        if job is None:
            raise NotFound(f"training job {job_id!r}: no such job (jobs live in the service's memory)")
        return job

    def shutdown(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
