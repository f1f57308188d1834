"""Index layouts of the kernel's arrays: action channels, state, flow accumulators, outputs.

Each layout is a tuple of :class:`Channel` (name with unit, unit, description); the position in
the tuple is the index the kernel uses. Names carry their unit (``t_air_c``, ``q_vent_j``).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "Channel",
    "ACTIONS",
    "ACTION_NAMES",
    "A_HEAT",
    "A_COOL",
    "A_DEHUM",
    "A_HUM",
    "A_CO2",
    "A_LIGHT",
    "A_VENT",
    "A_SCREEN",
    "A_FAN",
    "A_IRR",
    "STATE",
    "STATE_NAMES",
    "FLOWS",
    "FLOW_NAMES",
    "OUTPUTS",
    "OUTPUT_NAMES",
]


@dataclass(frozen=True)
class Channel:
    """One named column: ``name`` (unit in the name), ``unit``, ``doc``; range for actions."""

    name: str
    unit: str
    doc: str
    lo: float = 0.0
    hi: float = 1.0


#: Action channels per zone, each a fraction of the equipment's rated output, in [0, 1].
ACTIONS: tuple[Channel, ...] = (
    Channel("heat_frac", "-", "heating power / heat_cap_w (capacity derated with outdoor T)"),
    Channel("cool_frac", "-", "total cooling power / cool_cap_w (derated with outdoor T)"),
    Channel("dehum_frac", "-", "dehumidifier duty; removal also scales with room vapour pressure"),
    Channel("humid_frac", "-", "humidifier output / hum_cap_kg_s"),
    Channel("co2_frac", "-", "CO2 injection / co2_cap_kg_s"),
    Channel("light_frac", "-", "LED output (dimming) / light_power_w"),
    Channel("vent_open", "-", "roof vent opening, 0 closed .. 1 fully open"),
    Channel("screen_pos", "-", "thermal/shade screen, 0 open .. 1 fully closed"),
    Channel("fan_frac", "-", "economiser/exhaust fan speed / rated (flow ~ speed, power ~ speed^3)"),
    Channel("irrigation_frac", "-", "irrigation valve duty / irr_flow_m3_s"),
)
ACTION_NAMES: tuple[str, ...] = tuple(c.name for c in ACTIONS)
#: Column of each action channel in an action array (the position in :data:`ACTIONS`); the
#: physics kernel, the controllers and the fleet generator index actions with these.
A_HEAT: int = ACTION_NAMES.index("heat_frac")
A_COOL: int = ACTION_NAMES.index("cool_frac")
A_DEHUM: int = ACTION_NAMES.index("dehum_frac")
A_HUM: int = ACTION_NAMES.index("humid_frac")
A_CO2: int = ACTION_NAMES.index("co2_frac")
A_LIGHT: int = ACTION_NAMES.index("light_frac")
A_VENT: int = ACTION_NAMES.index("vent_open")
A_SCREEN: int = ACTION_NAMES.index("screen_pos")
A_FAN: int = ACTION_NAMES.index("fan_frac")
A_IRR: int = ACTION_NAMES.index("irrigation_frac")

#: Kernel state per zone.
STATE: tuple[Channel, ...] = (
    Channel("t_air_c", "degC", "air temperature"),
    Channel("t_mass_c", "degC", "thermal-mass node temperature"),
    Channel("w_kg_kg", "kg/kg", "humidity ratio (kg vapour per kg dry air)"),
    Channel("co2_ppm", "umol/mol", "CO2 mole fraction"),
    Channel("sub_water_m3", "m3", "water held in the substrate"),
    Channel("sub_salt_ds_m_m3", "dS/m*m3", "salt content as EC times water volume"),
    Channel("t_leaf_c", "degC", "canopy temperature (diagnostic, quasi-steady)"),
    Channel("t_cover_c", "degC", "greenhouse cover temperature (zones with cover_area_m2 > 0; "
            "others: equal to the air temperature, no heat capacity)"),
)
STATE_NAMES: tuple[str, ...] = tuple(c.name for c in STATE)

#: Flow accumulators per zone (time integrals over the run). Heat flows are signed "into the
#: node" (air, mass or canopy); removals of water and CO2 are positive amounts removed.
FLOWS: tuple[Channel, ...] = (
    # air sensible heat [J], into the air node
    Channel("q_heating_j", "J", "heating delivered to the air"),
    Channel("q_cooling_sensible_j", "J", "coil sensible heat (negative)"),
    Channel("q_dehum_j", "J", "dehumidifier heat: latent released + compressor power"),
    Channel("q_humidifier_j", "J", "adiabatic humidifier evaporative cooling (negative)"),
    Channel("q_lights_air_j", "J", "light power not absorbed by the canopy"),
    Channel("q_fans_air_j", "J", "HVAC indoor fan and circulation fan power dissipated in the air"),
    Channel("q_canopy_sensible_j", "J", "sensible heat from the canopy"),
    Channel("q_vent_j", "J", "ventilation (vents + fans) sensible exchange"),
    Channel("q_infiltration_j", "J", "infiltration sensible exchange"),
    Channel("q_envelope_j", "J", "conduction through the envelope (UA)"),
    Channel("q_partition_j", "J", "conduction from adjacent zones"),
    Channel("q_mass_to_air_j", "J", "convection from the thermal-mass node"),
    Channel("q_surface_condensation_j", "J", "latent heat released by supersaturation condensing"),
    # thermal-mass node [J]
    Channel("q_solar_mass_j", "J", "transmitted solar absorbed by the mass node"),
    Channel("q_ground_j", "J", "conduction from the ground into the mass node"),
    # canopy [J]
    Channel("q_canopy_rad_lights_j", "J", "LED radiation absorbed by the canopy"),
    Channel("q_canopy_rad_solar_j", "J", "solar radiation absorbed by the canopy"),
    Channel("q_canopy_latent_j", "J", "latent heat of transpiration (lambda E)"),
    # totals, information
    Channel("q_solar_in_j", "J", "transmitted solar entering the zone"),
    Channel("q_cooling_latent_j", "J", "coil latent heat removed"),
    Channel("q_cooling_total_j", "J", "coil total heat removed"),
    # electric and fuel [J]
    Channel("el_heating_j", "J", "electric energy of heat pump / resistance heating"),
    Channel("fuel_heating_j", "J", "fuel energy of boiler heating"),
    Channel("el_cooling_j", "J", "electric energy of cooling"),
    Channel("el_dehum_j", "J", "electric energy of dehumidifiers"),
    Channel("el_humidifier_j", "J", "electric energy of humidifiers"),
    Channel("el_lights_j", "J", "electric energy of lights"),
    Channel("el_fans_j", "J", "electric energy of exhaust/economiser, HVAC indoor and circulation fans"),
    Channel("el_pump_j", "J", "electric energy of irrigation pumps"),
    # water [kg]
    Channel("m_transpiration_kg", "kg", "water transpired (substrate -> air)"),
    Channel("m_humidifier_kg", "kg", "water added by humidifiers"),
    Channel("m_condensate_kg", "kg", "water condensed on cooling coils (removed)"),
    Channel("m_dehum_kg", "kg", "water removed by dehumidifiers"),
    Channel("m_surface_condensate_kg", "kg", "vapour above saturation condensed on surfaces"),
    Channel("m_vent_vapour_kg", "kg", "net vapour brought in by ventilation (negative: out)"),
    Channel("m_inf_vapour_kg", "kg", "net vapour brought in by infiltration"),
    Channel("m_irrigation_kg", "kg", "irrigation water applied"),
    Channel("m_drain_kg", "kg", "drain water leaving the substrate"),
    # salt [dS/m * m3]
    Channel("s_irrigation", "dS/m*m3", "salt applied with irrigation"),
    Channel("s_drain", "dS/m*m3", "salt leaving with drain water"),
    # CO2 [kg]
    Channel("c_injected_kg", "kg", "CO2 injected"),
    Channel("c_uptake_gross_kg", "kg", "gross canopy photosynthesis uptake"),
    Channel("c_respiration_kg", "kg", "crop respiration release"),
    Channel("c_vent_kg", "kg", "net CO2 brought in by ventilation"),
    Channel("c_inf_kg", "kg", "net CO2 brought in by infiltration"),
    # time
    Channel("sim_s", "s", "simulated time"),
    # operating-envelope flags: time during which a commanded unit was held at its envelope
    Channel("heat_limited_s", "s", "heating commanded but limited by its maximum supply "
            "temperature (output <= rated / rise * (T_supply,max - T_air))"),
    Channel("cool_limited_s", "s", "coil sensible cooling commanded but limited by the coil "
            "apparatus dew point (supply air cannot be colder than T_ADP)"),
    Channel("light_derated_s", "s", "LEDs commanded but thermally derated (air above "
            "light_t_max_c, driver thermal foldback)"),
    Channel("dehum_cutout_s", "s", "dehumidifier commanded but derated or cut out (air above "
            "dh_t_max_c, high-pressure cut-out)"),
    Channel("above_boiling_s", "s", "air at or above its boiling point at the zone pressure "
            "(e_s >= p: no saturation, no surface condensation)"),
    # greenhouse cover node [J] (0 in zones without a cover node); into the node named
    Channel("q_cover_to_air_j", "J", "convection cover -> air (into the air node)"),
    Channel("q_cover_outside_j", "J", "convection outside air -> cover (into the cover)"),
    Channel("q_cover_sky_j", "J", "far-infrared sky -> cover (into the cover; negative)"),
    Channel("q_cover_fir_mass_j", "J", "far-infrared floor/mass node -> cover (into the cover, "
            "out of the mass node)"),
    Channel("q_cover_fir_canopy_j", "J", "far-infrared canopy -> cover (into the cover, out of "
            "the canopy's net radiation)"),
    Channel("q_cover_condensation_j", "J", "latent heat released on the cover by condensation "
            "(into the cover)"),
    Channel("m_cover_condensate_kg", "kg", "vapour condensed on the cover (removed from the air)"),
)
FLOW_NAMES: tuple[str, ...] = tuple(c.name for c in FLOWS)

#: Recorded columns per zone and sample (instantaneous values at the end of each recorded step;
#: ``e_*_kwh`` and ``water_use_l`` are cumulative since the start of the run).
OUTPUTS: tuple[Channel, ...] = (
    Channel("t_air_c", "degC", "air temperature"),
    Channel("t_mass_c", "degC", "thermal-mass temperature"),
    Channel("t_leaf_c", "degC", "canopy temperature"),
    Channel("rh_pct", "%", "relative humidity (excess over 100 % condenses within one step)"),
    Channel("w_kg_kg", "kg/kg", "humidity ratio"),
    Channel("vpd_air_kpa", "kPa", "air VPD (paper eq. 2)"),
    Channel("vpd_leaf_kpa", "kPa", "leaf VPD (paper eq. 3)"),
    Channel("co2_ppm", "umol/mol", "CO2 mole fraction"),
    Channel("ppfd_umol_m2_s", "umol/(m2 s)", "PPFD at the canopy top (LED + sun)"),
    Channel("vwc_m3_m3", "m3/m3", "substrate volumetric water content"),
    Channel("ec_ds_m", "dS/m", "substrate EC"),
    Channel("transp_g_m2_h", "g/(m2 h)", "transpiration per m2 of crop"),
    Channel("ach_per_h", "1/h", "air changes per hour (vents + fans + infiltration)"),
    Channel("e_heating_kwh", "kWh", "heating electric + fuel energy, cumulative"),
    Channel("e_cooling_kwh", "kWh", "cooling electric energy, cumulative"),
    Channel("e_dehum_kwh", "kWh", "dehumidifier electric energy, cumulative"),
    Channel("e_humidifier_kwh", "kWh", "humidifier electric energy, cumulative"),
    Channel("e_lights_kwh", "kWh", "lighting electric energy, cumulative"),
    Channel("e_fans_kwh", "kWh", "fan electric energy, cumulative"),
    Channel("e_pump_kwh", "kWh", "irrigation pump electric energy, cumulative"),
    Channel("e_hvac_kwh", "kWh", "heating + cooling + dehum + humidifier + fans, cumulative"),
    Channel("water_use_l", "L", "irrigation + humidifier - recovered condensate, cumulative"),
)
OUTPUT_NAMES: tuple[str, ...] = tuple(c.name for c in OUTPUTS)
