"""Fault injection with ground truth, from a seeded schedule.

Kinds (:data:`FaultKind`):

sensor faults (change readings of the labelled points, inside the labelled window only)
    ``drift`` slow ramp from 0 at ``start_ns``; ``stuck`` the reading holds the value sensed at
    the first sample of the window; ``spike`` a constant offset for 1-3 samples; ``dropout``
    NaN (quality MISSING); ``failed_sensor`` one sensor of a co-located group pegged at the low
    end of its span (an open-circuit / wire-break reading), silently.
equipment and process faults (no points; exposed to the physics as series by :func:`disturbance_series`)
    ``equipment_degradation`` COP or capacity multiplier falling linearly from 1 to
    ``final_multiplier`` over the window (1 again after it: repaired); ``irrigation_anomaly``
    a multiplier on delivered irrigation volume (clogged emitters < 1, leak > 1: an abnormal
    dry-back); ``door_open`` and ``equipment_trip`` windows as boolean event series.

A window is ``start_ns <= t < end_ns`` [ns]. A :class:`Fault` is the telemetry's fault record
(:class:`twin.telemetry.schema.FaultLabel`, the ``/faults`` channel) with the simulation's rules;
labels are plain dicts (:meth:`Fault.to_dict`) or the plain record (:meth:`Fault.to_label`).
Parameter keys carry their unit.

The default rates and durations in :class:`FaultRates` are our assumptions for a plausible
synthetic fleet; the paper reports only that sensor drift was the dominant operational
problem (Section VII), not rates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, Mapping, Sequence, get_args

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.errors import DomainError
from twin.sensors.crosscheck import peer_groups
from twin.sensors.measurement import zone_stream_seed
from twin.spec.sensors import TABLE_I, SensorPoint
from twin.telemetry.schema import FaultLabel

FaultKind = Literal[
    "drift", "stuck", "spike", "dropout", "failed_sensor",
    "equipment_degradation", "irrigation_anomaly", "door_open", "equipment_trip",
]
SENSOR_KINDS: tuple[str, ...] = ("drift", "stuck", "spike", "dropout", "failed_sensor")
EVENT_KINDS: tuple[str, ...] = ("equipment_degradation", "irrigation_anomaly", "door_open", "equipment_trip")
NS_PER_S = 1_000_000_000
NS_PER_DAY = 86_400 * NS_PER_S


@dataclass(frozen=True, slots=True)
class Fault(FaultLabel):
    """One injected fault and its ground truth: the telemetry's fault record
    (:class:`twin.telemetry.schema.FaultLabel`: ``fault_id``, ``kind``, ``start_ns``, ``end_ns``,
    ``zone_id``, ``points``, ``params``) with the simulation's rules.

    Rules on top of the record's: ``kind`` is a :data:`FaultKind`, the window
    ``start_ns <= t < end_ns`` [ns since the Unix epoch] is not empty, sensor faults name their
    points and equipment/process faults none (:class:`twin.errors.DomainError`). Times are stored
    as Python ints; ``params`` are kind-specific, units in the key names.
    """

    def __post_init__(self) -> None:
        if self.kind not in get_args(FaultKind):
            raise DomainError(f"fault kind: expected one of {get_args(FaultKind)}, found {self.kind!r}")
        if not 0 <= self.start_ns < self.end_ns:
            raise DomainError(
                f"fault {self.fault_id!r}: expected 0 <= start_ns < end_ns, found "
                f"{self.start_ns}, {self.end_ns}"
            )
        if (self.kind in SENSOR_KINDS) != bool(self.points):
            raise DomainError(
                f"fault {self.fault_id!r} ({self.kind}): expected points for sensor faults and "
                f"none for equipment/process faults, found {list(self.points)}"
            )
        object.__setattr__(self, "start_ns", int(self.start_ns))
        object.__setattr__(self, "end_ns", int(self.end_ns))
        FaultLabel.__post_init__(self)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready label: fault_id, kind, zone_id, start_ns, end_ns, points, params."""
        return {
            "fault_id": self.fault_id, "kind": self.kind, "zone_id": self.zone_id,
            "start_ns": int(self.start_ns), "end_ns": int(self.end_ns),
            "points": list(self.points), "params": dict(self.params),
        }

    def to_label(self) -> FaultLabel:
        """The plain record as written on the telemetry ``/faults`` channel."""
        return FaultLabel(
            fault_id=self.fault_id, kind=self.kind, start_ns=self.start_ns, end_ns=self.end_ns,
            zone_id=self.zone_id, points=self.points, params=dict(self.params),
        )


