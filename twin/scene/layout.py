"""Facility geometry as plain dataclasses: the input of the MJCF generator.

A :class:`SceneLayout` is a list of :class:`ZoneLayout` boxes placed in a world frame with
``x`` pointing east, ``y`` north and ``z`` up, lengths in metres. Each zone's interior
occupies ``[x0_m, x0_m + length_m] x [y0_m, y0_m + width_m] x [0, height_m]``; its walls and
roof are built just outside that interior, ``envelope_thickness_m`` thick. Everything inside a
zone (benches, vents, equipment, sensors) is positioned relative to the zone's interior
south-west floor corner.

The layout is deliberately independent of ``twin.spec``: :mod:`twin.scene.facility` adapts a
facility specification to it, and tests build layouts by hand.

Geometric defaults (glass thickness, screen drop below the roof, fixture gap) are nominal
construction dimensions; they set where surfaces are, not any optical property.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from twin.errors import SpecError

ZoneKind = Literal["greenhouse", "indoor"]
FixtureBody = Literal["slab", "none"]
Side = Literal["south", "north", "west", "east"]


def _positive(owner: str, name: str, value: float) -> None:
    if not value > 0.0:
        raise SpecError(f"{owner}: {name} expected > 0, found {value!r}")


def _fraction(owner: str, name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise SpecError(f"{owner}: {name} expected in [0, 1], found {value!r}")


@dataclass(frozen=True, kw_only=True)
class LedFixtures:
    """LED fixtures lighting one canopy plane (one tier of a bench or rack).

    Parameters
    ----------
    count : float
        Number of fixtures over the plane [-]; fractional when a zone's fixtures are shared
        evenly among its planes.
    power_w : float
        Electrical input power of one fixture [W] (datasheet).
    efficacy_umol_per_j : float
        Photosynthetic photon efficacy, PPF per electrical watt [µmol J⁻¹] (datasheet; the
        DesignLights Consortium horticultural list reports it per product).
    capture_fraction : float
        Fraction of the emitted photon flux that lands on the canopy plane [-]. Default 0.9 is
        an assumption for fixtures mounted close over a canopy of their own footprint (the
        "photon capture" loss discussed by Nelson & Bugbee, PLoS ONE 9(6) e99010, 2014);
        set it from a photometric layout when one exists.
    uniformity : float
        Ratio of minimum to mean PPFD over the plane [-]. Default 0.8 is an assumed design
        value; it only scales the reported minimum, never the mean.
    body : {"slab", "none"}
        ``"slab"`` draws the fixtures as one opaque box over the plane (racks, where fixtures
        cover the tier above); ``"none"`` draws nothing (greenhouse top-lighting high in the
        truss, whose shading is neglected).
    gap_m : float
        Distance from the canopy plane to the underside of the fixture slab [m].
    """

    count: float
    power_w: float
    efficacy_umol_per_j: float
    capture_fraction: float = 0.9
    uniformity: float = 0.8
    body: FixtureBody = "slab"
    gap_m: float = 0.3

    def validate(self, owner: str) -> None:
        if self.count < 0:
            raise SpecError(f"{owner}: LED count expected >= 0, found {self.count!r}")
        if self.power_w < 0.0:
            raise SpecError(f"{owner}: LED power_w expected >= 0, found {self.power_w!r}")
        if not 0.0 < self.efficacy_umol_per_j <= 5.0:
            raise SpecError(
                f"{owner}: efficacy_umol_per_j expected in (0, 5] µmol/J, "
                f"found {self.efficacy_umol_per_j!r}"
            )
        _fraction(owner, "capture_fraction", self.capture_fraction)
        _fraction(owner, "uniformity", self.uniformity)
        if self.body not in ("slab", "none"):
            raise SpecError(f"{owner}: body expected 'slab' or 'none', found {self.body!r}")
        _positive(owner, "gap_m", self.gap_m)

    @property
    def photon_flux_umol_s(self) -> float:
        """Photosynthetic photon flux of all fixtures [µmol s⁻¹]."""
        return self.count * self.power_w * self.efficacy_umol_per_j


@dataclass(frozen=True, kw_only=True)
class Bench:
    """A bench (``tiers=1``) or a multi-tier rack, each tier carrying one canopy plane.

    Parameters
    ----------
    name : str
        Unique within the zone.
    x_m, y_m : float
        Centre of the bench footprint relative to the zone's interior corner [m].
    length_m, width_m : float
        Footprint along x and y [m].
    canopy_height_m : float
        Height of the lowest canopy plane above the floor [m].
    tiers : int
        Number of tiers [-].
    tier_spacing_m : float
        Vertical distance between canopy planes of successive tiers [m].
    leds : LedFixtures or None
        Fixtures over each tier (the same on every tier), or None.
    """

    name: str
    x_m: float
    y_m: float
    length_m: float
    width_m: float
    canopy_height_m: float
    tiers: int = 1
    tier_spacing_m: float = 0.6
    leds: LedFixtures | None = None

    def canopy_heights_m(self) -> list[float]:
        """Heights of the canopy planes above the floor, lowest first [m]."""
        return [self.canopy_height_m + k * self.tier_spacing_m for k in range(self.tiers)]


@dataclass(frozen=True, kw_only=True)
class RoofVent:
    """A hinged roof flap (greenhouse). Closed, it fills an opening in the roof glazing.

    The hinge runs along x on the south edge ``y_m`` of the opening; the flap spans
    ``[x_m - length_m/2, x_m + length_m/2] x [y_m, y_m + width_m]`` and opens by lifting its
    north edge through ``max_angle_deg``.

    Parameters
    ----------
    name : str
        Unique within the zone.
    x_m : float
        Centre of the opening along x, relative to the zone corner [m].
    y_m : float
        Hinge line along y, relative to the zone corner [m].
    length_m, width_m : float
        Opening along x (hinge length) and along y (flap chord) [m].
    max_angle_deg : float
        Fully open angle [deg].
    travel_time_s : float
        Time for a full 0 → 1 stroke [s] (spec / motor datasheet).
    transmissivity : float or None
        Direct-beam transmissivity of the flap glazing [-]; None uses the zone glazing value.
    """

    name: str
    x_m: float
    y_m: float
    length_m: float
    width_m: float
    max_angle_deg: float = 45.0
    travel_time_s: float = 120.0
    transmissivity: float | None = None

    def opening(self) -> tuple[float, float, float, float]:
        """The opening rectangle ``(x_lo, x_hi, y_lo, y_hi)`` in zone coordinates [m]."""
        return (
            self.x_m - self.length_m / 2.0,
            self.x_m + self.length_m / 2.0,
            self.y_m,
            self.y_m + self.width_m,
        )


@dataclass(frozen=True, kw_only=True)
class Screen:
    """A horizontal screen sliding along x that covers the whole zone when fully closed.

    Position 1 covers ``[0, length] x [0, width]``; position ``s`` covers the part
    ``x < s * length``. The retracted part lies west of the zone; it is treated as stowed
    (rolled in the gable) and intercepts no light.

    Parameters
    ----------
    name : str
        Unique within the zone.
    transmissivity : float
        Transmissivity of the screen fabric [-] (0 for blackout; manufacturer datasheet).
    travel_time_s : float
        Time for a full 0 → 1 stroke [s].
    drop_m : float
        Depth of the screen plane below the roof [m].
    """

    name: str
    transmissivity: float
    travel_time_s: float = 180.0
    drop_m: float = 0.3


@dataclass(frozen=True, kw_only=True)
class EquipmentBody:
    """An opaque equipment box (air handler, dehumidifier, tank, ...).

    Parameters
    ----------
    name : str
        Unique within the zone.
    x_m, y_m, z_m : float
        Centre relative to the zone corner [m].
    size_m : tuple of float
        Full extents along x, y, z [m].
    """

    name: str
    x_m: float
    y_m: float
    z_m: float
    size_m: tuple[float, float, float]


@dataclass(frozen=True, kw_only=True)
class SensorSite:
    """A sensor location, named by its telemetry point.

    Parameters
    ----------
    name : str
        Point name, unique within the zone.
    x_m, y_m, z_m : float
        Position relative to the zone corner [m].
    """

    name: str
    x_m: float
    y_m: float
    z_m: float


@dataclass(frozen=True, kw_only=True)
class ZoneLayout:
    """One zone: an axis-aligned box with its contents.

    Parameters
    ----------
    name : str
        Unique zone identifier (used as the prefix of every MJCF name in the zone).
    x0_m, y0_m : float
        World position of the interior south-west floor corner [m].
    length_m, width_m, height_m : float
        Interior extents along x, y and z [m].
    kind : {"greenhouse", "indoor"}
        A greenhouse has glazing walls and roof; an indoor zone is an opaque box.
    glazing_transmissivity : float
        Direct-beam transmissivity of the greenhouse glazing [-] (ignored for indoor zones).
    envelope_thickness_m : float
        Thickness of walls, roof and floor slabs [m].
    open_sides : tuple of {"south", "north", "west", "east"}
        Sides whose wall is not drawn because a neighbouring zone's wall is the partition
        (adjacent greenhouse compartments share one glass partition).
    """

    name: str
    x0_m: float
    y0_m: float
    length_m: float
    width_m: float
    height_m: float
    kind: ZoneKind = "indoor"
    glazing_transmissivity: float = 0.0
    envelope_thickness_m: float = 0.05
    open_sides: tuple[Side, ...] = ()
    benches: tuple[Bench, ...] = ()
    vents: tuple[RoofVent, ...] = ()
    screens: tuple[Screen, ...] = ()
    equipment: tuple[EquipmentBody, ...] = ()
    sensors: tuple[SensorSite, ...] = ()

    @property
    def floor_area_m2(self) -> float:
        """Interior floor area [m²]."""
        return self.length_m * self.width_m

    def footprint(self) -> tuple[float, float, float, float]:
        """World interior rectangle ``(x_lo, x_hi, y_lo, y_hi)`` [m]."""
        return (self.x0_m, self.x0_m + self.length_m, self.y0_m, self.y0_m + self.width_m)

    def validate(self) -> None:  # noqa: C901 - a flat list of checks reads best
        """Raise :class:`~twin.errors.SpecError` naming the first inconsistent field."""
        z = f"zone {self.name!r}"
        for attr in ("length_m", "width_m", "height_m", "envelope_thickness_m"):
            _positive(z, attr, getattr(self, attr))
        if self.kind not in ("greenhouse", "indoor"):
            raise SpecError(f"{z}: kind expected 'greenhouse' or 'indoor', found {self.kind!r}")
        _fraction(z, "glazing_transmissivity", self.glazing_transmissivity)
        bad = [s for s in self.open_sides if s not in ("south", "north", "west", "east")]
        if bad:
            raise SpecError(
                f"{z}: open_sides expected among 'south', 'north', 'west', 'east', found {bad}"
            )
        if self.kind == "indoor" and (self.vents or self.screens):
            raise SpecError(
                f"{z}: roof vents and screens expected only in greenhouses, found kind 'indoor' "
                f"with {len(self.vents)} vents and {len(self.screens)} screens"
            )
        for group in (self.benches, self.vents, self.screens, self.equipment, self.sensors):
            names = [item.name for item in group]
            dup = {n for n in names if names.count(n) > 1}
            if dup:
                raise SpecError(f"{z}: names expected unique, found duplicates {sorted(dup)}")
        screen_floor = self.height_m - max((s.drop_m for s in self.screens), default=0.0)
        for b in self.benches:
            o = f"{z} bench {b.name!r}"
            for attr in ("length_m", "width_m", "canopy_height_m", "tier_spacing_m"):
                _positive(o, attr, getattr(b, attr))
            if b.tiers < 1:
                raise SpecError(f"{o}: tiers expected >= 1, found {b.tiers!r}")
            if (
                b.x_m - b.length_m / 2 < 0
                or b.x_m + b.length_m / 2 > self.length_m
                or b.y_m - b.width_m / 2 < 0
                or b.y_m + b.width_m / 2 > self.width_m
            ):
                raise SpecError(
                    f"{o}: footprint expected inside the zone [0, {self.length_m}] x "
                    f"[0, {self.width_m}] m, found centre ({b.x_m}, {b.y_m}) size "
                    f"{b.length_m} x {b.width_m} m"
                )
            top = b.canopy_heights_m()[-1] + (b.leds.gap_m + 0.05 if b.leds else 0.0)
            if top >= screen_floor:
                raise SpecError(
                    f"{o}: top (canopy + fixtures) expected below {screen_floor:.3f} m "
                    f"(roof or lowest screen), found {top:.3f} m"
                )
            if b.leds is not None:
                b.leds.validate(o)
        for s in self.screens:
            o = f"{z} screen {s.name!r}"
            _fraction(o, "transmissivity", s.transmissivity)
            _positive(o, "travel_time_s", s.travel_time_s)
            if not 0.0 < s.drop_m < self.height_m:
                raise SpecError(
                    f"{o}: drop_m expected in (0, {self.height_m}) m, found {s.drop_m!r}"
                )
        rects = []
        for v in self.vents:
            o = f"{z} vent {v.name!r}"
            for attr in ("length_m", "width_m", "travel_time_s"):
                _positive(o, attr, getattr(v, attr))
            if not 0.0 < v.max_angle_deg <= 90.0:
                raise SpecError(
                    f"{o}: max_angle_deg expected in (0, 90] deg, found {v.max_angle_deg!r}"
                )
            if v.transmissivity is not None:
                _fraction(o, "transmissivity", v.transmissivity)
            x_lo, x_hi, y_lo, y_hi = v.opening()
            if x_lo < 0 or x_hi > self.length_m or y_lo < 0 or y_hi > self.width_m:
                raise SpecError(
                    f"{o}: opening expected inside the roof [0, {self.length_m}] x "
                    f"[0, {self.width_m}] m, found [{x_lo}, {x_hi}] x [{y_lo}, {y_hi}] m"
                )
            for other_name, r in rects:
                if x_lo < r[1] and r[0] < x_hi and y_lo < r[3] and r[2] < y_hi:
                    raise SpecError(
                        f"{o}: opening expected not to overlap vent {other_name!r}, found overlap"
                    )
            rects.append((v.name, (x_lo, x_hi, y_lo, y_hi)))
        for e in self.equipment:
            o = f"{z} equipment {e.name!r}"
            if len(e.size_m) != 3 or any(not s > 0 for s in e.size_m):
                raise SpecError(f"{o}: size_m expected three positive extents, found {e.size_m!r}")


@dataclass(frozen=True, kw_only=True)
class SceneLayout:
    """A whole facility: named zones that must not overlap (walls included).

    Parameters
    ----------
    name : str
        Facility identifier (the MJCF model name).
    zones : tuple of ZoneLayout
        The zones.
    """

    name: str
    zones: tuple[ZoneLayout, ...] = field(default_factory=tuple)

    def validate(self) -> None:
        """Validate every zone and check that no two envelopes overlap."""
        if not self.zones:
            raise SpecError(f"scene {self.name!r}: zones expected at least one, found none")
        names = [z.name for z in self.zones]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise SpecError(f"scene {self.name!r}: zone names expected unique, found {sorted(dup)}")
        boxes = []
        for zone in self.zones:
            zone.validate()
            t = zone.envelope_thickness_m
            x_lo, x_hi, y_lo, y_hi = zone.footprint()
            box = (x_lo - t, x_hi + t, y_lo - t, y_hi + t)
            for other, b in boxes:
                if box[0] < b[1] - 1e-9 and b[0] < box[1] - 1e-9 and box[2] < b[3] - 1e-9 and (
                    b[2] < box[3] - 1e-9
                ):
                    raise SpecError(
                        f"scene {self.name!r}: zone {zone.name!r} envelope expected clear of "
                        f"zone {other!r}, found overlap"
                    )
            boxes.append((zone.name, box))
