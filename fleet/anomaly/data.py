"""Zone-minute grids and ground-truth fault labels from telemetry MCAP files.

:func:`zone_minutes_from_mcap` computes what the backend's ``rollup_1m`` holds: for each point
and each minute ``[b, b + 60 s)`` (buckets aligned to the Unix epoch, ``b = floor(t / 60 s) 60 s``)
the mean of the samples in it, NaN samples excluded (sum and count in float64 of the float32
readings, like :func:`backend.ingest.rollup.rollup`), NaN where a minute has no valid sample.
The grid of a file is common to its zones: from the first minute with a sample of any zone to the
last, so a zone silent for a while shows NaN rows, never missing rows.

Points carry the catalogue's accuracy and the spec attachment's ``role`` (supply / drain of
solution sensors). Context series (:attr:`ZoneMinutes.context`), all per minute:

``outdoor_t_c``, ``outdoor_rh_pct``, ``ghi_w_m2``
    The facility's weather station (``weather_station`` of the spec attachment) from
    :func:`twin.weather.normals.generate_weather` with the file's seed, hourly, interpolated
    (:meth:`twin.weather.WeatherSeries.at`). In operation these come from a weather service; for
    generated files they are the station model the twin ran against (same station and seed; the
    generator's realisation also depends on the run length, so they agree to within the weather
    model's day-to-day variability, not sample for sample).
``hour_sin``, ``hour_cos``
    Local solar time of day (UTC hour + longitude / 15) on the unit circle.
``ppfd``
    Mean of the zone's PPFD points [µmol m⁻² s⁻¹] (absent without PPFD points).
``lights_on``
    1 where that mean exceeds :data:`LIGHTS_ON_PPFD`, else 0 (NaN where unknown); absent without
    PPFD points.
"""

from __future__ import annotations

import math
import os
import tomllib
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fleet.anomaly.types import MINUTE_NS, SeriesPoint, ZoneMinutes
from twin.errors import TwinError
from twin.telemetry import open_telemetry

__all__ = ["KIND_CATEGORY", "LIGHTS_ON_PPFD", "FaultEvent", "fault_labels_from_mcap", "minute_means",
           "zone_minutes_from_mcap"]

LIGHTS_ON_PPFD = 20.0
"""PPFD above which a zone counts as lit [µmol m⁻² s⁻¹]: well above night-time and deep-twilight
levels (< 5) and well below the 100-1000 of grow lights or daylight on a canopy (e.g. Both et al.,
"Proposed product label for electric lamps used in the plant sciences", HortTechnology 27 (2017));
a separator, not a fitted value."""

KIND_CATEGORY: dict[str, str | None] = {
    "drift": "sensor_drift", "stuck": "sensor_drift", "spike": "sensor_drift", "failed_sensor": "sensor_drift",
    "equipment_degradation": "equipment_degradation", "equipment_trip": "equipment_degradation",
    "door_open": "environmental", "irrigation_anomaly": "irrigation", "dropout": None,
}
"""Category of each fault kind (:data:`fleet.anomaly.types.CATEGORIES`); ``None``: not scored.

Sensor faults that change readings (drift, stuck, spike, failed co-located sensor) are
``sensor_drift``; a degrading or tripped unit is ``equipment_degradation``; an open door (an
outside disturbance of the zone climate) is ``environmental``; an abnormal irrigation volume is
``irrigation``. A ``dropout`` is missing data: the minute grid shows it as NaN and the ingest's
quality flags count it; it is not an anomaly of the zone and is not scored."""


@dataclass(frozen=True, slots=True)
class FaultEvent:
    """One ground-truth fault of a facility, with its category (``None``: not scored)."""

    facility_id: str
    zone_id: str
    fault_id: str
    kind: str
    category: str | None
    start_ns: int
    end_ns: int
    points: tuple[str, ...] = ()
    params: dict[str, Any] = field(default_factory=dict)


def fault_labels_from_mcap(path: str | os.PathLike[str]) -> list[FaultEvent]:
    """The ``/faults`` labels of a telemetry file as :class:`FaultEvent`, sorted by start."""
    with open_telemetry(path) as f:
        fid = f.facility_id
        out = [FaultEvent(facility_id=fid, zone_id=lab.zone_id, fault_id=lab.fault_id, kind=lab.kind,
                          category=KIND_CATEGORY.get(lab.kind), start_ns=int(lab.start_ns), end_ns=int(lab.end_ns),
                          points=tuple(lab.points), params=dict(lab.params)) for lab in f.faults]
    out.sort(key=lambda e: (e.start_ns, e.fault_id))
    return out


