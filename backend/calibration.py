"""Calibrated twins from stored telemetry: fit, store as a versioned row, read back.

:func:`calibrate_facility` reads a facility's 1-minute rollups (``rollup_1m`` through
:func:`backend.anomaly.data.facility_minutes`) over the training window and the
``heldout_days`` after it, the facility spec it was registered from
(:func:`backend.whatif.registered_spec`: the shipped spec file with the catalogue's hash, else the
``facility.toml`` attachment of its archived telemetry) and the outdoor weather, and runs
:func:`twin.calibration.calibrate`; the result is stored as a
:class:`backend.db.models_twin.Calibration` row with version = the facility's previous + 1
(under a transaction-scoped advisory lock, as the model registry does), the code version and
the git commit.

Weather: the backend stores no outdoor series, so the weather is the facility's weather
source the fleet generator used: the spec's climate-normals ``weather_station`` generated with
the seed in the archived telemetry file's ``canopy`` metadata over the file's time span
(:func:`twin.calibration.truth.generator_weather`). That reproduces a simulated facility's
weather exactly.

**Imported legacy exports** (``canopy ingest --csv``, a greenhouse climate computer's 10-minute
export): the import's MCAP carries the mapping's ``[records]`` columns (vents, screen, lamps, pipe
temperature, outdoor T and radiation) as its ``legacy-records.json`` attachment. When the
facility's archived files in the window have them, :func:`calibrate_facility` merges them into
:class:`twin.calibration.openloop.RecordedInputs` and the calibration replays them open loop
(:mod:`twin.calibration.openloop`); outdoor channels the export lacks (usually RH and wind) come
from the facility's climate-normals station, seed 0, over the window (the report says which).
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np
import sqlalchemy as sa
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from twin.calibration import CalibrationError, Observations, calibrate
from twin.errors import TwinError

from .anomaly.data import MAX_WINDOW_NS, BadWindow, check_window, facility_minutes
from .archive.store import ObjectStore
from .db.models import Facility
from .db.models_ingest import ArchiveObject
from .db.models_twin import Calibration
from .errors import BackendError, UnknownFacility
from .models_registry import code_version

__all__ = ["BadCalibrationRequest", "calibrate_facility", "latest_calibration", "list_calibrations",
           "get_calibration", "calibration_dict", "MIN_SAMPLES"]

NS = 1_000_000_000
MINUTE_NS = 60 * NS
DAY_NS = 86_400 * NS
MIN_SAMPLES = 240
"""Fewest recorded minutes (air T, RH, CO2 or power of any zone) a training window needs."""
MIN_SAMPLES_RECORDS = 96
"""The same for an imported export with recorded actuators: 16 h of 10-minute samples."""


class BadCalibrationRequest(BackendError, ValueError):
    """A calibration request that cannot be served (the message names the field and what is allowed)."""


def _int(name: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise BadCalibrationRequest(f"{name}: expected an integer time [ns since the Unix epoch], found {v!r}")
    return int(v)


def _generator_file(conn, store: ObjectStore, facility_id: str, start_ns: int, end_ns: int):
    """The archived canopy file of the facility overlapping the window the most (None if none)."""
    rows = conn.execute(sa.select(ArchiveObject.sha256, ArchiveObject.start_ns, ArchiveObject.end_ns).where(
        ArchiveObject.facility_id == facility_id, ArchiveObject.kind == "canopy", ArchiveObject.state == "closed",
        ArchiveObject.start_ns < end_ns, ArchiveObject.end_ns >= start_ns)).all()
    if not rows:
        return None
    return max(rows, key=lambda r: min(r.end_ns, end_ns) - max(r.start_ns, start_ns))


def _weather(store: ObjectStore, spec, row, *, need_from_s: float, need_to_s: float):
    """The generator's weather of the archived file ``row`` (module docstring)."""
    from twin.calibration.truth import generator_weather
    from twin.telemetry.reader import open_telemetry

    with open_telemetry(store.local_path(row.sha256)) as tf:
        seed = tf.metadata.get("seed")
        zone = tf.zones[0]
        head = tf.read_zone_batch(zone, row.start_ns, row.start_ns + 10 * MINUTE_NS)
    if seed is None:
        raise BadCalibrationRequest(f"facility {spec.id!r}: telemetry file {row.sha256[:12]} has no generator seed; "
                                    "its outdoor weather is unknown (the backend stores no weather series)")
    period_ns = int(np.median(np.diff(head.t_ns))) if head.t_ns.size > 1 else NS
    days = (row.end_ns - row.start_ns + period_ns) / DAY_NS
    w = generator_weather(spec, start_s=row.start_ns / NS, days=days, seed=int(seed))
    if w.time_s[0] > need_from_s or w.time_s[-1] < need_to_s:
        raise BadCalibrationRequest("window: expected a window inside the telemetry file the weather comes from "
                                    f"({row.start_ns} .. {row.end_ns} ns)")
    return w, int(seed), period_ns / NS


