"""The live wire contract: Zenoh keys and selectors, MQTT topics, the telemetry attachment, session config.

Every side of the live path imports it from here: the edge agent (:mod:`twin.edge.agent`), the
cloud's live ingest (:mod:`backend.ingest.live`) and its MQTT bridge, the demo and the
benchmarks. The same table is in ``docs/telemetry.md``, "Zenoh key space".

Key space (``<facility>`` and ``<zone>`` are ids ``[A-Za-z0-9_-]{1,64}``,
:func:`twin.telemetry.schema.check_id`):

=======================================  ================  ========================================
key                                      direction         payload
=======================================  ================  ========================================
``canopy/<facility>/<zone>/telemetry``   edge -> cloud     one ``canopy.ZoneTelemetry`` message, the
                                                           bytes of :mod:`twin.telemetry.schema` (and
                                                           of the MCAP files); attachment below
``canopy/<facility>/history``            queryable, edge   selector parameters ``zone``, ``start``,
                                                           ``end`` [ns], each optional,
                                                           ``start <= t < end``; one reply per
                                                           buffered sample, the same bytes,
                                                           attachment the sequence number
``canopy/<facility>/recipe``             cloud -> edge     Recipe JSON (:class:`twin.spec.Recipe`)
``canopy/<facility>/ack``                edge -> cloud     JSON ``{accepted, reason, recipe_id,
                                                           facility_id, t_ns}``
``canopy/<facility>/alarm``              cloud -> anyone   JSON of one new or changed anomaly
                                                           or drift alarm (``backend.anomaly.publish``:
                                                           ``event``, ``alarm``)
=======================================  ================  ========================================

A cloud worker subscribes to :data:`TELEMETRY_KEY_EXPR` (``canopy/*/*/telemetry``) or, for its
share of the facilities, ``canopy/<facility>/*/telemetry`` (:func:`telemetry_key_exprs`). Over
MQTT the topic is the Zenoh key; the filters are :func:`mqtt_topic_filters`
(``canopy/+/+/telemetry``). MQTT 3.1.1 carries no attachment.

Attachment of a telemetry put, all little-endian:

====  =======  =============================================================
off   type     field
====  =======  =============================================================
0     uint32   sequence number (the payload carries it too, bytes 10..13)
4     int64    publish wall time [ns since the Unix epoch] (live puts)
12    4 bytes  magic ``CTB1`` (Canopy timebase, version 1)
16    float64  speed [simulated s per wall s], finite, ``0 < speed <= 1e6``
24    int64    ``sim_epoch_ns`` [ns]
32    int64    ``wall_epoch_ns`` [ns]
40    16 bytes run id
====  =======  =============================================================

4 bytes: sequence only; 12 bytes: real time with publish time; 56 bytes: a declared simulated
run (:class:`twin.telemetry.timebase.Timebase`). Any other length or a wrong magic is refused by
the ingest with the reason.

Zenoh 1.x config values are JSON5 text (strings need quotes) and an unknown key raises.
"""

from __future__ import annotations

import json
import struct
from typing import TYPE_CHECKING, Any, Literal, Mapping, Sequence

from twin.telemetry.schema import check_id
from twin.telemetry.timebase import Timebase, TimebaseError

if TYPE_CHECKING:
    import zenoh

SessionMode = Literal["peer", "client", "router"]

PREFIX = "canopy"
TELEMETRY_KEY_EXPR = "canopy/*/*/telemetry"
"""Zenoh key expression of every zone's telemetry."""
MQTT_TELEMETRY_FILTER = "canopy/+/+/telemetry"
"""MQTT topic filter of every zone's telemetry."""

ATTACHMENT_SEQ = 4
"""Attachment length [bytes]: the sequence number only (history replies)."""
ATTACHMENT_REAL = 12
"""Attachment length [bytes]: sequence number and publish time (a real-time put)."""
ATTACHMENT_SIM = 56
"""Attachment length [bytes]: sequence number, publish time and a timebase declaration."""
TIMEBASE_MAGIC = b"CTB1"
_SEQ = struct.Struct("<I")
_REAL = struct.Struct("<Iq")
_SIM = struct.Struct("<Iq4sdqq16s")
assert (_SEQ.size, _REAL.size, _SIM.size) == (ATTACHMENT_SEQ, ATTACHMENT_REAL, ATTACHMENT_SIM)
_U32 = 0xFFFFFFFF


# ---------------------------------------------------------------------- keys


def telemetry_key(facility_id: str, zone_id: str) -> str:
    """``canopy/<facility>/<zone>/telemetry``: a zone's telemetry (Zenoh key and MQTT topic)."""
    return f"{PREFIX}/{check_id(facility_id, what='facility_id')}/{check_id(zone_id, what='zone_id')}/telemetry"


def history_key(facility_id: str) -> str:
    """``canopy/<facility>/history`` (queryable on the edge)."""
    return f"{PREFIX}/{check_id(facility_id, what='facility_id')}/history"


def recipe_key(facility_id: str) -> str:
    """``canopy/<facility>/recipe``."""
    return f"{PREFIX}/{check_id(facility_id, what='facility_id')}/recipe"


def ack_key(facility_id: str) -> str:
    """``canopy/<facility>/ack``."""
    return f"{PREFIX}/{check_id(facility_id, what='facility_id')}/ack"


