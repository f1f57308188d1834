"""The live edge agent: publish telemetry over Zenoh, buffer it locally, serve history, take recipes.

An :class:`EdgeAgent` samples a :class:`SampleSource` (the facility's twin: true point values
per zone) every ``sample_period_s`` of simulated time, turns true values into readings through
optional :class:`twin.sensors.SensorSimulator` s, encodes each zone sample with
:func:`twin.telemetry.schema.encode_block` and

- publishes it on ``canopy/<facility>/<zone>/telemetry`` (congestion control BLOCK, attachment =
  sequence number, publish wall time and, for a simulated run, the timebase declaration:
  :func:`twin.telemetry.keyspace.pack_attachment`; the key space is :mod:`twin.telemetry.keyspace`);
- writes the same message into its :class:`twin.edge.buffer.RollingBuffer`;
- serves ``canopy/<facility>/history`` (selector parameters ``zone``, ``start``, ``end`` in ns,
  ``start <= t < end``, each optional): one reply per buffered sample, in time order per zone,
  with the very bytes that were published;
- subscribes to ``canopy/<facility>/recipe``; each recipe is checked by
  :func:`twin.control.guardrails.check_recipe`, applied to the source when accepted, cached in
  ``<buffer_dir>/recipe.json`` (an agent that restarts resumes from it) and answered on
  ``canopy/<facility>/ack``.

Simulated time runs ``speed`` times faster than wall time. An agent whose speed is not 1 is a
*simulated run*: it declares its timebase (run id, speed, anchor of simulated to wall time) in
every telemetry attachment and in the ``canopy.timebase`` metadata record of its buffer
segments, so the cloud files its samples under the run, apart from the facility's real-time
data (``docs/edge.md``, "Timebase"). Nothing depends on a subscriber or a
router being present: with no network the agent keeps sampling and buffering (edge-first).

:class:`MultiAgentLauncher` runs many agents in one process on one Zenoh session with one timer
loop.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Mapping, Protocol, Sequence, runtime_checkable

import numpy as np
import zenoh
from numpy.typing import NDArray

from twin.edge.buffer import RollingBuffer
from twin.control.guardrails import Guardrails, RecipeDecision, check_recipe
from twin.errors import SimulationError, TwinError
from twin.sensors.simulate import SensorSimulator
from twin.spec.recipe import Recipe
from twin.telemetry.keyspace import (ack_key, history_attachment, history_key, pack_attachment, recipe_key,
                                     telemetry_key, zenoh_config)
from twin.telemetry.schema import FaultLabel, Layout, PointInfo, check_id, encode_block, make_layout
from twin.telemetry.timebase import Timebase, TimebaseError, check_speed

log = logging.getLogger("twin.edge.agent")

NS_PER_S = 1_000_000_000
DEFAULT_BUFFER_BYTES = 256 * 1024 * 1024
RECIPE_CACHE = "recipe.json"


@runtime_checkable
class SampleSource(Protocol):
    """What drives an agent: the facility's true state, sample by sample."""

    def next_sample(self, t_ns: int) -> Mapping[str, NDArray[np.floating]]:
        """True point values per zone at simulated time ``t_ns`` [ns], in catalogue order and units."""
        ...

    def apply_recipe(self, recipe: Recipe) -> None:
        """Start following an accepted recipe."""
        ...


