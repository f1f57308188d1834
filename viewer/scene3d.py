"""The facility's 3D scene in Viser, built from the twin's own scene layout.

:class:`FacilityScene` adds one facility to a :class:`viser.ViserServer` from
:func:`twin.scene.layout_from_facility` (the geometry the MuJoCo twin uses: same zone boxes,
benches and racks, canopy planes, vents, screens, equipment boxes and sensor sites) and recolours
it from a :class:`Snapshot` (one time step of zone telemetry). Every kind of object is one batched
node (one batched mesh or one point cloud), so an update sends a handful of messages whatever the
number of zones and sensors:

==================  ==============================  =========================================
node                drawn as                        coloured by
==================  ==============================  =========================================
``zones``           translucent box per zone        VPD deviation from target (:func:`vpd_colors`)
``floors``          opaque floor tile per zone      same colour as its zone (readable from above)
``canopy``          thin plane per bench tier       fixed leaf green
``racks``           wireframe box per bench/rack    fixed grey
``vents``           flap per roof vent (closed)     fixed glass blue
``screens``         translucent sheet per screen    fixed beige
``equipment``       box per equipment body          zone power / its peak (:func:`power_colors`)
``sensors``         point per sensor site           quality flag of its quantity (:data:`QUALITY_COLORS`)
``alarms``          sphere above a zone             shown while an alarm is recent (magenta)
==================  ==============================  =========================================
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from twin.scene import SceneLayout, layout_from_facility
from twin.telemetry.schema import (
    QUALITY_DEVICE_FAULT,
    QUALITY_ESTIMATED,
    QUALITY_MISSING,
    QUALITY_OUT_OF_RANGE,
    QUALITY_STALE,
)

__all__ = [
    "ALARM_COLOR", "DRY_COLOR", "HUMID_COLOR", "NEUTRAL_COLOR", "NO_DATA_COLOR", "QUALITY_COLORS",
    "VPD_SPAN_KPA", "FacilityScene", "Snapshot", "legend_html", "power_colors", "quality_colors",
    "vpd_colors",
]

#: Deviation [kPa] at which the VPD colour map saturates (±). 0.5 kPa is about the width of a
#: crop's whole recommended VPD band (0.8-1.2 kPa for leafy greens), so full colour means "far out".
VPD_SPAN_KPA = 0.5
#: VPD above target (dry air): red.
DRY_COLOR = np.array([202, 0, 32], dtype=np.uint8)
#: VPD below target (humid air): blue.
HUMID_COLOR = np.array([5, 113, 176], dtype=np.uint8)
#: On target: near white.
NEUTRAL_COLOR = np.array([247, 247, 247], dtype=np.uint8)
#: No VPD or no target known: mid grey.
NO_DATA_COLOR = np.array([150, 150, 150], dtype=np.uint8)
#: Alarm marker colour: magenta.
ALARM_COLOR = (255, 0, 200)
#: Sensor marker colour per quality state, worst first (the first flag set wins).
QUALITY_COLORS: list[tuple[str, int, tuple[int, int, int]]] = [
    ("device fault", QUALITY_DEVICE_FAULT, (213, 0, 0)),
    ("out of range", QUALITY_OUT_OF_RANGE, (142, 36, 170)),
    ("missing", QUALITY_MISSING, (40, 40, 40)),
    ("stale", QUALITY_STALE, (255, 171, 0)),
    ("estimated", QUALITY_ESTIMATED, (0, 184, 212)),
]
QUALITY_OK_COLOR = (0, 200, 83)
QUALITY_UNKNOWN_COLOR = (200, 200, 200)
_EQUIP_OFF = np.array([70, 70, 70], dtype=np.float64)
_EQUIP_ON = np.array([255, 140, 0], dtype=np.float64)
_ZONE_OPACITY = 0.28


def vpd_colors(vpd_kpa: NDArray[np.float64], target_kpa: NDArray[np.float64]) -> NDArray[np.uint8]:
    """Diverging colours (n, 3) of VPD deviation ``vpd - target`` [kPa]: blue (humid, below
    target) through white (on target) to red (dry, above target), saturating at
    ±:data:`VPD_SPAN_KPA`; grey where either is NaN."""
    d = np.asarray(vpd_kpa, dtype=np.float64) - np.asarray(target_kpa, dtype=np.float64)
    f = np.clip(np.nan_to_num(d, nan=0.0) / VPD_SPAN_KPA, -1.0, 1.0)[:, None]
    end = np.where(f > 0, DRY_COLOR.astype(float), HUMID_COLOR.astype(float))
    rgb = NEUTRAL_COLOR + np.abs(f) * (end - NEUTRAL_COLOR)
    rgb[np.isnan(d)] = NO_DATA_COLOR
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def power_colors(power_w: NDArray[np.float64], peak_w: NDArray[np.float64]) -> NDArray[np.uint8]:
    """Equipment colours (n, 3): dark grey when off (power below 1 % of the zone's peak or NaN)
    ramping to orange at the peak."""
    p = np.asarray(power_w, dtype=np.float64)
    peak = np.asarray(peak_w, dtype=np.float64)
    frac = np.divide(p, peak, out=np.zeros_like(p), where=np.isfinite(peak) & (peak > 0))
    frac = np.clip(np.nan_to_num(frac, nan=0.0), 0.0, 1.0)
    frac = np.where(frac < 0.01, 0.0, 0.35 + 0.65 * frac)[:, None]
    return np.rint(_EQUIP_OFF + frac * (_EQUIP_ON - _EQUIP_OFF)).astype(np.uint8)


def quality_colors(flags: NDArray[np.integer], known: NDArray[np.bool_] | None = None) -> NDArray[np.uint8]:
    """Sensor colours (n, 3) from quality flag bytes: the worst state set (:data:`QUALITY_COLORS`),
    green when none, light grey where ``known`` is False (no quality data)."""
    f = np.asarray(flags, dtype=np.uint8)
    out = np.tile(np.array(QUALITY_OK_COLOR, dtype=np.uint8), (f.shape[0], 1))
    done = np.zeros(f.shape[0], dtype=bool)
    for _, bit, rgb in QUALITY_COLORS:
        m = ((f & bit) != 0) & ~done
        out[m] = rgb
        done |= m
    if known is not None:
        out[~np.asarray(known, dtype=bool)] = QUALITY_UNKNOWN_COLOR
    return out


def _css(rgb) -> str:
    r, g, b = (int(c) for c in rgb)
    return f"rgb({r},{g},{b})"


def legend_html() -> str:
    """The colour legend: the VPD deviation bar with its units and the marker keys."""
    bar = (f"linear-gradient(to right, {_css(HUMID_COLOR)}, {_css(NEUTRAL_COLOR)}, "
           f"{_css(DRY_COLOR)})")
    chips = "".join(
        f'<span style="display:inline-block;width:10px;height:10px;background:{_css(rgb)};'
        f'margin:0 3px 0 8px"></span>{name}'
        for name, _, rgb in [("ok", 0, QUALITY_OK_COLOR), *QUALITY_COLORS]
    )
    return (
        '<div style="font-size:12px;line-height:1.5">'
        "<b>Zone colour: VPD − target [kPa]</b>"
        f'<div style="height:12px;background:{bar};border:1px solid #888"></div>'
        '<div style="display:flex;justify-content:space-between">'
        f"<span>−{VPD_SPAN_KPA:g} humid</span><span>0</span><span>+{VPD_SPAN_KPA:g} dry</span></div>"
        f'<span style="display:inline-block;width:10px;height:10px;background:{_css(NO_DATA_COLOR)}">'
        "</span> no VPD / no target<br>"
        f"<b>Sensors (quality flag)</b><br>{chips}<br>"
        f'<b>Equipment</b>: <span style="color:{_css(_EQUIP_OFF)}">■ off</span> → '
        f'<span style="color:{_css(_EQUIP_ON)}">■ zone power at its peak</span><br>'
        f'<b>Alarm</b>: <span style="color:{_css(ALARM_COLOR)}">●</span> over the zone '
        "(raised in the last hour)</div>"
    )


@dataclass
class Snapshot:
    """One time step of a facility's zones, what :meth:`FacilityScene.update` draws.

    Attributes
    ----------
    t_ns : int
        Time [ns since the Unix epoch].
    values : dict of str to (n_zones,) float arrays
        Zone value per quantity (as :class:`viewer.frames.Frames`, ``vpd`` [kPa], ``power`` [W]).
    quality : dict of str to (n_zones,) uint8 arrays
        OR of the zone's point quality flags per quantity (empty: unknown).
    vpd_target_kpa : (n_zones,) float array
    power_peak_w : (n_zones,) float array
        The zone's peak power over the data shown [W] (scales the equipment colours).
    alarm_zones : list of str or None
        Zones with a recent alarm (None: a facility-wide alarm).
    """

    t_ns: int
    values: dict[str, NDArray[np.float64]]
    vpd_target_kpa: NDArray[np.float64]
    quality: dict[str, NDArray[np.uint8]] = field(default_factory=dict)
    power_peak_w: NDArray[np.float64] | None = None
    alarm_zones: list[str | None] = field(default_factory=list)


def _unit_box() -> tuple[NDArray[np.float32], NDArray[np.uint32]]:
    v = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)],
                 dtype=np.float32)
    # vertex index = 4*ix + 2*iy + iz; outward-facing triangles of the six faces
    f = np.array([
        [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5],  # -x, +x
        [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],  # -y, +y
        [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],  # -z, +z
    ], dtype=np.uint32)
    return v, f


def _icosphere() -> tuple[NDArray[np.float32], NDArray[np.uint32]]:
    t = (1.0 + 5 ** 0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]],
                 dtype=np.float32)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                  [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                  [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                  [8, 6, 7], [9, 8, 1]], dtype=np.uint32)
    return v, f


_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32)


def _quat_x(angle_rad: float) -> NDArray[np.float32]:
    return np.array([np.cos(angle_rad / 2), np.sin(angle_rad / 2), 0.0, 0.0], dtype=np.float32)


class FacilityScene:
    """One facility drawn in a Viser server under the node ``root`` (see module docstring).

    Parameters
    ----------
    server : viser.ViserServer
    facility : twin.spec.Facility
    root : str
        Scene-tree prefix of every node (``/facility``; a what-if copy uses another).
    offset_m : tuple of float
        World position of the root frame [m] (a side-by-side copy is shifted along x).
    """

    def __init__(self, server, facility, *, root: str = "/facility",
                 offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.server = server
        self.facility = facility
        self.root = root.rstrip("/")
        self.offset_m = np.asarray(offset_m, dtype=np.float64)
        self.layout: SceneLayout = layout_from_facility(facility)
        self.zone_ids = [z.name for z in self.layout.zones]
        self._build()

    # ------------------------------------------------------------------ geometry
    def _build(self) -> None:  # noqa: C901 - one pass per kind of object
        sc = self.server.scene
        lay = self.layout
        box_v, box_f = _unit_box()
        nz = len(lay.zones)
        self.frame = sc.add_frame(self.root, position=tuple(self.offset_m), show_axes=False)
        # zone boxes: centre and extents of each interior
        lo = np.array([[z.x0_m, z.y0_m, 0.0] for z in lay.zones])
        size = np.array([[z.length_m, z.width_m, z.height_m] for z in lay.zones])
        self.zone_lo, self.zone_hi = lo, lo + size
        self.extent_m = (lo.min(axis=0), (lo + size).max(axis=0))
        grey = np.tile(NO_DATA_COLOR, (nz, 1))
        rot = np.tile(_IDENTITY, (nz, 1))
        self.zones = sc.add_batched_meshes_simple(
            f"{self.root}/zones", box_v, box_f, batched_wxyzs=rot, batched_positions=lo + size / 2,
            batched_scales=size, batched_colors=grey, opacity=_ZONE_OPACITY, side="double",
            cast_shadow=False, receive_shadow=False, lod="off")
        fsize = size.copy()
        fsize[:, 2] = 0.04
        self.floors = sc.add_batched_meshes_simple(
            f"{self.root}/floors", box_v, box_f, batched_wxyzs=rot,
            batched_positions=lo + np.c_[size[:, :2] / 2, np.full(nz, 0.02)], batched_scales=fsize,
            batched_colors=grey, cast_shadow=False, lod="off")
        self.zone_labels = [
            sc.add_label(f"{self.root}/labels/{z.name}", z.name,
                         position=(z.x0_m + z.length_m / 2, z.y0_m + z.width_m / 2, z.height_m + 0.3))
            for z in lay.zones
        ]
        # canopy planes and racks
        planes, racks, rack_zone = [], [], []
        for zi, z in enumerate(lay.zones):
            for b in z.benches:
                cx, cy = z.x0_m + b.x_m, z.y0_m + b.y_m
                hs = b.canopy_heights_m()
                for h in hs:
                    planes.append((cx, cy, h, b.length_m, b.width_m))
                top = hs[-1] + (b.leds.gap_m + 0.05 if b.leds else 0.1)
                racks.append((cx, cy, top / 2, b.length_m, b.width_m, top))
                rack_zone.append(zi)
        self.n_canopy_planes = len(planes)
        if planes:
            p = np.array(planes)
            self.canopy = sc.add_batched_meshes_simple(
                f"{self.root}/canopy", box_v, box_f, batched_wxyzs=np.tile(_IDENTITY, (len(p), 1)),
                batched_positions=p[:, :3], batched_scales=np.c_[p[:, 3:5], np.full(len(p), 0.03)],
                batched_colors=(46, 125, 50), lod="off")
            r = np.array(racks)
            self.racks = sc.add_batched_meshes_simple(
                f"{self.root}/racks", box_v, box_f, batched_wxyzs=np.tile(_IDENTITY, (len(r), 1)),
                batched_positions=r[:, :3], batched_scales=r[:, 3:], batched_colors=(120, 120, 120),
                wireframe=True, lod="off")
        # roof vents (closed flaps on the roof) and screens (sheets below the roof)
        vents, vent_q, screens = [], [], []
        for z in lay.zones:
            for v in z.vents:
                x_lo, x_hi, y_lo, y_hi = v.opening()
                vents.append((z.x0_m + (x_lo + x_hi) / 2, z.y0_m + (y_lo + y_hi) / 2,
                              z.height_m + z.envelope_thickness_m, x_hi - x_lo, y_hi - y_lo, 0.04))
                vent_q.append(_IDENTITY)
            for s in z.screens:
                screens.append((z.x0_m + z.length_m / 2, z.y0_m + z.width_m / 2,
                                z.height_m - s.drop_m, z.length_m, z.width_m, 0.01))
        self.n_vents, self.n_screens = len(vents), len(screens)
        if vents:
            a = np.array(vents)
            self.vents = sc.add_batched_meshes_simple(
                f"{self.root}/vents", box_v, box_f, batched_wxyzs=np.array(vent_q),
                batched_positions=a[:, :3], batched_scales=a[:, 3:], batched_colors=(120, 190, 230),
                lod="off")
        if screens:
            a = np.array(screens)
            self.screens = sc.add_batched_meshes_simple(
                f"{self.root}/screens", box_v, box_f, batched_wxyzs=np.tile(_IDENTITY, (len(a), 1)),
                batched_positions=a[:, :3], batched_scales=a[:, 3:], batched_colors=(222, 205, 160),
                opacity=0.35, side="double", cast_shadow=False, lod="off")
        # equipment boxes
        eq, self.equip_zone = [], []
        for zi, z in enumerate(lay.zones):
            for e in z.equipment:
                eq.append((z.x0_m + e.x_m, z.y0_m + e.y_m, e.z_m, *e.size_m))
                self.equip_zone.append(zi)
        self.equip_zone = np.array(self.equip_zone, dtype=np.int64)
        self.n_equipment = len(eq)
        if eq:
            a = np.array(eq)
            self.equipment = sc.add_batched_meshes_simple(
                f"{self.root}/equipment", box_v, box_f, batched_wxyzs=np.tile(_IDENTITY, (len(a), 1)),
                batched_positions=a[:, :3], batched_scales=a[:, 3:],
                batched_colors=np.tile(_EQUIP_OFF.astype(np.uint8), (len(a), 1)), lod="off")
        # sensors: one point per site; the quantity is the point name without its index
        pos, self.sensor_zone, self.sensor_quantity, self.sensor_names = [], [], [], []
        for zi, z in enumerate(lay.zones):
            for s in z.sensors:
                pos.append((z.x0_m + s.x_m, z.y0_m + s.y_m, s.z_m))
                self.sensor_zone.append(zi)
                self.sensor_quantity.append(s.name.rsplit("_", 1)[0])
                self.sensor_names.append((z.name, s.name))
        self.sensor_zone = np.array(self.sensor_zone, dtype=np.int64)
        self.sensor_quantity = np.array(self.sensor_quantity)
        self.n_sensors = len(pos)
        # co-located sites (points of one station) would hide each other: spread them a little
        p = np.array(pos, dtype=np.float64).reshape(-1, 3)
        if len(p):
            _, inv, cnt = np.unique(np.round(p, 3), axis=0, return_inverse=True, return_counts=True)
            rank = np.zeros(len(p))
            seen: dict[int, int] = {}
            for k, g in enumerate(inv.ravel()):
                rank[k] = seen.get(int(g), 0)
                seen[int(g)] = int(rank[k]) + 1
            p[:, 0] += 0.15 * (rank - (cnt[inv.ravel()] - 1) / 2)
            self.sensors = sc.add_point_cloud(
                f"{self.root}/sensors", p.astype(np.float32),
                np.tile(np.array(QUALITY_UNKNOWN_COLOR, dtype=np.uint8), (len(p), 1)),
                point_size=0.12, point_shape="circle", precision="float32")
        self.sensor_pos = p
        # alarm markers: one sphere per zone (plus one facility-wide), hidden at scale 0
        sph_v, sph_f = _icosphere()
        top = np.array([[z.x0_m + z.length_m / 2, z.y0_m + z.width_m / 2, z.height_m + 1.2]
                        for z in lay.zones])
        lo_all, hi_all = self.extent_m
        top = np.vstack([top, [(lo_all[0] + hi_all[0]) / 2, (lo_all[1] + hi_all[1]) / 2, hi_all[2] + 3.0]])
        self.alarms = sc.add_batched_meshes_simple(
            f"{self.root}/alarms", sph_v, sph_f, batched_wxyzs=np.tile(_IDENTITY, (nz + 1, 1)),
            batched_positions=top, batched_scales=np.zeros(nz + 1), batched_colors=ALARM_COLOR,
            lod="off")
        self.zone_colors = grey.copy()

    # ------------------------------------------------------------------ state
    def update(self, snap: Snapshot, *, color_vpd: NDArray[np.float64] | None = None,
               color_target: NDArray[np.float64] | None = None) -> None:
        """Recolour the whole facility from ``snap``: a few bulk messages, sent atomically.

        ``color_vpd``/``color_target`` replace the VPD and target the zones are coloured by
        (the what-if difference view colours by proposed − current)."""
        nz = len(self.zone_ids)
        vpd = snap.values.get("vpd", np.full(nz, np.nan)) if color_vpd is None else color_vpd
        tgt = snap.vpd_target_kpa if color_target is None else color_target
        zc = vpd_colors(vpd, tgt)
        with self.server.atomic():
            self.zones.batched_colors = zc
            self.floors.batched_colors = zc
            self.zone_colors = zc
            if self.n_equipment:
                pw = snap.values.get("power", np.full(nz, np.nan))
                peak = snap.power_peak_w if snap.power_peak_w is not None else pw
                self.equipment.batched_colors = power_colors(pw[self.equip_zone], peak[self.equip_zone])
            if self.n_sensors:
                flags = np.zeros(self.n_sensors, dtype=np.uint8)
                known = np.zeros(self.n_sensors, dtype=bool)
                for q, arr in snap.quality.items():
                    m = self.sensor_quantity == q
                    if m.any():
                        flags[m] = np.asarray(arr, dtype=np.uint8)[self.sensor_zone[m]]
                        known[m] = True
                self.sensors.colors = quality_colors(flags, known)
            scales = np.zeros(nz + 1, dtype=np.float32)
            for z in snap.alarm_zones:
                scales[self.zone_ids.index(z) if z in self.zone_ids else nz] = 0.6
            self.alarms.batched_scales = scales

    def zone_at_ray(self, origin: Sequence[float], direction: Sequence[float]) -> str | None:
        """The zone whose box a click ray (world coordinates) enters first, or None."""
        o = np.asarray(origin, dtype=np.float64) - self.offset_m
        d = np.asarray(direction, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t1 = (self.zone_lo - o) * inv
            t2 = (self.zone_hi - o) * inv
        t_near = np.nanmax(np.minimum(t1, t2), axis=1)
        t_far = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (t_far >= np.maximum(t_near, 0.0))
        if not hit.any():
            return None
        t_near = np.where(hit, np.maximum(t_near, 0.0), np.inf)
        return self.zone_ids[int(np.argmin(t_near))]

    def remove(self) -> None:
        """Remove every node of this facility from the scene."""
        self.frame.remove()
