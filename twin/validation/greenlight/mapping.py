"""GreenLight's default greenhouse (Katzin 2021, a 4 ha Venlo glasshouse) as a Canopy facility spec.

GreenLight's greenhouse is the Vanthoor (2011) chapter-8 model with the Katzin (2021) extension
(``models/katzin_2021/definition/extension_greenhouse_katzin_2021_vanthoor_2011.json`` in the package;
Katzin, Marcelis & van Mourik 2021, Applied Energy 281:116019, appendix). :data:`GREENLIGHT` lists the
parameters used here with GreenLight's values and units; :data:`MAPPING` says how each Canopy spec
field is obtained (the table in ``docs/validation.md`` is generated from it by :func:`mapping_table`).
Canopy fields with no GreenLight counterpart keep Canopy's own value and say so. Nothing is fitted.

Units: GreenLight expresses fluxes per m2 of floor; Canopy's spec is per zone, so per-m2 values are
multiplied by ``aFlr``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from twin.validation.greenlight.weather import Case

__all__ = ["GREENLIGHT", "MAPPING", "MapRow", "facility_dict", "greenlight_facility", "mapping_table", "ZONE_ID"]

ZONE_ID = "greenhouse"

#: GreenLight parameters (name: (value, unit, meaning)). "V" = Vanthoor 2011 ch. 8 json,
#: "K" = Katzin 2021 extension json (overrides V); both in GreenLight 2.0.5.
GREENLIGHT: dict[str, tuple[float, str, str]] = {
    "aFlr": (4e4, "m2", "floor area (K)"),
    "aCov": (4.84e4, "m2", "cover area incl. side walls (K)"),
    "hAir": (6.3, "m", "height of the main compartment (K)"),
    "hGh": (6.9, "m", "mean greenhouse height (K)"),
    "psi": (22.0, "deg", "mean cover slope (K)"),
    "tauRfPar": (0.85, "-", "PAR transmission of the glass (V)"),
    "tauRfNir": (0.85, "-", "NIR transmission of the glass (V)"),
    "aRoof": (4676.0, "m2", "maximum roof vent area (K)"),
    "hVent": (1.3, "m", "vertical dimension of a vent opening (K)"),
    "cDgh": (0.75, "-", "vent discharge coefficient (V)"),
    "cWgh": (0.09, "-", "vent global wind pressure coefficient (V)"),
    "cLeakage": (1e-4, "m3 m-2 s-1 per m/s", "leakage: fLeakage = cLeakage * max(wind, 0.25) (V)"),
    "tauThScrPar": (0.6, "-", "PAR transmission of the thermal screen (V)"),
    "pBoil": (1.2e7, "W", "boiler capacity (K)"),
    "lPipe": (1.25, "m m-2", "pipe-rail length per floor area (K)"),
    "phiPipeE": (0.051, "m", "pipe outer diameter (V)"),
    "thetaLampMax": (200.0 / 3.0, "W m-2", "lamp electric input per floor area (K)"),
    "etaLampPar": (0.55, "-", "lamp PAR output / electric input (K)"),
    "etaLampNir": (0.02, "-", "lamp NIR output / electric input (K)"),
    "zetaLampPar": (5.4, "umol J-1", "photons per J of lamp PAR (K)"),
    "lampTimeOff": (18.0, "h", "lamps allowed 00:00-18:00 (K)"),
    "phiExtCo2": (2.056e5, "mg s-1", "CO2 dosing capacity (K)"),
    "rSMin": (82.0, "s m-1", "minimum stomatal resistance (V)"),
    "k1Par": (0.7, "-", "PAR extinction coefficient of the canopy (V)"),
    "hFlr": (0.02, "m", "floor layer thickness (V)"),
    "rhoFlr": (2300.0, "kg m-3", "floor density (V)"),
    "cPFlr": (880.0, "J kg-1 K-1", "floor specific heat (V)"),
    "rhoCpSo": (1.73e6, "J m-3 K-1", "soil volumetric heat capacity (V)"),
    "lambdaSo": (0.85, "W m-1 K-1", "soil conductivity (V)"),
    "cHecFlrAir": (1.7, "W m-2 K-4/3", "floor-air convection 1.7 |dT|^(1/3) (V, floor warmer than air)"),
}


def _g(name: str) -> float:
    return GREENLIGHT[name][0]


A = _g("aFlr")
SIDE = math.sqrt(A)  # 200 m x 200 m footprint
#: daily penetration depth of the soil, sqrt(2 lambda / (rhoCp omega_day)) [m] (Carslaw & Jaeger)
SOIL_DEPTH_DAY = math.sqrt(2 * _g("lambdaSo") / (_g("rhoCpSo") * 2 * math.pi / 86400.0))
MASS_J_K_M2 = _g("hFlr") * _g("rhoFlr") * _g("cPFlr") + SOIL_DEPTH_DAY * _g("rhoCpSo")
LAMP_W = _g("thetaLampMax") * A
N_LAMPS = 2000
LAMP_ENTRIES = 4
N_VENTS = 400
N_CO2 = 4
N_BOILERS = 3


@dataclass(frozen=True)
class MapRow:
    field: str
    value: object
    unit: str
    greenlight: str
    how: str


MAPPING: tuple[MapRow, ...] = (
    MapRow("zones[0].floor_area_m2", A, "m2", "aFlr = 4e4 m2", "equal"),
    MapRow("zones[0].geometry.length_m, width_m", SIDE, "m", "aFlr", "square footprint sqrt(aFlr) (GreenLight has no plan shape)"),
    MapRow("zones[0].geometry.height_m", _g("hAir"), "m", "hAir = 6.3 m", "equal (air below the screen)"),
    MapRow("zones[0].volume_m3", A * _g("hGh"), "m3", "aFlr * hGh (hGh = 6.9 m)", "whole air volume incl. the top compartment"),
    MapRow("zones[0].envelope.glazing_area_m2", _g("aCov"), "m2", "aCov = 4.84e4 m2", "equal"),
    MapRow("zones[0].envelope.glazing_u_w_m2k", 6.0, "W/(m2 K)", "(none: cover is a node with convection cHecIn/cHecOut + FIR to the sky)",
           "Canopy's single-glass value (ASABE EP406.4 ~6.2), read by the steady design-load sizing only: the kernel makes the glazed area a "
           "cover node with GreenLight's cHecIn = 1.86, cHecOut = 2.8 + 1.2 wind, epsCov 0.85, hRf rhoRf cPRf "
           "(twin.physics.params cover_*)"),
    MapRow("zones[0].envelope.glazing_transmissivity", _g("tauRfPar"), "-", "tauRfPar = tauRfNir = 0.85", "equal (glass only; lamps shade aLamp = 2 %)"),
    MapRow("zones[0].envelope.ground_u_w_m2k", round(_g("lambdaSo") / 2.0, 3), "W/(m2 K)", "lambdaSo = 0.85 W/(m K), tSoOut at 2 m",
           "lambdaSo / 2 m (Canopy's ground temperature is its PARAM_SPECS default, not tSoOut)"),
    MapRow("zones[0].thermal_mass.heat_capacity_j_k", MASS_J_K_M2 * A, "J/K", "floor hFlr rhoFlr cPFlr + soil rhoCpSo",
           f"floor 0.02 m + soil to the daily penetration depth {SOIL_DEPTH_DAY:.3f} m, times aFlr"),
    MapRow("zones[0].thermal_mass.ua_air_w_k", 2.5 * A, "W/K", "hecFlrAir = 1.7 |dT|^(1/3)", "1.7 x (3 K)^(1/3) = 2.5 W/(m2 K) times aFlr"),
    MapRow("zones[0].infiltration.ach_per_h", round(0.25 * _g("cLeakage") * 3600 / _g("hGh"), 4), "1/h", "fLeakage at wind < 0.25 m/s",
           "0.25 cLeakage * 3600 / hGh"),
    MapRow("zones[0].infiltration.wind_coefficient_per_h_m_s", round(_g("cLeakage") * 3600 / _g("hGh"), 4), "1/(h m/s)", "cLeakage = 1e-4",
           "cLeakage * 3600 / hGh"),
    MapRow("equipment vents: count x area_m2", _g("aRoof"), "m2", "aRoof = 4676 m2", "400 x 11.69 m2 (a spec entry holds at most 500 units)"),
    MapRow("equipment vents: discharge_coefficient", _g("cDgh"), "-", "cDgh = 0.75", "equal"),
    MapRow("equipment vents: wind_coefficient", _g("cWgh"), "-", "cWgh = 0.09", "equal"),
    MapRow("equipment screen-thermal: par_transmissivity", _g("tauThScrPar"), "-", "tauThScrPar = 0.6", "equal"),
    MapRow("equipment screen-thermal: energy_saving_fraction", 0.45, "-", "(none: screen is a node with FIR and air exchange kThScr)",
           "Canopy's template value"),
    MapRow("equipment boiler: count x capacity_w", _g("pBoil"), "W", "pBoil = 1.2e7 W", "3 x 4 MW (a spec unit holds at most 5 MW)"),
    MapRow("equipment boiler: efficiency", 1.0, "-", "(GreenLight reports heat to the pipes, hBoilPipe)",
           "1.0, so Canopy's heating energy is heat delivered, as GreenLight's"),
    MapRow("equipment boiler: pipe_length_m (total)", _g("lPipe") * A, "m", "lPipe = 1.25 m/m2", "lPipe * aFlr"),
    MapRow("equipment boiler: pipe_diameter_m", _g("phiPipeE"), "m", "phiPipeE = 0.051 m", "equal"),
    MapRow("equipment lamps: count x power_w", LAMP_W, "W", "thetaLampMax = 66.7 W/m2", f"{N_LAMPS} x {LAMP_W / N_LAMPS:.1f} W = thetaLampMax * aFlr (4 entries of 500: at most 500 units of at most 2 kW an entry)"),
    MapRow("equipment lamps: efficacy_umol_j", round(_g("etaLampPar") * _g("zetaLampPar"), 3), "umol/J", "etaLampPar * zetaLampPar", "0.55 x 5.4 (LED)"),
    MapRow("equipment lamps: convective_fraction", round(1 - _g("etaLampPar") - _g("etaLampNir"), 3), "-", "1 - etaLampPar - etaLampNir",
           "the lamp input not radiated as PAR/NIR (GreenLight splits it into convection and FIR); not used by Canopy's kernel"),
    MapRow("equipment lamps: photoperiod_h", _g("lampTimeOff"), "h", "lampTimeOn = 0, lampTimeOff = 18", "equal"),
    MapRow("equipment co2: max_rate_kg_h", _g("phiExtCo2") * 3.6e-3, "kg/h", "phiExtCo2 = 2.056e5 mg/s", "x 3600 s/h x 1e-6 kg/mg; 4 x 185 kg/h (at most 200 kg/h a unit)"),
    MapRow("zones[0].crop.r_s_min_s_m", _g("rSMin"), "s/m", "rSMin = 82 s/m", "equal"),
    MapRow("zones[0].crop.extinction_coefficient", _g("k1Par"), "-", "k1Par = 0.7", "equal"),
    MapRow("zones[0].crop.lai_points", "GreenLight's mean lai", "m2/m2", "lai = cLeaf * sla (crop state)",
           "held at GreenLight's mean LAI over the compared days (Canopy's FacilityEnv reads the LAI curve once, at the start)"),
    MapRow("zones[0].crop.planted_fraction", 1.0, "-", "(fluxes per m2 floor)", "1"),
)


def facility_dict(case: Case, *, lai_points: list[tuple[float, float]] | None = None) -> dict:
    """The spec (TOML-shaped dict) of GreenLight's default greenhouse at the case's site: one zone
    ``greenhouse`` of 4 ha. ``lai_points``: (day since start, LAI), default GreenLight's initial LAI
    0.116 (cLeaf 4368 mg/m2 x sla 2.66e-5 m2/mg) held."""
    lai = lai_points or [(0.0, 0.116), (400.0, 0.116)]
    return {
        "id": "greenlight-venlo-4ha",
        "name": "GreenLight default greenhouse (Katzin 2021): 4 ha Venlo glasshouse, LED top lights",
        "kind": "greenhouse",
        "climate_zone": case.climate_zone,
        "location": {"latitude_deg": case.latitude_deg, "longitude_deg": case.longitude_deg,
                     "elevation_m": case.elevation_m, "time_zone": case.time_zone},
        "tariff": {"name": "flat (validation only)", "source": "not used by the comparison",
                   "periods": [{"name": "flat", "price_usd_kwh": 0.1, "start_hour": 0, "end_hour": 24, "days": "all"}]},
        "zones": [{
            "id": ZONE_ID, "name": "GreenLight 4 ha", "kind": "greenhouse",
            "floor_area_m2": A, "volume_m3": A * _g("hGh"),
            "geometry": {"length_m": SIDE, "width_m": SIDE, "height_m": _g("hAir"), "tiers": 1, "benches": 20},
            "envelope": {"glazing_area_m2": _g("aCov"), "glazing_u_w_m2k": 6.0, "glazing_transmissivity": _g("tauRfPar"),
                         "ground_u_w_m2k": round(_g("lambdaSo") / 2.0, 3)},
            "thermal_mass": {"heat_capacity_j_k": MASS_J_K_M2 * A, "ua_air_w_k": 2.5 * A},
            "infiltration": {"ach_per_h": round(0.25 * _g("cLeakage") * 3600 / _g("hGh"), 4),
                             "wind_coefficient_per_h_m_s": round(_g("cLeakage") * 3600 / _g("hGh"), 4)},
            "crop": {"species": "tomato", "cycle_days": 400, "lai_points": [list(p) for p in lai], "day_at_start": 0.0,
                     "planted_fraction": 1.0, "canopy_height_m": 2.0, "leaf_width_m": 0.05,
                     "r_s_min_s_m": _g("rSMin"), "extinction_coefficient": _g("k1Par"),
                     "source": "GreenLight (Vanthoor 2011 / Katzin 2021) crop parameters; LAI from GreenLight's crop state"},
            "equipment": [
                {"template": "roof-vent-venlo", "id": "vents", "count": N_VENTS, "area_m2": _g("aRoof") / N_VENTS, "discharge_coefficient": _g("cDgh"),
                 "wind_coefficient": _g("cWgh")},
                {"template": "screen-thermal", "id": "screen-thermal", "par_transmissivity": _g("tauThScrPar")},
                {"template": "boiler-pipe-rail", "id": "boiler", "count": N_BOILERS, "capacity_w": _g("pBoil") / N_BOILERS,
                 "efficiency": 1.0, "pipe_length_m": _g("lPipe") * A / N_BOILERS, "pipe_diameter_m": _g("phiPipeE"),
                 "max_water_c": 95.0},
                *({"template": "led-interlight-greenhouse", "id": f"lamps-{i + 1}", "count": N_LAMPS // LAMP_ENTRIES,
                   "power_w": LAMP_W / N_LAMPS, "efficacy_umol_j": round(_g("etaLampPar") * _g("zetaLampPar"), 3),
                   "convective_fraction": round(1 - _g("etaLampPar") - _g("etaLampNir"), 3),
                   "photoperiod_h": _g("lampTimeOff")} for i in range(LAMP_ENTRIES)),
                {"template": "co2-tank", "id": "co2", "count": N_CO2, "max_rate_kg_h": _g("phiExtCo2") * 3.6e-3 / N_CO2},
                {"template": "irrigation-drip", "id": "irr", "valves": 40, "flow_l_min_per_valve": 60.0},
            ],
        }],
    }


def greenlight_facility(case: Case, *, lai_points: list[tuple[float, float]] | None = None):
    """:func:`facility_dict` validated (:func:`twin.spec.load.facility_from_dict`)."""
    from twin.spec.load import facility_from_dict

    return facility_from_dict(facility_dict(case, lai_points=lai_points), source="greenlight mapping")


def mapping_table() -> str:
    """:data:`MAPPING` as a markdown table."""
    def fmt(v):
        return f"{v:.6g}" if isinstance(v, float) else str(v)
    lines = ["| Canopy field | value | unit | GreenLight | how |", "| --- | --- | --- | --- | --- |"]
    lines += [f"| `{r.field}` | {fmt(r.value)} | {r.unit} | {r.greenlight} | {r.how} |" for r in MAPPING]
    return "\n".join(lines)
