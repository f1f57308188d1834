"""Live mode: the 3D view follows a facility's Zenoh telemetry as it arrives.

:class:`LiveFeed` opens a Zenoh session (:func:`twin.telemetry.keyspace.zenoh_config`),
subscribes to ``canopy/<facility>/*/telemetry`` (:func:`twin.telemetry.keyspace.telemetry_key_exprs`)
and to ``canopy/<facility>/alarm``, and keeps the facility's current zone state:

* a telemetry put is checked (key shape, facility, zone in the spec, the values count equal to the
  zone's point catalogue, :meth:`twin.spec.Zone.sensor_points` order: the order the edge agent
  publishes) and decoded with :func:`twin.telemetry.schema.decode_zone_sample`; a refused put is
  counted per reason in :attr:`LiveFeed.rejected` (and logged once per reason), never drawn;
* the zone's points are aggregated per quantity as the stored Frames are
  (:func:`viewer.twin_source.aggregate`: mean, sum for power, OR of quality flags) and VPD derived;
* an applier thread wakes on every arrival, takes every sample that arrived since its last pass
  and applies them to the scene in one :meth:`viewer.app.FacilityView.apply_live` call (so a
  burst of zones costs one recolour, and a single sample is drawn at once).

The time from a put (the publish wall time in its attachment, ``docs/edge.md``) to the return of
that scene update is recorded per sample in :attr:`LiveFeed.latencies_ms` (``canopy bench viewer``
reports its p50/p99), the wall time of each applier pass (aggregate + scene update) in
:attr:`LiveFeed.apply_ms`.
"""

from __future__ import annotations

import collections
import json
import logging
import threading
import time
from typing import Literal, Sequence

import numpy as np

from twin.telemetry.keyspace import (
    alarm_key,
    parse_telemetry_key,
    publish_ns,
    telemetry_key_exprs,
    zenoh_config,
)
from twin.telemetry.schema import decode_zone_sample
from viewer.scene3d import Snapshot
from viewer.targets import ALARM_WINDOW_S, vpd_target_kpa, zone_vpd_kpa
from viewer.twin_source import aggregate, quantity_groups

__all__ = ["LiveFeed"]

log = logging.getLogger("viewer.live")


