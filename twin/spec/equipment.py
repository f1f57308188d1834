"""Equipment templates with datasheet numbers.

Each equipment kind is a pydantic model with a literal ``type`` tag; a zone holds a list of the
discriminated union :data:`Equipment`. Numbers come from a template library
(``datasets/facilities/equipment-templates.toml``) whose entries cite their datasheet or
reference, and a facility may override any field per unit.

Performance of vapour-compression equipment follows the DOE-2 / EnergyPlus convention [1]_:
capacity and energy-input ratio (EIR = 1/COP) at off-rated conditions are the rated values times
biquadratic modifier curves of indoor and outdoor temperature,

.. math::  f(x, y) = a + b x + c x^2 + d y + e y^2 + f x y                       (1)

with ``x`` the entering indoor temperature (wet-bulb for cooling, dry-bulb for heating) [°C]
and ``y`` the outdoor dry-bulb temperature [°C], both clipped to the curve's validity range.

References
----------
.. [1] U.S. DOE, "EnergyPlus Engineering Reference", section "Single-Speed Electric DX Air
   Cooling Coil" and "Curve:Biquadratic", EnergyPlus 9.x documentation.
.. [2] ANSI/AHRI Standard 210/240, "Performance Rating of Unitary Air-conditioning & Air-source
   Heat Pump Equipment": cooling rating at 26.7 °C db / 19.4 °C wb indoor, 35 °C outdoor;
   heating at 21.1 °C indoor, 8.3 °C outdoor.
.. [3] ANSI/AHAM DH-1, "Dehumidifiers": capacity rated at 26.7 °C (80 °F) and 60 % RH.
.. [4] T. Boulard and A. Baille, "Modelling of natural ventilation in greenhouses", J. Agric.
   Eng. Res. 61 (1995) 37-48: discharge coefficient 0.6-0.7, wind coefficient 0.05-0.15.
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Field, model_validator

from twin.spec._base import SpecModel

#: Latent heat of vaporisation of water near 25 °C [J/kg] (Rogers & Mayhew tables: 2442 kJ/kg).
LATENT_HEAT_J_KG = 2.442e6


class Biquadratic(SpecModel):
    """Biquadratic performance modifier, eq. (1) of this module (EnergyPlus ``Curve:Biquadratic``).

    Dimensionless; equals about 1 at the rating point. Inputs are clipped to
    ``[x_min_c, x_max_c]`` and ``[y_min_c, y_max_c]`` as EnergyPlus does.
    """

    a: float = Field(ge=-100, le=100, description="constant term [-]")
    b: float = Field(0.0, ge=-10, le=10, description="coefficient of x [1/°C]")
    c: float = Field(0.0, ge=-10, le=10, description="coefficient of x² [1/°C²]")
    d: float = Field(0.0, ge=-10, le=10, description="coefficient of y [1/°C]")
    e: float = Field(0.0, ge=-10, le=10, description="coefficient of y² [1/°C²]")
    f: float = Field(0.0, ge=-10, le=10, description="coefficient of x·y [1/°C²]")
    x_min_c: float = Field(-50.0, ge=-60, le=60, description="lowest valid x [°C]")
    x_max_c: float = Field(60.0, ge=-60, le=80, description="highest valid x [°C]")
    y_min_c: float = Field(-40.0, ge=-60, le=60, description="lowest valid outdoor y [°C]")
    y_max_c: float = Field(55.0, ge=-60, le=80, description="highest valid outdoor y [°C]")

    @model_validator(mode="after")
    def _ranges(self) -> "Biquadratic":
        if self.x_min_c >= self.x_max_c or self.y_min_c >= self.y_max_c:
            raise ValueError(
                f"expected x_min_c < x_max_c and y_min_c < y_max_c; found x [{self.x_min_c}, "
                f"{self.x_max_c}], y [{self.y_min_c}, {self.y_max_c}]"
            )
        return self

    def __call__(self, x_c: ArrayLike, y_c: ArrayLike) -> NDArray[np.float64]:
        """Evaluate eq. (1) at indoor ``x_c`` and outdoor ``y_c`` [°C] (clipped)."""
        x = np.clip(np.asarray(x_c, dtype=float), self.x_min_c, self.x_max_c)
        y = np.clip(np.asarray(y_c, dtype=float), self.y_min_c, self.y_max_c)
        return (
            self.a + self.b * x + self.c * x * x + self.d * y + self.e * y * y + self.f * x * y
        )


def _constant_curve() -> Biquadratic:
    return Biquadratic(a=1.0)


class _EquipmentBase(SpecModel):
    id: str = Field(pattern=r"^[a-z0-9][a-z0-9_-]*$", description="unit id, unique in its zone")
    template: str | None = Field(None, description="template name it was built from, if any")
    model: str = Field("", description="make/model or class the numbers represent")
    source: str = Field("", description="datasheet or reference of the numbers")
    count: int = Field(1, ge=1, le=500, description="identical units of this kind [-]")


HeatingSource = Literal["heat_pump", "gas_furnace", "electric_resistance", "hot_water", "none"]


class _HvacBase(_EquipmentBase):
    """Vapour-compression (or chilled/hot-water) space conditioning unit."""

    rated_cooling_capacity_w: float = Field(
        ge=0, le=2.0e6, description="total cooling capacity at AHRI rating conditions [W] [2]"
    )
    rated_cooling_cop: float = Field(
        ge=1.0, le=10.0, description="cooling COP at rating conditions [W/W] [2]"
    )
    sensible_heat_ratio: float = Field(
        ge=0.4, le=1.0, description="rated sensible / total cooling capacity of the coil [-]"
    )
    cooling_capacity_ft: Biquadratic = Field(
        default_factory=_constant_curve,
        description="capacity modifier f(indoor wet-bulb, outdoor dry-bulb) [-]",
    )
    cooling_eir_ft: Biquadratic = Field(
        default_factory=_constant_curve,
        description="EIR modifier f(indoor wet-bulb, outdoor dry-bulb) [-]",
    )
    heating_source: HeatingSource = "none"
    rated_heating_capacity_w: float = Field(
        0.0, ge=0, le=2.0e6, description="heating capacity at rating conditions [W] [2]"
    )
    rated_heating_cop: float = Field(
        1.0,
        ge=0.5,
        le=8.0,
        description="heating COP [W/W]; for gas/hot water the efficiency (0.8-0.98), for "
        "electric resistance 1",
    )
    heating_capacity_ft: Biquadratic = Field(
        default_factory=_constant_curve,
        description="heating capacity modifier f(indoor dry-bulb, outdoor dry-bulb) [-]",
    )
    heating_eir_ft: Biquadratic = Field(
        default_factory=_constant_curve,
        description="heating EIR modifier f(indoor dry-bulb, outdoor dry-bulb) [-]",
    )
    min_outdoor_heating_c: float = Field(
        -30.0, ge=-50, le=20, description="outdoor cut-out of heat-pump heating [°C]"
    )
    supply_airflow_m3_s: float = Field(
        ge=0, le=100, description="indoor fan supply airflow [m³/s] (AHRI: ~0.054 m³/s per kW)"
    )
    fan_power_w: float = Field(ge=0, le=1.0e5, description="indoor fan electric power [W]")

    @model_validator(mode="after")
    def _heating_consistent(self) -> "_HvacBase":
        if self.heating_source == "none" and self.rated_heating_capacity_w > 0:
            raise ValueError(
                "expected heating_source other than 'none' when rated_heating_capacity_w > 0; "
                f"found heating_source='none', rated_heating_capacity_w={self.rated_heating_capacity_w}"
            )
        if self.heating_source != "heat_pump" and self.rated_heating_cop > 1.0:
            raise ValueError(
                f"expected rated_heating_cop <= 1 for heating_source={self.heating_source!r} "
                f"(it is an efficiency); found {self.rated_heating_cop}"
            )
        return self

    def cooling_capacity_w(self, *, t_in_wb_c: ArrayLike, t_out_c: ArrayLike) -> NDArray:
        """Total cooling capacity of all ``count`` units [W], eq. (1) × rated × count."""
        return (
            self.count * self.rated_cooling_capacity_w * self.cooling_capacity_ft(t_in_wb_c, t_out_c)
        )

    def cooling_cop(self, *, t_in_wb_c: ArrayLike, t_out_c: ArrayLike) -> NDArray:
        """Cooling COP at off-rated conditions [W/W]: rated COP / EIR modifier (eq. 1)."""
        return self.rated_cooling_cop / self.cooling_eir_ft(t_in_wb_c, t_out_c)

    def heating_capacity_w(self, *, t_in_c: ArrayLike, t_out_c: ArrayLike) -> NDArray:
        """Heating capacity of all units [W]; heat pumps are 0 below ``min_outdoor_heating_c``."""
        cap = (
            self.count * self.rated_heating_capacity_w * self.heating_capacity_ft(t_in_c, t_out_c)
        )
        if self.heating_source == "heat_pump":
            cap = np.where(np.asarray(t_out_c) < self.min_outdoor_heating_c, 0.0, cap)
        return cap

    def heating_cop(self, *, t_in_c: ArrayLike, t_out_c: ArrayLike) -> NDArray:
        """Heating COP (or efficiency) at off-rated conditions [W/W]."""
        return self.rated_heating_cop / self.heating_eir_ft(t_in_c, t_out_c)


class HeatPump(_HvacBase):
    """Air-source heat pump (packaged or VRF); reversible, so heats and cools."""

    type: Literal["heat_pump"] = "heat_pump"


class RooftopUnit(_HvacBase):
    """Packaged rooftop unit (DX cooling, gas or heat-pump heating)."""

    type: Literal["rooftop_unit"] = "rooftop_unit"


class Split(_HvacBase):
    """Split DX system (ducted or ductless)."""

    type: Literal["split"] = "split"


class ChilledWater(_HvacBase):
    """Chilled-water air handler; COP is of the chiller plant, heating from a hot-water coil."""

    type: Literal["chilled_water"] = "chilled_water"
    chilled_water_supply_c: float = Field(
        6.7, ge=2, le=16, description="chilled water supply temperature [°C] (ASHRAE: 6.7 °C)"
    )


class Dehumidifier(_EquipmentBase):
    """Refrigerant dehumidifier rated at AHAM conditions [3]."""

    type: Literal["dehumidifier"] = "dehumidifier"
    capacity_l_day: float = Field(
        gt=0, le=5000, description="water removal at rated conditions [L/day] [3]"
    )
    rated_t_c: float = Field(26.7, ge=10, le=40, description="rating dry-bulb [°C] (AHAM 26.7)")
    rated_rh_pct: float = Field(60.0, ge=20, le=95, description="rating RH [%] (AHAM 60)")
    power_w: float = Field(gt=0, le=50000, description="electric power at rated conditions [W]")
    heat_rejected_w: float | None = Field(
        None,
        ge=0,
        le=2.0e5,
        description="heat rejected to the room [W]; default power + latent heat of the water "
        "removed (energy balance of a closed refrigerant dehumidifier)",
    )

    def heat_to_room_w(self) -> float:
        """Heat rejected to the room per unit at rated conditions [W].

        Energy balance of a self-contained dehumidifier: all electric power plus the latent heat
        released by condensing the removed water ends up as sensible heat in the room.
        """
        if self.heat_rejected_w is not None:
            return self.heat_rejected_w
        water_kg_s = self.capacity_l_day / 86400.0  # 1 L of water = 1 kg
        return self.power_w + water_kg_s * LATENT_HEAT_J_KG


class Humidifier(_EquipmentBase):
    """Humidifier: adiabatic (ultrasonic, fog) or isothermal (steam)."""

    type: Literal["humidifier"] = "humidifier"
    kind: Literal["ultrasonic", "high_pressure_fog", "steam"]
    capacity_kg_h: float = Field(gt=0, le=500, description="water added at full output [kg/h]")
    power_w: float = Field(ge=0, le=4.0e5, description="electric power at full output [W]")

    @property
    def adiabatic(self) -> bool:
        """True when the evaporation heat is taken from the room air (not steam)."""
        return self.kind != "steam"


class CO2Injector(_EquipmentBase):
    """CO2 enrichment from a tank (pure CO2) or a burner."""

    type: Literal["co2_injector"] = "co2_injector"
    max_rate_kg_h: float = Field(gt=0, le=200, description="maximum CO2 injection [kg/h]")
    source_kind: Literal["tank", "burner"] = "tank"
    power_w: float = Field(0.0, ge=0, le=5000, description="electric power (valves, fan) [W]")


class LEDFixture(_EquipmentBase):
    """LED grow light fixture; ``count`` fixtures in the zone."""

    type: Literal["led"] = "led"
    power_w: float = Field(gt=0, le=2000, description="electric input power per fixture [W]")
    efficacy_umol_j: float = Field(
        gt=0.5, le=4.0, description="photosynthetic photon efficacy [µmol/J] (DLC: LED 2.3-3.1)"
    )
    photoperiod_h: float = Field(ge=0, le=24, description="default photoperiod [h/day]")
    dimmable_min_fraction: float = Field(0.1, ge=0, le=1, description="lowest dim level [-]")
    convective_fraction: float = Field(
        0.5, ge=0, le=1, description="share of input power released as convection to air [-]"
    )

    def ppf_umol_s(self) -> float:
        """Photosynthetic photon flux of all fixtures at full output [µmol/s]."""
        return self.count * self.power_w * self.efficacy_umol_j


class Fan(_EquipmentBase):
    """Circulation, exhaust or supply fan."""

    type: Literal["fan"] = "fan"
    kind: Literal["circulation", "exhaust", "supply"]
    airflow_m3_s: float = Field(gt=0, le=50, description="airflow per fan [m³/s]")
    power_w: float = Field(ge=0, le=20000, description="electric power per fan [W]")


class Economiser(_EquipmentBase):
    """Outdoor-air economiser with a fixed dry-bulb high limit (ASHRAE 90.1 §6.5.1)."""

    type: Literal["economiser"] = "economiser"
    max_outdoor_airflow_m3_s: float = Field(gt=0, le=100, description="max outdoor air [m³/s]")
    power_w: float = Field(ge=0, le=50000, description="fan electric power at max flow [W]")
    high_limit_c: float = Field(
        21.0, ge=10, le=30, description="dry-bulb high limit [°C] (90.1: 21-24 °C by zone)"
    )


class RoofVent(_EquipmentBase):
    """Greenhouse roof vent(s); opening sets the natural ventilation rate [4]."""

    type: Literal["roof_vent"] = "roof_vent"
    area_m2: float = Field(gt=0, le=200, description="open area of one vent at full opening [m²]")
    travel_time_s: float = Field(gt=0, le=1800, description="closed-to-open travel time [s]")
    discharge_coefficient: float = Field(0.65, ge=0.3, le=1.0, description="C_d [-] [4]")
    wind_coefficient: float = Field(0.09, ge=0.01, le=0.3, description="C_w [-] [4]")


class Screen(_EquipmentBase):
    """Thermal, blackout or shade screen (horizontal, under the roof)."""

    type: Literal["screen"] = "screen"
    kind: Literal["thermal", "blackout", "shade"]
    par_transmissivity: float = Field(ge=0, le=1, description="PAR transmittance when closed [-]")
    energy_saving_fraction: float = Field(
        ge=0, le=0.9, description="reduction of roof heat loss when closed [-] (thermal 0.3-0.5)"
    )
    travel_time_s: float = Field(gt=0, le=1800, description="open-to-closed travel time [s]")


class BoilerPipeHeating(_EquipmentBase):
    """Hot-water pipe-rail heating fed by a boiler (greenhouses)."""

    type: Literal["boiler_pipe_heating"] = "boiler_pipe_heating"
    capacity_w: float = Field(gt=0, le=5.0e6, description="boiler output to the pipes [W]")
    efficiency: float = Field(ge=0.5, le=1.0, description="boiler efficiency on fuel LHV [-]")
    pipe_length_m: float = Field(gt=0, le=1.0e5, description="total pipe length in zone [m]")
    pipe_diameter_m: float = Field(0.051, gt=0.01, le=0.2, description="pipe outer diameter [m]")
    max_water_c: float = Field(80.0, ge=30, le=95, description="max supply water temperature [°C]")


class Irrigation(_EquipmentBase):
    """Drip / ebb-and-flow irrigation valves."""

    type: Literal["irrigation"] = "irrigation"
    valves: int = Field(ge=1, le=500, description="independently switched valves [-]")
    flow_l_min_per_valve: float = Field(gt=0, le=1000, description="flow per open valve [L/min]")
    pump_power_w: float = Field(0.0, ge=0, le=50000, description="pump electric power [W]")


Equipment = Annotated[
    Union[
        HeatPump,
        RooftopUnit,
        Split,
        ChilledWater,
        Dehumidifier,
        Humidifier,
        CO2Injector,
        LEDFixture,
        Fan,
        Economiser,
        RoofVent,
        Screen,
        BoilerPipeHeating,
        Irrigation,
    ],
    Field(discriminator="type"),
]

#: The equipment kinds by their ``type`` tag.
EQUIPMENT_TYPES: dict[str, type[_EquipmentBase]] = {
    cls.model_fields["type"].default: cls
    for cls in (
        HeatPump, RooftopUnit, Split, ChilledWater, Dehumidifier, Humidifier, CO2Injector,
        LEDFixture, Fan, Economiser, RoofVent, Screen, BoilerPipeHeating, Irrigation,
    )
}

HVAC_TYPES = ("heat_pump", "rooftop_unit", "split", "chilled_water")
