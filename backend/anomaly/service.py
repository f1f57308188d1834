"""Detect anomalies in a facility's stored telemetry and store them as alarms: one call.

:func:`detect_and_store` loads every zone of the facility as 1-minute means
(:func:`backend.anomaly.data.facility_minutes`), runs a detector on them, folds the detections
into the stored anomaly alarms (:func:`backend.anomaly.store.store_detections`, repeat
suppression) and, after the commit, publishes each new or extended alarm on
``canopy/<facility>/alarm`` when a Zenoh session is given (:mod:`backend.anomaly.publish`).

The detector is a parameter: any callable ``detect(zones: list[ZoneMinutes]) -> list[Detection]``.
Without one the service imports :func:`fleet.anomaly.detect.detect_facility` when it is called
and runs ``detect_facility(zones, model=model, baseline=baseline)``:

* ``model`` may be a loaded model, the path of a model file
  (:meth:`fleet.anomaly.model.FleetAutoencoder.load`), ``"latest"`` or a version number of the
  model registry's ``anomaly_autoencoder`` kind; by default the latest registered version, or
  none (the detectors without the autoencoder) when none is registered;
* ``baseline`` defaults to each zone's stored 1-minute rollups over the :data:`BASELINE_DAYS`
  before the window (the paper's rolling 14-day baseline of normal operation); with no stored
  minute there, each detector falls back to the window itself (robust statistics).

The read, the detector and the write are three steps: the detector runs with no transaction
open (it may take seconds); the write is one transaction, so a detection that fails validation
stores nothing.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine

from fleet.anomaly.types import Detection, ZoneMinutes

from ..alarms import iso_utc
from ..db.models import Zone
from ..db.models_ingest import ZoneCoverage
from ..errors import BackendError
from ..ingest.errors import UnknownZone
from .data import BadWindow, check_window, data_end_ns, facility_minutes
from .publish import Putter, publish_alarms
from .store import SUPPRESS_S, BadDetection, store_detections

Detector = Callable[[list[ZoneMinutes]], Sequence[Detection]]


DEFAULT_WINDOW_S = 86_400
"""Length of the default window [s]: the last day of the facility's stored telemetry."""
BASELINE_DAYS = 14
"""Default baseline before the window [day] (paper Section IV-A: 14-day rolling baselines)."""


def stored_baseline(engine: Engine, facility_id: str, start_ns: int, *, days: float = BASELINE_DAYS
                    ) -> dict[str, ZoneMinutes]:
    """Each zone's 1-minute rollups over the ``days`` before ``start_ns`` that hold any value."""
    b0 = max(0, int(start_ns) - int(round(days * 86_400)) * 10**9)
    if b0 >= start_ns:
        return {}
    with engine.connect() as conn:
        zones = facility_minutes(conn, facility_id, b0, int(start_ns))
    return {z.zone_id: z for z in zones if z.values.size and not np.all(np.isnan(z.values))}


def registered_model(engine: Engine, version: int | str | None = None) -> Any:
    """The registry's ``anomaly_autoencoder`` (``version`` None or ``"latest"``: the newest ready one),
    or None when none is registered and no version was asked for."""
    from ..archive.store import open_store
    from ..errors import NotFound
    from ..models_registry import load_model

    v = None if version in (None, "latest") else int(version)
    try:
        model, _row = load_model(engine, open_store(), "anomaly_autoencoder", v)
    except NotFound:
        if v is None:
            return None
        raise
    return model


class DetectorUnavailable(BackendError, RuntimeError):
    """The default detector (``fleet.anomaly.detect``) or its model cannot be loaded (the API answers 503)."""


class DetectorOutputError(BackendError, RuntimeError):
    """The detector returned a detection that cannot be stored (a bug of the detector, not of the
    request: the API answers 500 with the reason); nothing was stored."""


def resolve_window(conn: Connection, facility_id: str, start_ns: int | None, end_ns: int | None) -> tuple[int, int]:
    """``(start_ns, end_ns)`` with defaults: ``end`` the end of the facility's stored coverage (its
    last covered sample + 1 ns), ``start`` :data:`DEFAULT_WINDOW_S` before ``end``; checked by
    :func:`backend.anomaly.data.check_window`.

    Raises
    ------
    BadWindow
        ``end`` is left out and the facility has no stored telemetry, or the window is invalid.
    """
    if end_ns is None:
        last = conn.execute(sa.select(sa.func.max(ZoneCoverage.end_ns)).join(Zone, Zone.id == ZoneCoverage.zone_id)
                            .where(Zone.facility_id == facility_id)).scalar()
        if last is None:
            raise BadWindow(f"window: facility {facility_id!r} has no stored telemetry to default to; "
                            "give start and end")
        end_ns = int(last) + 1
    if start_ns is None:
        start_ns = max(0, int(end_ns) - DEFAULT_WINDOW_S * 10**9)
    check_window(start_ns, end_ns)
    return int(start_ns), int(end_ns)


