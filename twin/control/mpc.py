r"""Twin-in-the-loop economic MPC: the cascade's outer setpoint layer chosen by rolling the twin.

Every ``outer_period_s`` (900 s) :class:`MPCPolicy` chooses the T* / RH* setpoint trajectory of
every zone over the next ``horizon_h`` hours (default 6 h) from the weather forecast and the
tariff, by evaluating candidate trajectories on the twin's own zone physics (the numba kernel
:func:`twin.physics.kernel.run_kernel`, all candidates as variants of one batch), and issues the
first block of the best one. Everything below the outer layer is the cascade's: the mode-aware
velocity PID loops, the coordination, the differential economiser, the interlock, the compressor
guards and the failsafe of :class:`twin.control.policies.CascadePolicy` run unchanged (the MPC
subclasses it and replaces only :meth:`CascadePolicy.setpoints`).

Trajectory parameterisation. Per zone, ``n_blocks`` (3) piecewise-constant blocks of
``horizon / n_blocks`` each, two knots per block:

* ``dT`` [K]: an offset of T* from the cascade's own outer-loop point ``T_ref`` (the energy-optimal
  VPD decomposition, eqs. 6-9, solved at the current state with the cascade's margins); RH* follows
  the VPD target on the constraint curve, RH* = RH*(T*, VPD_target) (eq. 8);
* ``dRH`` [%RH]: an offset of RH* off that curve (trades VPD error against dehumidifying energy).

``dT = dRH = 0`` is the cascade's setpoint: that candidate is in every population, so in the model
the MPC's choice never costs more than the cascade's.

Guardrails (clipped before evaluating, asserted on every issued setpoint): T* and RH* within the
cascade's setpoint box (:mod:`twin.control.bands`: the recipe bounds less the larger of the
deadband and the on/off swing, ``t_min + 1.5 K`` .. ``t_max - 1.5 K`` and ``rh_min + 3 %`` ..
``rh_max - 3 %`` with the default deadbands), both within the operator envelope
(:class:`twin.control.guardrails.Guardrails`: 12-35 °C, 30-95 %RH) and within the paper's L3 autonomy
bounds of the reference operating point (|dT| <= 2 K, |dRH| <= 5 %RH; the L3 table bounds changes
of the recipe's T and RH by these amounts). CO2* is the recipe's setpoint, passed through and checked
against the envelope's ``co2_max_ppm``: CO2 does not enter the HVAC energy (the kernel's heat and
vapour balances do not depend on it), and although the tariff prices CO2 (``co2_usd_kg``) the
objective has no yield term to trade it against, so an economic choice would simply drop the
enrichment; the outer layer leaves it to the recipe.

Search. Cross-entropy method (Rubinstein & Kroese 2004, *The Cross-Entropy Method*, Springer,
ch. 4 - continuous optimisation): ``n_candidates`` Gaussian samples of the knots per iteration,
clipped to the guardrails; the mean and standard deviation of the best quarter of the candidates
(the elites) give the next iteration's distribution. Zones are selected independently: one batch
variant carries one candidate for every zone, and each zone's cost is its own, so the elites and the
final choice are per zone (a facility of 30 zones searches 30 small problems with one rollout).
The best candidate ever evaluated is issued (not the elite mean). The distribution is warm-started
from the last plan. The search is seeded (``seed``): the same run gives the same setpoints.

Cost of a candidate (per zone, summed over the horizon; weights from the environment's eq. 14
reward, :class:`twin.sim.env.RewardWeights` defaults at its 60 s control period, docs/sim.md):

.. math::

    J = \sum_k p_k E^{el}_k + p_{gas} E^{fuel}_k
        + w_{VPD} (VPD_k - VPD^*_k)^2 \Delta t_h + w_T v_{T,k}^2 \Delta t_h + w_{RH} v_{RH,k}^2 \Delta t_h

with :math:`p_k` the tariff price at step k [USD/kWh], E the predicted HVAC energy of the step
(heating, cooling, dehumidifier, humidifier, fans) [kWh], :math:`w_{VPD}` = 60 USD/(kPa² h)
(1 per kPa² per 60 s step), :math:`w_T` = 6 USD/(K² h) and :math:`w_{RH}` = 6 USD/(%² h) (0.1 per
unit² per 60 s step) on the violations :math:`v` of the recipe bounds [K], [%RH].

Predictive model and its mismatch with the plant (said plainly):

* physics: the plant's own kernel and parameters (:func:`twin.physics.facility.params_from_facility`)
  at a coarser step ``model_dt_s`` (the largest of 60, 30, 20, 10 s the kernel's stability check
  accepts; the plant runs at 10 s);
* initial state: the observed air T, RH and CO2; the thermal-mass temperature (not observable) from
  an estimator in the policy: the mass node's own balance driven by the observed air temperature
  (h_am (T_a - T_m) + UA_g (T_g - T_m), exact exponential update each control period, solar on the
  mass ignored; started at the first observed air temperature, as the environment starts); leaf
  temperature from the state; substrate at field capacity (no irrigation in the model);
* inner loops: the cascade's velocity PID loops with the policy's own gains, started from the
  policy's integrator states and modes, the same mode-aware setpoints, economiser split range,
  coordination, interlock priority (cooling beats heating, dehumidifying beats humidifying) and
  lowest compressor stage; the compressor guard's minimum on/off times are not modelled;
* weather: the forecast (hourly, linearly interpolated), not the truth; no wind (the forecast has
  none); solar as forecast GHI through the zone's glazing fraction (no ray-cast scene, no screen
  or vent travel times: indoor rooms are exact here, greenhouses are not);
* recipe: the stage in force now held over the horizon (stages last days), its day/night VPD
  target and lights following the photoperiod; rule offsets and limits held at their current
  values; CO2 not injected in the model (it does not affect the heat and vapour balances);
* disturbances (door openings, equipment trips) are unknown to the model;
* zones are scored independently although partitions couple neighbours that carry different
  candidates in the same variant (partition heat is a small term against the HVAC capacity).
"""

