"""True values of every Table I point from the twin's state.

The twin (:class:`twin.sim.env.FacilityEnv`) records its outputs every physics step (10 s).
:func:`physics_truth` turns those columns, the applied actions and the zone parameters into the
true value of each Table I *quantity* per zone, in the quantity's Table I unit
(:data:`twin.spec.sensors.TABLE_I`), vectorised over samples and zones; :func:`zone_truth`
expands them onto a zone's points (co-located sensors share a true value,
:func:`twin.sensors.measurement.true_vector`), and :func:`hold` holds the 10 s physics samples
for the 1 s telemetry samples (zero-order hold: the latest physics sample at or before each
telemetry time; the sensor noise is drawn anew every second, so readings still vary each second).

:func:`results_truth` is the one block step from recorded results to true values that the fleet
generator (:func:`twin.fleetgen.generate.simulate_facility`, the whole run at once) and the live
edge source (:class:`twin.edge.sources.TwinSource`, block by block) share: the samples recorded
since a given index, the actions in force during each (:func:`sample_periods`) and the
cumulative energy meters counted from the block's previous sample.

Mappings (twin output -> Table I quantity [Table I unit])
--------------------------------------------------------
``air_t``   ``t_air_c`` [°C], the well-mixed zone air node.
``air_rh``  ``rh_pct`` [%].
``co2``     ``co2_ppm`` [µmol/mol = ppm].
``ppfd``    ``ppfd_umol_m2_s`` at the canopy top (LED + sun) [µmol m⁻² s⁻¹].
``vwc``     ``100 × vwc_m3_m3``: Table I states VWC in % (volume percent) [%].
``sub_ec``  ``ec_ds_m``; 1 dS/m = 1 mS/cm [mS/cm].
``sub_t``   ``t_mass_c``: the substrate is part of the lumped thermal-mass node of the zone
            physics (structure, benches, substrate, slab; ``docs/physics.md``) [°C].
``leaf_t``  ``t_leaf_c``, the canopy temperature an IR thermometer sees [°C].
``sol_ec``  supply (in): ``irr_ec_ds_m``, the EC of the irrigation water the physics applies (the
            recipe's feed EC) [mS/cm]; drain (out): the substrate EC ``ec_ds_m``, because the
            drain leaves the slab at its pore-water EC (the kernel's salt balance removes salt
            with drain water at that EC), i.e. the supply EC concentrated by the substrate's
            EC ratio ``ec / irr_ec`` [mS/cm].
``sol_ph``  :data:`SUPPLY_PH` for supply and drain: the twin has no pH chemistry, so the true
            pH is the dosing target (a documented limitation) [pH].
``flow``    ``irrigation_frac × irr_flow_m3_s × 60 000``: the valve duty of the control period
            (after irrigation anomalies) times the rated flow, converted m³/s -> L/min [L/min].
``dp``      room-to-outdoor differential pressure of a fan-ventilated room:
            ``DP_BASE_PA - DP_FAN_PA × fan_frac²`` (fan affinity law: pressure ∝ speed²;
            ASHRAE Handbook HVAC Systems and Equipment 2020 ch. 21), and 0 while a door is open
            (the opening equalises the pressures) [Pa].
``power``   per-circuit electric power from the energy meters: the increments of the twin's
            cumulative ``e_*_kwh`` between two physics samples divided by the interval,
            ``P = ΔE × 3.6e6 / Δt`` [W], split over the zone's CT clamps by equipment class
            (:func:`ct_circuits`); fuel-fired (boiler) heating is not electric and is on no CT.
            A falling COP (equipment degradation with target ``cop``) multiplies the class's
            electric power by ``1 / cop_multiplier`` (same heat delivered, more electricity);
            the twin's own energy meters do not see it.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.errors import DomainError
from twin.physics import ACTION_NAMES
from twin.physics.layout import A_FAN, A_IRR
from twin.sensors.measurement import true_vector
from twin.spec.sensors import SensorPoint

__all__ = [
    "DP_BASE_PA", "DP_FAN_PA", "POWER_CLASSES", "SUPPLY_PH", "ct_circuits", "hold",
    "physics_truth", "power_classes_present", "results_truth", "sample_periods", "zone_circuits",
    "zone_truth",
]

SUPPLY_PH = 5.8
"""pH target of the nutrient solution [pH]; 5.5-6.5 is the usual hydroponic range (Resh,
*Hydroponic Food Production*, 7th ed., CRC Press 2013, ch. 2)."""
DP_BASE_PA = 2.5
"""Room-to-outdoor pressure with the exhaust fans off [Pa]: a slight positive pressure from the
HVAC make-up air, as kept in clean agricultural rooms (2.5-12.5 Pa, ASHRAE Handbook HVAC
Applications 2019 ch. 19 "Clean spaces"; we take the low end)."""
DP_FAN_PA = 15.0
"""Depressurisation at full exhaust-fan speed [Pa]: greenhouse/warehouse exhaust fans are rated at
10-25 Pa static pressure (ASABE EP406.4 §4; AMCA 210 fan tests); our mid value."""

#: Equipment classes metered by CT clamps, in the order circuits are assigned (largest typical
#: load first), with the twin's cumulative energy output of each [kWh].
POWER_CLASSES: tuple[tuple[str, str], ...] = (
    ("lights", "e_lights_kwh"), ("cooling", "e_cooling_kwh"), ("heating", "e_heating_kwh"),
    ("dehum", "e_dehum_kwh"), ("humidifier", "e_humidifier_kwh"), ("fans", "e_fans_kwh"),
    ("pump", "e_pump_kwh"),
)
_J_PER_KWH = 3.6e6


def power_classes_present(params: Mapping[str, ArrayLike], zone: int) -> list[str]:
    """Electric equipment classes a zone has, from its physics parameters (rated power or
    capacity > 0), in :data:`POWER_CLASSES` order; boiler heating (``heat_kind`` 1) is fuel."""
    def v(name: str) -> float:
        return float(np.asarray(params[name], dtype=float).reshape(-1)[zone])

    have = {
        "lights": v("light_power_w") > 0,
        "cooling": v("cool_cap_w") > 0,
        "heating": v("heat_cap_w") > 0 and int(round(v("heat_kind"))) != 1,
        "dehum": v("dh_cap_kg_s") > 0,
        "humidifier": v("hum_cap_kg_s") > 0,
        "fans": v("fan_power_w") + v("hvac_fan_power_w") + v("circ_fan_power_w") > 0,
        "pump": v("irr_pump_power_w") > 0 and v("irr_flow_m3_s") > 0,
    }
    return [c for c, _ in POWER_CLASSES if have[c]]


def ct_circuits(n_ct: int, classes: Sequence[str]) -> list[dict[str, float]]:
    """Which share of which equipment class each of ``n_ct`` CT clamps measures.

    With at least as many clamps as classes, clamp ``i`` takes class ``i``; the extra clamps go
    round-robin over the classes in order (the largest loads, e.g. LED lighting, are wired on
    several breakers) and a class on ``k`` clamps puts ``1/k`` of its power on each. With fewer
    clamps than classes, the last clamp measures a shared sub-panel with all remaining classes.
    With no electric class every clamp reads 0 W.

    Returns
    -------
    list of dict
        Per clamp, ``{class: share}`` with shares in (0, 1]; each class's shares sum to 1.
    """
    if n_ct < 0:
        raise DomainError(f"n_ct: expected >= 0, found {n_ct}")
    cls = list(classes)
    if not cls or n_ct == 0:
        return [{} for _ in range(n_ct)]
    if n_ct < len(cls):
        out: list[dict[str, float]] = [{c: 1.0} for c in cls[: n_ct - 1]]
        out.append({c: 1.0 for c in cls[n_ct - 1:]})
        return out
    owner = [cls[i % len(cls)] for i in range(n_ct)]
    count = {c: owner.count(c) for c in cls}
    return [{c: 1.0 / count[c]} for c in owner]


def zone_circuits(points: Mapping[str, Sequence[SensorPoint]], params: Mapping[str, ArrayLike],
                  zone_ids: Sequence[str]) -> dict[str, list[dict[str, float]]]:
    """:func:`ct_circuits` of every zone: its CT points (quantity ``power``) over its electric
    classes (:func:`power_classes_present`); zone ``i`` of ``zone_ids`` is column ``i`` of
    ``params``."""
    out = {}
    for i, z in enumerate(zone_ids):
        n_ct = sum(1 for p in points[z] if p.quantity == "power")
        out[z] = ct_circuits(n_ct, power_classes_present(params, i))
    return out


def physics_truth(
    res: Mapping[str, ArrayLike],
    *,
    t_prev_s: float,
    actions: ArrayLike,
    params: Mapping[str, ArrayLike],
    door_open: ArrayLike | None = None,
    cop_multiplier: Mapping[str, ArrayLike] | None = None,
) -> dict[str, NDArray[np.float64]]:
    """True value of each Table I quantity per physics sample and zone.

    Parameters
    ----------
    res : mapping
        :meth:`twin.sim.env.FacilityEnv.results` (or any slice of it): ``time_s`` (m,) [s] and
        outputs of shape (m, n_zones) in their units (``t_air_c`` [°C], ``vwc_m3_m3`` [m³/m³],
        cumulative ``e_*_kwh`` [kWh], ...).
    t_prev_s : float
        Time of the energy meters' reading before the first sample [s]: the episode start,
        where the cumulative energies in ``res`` are 0.
    actions : array, shape (m, n_zones, 10)
        Actions in force during each sample's interval (:data:`twin.physics.ACTION_NAMES`).
    params : mapping
        Zone parameters (:class:`twin.physics.ZoneParams` as a dict) with arrays (n_zones,).
    door_open : bool array, shape (m, n_zones), optional
    cop_multiplier : mapping of class -> array (m, n_zones), optional
        COP degradation per power class (1 = nominal) [-].

    Returns
    -------
    dict of str to float ndarray, shape (m, n_zones)
        Keys ``air_t``, ``air_rh``, ``co2``, ``ppfd``, ``vwc``, ``sub_ec``, ``sub_t``,
        ``leaf_t``, ``sol_ec_supply``, ``sol_ec_drain``, ``sol_ph``, ``flow``, ``dp``
        (Table I units) and ``p_<class>_w`` per :data:`POWER_CLASSES` [W].
    """
    t = np.asarray(res["time_s"], dtype=float)
    a = np.asarray(actions, dtype=float)
    m = t.size
    if a.ndim != 3 or a.shape[0] != m or a.shape[2] != len(ACTION_NAMES):
        raise DomainError(f"actions: expected shape ({m}, n_zones, {len(ACTION_NAMES)}), found {a.shape}")
    nz = a.shape[1]

    def col(name: str) -> NDArray[np.float64]:
        x = np.asarray(res[name], dtype=float)
        if x.shape != (m, nz):
            raise DomainError(f"res[{name!r}]: expected shape ({m}, {nz}), found {x.shape}")
        return x

    def par(name: str) -> NDArray[np.float64]:
        return np.broadcast_to(np.asarray(params[name], dtype=float).reshape(-1)[-nz:], (m, nz))

    ec = col("ec_ds_m")
    supply_ec = np.array(par("irr_ec_ds_m"))
    fan = a[:, :, A_FAN]
    dp = DP_BASE_PA - DP_FAN_PA * fan**2
    if door_open is not None:
        dp = np.where(np.asarray(door_open, dtype=bool), 0.0, dp)
    out = {
        "air_t": col("t_air_c"), "air_rh": col("rh_pct"), "co2": col("co2_ppm"),
        "ppfd": col("ppfd_umol_m2_s"), "vwc": 100.0 * col("vwc_m3_m3"), "sub_ec": ec,
        "sub_t": col("t_mass_c"), "leaf_t": col("t_leaf_c"),
        "sol_ec_supply": supply_ec, "sol_ec_drain": ec.copy(),
        "sol_ph": np.full((m, nz), SUPPLY_PH),
        "flow": a[:, :, A_IRR] * par("irr_flow_m3_s") * 60_000.0,
        "dp": dp,
    }
    t_before = np.concatenate([[float(t_prev_s)], t[:-1]])
    dt = (t - t_before)[:, None]
    if np.any(dt <= 0):
        raise DomainError("time_s: expected increasing times after t_prev_s")
    for cls, key in POWER_CLASSES:
        e = col(key)
        de = np.diff(np.vstack([np.zeros((1, nz)), e]), axis=0)
        p = np.maximum(de, 0.0) * _J_PER_KWH / dt
        if cop_multiplier is not None and cls in cop_multiplier:
            p = p / np.asarray(cop_multiplier[cls], dtype=float)
        out[f"p_{cls}_w"] = p
    return out


def zone_truth(
    points: Sequence[SensorPoint],
    truth: Mapping[str, NDArray[np.float64]],
    *,
    zone: int,
    circuits: Sequence[Mapping[str, float]],
) -> NDArray[np.float64]:
    """True values of one zone's points, shape (m, n_points), in catalogue order.

    ``truth`` is :func:`physics_truth`'s output; ``circuits`` is :func:`ct_circuits` for the
    zone's CT clamps (``power_1`` ... in order).
    """
    states: dict[str, NDArray[np.float64]] = {k: v[:, zone] for k, v in truth.items() if not k.startswith("p_")}
    power_pts = [p for p in points if p.quantity == "power"]
    if len(circuits) != len(power_pts):
        raise DomainError(f"circuits: expected {len(power_pts)} (one per CT point), found {len(circuits)}")
    m = next(iter(truth.values())).shape[0]
    for p, share in zip(power_pts, circuits):
        w = np.zeros(m)
        for cls, s in share.items():
            w = w + s * truth[f"p_{cls}_w"][:, zone]
        states[p.point] = w
    return true_vector(points, states)


def hold(sample_t_s: ArrayLike, values: ArrayLike, *, t_s: ArrayLike) -> NDArray[np.float64]:
    """Zero-order hold: for each time ``t_s`` the row of ``values`` of the latest sample time at
    or before it.

    Parameters
    ----------
    sample_t_s : array, shape (m,)
        Increasing physics sample times [s].
    values : array, shape (m, ...)
    t_s : array, shape (k,)
        Telemetry times [s], all >= ``sample_t_s[0]``.
    """
    st = np.asarray(sample_t_s, dtype=float)
    tt = np.asarray(t_s, dtype=float)
    idx = np.searchsorted(st, tt + 1e-9, side="right") - 1
    if idx.size and idx.min() < 0:
        raise DomainError(f"hold: time {float(tt[np.argmin(idx)])} is before the first sample {float(st[0])}")
    return np.asarray(values)[idx]


def sample_periods(time_s: ArrayLike, *, start_s: float, control_period_s: float, n_control: int) -> NDArray[np.int64]:
    """Index of the control period each physics sample at ``time_s`` [s] closes (the period whose
    actions were in force during the sample's interval), for an episode from ``start_s`` [s] of
    ``n_control`` periods of ``control_period_s`` [s]."""
    t = np.asarray(time_s, dtype=float)
    return np.minimum(((t - start_s - 1e-6) // control_period_s).astype(np.int64), n_control - 1)


def results_truth(
    res: Mapping[str, ArrayLike],
    *,
    since: int = 0,
    start_s: float,
    control_period_s: float,
    n_control: int,
    params: Mapping[str, ArrayLike],
    door_open: ArrayLike | None = None,
    cop_multiplier: Mapping[str, ArrayLike] | None = None,
) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]]]:
    """True values (:func:`physics_truth`) of the samples recorded since index ``since``.

    Parameters
    ----------
    res : mapping
        :meth:`twin.sim.env.FacilityEnv.results` of an episode from ``start_s`` [s] with
        ``n_control`` control periods of ``control_period_s`` [s]: ``time_s``, the per-zone
        outputs and ``actions`` (n_control, n_zones, 10).
    since : int
        First sample of the block; the cumulative energy meters count from sample
        ``since - 1`` (from the episode start, where they are 0, for ``since`` 0).
    params, door_open, cop_multiplier
        As :func:`physics_truth`; ``door_open`` and ``cop_multiplier`` cover the block's samples.

    Returns
    -------
    (time_s, truth)
        The block's sample times (m,) [s] and :func:`physics_truth` of them.
    """
    t = np.asarray(res["time_s"], dtype=float)
    i0 = int(since)
    if i0 == 0:
        part: Mapping[str, ArrayLike] = res
    else:
        part = {k: np.asarray(v)[i0:] for k, v in res.items() if k not in ("zone_ids", "actions", "cost_usd")
                and np.ndim(v) == 2}
        part["time_s"] = t[i0:]
        for k in part:  # cumulative energies: count from the block's previous sample
            if k.startswith("e_"):
                part[k] = part[k] - np.asarray(res[k])[i0 - 1][None, :]
    period = sample_periods(t[i0:], start_s=start_s, control_period_s=control_period_s, n_control=n_control)
    acts = np.asarray(res["actions"])[period]
    truth = physics_truth(part, t_prev_s=t[i0 - 1] if i0 > 0 else start_s, actions=acts, params=params,
                          door_open=door_open, cop_multiplier=cop_multiplier)
    return t[i0:], truth
