"""Frames from a twin run: the 3D view with no backend (``canopy view --twin-days N``).

:func:`frames_from_twin` runs the facility's twin under its controller
(:class:`twin.sim.controlled.ControlledTwin`, the loop the fleet files and the live edge use),
takes the true value of every Table I point every ``period_s`` (from the 10 s physics samples),
reads them through each zone's sensor models with a drawn fault schedule
(:class:`twin.sensors.simulate.SensorSimulator`, :func:`twin.sensors.faults.draw_fault_schedule`,
as the edge agent does) so that readings carry noise and quality flags, and aggregates each zone's
points per quantity (:func:`zone_frames`): the mean of the points (the sum for ``power``), NaN
samples left out; the quality is the OR of the points' flags. VPD [kPa] is derived from the zone's
air temperature and RH; the target follows :func:`viewer.targets.vpd_target_kpa`.
"""

from __future__ import annotations

import time
from typing import Callable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from viewer.frames import AlarmMark, Frames
from viewer.targets import vpd_target_kpa, zone_vpd_kpa

__all__ = ["frames_from_twin", "zone_frames", "quantity_groups"]

NS_PER_S = 1_000_000_000
_SUMMED = ("power",)


def quantity_groups(points: Sequence) -> dict[str, NDArray[np.int64]]:
    """Column indices of a zone's points per quantity (points: ``SensorPoint`` in catalogue order)."""
    out: dict[str, list[int]] = {}
    for k, p in enumerate(points):
        out.setdefault(p.quantity, []).append(k)
    return {q: np.array(v, dtype=np.int64) for q, v in out.items()}


def aggregate(values: NDArray[np.float64], quality: NDArray[np.uint8] | None,
              groups: Mapping[str, NDArray[np.int64]]) -> tuple[dict[str, NDArray[np.float64]], dict[str, NDArray[np.uint8]]]:
    """Zone value and quality per quantity from point values (m, n_points) and flags: mean of the
    finite points (sum for ``power``; NaN when none is finite), OR of the flags."""
    v = np.asarray(values, dtype=np.float64)
    vals, qual = {}, {}
    for q, idx in groups.items():
        sub = v[:, idx]
        ok = np.isfinite(sub)
        cnt = ok.sum(axis=1)
        tot = np.where(ok, sub, 0.0).sum(axis=1)
        if q in _SUMMED:
            vals[q] = np.where(cnt > 0, tot, np.nan)
        else:
            vals[q] = np.divide(tot, cnt, out=np.full(tot.shape, np.nan), where=cnt > 0)
        if quality is not None:
            qual[q] = np.bitwise_or.reduce(np.asarray(quality, dtype=np.uint8)[:, idx], axis=1)
    return vals, qual


def zone_frames(facility, t_ns: NDArray[np.int64], per_zone: Mapping[str, tuple[NDArray, NDArray | None]],
                *, units: Mapping[str, str] | None = None, alarms: Sequence[AlarmMark] = (),
                cycle_start_ns: int | None = None) -> Frames:
    """A :class:`Frames` from each zone's point values and flags (``per_zone[zone] = (values (n,
    n_points), quality or None)``, columns in the zone's :meth:`~twin.spec.Zone.sensor_points` order)."""
    zone_ids = [z.id for z in facility.zones]
    n, nz = len(t_ns), len(zone_ids)
    values: dict[str, NDArray[np.float64]] = {}
    quality: dict[str, NDArray[np.uint8]] = {}
    points: dict[tuple[str, str], NDArray[np.float64]] = {}
    unit_of: dict[str, str] = dict(units or {})
    for j, z in enumerate(facility.zones):
        pts = z.sensor_points()
        v, q = per_zone[z.id]
        for k, p in enumerate(pts):
            points[(z.id, p.point)] = np.asarray(v[:, k], dtype=np.float64)
            unit_of.setdefault(p.quantity, p.unit)
        zv, zq = aggregate(v, q, quantity_groups(pts))
        for name, a in zv.items():
            values.setdefault(name, np.full((n, nz), np.nan))[:, j] = a
        for name, a in zq.items():
            quality.setdefault(name, np.zeros((n, nz), dtype=np.uint8))[:, j] = a
    if "air_t" in values and "air_rh" in values:
        values["vpd"] = zone_vpd_kpa(values["air_t"], values["air_rh"])
        unit_of["vpd"] = "kPa"
    target = vpd_target_kpa(facility, t_ns, cycle_start_ns=cycle_start_ns)
    return Frames(facility_id=facility.id, t_ns=t_ns, zone_ids=zone_ids, values=values, units=unit_of,
                  quality=quality, points=points, vpd_target_kpa=target, alarms=list(alarms))


def frames_from_twin(facility, *, days: float, start_s: float | None = None, seed: int = 0,
                     period_s: float = 60.0, sensors: bool = True,
                     progress: Callable[[float], None] | None = None) -> Frames:
    """Simulate ``facility`` for ``days`` [day] from ``start_s`` [s since the epoch; default the
    last midnight UTC] and return its zone telemetry every ``period_s`` [s] (module docstring),
    at ``start_s <= t <= start_s + days * 86400``.

    ``sensors=False`` gives the true values (no noise, no faults, no quality flags).
    """
    from twin.errors import SpecError
    from twin.sim.controlled import CONTROL_PERIOD_S, RECORD_EVERY_S, ControlledTwin

    if not 0 < days <= 30:
        raise SpecError(f"twin_days: expected in (0, 30] day, found {days}")
    if not RECORD_EVERY_S <= period_s <= 3600 or period_s % RECORD_EVERY_S:
        raise SpecError(f"period_s: expected a multiple of {RECORD_EVERY_S:g} s in "
                        f"[{RECORD_EVERY_S:g}, 3600], found {period_s}")
    if start_s is None:
        start_s = float(int(time.time()) // 86_400 * 86_400)
    twin = ControlledTwin(facility, start_s=start_s, days=days, seed=seed)
    n_ctrl, k = twin.env.n_control, 0
    while not twin.step():
        k += 1
        if progress is not None and k % 60 == 0:
            progress(k / n_ctrl)
    t_s, truth = twin.truth()
    t_s = np.asarray(t_s, dtype=np.float64)
    keep = np.flatnonzero((np.rint(t_s - start_s) % period_s == 0) & (t_s >= start_s - 1e-6)
                          & (t_s <= start_s + days * 86_400.0 + 1e-6))
    t_ns = np.rint(t_s[keep] * NS_PER_S).astype(np.int64)
    per_zone = {}
    if sensors:
        from twin.sensors.faults import draw_fault_schedule
        from twin.sensors.simulate import SensorSimulator
    for z in facility.zones:
        true = twin.zone_values(z.id, truth)[keep]
        if sensors:
            pts = z.sensor_points()
            faults = draw_fault_schedule(zone_id=z.id, points=pts, start_ns=int(t_ns[0]),
                                         end_ns=int(t_ns[-1]) + NS_PER_S, seed=seed)
            sim = SensorSimulator(pts, zone_id=z.id, seed=seed, faults=faults)
            per_zone[z.id] = sim.read(t_ns, true)
        else:
            per_zone[z.id] = (true, None)
    # the controller's crop-cycle clock starts with the episode, one control period before start_s
    return zone_frames(facility, t_ns, per_zone,
                       cycle_start_ns=int(round((start_s - CONTROL_PERIOD_S) * NS_PER_S)))