class EdgeAgent:
    """One facility's edge: telemetry publisher, local buffer, history queryable, recipe inbox.

    Parameters
    ----------
    facility_id : str
    zones : mapping of str to sequence of PointInfo
        Point catalogue of each zone, in the order the source returns values.
    source : SampleSource
    session_config : zenoh.Config, optional
        Used when the agent opens its own session (:meth:`start` without a session, or
        :meth:`run`). Default: peer mode, no endpoints, no scouting (isolated).
    buffer_dir : str or Path
        Folder of the rolling MCAP buffer and the recipe cache.
    buffer_max_bytes : int
        Bound of the buffer on disk [bytes].
    speed : float
        Simulated seconds per wall second (1 = real time, 60 = one minute per second).
    sample_period_s : float
        Simulated time between samples [s].
    t0_ns : int, optional
        Simulated time of the first sample [ns since the Unix epoch]; default: now.
    sensors : mapping of str to SensorSimulator, optional
        Sensor model per zone; zones without one publish the source's values as they are.
    guardrails : Guardrails, optional
    current_recipe : Recipe, optional
        Recipe in force at start; default: the cached one in ``buffer_dir`` if any.
    fault_labels : sequence of FaultLabel
        Ground truth of injected faults, written into the buffer segments they overlap.
    segment_bytes : int, optional
        See :class:`RollingBuffer`.
    fleet : str
    seed : int
    simulated : bool, optional
        Declare a simulated timebase (see the module docstring). Default: ``speed != 1``.
        ``simulated=False`` at another speed replays times as the facility's real data (the
        cloud then checks them against its own clock, as any real-time sample).
    """

    def __init__(
        self,
        facility_id: str,
        zones: Mapping[str, Sequence[PointInfo]],
        source: SampleSource,
        *,
        session_config: zenoh.Config | None = None,
        buffer_dir: str | os.PathLike[str],
        buffer_max_bytes: int = DEFAULT_BUFFER_BYTES,
        speed: float = 1.0,
        sample_period_s: float = 1.0,
        t0_ns: int | None = None,
        sensors: Mapping[str, SensorSimulator] | None = None,
        guardrails: Guardrails | None = None,
        current_recipe: Recipe | None = None,
        fault_labels: Sequence[FaultLabel] = (),
        segment_bytes: int | None = None,
        fleet: str = "",
        seed: int = 0,
        simulated: bool | None = None,
    ) -> None:
        self.facility_id = check_id(facility_id, what="facility_id")
        if not zones:
            raise SimulationError("EdgeAgent: expected at least one zone, found none")
        if not speed > 0 or not sample_period_s > 0:
            raise SimulationError(
                f"EdgeAgent: expected speed > 0 and sample_period_s > 0, found {speed}, {sample_period_s}"
            )
        if not isinstance(source, SampleSource):
            raise SimulationError(
                f"EdgeAgent: expected a SampleSource (next_sample, apply_recipe), found {type(source).__name__}"
            )
        self.zones = {check_id(z, what="zone_id"): tuple(p) for z, p in zones.items()}
        self.source = source
        self.session_config = session_config
        self.speed = float(speed)
        self.period_ns = int(round(sample_period_s * NS_PER_S))
        self.t0_ns = time.time_ns() // self.period_ns * self.period_ns if t0_ns is None else int(t0_ns)
        self.simulated = self.speed != 1.0 if simulated is None else bool(simulated)
        if self.simulated:
            try:
                check_speed(self.speed)
            except TimebaseError as exc:
                raise SimulationError(f"EdgeAgent: {exc}") from None
        self.run_id = uuid.uuid4().hex if self.simulated else None
        """The simulated run's id (32 hex digits; None for real time): one per agent start."""
        self.timebase: Timebase | None = None
        """The declared timebase of a simulated run, once its clock is anchored (:meth:`begin_clock`)."""
        self.sensors = dict(sensors or {})
        unknown = set(self.sensors) - set(self.zones)
        if unknown:
            raise SimulationError(f"sensors: zones {sorted(unknown)} are not among {sorted(self.zones)}")
        self.guardrails = guardrails or Guardrails()
        self.buffer_dir = Path(buffer_dir)
        self.buffer = RollingBuffer(
            self.buffer_dir, facility_id=self.facility_id, zones=self.zones,
            max_bytes=buffer_max_bytes, segment_bytes=segment_bytes, fleet=fleet, seed=seed,
            faults=fault_labels,
        )
        self.layouts: dict[str, Layout] = {
            z: make_layout(facility_id=self.facility_id, zone_id=z, n_points=len(p))
            for z, p in self.zones.items()
        }
        self.sequence: dict[str, int] = dict(self.buffer.next_sequence)
        self.samples_taken = 0
        self.published = 0
        self.acks: list[dict[str, Any]] = []
        self._lock = threading.RLock()
        self._session: zenoh.Session | None = None
        self._owns_session = False
        self._pubs: dict[str, Any] = {}
        self._ack_pub: Any = None
        self._decls: list[Any] = []
        self._wall0: float | None = None
        self.current_recipe = current_recipe if current_recipe is not None else self._load_cached_recipe()
        if self.current_recipe is not None:
            self.source.apply_recipe(self.current_recipe)

    # ------------------------------------------------------------------ recipe cache

    def _load_cached_recipe(self) -> Recipe | None:
        p = self.buffer_dir / RECIPE_CACHE
        if not p.exists():
            return None
        d = check_recipe(p.read_bytes(), guardrails=self.guardrails)
        if not d.accepted:
            log.warning("ignored cached recipe %s: %s", p, d.reason)
            return None
        log.info("%s: resuming from cached recipe %s", self.facility_id, d.recipe_id)
        return d.recipe

    def _save_recipe(self, recipe: Recipe) -> None:
        p = self.buffer_dir / RECIPE_CACHE
        tmp = p.with_suffix(".json.tmp")
        tmp.write_text(recipe.model_dump_json(by_alias=True))
        os.replace(tmp, p)

    # ------------------------------------------------------------------ network

    def start(self, session: zenoh.Session | None = None) -> None:
        """Declare publishers, the history queryable and the recipe subscriber.

        With ``session`` None the agent opens (and later closes) its own from ``session_config``.
        """
        if self._session is not None:
            return
        if session is None:
            session = zenoh.open(self.session_config or zenoh_config())
            self._owns_session = True
        self._session = session
        for z in self.zones:
            self._pubs[z] = session.declare_publisher(
                telemetry_key(self.facility_id, z),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        self._ack_pub = session.declare_publisher(ack_key(self.facility_id))
        self._decls.append(session.declare_queryable(history_key(self.facility_id), self._on_history))
        self._decls.append(session.declare_subscriber(recipe_key(self.facility_id), self._on_recipe))

    def _on_history(self, query: Any) -> None:
        key = history_key(self.facility_id)
        try:
            params = query.parameters
            zone = params.get("zone") or None
            bounds = []
            for name in ("start", "end"):
                raw = params.get(name)
                if raw in (None, ""):
                    bounds.append(None)
                    continue
                try:
                    bounds.append(int(raw))
                except ValueError:
                    query.reply_err(f"parameter {name}: expected an integer time in ns, found {raw!r}".encode())
                    return
            if zone is not None and zone not in self.zones:
                query.reply_err(f"parameter zone: expected one of {sorted(self.zones)}, found {zone!r}".encode())
                return
            n = 0
            for _, msg in self.buffer.query(zone=zone, start_ns=bounds[0], end_ns=bounds[1]):
                query.reply(key, msg, attachment=history_attachment(msg))
                n += 1
            log.info("%s: served %d history samples (zone=%s, start=%s, end=%s)",
                     self.facility_id, n, zone, bounds[0], bounds[1])
        except Exception:  # a failing handler must not kill the agent; the caller sees a timeout
            log.exception("%s: history query failed", self.facility_id)
        finally:
            query.drop()

    def _on_recipe(self, sample: Any) -> None:
        decision = self.receive_recipe(sample.payload.to_bytes())
        ack = decision.ack(facility_id=self.facility_id, t_ns=self.sim_time_ns)
        with self._lock:
            self.acks.append(ack)
        if self._ack_pub is not None:
            self._ack_pub.put(json.dumps(ack).encode())

    def receive_recipe(self, payload: bytes | str | dict[str, Any] | Recipe) -> RecipeDecision:
        """Check a recipe against the guardrails and, if accepted, apply and cache it."""
        decision = check_recipe(payload, current=self.current_recipe, guardrails=self.guardrails)
        if decision.accepted and decision.recipe is not None:
            try:
                with self._lock:
                    self.source.apply_recipe(decision.recipe)
                    self.current_recipe = decision.recipe
            except (TwinError, ValueError) as exc:
                decision = RecipeDecision(
                    accepted=False, reason=f"source rejected the recipe: {exc}",
                    recipe_id=decision.recipe_id, recipe=None,
                )
            else:
                self._save_recipe(decision.recipe)
        log.info("%s: recipe %s %s: %s", self.facility_id, decision.recipe_id,
                 "accepted" if decision.accepted else "rejected", decision.reason)
        return decision

    # ------------------------------------------------------------------ sampling

    @property
    def sim_time_ns(self) -> int:
        """Simulated time of the next sample [ns]."""
        return self.t0_ns + self.samples_taken * self.period_ns

    def step(self) -> int:
        """Take, publish and buffer one sample of every zone; returns its simulated time [ns]."""
        t = self.sim_time_ns
        if self.simulated and self.timebase is None:  # stepped by hand: anchor at the first sample
            self._anchor(t, time.time_ns())
        tb = self.timebase
        with self._lock:
            true = self.source.next_sample(t)
            for z, pts in self.zones.items():
                if z not in true:
                    raise SimulationError(f"source: expected a sample for zone {z!r}, found zones {sorted(true)}")
                v = np.asarray(true[z], dtype=float)
                if v.shape != (len(pts),):
                    raise SimulationError(
                        f"source: zone {z!r}: expected {len(pts)} values, found shape {v.shape}"
                    )
                sim = self.sensors.get(z)
                if sim is not None:
                    values, quality = sim.read(t, v)
                else:
                    values, quality = v, np.zeros(v.shape, dtype=np.uint8)
                seq = self.sequence[z]
                msg = encode_block(
                    self.layouts[z], t_ns=np.array([t], dtype=np.int64), sequence=np.array([seq & 0xFFFFFFFF]),
                    values=values.reshape(1, -1), quality=quality.reshape(1, -1),
                ).tobytes()
                pub = self._pubs.get(z)
                if pub is not None:
                    pub.put(msg, attachment=pack_attachment(seq, time.time_ns(), tb))
                    self.published += 1
                self.buffer.append(z, t_ns=t, sequence=seq, values=values, quality=quality, message=msg)
                self.sequence[z] = seq + 1
            self.samples_taken += 1
        return t

    def next_due_wall(self) -> float:
        """Monotonic wall time [s] at which the next sample is due (after :meth:`begin_clock`)."""
        if self._wall0 is None:
            raise SimulationError("EdgeAgent: clock not started; call begin_clock() first")
        return self._wall0 + self.samples_taken * self.period_ns / NS_PER_S / self.speed

    def begin_clock(self, wall0: float | None = None) -> None:
        """Pin simulated ``t0_ns`` (sample 0) to monotonic wall time ``wall0`` [s] (default now)."""
        mono = time.monotonic()
        w = mono if wall0 is None else float(wall0)
        self._wall0 = w - self.samples_taken * self.period_ns / NS_PER_S / self.speed
        if self.simulated:  # sample k is due at wall0 + k * period / speed
            self._anchor(self.t0_ns, time.time_ns() + int(round((self._wall0 - mono) * NS_PER_S)))

    def _anchor(self, sim_ns: int, wall_ns: int) -> None:
        """Declare the simulated run's clock: simulated time ``sim_ns`` at wall time ``wall_ns`` [ns]."""
        assert self.run_id is not None
        self.timebase = Timebase(self.run_id, self.speed, int(sim_ns), int(wall_ns))
        self.buffer.timebase = self.timebase.metadata()
        log.info("%s: simulated run %s at %gx, simulated %d ns at wall %d ns", self.facility_id, self.run_id,
                 self.speed, sim_ns, wall_ns)

    def catch_up(self, now: float, *, before: bool = False) -> int:
        """Take every sample due at monotonic wall time ``now`` [s] (``before``: due strictly
        before ``now``); returns how many."""
        n = 0
        while self.next_due_wall() < now if before else self.next_due_wall() <= now:
            self.step()
            n += 1
        return n

    def run(self, *, duration_s: float | None = None, stop_event: threading.Event | None = None) -> None:
        """Run in the calling thread on its own session until ``duration_s`` (wall) or ``stop_event``."""
        launcher = MultiAgentLauncher([self], session_config=self.session_config, session=self._session)
        try:
            launcher.run(duration_s=duration_s, stop_event=stop_event)
        finally:
            launcher.close()

    def close(self) -> None:
        """Undeclare everything, close an owned session, close the buffer's open segment."""
        for d in self._decls:
            try:
                d.undeclare()
            except zenoh.ZError:
                pass
        self._decls.clear()
        for p in list(self._pubs.values()) + ([self._ack_pub] if self._ack_pub is not None else []):
            try:
                p.undeclare()
            except zenoh.ZError:
                pass
        self._pubs.clear()
        self._ack_pub = None
        if self._owns_session and self._session is not None:
            self._session.close()
        self._session = None
        self._owns_session = False
        with self._lock:
            self.buffer.close()


class MultiAgentLauncher:
    """Many agents in one process: one Zenoh session, one timer loop.

    Parameters
    ----------
    agents : sequence of EdgeAgent
        Agents with distinct facility ids.
    session_config : zenoh.Config, optional
        Config of the shared session; default isolated peer (see :func:`zenoh_config`).
    session : zenoh.Session, optional
        An open session to use instead (the launcher does not close it).
    """

    def __init__(
        self,
        agents: Sequence[EdgeAgent],
        *,
        session_config: zenoh.Config | None = None,
        session: zenoh.Session | None = None,
    ) -> None:
        ids = [a.facility_id for a in agents]
        if not ids or len(set(ids)) != len(ids):
            raise SimulationError(f"MultiAgentLauncher: expected distinct facility ids, found {ids}")
        self.agents = list(agents)
        self.session_config = session_config
        self.session: zenoh.Session | None = session
        self._owns_session = session is None
        self._started = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Open the shared session and start every agent on it."""
        if self._started:
            return
        if self.session is None:
            self.session = zenoh.open(self.session_config or zenoh_config())
        for a in self.agents:
            a.start(self.session)
        self._started = True

    def run(self, *, duration_s: float | None = None, stop_event: threading.Event | None = None) -> None:
        """Timer loop in the calling thread until ``duration_s`` wall seconds or a stop.

        A run with ``duration_s`` ends with every sample due before its deadline taken, so it
        yields ``ceil(duration_s * speed / period)`` samples per agent even when a step stalls
        (a slow disk, a garbage-collection pause): a late sample is taken late, not dropped.
        """
        self.start()
        stop = stop_event or self._stop
        now = time.monotonic()
        deadline = None if duration_s is None else now + duration_s
        for a in self.agents:
            a.begin_clock(now)
        while not stop.is_set() and not self._stop.is_set():
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                for a in self.agents:
                    a.catch_up(deadline, before=True)
                break
            for a in self.agents:
                a.catch_up(now)
            wake = min(a.next_due_wall() for a in self.agents)
            if deadline is not None:
                wake = min(wake, deadline)
            stop.wait(max(0.0, wake - time.monotonic()))

    def start_background(self, *, duration_s: float | None = None) -> threading.Thread:
        """Run the timer loop in a daemon thread; :meth:`stop` ends it."""
        self.start()
        self._thread = threading.Thread(target=self.run, kwargs={"duration_s": duration_s},
                                        name="canopy-edge-timer", daemon=True)
        self._thread.start()
        return self._thread

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the timer loop and wait for it [s]."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def close(self) -> None:
        """Stop, close every agent and the shared session."""
        self.stop()
        for a in self.agents:
            a.close()
        if self.session is not None and self._owns_session:
            self.session.close()
        self.session = None
        self._started = False

    def __enter__(self) -> "MultiAgentLauncher":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