from __future__ import annotations

import math
from datetime import datetime, timedelta
from typing import Any
from zoneinfo import ZoneInfo

import numba as nb
import numpy as np
from numpy.typing import NDArray

from twin.control.policies import MIN_STAGE, CascadePolicy
from twin.control.recipe_runtime import ZoneTargets
from twin.control.relay import LoopGains, tune_loops
from twin.control.guardrails import Guardrails
from twin.errors import DomainError, SpecError
from twin.physics import kernel as _k
from twin.physics.facility import params_from_facility
from twin.physics.layout import (
    A_COOL,
    A_DEHUM,
    A_FAN,
    A_HEAT,
    A_HUM,
    A_LIGHT,
    A_VENT,
    FLOW_NAMES,
    OUTPUT_NAMES,
)
from twin.physics.zone import ZoneModel, initial_state
from twin.psychro import rh_for_vpd

__all__ = ["MPCPolicy", "MPCWeights", "make_mpc_policy", "cem_minimise", "rollout_costs"]

Array = NDArray[np.float64]
_OUT = {n: i for i, n in enumerate(OUTPUT_NAMES)}
_FL = {n: i for i, n in enumerate(FLOW_NAMES)}
_O_TA, _O_RH, _O_VPD = _OUT["t_air_c"], _OUT["rh_pct"], _OUT["vpd_air_kpa"]
_F_ELEC = np.array([_FL[n] for n in ("el_heating_j", "el_cooling_j", "el_dehum_j",
                                      "el_humidifier_j", "el_fans_j")], dtype=np.int64)
_F_FUEL = _FL["fuel_heating_j"]
_J_PER_KWH = 3.6e6


class MPCWeights:
    """Weights of the MPC cost (module docstring): eq. 14 reward defaults per hour.

    ``vpd_usd_kpa2_h`` [USD/(kPa² h)], ``t_usd_k2_h`` [USD/(K² h)], ``rh_usd_pct2_h``
    [USD/(%² h)], per zone.
    """

    def __init__(self, *, vpd_usd_kpa2_h: float = 60.0, t_usd_k2_h: float = 6.0,
                 rh_usd_pct2_h: float = 6.0) -> None:
        for name, v in (("vpd_usd_kpa2_h", vpd_usd_kpa2_h), ("t_usd_k2_h", t_usd_k2_h),
                        ("rh_usd_pct2_h", rh_usd_pct2_h)):
            if not (math.isfinite(v) and v >= 0):
                raise DomainError(f"{name}: expected a finite weight >= 0, found {v!r}")
        self.vpd = float(vpd_usd_kpa2_h)
        self.t = float(t_usd_k2_h)
        self.rh = float(rh_usd_pct2_h)