def _legacy_rows(conn, facility_id: str, start_ns: int, end_ns: int):
    """The facility's closed canopy files overlapping the window, oldest first."""
    return conn.execute(sa.select(ArchiveObject.sha256, ArchiveObject.start_ns, ArchiveObject.end_ns).where(
        ArchiveObject.facility_id == facility_id, ArchiveObject.kind == "canopy", ArchiveObject.state == "closed",
        ArchiveObject.start_ns < end_ns, ArchiveObject.end_ns >= start_ns).order_by(ArchiveObject.start_ns)).all()


def legacy_inputs(store: ObjectStore, rows):
    """The ``legacy-records.json`` attachments of the archived files ``rows`` merged on one time
    line as :class:`twin.calibration.openloop.RecordedInputs` (a value wins over a gap; None when
    no file has them)."""
    import json

    from mcap.reader import make_reader

    from twin.calibration.openloop import RecordedInputs

    from .ingest.legacy.convert import RECORDS_ATTACHMENT

    docs = []
    for r in rows:
        with open(store.local_path(r.sha256), "rb") as f:
            for att in make_reader(f).iter_attachments():
                if att.name == RECORDS_ATTACHMENT:
                    docs.append((r.sha256, json.loads(att.data)))
    if not docs:
        return None
    t = np.unique(np.concatenate([np.asarray(d["t_ns"], np.int64) for _, d in docs]))
    site: dict[str, np.ndarray] = {}
    zones: dict[str, dict[str, np.ndarray]] = {}

    def put(target: dict, key: str, ti: np.ndarray, vals: list) -> None:
        a = target.setdefault(key, np.full(t.size, np.nan))
        v = np.array([np.nan if x is None else float(x) for x in vals])
        idx = np.searchsorted(t, ti)
        a[idx] = np.where(np.isfinite(v), v, a[idx])

    for _, d in docs:
        ti = np.asarray(d["t_ns"], np.int64)
        for k, vals in d.get("site", {}).items():
            put(site, k, ti, vals)
        for z, dd in d.get("zones", {}).items():
            for k, vals in dd.items():
                put(zones.setdefault(z, {}), k, ti, vals)
    src = "legacy CSV records of archived files " + ", ".join(sha[:12] for sha, _ in docs)
    return RecordedInputs(t / NS, site, zones, src)


