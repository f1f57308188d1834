"""What-if runs of the cloud: a proposed recipe against the current one on a registered facility's
(calibrated) twin, stored in ``whatif_runs`` (:class:`backend.db.models_twin.WhatIfRun`).

:func:`create_whatif` validates the request and stores a ``queued`` row; :func:`execute_whatif`
runs it (``running``, ``progress`` updated about once a second, then ``done`` with ``result``
or ``failed`` with ``error``); :func:`launch_whatif` does both, synchronously (the API runs the
second part as a background task). :func:`get_whatif` reads a run back.

The facility's spec is the one it was registered from: the shipped spec file in
``datasets/facilities`` whose SHA-256 is the catalogue's ``spec_sha256`` (``canopy facility
register FILE``), else the ``facility.toml`` attached to one of its archived telemetry files
(:func:`backend.sites.facility_spec`). ``inputs`` holds the SHA-256 of the spec, of both recipes,
of the calibration's parameters and of the weather the arms ran on, the calibration id and
version, and the run's options, so a re-run can be checked to be identical.

A done run's ``result["series"]`` references the nominal member's time series of both arms
(15-minute means per zone), stored content-addressed in the archive by
:mod:`backend.whatif_series` (its SHA-256 and key, and the SHA-256 of the numbers themselves);
``GET /api/v1/whatif/{id}/frames`` serves them and ``canopy view --whatif ID`` shows them.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from collections.abc import Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import sqlalchemy as sa
from pydantic import ValidationError
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from twin.errors import TwinError
from twin.spec import Facility as FacilitySpec
from twin.spec import Recipe
from twin.spec.load import DATA_DIR, load_facility

from .db.models import Facility
from .db.models_twin import Calibration, WhatIfRun
from .errors import BackendError, NotFound

if TYPE_CHECKING:
    from .archive.store import ObjectStore

__all__ = ["BadWhatIf", "MAX_DAYS", "create_whatif", "execute_whatif", "get_whatif", "launch_whatif",
           "registered_spec", "run_row"]

log = logging.getLogger(__name__)

MAX_DAYS = 365.0
PROGRESS_EVERY_S = 1.0


class BadWhatIf(BackendError, ValueError):
    """A what-if request that cannot be run (names the field, what was expected and found)."""


def _sha(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str).encode()).hexdigest()


# ------------------------------------------------------------------------------ the spec

_SPECS: dict[str, FacilitySpec] = {}


def registered_spec(session: Session, facility_id: str, *, spec_dirs: list[Path] | None = None,
                    store: ObjectStore | None = None) -> FacilitySpec:
    """The spec ``facility_id`` was registered from (see the module docstring); ``store``: the
    archive to read a spec attachment from (default: the settings' archive).

    Raises :class:`NotFound` for an unknown facility, :class:`BadWhatIf` when no spec with the
    catalogue's hash can be found."""
    fac = session.get(Facility, facility_id)
    if fac is None:
        raise NotFound(f"facility {facility_id!r} is not registered")
    key = fac.spec_sha256
    if key and key in _SPECS:
        return _SPECS[key]
    if key:
        for d in spec_dirs or [DATA_DIR]:
            for path in sorted(Path(d).glob("*.toml")):
                raw = path.read_bytes()
                if hashlib.sha256(raw).hexdigest() == key:
                    spec = load_facility(path)
                    _SPECS[key] = spec
                    return spec
    try:
        from .archive.store import ArchiveError, open_store
        from .config import get_settings
        from .sites import facility_spec

        if store is None:
            try:
                store = open_store(get_settings())
            except ArchiveError:
                store = None
        spec, reason = facility_spec(session.connection(), store, fac)
    except Exception as exc:  # noqa: BLE001 - the archive is a fallback; its failure is the reason
        spec, reason = None, f"{type(exc).__name__}: {exc}"
    if spec is None:
        raise BadWhatIf(f"facility {facility_id!r}: the spec it was registered from (sha256 {key}) is neither a "
                        f"shipped spec file nor attached to its archived telemetry ({reason})")
    if spec.id != facility_id:
        raise BadWhatIf(f"facility {facility_id!r}: the spec found has id {spec.id!r}")
    return spec


# ------------------------------------------------------------------------------ calibration

def _calibration(session: Session, facility_id: str, calibration: str | int | None) -> Calibration | None:
    if calibration is None:
        return None
    if calibration == "latest":
        return session.execute(
            sa.select(Calibration).where(Calibration.facility_id == facility_id, Calibration.status == "ready")
            .order_by(Calibration.version.desc()).limit(1)).scalar_one_or_none()
    if isinstance(calibration, bool) or not isinstance(calibration, int):
        raise BadWhatIf(f"calibration: expected 'latest', a calibration id or None, found {calibration!r}")
    row = session.get(Calibration, calibration)
    if row is None or row.facility_id != facility_id:
        raise BadWhatIf(f"calibration: expected the id of a calibration of {facility_id!r}, found {calibration}")
    return row


def _per_zone(params: Mapping, spec: FacilitySpec, where: str) -> dict[str, list[float]]:
    """``{name: [per-zone]}`` in the spec's zone order; a ``{zone: value}`` mapping is ordered."""
    ids = [z.id for z in spec.zones]
    out: dict[str, list[float]] = {}
    if not isinstance(params, Mapping):
        raise BadWhatIf(f"{where}: expected {{parameter: [per-zone values]}}, found {type(params).__name__}")
    for name, vals in params.items():
        if isinstance(vals, Mapping):
            missing = [z for z in ids if z not in vals]
            if missing:
                raise BadWhatIf(f"{where}.{name}: expected a value for every zone, missing {missing}")
            vals = [vals[z] for z in ids]
        out[str(name)] = vals
    return out


def heldout_rmse(errors: Mapping | None) -> dict[str, float]:
    """Held-out RMSE of air T [K] and RH [%] of a calibration: ``errors["heldout"]["air_t_c"]["rmse"]``
    and ``errors["heldout"]["rh_pct"]["rmse"]`` as :func:`twin.calibration.fit.heldout_errors`
    writes them (per-minute values); a missing or non-finite one is left out."""
    held = (errors or {}).get("heldout")
    out: dict[str, float] = {}
    if not isinstance(held, Mapping):
        return out
    for key, name in (("air_t_c", "t_air_c"), ("rh_pct", "rh_pct")):
        val = held.get(key)
        x = val.get("rmse") if isinstance(val, Mapping) else None
        if isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x):
            out[name] = float(x)
    return out


