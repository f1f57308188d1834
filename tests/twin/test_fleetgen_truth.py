"""Truth mapping of the simulated fleet: twin state -> Table I point values.

References are hand computations: unit conversions (m³/m³ -> %, m³/s -> L/min, kWh -> J),
power from energy increments, the fan-law pressure of the documented constants, and the
circuit assignment rule of the docstring worked by hand.
"""

from __future__ import annotations

import numpy as np
import pytest

from twin.errors import DomainError
from twin.sensors.truth import (
    DP_BASE_PA,
    DP_FAN_PA,
    SUPPLY_PH,
    ct_circuits,
    hold,
    physics_truth,
    power_classes_present,
    zone_truth,
)
from twin.physics import ACTION_NAMES
from twin.spec.sensors import TABLE_I, SensorCounts, sensor_points

A = {n: i for i, n in enumerate(ACTION_NAMES)}
ENERGY = ("e_heating_kwh", "e_cooling_kwh", "e_dehum_kwh", "e_humidifier_kwh", "e_lights_kwh",
          "e_fans_kwh", "e_pump_kwh")


def _res(m: int = 3, nz: int = 2) -> dict:
    t = 1000.0 + 10.0 * (np.arange(m) + 1)
    res = {"time_s": t}
    base = np.ones((m, nz))
    res.update(t_air_c=24.0 * base, rh_pct=65.0 * base, co2_ppm=900.0 * base, ppfd_umol_m2_s=500.0 * base,
               vwc_m3_m3=0.5 * base, ec_ds_m=3.0 * base, t_mass_c=21.0 * base, t_leaf_c=23.0 * base)
    for k in ENERGY:
        res[k] = np.zeros((m, nz))
    # lights of zone 0: 0.01, 0.02, 0.04 kWh cumulative -> 3600, 3600, 7200 W over 10 s steps
    res["e_lights_kwh"][:, 0] = [0.01, 0.02, 0.04]
    res["e_cooling_kwh"][:, 1] = [0.005, 0.010, 0.015]  # 1800 W
    return res


def _params(nz: int = 2) -> dict:
    one = np.ones(nz)
    return {"irr_ec_ds_m": 2.5 * one, "irr_flow_m3_s": 2.0e-4 * one}


def test_table_i_units_match_the_mapping_conversions():
    # the conversions below assume these Table I units
    assert TABLE_I["vwc"].unit == "%"
    assert TABLE_I["sub_ec"].unit == "mS/cm" and TABLE_I["sol_ec"].unit == "mS/cm"
    assert TABLE_I["flow"].unit == "L/min" and TABLE_I["power"].unit == "W" and TABLE_I["dp"].unit == "Pa"


def test_physics_truth_hand_computed_values():
    res = _res()
    acts = np.zeros((3, 2, 10))
    acts[:, 0, A["irrigation_frac"]] = 0.5
    acts[:, 1, A["fan_frac"]] = 1.0
    acts[:, 0, A["fan_frac"]] = 0.5
    door = np.zeros((3, 2), dtype=bool)
    door[2, 1] = True
    cop = {"cooling": np.array([[1.0, 1.0], [1.0, 0.5], [1.0, 1.0]])}
    tr = physics_truth(res, t_prev_s=1000.0, actions=acts, params=_params(), door_open=door, cop_multiplier=cop)
    assert np.allclose(tr["vwc"], 50.0)  # 0.5 m3/m3 = 50 % by volume
    assert np.allclose(tr["sub_ec"], 3.0) and np.allclose(tr["sol_ec_drain"], 3.0)  # dS/m = mS/cm
    assert np.allclose(tr["sol_ec_supply"], 2.5)
    assert np.allclose(tr["sol_ph"], SUPPLY_PH)
    assert np.allclose(tr["air_t"], 24.0) and np.allclose(tr["sub_t"], 21.0) and np.allclose(tr["leaf_t"], 23.0)
    # 0.5 x 2e-4 m3/s = 1e-4 m3/s = 0.1 L/s = 6 L/min
    assert np.allclose(tr["flow"][:, 0], 6.0) and np.allclose(tr["flow"][:, 1], 0.0)
    assert tr["dp"][0, 0] == pytest.approx(DP_BASE_PA - DP_FAN_PA * 0.25)
    assert tr["dp"][0, 1] == pytest.approx(DP_BASE_PA - DP_FAN_PA)
    assert tr["dp"][2, 1] == 0.0  # door open equalises
    assert np.allclose(tr["p_lights_w"][:, 0], [3600.0, 3600.0, 7200.0])
    # 0.005 kWh per 10 s = 1800 W; COP halved doubles the electric power in the second sample
    assert np.allclose(tr["p_cooling_w"][:, 1], [1800.0, 3600.0, 1800.0])
    assert np.allclose(tr["p_heating_w"], 0.0)


