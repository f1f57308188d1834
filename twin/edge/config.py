"""Zenoh session configuration and the Canopy key space.

Key space (``<facility>`` and ``<zone>`` are ``[A-Za-z0-9_-]{1,64}``):

- ``canopy/<facility>/<zone>/telemetry`` (edge -> cloud): one ``canopy.ZoneTelemetry``
  message, the bytes of :mod:`twin.telemetry.schema`; attachment: the sequence number,
  uint32 little-endian, then the publish wall time [ns since the Unix epoch], int64
  little-endian (12 bytes; a 4-byte attachment carries the sequence number only).
- ``canopy/<facility>/history`` (queryable on the edge): selector parameters ``zone``,
  ``start``, ``end`` [ns]; one reply per buffered sample with the same bytes.
- ``canopy/<facility>/recipe`` (cloud -> edge): Recipe JSON (:class:`twin.spec.Recipe`).
- ``canopy/<facility>/ack`` (edge -> cloud): JSON ``{accepted, reason, recipe_id,
  facility_id, t_ns}``.

Zenoh 1.x config values are JSON5 text (strings need quotes) and an unknown key raises.
"""

from __future__ import annotations

import json
from typing import Any, Literal, Mapping, Sequence

import zenoh

from twin.telemetry.schema import check_id
from twin.telemetry.writer import zenoh_key

SessionMode = Literal["peer", "client", "router"]


def telemetry_key(facility_id: str, zone_id: str) -> str:
    """``canopy/<facility>/<zone>/telemetry`` (the telemetry package's :func:`zenoh_key`)."""
    return zenoh_key(facility_id, zone_id)


def history_key(facility_id: str) -> str:
    """``canopy/<facility>/history`` (queryable)."""
    return f"canopy/{check_id(facility_id, what='facility_id')}/history"


def recipe_key(facility_id: str) -> str:
    """``canopy/<facility>/recipe``."""
    return f"canopy/{check_id(facility_id, what='facility_id')}/recipe"


def ack_key(facility_id: str) -> str:
    """``canopy/<facility>/ack``."""
    return f"canopy/{check_id(facility_id, what='facility_id')}/ack"


def zenoh_config(
    *,
    mode: SessionMode = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    scouting: bool = False,
    extra: Mapping[str, Any] | None = None,
) -> zenoh.Config:
    """A Zenoh config with explicit endpoints.

    Parameters
    ----------
    mode : {"peer", "client", "router"}
    listen, connect : sequence of str
        Endpoints such as ``"tcp/127.0.0.1:7447"``. With none of either, the session talks to
        nobody (an isolated edge still runs and buffers).
    scouting : bool
        Multicast and gossip discovery; off by default so a session only talks to the
        endpoints it is given (tests, loopback deployments).
    extra : mapping, optional
        More ``key -> value`` entries; values are serialised to JSON (a subset of JSON5).
    """
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(scouting)))
    conf.insert_json5("scouting/gossip/enabled", json.dumps(bool(scouting)))
    for key, value in (extra or {}).items():
        conf.insert_json5(key, json.dumps(value))
    return conf
