"""Anomaly alarms on Zenoh: one JSON put on ``canopy/<facility>/alarm`` per new or extended alarm.

Payload (UTF-8 JSON, one object per put)::

    {"event": "raised" | "extended", "alarm": {<the alarm as GET /api/v1/alarms lists it>}}

``raised`` is a new alarm, ``extended`` a stored one that a repeat detection changed (its end,
last seen minute, score or severity; see :mod:`backend.anomaly.store`). The key is
:func:`twin.telemetry.keyspace.alarm_key`. A subscriber takes ``canopy/*/alarm`` for every
facility. Publishing is best effort: a put that fails is logged (logger ``backend.anomaly``)
and the stored alarm stays as it is (the alarm list is the record; the put is a notification).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from datetime import datetime
from typing import Any, Protocol

from twin.telemetry.keyspace import alarm_key

log = logging.getLogger("backend.anomaly")

ALARM_KEY_EXPR = "canopy/*/alarm"
"""Zenoh key expression of every facility's alarms."""


class Putter(Protocol):
    """What publishing needs of a session: ``zenoh.Session.put(key, payload)``."""

    def put(self, key_expr: str, payload: bytes, /, **kw: Any) -> Any: ...


def _default(v: Any) -> Any:
    if isinstance(v, datetime):
        return v.isoformat()
    raise TypeError(f"{type(v).__name__} is not JSON serialisable")


def alarm_payload(alarm: dict[str, Any], event: str) -> bytes:
    """The bytes published for one alarm."""
    return json.dumps({"event": event, "alarm": alarm}, default=_default, separators=(",", ":")).encode()


def publish_alarms(session: Putter | None, alarms: Iterable[tuple[str, dict[str, Any]]]) -> int:
    """Put each ``(event, alarm)`` on its facility's alarm key; returns how many were put (0 without a session)."""
    if session is None:
        return 0
    n = 0
    for event, a in alarms:
        try:
            session.put(alarm_key(a["facility_id"]), alarm_payload(a, event))
            n += 1
        except Exception as exc:  # noqa: BLE001 - a notification must not undo a stored alarm
            log.warning("alarm %s: publish on %s failed: %s", a.get("id"), alarm_key(a["facility_id"]), exc)
    return n


CONNECT_WAIT_S = 2.0
"""How long :func:`open_session` waits for a first peer or router when it dials one [s]."""


def open_session(*, mode: str = "peer", listen: Iterable[str] = (), connect: Iterable[str] = (),
                 wait_s: float = CONNECT_WAIT_S):
    """A Zenoh session with explicit endpoints (:func:`twin.telemetry.keyspace.zenoh_config`), or
    None when neither ``listen`` nor ``connect`` names one (nothing to publish to).

    With ``connect`` endpoints it waits up to ``wait_s`` for the first peer or router, so that a
    short-lived publisher (``canopy alarm detect``) does not put before it is connected; an
    endpoint nobody answers is not an error (the puts then reach nobody, as for any publisher).
    """
    import time

    listen, connect = list(listen), list(connect)
    if not listen and not connect:
        return None
    import zenoh

    from twin.telemetry.keyspace import zenoh_config

    session = zenoh.open(zenoh_config(mode=mode, listen=listen, connect=connect))  # type: ignore[arg-type]
    end = time.monotonic() + (wait_s if connect else 0.0)
    while time.monotonic() < end and not (session.info.peers_zid() or session.info.routers_zid()):
        time.sleep(0.02)
    return session


def session_from_settings():
    """:func:`open_session` with ``CANOPY_ZENOH_MODE`` / ``_LISTEN`` / ``_CONNECT`` (``backend.config``)."""
    from ..config import get_settings

    s = get_settings()
    return open_session(mode=s.zenoh_mode, listen=s.zenoh_listen, connect=s.zenoh_connect)