def calibrate_facility(engine: Engine, facility_id: str, *, train_from_ns: int, train_to_ns: int,
                       heldout_days: float = 3.0, params: Sequence[str] | None = None, seed: int = 0,
                       store: ObjectStore | None = None, max_nfev: int = 12, spinup_h: float = 6.0,
                       progress: Callable[[str], None] | None = None, spec_path: str | None = None) -> Calibration:
    """Fit ``facility_id``'s twin to its telemetry over ``[train_from_ns, train_to_ns)`` and
    evaluate it on the ``heldout_days`` after ``train_to_ns``; store and return the row.

    Raises
    ------
    UnknownFacility
        The facility is not registered.
    BadWindow
        Reversed, empty or (training + held-out) longer than 31 days.
    BadCalibrationRequest
        No spec, no weather, no data in the window, too few samples, a bad parameter list, a
        ``spec_path`` that is not the file the facility was registered from.

    ``spec_path``: the spec file the facility was registered from, when it is not a shipped one
    (its sha256 must be the catalogue's).
    """
    from .archive.store import open_store
    from .whatif import BadWhatIf, registered_spec

    a = _int("train_from_ns", train_from_ns)
    b = _int("train_to_ns", train_to_ns)
    if isinstance(heldout_days, bool) or not isinstance(heldout_days, (int, float)) or not (0 <= heldout_days <= 14):
        raise BadCalibrationRequest(f"heldout_days: expected a number of days in [0, 14], found {heldout_days!r}")
    if isinstance(spinup_h, bool) or not isinstance(spinup_h, (int, float)) or not (0 <= spinup_h <= 48):
        raise BadCalibrationRequest(f"spinup_h: expected hours in [0, 48], found {spinup_h!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise BadCalibrationRequest(f"seed: expected an integer >= 0, found {seed!r}")
    if a % MINUTE_NS or b % MINUTE_NS:
        raise BadCalibrationRequest(f"train_from_ns/train_to_ns: expected minute starts (multiples of 60 s), found "
                                    f"{a} and {b}")
    end = b + int(round(heldout_days * 1440)) * MINUTE_NS
    check_window(a, end)
    say = progress or (lambda m: None)
    store = open_store() if store is None else store
    with engine.connect() as conn:
        session = Session(bind=conn, autoflush=False)
        if session.get(Facility, facility_id) is None:
            known = conn.execute(sa.select(Facility.id).order_by(Facility.id)).scalars().all()
            raise UnknownFacility(f"facility_id: expected a registered facility (one of {known}), found {facility_id!r}")
        if spec_path is not None:
            spec = _spec_from_file(session, facility_id, spec_path)
        else:
            try:
                spec = registered_spec(session, facility_id, store=store)
            except BadWhatIf as exc:  # no spec with the catalogue's hash: the message says where it looked
                raise BadCalibrationRequest(str(exc) + "; pass the file it was registered from with --spec") from None
        say(f"reading 1-minute rollups of {facility_id} ({(end - a) / DAY_NS:.3g} days)")
        zms = facility_minutes(conn, facility_id, a, end)
        row = _generator_file(conn, store, facility_id, a, end)
        inputs = legacy_inputs(store, _legacy_rows(conn, facility_id, a, end))
    by_zone = {zm.zone_id: zm for zm in zms}
    zone_ids = [z.id for z in spec.zones]
    n_min = (end - a) // MINUTE_NS
    t_s = (a + np.arange(n_min, dtype=np.int64) * MINUTE_NS) / NS
    zones = {}
    for z in zone_ids:
        zm = by_zone.get(z)
        if zm is None:
            continue
        zones[z] = (zm.values[:n_min], [p.quantity for p in zm.points])
    obs = Observations.from_zones(t_s, zones, zone_ids, notes=[f"rollup_1m of {facility_id}"])
    if inputs is not None:
        obs.sample_period_s = float(min(max(np.median(np.diff(inputs.t_s)), 1.0), 3600.0))
    n_train = (b - a) // MINUTE_NS
    counts = {ch: int(np.isfinite(obs.values[ch][:n_train]).any(axis=1).sum()) for ch in ("air_t_c", "rh_pct",
                                                                                           "co2_ppm", "power_w")}
    if max(counts.values()) == 0:
        raise BadCalibrationRequest(f"window: no air T, RH, CO2 or power data of {facility_id!r} between "
                                    f"{a} and {b} ns")
    need = MIN_SAMPLES if inputs is None else MIN_SAMPLES_RECORDS
    if max(counts.values()) < need:
        hours = (b - a) / 3.6e12
        raise BadCalibrationRequest(
            f"window: too few samples: {max(counts.values())} recorded minutes of air T, RH, CO2 or power in the "
            f"{hours:.3g} h training window of {facility_id!r} (samples every {obs.sample_period_s:g} s), expected at "
            f"least {need}" + (" (16 h of 10-minute samples); import a longer export" if inputs is not None else ""))
    if heldout_days > 0 and not any(np.isfinite(obs.values[ch][n_train:]).any() for ch in counts):
        raise BadCalibrationRequest(f"heldout_days: no data in the {heldout_days:g} held-out days after train_to_ns; "
                                    "pass heldout_days=0 or an earlier train_to_ns")
    if row is None:
        raise BadCalibrationRequest(f"facility {facility_id!r}: no archived telemetry file covers the window; "
                                    "its outdoor weather is unknown")
    if inputs is not None:
        from twin.calibration.truth import generator_weather

        period_s = obs.sample_period_s
        rec = sorted(inputs.site)
        say(f"open-loop replay of recorded channels: site {rec}, zones "
            f"{ {z: sorted(d) for z, d in inputs.zones.items()} }")
        try:
            weather = generator_weather(spec, start_s=a / NS, days=(end - a) / DAY_NS, seed=0)
        except TwinError as exc:
            raise BadCalibrationRequest(f"facility {facility_id!r}: no fallback weather for the outdoor channels the "
                                        f"export lacks: {exc}") from None
        obs.notes.append(f"weather: recorded {rec} ({inputs.source}); the rest from climate normals "
                         f"{spec.weather_station!r}, seed 0, over the window")
    else:
        weather, gen_seed, period_s = _weather(store, spec, row, need_from_s=a / NS, need_to_s=end / NS)
        obs.sample_period_s = period_s
        obs.notes.append(f"weather: climate normals {spec.weather_station!r} generated with seed {gen_seed} over the "
                         f"archived file {row.sha256[:12]} (the fleet generator's weather)")
    try:
        res = calibrate(spec, obs, weather=weather, params=params, heldout_days=heldout_days, seed=seed,
                        max_nfev=max_nfev, spinup_h=spinup_h, progress=say, inputs=inputs)
    except CalibrationError as exc:
        raise BadCalibrationRequest(str(exc)) from None
    except TwinError as exc:
        raise BadCalibrationRequest(f"calibration of {facility_id!r}: {exc}") from None
    report = dict(res.report)
    report["weather"] = obs.notes[-1]
    report["sample_period_s"] = period_s
    pkg, commit = code_version()
    with Session(engine, expire_on_commit=False) as s, s.begin():
        s.execute(sa.text("SELECT pg_advisory_xact_lock(hashtext(:k))"), {"k": "calibrations:" + facility_id})
        last = s.execute(sa.select(sa.func.max(Calibration.version)).where(
            Calibration.facility_id == facility_id)).scalar()
        cal = Calibration(facility_id=facility_id, version=(last or 0) + 1, train_start_ns=a, train_end_ns=b,
                          heldout_start_ns=b if heldout_days > 0 else None,
                          heldout_end_ns=end if heldout_days > 0 else None,
                          params=_clean(res.params), ensemble=_clean(res.ensemble), errors=_clean(res.errors),
                          unidentified=_clean(res.unidentified), report=_clean(report), code_version=pkg,
                          git_commit=commit)
        s.add(cal)
        s.flush()
    return cal


def _spec_from_file(session: Session, facility_id: str, spec_path: str):
    """The spec at ``spec_path`` if it is the file ``facility_id`` was registered from."""
    import hashlib
    from pathlib import Path

    from twin.spec.load import load_facility

    try:
        raw = Path(spec_path).read_bytes()
    except OSError as exc:
        raise BadCalibrationRequest(f"--spec: cannot read {spec_path!r}: {exc}") from None
    fac = session.get(Facility, facility_id)
    digest = hashlib.sha256(raw).hexdigest()
    if fac.spec_sha256 and digest != fac.spec_sha256:
        raise BadCalibrationRequest(f"--spec: {spec_path} (sha256 {digest[:12]}) is not the file facility "
                                    f"{facility_id!r} was registered from (sha256 {fac.spec_sha256[:12]})")
    try:
        spec = load_facility(Path(spec_path))
    except TwinError as exc:
        raise BadCalibrationRequest(f"--spec: {spec_path}: {exc}") from None
    if spec.id != facility_id:
        raise BadCalibrationRequest(f"--spec: {spec_path} describes facility {spec.id!r}, not {facility_id!r}")
    return spec


def _clean(x: Any) -> Any:
    """JSON-safe: NaN/inf as None, numpy scalars as Python numbers."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def latest_calibration(session: Session, facility_id: str) -> Calibration | None:
    """The facility's highest-version ``ready`` calibration (None: never calibrated)."""
    return session.execute(sa.select(Calibration).where(Calibration.facility_id == facility_id,
                                                        Calibration.status == "ready")
                           .order_by(Calibration.version.desc()).limit(1)).scalar_one_or_none()


def list_calibrations(session: Session, facility_id: str) -> list[Calibration]:
    """The facility's calibrations, newest first; :class:`UnknownFacility` if it is not registered."""
    if session.get(Facility, facility_id) is None:
        raise UnknownFacility(f"facility_id: expected a registered facility, found {facility_id!r}")
    return list(session.execute(sa.select(Calibration).where(Calibration.facility_id == facility_id)
                                .order_by(Calibration.version.desc())).scalars())


def get_calibration(session: Session, calibration_id: int) -> Calibration:
    """One calibration by id; :class:`backend.errors.NotFound` if there is none."""
    from .errors import NotFound

    if isinstance(calibration_id, bool) or not isinstance(calibration_id, int) or calibration_id < 1:
        raise BadCalibrationRequest(f"id: expected a calibration id >= 1, found {calibration_id!r}")
    cal = session.get(Calibration, calibration_id)
    if cal is None:
        raise NotFound(f"calibration: no calibration with id {calibration_id}")
    return cal


def calibration_dict(c: Calibration, *, full: bool = True) -> dict[str, Any]:
    """A row as JSON-ready data (``full``: with the ensemble and the report)."""
    d = {"id": c.id, "facility_id": c.facility_id, "version": c.version,
         "created_at": c.created_at.isoformat() if c.created_at else None,
         "train_start_ns": c.train_start_ns, "train_end_ns": c.train_end_ns,
         "heldout_start_ns": c.heldout_start_ns, "heldout_end_ns": c.heldout_end_ns,
         "params": c.params, "errors": c.errors, "unidentified": c.unidentified,
         "code_version": c.code_version, "git_commit": c.git_commit, "status": c.status}
    if full:
        d["ensemble"] = c.ensemble
        d["report"] = c.report
    return d


__all__ += ["MAX_WINDOW_NS", "BadWindow"]