# ------------------------------------------------------------------------------ the rollout
@nb.njit(cache=True)
def _rollout(P, ea, eb, eua, state0, n_flows, t_sp, d_rh, blk, vpd_tgt, light, t_out, rh_out,
             wind, solar, price, gas, t_lo, t_hi, rh_lo, rh_hi, rh_sp_lo, rh_sp_hi,
             sw_t_lo, sw_t_hi, sw_rh_lo, sw_rh_hi, kp, ki, kd,
             u0, e10, e20, mc0, md0, has_heat, has_cool, has_dehum, has_hum, has_econ, has_vent,
             vent_max, db_t, db_rh, min_stage, sub, dt, w_vpd, w_t, w_rh, f_elec, f_fuel,
             cost, cost_energy, cost_vpd):
    """Closed-loop rollout of every candidate (variant) with the cascade's inner loops.

    ``t_sp (nv, nb, nz)`` T* per block, ``d_rh (nv, nb, nz)`` RH* offsets, ``blk (nc,)`` block
    of each control step, per-step schedules ``vpd_tgt, light (nc, nz)``, ``price (nc,)``,
    physics-step weather ``t_out, rh_out, wind (nc*sub,)``, ``solar (nc*sub, nz)`` (the forecast
    has no sky temperature: greenhouse covers see a sky at the outdoor air temperature). Writes the
    per-zone costs [USD] into ``cost``, ``cost_energy`` and ``cost_vpd`` (nv, nz).
    """
    nv, nb_, nz = t_sp.shape
    nc = blk.shape[0]
    n4 = 4 * nz
    state = np.empty((nv, nz, state0.shape[1]))
    for v in range(nv):
        state[v] = state0
    acc = np.zeros((nv, nz, n_flows))
    out = np.zeros((nv, 1, nz, _N_OUT))
    act = np.zeros((1, nv, nz, 10))
    u = np.empty((nv, n4))
    e1 = np.empty((nv, n4))
    e2 = np.empty((nv, n4))
    mc = np.empty((nv, nz), dtype=np.bool_)
    md = np.empty((nv, nz), dtype=np.bool_)
    last_h = np.zeros((nv, nz))
    last_c = np.zeros((nv, nz))
    last_m = np.zeros((nv, nz))
    last_d = np.zeros((nv, nz))
    ta = np.empty((nv, nz))
    rh = np.empty((nv, nz))
    p_atm = P[0, 0, _P_PATM]
    for v in range(nv):
        u[v] = u0
        e1[v] = e10
        e2[v] = e20
        mc[v] = mc0
        md[v] = md0
        for z in range(nz):
            ta[v, z] = state0[z, 0]
            es = _k.es_pa(state0[z, 0])
            ea_ = _k.vapour_pressure_from_w_pa(state0[z, 2], P[0, z, _P_PATM])
            rh[v, z] = 100.0 * ea_ / es
    for v in range(nv):
        for z in range(nz):
            cost[v, z] = 0.0
            cost_energy[v, z] = 0.0
            cost_vpd[v, z] = 0.0
    dt_h = sub * dt / 3600.0
    sgn = (1.0, -1.0, -1.0, 1.0)  # heat direct, cool reverse, dehum reverse, hum direct
    for k in range(nc):
        b = blk[k]
        for v in range(nv):
            for z in range(nz):
                tsp = t_sp[v, b, z]
                # RH* on the VPD curve at T* (eq. 8), plus the off-curve knot, within bounds
                es_sp = _k.es_pa(tsp) * 1e-3
                rsp = 100.0 * (1.0 - vpd_tgt[k, z] / es_sp) + d_rh[v, b, z]
                rsp = min(max(rsp, rh_sp_lo[z]), rh_sp_hi[z])
                wt, wr = 2.0 * db_t, 2.0 * db_rh
                # the waiting loop of the hysteresis, clipped into its range (the recipe
                # bounds; twin.control.bands rule 2, as CascadePolicy.switch_points)
                sp0 = max(tsp - wt, sw_t_lo[z]) if mc[v, z] else tsp
                sp1 = tsp if mc[v, z] else min(tsp + wt, sw_t_hi[z])
                sp2 = rsp if md[v, z] else min(rsp + wr, sw_rh_hi[z])
                sp3 = max(rsp - wr, sw_rh_lo[z]) if md[v, z] else rsp
                for j in range(4):
                    i = j * nz + z
                    spj = sp0 if j == 0 else (sp1 if j == 1 else (sp2 if j == 2 else sp3))
                    pv = ta[v, z] if j < 2 else rh[v, z]
                    e = sgn[j] * (spj - pv)
                    if math.isnan(e1[v, i]):
                        e1[v, i] = e
                    if math.isnan(e2[v, i]):
                        e2[v, i] = e1[v, i]
                    upd = u[v, i] + kp[i] * (e - e1[v, i]) + kd[i] * (e - 2.0 * e1[v, i]
                                                                     + e2[v, i])
                    dui = ki[i] * e
                    if (upd >= 1.0 and dui > 0) or (upd <= 0.0 and dui < 0):
                        un = upd
                    else:
                        un = upd + dui
                    u[v, i] = min(max(un, 0.0), 1.0)
                    e2[v, i] = e1[v, i]
                    e1[v, i] = e
                heat = u[v, z] if has_heat[z] else 0.0
                uc = u[v, nz + z] if (has_cool[z] or has_econ[z]) else 0.0
                dehum = u[v, 2 * nz + z] if has_dehum[z] else 0.0
                hum = u[v, 3 * nz + z] if has_hum[z] else 0.0
                # differential economiser (CascadePolicy.economiser_ok)
                to = t_out[k * sub]
                e_out = _k.es_pa(to) * rh_out[k * sub] / 100.0
                e_in = _k.es_pa(ta[v, z]) * rh[v, z] / 100.0
                if rh[v, z] < rsp - db_rh:
                    mok = e_out >= e_in
                else:
                    mok = (e_out <= e_in) or (rh[v, z] < rsp)
                econ = has_econ[z] and (to < ta[v, z] - 1.0) and mok
                vm = min(vent_max[z], 1.0)
                fan = min(1.0, 2.0 * uc) * vm if econ else 0.0
                cool = (max(0.0, 2.0 * uc - 1.0) if econ else uc) if has_cool[z] else 0.0
                # coordination: no heating while dehumidifying unless near the lower bound
                if dehum > 0.01 and ta[v, z] > t_lo[z] + 0.5:
                    heat = 0.0
                # interlock: the running actuator keeps running, else cooling / dehumidifying win
                if heat > 0 and cool > 0:
                    if last_h[v, z] > 0 and last_c[v, z] == 0:
                        cool = 0.0
                    else:
                        heat = 0.0
                if hum > 0 and dehum > 0:
                    if last_m[v, z] > 0 and last_d[v, z] == 0:
                        dehum = 0.0
                    else:
                        hum = 0.0
                last_h[v, z], last_c[v, z], last_m[v, z], last_d[v, z] = heat, cool, hum, dehum
                if cool > 0.01:
                    cool = max(cool, min_stage)
                else:
                    cool = 0.0
                if dehum > 0.01:
                    dehum = max(dehum, min_stage)
                else:
                    dehum = 0.0
                if cool > 0:
                    heat = 0.0
                if dehum > 0:
                    hum = 0.0
                if cool > 0:
                    mc[v, z] = True
                elif heat > 0:
                    mc[v, z] = False
                if dehum > 0:
                    md[v, z] = True
                elif hum > 0:
                    md[v, z] = False
                a = act[0, v, z]
                a[_A_HEAT] = heat
                a[_A_COOL] = cool
                a[_A_DEHUM] = dehum
                a[_A_HUM] = hum
                a[_A_LIGHT] = light[k, z]
                if has_vent[z]:
                    a[_A_VENT] = min(min(1.0, 2.0 * uc) if econ else 0.0, vent_max[z])
                    a[_A_FAN] = 0.0
                else:
                    a[_A_FAN] = fan
                    a[_A_VENT] = 0.0
        # energy meters before the step [J]
        s0 = k * sub
        el0 = np.zeros((nv, nz))
        fu0 = np.zeros((nv, nz))
        for v in range(nv):
            for z in range(nz):
                s = 0.0
                for f in f_elec:
                    s += acc[v, z, f]
                el0[v, z] = s
                fu0[v, z] = acc[v, z, f_fuel]
        _k.run_kernel(P, ea, eb, eua, state, acc, act, sub, t_out[s0:s0 + sub],
                      rh_out[s0:s0 + sub], wind[s0:s0 + sub], solar[s0:s0 + sub],
                      t_out[s0:s0 + sub], dt, sub, sub, 0, out)
        pk = price[k]
        for v in range(nv):
            for z in range(nz):
                s = 0.0
                for f in f_elec:
                    s += acc[v, z, f]
                ce = ((s - el0[v, z]) * pk + (acc[v, z, f_fuel] - fu0[v, z]) * gas) / _J_PER_KWH_T
                o = out[v, 0, z]
                ta[v, z] = o[_O_TA_T]
                rh[v, z] = o[_O_RH_T]
                err = o[_O_VPD_T] - vpd_tgt[k, z]
                cv = w_vpd * err * err * dt_h
                vt = max(t_lo[z] - ta[v, z], ta[v, z] - t_hi[z], 0.0)
                vr = max(rh_lo[z] - rh[v, z], rh[v, z] - rh_hi[z], 0.0)
                cost_energy[v, z] += ce
                cost_vpd[v, z] += cv
                cost[v, z] += ce + cv + (w_t * vt * vt + w_rh * vr * vr) * dt_h


