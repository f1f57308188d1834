"""Log :class:`viewer.frames.Frames` to Rerun: ``write_rrd`` writes a ``.rrd`` recording.

Entity paths (``F`` the facility id, ``Z`` a zone id; the ``timestamp`` timeline holds the
sample or bucket times):

=========================================  =======================================================
``/facility/F/zone/Z/box``                 the zone as a 3D box (static centre, size, label; the
                                           colour over time: VPD minus target, blue -0.5 kPa,
                                           green 0, red +0.5 kPa; grey where unknown)
``/facility/F/zone/Z/<quantity>``          the zone's value of each quantity in ``frames.values``
                                           (``air_t``, ``air_rh``, ``vpd``, ``co2``, ``ppfd``, ...)
``/facility/F/zone/Z/vpd_target``          the zone's VPD target, where known
``/facility/F/zone/Z/power/<class>``       electric power [W] per equipment class (``lights``,
                                           ``cooling``, ...) when the spec is given (CT clamps
                                           shared out as the twin wires them,
                                           :func:`twin.sensors.truth.ct_circuits`), else per
                                           circuit (``power_1``, ...)
``/facility/F/zone/Z/energy/<class>``      the same integrated over the window [kWh] (each value
                                           held until the next time: exact for rollup means)
``/facility/F/alarms``                     alarms as a text log (``[zone] category: message``)
=========================================  =======================================================

Every series goes in one :func:`rerun.send_columns` call (NaN samples left out), so the cost is
per series, not per sample. Zone positions come from the twin's scene layout
(:func:`twin.scene.facility.layout_from_facility`) when the spec is given, else a grid of
10 m × 10 m × 4 m boxes in zone order. The layout of the viewer is :mod:`viewer.blueprint`.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .blueprint import alarms_path, default_blueprint, zone_path
from .frames import Frames

__all__ = ["TIMELINE", "RrdSummary", "log_frames", "power_by_class", "write_rrd", "zone_boxes"]

TIMELINE = "timestamp"
"""Name of the recording's time axis."""
_POWER_POINT = re.compile(r"^power_\d+$")
"""Names the twin gives a zone's CT-clamp points (``twin.sensors``: ``power_1``, ``power_2``, ...)."""
_GRID_M = (10.0, 10.0, 4.0)
"""Box of a zone without a spec layout [m]: length, width, height."""
_DEV_SPAN_KPA = 0.5
"""VPD deviation at which the box colour saturates [kPa]."""
_LEVELS = {"critical": "CRITICAL", "warning": "WARN"}


@dataclass(frozen=True)
class RrdSummary:
    """What :func:`write_rrd` wrote: the file, its size [bytes] and the samples per entity path."""

    path: Path
    size_bytes: int
    samples: dict[str, int]


def zone_boxes(zone_ids: list[str], spec: Any = None) -> dict[str, tuple[tuple[float, float, float],
                                                                         tuple[float, float, float]]]:
    """Each zone's box ``(centre, half size)`` [m] in the facility frame (x east, y north, z up)."""
    out = {}
    if spec is not None:
        from twin.scene.facility import layout_from_facility

        for zl in layout_from_facility(spec).zones:
            h = (zl.length_m / 2, zl.width_m / 2, zl.height_m / 2)
            out[zl.name] = ((zl.x0_m + h[0], zl.y0_m + h[1], h[2]), h)
    per_row = max(1, math.ceil(math.sqrt(len(zone_ids))))
    gap = 2.0
    for i, z in enumerate(zone_ids):
        if z not in out:
            r, c = divmod(i, per_row)
            h = (_GRID_M[0] / 2, _GRID_M[1] / 2, _GRID_M[2] / 2)
            out[z] = ((c * (_GRID_M[0] + gap) + h[0], r * (_GRID_M[1] + gap) + h[1], h[2]), h)
    return {z: out[z] for z in zone_ids}


def power_by_class(frames: Frames, zone_id: str, spec: Any = None) -> dict[str, NDArray[np.float64]]:
    """A zone's electric power [W] per equipment class (with ``spec``) or per circuit (without,
    or when the zone is not in it), from its CT-clamp points."""
    names = [p for (z, p) in frames.points if z == zone_id and _POWER_POINT.match(p)]
    names.sort(key=lambda p: int(p.split("_")[1]))
    if not names:
        return {}
    series = np.stack([frames.points[(zone_id, p)] for p in names], axis=1)
    if spec is not None:
        from twin.physics.facility import params_from_facility
        from twin.sensors.truth import ct_circuits, power_classes_present

        fp = _params(spec, params_from_facility)
        if zone_id in fp.zone_ids:
            params = fp.params.as_dict()
            shares = ct_circuits(len(names), power_classes_present(params, fp.zone_ids.index(zone_id)))
            out: dict[str, NDArray[np.float64]] = {}
            for k, clamp in enumerate(shares):
                for cls in clamp:
                    # A clamp measuring several classes (a shared sub-panel): its reading is
                    # split evenly, the reading itself does not tell the classes apart.
                    part = series[:, k] / len(clamp)
                    out[cls] = part if cls not in out else out[cls] + part
            if out:
                return out
    return {p: series[:, i] for i, p in enumerate(names)}


_PARAMS_CACHE: list[tuple[Any, Any]] = []


def _params(spec: Any, build) -> Any:
    """``build(spec)`` of the last spec asked for, kept (a recording asks once per zone)."""
    if not _PARAMS_CACHE or _PARAMS_CACHE[0][0] is not spec:
        _PARAMS_CACHE[:] = [(spec, build(spec))]
    return _PARAMS_CACHE[0][1]