def alarm_key(facility_id: str) -> str:
    """``canopy/<facility>/alarm``: the cloud publishes each new or extended anomaly alarm, and each
    new drift alarm of a deployed recipe (``backend.workflow.check_drift``), here."""
    return f"{PREFIX}/{check_id(facility_id, what='facility_id')}/alarm"


def history_selector(facility_id: str, *, zone: str | None = None, start_ns: int | None = None,
                     end_ns: int | None = None) -> str:
    """``canopy/<facility>/history?zone=..;start=..;end=..`` (Zenoh 1.x separates parameters with
    ``;``); the parameters that are None are left out."""
    params = [f"{k}={v}" for k, v in (("zone", zone), ("start", None if start_ns is None else int(start_ns)),
                                      ("end", None if end_ns is None else int(end_ns))) if v is not None]
    key = history_key(facility_id)
    return f"{key}?{';'.join(params)}" if params else key


def telemetry_key_exprs(facilities: Sequence[str] | None = None) -> list[str]:
    """Zenoh key expressions of the telemetry of ``facilities`` (sorted; None: every facility)."""
    if facilities is None:
        return [TELEMETRY_KEY_EXPR]
    return [f"{PREFIX}/{f}/*/telemetry" for f in sorted(facilities)]


def mqtt_topic_filters(facilities: Sequence[str] | None = None) -> list[str]:
    """MQTT topic filters of the telemetry of ``facilities`` (sorted; None: every facility)."""
    if facilities is None:
        return [MQTT_TELEMETRY_FILTER]
    return [f"{PREFIX}/{f}/+/telemetry" for f in sorted(facilities)]


def parse_telemetry_key(key: str) -> tuple[str, str] | None:
    """``(facility, zone)`` of a telemetry key ``canopy/<facility>/<zone>/telemetry``; None when
    ``key`` has another shape (the ids are checked against the catalogue, not here)."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != PREFIX or parts[3] != "telemetry" or not parts[1] or not parts[2]:
        return None
    return parts[1], parts[2]


# ---------------------------------------------------------------------- attachment


def pack_attachment(seq: int, publish_ns: int | None = None, timebase: Timebase | None = None) -> bytes:
    """The attachment of a telemetry put (see the module docstring)."""
    if timebase is not None:
        if publish_ns is None:
            raise TimebaseError("a timebase attachment needs the publish time")
        return _SIM.pack(seq & _U32, int(publish_ns), TIMEBASE_MAGIC, timebase.speed, timebase.sim_epoch_ns,
                         timebase.wall_epoch_ns, bytes.fromhex(timebase.run_id))
    if publish_ns is None:
        return _SEQ.pack(seq & _U32)
    return _REAL.pack(seq & _U32, int(publish_ns))


def history_attachment(payload: bytes) -> bytes:
    """Attachment of a history reply: the sequence number, bytes 10..13 of the payload (4 bytes)."""
    return payload[10:14]


def publish_ns(att: bytes | None) -> int:
    """Publish wall time of an attachment [ns] (-1 when it carries none); the length is not
    judged here (the transport thread calls this; :func:`parse_attachment` judges)."""
    if att is not None and len(att) in (ATTACHMENT_REAL, ATTACHMENT_SIM):
        return int.from_bytes(att[4:12], "little", signed=True)
    return -1


def declares_timebase(att: bytes | None) -> bool:
    """True when an attachment is more than a sequence number and publish time: it must parse as
    a timebase declaration (:func:`parse_attachment`), else it is refused."""
    return bool(att) and len(att) not in (ATTACHMENT_SEQ, ATTACHMENT_REAL)


def parse_attachment(att: bytes | None) -> tuple[int, Timebase | None]:
    """``(publish_ns or -1, timebase or None)`` of a telemetry attachment.

    Raises
    ------
    TimebaseError
        A length other than 0, 4, 12 or 56 bytes, a wrong magic, or a declared speed out of range.
    """
    if not att:
        return -1, None
    n = len(att)
    if n == ATTACHMENT_SEQ:
        return -1, None
    if n == ATTACHMENT_REAL:
        return int.from_bytes(att[4:12], "little", signed=True), None
    if n == ATTACHMENT_SIM:
        _seq, pub, magic, speed, sim0, wall0, run = _SIM.unpack(att)
        if magic != TIMEBASE_MAGIC:
            raise TimebaseError(f"telemetry attachment: expected magic {TIMEBASE_MAGIC!r} at bytes 12..15 of a "
                                f"56-byte timebase attachment, found {magic!r}")
        return int(pub), Timebase(run.hex(), speed, int(sim0), int(wall0))
    raise TimebaseError(f"telemetry attachment: expected 4, 12 or 56 bytes (sequence; + publish time; + "
                        f"timebase declaration, docs/edge.md), found {n} bytes")


# ---------------------------------------------------------------------- session


def zenoh_config(
    *,
    mode: SessionMode = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    scouting: bool = False,
    extra: Mapping[str, Any] | None = None,
) -> "zenoh.Config":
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
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(scouting)))
    conf.insert_json5("scouting/gossip/enabled", json.dumps(bool(scouting)))
    for key, value in (extra or {}).items():
        conf.insert_json5(key, json.dumps(value))
    return conf