@dataclass(frozen=True)
class FaultRates:
    """Mean occurrence rate [1/day per zone] and duration range [s] of each fault kind.

    All defaults are our assumptions (see module docstring).
    """

    rate_per_day: Mapping[str, float] = field(default_factory=lambda: {
        "drift": 0.05, "stuck": 0.05, "spike": 0.5, "dropout": 0.5, "failed_sensor": 0.02,
        "equipment_degradation": 0.01, "irrigation_anomaly": 0.03, "door_open": 1.0,
        "equipment_trip": 0.05,
    })
    duration_s: Mapping[str, tuple[float, float]] = field(default_factory=lambda: {
        "drift": (6 * 3600.0, 3 * 86400.0), "stuck": (600.0, 6 * 3600.0), "spike": (1.0, 3.0),
        "dropout": (5.0, 1800.0), "failed_sensor": (3600.0, 2 * 86400.0),
        "equipment_degradation": (86400.0, 7 * 86400.0), "irrigation_anomaly": (3 * 3600.0, 86400.0),
        "door_open": (60.0, 600.0), "equipment_trip": (300.0, 3600.0),
    })

    @classmethod
    def none(cls) -> "FaultRates":
        """Rates of a fault-free run: every kind at 0 per day (default durations)."""
        return cls(rate_per_day={k: 0.0 for k in get_args(FaultKind)})

    def __post_init__(self) -> None:
        for k in list(self.rate_per_day) + list(self.duration_s):
            if k not in get_args(FaultKind):
                raise DomainError(f"FaultRates: unknown fault kind {k!r}; expected one of {get_args(FaultKind)}")
        for k, (a, b) in self.duration_s.items():
            if not 0 < a <= b:
                raise DomainError(f"FaultRates.duration_s[{k!r}]: expected 0 < min <= max, found ({a}, {b})")
        for k, r in self.rate_per_day.items():
            if not r >= 0:
                raise DomainError(f"FaultRates.rate_per_day[{k!r}]: expected >= 0, found {r}")


def _typical_magnitude(p: SensorPoint) -> float:
    """Half of the Table I transmitter span: a typical reading for relative accuracies [unit]."""
    lo, hi = TABLE_I[p.quantity].scale
    return 0.5 * (abs(lo) + abs(hi))


def _params(kind: str, p: SensorPoint | None, rng: np.random.Generator, equipment: Sequence[str]) -> dict[str, Any]:
    sign = 1.0 if rng.random() < 0.5 else -1.0
    if kind == "drift":
        assert p is not None
        if p.accuracy_kind == "rel":
            return {"rate_rel_per_day": sign * float(rng.uniform(1.0, 5.0)) * p.accuracy}
        return {"rate_per_day": sign * float(rng.uniform(1.0, 5.0)) * p.accuracy, "unit": p.unit}
    if kind == "spike":
        assert p is not None
        a = p.accuracy * (_typical_magnitude(p) if p.accuracy_kind == "rel" else 1.0)
        return {"amplitude": sign * float(rng.uniform(5.0, 20.0)) * a, "unit": p.unit}
    if kind == "stuck":
        return {"hold": "value sensed at the first sample of the window"}
    if kind == "dropout":
        return {}
    if kind == "failed_sensor":
        assert p is not None
        return {"fail_value": float(TABLE_I[p.quantity].scale[0]), "unit": p.unit}
    if kind == "equipment_degradation":
        return {
            "target": "cop" if rng.random() < 0.5 else "capacity",
            "equipment": str(equipment[int(rng.integers(len(equipment)))]),
            "final_multiplier": float(rng.uniform(0.6, 0.9)),
        }
    if kind == "irrigation_anomaly":
        clogged = rng.random() < 0.6
        return {
            "mode": "clogged" if clogged else "leak",
            "volume_multiplier": float(rng.uniform(0.3, 0.7) if clogged else rng.uniform(1.3, 1.8)),
        }
    if kind == "door_open":
        return {}
    if kind == "equipment_trip":
        return {"equipment": str(equipment[int(rng.integers(len(equipment)))])}
    raise DomainError(f"unknown fault kind {kind!r}")  # pragma: no cover - kinds checked above


