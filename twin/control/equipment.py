"""Per-zone equipment facts of a facility, as arrays over zones, for the zone policies.

Which actuators each zone has (heating, cooling, dehumidifier, humidifier, economiser, roof
vents, screens), their rated efficiencies, and the conductances the energy coefficients of the
VPD decomposition need (:func:`twin.control.decomposition.energy_coefficients`). Read from the
facility spec through the physics adapter (:func:`twin.physics.facility.params_from_facility`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from twin.psychro import saturation_vapour_pressure_kpa

__all__ = ["ZoneEquipment"]

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class ZoneEquipment:
    """Per-zone equipment facts the policies need (arrays over zones), from the facility spec."""

    has_heat: BoolArray
    has_cool: BoolArray
    has_dehum: BoolArray
    has_hum: BoolArray
    has_econ: BoolArray
    has_vent: BoolArray
    has_screen: BoolArray
    econ_high_limit_c: Array
    cop_cool: Array
    heat_fuel: BoolArray
    eff_heat: Array
    dehum_j_per_kg: Array
    hum_j_per_kg: Array
    g_thermal_w_k: Array
    m_rh_kg_s_per_pct: Array

    @classmethod
    def from_facility(cls, facility, zone_ids: list[str]) -> "ZoneEquipment":
        """Read capacities, COPs and conductances (see
        :func:`twin.control.decomposition.energy_coefficients`)."""
        from twin.physics.facility import params_from_facility

        fp = params_from_facility(facility)
        order = [fp.zone_ids.index(z) for z in zone_ids]
        p = fp.params
        n = len(zone_ids)
        vals: dict[str, list] = {k: [] for k in cls.__dataclass_fields__}
        for j, zid in enumerate(zone_ids):
            z = facility.zone(zid)
            i = order[j]
            qc = qh = cop_c = eff_h = 0.0
            fuel = False
            dh_kg = dh_w = hm_kg = hm_w = 0.0
            econ = vent = screen = False
            hl = math.inf
            for e in z.equipment:
                if e.type in ("heat_pump", "rooftop_unit", "split", "chilled_water"):
                    c = e.count * e.rated_cooling_capacity_w
                    qc += c
                    cop_c += c * e.rated_cooling_cop
                    h = e.count * e.rated_heating_capacity_w
                    if h > 0:
                        qh += h
                        eff_h += h * e.rated_heating_cop
                        fuel = fuel or e.heating_source in ("gas_furnace", "hot_water")
                elif e.type == "boiler_pipe_heating":
                    qh += e.count * e.capacity_w
                    eff_h += e.count * e.capacity_w * e.efficiency
                    fuel = True
                elif e.type == "dehumidifier":
                    dh_kg += e.count * e.capacity_l_day / 86400.0
                    dh_w += e.count * e.power_w
                elif e.type == "humidifier":
                    hm_kg += e.count * e.capacity_kg_h / 3600.0
                    hm_w += e.count * e.power_w
                elif e.type == "economiser":
                    econ = True
                    hl = min(hl, e.high_limit_c)
                elif e.type == "fan" and e.kind != "circulation":
                    econ = True
                elif e.type == "roof_vent":
                    # natural ventilation is the greenhouse's outdoor-air (economiser) cooling:
                    # the cooling loop's first half opens the vents when outdoor air cools
                    # (ASHRAE Handbook HVAC Applications ch. 25, greenhouse ventilation)
                    vent = True
                    econ = True
                elif e.type == "screen":
                    screen = True
            vals["has_heat"].append(qh > 0)
            vals["has_cool"].append(qc > 0)
            vals["has_dehum"].append(dh_kg > 0)
            vals["has_hum"].append(hm_kg > 0)
            vals["has_econ"].append(econ)
            vals["has_vent"].append(vent)
            vals["has_screen"].append(screen)
            # a dry-bulb economiser's high limit (24 degC when its datasheet gives none); roof
            # vents alone have none: natural ventilation admits outdoor air whenever it is the
            # cooler (the differential t_out < t_air - 1 K test still applies)
            vals["econ_high_limit_c"].append(hl if math.isfinite(hl) else (math.inf if vent else 24.0))
            vals["cop_cool"].append(cop_c / qc if qc > 0 else 3.0)
            vals["heat_fuel"].append(fuel)
            vals["eff_heat"].append(eff_h / qh if qh > 0 else 1.0)
            vals["dehum_j_per_kg"].append(dh_w / dh_kg if dh_kg > 0 else math.nan)
            vals["hum_j_per_kg"].append(hm_w / hm_kg if hm_kg > 0 else math.nan)
            rho = float(p.p_atm_pa[i]) / (287.05 * 298.15)
            vol, ach = float(p.volume_m3[i]), float(p.ach_infiltration_per_h[i])
            inf_w_k = rho * 1006.0 * vol * ach / 3600.0
            vals["g_thermal_w_k"].append(float(p.ua_envelope_w_k[i]) + float(p.ua_ground_w_k[i])
                                         + inf_w_k)
            # vapour removal needed per %RH held lower [kg/s per %RH] at 25 degC: infiltration
            # exchange + the transpiration increase, Penman-Monteith without radiation term:
            # dE/dVPD = rho c_p / (lambda gamma (r_s + r_b)) per m2 leaf (Stanghellini 1987)
            es25 = saturation_vapour_pressure_kpa(25.0)
            w_per_kpa = 0.622 / (float(p.p_atm_pa[i]) / 1000.0)
            m_inf = rho * float(p.volume_m3[i]) * float(p.ach_infiltration_per_h[i]) / 3600.0 \
                * w_per_kpa * es25 / 100.0
            leaf = float(p.lai[i]) * float(p.crop_area_m2[i])
            r_sum = float(p.r_s_min_s_m[i]) + float(p.r_b_s_m[i])
            de_dvpd = 1.2 * 1006.0 / (2.45e6 * 0.066 * r_sum)
            vals["m_rh_kg_s_per_pct"].append(m_inf + leaf * de_dvpd * es25 / 100.0)
        conv = {k: np.array(v, dtype=bool if k.startswith("has_") or k == "heat_fuel" else float)
                for k, v in vals.items()}
        assert all(a.shape == (n,) for a in conv.values())
        return cls(**conv)