# constants frozen into the compiled rollout
_N_OUT = len(OUTPUT_NAMES)
_O_TA_T, _O_RH_T, _O_VPD_T = _O_TA, _O_RH, _O_VPD
_J_PER_KWH_T = _J_PER_KWH
_P_PATM = _k.P_PATM
_A_HEAT, _A_COOL, _A_DEHUM, _A_HUM, _A_LIGHT, _A_VENT, _A_FAN = (A_HEAT, A_COOL, A_DEHUM, A_HUM,
                                                                  A_LIGHT, A_VENT, A_FAN)


def rollout_costs(model: "_PlantModel", *, t_sp: Array, d_rh: Array, sched: dict,
                  loops: dict, weights: MPCWeights) -> tuple[Array, Array, Array]:
    """Costs (total, energy, VPD) [USD], shape (n_candidates, n_zones), of candidate setpoint
    trajectories ``t_sp`` / ``d_rh`` (n_candidates, n_blocks, n_zones) on ``model``."""
    nv = t_sp.shape[0]
    P = model.packed(nv)
    eua = model.edge_ua(nv)
    cost = np.empty((nv, model.n_zones))
    ce = np.empty_like(cost)
    cv = np.empty_like(cost)
    eq = model.eq
    _rollout(P, model.edge_a, model.edge_b, eua, sched["state0"], len(FLOW_NAMES),
             np.ascontiguousarray(t_sp), np.ascontiguousarray(d_rh), sched["blk"],
             sched["vpd"], sched["light"], sched["t_out"], sched["rh_out"], sched["wind"],
             sched["solar"], sched["price"], float(sched["gas"]), sched["t_lo"], sched["t_hi"],
             sched["rh_lo"], sched["rh_hi"], sched["rh_sp_lo"], sched["rh_sp_hi"],
             sched["sw_t_lo"], sched["sw_t_hi"], sched["sw_rh_lo"], sched["sw_rh_hi"],
             loops["kp"], loops["ki"], loops["kd"], loops["u"], loops["e1"], loops["e2"],
             loops["mode_cool"], loops["mode_dehum"], eq.has_heat, eq.has_cool, eq.has_dehum,
             eq.has_hum, eq.has_econ, eq.has_vent, sched["vent_max"], float(loops["db_t"]),
             float(loops["db_rh"]), MIN_STAGE, int(sched["sub"]), float(model.dt_s),
             weights.vpd, weights.t, weights.rh, _F_ELEC, _F_FUEL, cost, ce, cv)
    return cost, ce, cv


class _PlantModel:
    """The twin's zone physics of a facility for the MPC's rollouts (module docstring)."""

    def __init__(self, facility, zone_ids: list[str], eq) -> None:
        fp = params_from_facility(facility, solar_input="horizontal")
        order = [fp.zone_ids.index(z) for z in zone_ids]
        if order != list(range(len(order))):
            raise SpecError("MPC: expected the environment's zones in facility order, found "
                            f"{zone_ids}")
        self.params = fp.params
        self.adjacency = fp.adjacency
        self.n_zones = len(zone_ids)
        self.eq = eq
        last: Exception | None = None
        for dt in (60.0, 30.0, 20.0, 10.0):
            try:  # the kernel's own stability checks decide the coarsest usable step
                ZoneModel(fp.params, adjacency=fp.adjacency, dt_s=dt)
            except SpecError as exc:
                last = exc
                continue
            self.dt_s = dt
            break
        else:
            raise SpecError(f"MPC model: no usable physics step ({last})")
        self._P1 = np.ascontiguousarray(fp.params.pack(1))
        self.edge_a = np.ascontiguousarray(fp.adjacency.zone_a, dtype=np.int64)
        self.edge_b = np.ascontiguousarray(fp.adjacency.zone_b, dtype=np.int64)
        self._ua1 = fp.adjacency.packed_ua(1)
        self._cache: dict[int, tuple[Array, Array]] = {}
        p = fp.params
        self.c_mass = np.asarray(p.c_mass_j_k, dtype=float) * np.ones(self.n_zones)
        self.h_mass = np.asarray(p.ha_mass_w_k, dtype=float) * np.ones(self.n_zones)
        self.ua_ground = np.asarray(p.ua_ground_w_k, dtype=float) * np.ones(self.n_zones)
        self.t_ground = np.asarray(p.t_ground_c, dtype=float) * np.ones(self.n_zones)

    def packed(self, nv: int) -> Array:
        return self._get(nv)[0]

    def edge_ua(self, nv: int) -> Array:
        return self._get(nv)[1]

    def _get(self, nv: int) -> tuple[Array, Array]:
        if nv not in self._cache:
            self._cache[nv] = (
                np.ascontiguousarray(np.broadcast_to(self._P1, (nv,) + self._P1.shape[1:])),
                np.ascontiguousarray(np.broadcast_to(self._ua1, (nv, self._ua1.shape[1]))))
        return self._cache[nv]

    def state0(self, *, t_air_c: Array, rh_pct: Array, co2_ppm: Array, t_mass_c: Array) -> Array:
        st = initial_state(self.params, t_air_c=t_air_c, rh_pct=np.clip(rh_pct, 1.0, 100.0),
                           co2_ppm=co2_ppm, t_mass_c=t_mass_c)
        return np.ascontiguousarray(st[0])