def _energy_kwh(t_ns: NDArray[np.int64], p_w: NDArray[np.float64]) -> NDArray[np.float64]:
    """Cumulative energy [kWh] at each time: each power value held until the next time (NaN: 0)."""
    if t_ns.size == 0:
        return np.zeros(0)
    dt_s = np.diff(t_ns).astype(np.float64) / 1e9
    e_j = np.concatenate([[0.0], np.cumsum(np.nan_to_num(p_w[:-1]) * dt_s)])
    return e_j / 3.6e6


def _deviation_colours(dev: NDArray[np.float64]) -> NDArray[np.uint32]:
    """RGBA (packed 0xRRGGBBAA) of each VPD deviation: blue below target, green on it, red above."""
    x = np.clip(np.nan_to_num(dev, nan=0.0) / _DEV_SPAN_KPA, -1.0, 1.0)
    r = np.where(x > 0, 255 * x, 0)
    b = np.where(x < 0, -255 * x, 0)
    g = 200 * (1 - np.abs(x))
    rgba = ((r.astype(np.uint32) << 24) | (g.astype(np.uint32) << 16) | (b.astype(np.uint32) << 8)
            | np.uint32(200))
    return np.where(np.isfinite(dev), rgba, np.uint32(0x9A9A9AC8)).astype(np.uint32)


def log_frames(frames: Frames, rec: Any, *, spec: Any = None) -> dict[str, int]:
    """Log ``frames`` to the recording stream ``rec``; returns the samples sent per entity path
    (static entities count 1)."""
    import rerun as rr

    t = frames.t_ns
    samples: dict[str, int] = {}

    def series(path: str, y: NDArray[np.float64], name: str) -> None:
        m = np.isfinite(y)
        k = int(m.sum())
        if k == 0:
            return
        rec.log(path, rr.SeriesLines(names=name), static=True)
        rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, timestamp=t[m].astype("datetime64[ns]"))],
                         columns=rr.Scalars.columns(scalars=y[m]))
        samples[path] = k

    fid = frames.facility_id
    boxes = zone_boxes(frames.zone_ids, spec)
    target = frames.vpd_target_kpa
    for j, z in enumerate(frames.zone_ids):
        zp = zone_path(fid, z)
        centre, half = boxes[z]
        rec.log(f"{zp}/box", rr.Boxes3D(centers=[centre], half_sizes=[half], labels=[z], fill_mode="solid"),
                static=True)
        samples[f"{zp}/box"] = 1
        if "vpd" in frames.values and frames.n:
            dev = frames.values["vpd"][:, j] - (target[:, j] if target is not None else np.nan)
            rec.send_columns(f"{zp}/box", indexes=[rr.TimeColumn(TIMELINE, timestamp=t.astype("datetime64[ns]"))],
                             columns=rr.Boxes3D.columns(colors=_deviation_colours(dev)))
        for q, arr in frames.values.items():
            if q != "power":
                series(f"{zp}/{q}", arr[:, j], f"{z} {q} [{frames.units.get(q, '')}]")
        if target is not None:
            series(f"{zp}/vpd_target", target[:, j], f"{z} VPD target [kPa]")
        for cls, p in power_by_class(frames, z, spec).items():
            series(f"{zp}/power/{cls}", p, f"{z} {cls} [W]")
            if frames.n:
                series(f"{zp}/energy/{cls}", _energy_kwh(t, p), f"{z} {cls} [kWh]")
        if "power" in frames.values and not any(k.startswith(f"{zp}/power/") for k in samples):
            series(f"{zp}/power/total", frames.values["power"][:, j], f"{z} power [W]")
    if frames.alarms:
        marks = sorted(frames.alarms, key=lambda a: a.t_ns)
        ap = alarms_path(fid)
        rec.send_columns(ap, indexes=[rr.TimeColumn(TIMELINE, timestamp=np.array([a.t_ns for a in marks],
                                                                                 np.int64).astype("datetime64[ns]"))],
                         columns=rr.TextLog.columns(
                             text=[f"[{a.zone_id or fid}] {a.category}: {a.message}" for a in marks],
                             level=[_LEVELS.get(a.severity, "INFO") for a in marks]))
        samples[ap] = len(marks)
    return samples


def write_rrd(frames: Frames, out_path: str | os.PathLike[str], *, spec: Any = None,
              application_id: str = "canopy") -> RrdSummary:
    """Write ``frames`` as a Rerun recording ``out_path`` (.rrd) with the default blueprint.

    Raises
    ------
    ValueError
        ``out_path`` does not end in ``.rrd`` or its folder does not exist.
    """
    import rerun as rr

    out = Path(out_path)
    if out.suffix != ".rrd":
        raise ValueError(f"out_path: expected a file name ending in .rrd, found {os.fspath(out_path)!r}")
    if not out.parent.is_dir():
        raise ValueError(f"out_path: expected an existing folder, found no folder {os.fspath(out.parent)!r}")
    start = int(frames.t_ns[0]) if frames.n else 0
    rec = rr.RecordingStream(application_id, recording_id=f"{frames.facility_id}-{start}", send_properties=False)
    quantities = list(frames.values) + (["energy"] if "power" in frames.values else [])
    part = out.with_name(out.name + ".part")
    rec.save(part, default_blueprint=default_blueprint(frames.facility_id, frames.zone_ids, quantities))
    rec.send_recording_name(f"{frames.facility_id} telemetry")
    try:
        samples = log_frames(frames, rec, spec=spec)
        rec.flush()
    finally:
        rec.disconnect()
    os.replace(part, out)
    return RrdSummary(path=out, size_bytes=out.stat().st_size, samples=samples)
