"""Facility specifications: facility, zone, equipment, sensors, crop and recipe models.

Load a facility with :func:`load_facility`; all models are immutable pydantic models that
reject unknown keys.
"""

from twin.spec.crop import CropSpec
from twin.spec.equipment import (
    EQUIPMENT_TYPES,
    HVAC_TYPES,
    Biquadratic,
    BoilerPipeHeating,
    ChilledWater,
    CO2Injector,
    Dehumidifier,
    Economiser,
    Equipment,
    Fan,
    HeatPump,
    Humidifier,
    Irrigation,
    LEDFixture,
    RoofVent,
    RooftopUnit,
    Screen,
    Split,
)
from twin.spec.facility import Adjacency, Facility, Location, Tariff, TouPeriod
from twin.spec.load import (
    facility_from_dict,
    load_facility,
    load_recipes,
    load_templates,
)
from twin.spec.recipe import IrrigationSchedule, Recipe, Rule, Stage
from twin.spec.sensors import TABLE_I, Interface, SensorCounts, SensorPoint, sensor_points
from twin.spec.zone import Envelope, Geometry, Infiltration, ThermalMass, Zone, ZoneSetpoints

__all__ = [
    "EQUIPMENT_TYPES", "HVAC_TYPES", "TABLE_I", "Adjacency", "Biquadratic", "BoilerPipeHeating",
    "CO2Injector", "ChilledWater", "CropSpec", "Dehumidifier", "Economiser", "Envelope",
    "Equipment", "Facility", "Fan", "Geometry", "HeatPump", "Humidifier", "Infiltration",
    "Interface", "Irrigation", "IrrigationSchedule", "LEDFixture", "Location", "Recipe", "RoofVent",
    "RooftopUnit", "Rule", "Screen", "SensorCounts", "SensorPoint", "Split", "Stage", "Tariff",
    "ThermalMass", "TouPeriod", "Zone", "ZoneSetpoints", "facility_from_dict", "load_facility", "load_recipes",
    "load_templates", "sensor_points",
]