def cem_minimise(
    cost_fn, *, lo: Array, hi: Array, mean: Array, sigma: Array, n_candidates: int,
    iterations: int, rng: np.random.Generator, elite_frac: float = 0.25,
    smoothing: float = 0.7, incumbents: tuple[Array, ...] = (),
) -> tuple[Array, Array]:
    """Per-zone cross-entropy minimisation (Rubinstein & Kroese 2004, ch. 4).

    Parameters
    ----------
    cost_fn : callable
        ``cost_fn(x) -> (n_candidates, n_zones)`` for candidates ``x`` of shape
        ``(n_candidates, *mean.shape)``; the last axis of ``mean`` is the zone axis.
    lo, hi : ndarray
        Box bounds, shape of ``mean`` (candidates are clipped to them).
    mean, sigma : ndarray
        Initial sampling distribution.
    elite_frac : float
        Share of the candidates whose mean and spread give the next distribution.
    smoothing : float
        Weight of the elites' statistics against the previous distribution's (0.7).
    incumbents : tuple of ndarray
        Points evaluated in the first iteration (e.g. the reference and the last plan).

    Returns
    -------
    best : ndarray, shape of ``mean``
        Per zone, the lowest-cost candidate evaluated.
    best_cost : ndarray, shape (n_zones,)
    """
    mu, sg = np.array(mean, dtype=float), np.array(sigma, dtype=float)
    nz = mu.shape[-1]
    n_el = max(2, int(round(elite_frac * n_candidates)))
    best = np.clip(mu, lo, hi)
    best_cost = np.full(nz, np.inf)
    zi = np.arange(nz)
    for it in range(iterations):
        x = mu + sg * rng.standard_normal((n_candidates,) + mu.shape)
        if it == 0:  # later iterations keep them through ``best``
            for j, inc in enumerate(incumbents[:n_candidates]):
                x[j] = inc
        x = np.clip(x, lo, hi)
        c = np.asarray(cost_fn(x), dtype=float)
        i_min = np.argmin(c, axis=0)
        better = c[i_min, zi] < best_cost
        best = np.where(better, np.moveaxis(x, 0, -1)[..., zi, i_min], best) \
            if x.ndim > 2 else np.where(better, x[i_min, zi], best)
        best_cost = np.where(better, c[i_min, zi], best_cost)
        el = np.argsort(c, axis=0, kind="stable")[:n_el]  # (n_el, nz)
        xe = np.take_along_axis(x, el.reshape((n_el,) + (1,) * (x.ndim - 2) + (nz,)), axis=0)
        # smoothed updating (de Boer et al. 2005, Ann. Oper. Res. 134:19-67): keeps the
        # spread from collapsing before the elites have found the corner of a box
        mu = smoothing * xe.mean(axis=0) + (1.0 - smoothing) * mu
        sg = np.maximum(smoothing * xe.std(axis=0) + (1.0 - smoothing) * sg, 0.01 * (hi - lo))
    return best, best_cost


