"""A fixed per-quantity feature layout for zones of any point count.

Every zone maps onto the same :data:`FEATURES` (one per Table I quantity, solution sensors split by
role): the feature is the mean of the zone's points of that group per minute (the co-located
sensors' consensus; for ``power`` the mean over the zone's CT clamps) and a mask says where it is
present (the zone has such points and at least one of them has a value that minute). Missing
points, different point counts and gaps therefore change only the mask, never the layout.

Each feature is standardised per zone with a robust centre and scale from the zone's baseline
(:class:`Norm`): ``(x - median) / scale``, ``scale = max(IQR / 1.349, floor)`` where the floor is
the points' stated accuracy (absolute, or relative × |median|) so that a flat series (a CO2-free
propagation room, a pump that never runs) does not turn noise into huge z-values; values are
clipped to ±:data:`CLIP`.

Context features (:data:`CONTEXT`): time of day, lights on, outdoor temperature, humidity and
global horizontal irradiance, each on a fixed physical scale so the fleet shares them.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fleet.anomaly.types import SeriesPoint, ZoneMinutes

__all__ = ["CLIP", "CONTEXT", "FEATURES", "Norm", "context_matrix", "feature_groups", "feature_matrix", "fit_norm",
           "point_accuracy"]

FEATURES: tuple[str, ...] = (
    "air_t", "air_rh", "co2", "ppfd", "leaf_t", "vwc", "sub_ec", "sub_t", "sol_ec_supply", "sol_ec_drain",
    "sol_ph_supply", "sol_ph_drain", "flow", "dp", "power",
)
"""Feature keys: a Table I quantity, or ``{quantity}_{role}`` for supply/drain solution sensors."""
CONTEXT: tuple[str, ...] = ("hour_sin", "hour_cos", "lights_on", "outdoor_t", "outdoor_rh", "ghi")
CLIP = 10.0
"""Bound on standardised features [-]: beyond 10 robust standard deviations the size of a
deviation carries no more information for reconstruction, and it keeps the loss bounded."""
#: Fixed context scales (centre, scale) [unit of the context series]: the range of US outdoor
#: climates (ASHRAE Handbook Fundamentals 2021 ch. 14 design conditions span about -20..45 °C) and
#: clear-sky GHI up to ~1000 W/m².
_CTX_SCALE = {"outdoor_t_c": (15.0, 12.0), "outdoor_rh_pct": (60.0, 25.0), "ghi_w_m2": (0.0, 500.0)}


def _key(p: SeriesPoint) -> str:
    return f"{p.quantity}_{p.role}" if p.quantity in ("sol_ec", "sol_ph") and p.role else p.quantity


def feature_groups(points: tuple[SeriesPoint, ...]) -> dict[str, list[int]]:
    """Column indices of the zone's points per feature key (only keys the zone has)."""
    out: dict[str, list[int]] = {}
    for i, p in enumerate(points):
        k = _key(p)
        if k == "sol_ec" or k == "sol_ph":
            k = f"{k}_supply"  # a solution sensor without a role is taken as the supply
        if k in FEATURES:
            out.setdefault(k, []).append(i)
    return out


def point_accuracy(p: SeriesPoint, level: float) -> float:
    """A point's stated accuracy in its unit at a typical ``level`` (relative accuracies × |level|);
    NaN when the catalogue states none."""
    if p.accuracy_kind == "relative":
        return float(p.accuracy) * abs(level)
    return float(p.accuracy)


def _raw(zone: ZoneMinutes) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    n = zone.t_ns.size
    x = np.full((n, len(FEATURES)), np.nan)
    for k, cols in feature_groups(zone.points).items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            x[:, FEATURES.index(k)] = np.nanmean(zone.values[:, cols], axis=1)
    return x, ~np.isnan(x)


@dataclass(frozen=True)
class Norm:
    """Per-zone robust standardisation of :data:`FEATURES` (NaN centre: the zone lacks the feature)."""

    center: NDArray[np.float64]
    scale: NDArray[np.float64]

    def to_json(self) -> dict[str, list[float | None]]:
        return {"center": [None if np.isnan(v) else float(v) for v in self.center],
                "scale": [float(v) for v in self.scale]}

    @classmethod
    def from_json(cls, d: dict[str, list[float | None]]) -> "Norm":
        return cls(np.array([np.nan if v is None else v for v in d["center"]], dtype=float),
                   np.array(d["scale"], dtype=float))


def fit_norm(zone: ZoneMinutes) -> Norm:
    """Centre and scale of each feature over the zone's minutes (see the module docstring)."""
    x, _ = _raw(zone)
    groups = feature_groups(zone.points)
    center = np.full(len(FEATURES), np.nan)
    scale = np.ones(len(FEATURES))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for k, cols in groups.items():
            j = FEATURES.index(k)
            col = x[:, j]
            if not np.any(~np.isnan(col)):
                continue
            q25, med, q75 = np.nanpercentile(col, [25, 50, 75])
            acc = np.nanmean([point_accuracy(zone.points[c], med) for c in cols])
            floor = acc if np.isfinite(acc) and acc > 0 else 1e-3 * max(abs(med), 1.0)
            center[j] = med
            scale[j] = max((q75 - q25) / 1.349, floor)
    return Norm(center, scale)


def feature_matrix(zone: ZoneMinutes, norm: Norm) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Standardised features (n, F) with 0 where missing, and the mask (n, F) (1 = present)."""
    x, m = _raw(zone)
    m &= ~np.isnan(norm.center)[None, :]
    z = np.clip((x - np.nan_to_num(norm.center)[None, :]) / norm.scale[None, :], -CLIP, CLIP)
    return np.where(m, z, 0.0).astype(np.float32), m.astype(np.float32)


def context_matrix(zone: ZoneMinutes) -> NDArray[np.float32]:
    """Context features (n, C) of :data:`CONTEXT`; a missing series is 0 (lights: 0.5, unknown)."""
    n = zone.t_ns.size
    c = np.zeros((n, len(CONTEXT)), dtype=np.float64)
    ctx = zone.context
    if "hour_sin" in ctx and "hour_cos" in ctx:
        c[:, 0], c[:, 1] = ctx["hour_sin"], ctx["hour_cos"]
    else:  # UTC time of day when the caller gave none
        h = (zone.t_ns / 3.6e12) % 24.0
        c[:, 0], c[:, 1] = np.sin(2 * np.pi * h / 24.0), np.cos(2 * np.pi * h / 24.0)
    lights = ctx.get("lights_on")
    c[:, 2] = 0.5 if lights is None else np.where(np.isnan(lights), 0.5, lights)
    for j, k in ((3, "outdoor_t_c"), (4, "outdoor_rh_pct"), (5, "ghi_w_m2")):
        if k in ctx:
            a, s = _CTX_SCALE[k]
            c[:, j] = np.nan_to_num((ctx[k] - a) / s)
    return c.astype(np.float32)
