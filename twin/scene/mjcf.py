"""MJCF generation: a :class:`~twin.scene.layout.SceneLayout` as a MuJoCo model.

Conventions (see ``docs/scene.md``): world frame x east, y north, z up, metres; MJCF angles in
degrees (``<compiler angle="degree"/>``), runtime joint values in radians / metres as MuJoCo
stores them. Contacts and gravity are disabled: the model is geometry plus servo-driven
mechanisms, not a contact simulation.

Geom groups (what a ray can be told to see):

===== ==================================================================================
group contents
===== ==================================================================================
0     opaque structure: floors, indoor walls and roofs, bench shelves, LED fixture slabs
1     canopy planes (thin boxes whose top face is the canopy surface)
2     glazing: greenhouse walls, roof panels, roof-vent flaps (transmissive)
3     screens (transmissive; blackout screens have transmissivity 0)
4     equipment bodies (opaque)
5     reserved: :mod:`twin.scene.light` moves geoms here while tracing; never authored
===== ==================================================================================

Mechanisms: every roof vent is a body on a hinge joint, every screen a body on a slide joint,
each driven by a ``<position>`` servo. The servo gains are set from the body's own inertia so
that the closed loop has natural frequency :data:`SERVO_OMEGA_RAD_S` and damping ratio
:data:`SERVO_DAMPING_RATIO` whatever the mass; the stroke speed is set by
:class:`twin.scene.mechanisms.Mechanisms`, which ramps the servo setpoint at range / travel time.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

from twin.errors import SpecError
from twin.scene.layout import LedFixtures, SceneLayout, ZoneLayout

GROUP_STRUCTURE = 0
GROUP_CANOPY = 1
GROUP_GLAZING = 2
GROUP_SCREEN = 3
GROUP_EQUIPMENT = 4
GROUP_HIDDEN = 5

#: Simulation timestep of the mechanism model [s]; a numerical choice, 5x below the servo
#: time constant 1/omega.
TIMESTEP_S = 0.05
#: Closed-loop natural frequency of every mechanism servo [rad s⁻¹]; a control design choice.
SERVO_OMEGA_RAD_S = 4.0
#: Closed-loop damping ratio of every mechanism servo [-] (critical damping: no overshoot).
SERVO_DAMPING_RATIO = 1.0
#: Density of soda-lime float glass [kg m⁻³] (EN 572-1:2012, Table 1: 2500 kg/m³).
GLASS_DENSITY_KG_M3 = 2500.0
#: Thickness of horticultural float glass in a vent flap [m] (4 mm, the common Venlo pane).
GLASS_THICKNESS_M = 0.004
#: Areal mass of a climate screen fabric [kg m⁻²]; assumed order of magnitude for woven
#: aluminium/polyester strip screens. It only scales the servo gains, not the motion.
SCREEN_AREAL_MASS_KG_M2 = 0.08
#: Thickness of a canopy plane box [m]; its top face is the canopy surface.
CANOPY_THICKNESS_M = 0.02
#: Thickness of a bench shelf under each canopy plane [m].
SHELF_THICKNESS_M = 0.03
#: Thickness of an LED fixture slab [m].
FIXTURE_THICKNESS_M = 0.05
#: Thickness of a screen panel [m] (geometric only).
SCREEN_THICKNESS_M = 0.002

_RGBA = {
    GROUP_STRUCTURE: "0.55 0.55 0.58 1",
    GROUP_CANOPY: "0.25 0.6 0.2 1",
    GROUP_GLAZING: "0.7 0.85 0.95 0.25",
    GROUP_SCREEN: "0.9 0.9 0.8 0.6",
    GROUP_EQUIPMENT: "0.3 0.35 0.5 1",
}


@dataclass(frozen=True)
class CanopyPlane:
    """One canopy plane: the top face of a canopy geom.

    Attributes
    ----------
    zone_index : int
        Index of the zone in ``layout.zones``.
    geom_name : str
        MJCF name of the canopy geom.
    bounds_m : tuple of float
        World rectangle ``(x_lo, x_hi, y_lo, y_hi)`` of the canopy surface [m].
    z_m : float
        World height of the canopy surface [m].
    leds : LedFixtures or None
        The fixtures lighting this plane.
    """

    zone_index: int
    geom_name: str
    bounds_m: tuple[float, float, float, float]
    z_m: float
    leds: LedFixtures | None

    @property
    def area_m2(self) -> float:
        """Canopy plane area [m²]."""
        x_lo, x_hi, y_lo, y_hi = self.bounds_m
        return (x_hi - x_lo) * (y_hi - y_lo)


@dataclass(frozen=True)
class MechanismSpec:
    """An actuated mechanism as generated.

    Attributes
    ----------
    name : str
        ``"<zone>/vent/<name>"`` or ``"<zone>/screen/<name>"``; also the body name.
    zone_index : int
        Index of the zone in ``layout.zones``.
    kind : {"vent", "screen"}
        Hinged roof vent or sliding screen.
    joint_name, actuator_name : str
        MJCF names of the joint and of its position servo.
    full_travel : float
        Joint value at position 1 (position 0 is joint value 0) [rad for vents, m for screens].
    travel_time_s : float
        Full-stroke travel time from the spec [s].
    """

    name: str
    zone_index: int
    kind: Literal["vent", "screen"]
    joint_name: str
    actuator_name: str
    full_travel: float
    travel_time_s: float


@dataclass
class Scene:
    """A compiled facility scene with the optical metadata MuJoCo cannot hold.

    Attributes
    ----------
    layout : SceneLayout
        The input layout.
    xml : str
        The generated MJCF.
    model : mujoco.MjModel
        The compiled model.
    geom_tau : numpy.ndarray
        Direct-beam transmissivity per geom [-], 0 for opaque geoms and canopy planes.
    geom_zone : numpy.ndarray
        Zone index per geom, -1 for none.
    geom_clip : numpy.ndarray
        ``(ngeom, 4)`` world rectangle ``(x_lo, x_hi, y_lo, y_hi)`` outside which a
        transmissive geom intercepts no light (the stowed part of a screen); ±inf elsewhere [m].
    geom_layer : numpy.ndarray
        Optical layer per geom: the coplanar roof panels of one zone share a layer (a straight
        ray crosses that plane once); every other geom is its own layer.
    canopy : list of CanopyPlane
        Canopy planes in generation order.
    canopy_geom_ids : numpy.ndarray
        Geom id of each canopy plane.
    mechanisms : list of MechanismSpec
        Vents and screens in generation order.
    """

    layout: SceneLayout
    xml: str
    model: mujoco.MjModel
    geom_tau: np.ndarray
    geom_zone: np.ndarray
    geom_clip: np.ndarray
    geom_layer: np.ndarray
    canopy: list[CanopyPlane]
    canopy_geom_ids: np.ndarray
    mechanisms: list[MechanismSpec]

    def zone_is_closed_opaque(self, zone_index: int) -> bool:
        """True when the zone's envelope is an opaque closed box (indoor, all walls drawn)."""
        zone = self.layout.zones[zone_index]
        return zone.kind == "indoor" and not zone.open_sides