class MPCPolicy(CascadePolicy):
    """The cascade with its outer setpoint layer replaced by the twin-in-the-loop MPC.

    Parameters
    ----------
    facility, gains, zone_ids, control_period_s, lights_on_local_h, outer_period_s
        As for :class:`CascadePolicy` (the inner loops and protection are its own).
    forecast : callable
        ``forecast(horizon_s=..., step_s=...) -> dict`` with ``time_s``, ``t_out_c``,
        ``rh_out_pct``, ``ghi_w_m2`` (:meth:`twin.sim.FacilityEnv.forecast`).
    horizon_h : float
        Prediction horizon [h] (6-12).
    n_blocks : int
        Piecewise-constant blocks of the setpoint trajectory over the horizon.
    n_candidates, iterations : int
        Cross-entropy population and iterations per solve.
    seed : int
        Seed of the search.
    guardrails : Guardrails, optional
        Operator envelope and L3 bounds (default :class:`Guardrails()`).
    weights : MPCWeights, optional
    record : bool
        Keep every issued setpoint in :attr:`issued` (time, T*, RH*, CO2*, bounds) for checks.
    """

    name = "mpc"
    #: Initial search spread of the knots [K], [%RH].
    sigma_t_k = 1.0
    sigma_rh_pct = 2.5

    def __init__(self, facility, *, gains: LoopGains, forecast, zone_ids: list[str] | None = None,
                 control_period_s: float = 60.0, lights_on_local_h: float = 19.0,
                 outer_period_s: float = 900.0, horizon_h: float = 6.0, n_blocks: int = 3,
                 n_candidates: int = 12, iterations: int = 2, seed: int = 0,
                 guardrails: Guardrails | None = None, weights: MPCWeights | None = None,
                 record: bool = False) -> None:
        super().__init__(facility, gains=gains, zone_ids=zone_ids,
                         control_period_s=control_period_s, lights_on_local_h=lights_on_local_h,
                         outer_period_s=outer_period_s, vpd_float=True,
                         economiser="differential", precool=None, forecast=forecast)
        if not (1.0 <= horizon_h <= 24.0):
            raise DomainError(f"horizon_h: expected 1..24 h, found {horizon_h!r}")
        if n_blocks < 1 or n_candidates < 4 or iterations < 1:
            raise DomainError("MPC search: expected n_blocks >= 1, n_candidates >= 4, "
                              f"iterations >= 1, found {n_blocks}, {n_candidates}, {iterations}")
        if forecast is None:
            raise DomainError("MPC: expected a forecast callable (FacilityEnv.forecast), found None")
        self.horizon_s = float(horizon_h) * 3600.0
        self.n_blocks = int(n_blocks)
        self.n_candidates = int(n_candidates)
        self.iterations = int(iterations)
        self.rng = np.random.default_rng(seed)
        self.guardrails = guardrails or Guardrails()
        self.weights = weights or MPCWeights()
        self.model = _PlantModel(facility, self.zone_ids, self.eq)
        self._tz = ZoneInfo(facility.location.time_zone)
        self._t_mass: Array | None = None
        self._t_mass_time: float | None = None
        self._plan: tuple[Array, Array] | None = None
        self._mpc_held: tuple[Array, Array] | None = None
        self._mpc_next = -math.inf
        self._mpc_key: bytes | None = None
        self.record = bool(record)
        self.issued: list[dict] = []
        self.n_solves = 0
        self.last_costs: dict | None = None
        steps = self._model_substeps()
        self._sub = steps

    def _model_substeps(self) -> int:
        """Physics steps of the model per control period (the model step divides the period)."""
        r = self.dt_s / self.model.dt_s
        if abs(r - round(r)) > 1e-9:
            # fall back to a model step that divides the control period
            for dt in (30.0, 20.0, 10.0):
                if dt <= self.model.dt_s and abs(self.dt_s / dt - round(self.dt_s / dt)) < 1e-9:
                    self.model.dt_s = dt
                    return int(round(self.dt_s / dt))
            raise SpecError(f"MPC: control period {self.dt_s:g} s is not a multiple of 10 s")
        return int(round(r))

    # ---------------------------------------------------------------- state estimation
    def _update_mass(self, t_air: Array, time_s: float) -> Array:
        """Thermal-mass temperature estimate [degC] (module docstring), advanced to ``time_s``."""
        m = self.model
        ta = np.where(np.isfinite(t_air), t_air, np.nan)
        if self._t_mass is None:
            self._t_mass = np.where(np.isfinite(ta), ta, 22.0)
            self._t_mass_time = time_s
            return self._t_mass
        dt = time_s - float(self._t_mass_time)  # type: ignore[arg-type]
        if dt > 0:
            g = m.h_mass + m.ua_ground
            t_eq = (m.h_mass * np.where(np.isfinite(ta), ta, self._t_mass)
                    + m.ua_ground * m.t_ground) / g
            self._t_mass = t_eq + (self._t_mass - t_eq) * np.exp(-dt * g / m.c_mass)
            self._t_mass_time = time_s
        return self._t_mass

    def act(self, obs):
        self._update_mass(np.asarray(obs["t_air_c"], dtype=float), float(obs["time_s"]))
        return super().act(obs)

    # ---------------------------------------------------------------- the outer layer
    def _bounds(self, tg: ZoneTargets) -> tuple[Array, Array, Array, Array]:
        g = self.guardrails
        b = self.bands(tg)  # the cascade's setpoint box (twin.control.bands rule 1)
        t_lo = np.maximum(b.t_lo, g.t_min_c)
        t_hi = np.minimum(b.t_hi, g.t_max_c)
        rh_lo = np.maximum(b.rh_lo, g.rh_min_pct)
        rh_hi = np.minimum(b.rh_hi, g.rh_max_pct)
        return t_lo, t_hi, rh_lo, rh_hi

    def setpoints(self, obs, tg: ZoneTargets) -> tuple[Array, Array]:
        t = float(obs["time_s"])  # type: ignore[arg-type]
        key = np.concatenate([tg.vpd_kpa, tg.t_min_c, tg.t_max_c, tg.rh_min_pct,
                              tg.rh_max_pct]).tobytes()
        if self._mpc_held is not None and t < self._mpc_next and key == self._mpc_key:
            return self._mpc_held
        # the cascade's own outer-loop point (decomposition at the current state): the reference
        self._held = None
        t_ref, rh_ref = CascadePolicy.setpoints(self, obs, tg)
        t_sp, rh_sp = self._solve(obs, tg, np.asarray(t_ref, dtype=float))
        self._check(t_sp, rh_sp, tg, t_ref, t)
        self._mpc_held = (t_sp, rh_sp)
        self._mpc_next = t + self.outer_period_s
        self._mpc_key = key
        return t_sp, rh_sp

    def _check(self, t_sp: Array, rh_sp: Array, tg: ZoneTargets, t_ref: Array, t: float) -> None:
        """Assert the issued setpoints against the recipe bounds, the envelope and L3."""
        g = self.guardrails
        t_lo, t_hi, rh_lo, rh_hi = self._bounds(tg)
        rh_curve = np.clip(rh_for_vpd(t_sp, tg.vpd_kpa, check=False), rh_lo, rh_hi)
        eps = 1e-9
        ok = ((t_sp >= tg.t_min_c - eps) & (t_sp <= tg.t_max_c + eps)
              & (rh_sp >= tg.rh_min_pct - eps) & (rh_sp <= tg.rh_max_pct + eps)
              & (t_sp >= g.t_min_c - eps) & (t_sp <= g.t_max_c + eps)
              & (rh_sp >= g.rh_min_pct - eps) & (rh_sp <= g.rh_max_pct + eps)
              & (np.abs(t_sp - t_ref) <= g.l3_t_c + eps)
              & (np.abs(rh_sp - rh_curve) <= g.l3_rh_pct + eps))
        co2 = tg.co2_ppm
        ok &= np.isnan(co2) | (co2 <= g.co2_max_ppm)
        if not ok.all():
            j = int(np.flatnonzero(~ok)[0])
            raise AssertionError(
                f"MPC setpoint outside the guardrails in zone {self.zone_ids[j]!r}: T* "
                f"{t_sp[j]:.3f} (recipe {tg.t_min_c[j]:g}..{tg.t_max_c[j]:g}, ref {t_ref[j]:.3f}),"
                f" RH* {rh_sp[j]:.3f} (recipe {tg.rh_min_pct[j]:g}..{tg.rh_max_pct[j]:g})")
        if self.record:
            self.issued.append({"time_s": t, "t_sp": t_sp.copy(), "rh_sp": rh_sp.copy(),
                                "co2_sp": np.array(co2, dtype=float),
                                "t_ref": np.array(t_ref, dtype=float).copy(),
                                "t_min": tg.t_min_c.copy(), "t_max": tg.t_max_c.copy(),
                                "rh_min": tg.rh_min_pct.copy(), "rh_max": tg.rh_max_pct.copy(),
                                "vpd": tg.vpd_kpa.copy()})

    def schedule(self, obs, tg: ZoneTargets, t_ref: Array) -> dict:
        """Everything a rollout needs over the horizon from ``obs`` (module docstring)."""
        t0 = float(obs["time_s"])  # type: ignore[arg-type]
        cp = self.dt_s
        nc = int(round(self.horizon_s / cp))
        sub = self._sub
        dtm = self.model.dt_s
        nz = self.n
        # clock: local hour of each control step, price per step (one tariff call per hour)
        lt0 = datetime.fromtimestamp(t0, tz=self._tz)
        tk = t0 + np.arange(nc) * cp
        local_h = (lt0.hour + lt0.minute / 60.0 + lt0.second / 3600.0 + np.arange(nc) * cp / 3600.0)
        hour_i = np.floor(local_h - lt0.hour).astype(int)
        prices = []
        tariff = self.facility.tariff
        for h in range(int(hour_i.max()) + 1):
            lt = lt0 + timedelta(hours=h)
            prices.append(tariff.price_usd_kwh(hour=lt.hour, weekday=lt.weekday() < 5,
                                               month=lt.month))
        price = np.asarray(prices, dtype=float)[hour_i]
        # recipe schedule: stage in force, day/night by the photoperiod
        rt = self.runtime
        vpd_day = tg.vpd_kpa.copy()
        vpd_night = tg.vpd_kpa.copy()
        photo = np.zeros(nz)
        light_day = tg.light_frac.copy()
        for i, rec in enumerate(rt.recipes):
            s = int(tg.stage[i])
            if rec is None or s < 0:
                continue
            st = rec.stages[s]
            vpd_day[i], vpd_night[i], photo[i] = st.vpd_day_kpa, st.vpd_night_kpa, st.photoperiod_h
            if not tg.is_day[i]:
                inst = rt.ppfd_installed[i]
                light_day[i] = min(max(st.ppfd_umol_m2_s / inst, 0.0), 1.0) if inst > 0 else 0.0
        since_on = (local_h[:, None] - rt.lights_on_local_h) % 24.0
        is_day = since_on < photo[None, :]
        vpd = np.ascontiguousarray(np.where(is_day, vpd_day, vpd_night))
        light = np.ascontiguousarray(np.where(is_day, light_day, 0.0))
        # weather: forecast, linearly interpolated to the model's physics steps
        fc = self._forecast()
        ts = t0 + (np.arange(nc * sub) + 0.5) * dtm
        ft = np.asarray(fc["time_s"], dtype=float)
        t_out = np.clip(np.interp(ts, ft, np.asarray(fc["t_out_c"], dtype=float)), -59.0, 59.0)
        rh_out = np.clip(np.interp(ts, ft, np.asarray(fc["rh_out_pct"], dtype=float)), 0.0, 100.0)
        ghi = np.clip(np.interp(ts, ft, np.asarray(fc["ghi_w_m2"], dtype=float)), 0.0, 1400.0)
        t_lo, t_hi, rh_lo, rh_hi = self._bounds(tg)
        bands = self.bands(tg)
        st0 = self.model.state0(
            t_air_c=np.where(np.isfinite(obs["t_air_c"]), obs["t_air_c"], t_ref),
            rh_pct=np.where(np.isfinite(obs["rh_pct"]), obs["rh_pct"], 60.0),
            co2_ppm=np.where(np.isfinite(obs["co2_ppm"]), obs["co2_ppm"], 420.0),
            t_mass_c=self._t_mass if self._t_mass is not None else obs["t_air_c"])
        blk = np.minimum((np.arange(nc) * self.n_blocks) // nc, self.n_blocks - 1)
        return {
            "state0": st0, "blk": blk.astype(np.int64), "vpd": vpd, "light": light,
            "t_out": np.ascontiguousarray(t_out), "rh_out": np.ascontiguousarray(rh_out),
            "wind": np.zeros(nc * sub), "solar": np.ascontiguousarray(
                np.broadcast_to(ghi[:, None], (nc * sub, nz))),
            "price": np.ascontiguousarray(price), "gas": self.gas_usd_kwh,
            "t_lo": np.ascontiguousarray(tg.t_min_c, dtype=float),
            "t_hi": np.ascontiguousarray(tg.t_max_c, dtype=float),
            "rh_lo": np.ascontiguousarray(tg.rh_min_pct, dtype=float),
            "rh_hi": np.ascontiguousarray(tg.rh_max_pct, dtype=float),
            "rh_sp_lo": np.ascontiguousarray(rh_lo), "rh_sp_hi": np.ascontiguousarray(rh_hi),
            "t_sp_lo": t_lo, "t_sp_hi": t_hi,
            **{k: np.ascontiguousarray(getattr(bands, k), dtype=float)
               for k in ("sw_t_lo", "sw_t_hi", "sw_rh_lo", "sw_rh_hi")},
            "vent_max": np.ascontiguousarray(tg.vent_max, dtype=float), "sub": sub,
            "time_s": tk,
        }

    def _forecast(self) -> dict:
        """The forecast over the horizon plus an hour; near the end of the weather record
        (the last hours of an episode) the longest forecast it still covers, whole hours, the
        interpolation holding its last values beyond."""
        h = int(math.ceil(self.horizon_s / 3600.0)) + 1
        err: Exception | None = None
        while h >= 1:
            try:
                return self.forecast(horizon_s=h * 3600.0, step_s=3600.0)
            except DomainError as exc:  # the forecast grid ran past the weather record
                err = exc
                h -= 1
        raise DomainError(f"MPC: no forecast available ({err})")

    def loop_state(self) -> dict:
        """The inner loops' gains and states, for the model's copy of them."""
        pid = self.pid
        n = self.n
        mc = self._mode_cool if self._mode_cool is not None else np.zeros(n, dtype=bool)
        md = self._mode_dehum if self._mode_dehum is not None else np.zeros(n, dtype=bool)
        return {"kp": np.ascontiguousarray(pid.kp), "ki": np.ascontiguousarray(pid.ki),
                "kd": np.ascontiguousarray(pid.kd), "u": np.ascontiguousarray(pid.u, dtype=float),
                "e1": np.ascontiguousarray(pid.e1, dtype=float),
                "e2": np.ascontiguousarray(pid.e2, dtype=float),
                "mode_cool": np.ascontiguousarray(mc, dtype=np.bool_),
                "mode_dehum": np.ascontiguousarray(md, dtype=np.bool_),
                "db_t": self.db_t_k, "db_rh": self.db_rh_pct}

    def _solve(self, obs, tg: ZoneTargets, t_ref: Array) -> tuple[Array, Array]:
        sched = self.schedule(obs, tg, t_ref)
        loops = self.loop_state()
        g = self.guardrails
        nb_, nz = self.n_blocks, self.n
        t_lo, t_hi = sched["t_sp_lo"], sched["t_sp_hi"]
        d_lo = np.maximum(t_lo - t_ref, -g.l3_t_c)
        d_hi = np.minimum(t_hi - t_ref, g.l3_t_c)
        d_hi = np.maximum(d_hi, d_lo)
        lo = np.stack([np.broadcast_to(d_lo, (nb_, nz)), np.full((nb_, nz), -g.l3_rh_pct)])
        hi = np.stack([np.broadcast_to(d_hi, (nb_, nz)), np.full((nb_, nz), g.l3_rh_pct)])

        def cost_fn(x: Array) -> Array:
            c, _, _ = rollout_costs(self.model, t_sp=t_ref[None, None, :] + x[:, 0],
                                    d_rh=x[:, 1], sched=sched, loops=loops, weights=self.weights)
            return c

        zero = np.zeros((2, nb_, nz))
        mean = zero if self._plan is None else np.clip(self._plan, lo, hi)
        sigma = np.stack([np.full((nb_, nz), self.sigma_t_k),
                          np.full((nb_, nz), self.sigma_rh_pct)])
        best, best_cost = cem_minimise(cost_fn, lo=lo, hi=hi, mean=mean, sigma=sigma,
                                       n_candidates=self.n_candidates,
                                       iterations=self.iterations, rng=self.rng,
                                       incumbents=(zero, mean))
        self._plan = best
        self.n_solves += 1
        t_sp = np.clip(t_ref + best[0, 0], t_lo, t_hi)
        rh_lo, rh_hi = sched["rh_sp_lo"], sched["rh_sp_hi"]
        rh_curve = np.clip(rh_for_vpd(t_sp, tg.vpd_kpa, check=False), rh_lo, rh_hi)
        rh_sp = np.clip(rh_curve + best[1, 0], rh_lo, rh_hi)
        self.last_costs = {"best": best_cost, "plan": best}
        return t_sp, rh_sp


def make_mpc_policy(env: Any, *, gains: LoopGains | None = None, horizon_h: float = 6.0,
                    n_candidates: int = 12, iterations: int = 2, seed: int = 0,
                    n_blocks: int = 3, facility: Any = None, record: bool = False,
                    weights: MPCWeights | None = None) -> MPCPolicy:
    """The MPC for a :class:`twin.sim.FacilityEnv` (its ``facility``, ``zone_ids``,
    ``control_period_s`` and ``forecast``); ``gains`` default to the relay tuning on the twin
    at the environment's control period (as for the cascade)."""
    fac = env.facility if facility is None else facility
    g = tune_loops(fac, control_period_s=env.control_period_s) if gains is None else gains
    return MPCPolicy(fac, gains=g, forecast=env.forecast, zone_ids=list(env.zone_ids),
                     control_period_s=env.control_period_s,
                     outer_period_s=max(900.0, 3.0 * env.control_period_s), horizon_h=horizon_h,
                     n_candidates=n_candidates, iterations=iterations, seed=seed,
                     n_blocks=n_blocks, record=record, weights=weights)