def minute_means(t_ns: NDArray[np.int64], values: NDArray[Any], *, m0: int, n: int) -> NDArray[np.float64]:
    """Means of ``values`` (k, p) per minute ``m0 + i`` (minute numbers since the epoch), shape (n, p);
    NaN samples excluded, NaN where a minute has none."""
    v = np.asarray(values, dtype=np.float64)
    out = np.full((n, v.shape[1]), np.nan)
    if t_ns.size == 0:
        return out
    idx = np.floor_divide(np.asarray(t_ns, dtype=np.int64), MINUTE_NS) - m0
    keep = (idx >= 0) & (idx < n)
    idx, v = idx[keep], v[keep]
    if idx.size == 0:
        return out
    valid = ~np.isnan(v)
    starts = np.concatenate(([0], np.flatnonzero(np.diff(idx)) + 1))
    s = np.add.reduceat(np.where(valid, v, 0.0), starts, axis=0)
    c = np.add.reduceat(valid.astype(np.int64), starts, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out[idx[starts]] = np.where(c > 0, s / np.maximum(c, 1), np.nan)
    return out


def _spec(spec_toml: bytes | None) -> Any:
    if not spec_toml:
        return None
    try:
        from twin.spec.load import facility_from_dict

        return facility_from_dict(tomllib.loads(spec_toml.decode()), source="spec attachment")
    except (TwinError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return None


def _weather_context(fac: Any, seed: int, t_ns: NDArray[np.int64], weather: bool = True) -> dict[str, NDArray[np.float64]]:
    out: dict[str, NDArray[np.float64]] = {}
    if fac is None or t_ns.size == 0:
        return out
    t_s = t_ns.astype(np.float64) / 1e9
    lon = float(fac.location.longitude_deg)
    hour = ((t_s / 3600.0) + lon / 15.0) % 24.0
    out["hour_sin"] = np.sin(2 * math.pi * hour / 24.0)
    out["hour_cos"] = np.cos(2 * math.pi * hour / 24.0)
    station = getattr(fac, "weather_station", None)
    if not station or not weather:
        return out
    try:
        from twin.weather.normals import generate_weather

        span_d = (t_s[-1] - t_s[0]) / 86400.0
        w = generate_weather(station=station, start=float(t_s[0]) - 3600.0, days=span_d + 3.0 / 24.0,
                             seed=seed, step_s=3600.0).at(t_s, extrapolate=True)
    except TwinError:
        return out
    out["outdoor_t_c"] = np.asarray(w.t_air_c, dtype=np.float64)
    out["outdoor_rh_pct"] = np.asarray(w.rh_pct, dtype=np.float64)
    out["ghi_w_m2"] = np.asarray(w.ghi_w_m2, dtype=np.float64)
    return out


def zone_minutes_from_mcap(path: str | os.PathLike[str], *, start_ns: int | None = None,
                           end_ns: int | None = None, weather: bool = True) -> list[ZoneMinutes]:
    """Each zone of a telemetry file as a 1-minute grid (see the module docstring).

    ``start_ns``/``end_ns`` [ns] limit the samples read (``start_ns <= t < end_ns``); the grid then
    starts at the minute holding the first sample read. ``weather=False`` leaves out the weather
    series of the context (faster; the time of day and lights stay).
    """
    if start_ns is not None and end_ns is not None and end_ns <= start_ns:
        raise ValueError(f"zone_minutes_from_mcap: expected start_ns < end_ns, found {start_ns}, {end_ns}")
    with open_telemetry(path) as f:
        fac = _spec(f.spec_toml)
        roles: dict[str, dict[str, str]] = {}
        if fac is not None:
            for z in fac.zones:
                roles[z.id] = {p.point: p.role for p in z.sensor_points()}
        batches = f.read_zones(None, start_ns, end_ns)
        try:
            seed = int(f.metadata.get("seed", "0"))
        except ValueError:
            seed = 0
        zones, cats, fid = list(f.zones), dict(f.catalogues), f.facility_id
    firsts = [b.t_ns[0] for b in batches.values() if b.t_ns.size]
    if not firsts:
        return []
    m0 = int(min(firsts)) // MINUTE_NS
    m1 = int(max(b.t_ns[-1] for b in batches.values() if b.t_ns.size)) // MINUTE_NS
    n = m1 - m0 + 1
    t_grid = (np.arange(n, dtype=np.int64) + m0) * MINUTE_NS
    base_ctx = _weather_context(fac, seed, t_grid, weather)
    out = []
    for z in zones:
        b = batches[z]
        pts = tuple(SeriesPoint(name=p.name, quantity=p.quantity, unit=p.unit, accuracy=float(p.accuracy),
                                accuracy_kind=p.accuracy_kind, role=roles.get(z, {}).get(p.name, ""))
                    for p in cats[z])
        vals = minute_means(b.t_ns, b.values, m0=m0, n=n)
        ctx = dict(base_ctx)
        pp = [i for i, p in enumerate(pts) if p.quantity == "ppfd"]
        if pp:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                ppfd = np.nanmean(vals[:, pp], axis=1)
            ctx["ppfd"] = ppfd
            ctx["lights_on"] = np.where(np.isnan(ppfd), np.nan, (ppfd > LIGHTS_ON_PPFD).astype(np.float64))
        out.append(ZoneMinutes(facility_id=fid, zone_id=z, t_ns=t_grid.copy(), values=vals, points=pts, context=ctx))
    return out
