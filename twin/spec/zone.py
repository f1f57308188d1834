"""Zone specification: geometry, envelope, thermal mass, infiltration, crop, equipment, sensors.

Envelope heat loss to outdoors is the UA-value sum :math:`UA = \\sum_i U_i A_i` [W/K]
(ASHRAE Handbook - Fundamentals 2021, ch. 18, eq. 1). Typical U-values: single glass
5.8-6.0 W/m²K, twin-wall polycarbonate 3.0-3.5 W/m²K (ASABE EP406.4), insulated metal panel
0.2-0.4 W/m²K (ASHRAE 90.1 Table 5.5).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from twin.spec._base import SpecModel
from twin.spec.crop import CropSpec
from twin.spec.equipment import HVAC_TYPES, Equipment
from twin.spec.sensors import SensorCounts, SensorPoint, sensor_points

__all__ = ["CropSpec", "Envelope", "Geometry", "Infiltration", "ThermalMass", "Zone", "ZoneSetpoints"]


class Geometry(SpecModel):
    """Rectangular footprint of the zone in the facility frame (x east, y north, z up) [m]."""

    origin_x_m: float = Field(0.0, ge=-1e4, le=1e4, description="south-west corner x [m]")
    origin_y_m: float = Field(0.0, ge=-1e4, le=1e4, description="south-west corner y [m]")
    length_m: float = Field(gt=0, le=1000, description="extent along x [m]")
    width_m: float = Field(gt=0, le=1000, description="extent along y [m]")
    height_m: float = Field(ge=2, le=30, description="ceiling / gutter height [m]")
    tiers: int = Field(1, ge=1, le=20, description="growing levels (vertical farm racks) [-]")
    benches: int = Field(4, ge=0, le=500, description="benches or rack rows [-]")


class Envelope(SpecModel):
    """Surfaces exchanging heat with outdoors (partitions are in facility adjacency)."""

    wall_area_m2: float = Field(0.0, ge=0, le=1e5, description="opaque exterior wall area [m²]")
    wall_u_w_m2k: float = Field(0.35, gt=0, le=8, description="wall U-value [W/m²K]")
    roof_area_m2: float = Field(0.0, ge=0, le=1e5, description="opaque roof area [m²]")
    roof_u_w_m2k: float = Field(0.25, gt=0, le=8, description="roof U-value [W/m²K]")
    ground_u_w_m2k: float = Field(
        0.3, ge=0, le=5, description="slab-to-ground U-value over the floor area [W/m²K]"
    )
    glazing_area_m2: float = Field(0.0, ge=0, le=1e5, description="glazed area [m²]")
    glazing_u_w_m2k: float = Field(5.8, gt=0, le=8, description="glazing U-value [W/m²K]")
    glazing_transmissivity: float = Field(
        0.0, ge=0, le=1, description="hemispherical solar/PAR transmissivity of glazing+structure [-]"
    )

    def ua_outdoor_w_k(self) -> float:
        """Wall, roof and glazing UA to outdoor air [W/K] (ground excluded)."""
        return (
            self.wall_area_m2 * self.wall_u_w_m2k
            + self.roof_area_m2 * self.roof_u_w_m2k
            + self.glazing_area_m2 * self.glazing_u_w_m2k
        )


class ThermalMass(SpecModel):
    """Lumped thermal-mass node (structure, benches, substrate, floor slab)."""

    heat_capacity_j_k: float = Field(
        gt=0, le=1e12, description="heat capacity of the mass node [J/K]"
    )
    ua_air_w_k: float = Field(
        gt=0, le=1e8, description="convective conductance mass-air [W/K] (h≈3-8 W/m²K × area)"
    )


class Infiltration(SpecModel):
    """Uncontrolled air leakage."""

    ach_per_h: float = Field(
        ge=0, le=10, description="air changes per hour at calm conditions [1/h] "
        "(ASABE EP406: glass greenhouse 0.75-1.5; tight indoor 0.1-0.5)"
    )
    wind_coefficient_per_h_m_s: float = Field(
        0.0, ge=0, le=1, description="extra ACH per m/s of wind [1/(h·m/s)]"
    )


class ZoneSetpoints(SpecModel):
    """The climate band of a zone without a crop (headhouse, corridor, processing room).

    The controllers hold the air inside the band with the zone's own equipment: heating holds
    it at or above ``t_min_c``, cooling (or outdoor air) at or below ``t_max_c``, a humidifier
    at or above ``rh_min_pct`` and a dehumidifier at or below ``rh_max_pct``; inside the band
    nothing runs (a thermostat deadband: ASHRAE 90.1-2019 section 6.4.3.1.2 asks for at least
    5 degF = 2.8 K between heating and cooling setpoints). An RH bound that is not given is not
    controlled.
    """

    t_min_c: float = Field(ge=-30, le=45, description="heating setpoint: lowest air temperature [°C]")
    t_max_c: float = Field(ge=-30, le=45, description="cooling setpoint: highest air temperature [°C]")
    rh_min_pct: float | None = Field(None, ge=0, le=100, description="humidify below [%]; none: not controlled")
    rh_max_pct: float | None = Field(None, ge=0, le=100, description="dehumidify above [%]; none: not controlled")
    source: str = Field("", description="where the band comes from (standard, design brief)")

    @model_validator(mode="after")
    def _band(self) -> "ZoneSetpoints":
        if self.t_max_c < self.t_min_c + 1.0:
            raise ValueError(
                f"expected t_max_c >= t_min_c + 1 K (heating and cooling would fight "
                f"inside a narrower band); found t_min_c={self.t_min_c}, t_max_c={self.t_max_c}"
            )
        if (self.rh_min_pct is not None and self.rh_max_pct is not None
                and self.rh_max_pct < self.rh_min_pct + 5.0):
            raise ValueError(
                f"expected rh_max_pct >= rh_min_pct + 5 % (humidifying and "
                f"dehumidifying would fight inside a narrower band); found "
                f"rh_min_pct={self.rh_min_pct}, rh_max_pct={self.rh_max_pct}"
            )
        return self


class Zone(SpecModel):
    """One control zone.

    What the controllers do with it: a zone with a ``recipe`` follows the recipe's stages; a
    zone without one (no crop: headhouse, corridor, processing room) is held in its own
    ``setpoints`` band, or left unconditioned (``conditioned = false``: no equipment runs, the
    air floats with the weather and the neighbouring zones).
    """

    id: str = Field(pattern=r"^[a-z0-9][a-z0-9_-]*$", description="zone id, unique in facility")
    name: str = ""
    kind: Literal["greenhouse", "indoor"]
    floor_area_m2: float = Field(gt=1, le=1e5, description="floor area [m²]")
    volume_m3: float = Field(gt=2, le=3e6, description="air volume [m³]")
    geometry: Geometry
    envelope: Envelope
    thermal_mass: ThermalMass
    infiltration: Infiltration
    crop: CropSpec | None = Field(None, description="crop grown; None for non-growing zones")
    recipe: str | None = Field(None, description="id of the recipe the zone follows")
    setpoints: ZoneSetpoints | None = Field(
        None, description="climate band of a zone without a recipe (see ZoneSetpoints)")
    conditioned: bool = Field(
        True, description="false: no equipment is run (the zone floats); only without recipe/setpoints")
    equipment: list[Equipment] = Field(default_factory=list)
    sensors: SensorCounts = Field(default_factory=SensorCounts)

    @model_validator(mode="after")
    def _consistent(self) -> "Zone":
        g = self.geometry
        footprint = g.length_m * g.width_m
        if abs(footprint - self.floor_area_m2) > 0.02 * self.floor_area_m2:
            raise ValueError(
                f"expected geometry length_m × width_m within 2 % of floor_area_m2="
                f"{self.floor_area_m2}; found {footprint:.1f} m²"
            )
        if self.volume_m3 < 2.0 * self.floor_area_m2:
            raise ValueError(
                f"expected volume_m3 >= floor_area_m2 × 2 m = {2 * self.floor_area_m2:.1f}; "
                f"found {self.volume_m3}"
            )
        if self.volume_m3 < footprint * g.height_m * 0.98:
            raise ValueError(
                f"expected volume_m3 >= length × width × height = {footprint * g.height_m:.1f}; "
                f"found {self.volume_m3}"
            )
        if self.recipe is not None and self.crop is None:
            raise ValueError(f"zone {self.id!r}: expected a crop when a recipe is set; found none")
        if self.recipe is not None and self.setpoints is not None:
            raise ValueError(
                f"zone {self.id!r}: expected either recipe or setpoints (the recipe's stages give "
                f"the targets of a growing zone); found both")
        if not self.conditioned and (self.recipe is not None or self.setpoints is not None):
            given = [k for k in ("recipe", "setpoints") if getattr(self, k) is not None]
            raise ValueError(
                f"zone {self.id!r}: conditioned = false leaves the zone uncontrolled; expected no "
                f"recipe and no setpoints, found {' and '.join(given)}")
        ids = [e.id for e in self.equipment]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"expected unique equipment ids in zone {self.id!r}; found repeated {dup}")
        env = self.envelope
        if self.kind == "greenhouse":
            if env.glazing_area_m2 <= 0 or env.glazing_transmissivity <= 0:
                raise ValueError(
                    f"zone {self.id!r}: expected a greenhouse to have glazing_area_m2 > 0 and "
                    f"glazing_transmissivity > 0; found {env.glazing_area_m2} m², "
                    f"{env.glazing_transmissivity}"
                )
        else:
            if env.glazing_transmissivity > 0:
                raise ValueError(
                    f"zone {self.id!r}: expected an indoor zone to have glazing_transmissivity 0; "
                    f"found {env.glazing_transmissivity}"
                )
            mech = sorted({e.type for e in self.equipment if e.type in ("roof_vent", "screen")})
            if mech:
                raise ValueError(
                    f"zone {self.id!r}: expected no roof vents or screens in an indoor zone; "
                    f"found {mech}"
                )
        return self

    def sensor_points(self) -> list[SensorPoint]:
        """The zone's measured points with stable names (see :mod:`twin.spec.sensors`)."""
        return sensor_points(self.sensors)

    def equipment_of(self, *types: str) -> list:
        """Equipment entries whose ``type`` is one of ``types`` (``"hvac"`` means all HVAC)."""
        wanted = set(types)
        if "hvac" in wanted:
            wanted |= set(HVAC_TYPES)
        return [e for e in self.equipment if e.type in wanted]
