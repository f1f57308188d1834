"""Adapter from a ``twin.spec`` :class:`~twin.spec.Facility` to a :class:`SceneLayout`.

The specification describes zones by footprint, height, tier and bench counts, crop and
equipment lists, not by a drawing, so the adapter makes these documented assumptions:

Placement
    Each zone keeps its spec footprint (``geometry.origin_*``, ``length_m``, ``width_m``). Zones
    whose footprints touch are moved apart by a wall gap: every distinct origin coordinate, in
    increasing order, is shifted by ``rank * 2 * t_max`` so walls never overlap and the spec's
    arrangement is kept. If the spec footprints overlap (origins left at the default), the zones
    are instead laid out on a grid in spec order, ``ceil(sqrt(n))`` per row, each row as deep as
    its deepest zone. Adjacent greenhouse compartments share one glass partition: the later
    zone leaves out its wall on a side that lies wholly on an earlier greenhouse zone's side.
Benches and racks
    ``geometry.benches`` rows run along x, 95 % of the zone length, evenly pitched across the
    width left after a 1.2 m service aisle along the north wall (when equipment is drawn). Row
    width makes the canopy area ``planted_fraction * floor area`` per tier, capped at 95 % of the
    row pitch. One tier: the canopy plane is at the crop's ``canopy_height_m`` above the floor
    (capped at 60 % of the zone height). Several tiers: shelves from 0.3 m at an even spacing up
    to 0.5 m below the ceiling, each canopy plane ``canopy_height_m`` above its shelf (capped so
    the LED slab fits). Zones without a crop get no benches.
LEDs
    All LED entries of a zone are shared equally among its canopy planes (so the fixture count
    per plane may be fractional). Racks (several tiers) draw the fixtures as a slab over each
    tier; single-tier zones draw none (fixtures high in the truss).
Roof vents
    Each ``roof_vent`` entry becomes strips of hinged flaps of 1.0 m chord (the Venlo pane,
    de Zwart 1996) whose total area is ``count * area_m2``, each strip at most 90 % of the zone
    length, rows evenly spread across the width. Full opening is 45° (assumed; the spec gives
    only the area).
Screens
    Each ``screen`` entry spans the zone, stacked 0.2 m, 0.4 m, ... below the roof, with the spec's
    PAR transmissivity and travel time.
Equipment
    HVAC, dehumidifier, humidifier, CO2 and economiser entries become one box each (drawing all
    ``count`` units together); nominal box sizes in :data:`EQUIPMENT_BOX_M`. Rooftop units and
    economisers sit on the roof, split indoor units high on the north wall, the rest on the
    floor of the north aisle. Fans, irrigation and pipe heating are not drawn.
Sensors
    One site per point (:meth:`twin.spec.Zone.sensor_points`); points sharing a ``station``
    share a position; stations are spread along the zone's centre line at a height by quantity.
"""

from __future__ import annotations

import math

from twin.errors import SpecError
from twin.scene.layout import (
    Bench,
    EquipmentBody,
    LedFixtures,
    RoofVent,
    SceneLayout,
    Screen,
    SensorSite,
    ZoneLayout,
)
from twin.scene.mjcf import GLASS_THICKNESS_M

#: Envelope slab thickness of indoor zones [m] (geometric only).
INDOOR_ENVELOPE_M = 0.05
#: Width of the service aisle along the north wall when equipment is drawn [m].
AISLE_M = 1.2
#: Chord of one roof-vent flap [m] (Venlo pane ~1.0 m, de Zwart 1996).
VENT_CHORD_M = 1.0
#: Full opening angle of roof vents [deg] (assumed; the spec gives only the area).
VENT_MAX_ANGLE_DEG = 45.0
#: Nominal equipment box extents (x, y, z) [m]; drawing sizes, not datasheet values.
EQUIPMENT_BOX_M: dict[str, tuple[float, float, float]] = {
    "heat_pump": (1.2, 0.8, 1.8),
    "chilled_water": (2.0, 1.0, 2.0),
    "split": (1.0, 0.3, 0.3),
    "rooftop_unit": (2.5, 1.5, 1.2),
    "economiser": (1.0, 1.0, 1.0),
    "dehumidifier": (0.8, 0.6, 1.2),
    "humidifier": (0.6, 0.4, 0.8),
    "co2_injector": (0.4, 0.4, 1.5),
}
_ON_ROOF = ("rooftop_unit", "economiser")
#: Sensor site height by quantity: (reference, offset [m]); reference "canopy" or "floor".
_SENSOR_HEIGHT = {
    "air_t": ("canopy", 0.5), "air_rh": ("canopy", 0.5), "co2": ("canopy", 0.5),
    "ppfd": ("canopy", 0.05), "leaf_t": ("canopy", 0.3), "vwc": ("canopy", -0.1),
    "sub_ec": ("canopy", -0.1), "sub_t": ("canopy", -0.1),
}


def _shift_axis(values: list[float], gap: float) -> dict[float, float]:
    return {v: v + rank * gap for rank, v in enumerate(sorted(set(values)))}