def draw_fault_schedule(
    *,
    zone_id: str,
    points: Sequence[SensorPoint],
    start_ns: int,
    end_ns: int,
    seed: int,
    rates: FaultRates | None = None,
    sample_period_s: float = 1.0,
    equipment: Sequence[str] = ("hvac",),
) -> list[Fault]:
    """Draw a zone's faults for ``[start_ns, end_ns)`` from a seeded Poisson schedule.

    Occurrences of each kind are a Poisson process with ``rates.rate_per_day``; start times are
    uniform and snapped to the sample grid ``start_ns + j * sample_period_s``; durations are
    uniform in ``rates.duration_s``, clipped to the horizon. A sensor fault picks a point at
    random (``failed_sensor`` only among points with a co-located peer); two sensor faults never
    overlap on one point (a draw that would is discarded), so each label is the only cause of
    change in its window.

    Returns
    -------
    list of Fault, sorted by (start_ns, fault_id); ids are ``"{zone_id}-{kind}-{j}"``.
    """
    rates = rates or FaultRates()
    if end_ns <= start_ns:
        raise DomainError(f"expected start_ns < end_ns, found {start_ns}, {end_ns}")
    if sample_period_s <= 0:
        raise DomainError(f"sample_period_s: expected > 0, found {sample_period_s}")
    rng = np.random.default_rng(zone_stream_seed(seed, zone_id, stream=2))
    period_ns = int(round(sample_period_s * NS_PER_S))
    n_slots = max(1, (end_ns - start_ns) // period_ns)
    days = (end_ns - start_ns) / NS_PER_DAY
    grouped = {i for idx in peer_groups(points).values() for i in idx}
    busy: dict[str, list[tuple[int, int]]] = {}
    faults: list[Fault] = []
    for kind in get_args(FaultKind):
        rate = float(rates.rate_per_day.get(kind, 0.0))
        count = int(rng.poisson(rate * days)) if rate > 0 else 0
        dmin, dmax = rates.duration_s.get(kind, (sample_period_s, sample_period_s))
        for j in range(count):
            s = start_ns + int(rng.integers(n_slots)) * period_ns
            dur_ns = max(period_ns, int(round(rng.uniform(dmin, dmax) * NS_PER_S)))
            if kind == "spike":
                dur_ns = max(1, int(round(dur_ns / period_ns))) * period_ns
            e = min(end_ns, s + dur_ns)
            p: SensorPoint | None = None
            if kind in SENSOR_KINDS:
                pool = [i for i in range(len(points)) if kind != "failed_sensor" or i in grouped]
                if not pool:
                    continue
                p = points[pool[int(rng.integers(len(pool)))]]
                params = _params(kind, p, rng, equipment)
                if any(s < b and a < e for a, b in busy.get(p.point, [])):
                    continue  # would overlap another sensor fault on this point
                busy.setdefault(p.point, []).append((s, e))
            else:
                params = _params(kind, None, rng, equipment)
            faults.append(Fault(
                fault_id=f"{zone_id}-{kind}-{j}", kind=kind, zone_id=zone_id, start_ns=s,
                end_ns=e, points=(p.point,) if p is not None else (), params=params,
            ))
    faults.sort(key=lambda f: (f.start_ns, f.fault_id))
    return faults


class FaultInjector:
    """Apply a zone's sensor faults to sensed values, sample by sample or in blocks.

    Stateful only for ``stuck`` faults (the held value is captured at the first sample of the
    window that this injector sees), so streaming one sample at a time and applying a whole
    block give the same result.

    Parameters
    ----------
    faults : sequence of Fault
        Faults of one zone; equipment/process faults are ignored here.
    point_names : sequence of str
        The zone's point names in column order.
    """

    def __init__(self, faults: Sequence[Fault], point_names: Sequence[str]) -> None:
        col = {n: i for i, n in enumerate(point_names)}
        self._faults: list[tuple[Fault, int]] = []
        for f in faults:
            if f.kind not in SENSOR_KINDS:
                continue
            for name in f.points:
                if name not in col:
                    raise DomainError(
                        f"fault {f.fault_id!r}: point {name!r} is not in the zone; expected one of "
                        f"{list(point_names)[:8]}..."
                    )
                self._faults.append((f, col[name]))
        self._held: dict[str, float] = {}
        self._n = len(col)

    def apply(self, t_ns: ArrayLike, raw: ArrayLike) -> NDArray[np.float64]:
        """Return a copy of sensed values ``raw`` with the active faults applied.

        Parameters
        ----------
        t_ns : int or int array, shape (m,)
            Sample times [ns].
        raw : array, shape (n,) or (m, n)
            Sensed values (:meth:`ZoneSensors.sense`) [point units].
        """
        x = np.array(raw, dtype=float, copy=True)
        single = x.ndim == 1
        x2 = x.reshape(1, -1) if single else x
        t = np.atleast_1d(np.asarray(t_ns, dtype=np.int64))
        if x2.shape != (t.size, self._n):
            raise DomainError(f"FaultInjector.apply: expected values of shape ({t.size}, {self._n}), found {x.shape}")
        for f, j in self._faults:
            m = (t >= f.start_ns) & (t < f.end_ns)
            if not m.any():
                continue
            if f.kind == "drift":
                days = (t[m] - f.start_ns) / NS_PER_DAY
                if "rate_rel_per_day" in f.params:
                    x2[m, j] *= 1.0 + f.params["rate_rel_per_day"] * days
                else:
                    x2[m, j] += f.params["rate_per_day"] * days
            elif f.kind == "stuck":
                if f.fault_id not in self._held:
                    self._held[f.fault_id] = float(x2[np.flatnonzero(m)[0], j])
                x2[m, j] = self._held[f.fault_id]
            elif f.kind == "spike":
                x2[m, j] += f.params["amplitude"]
            elif f.kind == "dropout":
                x2[m, j] = np.nan
            elif f.kind == "failed_sensor":
                x2[m, j] = f.params["fail_value"]
        return x


@dataclass(frozen=True)
class Disturbances:
    """Equipment and process disturbances over sample times, for the physics.

    Attributes
    ----------
    cop_multiplier, capacity_multiplier : float ndarray, shape (m,)
        Multipliers on equipment COP and capacity [-] (1 = nominal).
    irrigation_multiplier : float ndarray, shape (m,)
        Multiplier on delivered irrigation volume [-].
    door_open, equipment_trip : bool ndarray, shape (m,)
        Event windows.
    """

    cop_multiplier: NDArray[np.float64]
    capacity_multiplier: NDArray[np.float64]
    irrigation_multiplier: NDArray[np.float64]
    door_open: NDArray[np.bool_]
    equipment_trip: NDArray[np.bool_]


def disturbance_series(t_ns: ArrayLike, faults: Sequence[Fault]) -> Disturbances:
    """Series of the equipment/process faults at sample times ``t_ns`` [ns].

    Degradation falls linearly from 1 at ``start_ns`` to ``final_multiplier`` at ``end_ns``;
    several overlapping faults multiply. Outside every window all multipliers are exactly 1 and
    all events False.
    """
    t = np.atleast_1d(np.asarray(t_ns, dtype=np.int64))
    cop = np.ones(t.shape)
    cap = np.ones(t.shape)
    irr = np.ones(t.shape)
    door = np.zeros(t.shape, dtype=bool)
    trip = np.zeros(t.shape, dtype=bool)
    for f in faults:
        m = (t >= f.start_ns) & (t < f.end_ns)
        if not m.any():
            continue
        if f.kind == "equipment_degradation":
            frac = (t[m] - f.start_ns) / (f.end_ns - f.start_ns)
            mult = 1.0 - (1.0 - f.params["final_multiplier"]) * frac
            (cop if f.params["target"] == "cop" else cap)[m] *= mult
        elif f.kind == "irrigation_anomaly":
            irr[m] *= f.params["volume_multiplier"]
        elif f.kind == "door_open":
            door |= m
        elif f.kind == "equipment_trip":
            trip |= m
    return Disturbances(cop, cap, irr, door, trip)


def faults_to_json(faults: Sequence[Fault]) -> list[dict[str, Any]]:
    """Labels as a JSON-ready list of dicts (see :meth:`Fault.to_dict`)."""
    out = [f.to_dict() for f in faults]
    for d in out:
        for v in d["params"].values():
            if isinstance(v, float) and not math.isfinite(v):
                raise DomainError(f"fault {d['fault_id']!r}: expected finite parameters, found {v}")
    return out