def default_detector(model: Any = None, baseline: Any = None) -> Detector:
    """``detect_facility(zones, model=model[, baseline=baseline])`` of :mod:`fleet.anomaly.detect`,
    imported now (``baseline`` is passed only when given).

    Raises
    ------
    DetectorUnavailable
        The module or the model file cannot be loaded; the message says which and why.
    """
    try:
        from fleet.anomaly.detect import detect_facility
    except ImportError as exc:
        raise DetectorUnavailable(f"detector: the default detector fleet.anomaly.detect.detect_facility cannot be "
                                  f"imported ({exc}); pass detect= a callable zones -> detections") from exc
    if isinstance(model, (str, os.PathLike)):
        try:
            from fleet.anomaly.model import FleetAutoencoder

            model = FleetAutoencoder.load(model)
        except Exception as exc:  # noqa: BLE001 - whatever the loader raises, the model is unusable
            raise DetectorUnavailable(f"model: expected a loadable fleet.anomaly.model.FleetAutoencoder file, "
                                      f"found {os.fspath(model)!r} ({exc})") from exc

    def detect(zones: list[ZoneMinutes]) -> Sequence[Detection]:
        if baseline is not None:
            return detect_facility(zones, model=model, baseline=baseline)
        return detect_facility(zones, model=model)

    return detect


def detect_and_store(engine: Engine, facility_id: str, start_ns: int, end_ns: int, *,
                     detect: Detector | None = None, model: Any = None, baseline: Any = None,
                     session: Putter | None = None, suppress_s: int = SUPPRESS_S) -> dict[str, Any]:
    """Run anomaly detection on ``[start_ns, end_ns)`` of a facility and store what it finds.

    Parameters
    ----------
    engine : Engine
    facility_id : str
    start_ns, end_ns : int
        Window [ns since the Unix epoch]; the grid holds the minutes that start in it (the one
        holding ``start_ns`` first), at most 31 days.
    detect : callable, optional
        ``detect(zones) -> detections``; default :func:`default_detector` of ``model``.
    model : object or path, optional
        Only for the default detector.
    baseline : object, optional
        Only for the default detector (``detect_facility``'s ``baseline``).
    session : zenoh.Session or anything with ``put(key, payload)``, optional
        Where new and extended alarms are published; None publishes nothing.
    suppress_s : int
        Repeat-suppression window [s] (:data:`backend.anomaly.store.SUPPRESS_S`).

    Returns
    -------
    dict
        ``facility_id``, ``start_ns``, ``end_ns``, ``start``, ``end``, ``zones``, ``minutes``
        (grid rows), ``minutes_with_data`` (rows with any value, over all zones),
        ``detections``, ``inserted``, ``extended`` (alarm ids), ``unchanged``, ``published``,
        ``alarms`` (new first, then extended).

    Raises
    ------
    UnknownFacility, BadWindow
        From the load, before the detector runs.
    DetectorOutputError
        The detector returned something that cannot be stored (the message is the
        :class:`~backend.anomaly.store.BadDetection` or ``UnknownZone`` reason); nothing is stored.
    DetectorUnavailable
        No ``detect`` and the default detector cannot be loaded.
    """
    check_window(start_ns, end_ns)
    with engine.connect() as conn:
        zones = facility_minutes(conn, facility_id, start_ns, end_ns)
    if detect is None:
        if model is None or (isinstance(model, str) and (model == "latest" or model.isdigit())):
            model = registered_model(engine, model)
        if baseline is None:
            baseline = stored_baseline(engine, facility_id, start_ns) or None
    run = detect if detect is not None else default_detector(model, baseline)
    found = list(run(zones))
    ends = {(facility_id, z.zone_id): data_end_ns(z) for z in zones}
    try:
        for i, d in enumerate(found):
            if isinstance(d, Detection) and d.facility_id != facility_id:
                raise BadDetection(f"detections[{i}].facility_id: expected {facility_id!r} (the facility detection "
                                   f"ran on), found {d.facility_id!r}")
        with engine.begin() as conn:
            summary = store_detections(conn, found, data_end_ns=ends, suppress_s=suppress_s)
    except (BadDetection, UnknownZone) as exc:
        raise DetectorOutputError(f"detector output: {exc}") from exc
    new = set(summary["inserted"])
    published = publish_alarms(session, [("raised" if a["id"] in new else "extended", a) for a in summary["alarms"]])
    n_minutes = int(zones[0].t_ns.size) if zones else 0
    with_data = sum(int(np.count_nonzero(~np.all(np.isnan(z.values), axis=1))) for z in zones if z.values.shape[1])
    return {"facility_id": facility_id, "start_ns": int(start_ns), "end_ns": int(end_ns),
            "start": iso_utc(int(start_ns)),
            "end": iso_utc(int(end_ns)), "zones": len(zones), "minutes": n_minutes, "minutes_with_data": with_data,
            **summary, "published": published}
