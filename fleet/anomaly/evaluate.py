"""Event-level scores of detections against ground-truth fault labels.

Definitions (per category of :data:`fleet.anomaly.types.CATEGORIES`, and overall):

* a **label** (a :class:`fleet.anomaly.data.FaultEvent` with a category; kinds mapped to ``None``
  by :data:`fleet.anomaly.data.KIND_CATEGORY` are not scored) is **detected** when a detection of
  the same facility, zone and category overlaps ``[start_ns, end_ns + grace_ns)``;
* a **detection** ``[start_ns, end_ns)`` (``end_ns = None``: open, taken to the end of the data)
  is a **true positive** when it overlaps ``[start, end + grace)`` of a label of its facility,
  zone and category, else a false positive;
* precision = TP detections / detections, recall = detected labels / labels,
  F1 = 2PR / (P + R) (0 when both are 0; ``None`` where undefined: no detections or no labels);
* **detection delay** of a detected label = start of the earliest matching detection − label
  start, floored at 0 (a detection already open when the fault starts counts from the fault's
  start) [h]; ``drift_delay_h_median`` is the median over detected ``drift`` labels;
* **false alarms per zone-month** = false-positive detections / (zones × months observed),
  a month being 30 days; on fault-free data every detection is a false alarm.

The grace period covers detectors whose statistic lags the fault (rolling windows, CUSUM):
:data:`GRACE_NS`.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

from fleet.anomaly.data import FaultEvent
from fleet.anomaly.types import CATEGORIES, Detection

__all__ = ["GRACE_NS", "MONTH_NS", "Scores", "evaluate", "false_alarms_per_zone_month", "match"]

NS_PER_H = 3600 * 10**9
GRACE_NS = 2 * NS_PER_H
"""Grace after a label's end within which a detection still counts [ns]: 2 h, the longest
statistic window of the detectors (6 h rolling means are centred on the last 2 h; see
:mod:`fleet.anomaly.detect`)."""
MONTH_NS = 30 * 86_400 * 10**9
"""One month for false-alarm rates [ns]: 30 days."""


def _overlap(a0: int, a1: int, b0: int, b1: int) -> bool:
    return a0 < b1 and b0 < a1


@dataclass
class Scores:
    """Counts and rates of one category (or ``overall``)."""

    labels: int = 0
    detected: int = 0
    detections: int = 0
    true_positives: int = 0
    delays_h: list[float] | None = None

    @property
    def precision(self) -> float | None:
        return self.true_positives / self.detections if self.detections else None

    @property
    def recall(self) -> float | None:
        return self.detected / self.labels if self.labels else None

    @property
    def f1(self) -> float | None:
        p, r = self.precision, self.recall
        if p is None or r is None:
            return None
        return 0.0 if p + r == 0 else 2 * p * r / (p + r)

    def as_dict(self) -> dict[str, Any]:
        d = self.delays_h or []
        return {"labels": self.labels, "detected": self.detected, "detections": self.detections,
                "true_positives": self.true_positives, "precision": self.precision, "recall": self.recall,
                "f1": self.f1, "delay_h_median": statistics.median(d) if d else None}


def match(detections: Sequence[Detection], labels: Sequence[FaultEvent], *, data_end_ns: int,
          grace_ns: int = GRACE_NS) -> tuple[list[bool], list[int | None]]:
    """Which detections are true positives, and for each label the index of the earliest-starting
    matching detection (``None``: missed). ``data_end_ns`` closes open detections [ns]."""
    tp = [False] * len(detections)
    first: list[int | None] = [None] * len(labels)
    for j, lab in enumerate(labels):
        if lab.category is None:
            continue
        for i, d in enumerate(detections):
            if (d.facility_id, d.zone_id, d.category) != (lab.facility_id, lab.zone_id, lab.category):
                continue
            end = data_end_ns if d.end_ns is None else d.end_ns
            if _overlap(d.start_ns, end, lab.start_ns, lab.end_ns + grace_ns):
                tp[i] = True
                if first[j] is None or d.start_ns < detections[first[j]].start_ns:
                    first[j] = i
    return tp, first


def false_alarms_per_zone_month(n_false: int, *, zones: int, span_ns: int) -> float:
    """False alarms per zone per 30-day month over ``zones`` zones observed for ``span_ns`` [ns]."""
    if zones <= 0 or span_ns <= 0:
        raise ValueError(f"false_alarms_per_zone_month: expected zones > 0 and span_ns > 0, found {zones}, {span_ns}")
    return n_false / (zones * span_ns / MONTH_NS)


def evaluate(detections: Iterable[Detection], labels: Iterable[FaultEvent], *, zones: int, span_ns: int,
             data_end_ns: int, grace_ns: int = GRACE_NS) -> dict[str, Any]:
    """Scores per category and overall (see the module docstring).

    ``zones`` and ``span_ns`` are the zones and the time observed (for false alarms per
    zone-month), ``data_end_ns`` the end of the data (closes open detections).
    """
    dets = list(detections)
    labs = [lab for lab in labels if lab.category is not None]
    tp, first = match(dets, labs, data_end_ns=data_end_ns, grace_ns=grace_ns)
    per = {c: Scores(delays_h=[]) for c in (*CATEGORIES, "overall")}
    for i, d in enumerate(dets):
        for key in (d.category, "overall"):
            per[key].detections += 1
            per[key].true_positives += int(tp[i])
    drift_delays: list[float] = []
    for j, lab in enumerate(labs):
        for key in (lab.category, "overall"):
            per[key].labels += 1
        if first[j] is not None:
            delay = max(0, dets[first[j]].start_ns - lab.start_ns) / NS_PER_H
            for key in (lab.category, "overall"):
                per[key].detected += 1
                per[key].delays_h.append(delay)
            if lab.kind == "drift":
                drift_delays.append(delay)
    n_fp = sum(1 for t in tp if not t)
    kinds: dict[str, dict[str, int]] = {}
    for j, lab in enumerate(labs):
        k = kinds.setdefault(lab.kind, {"labels": 0, "detected": 0})
        k["labels"] += 1
        k["detected"] += int(first[j] is not None)
    o = per["overall"]
    return {
        "precision": o.precision, "recall": o.recall, "f1": o.f1,
        "per_category": {c: per[c].as_dict() for c in CATEGORIES},
        "per_kind": kinds,
        "false_positives": n_fp,
        "false_alarms_per_zone_month": false_alarms_per_zone_month(n_fp, zones=zones, span_ns=span_ns),
        "drift_delay_h_median": statistics.median(drift_delays) if drift_delays else None,
        "delay_h_median": statistics.median(o.delays_h) if o.delays_h else None,
        "grace_h": grace_ns / NS_PER_H,
    }
