"""The data the anomaly detectors read and the detections they return.

Every detector of :mod:`fleet.anomaly` reads a :class:`ZoneMinutes` (one zone's points as a
regular grid of 1-minute means, the shape of ``rollup_1m``) and returns :class:`Detection`
records. The backend builds :class:`ZoneMinutes` from PostgreSQL's 1-minute rollups, the fleet
tools from telemetry MCAP files; both give the same arrays for the same samples, and the
backend turns each :class:`Detection` into a stored alarm.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

MINUTE_NS = 60 * 10**9
"""Width of one grid step [ns]."""

Category = Literal["sensor_drift", "equipment_degradation", "environmental", "irrigation"]
CATEGORIES: tuple[str, ...] = ("sensor_drift", "equipment_degradation", "environmental", "irrigation")
"""The four anomaly categories of the paper's Section IV-A (L1 anomaly detection)."""

Severity = Literal["warning", "critical"]


@dataclass(frozen=True, slots=True)
class SeriesPoint:
    """One point (column) of a zone.

    ``quantity`` is the Table I quantity code of the telemetry catalogue (``air_t``, ``air_rh``,
    ``co2``, ``power``, ``flow``, ``vwc`` ...); ``role`` tells supply from drain for solution
    sensors (``""`` otherwise); ``accuracy`` is the datasheet accuracy (±, in ``unit``, or a
    fraction of the reading when ``accuracy_kind == "relative"``).
    """

    name: str
    quantity: str
    unit: str
    accuracy: float = float("nan")
    accuracy_kind: str = "absolute"
    role: str = ""


@dataclass(slots=True)
class ZoneMinutes:
    """One zone's points as 1-minute means on a regular grid.

    ``t_ns[i] = t_ns[0] + i × 60 s`` (minute starts, UTC); a minute without samples is a row of
    NaN in ``values`` (a gap), never a missing row. ``context`` holds optional per-minute
    series of the same length (e.g. ``outdoor_t_c``, ``ghi_w_m2``, ``lights_on``, ``vpd_target_kpa``)
    that detectors may use so that a hot day or a recipe change is not an anomaly.
    """

    facility_id: str
    zone_id: str
    t_ns: NDArray[np.int64]
    values: NDArray[np.float64]
    points: tuple[SeriesPoint, ...]
    context: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.t_ns.shape[0]
        if self.values.shape != (n, len(self.points)):
            raise ValueError(f"zone {self.facility_id}/{self.zone_id}: values shape {self.values.shape} "
                             f"!= ({n}, {len(self.points)})")
        if n > 1 and np.any(np.diff(self.t_ns) != MINUTE_NS):
            raise ValueError(f"zone {self.facility_id}/{self.zone_id}: t_ns is not a regular 60 s grid")
        for k, v in self.context.items():
            if v.shape != (n,):
                raise ValueError(f"zone {self.facility_id}/{self.zone_id}: context {k!r} shape {v.shape} != ({n},)")

    def columns(self, quantity: str) -> list[int]:
        """Column indices of the points of one quantity."""
        return [i for i, p in enumerate(self.points) if p.quantity == quantity]


@dataclass(frozen=True, slots=True)
class Detection:
    """One anomaly found by a detector: what the backend stores as an alarm.

    ``start_ns`` is the first minute the detector flags, ``end_ns`` the start of the first
    minute no longer flagged (``None`` while still active at the end of the data).
    ``score`` and ``threshold`` are on the detector's own scale (higher = more anomalous;
    an alarm means ``score > threshold``); ``top_points`` lists the points that contribute
    most, with their share of the score; ``evidence`` is JSON-serialisable detail
    (the window, the statistic, fitted trends ...); ``explanation`` is one sentence for a person.
    """

    facility_id: str
    zone_id: str
    category: Category
    detector: str
    start_ns: int
    end_ns: int | None
    severity: Severity
    score: float
    threshold: float
    points: tuple[str, ...]
    top_points: tuple[tuple[str, float], ...]
    explanation: str
    evidence: dict[str, Any] = field(default_factory=dict)