def _spec_footprints_overlap(facility) -> bool:
    rects = [(z.geometry.origin_x_m, z.geometry.origin_x_m + z.geometry.length_m,
              z.geometry.origin_y_m, z.geometry.origin_y_m + z.geometry.width_m)
             for z in facility.zones]
    return any(
        a[0] < b[1] - 1e-9 and b[0] < a[1] - 1e-9 and a[2] < b[3] - 1e-9 and b[2] < a[3] - 1e-9
        for i, a in enumerate(rects) for b in rects[i + 1:]
    )


def _placements(facility, gap: float) -> list[tuple[float, float]]:
    zones = facility.zones
    rects = [(z.geometry.origin_x_m, z.geometry.origin_x_m + z.geometry.length_m,
              z.geometry.origin_y_m, z.geometry.origin_y_m + z.geometry.width_m) for z in zones]
    if not _spec_footprints_overlap(facility):
        sx = _shift_axis([r[0] for r in rects], gap)
        sy = _shift_axis([r[2] for r in rects], gap)
        return [(sx[r[0]], sy[r[2]]) for r in rects]
    per_row = math.ceil(math.sqrt(len(zones)))
    out, y = [], 0.0
    for start in range(0, len(zones), per_row):
        row = zones[start:start + per_row]
        x = 0.0
        for z in row:
            out.append((x, y))
            x += z.geometry.length_m + gap
        y += max(z.geometry.width_m for z in row) + gap
    return out


def _open_sides(facility) -> list[tuple[str, ...]]:
    """Sides of greenhouse zones whose wall is the partition drawn by a neighbour.

    A greenhouse zone leaves a side open when that whole side lies on a side of another
    greenhouse zone with a lower index (spec coordinates), so each partition is one glass
    layer.
    """
    eps = 1e-6
    out: list[tuple[str, ...]] = []
    zs = facility.zones
    for i, b in enumerate(zs):
        sides: list[str] = []
        if b.kind == "greenhouse":
            gb = b.geometry
            bx0, bx1 = gb.origin_x_m, gb.origin_x_m + gb.length_m
            by0, by1 = gb.origin_y_m, gb.origin_y_m + gb.width_m
            for a in zs[:i]:
                if a.kind != "greenhouse":
                    continue
                ga = a.geometry
                ax0, ax1 = ga.origin_x_m, ga.origin_x_m + ga.length_m
                ay0, ay1 = ga.origin_y_m, ga.origin_y_m + ga.width_m
                within_x = ax0 - eps <= bx0 and bx1 <= ax1 + eps
                within_y = ay0 - eps <= by0 and by1 <= ay1 + eps
                if within_x and abs(by0 - ay1) < eps:
                    sides.append("south")
                if within_x and abs(by1 - ay0) < eps:
                    sides.append("north")
                if within_y and abs(bx0 - ax1) < eps:
                    sides.append("west")
                if within_y and abs(bx1 - ax0) < eps:
                    sides.append("east")
        out.append(tuple(dict.fromkeys(sides)))
    return out


def _benches(zone, *, aisle: float) -> tuple[Bench, ...]:
    g, crop = zone.geometry, zone.crop
    if crop is None or g.benches == 0:
        return ()
    leds_all = zone.equipment_of("led")
    n_rows, tiers = g.benches, g.tiers
    avail = g.width_m - aisle
    pitch = avail / n_rows
    length = 0.95 * g.length_m
    width = min(crop.planted_fraction * g.length_m * g.width_m / (n_rows * length), 0.95 * pitch)
    n_planes = n_rows * tiers
    leds = None
    if leds_all:
        power = sum(e.count * e.power_w for e in leds_all)
        flux = sum(e.ppf_umol_s() for e in leds_all)
        leds = LedFixtures(count=sum(e.count for e in leds_all) / n_planes,
                           power_w=power / sum(e.count for e in leds_all),
                           efficacy_umol_per_j=flux / power,
                           body="slab" if tiers > 1 else "none")
    if tiers == 1:
        base, spacing = min(crop.canopy_height_m, 0.6 * g.height_m), 0.6
    else:
        spacing = (g.height_m - 0.3 - 0.5) / tiers
        room = spacing - (leds.gap_m + 0.05 if leds else 0.0) - 0.06
        if room <= 0.02:
            raise SpecError(
                f"zone {zone.id!r}: expected room for {tiers} tiers in height {g.height_m} m; "
                f"found a tier spacing of {spacing:.2f} m"
            )
        base = 0.3 + min(crop.canopy_height_m, room)
    return tuple(
        Bench(name=f"row{k + 1}", x_m=g.length_m / 2, y_m=(k + 0.5) * pitch, length_m=length,
              width_m=width, canopy_height_m=base, tiers=tiers, tier_spacing_m=spacing,
              leds=leds)
        for k in range(n_rows)
    )