class LiveFeed:
    """Subscribe a :class:`~viewer.app.FacilityView` (or anything with ``apply_live(snapshot)``,
    ``facility`` and ``zone_ids``) to its facility's live telemetry (module docstring).

    Parameters
    ----------
    view : FacilityView
    connect, listen : sequence of str
        Zenoh endpoints (``tcp/127.0.0.1:7447``); with neither, scouting finds peers.
    mode : {"peer", "client"}
    """

    def __init__(self, view, *, connect: Sequence[str] = (), listen: Sequence[str] = (),
                 mode: Literal["peer", "client"] = "peer") -> None:
        import zenoh

        self.view = view
        fac = view.facility
        self.facility_id = fac.id
        self.zone_ids = list(view.zone_ids)
        self._zone_index = {z: i for i, z in enumerate(self.zone_ids)}
        spec = {z.id: z for z in fac.zones}
        self._n_points = {z: len(spec[z].sensor_points()) for z in self.zone_ids}
        self._groups = {z: quantity_groups(spec[z].sensor_points()) for z in self.zone_ids}
        quantities = sorted({q for g in self._groups.values() for q in g})
        nz = len(self.zone_ids)
        self.values = {q: np.full(nz, np.nan) for q in quantities}
        self.values["vpd"] = np.full(nz, np.nan)
        self.quality = {q: np.zeros(nz, dtype=np.uint8) for q in quantities}
        self.peak = np.full(nz, np.nan)
        self.t_ns = 0
        self.cycle_start_ns: int | None = None  # day 0 of the crop cycles: the first sample's time
        self.alarms: list[tuple[int, str | None]] = []
        self.received = 0
        self.applied = 0
        self.rejected: collections.Counter[str] = collections.Counter()
        self.latencies_ms: collections.deque[float] = collections.deque(maxlen=100_000)
        self.apply_ms: collections.deque[float] = collections.deque(maxlen=100_000)
        self.last_applied_seq: dict[str, int] = {}
        self._pending: list[tuple[int, object, int]] = []
        self._plock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._applied_cv = threading.Condition()
        anything = bool(connect or listen)
        self.session = zenoh.open(zenoh_config(mode=mode, connect=connect, listen=listen,
                                               scouting=not anything))
        self._subs = [self.session.declare_subscriber(k, self._on_sample)
                      for k in telemetry_key_exprs([self.facility_id])]
        self._subs.append(self.session.declare_subscriber(alarm_key(self.facility_id), self._on_alarm))
        self._thread = threading.Thread(target=self._apply_loop, name="viewer-live", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ transport thread
    def _reject(self, kind: str, why: str) -> None:
        if not self.rejected[kind]:
            log.warning("live view: refused a telemetry put (%s): %s", kind, why)
        self.rejected[kind] += 1

    def _on_sample(self, sample) -> None:
        key = str(sample.key_expr)
        att = sample.attachment
        pub = publish_ns(None if att is None else att.to_bytes())
        parsed = parse_telemetry_key(key)
        if parsed is None or parsed[0] != self.facility_id:
            self._reject("key", f"expected canopy/{self.facility_id}/<zone>/telemetry, found {key!r}")
            return
        zone = parsed[1]
        if zone not in self._zone_index:
            self._reject("zone", f"zone {zone!r} expected among the spec's zones {self.zone_ids}")
            return
        try:
            smp = decode_zone_sample(sample.payload.to_bytes())
        except Exception as exc:  # TelemetryFormatError and friends: a malformed payload
            self._reject("payload", f"{key}: {exc}")
            return
        if smp.facility_id != self.facility_id or smp.zone_id != zone:
            self._reject("ids", f"{key}: payload names {smp.facility_id}/{smp.zone_id}")
            return
        if smp.values.size != self._n_points[zone]:
            self._reject("catalogue", f"{key}: expected {self._n_points[zone]} values (the zone's point "
                                      f"catalogue), found {smp.values.size}")
            return
        with self._plock:
            self._pending.append((self._zone_index[zone], smp, pub))
            self.received += 1
        self._wake.set()

    def _on_alarm(self, sample) -> None:
        try:
            msg = json.loads(sample.payload.to_bytes())
            alarm = msg["alarm"]
            zone = alarm.get("zone_id")
            t = alarm.get("start_ns")
            if t is None:
                t = ((alarm.get("evidence") or {}).get("window") or {}).get("start_ns")
            t = None if t is None else int(t)
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            self._reject("alarm", f"expected JSON {{event, alarm: {{zone_id, ...}}}}, found an error: {exc}")
            return
        with self._plock:
            self._pending.append((-1, (t, zone if zone in self._zone_index else None), -1))
        self._wake.set()

    # ------------------------------------------------------------------ applier thread
    def _apply_loop(self) -> None:
        while not self._stop.is_set():
            if not self._wake.wait(timeout=0.5):
                continue
            self._wake.clear()
            with self._plock:
                batch, self._pending = self._pending, []
            if batch:
                try:
                    self._apply(batch)
                except Exception:  # keep the live view alive; the next sample redraws
                    log.exception("live view: applying %d samples failed", len(batch))

    def _apply(self, batch) -> None:
        t_start = time.perf_counter()
        zones = self.zone_ids
        for zi, smp, _ in batch:
            if zi < 0:  # an alarm: (its start or None, zone or None); shown from then for the window
                t_alarm, zone = smp
                self.alarms.append((self.t_ns if t_alarm is None else t_alarm, zone))
                continue
            z = zones[zi]
            vals, qual = aggregate(smp.values[None, :], smp.quality[None, :], self._groups[z])
            for q, a in vals.items():
                self.values[q][zi] = a[0]
            for q, a in qual.items():
                self.quality[q][zi] = a[0]
            self.values["vpd"][zi] = zone_vpd_kpa(self.values.get("air_t", np.full(len(zones), np.nan))[zi],
                                                  self.values.get("air_rh", np.full(len(zones), np.nan))[zi])
            if "power" in vals and np.isfinite(vals["power"][0]):
                self.peak[zi] = np.fmax(self.peak[zi], vals["power"][0])
            self.t_ns = max(self.t_ns, int(smp.t_ns))
            self.last_applied_seq[z] = int(smp.sequence)
        if self.cycle_start_ns is None:
            self.cycle_start_ns = self.t_ns
        target = vpd_target_kpa(self.view.facility, np.array([self.t_ns]), cycle_start_ns=self.cycle_start_ns)[0]
        win = int(ALARM_WINDOW_S * 1e9)
        self.alarms = [(t, z) for t, z in self.alarms if t > self.t_ns - win]
        snap = Snapshot(t_ns=self.t_ns, values={q: a.copy() for q, a in self.values.items()},
                        quality={q: a.copy() for q, a in self.quality.items()}, vpd_target_kpa=target,
                        power_peak_w=self.peak.copy(), alarm_zones=[z for _, z in self.alarms])
        self.view.apply_live(snap)
        done = time.time_ns()
        self.apply_ms.append(1e3 * (time.perf_counter() - t_start))
        for zi, _, pub in batch:
            if zi >= 0 and pub >= 0:
                self.latencies_ms.append((done - pub) / 1e6)
        with self._applied_cv:
            self.applied += sum(1 for zi, _, _ in batch if zi >= 0)
            self._applied_cv.notify_all()

    def wait_applied(self, n: int, timeout: float) -> bool:
        """Wait until ``n`` telemetry samples have been applied (True) or ``timeout`` [s] passed."""
        end = time.monotonic() + timeout
        with self._applied_cv:
            while self.applied < n:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._applied_cv.wait(left)
        return True

    def close(self) -> None:
        """Stop the applier thread and close the Zenoh session."""
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # already closed with the session
                pass
        self.session.close()