def test_physics_truth_checks_shapes():
    with pytest.raises(DomainError, match="actions: expected shape"):
        physics_truth(_res(), t_prev_s=1000.0, actions=np.zeros((2, 2, 10)), params=_params())
    with pytest.raises(DomainError, match="increasing"):
        physics_truth(_res(), t_prev_s=2000.0, actions=np.zeros((3, 2, 10)), params=_params())


def test_ct_circuits_by_hand():
    assert ct_circuits(4, ["lights", "cooling", "fans"]) == [
        {"lights": 0.5}, {"cooling": 1.0}, {"fans": 1.0}, {"lights": 0.5}]
    assert ct_circuits(2, ["lights", "cooling", "fans"]) == [{"lights": 1.0}, {"cooling": 1.0, "fans": 1.0}]
    assert ct_circuits(3, []) == [{}, {}, {}]
    assert ct_circuits(0, ["lights"]) == []
    circ = ct_circuits(13, ["lights", "cooling", "heating", "dehum", "humidifier", "fans", "pump"])
    for cls in ("lights", "cooling", "pump"):
        assert sum(c.get(cls, 0.0) for c in circ) == pytest.approx(1.0)


def test_power_classes_present_excludes_boiler_heating():
    keys = ["light_power_w", "cool_cap_w", "heat_cap_w", "heat_kind", "dh_cap_kg_s", "hum_cap_kg_s",
            "fan_power_w", "hvac_fan_power_w", "circ_fan_power_w", "irr_pump_power_w", "irr_flow_m3_s"]
    p = {k: np.zeros(2) for k in keys}
    p["heat_cap_w"][:] = 1e4
    p["heat_kind"][:] = [0.0, 1.0]  # heat pump, boiler
    p["light_power_w"][:] = 1e4
    assert power_classes_present(p, 0) == ["lights", "heating"]
    assert power_classes_present(p, 1) == ["lights"]


def test_zone_truth_expands_onto_points_and_circuits():
    pts = sensor_points(SensorCounts(air_t=2, air_rh=2, power=4, sol_ec=2, sol_ph=2))
    res = _res()
    tr = physics_truth(res, t_prev_s=1000.0, actions=np.zeros((3, 2, 10)), params=_params())
    circ = ct_circuits(4, ["lights", "cooling"])  # lights, cooling, lights, cooling
    v = zone_truth(pts, tr, zone=0, circuits=circ)
    col = {p.point: i for i, p in enumerate(pts)}
    assert v.shape == (3, len(pts))
    assert np.allclose(v[:, col["air_t_1"]], 24.0) and np.allclose(v[:, col["air_t_2"]], 24.0)
    assert np.allclose(v[:, col["sol_ec_1"]], 2.5) and np.allclose(v[:, col["sol_ec_2"]], 3.0)
    assert np.allclose(v[:, col["power_1"]], [1800.0, 1800.0, 3600.0])  # half the lights
    assert np.allclose(v[:, col["power_2"]], 0.0)  # zone 0 has no cooling energy
    with pytest.raises(DomainError, match="circuits"):
        zone_truth(pts, tr, zone=0, circuits=circ[:3])


def test_hold_is_a_zero_order_hold():
    st = np.array([10.0, 20.0, 30.0])
    vals = np.array([[1.0], [2.0], [3.0]])
    out = hold(st, vals, t_s=np.array([10.0, 15.0, 19.0, 20.0, 29.0, 30.0, 31.0]))
    assert out[:, 0].tolist() == [1.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0]
    with pytest.raises(DomainError, match="before the first sample"):
        hold(st, vals, t_s=np.array([9.0]))