def _vents(zone) -> tuple[RoofVent, ...]:
    g = zone.geometry
    entries = zone.equipment_of("roof_vent")
    strips: list[tuple[str, float, float]] = []  # (name, length, travel)
    for e in entries:
        area = e.count * e.area_m2
        rows = math.ceil(area / (VENT_CHORD_M * 0.9 * g.length_m))
        for r in range(rows):
            strips.append((f"{e.id}-{r + 1}", area / (rows * VENT_CHORD_M), e.travel_time_s))
    if not strips:
        return ()
    pitch = g.width_m / len(strips)
    if pitch < VENT_CHORD_M + 0.2:
        raise SpecError(
            f"zone {zone.id!r}: expected the roof ({g.length_m} x {g.width_m} m) to hold the vent "
            f"area; found {len(strips)} strips of {VENT_CHORD_M} m chord needed"
        )
    return tuple(
        RoofVent(name=name, x_m=g.length_m / 2, y_m=(k + 0.5) * pitch - VENT_CHORD_M / 2,
                 length_m=length, width_m=VENT_CHORD_M, max_angle_deg=VENT_MAX_ANGLE_DEG,
                 travel_time_s=travel)
        for k, (name, length, travel) in enumerate(strips)
    )


def _equipment(zone, *, t: float) -> tuple[EquipmentBody, ...]:
    g = zone.geometry
    out, x_floor, x_roof = [], 0.5, 1.0
    for e in zone.equipment:
        if e.type not in EQUIPMENT_BOX_M:
            continue
        sx, sy, sz = EQUIPMENT_BOX_M[e.type]
        if e.type in _ON_ROOF:
            x, z, y = x_roof + sx / 2, g.height_m + t + sz / 2, g.width_m / 2
            x_roof += sx + 1.0
        else:
            x = x_floor + sx / 2
            x_floor += sx + 0.5
            y = g.width_m - AISLE_M / 2
            z = g.height_m - 0.4 - sz / 2 if e.type == "split" else sz / 2
        x = min(x, g.length_m - sx / 2)
        out.append(EquipmentBody(name=e.id, x_m=x, y_m=y, z_m=z, size_m=(sx, sy, sz)))
    return tuple(out)


def _sensors(zone, *, canopy_z: float, aisle: float) -> tuple[SensorSite, ...]:
    g = zone.geometry
    points = zone.sensor_points()
    stations = list(dict.fromkeys(p.station for p in points))
    y = (g.width_m - aisle) / 2
    out = []
    for p in points:
        k = stations.index(p.station)
        ref, off = _SENSOR_HEIGHT.get(p.quantity, ("floor", 1.0))
        z = max(0.05, (canopy_z if ref == "canopy" else 0.0) + off)
        out.append(SensorSite(name=p.point, x_m=g.length_m * (k + 1) / (len(stations) + 1),
                              y_m=y, z_m=min(z, g.height_m - 0.1)))
    return tuple(out)


def layout_from_facility(facility) -> SceneLayout:
    """Build the scene layout of a ``twin.spec`` facility (assumptions in the module docstring).

    Parameters
    ----------
    facility : twin.spec.Facility
        A validated facility specification.

    Returns
    -------
    SceneLayout
        Validated layout, one :class:`ZoneLayout` per spec zone, same names and order.

    Raises
    ------
    twin.errors.SpecError
        When a zone cannot hold what the spec puts in it (tiers, vent area).
    """
    thick = [GLASS_THICKNESS_M if z.kind == "greenhouse" else INDOOR_ENVELOPE_M
             for z in facility.zones]
    origins = _placements(facility, 2.0 * max(thick))
    if _spec_footprints_overlap(facility):
        open_sides: list[tuple[str, ...]] = [()] * len(facility.zones)
    else:
        open_sides = _open_sides(facility)
    zones = []
    for z, (x0, y0), t, sides in zip(facility.zones, origins, thick, open_sides):
        g = z.geometry
        equipment = _equipment(z, t=t)
        aisle = AISLE_M if any(e.z_m < g.height_m for e in equipment) else 0.0
        benches = _benches(z, aisle=aisle)
        canopy_z = benches[0].canopy_height_m if benches else 1.0
        glazing = z.envelope.glazing_transmissivity if z.kind == "greenhouse" else 0.0
        screens = tuple(
            Screen(name=e.id, transmissivity=e.par_transmissivity, travel_time_s=e.travel_time_s,
                   drop_m=0.2 * (k + 1))
            for k, e in enumerate(z.equipment_of("screen"))
        )
        zones.append(ZoneLayout(
            name=z.id, x0_m=x0, y0_m=y0, length_m=g.length_m, width_m=g.width_m,
            height_m=g.height_m, kind=z.kind, glazing_transmissivity=glazing,
            envelope_thickness_m=t, open_sides=sides, benches=benches, vents=_vents(z), screens=screens,
            equipment=equipment, sensors=_sensors(z, canopy_z=canopy_z, aisle=aisle),
        ))
    layout = SceneLayout(name=facility.id, zones=tuple(zones))
    layout.validate()
    return layout