# ------------------------------------------------------------------------------ runs

def _parse_recipe(proposed: Any) -> Recipe:
    if isinstance(proposed, Recipe):
        return proposed
    if not isinstance(proposed, Mapping):
        raise BadWhatIf(f"proposed: expected a recipe object, found {type(proposed).__name__}")
    try:
        return Recipe.model_validate(dict(proposed))
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(x) for x in first["loc"]) or "recipe"
        raise BadWhatIf(f"proposed.{loc}: {first['msg']}") from None


def _today_ns() -> int:
    now = datetime.now(timezone.utc)
    return int(datetime(now.year, now.month, now.day, tzinfo=timezone.utc).timestamp()) * 10**9


def create_whatif(engine: Engine, facility_id: str, proposed: Any, *, proposal_id: int | None = None,
                  days: float, seed: int = 0, start_ns: int | None = None, created_by: str,
                  calibration: str | int | None = "latest", zones: list[str] | None = None) -> int:
    """Validate the request and store a ``queued`` run; returns its id (nothing stored on a
    :class:`BadWhatIf` / :class:`NotFound`)."""
    from twin.whatif import current_recipe

    from .models_registry import code_version

    if isinstance(days, bool) or not isinstance(days, (int, float)) or not math.isfinite(days) \
            or not 0 < days <= MAX_DAYS:
        raise BadWhatIf(f"days: expected within (0, {MAX_DAYS:g}], found {days!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise BadWhatIf(f"seed: expected an integer in [0, 2**63), found {seed!r}")
    if start_ns is None:
        start_ns = _today_ns()
    if isinstance(start_ns, bool) or not isinstance(start_ns, int) or not 0 <= start_ns < 4_100_000_000 * 10**9:
        raise BadWhatIf(f"start_ns: expected ns since the Unix epoch in [0, 4.1e18), found {start_ns!r}")
    if not isinstance(created_by, str) or not 1 <= len(created_by) <= 64:
        raise BadWhatIf(f"created_by: expected 1-64 characters, found {created_by!r}")
    recipe = _parse_recipe(proposed)
    with Session(engine) as s:
        spec = registered_spec(s, facility_id)
        try:
            current = current_recipe(spec, recipe, None)
        except TwinError as exc:
            raise BadWhatIf(str(exc)) from None
        if recipe.crop != current.crop:
            raise BadWhatIf(f"proposed.crop: expected {current.crop!r} (the crop of current recipe "
                            f"{current.id!r}), found {recipe.crop!r}")
        if zones is not None:
            known = [z.id for z in spec.zones]
            bad = [z for z in zones if z not in known]
            if bad or not zones:
                raise BadWhatIf(f"zones: expected zone ids of {facility_id!r} (one of {known}), found {zones!r}")
            off = [z for z in zones if spec.zone(z).recipe != current.id]
            if off:
                raise BadWhatIf(f"zones: expected zones following the current recipe {current.id!r}, found {off}")
        if proposal_id is not None:
            if s.execute(sa.text("SELECT 1 FROM proposals WHERE id = :i"), {"i": proposal_id}).first() is None:
                raise BadWhatIf(f"proposal_id: expected the id of a stored proposal, found {proposal_id}")
        cal = _calibration(s, facility_id, calibration)
        pkg, commit = code_version()
        inputs = {
            "spec_sha256": _sha(spec.model_dump(mode="json", by_alias=True)),
            "registered_spec_sha256": s.get(Facility, facility_id).spec_sha256,
            "current_recipe": current.id,
            "current_recipe_sha256": _sha(current.model_dump(mode="json", by_alias=True)),
            "proposed_recipe_sha256": _sha(recipe.model_dump(mode="json", by_alias=True)),
            "proposed_recipe": recipe.model_dump(mode="json", by_alias=True),
            "calibration_id": cal.id if cal else None,
            "calibration_version": cal.version if cal else None,
            "calibration_sha256": _sha({"params": cal.params, "ensemble": cal.ensemble}) if cal else None,
            "weather_sha256": None,  # filled in when the run is done (the series the arms ran on)
            "zones": list(zones) if zones is not None else None,
            "git_commit": commit,
        }
        run = WhatIfRun(facility_id=facility_id, proposal_id=proposal_id, calibration_id=cal.id if cal else None,
                        twin_version=pkg, seed=seed, start_ns=start_ns, horizon_days=float(days), inputs=inputs,
                        status="queued", progress=0.0, created_by=created_by)
        s.add(run)
        s.commit()
        return int(run.id)


def execute_whatif(engine: Engine, run_id: int, *, store: ObjectStore | None = None) -> None:
    """Run a stored ``queued`` run to ``done`` or ``failed`` (the error is stored, not raised).

    The nominal member's time series of both arms go to the archive (``store``, default the
    settings' archive; :mod:`backend.whatif_series`) and the result references them under
    ``series`` (its SHA-256 and key). An archive that cannot take them leaves the run ``done``
    with ``series`` None and the reason under ``series_error`` (the metrics do not depend on it)."""
    from twin.whatif import SERIES_PERIOD_S, run_whatif

    with Session(engine) as s:
        run = s.get(WhatIfRun, run_id)
        if run is None:
            raise NotFound(f"what-if run {run_id} does not exist")
        if run.status != "queued":
            raise BadWhatIf(f"what-if run {run_id}: expected status 'queued', found {run.status!r}")
        run.status = "running"
        s.commit()
        facility_id, inputs = run.facility_id, dict(run.inputs)
        days, seed, start_ns, cal_id = run.horizon_days, run.seed, run.start_ns, run.calibration_id
    last = [0.0]

    def progress(f: float) -> None:
        now = time.monotonic()
        if now - last[0] < PROGRESS_EVERY_S and f < 1.0:
            return
        last[0] = now
        with engine.begin() as conn:
            conn.execute(sa.update(WhatIfRun).where(WhatIfRun.id == run_id)
                         .values(progress=min(max(float(f), 0.0), 1.0)))

    try:
        with Session(engine) as s:
            spec = registered_spec(s, facility_id)
            cal = s.get(Calibration, cal_id) if cal_id is not None else None
            params = _per_zone(cal.params, spec, "calibration.params") if cal else None
            ensemble = [_per_zone(m, spec, f"calibration.ensemble[{i}]") for i, m in enumerate(cal.ensemble or [])] \
                if cal else None
            rmse = heldout_rmse(cal.errors) if cal else None
        proposed = Recipe.model_validate(inputs["proposed_recipe"])
        current = spec.recipes[inputs["current_recipe"]]
        res = run_whatif(spec, proposed, current=current, zones=inputs.get("zones"), start_s=start_ns / 1e9,
                         days=days, seed=seed, params=params, ensemble=ensemble or None, progress=progress,
                         heldout_rmse=rmse or None, workers=None, series_period_s=SERIES_PERIOD_S)
        result = res.to_dict()
        result["calibration"] = {"id": cal_id, "version": inputs.get("calibration_version")}
        result["series"], err = _store_series(res.series, facility_id, store)
        if err is not None:
            result["series_error"] = err
        with Session(engine) as s:
            run = s.get(WhatIfRun, run_id)
            run.inputs = {**inputs, "weather_sha256": res.weather_sha256}
            run.result = result
            run.status = "done"
            run.progress = 1.0
            run.finished_at = datetime.now(timezone.utc)
            s.commit()
    except Exception as exc:  # noqa: BLE001 - a failed run is stored with its reason
        log.warning("what-if run %s failed: %s", run_id, exc)
        with Session(engine) as s:
            run = s.get(WhatIfRun, run_id)
            run.status = "failed"
            run.error = f"{type(exc).__name__}: {exc}"
            run.finished_at = datetime.now(timezone.utc)
            s.commit()


def _store_series(series: dict | None, facility_id: str, store: ObjectStore | None) -> tuple[dict | None, str | None]:
    """The archive reference of a run's series (:func:`backend.whatif_series.store`), or the reason there is none."""
    if series is None:
        return None, "the twin kept no series"
    try:
        from . import whatif_series

        if store is None:
            from .archive.store import open_store
            from .config import get_settings

            store = open_store(get_settings())
        return whatif_series.store(store, series, facility_id=facility_id), None
    except Exception as exc:  # noqa: BLE001 - the metrics stand without the series; the reason is stored
        log.warning("what-if series of %s not stored: %s", facility_id, exc)
        return None, f"the archive did not take the series: {type(exc).__name__}: {exc}"


def launch_whatif(engine: Engine, facility_id: str, proposed: Any, *, proposal_id: int | None = None,
                  days: float, seed: int = 0, start_ns: int | None = None, created_by: str,
                  calibration: str | int | None = "latest", zones: list[str] | None = None,
                  store: ObjectStore | None = None) -> WhatIfRun:
    """Store a queued run and run it here (synchronously); returns the finished row (``done``
    or ``failed``). Bad requests raise :class:`BadWhatIf` / :class:`NotFound` and store nothing."""
    run_id = create_whatif(engine, facility_id, proposed, proposal_id=proposal_id, days=days, seed=seed,
                           start_ns=start_ns, created_by=created_by, calibration=calibration, zones=zones)
    execute_whatif(engine, run_id, store=store)
    with Session(engine, expire_on_commit=False) as s:
        run = s.get(WhatIfRun, run_id)
        s.expunge(run)
        return run


def get_whatif(session: Session, run_id: int) -> WhatIfRun:
    """The run ``run_id``; :class:`NotFound` if there is none."""
    run = session.get(WhatIfRun, run_id)
    if run is None:
        raise NotFound(f"what-if run {run_id} does not exist")
    return run


def run_row(run: WhatIfRun) -> dict:
    """JSON form of a run (API and ``--json``)."""
    return {"id": run.id, "facility_id": run.facility_id, "proposal_id": run.proposal_id,
            "calibration_id": run.calibration_id, "twin_version": run.twin_version, "seed": run.seed,
            "start_ns": run.start_ns, "horizon_days": run.horizon_days, "inputs": run.inputs,
            "status": run.status, "progress": run.progress, "result": run.result, "error": run.error,
            "created_by": run.created_by,
            "created_at": run.created_at.isoformat() if run.created_at else None,
            "finished_at": run.finished_at.isoformat() if run.finished_at else None}