def _f(*values: float) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


class _Builder:
    def __init__(self, layout: SceneLayout) -> None:
        self.layout = layout
        self.root = ET.Element("mujoco", model=layout.name)
        ET.SubElement(self.root, "compiler", angle="degree", autolimits="true")
        option = ET.SubElement(
            self.root,
            "option",
            timestep=_f(TIMESTEP_S),
            gravity="0 0 0",
            integrator="implicitfast",
        )
        ET.SubElement(option, "flag", contact="disable")
        default = ET.SubElement(self.root, "default")
        ET.SubElement(default, "geom", contype="0", conaffinity="0", type="box")
        self.world = ET.SubElement(self.root, "worldbody")
        self.actuators = ET.SubElement(self.root, "actuator")
        # name -> (tau, zone, clip)
        self.records: dict[str, tuple[float, int, tuple[float, float, float, float] | None]] = {}
        self.canopy: list[CanopyPlane] = []
        self.mechanisms: list[MechanismSpec] = []

    def geom(
        self,
        parent: ET.Element,
        *,
        name: str,
        pos: tuple[float, float, float],
        half: tuple[float, float, float],
        group: int,
        tau: float,
        zone: int,
        clip: tuple[float, float, float, float] | None = None,
    ) -> None:
        if name in self.records:
            raise SpecError(f"scene: geom names expected unique, found {name!r} twice")
        ET.SubElement(
            parent,
            "geom",
            name=name,
            pos=_f(*pos),
            size=_f(*half),
            group=str(group),
            rgba=_RGBA[group],
        )
        self.records[name] = (tau, zone, clip)

    def zone(self, zi: int, z: ZoneLayout) -> None:
        t = z.envelope_thickness_m
        x0, y0, L, W, H = z.x0_m, z.y0_m, z.length_m, z.width_m, z.height_m
        xc, yc = x0 + L / 2, y0 + W / 2
        glass = z.kind == "greenhouse"
        wall_group = GROUP_GLAZING if glass else GROUP_STRUCTURE
        wall_tau = z.glazing_transmissivity if glass else 0.0
        p = z.name
        self.geom(self.world, name=f"{p}/floor", pos=(xc, yc, -t / 2),
                  half=(L / 2 + t, W / 2 + t, t / 2), group=GROUP_STRUCTURE, tau=0.0, zone=zi)
        for side, pos, half in (
            ("south", (xc, y0 - t / 2, H / 2), (L / 2 + t, t / 2, H / 2)),
            ("north", (xc, y0 + W + t / 2, H / 2), (L / 2 + t, t / 2, H / 2)),
            ("west", (x0 - t / 2, yc, H / 2), (t / 2, W / 2, H / 2)),
            ("east", (x0 + L + t / 2, yc, H / 2), (t / 2, W / 2, H / 2)),
        ):
            if side in z.open_sides:
                continue
            self.geom(self.world, name=f"{p}/wall/{side}", pos=pos, half=half,
                      group=wall_group, tau=wall_tau, zone=zi)
        if glass:
            self.glazed_roof(zi, z)
        else:
            self.geom(self.world, name=f"{p}/roof", pos=(xc, yc, H + t / 2),
                      half=(L / 2 + t, W / 2 + t, t / 2), group=GROUP_STRUCTURE, tau=0.0, zone=zi)
        self.benches(zi, z)
        for v in z.vents:
            self.vent(zi, z, v)
        for s in z.screens:
            self.screen(zi, z, s)
        for e in z.equipment:
            body = ET.SubElement(self.world, "body", name=f"{p}/equipment/{e.name}",
                                 pos=_f(x0 + e.x_m, y0 + e.y_m, e.z_m))
            self.geom(body, name=f"{p}/equipment/{e.name}/box", pos=(0, 0, 0),
                      half=tuple(s / 2 for s in e.size_m), group=GROUP_EQUIPMENT, tau=0.0,
                      zone=zi)
        for s in z.sensors:
            ET.SubElement(self.world, "site", name=f"{p}/{s.name}",
                          pos=_f(x0 + s.x_m, y0 + s.y_m, s.z_m), size="0.04",
                          rgba="0.9 0.2 0.2 1")

    def glazed_roof(self, zi: int, z: ZoneLayout) -> None:
        """Roof glazing panels tiling the roof minus the vent openings."""
        t = z.envelope_thickness_m
        x0, y0 = z.x0_m, z.y0_m
        holes = [v.opening() for v in z.vents]
        xs = sorted({-t, z.length_m + t, *(h[0] for h in holes), *(h[1] for h in holes)})
        ys = sorted({-t, z.width_m + t, *(h[2] for h in holes), *(h[3] for h in holes)})
        k = 0
        for j in range(len(ys) - 1):
            ya, yb = ys[j], ys[j + 1]
            run: list[float] | None = None
            for i in range(len(xs) - 1):
                xa, xb = xs[i], xs[i + 1]
                cx, cy = (xa + xb) / 2, (ya + yb) / 2
                hole = any(h[0] <= cx <= h[1] and h[2] <= cy <= h[3] for h in holes)
                if not hole:
                    run = [run[0], xb] if run else [xa, xb]
                if (hole or i == len(xs) - 2) and run:
                    self.geom(self.world, name=f"{z.name}/roof/panel{k}",
                              pos=(x0 + (run[0] + run[1]) / 2, y0 + (ya + yb) / 2,
                                   z.height_m + t / 2),
                              half=((run[1] - run[0]) / 2, (yb - ya) / 2, t / 2),
                              group=GROUP_GLAZING, tau=z.glazing_transmissivity, zone=zi)
                    k += 1
                    run = None

    def benches(self, zi: int, z: ZoneLayout) -> None:
        for b in z.benches:
            if b.tiers > 1 and b.leds is not None and b.leds.body == "slab":
                need = b.leds.gap_m + FIXTURE_THICKNESS_M + CANOPY_THICKNESS_M + SHELF_THICKNESS_M
                if b.tier_spacing_m <= need:
                    raise SpecError(
                        f"zone {z.name!r} bench {b.name!r}: tier_spacing_m expected > {need:.3f} m "
                        f"(fixture gap + slab + canopy + shelf), found {b.tier_spacing_m}"
                    )
            cx, cy = z.x0_m + b.x_m, z.y0_m + b.y_m
            half_xy = (b.length_m / 2, b.width_m / 2)
            bounds = (cx - half_xy[0], cx + half_xy[0], cy - half_xy[1], cy + half_xy[1])
            body = ET.SubElement(self.world, "body", name=f"{z.name}/bench/{b.name}",
                                 pos=_f(cx, cy, 0.0))
            for k, h in enumerate(b.canopy_heights_m()):
                name = f"{z.name}/bench/{b.name}/tier{k}"
                self.geom(body, name=f"{name}/canopy", pos=(0, 0, h - CANOPY_THICKNESS_M / 2),
                          half=(*half_xy, CANOPY_THICKNESS_M / 2), group=GROUP_CANOPY, tau=0.0,
                          zone=zi)
                self.geom(body, name=f"{name}/shelf",
                          pos=(0, 0, h - CANOPY_THICKNESS_M - SHELF_THICKNESS_M / 2),
                          half=(*half_xy, SHELF_THICKNESS_M / 2), group=GROUP_STRUCTURE,
                          tau=0.0, zone=zi)
                if b.leds is not None and b.leds.body == "slab":
                    self.geom(body, name=f"{name}/fixtures",
                              pos=(0, 0, h + b.leds.gap_m + FIXTURE_THICKNESS_M / 2),
                              half=(*half_xy, FIXTURE_THICKNESS_M / 2), group=GROUP_STRUCTURE,
                              tau=0.0, zone=zi)
                self.canopy.append(CanopyPlane(zi, f"{name}/canopy", bounds, h, b.leds))

    def servo(self, *, name: str, joint: str, inertia: float) -> str:
        kp = inertia * SERVO_OMEGA_RAD_S**2
        kv = 2.0 * SERVO_DAMPING_RATIO * inertia * SERVO_OMEGA_RAD_S
        act = f"{name}/servo"
        ET.SubElement(self.actuators, "position", name=act, joint=joint, kp=_f(kp), kv=_f(kv))
        return act

    def vent(self, zi: int, z: ZoneLayout, v) -> None:
        t = z.envelope_thickness_m
        name = f"{z.name}/vent/{v.name}"
        body = ET.SubElement(self.world, "body", name=name,
                             pos=_f(z.x0_m + v.x_m, z.y0_m + v.y_m, z.height_m + t / 2))
        mass = GLASS_DENSITY_KG_M3 * GLASS_THICKNESS_M * v.length_m * v.width_m
        tg = GLASS_THICKNESS_M
        ixx = mass * (v.width_m**2 + tg**2) / 12.0
        iyy = mass * (v.length_m**2 + tg**2) / 12.0
        izz = mass * (v.length_m**2 + v.width_m**2) / 12.0
        ET.SubElement(body, "inertial", pos=_f(0, v.width_m / 2, 0), mass=_f(mass),
                      diaginertia=_f(ixx, iyy, izz))
        joint = f"{name}/hinge"
        ET.SubElement(body, "joint", name=joint, type="hinge", axis="1 0 0",
                      range=_f(0.0, v.max_angle_deg))
        tau = z.glazing_transmissivity if v.transmissivity is None else v.transmissivity
        self.geom(body, name=f"{name}/flap", pos=(0, v.width_m / 2, 0),
                  half=(v.length_m / 2, v.width_m / 2, t / 2), group=GROUP_GLAZING, tau=tau,
                  zone=zi)
        hinge_inertia = ixx + mass * (v.width_m / 2) ** 2  # parallel-axis theorem
        act = self.servo(name=name, joint=joint, inertia=hinge_inertia)
        self.mechanisms.append(MechanismSpec(name, zi, "vent", joint, act,
                                             float(np.deg2rad(v.max_angle_deg)),
                                             v.travel_time_s))

    def screen(self, zi: int, z: ZoneLayout, s) -> None:
        L, W = z.length_m, z.width_m
        name = f"{z.name}/screen/{s.name}"
        body = ET.SubElement(self.world, "body", name=name,
                             pos=_f(z.x0_m - L / 2, z.y0_m + W / 2, z.height_m - s.drop_m))
        mass = SCREEN_AREAL_MASS_KG_M2 * L * W
        ET.SubElement(body, "inertial", pos="0 0 0", mass=_f(mass),
                      diaginertia=_f(mass * (W**2 + SCREEN_THICKNESS_M**2) / 12,
                                     mass * (L**2 + SCREEN_THICKNESS_M**2) / 12,
                                     mass * (L**2 + W**2) / 12))
        joint = f"{name}/slide"
        ET.SubElement(body, "joint", name=joint, type="slide", axis="1 0 0", range=_f(0.0, L))
        self.geom(body, name=f"{name}/panel", pos=(0, 0, 0),
                  half=(L / 2, W / 2, SCREEN_THICKNESS_M / 2), group=GROUP_SCREEN,
                  tau=s.transmissivity, zone=zi, clip=z.footprint())
        act = self.servo(name=name, joint=joint, inertia=mass)
        self.mechanisms.append(MechanismSpec(name, zi, "screen", joint, act, L, s.travel_time_s))


