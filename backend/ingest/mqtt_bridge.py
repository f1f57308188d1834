"""MQTT bridge: Canopy telemetry published to an MQTT broker, fed into the live ingest.

Topic ``canopy/<facility>/<zone>/telemetry`` (the Zenoh key, :mod:`twin.telemetry.keyspace`), payload exactly one encoded
``canopy.ZoneTelemetry`` zone sample (the bytes of a Zenoh sample; MQTT carries no attachment,
the sequence number is read from the payload). The bridge subscribes to
``canopy/+/+/telemetry`` with paho-mqtt 2.x (callback API version 2) and hands each message to
:meth:`backend.ingest.live.ingest.LiveIngest.enqueue`, so both transports share one queue, one worker,
one catalogue check and one duplicate filter: a sample that arrives over both is counted once.
The subscription is renewed in ``on_connect``, so it survives broker reconnects.

Each message is judged alone by the ingest: a malformed one is rejected with its reason and the
others of the same flush are committed. MQTT 3.1.1 carries no attachment, so an MQTT publisher
cannot declare a simulated timebase (``twin.telemetry.timebase``): MQTT carries real-time data, whose
sample times must be within ``IngestPolicy.future_tolerance_s`` of the server clock; an
accelerated edge publishes over Zenoh, where it declares its run.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections.abc import Sequence
from typing import Any, Protocol

from twin.telemetry.keyspace import mqtt_topic_filters

from ..errors import BackendError

log = logging.getLogger(__name__)


class MqttBridgeError(BackendError, ConnectionError):
    """The bridge could not reach or subscribe on the broker."""


class Sink(Protocol):
    def enqueue(self, key: str, payload: bytes, *, recv_ns: int | None = None, transport: str = "mqtt") -> None: ...


class MqttBridge:
    """Subscriber on an MQTT broker that forwards Canopy telemetry to a live-ingest queue.

    Parameters
    ----------
    broker_host : str
        Broker address.
    port : int
        Broker TCP port (1883: MQTT without TLS).
    sink : object with ``enqueue(key, payload, *, recv_ns, transport)``
        Usually a :class:`backend.ingest.live.ingest.LiveIngest`.
    qos : {0, 1, 2}
        Subscription QoS (1: at least once; duplicates are dropped by the ingest).
    client_id : str, optional
    keepalive_s : int
        MQTT keep-alive [s].
    connect_timeout_s : float
        How long :meth:`start` waits for the subscription to be acknowledged [s].
    topics : sequence of str, optional
        Topic filters (default ``canopy/+/+/telemetry``; a live worker's share:
        :attr:`backend.ingest.live.ingest.LiveIngest.mqtt_topics`).
    """

    def __init__(
        self,
        broker_host: str = "127.0.0.1",
        port: int = 1883,
        *,
        sink: Sink,
        qos: int = 1,
        client_id: str | None = None,
        keepalive_s: int = 30,
        connect_timeout_s: float = 10.0,
        topics: Sequence[str] | None = None,
    ) -> None:
        if qos not in (0, 1, 2):
            raise MqttBridgeError(f"qos: expected 0, 1 or 2, found {qos!r}")
        self.topics = list(topics) if topics is not None else mqtt_topic_filters()
        if not self.topics:
            raise MqttBridgeError("topics: expected at least one topic filter, found none")
        self.host = broker_host
        self.port = int(port)
        self.sink = sink
        self.qos = qos
        self.client_id = client_id or f"canopy-live-{uuid.uuid4().hex[:8]}"
        self.keepalive_s = int(keepalive_s)
        self.connect_timeout_s = float(connect_timeout_s)
        self.received = 0
        self._subscribed = threading.Event()
        self._client: Any = None

    def _on_connect(self, client: Any, userdata: Any, flags: Any, reason_code: Any, properties: Any) -> None:
        if reason_code.is_failure:
            log.warning("mqtt bridge: connection to %s:%d refused: %s", self.host, self.port, reason_code)
            return
        client.subscribe([(t, self.qos) for t in self.topics])

    def _on_subscribe(self, client: Any, userdata: Any, mid: int, reason_codes: Any, properties: Any) -> None:
        if all(not rc.is_failure for rc in reason_codes):
            self._subscribed.set()
        else:
            log.warning("mqtt bridge: subscription to %s refused: %s", self.topics, reason_codes)

    def _on_message(self, client: Any, userdata: Any, msg: Any) -> None:
        # paho's network thread: hand over the bytes, nothing else
        self.received += 1
        self.sink.enqueue(msg.topic, msg.payload, recv_ns=time.time_ns(), transport="mqtt")

    def start(self) -> None:
        """Connect, subscribe and run paho's network loop in its thread."""
        import paho.mqtt.client as mqtt

        c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=self.client_id)
        c.on_connect = self._on_connect
        c.on_subscribe = self._on_subscribe
        c.on_message = self._on_message
        try:
            c.connect(self.host, self.port, keepalive=self.keepalive_s)
        except OSError as exc:
            raise MqttBridgeError(f"MQTT broker {self.host}:{self.port}: expected a listening broker, found {exc}") from exc
        c.loop_start()
        self._client = c
        if not self._subscribed.wait(self.connect_timeout_s):
            self.stop()
            raise MqttBridgeError(f"MQTT broker {self.host}:{self.port}: expected a subscription ack for {self.topics} "
                                  f"within {self.connect_timeout_s:g} s, found none")
        log.info("mqtt bridge: subscribed to %s on %s:%d", self.topics, self.host, self.port)

    def stop(self) -> None:
        """Disconnect and stop the network loop."""
        if self._client is not None:
            self._client.disconnect()
            self._client.loop_stop()
            self._client = None
        self._subscribed.clear()

    def __enter__(self) -> "MqttBridge":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def parse_hostport(text: str, *, default_port: int = 1883) -> tuple[str, int]:
    """``"HOST:PORT"`` or ``"HOST"`` → ``(host, port)``."""
    host, _, port = text.rpartition(":") if ":" in text else (text, "", "")
    if not host:
        raise MqttBridgeError(f"MQTT address: expected HOST[:PORT], found {text!r}")
    try:
        p = int(port) if port else default_port
    except ValueError:
        raise MqttBridgeError(f"MQTT address {text!r}: expected an integer port, found {port!r}") from None
    if not 0 < p < 65536:
        raise MqttBridgeError(f"MQTT address {text!r}: expected a port in 1..65535, found {p}")
    return host, p