def mjcf_xml(layout: SceneLayout) -> str:
    """Generate the MJCF text of a layout.

    Parameters
    ----------
    layout : SceneLayout
        Validated on entry.

    Returns
    -------
    str
        MJCF XML (loadable with ``mujoco.MjModel.from_xml_string``).
    """
    return _build(layout)[0]


def _build(layout: SceneLayout) -> tuple[str, _Builder]:
    layout.validate()
    b = _Builder(layout)
    for zi, zone in enumerate(layout.zones):
        b.zone(zi, zone)
    ET.indent(b.root)
    return ET.tostring(b.root, encoding="unicode"), b


def build_scene(layout: SceneLayout) -> Scene:
    """Generate, compile and annotate the scene of a layout.

    Parameters
    ----------
    layout : SceneLayout
        The facility geometry; validated on entry.

    Returns
    -------
    Scene
        Model plus per-geom transmissivity, zone and clip rectangle, canopy planes and
        mechanisms.

    Raises
    ------
    twin.errors.SpecError
        If the layout is inconsistent or MuJoCo rejects the generated model.
    """
    xml, b = _build(layout)
    try:
        model = mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:  # MuJoCo reports compile errors as ValueError
        raise SpecError(f"scene {layout.name!r}: MJCF expected to compile, found: {exc}") from exc
    ngeom = model.ngeom
    tau = np.zeros(ngeom)
    zone = np.full(ngeom, -1, dtype=np.int64)
    clip = np.tile(np.array([-np.inf, np.inf, -np.inf, np.inf]), (ngeom, 1))
    for name, (t, zi, c) in b.records.items():
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        tau[gid] = t
        zone[gid] = zi
        if c is not None:
            clip[gid] = c
    layer = np.arange(ngeom, dtype=np.int64)
    for zone in layout.zones:
        ids = [i for i in range(ngeom) if model.geom(i).name.startswith(f"{zone.name}/roof/panel")]
        if ids:
            layer[ids] = ids[0]
    canopy_ids = np.array(
        [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, c.geom_name) for c in b.canopy],
        dtype=np.int64,
    )
    return Scene(layout, xml, model, tau, zone, clip, layer, b.canopy, canopy_ids, b.mechanisms)
