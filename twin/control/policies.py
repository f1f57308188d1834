"""Zone-level control policies: the baseline and the cascade, as physics actions for the twin.

Issue #4 items 6 (baseline) and the cascade of item 4 wired to the twin. A policy maps an
observation of :class:`twin.sim.FacilityEnv` to the ``(n_zones, 10)`` action array in the order
of :data:`twin.physics.ACTION_NAMES` (heat, cool, dehum, humid, co2, light, vent, screen, fan,
irrigation). Both policies run the same machinery, vectorised over zones (one numpy operation
per quantity and control period instead of one Python object per zone and loop; the study needs
about 45 000 control periods per facility-month):

* four velocity-form PID loops per zone (eqs. 10-11), :class:`VecVelocityPID` - the equations of
  :class:`twin.control.pid.VelocityPID` on arrays (tested sample-for-sample against it);
* gains from the relay procedure run on the twin itself (:func:`tune_loops`,
  :func:`twin.control.relay.autotune` semantics, one :class:`~twin.control.relay.RelayTuner`
  per zone and loop);
* equipment protection: :class:`VecCompressorGuard`, :class:`VecInterlock`, :class:`VecFailsafe`
  - the semantics of :mod:`twin.control.protection` on arrays (tested against those classes);
* the recipe runtime (:class:`twin.control.recipe_runtime.RecipeRuntime`) for every target.

The two differ only where the issue says they differ:

========================  ===================================  ===================================
                          :class:`BaselinePolicy`              :class:`CascadePolicy`
========================  ===================================  ===================================
T / RH setpoints          fixed nominal point (day/night)      energy-optimal decomposition (6-9)
                          meeting the VPD target               re-solved every outer period
coordination              none: heating and dehumidifying      no heating while the dehumidifier
                          can coincide (reheat)                runs unless T is at its lower bound
outdoor air (economiser)  fixed dry-bulb high limit (ASHRAE    differential: when outdoor air is
                          90.1), split range before the coil   cooler and does not push moisture
                                                               the wrong way (module text)
pre-cooling               no                                   optional (:mod:`.precool`)
NN gain tuning            no                                   optional (7-3-3 tuner on cooling)
========================  ===================================  ===================================

Baseline choices (a competent conventional static-setpoint system, each a documented choice):

* setpoints: T_day = middle of the stage's T bounds, T_night = 2 K lower (a common day/night DIF),
  RH = RH*(T) of eq. (8) so the VPD target is met at that point, clipped to the RH bounds;
* deadbands: heating starts below T_sp - 0.5 K, cooling above T_sp + 0.5 K; dehumidifying above
  RH_sp + 3 %RH, humidifying below RH_sp - 3 %RH (typical thermostat/humidistat deadbands of
  0.5-1 K and 3-5 %RH; ASHRAE Handbook HVAC Applications ch. 48 describes the deadband practice);
* loops: independent PI(D) per actuator, gains from the same relay procedure as the cascade;
* protection: same compressor guard (5 min on, 3 min off), same interlock and failsafe.

Cascade choices:

* outer loop every ``outer_period_s`` (default 900 s): it must be slow against the inner loops
  (paper: 3-10x bandwidth separation). The relay-tuned inner loops of the shipped rooms are a
  static gain behind one sample of delay with (nearly) pure integral action Ki = 1/(2K) per
  sample (:func:`tune_loops`): a closed-loop pole at 0.5 per sample, time constant about
  1.4 control periods (170 s at 120 s, 90 s at 60 s), so 900 s is 5-10x slower; the
  constructor refuses outer < 3 x control period, like
  :class:`twin.control.decomposition.CascadeVPD`;
* α coefficients from the equipment and the tariff (:func:`energy_coefficients`);
* the decomposition is the exact air-mode solver of eqs. (6)-(9) on arrays
  (:func:`solve_decomposition_air`), tested against the library's scalar exact solver and a
  brute-force grid.

Actuator mapping (both): compressors (cooling coil, dehumidifier) get the guard; a running
compressor runs at least its lowest stage (``MIN_STAGE = 0.25``, one of the four stages of a
typical multi-unit room); lights and CO2 follow the recipe (CO2 by a proportional rule, no
injection while outdoor air is being drawn); irrigation follows the recipe's events; vents and
screens (greenhouses) follow the economiser decision and a night energy-screen rule.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from twin import psychro
from twin.control.fast import act_kernel, decomposition_kernel
from twin.control.nn_tuner import NeuralGainTuner, SelfTuningPID
from twin.control.pid import gains_from_standard
from twin.control.precool import PreCooling
from twin.control.recipe_runtime import RecipeRuntime, ZoneTargets, nominal_setpoints
from twin.control.relay import RelayTuner, TuningError
from twin.errors import DomainError

__all__ = [
    "BaselinePolicy",
    "CascadePolicy",
    "LoopGains",
    "MIN_STAGE",
    "VecCompressorGuard",
    "VecFailsafe",
    "VecInterlock",
    "VecVelocityPID",
    "ZoneEquipment",
    "energy_coefficients",
    "make_policy",
    "solve_decomposition_air",
    "tune_loops",
]

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
#: Lowest stage of a running compressor [fraction of capacity]: one compressor of about six
#: (three packaged units with two stages each, as in the shipped flower rooms).
MIN_STAGE = 0.15
_A, _B, _C = psychro.MAGNUS_A_KPA, psychro.MAGNUS_B, psychro.MAGNUS_C_C
# action channel indices (twin.physics.ACTION_NAMES order)
HEAT, COOL, DEHUM, HUMID, CO2, LIGHT, VENT, SCREEN, FAN, IRR = range(10)
LOOPS = ("heat", "cool", "dehum", "hum")


# ----------------------------------------------------------------------------- PID on arrays
class VecVelocityPID:
    """Velocity-form PID (paper eqs. 10-11) on arrays of zones.

    The same equations, limits, conditional integration and first-sample rule (no derivative
    kick) as :class:`twin.control.pid.VelocityPID`, element-wise over zones.

    Parameters
    ----------
    kp, ki, kd : array_like, shape (n,)
        Per-sample gains [output unit / error unit], >= 0.
    dt_s : float
        Control period [s].
    n : int
        Number of zones.
    u_min, u_max : float
        Output limits.
    direction : {"direct", "reverse"} or sequence of them
        ``"direct"``: e = SP - PV; ``"reverse"``: e = PV - SP; one per element allowed (the
        policies stack their four loops into one array).
    """

    def __init__(self, kp, ki, kd, *, dt_s: float, n: int, u_min: float = 0.0, u_max: float = 1.0,
                 direction="direct") -> None:
        dirs = [direction] * int(n) if isinstance(direction, str) else list(direction)
        if len(dirs) != int(n) or any(d not in ("direct", "reverse") for d in dirs):
            raise DomainError(
                "direction: expected 'direct'/'reverse' (one, or one per element), found "
                f"{direction!r}"
            )
        if not u_min < u_max:
            raise DomainError(f"limits: expected u_min < u_max, found {u_min!r} >= {u_max!r}")
        self.n = int(n)
        self.dt_s = float(dt_s)
        self.u_min, self.u_max = float(u_min), float(u_max)
        self.sign = np.array([1.0 if d == "direct" else -1.0 for d in dirs])
        self.set_gains(kp, ki, kd)
        self.u = np.full(self.n, self.u_min)
        self.e1 = np.full(self.n, np.nan)
        self.e2 = np.full(self.n, np.nan)

    def set_gains(self, kp, ki, kd) -> None:
        """Replace the gains (bumpless: the state is kept)."""
        g = [np.broadcast_to(np.asarray(x, dtype=float), (self.n,)).copy() for x in (kp, ki, kd)]
        for name, a in zip(("kp", "ki", "kd"), g, strict=True):
            if not np.all(np.isfinite(a)) or np.any(a < 0):
                raise DomainError(f"{name}: expected finite gains >= 0, found {a.tolist()!r}")
        self.kp, self.ki, self.kd = g

    def step(self, sp: Array, pv: Array) -> Array:
        """One control period; returns u(k), shape (n,)."""
        e = self.sign * (np.asarray(sp, dtype=float) - np.asarray(pv, dtype=float))
        first = np.isnan(self.e1)
        e1 = np.where(first, e, self.e1)
        e2 = np.where(np.isnan(self.e2), e1, self.e2)
        u_pd = self.u + self.kp * (e - e1) + self.kd * (e - 2.0 * e1 + e2)
        du_i = self.ki * e
        block = ((u_pd >= self.u_max) & (du_i > 0)) | ((u_pd <= self.u_min) & (du_i < 0))
        self.u = np.clip(np.where(block, u_pd, u_pd + du_i), self.u_min, self.u_max)
        self.e2 = np.where(first, e, self.e1)
        self.e1 = e
        return self.u


# ----------------------------------------------------------------------------- protection
class VecCompressorGuard:
    """:class:`twin.control.protection.CompressorGuard` on arrays (min run / min off times)."""

    def __init__(self, n: int, *, min_run_s: float = 300.0, min_off_s: float = 180.0) -> None:
        self.min_run_s, self.min_off_s = float(min_run_s), float(min_off_s)
        self.on = np.zeros(n, dtype=bool)
        self._t_change = np.full(n, -np.inf)
        self.starts = np.zeros(n, dtype=np.int64)

    def step(self, demand: BoolArray, *, time_s: float) -> BoolArray:
        """Permitted compressor state at ``time_s`` [s] for each zone."""
        elapsed = time_s - self._t_change
        start = demand & ~self.on & (elapsed >= self.min_off_s)
        stop = ~demand & self.on & (elapsed >= self.min_run_s)
        self.on = (self.on | start) & ~stop
        self._t_change = np.where(start | stop, time_s, self._t_change)
        self.starts += start
        return self.on.copy()


class VecInterlock:
    """:class:`twin.control.protection.Interlock` on arrays: no heat+cool, no humidify+dehumidify.

    Same priority: the actuator already running keeps running; on a fresh conflict cooling
    beats heating and dehumidifying beats humidifying (the protection module's defaults).
    """

    def __init__(self, n: int) -> None:
        self._last = np.zeros((4, n))  # heat, cool, hum, dehum after the interlock
        self.conflicts = np.zeros(n, dtype=np.int64)

    @staticmethod
    def _pair(a, b, a_was, b_was, a_wins: bool):
        both = (a > 0) & (b > 0)
        keep_a = both & (a_was > 0) & (b_was == 0)
        keep_b = both & (b_was > 0) & (a_was == 0)
        fresh = both & ~keep_a & ~keep_b
        win_a = keep_a | (fresh & a_wins)
        win_b = keep_b | (fresh & (not a_wins))
        return np.where(win_b, 0.0, a), np.where(win_a, 0.0, b), both

    def step(self, *, heat: Array, cool: Array, humidify: Array, dehumidify: Array):
        """Resolve demands in [0, 1]; returns ``(heat, cool, humidify, dehumidify)`` arrays."""
        h, c, b1 = self._pair(heat, cool, self._last[0], self._last[1], a_wins=False)
        m, d, b2 = self._pair(humidify, dehumidify, self._last[2], self._last[3], a_wins=False)
        self.conflicts += b1.astype(np.int64) + b2.astype(np.int64)
        self._last = np.stack([h, c, m, d])
        return h, c, m, d


class VecFailsafe:
    """:class:`twin.control.protection.Failsafe` per zone on arrays (non-finite readings).

    A zone whose required readings (``t_air_c``, ``rh_pct``) are not finite holds the last
    outputs computed while they were healthy (or ``safe_default``); one alarm per sensor per
    loss episode (:attr:`alarms` counts them per zone). (Sample age is not checked: the
    simulated edge reads every sensor every period.)
    """

    sensors = ("t_air_c", "rh_pct")

    def __init__(self, n: int, *, safe_default: Array) -> None:
        self._safe = np.broadcast_to(np.asarray(safe_default, dtype=float), (n, 10)).copy()
        self.lost = np.zeros(n, dtype=bool)
        self._lost_s = np.zeros((len(self.sensors), n), dtype=bool)
        self.alarms = np.zeros(n, dtype=np.int64)

    def step(self, obs: Mapping[str, object], outputs: Array) -> Array:
        """Outputs to apply: ``outputs`` for healthy zones, the held ones for lost zones."""
        bad_s = np.stack([~np.isfinite(np.asarray(obs[s], dtype=float)) for s in self.sensors])
        self.alarms += (bad_s & ~self._lost_s).sum(axis=0)
        self._lost_s = bad_s
        bad = bad_s.any(axis=0)
        self.lost = bad
        out = np.where(bad[:, None], self._safe, outputs)
        self._safe = np.where(bad[:, None], self._safe, outputs)
        return out


# ----------------------------------------------------------------------------- decomposition
def _t_of_es(e_kpa: Array) -> Array:
    """Inverse of eq. (1): the temperature whose e_s is ``e_kpa`` [degC]."""
    x = np.log(np.maximum(e_kpa, 1e-12) / _A)
    return _C * x / (_B - x)


def _rh_star(t_c: Array, vpd: Array) -> Array:
    return 100.0 * (1.0 - vpd / (_A * np.exp(_B * t_c / (t_c + _C))))


def _drh_dt(t_c: Array, vpd: Array) -> Array:
    es = _A * np.exp(_B * t_c / (t_c + _C))
    return 100.0 * vpd * _B * _C / ((t_c + _C) ** 2 * es)


@dataclass(frozen=True)
class AirDecomposition:
    """Result of :func:`solve_decomposition_air` (arrays over zones)."""

    t_c: Array
    rh_pct: Array
    cost: Array
    feasible: BoolArray


def solve_decomposition_air(
    *, vpd_target_kpa, t_cur_c, rh_cur_pct, t_min_c, t_max_c, rh_min_pct, rh_max_pct,
    alpha_heat, alpha_cool, alpha_dehum, alpha_hum,
) -> AirDecomposition:
    """Exact air-mode solution of eqs. (6)-(9) for many zones at once.

    Compiled (:func:`twin.control.fast.decomposition_kernel`, one loop over zones) with the
    operations of :func:`solve_decomposition_air_reference` in the same order; its docstring
    describes the method. (The two agree to the last bit where numpy's ``exp``/``log`` are
    libm's, as on x86-64 without AVX-512; elsewhere to about one ulp.)
    """
    arrs = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (
        vpd_target_kpa, t_cur_c, rh_cur_pct, t_min_c, t_max_c, rh_min_pct, rh_max_pct,
        alpha_heat, alpha_cool, alpha_dehum, alpha_hum)))
    shape = arrs[0].shape
    flat = [np.ascontiguousarray(a, dtype=float).reshape(-1) for a in arrs]
    n = flat[0].size
    t, rh, cost = np.empty(n), np.empty(n), np.empty(n)
    feasible = np.empty(n, dtype=bool)
    decomposition_kernel(*flat, _A, _B, _C, t, rh, cost, feasible)
    return AirDecomposition(t_c=t.reshape(shape), rh_pct=rh.reshape(shape),
                            cost=cost.reshape(shape), feasible=feasible.reshape(shape))


def solve_decomposition_air_reference(
    *, vpd_target_kpa, t_cur_c, rh_cur_pct, t_min_c, t_max_c, rh_min_pct, rh_max_pct,
    alpha_heat, alpha_cool, alpha_dehum, alpha_hum,
) -> AirDecomposition:
    """Exact air-mode solution of eqs. (6)-(9) for many zones at once, with numpy (the
    reference of the compiled :func:`solve_decomposition_air`).

    Same candidates as :func:`twin.control.decomposition.solve_decomposition` (air mode): the
    feasible interval's ends (RH bounds as T bounds through the closed-form inverse of eq. 1),
    T_cur, T_rh (RH*(T_rh) = RH_cur, closed form) and the interior stationary point of the
    heating-and-dehumidifying piece, dRH*/dT = α_h/α_d (dRH*/dT = 100·VPD·B·C/((T+C)²e_s(T))
    is strictly decreasing: 16 bisections, then 4 Newton steps inside the bracket; the other
    pieces are monotone or concave).
    Ties prefer the candidate nearest T_cur. Where no T meets the target within the bounds
    (``feasible`` False) the result is T = clip(T_cur) and RH = RH*(T) clipped to its bounds.

    All arguments are arrays (broadcast to one shape) in degC, %, kPa and cost per K or %RH.
    """
    arrs = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (
        vpd_target_kpa, t_cur_c, rh_cur_pct, t_min_c, t_max_c, rh_min_pct, rh_max_pct,
        alpha_heat, alpha_cool, alpha_dehum, alpha_hum)))
    vpd, tc, rc, tmin, tmax, rmin, rmax, ah, ac, ad, am = (a.astype(float) for a in arrs)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_a = np.where(rmin < 100.0, _t_of_es(vpd / (1.0 - rmin / 100.0)), np.inf)
        t_b = np.where(rmax < 100.0, _t_of_es(vpd / (1.0 - rmax / 100.0)), np.inf)
        t_rh = np.where(rc < 100.0, _t_of_es(vpd / np.maximum(1.0 - rc / 100.0, 1e-12)), np.inf)
    lo = np.maximum(tmin, t_a)
    hi = np.minimum(tmax, t_b)
    feasible = lo <= hi
    lo_f = np.where(feasible, lo, tmin)
    hi_f = np.where(feasible, hi, tmin)

    def cost(t: Array) -> Array:
        r = _rh_star(t, vpd)
        return (ah * np.maximum(t - tc, 0.0) + ac * np.maximum(tc - t, 0.0)
                + ad * np.maximum(rc - r, 0.0) + am * np.maximum(r - rc, 0.0))

    cands = [lo_f, hi_f]
    inside_cur = (lo_f < tc) & (tc < hi_f)
    cands.append(np.where(inside_cur, tc, lo_f))
    inside_rh = (lo_f <= t_rh) & (t_rh <= hi_f)
    cands.append(np.where(inside_rh, t_rh, lo_f))
    # heating + dehumidifying piece: (max(T_cur, lo), min(T_rh, hi))
    p0 = np.maximum(tc, lo_f)
    p1 = np.minimum(np.where(np.isfinite(t_rh), t_rh, hi_f), hi_f)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(ad > 0, ah / ad, np.inf)
    has = (p1 > p0) & (ad > 0) & (_drh_dt(p0, vpd) >= ratio) & (_drh_dt(p1, vpd) <= ratio)
    x_all = lo_f.copy()
    if has.any():
        # the root search only where the piece has a root (element-wise: the same numbers as
        # over all zones, whose other results would be discarded)
        sel = np.flatnonzero(has) if has.ndim else ()
        a_, b_, rr, vs = p0[sel].copy(), p1[sel], ratio[sel], vpd[sel]
        for _ in range(16):
            mid = 0.5 * (a_ + b_)
            up = _drh_dt(mid, vs) > rr  # root lies to the right
            a_ = np.where(up, mid, a_)
            b_ = np.where(up, b_, mid)
        # Newton on g(T) = dRH*/dT - ratio, kept inside the bracket:
        # g'(T) = -dRH*/dT (2/(T+C) + B C/(T+C)^2)
        x = 0.5 * (a_ + b_)
        for _ in range(4):
            d1 = _drh_dt(x, vs)
            d2 = -d1 * (2.0 / (x + _C) + _B * _C / (x + _C) ** 2)
            x = np.clip(x - (d1 - rr) / d2, a_, b_)
        x_all[sel] = x
    cands.append(x_all)
    ct = np.stack(cands)
    cc = np.stack([cost(t) for t in cands])
    best = cc.min(axis=0)
    tie = cc <= best + 1e-12 * (1.0 + np.abs(best))
    dist = np.where(tie, np.abs(ct - tc), np.inf)
    k = np.argmin(dist, axis=0)
    idx = np.arange(ct.shape[1]) if ct.ndim == 2 else ()
    t_best = ct[k, idx] if ct.ndim == 2 else ct[k]
    c_best = cc[k, idx] if ct.ndim == 2 else cc[k]
    t_fb = np.clip(tc, tmin, tmax)
    t_out = np.where(feasible, t_best, t_fb)
    rh_out = np.where(feasible, _rh_star(t_out, vpd), np.clip(_rh_star(t_fb, vpd), rmin, rmax))
    return AirDecomposition(t_c=t_out, rh_pct=rh_out, cost=np.where(feasible, c_best, np.nan),
                            feasible=feasible)


# ----------------------------------------------------------------------------- equipment facts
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
        """Read capacities, COPs and conductances (see :func:`energy_coefficients`)."""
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
                    vent = True
                elif e.type == "screen":
                    screen = True
            vals["has_heat"].append(qh > 0)
            vals["has_cool"].append(qc > 0)
            vals["has_dehum"].append(dh_kg > 0)
            vals["has_hum"].append(hm_kg > 0)
            vals["has_econ"].append(econ)
            vals["has_vent"].append(vent)
            vals["has_screen"].append(screen)
            vals["econ_high_limit_c"].append(hl if math.isfinite(hl) else 24.0)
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
            es25 = _A * math.exp(_B * 25.0 / (25.0 + _C))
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


def energy_coefficients(eq: ZoneEquipment, *, price_usd_kwh: float, gas_usd_kwh: float):
    """α coefficients of eq. (6) per zone [USD per K·h and USD per %RH·h].

    * α_h = G·p_h, α_c = G·p_el/COP_c, with G [kW/K] the zone's conductance to outdoors
      (envelope UA + ground UA + infiltration ρ c_p V ACH/3600): the heating or cooling power
      needed to hold T one kelvin away, per hour; p_h = gas price / efficiency for fuel-fired
      heat, electricity price / COP_h otherwise (rated COP from the equipment spec).
    * α_d = M·3600·p_el·w_d, α_m = M·3600·p_el·w_m, with M [kg/s per %RH] the extra vapour to
      remove (add) to hold RH one % lower (higher): infiltration exchange plus the change of
      transpiration (Penman-Monteith, ρc_p/(λγ(r_s+r_b)) per m² leaf, times LAI x canopy area)
      at 25 °C, and w_d, w_m [kWh/kg] the dehumidifier's (humidifier's) rated power / capacity;
      without a dehumidifier the cooling coil removes it at λ/COP_c.

    Returns ``(alpha_heat, alpha_cool, alpha_dehum, alpha_hum)`` arrays.
    """
    g_kw = eq.g_thermal_w_k / 1000.0
    p_heat = np.where(eq.heat_fuel, gas_usd_kwh / eq.eff_heat, price_usd_kwh / eq.eff_heat)
    a_h = g_kw * p_heat
    a_c = g_kw * price_usd_kwh / eq.cop_cool
    kwh_per_kg_d = np.where(np.isfinite(eq.dehum_j_per_kg), eq.dehum_j_per_kg,
                            2.45e6 / eq.cop_cool) / 3.6e6
    kwh_per_kg_m = np.where(np.isfinite(eq.hum_j_per_kg), eq.hum_j_per_kg, 0.0) / 3.6e6
    a_d = eq.m_rh_kg_s_per_pct * 3600.0 * price_usd_kwh * kwh_per_kg_d
    a_m = eq.m_rh_kg_s_per_pct * 3600.0 * price_usd_kwh * kwh_per_kg_m
    return a_h, a_c, a_d, a_m


# ----------------------------------------------------------------------------- tuning
@dataclass(frozen=True)
class LoopGains:
    """Standard-form PID parameters per loop and zone, from the relay procedure.

    Attributes
    ----------
    kp, ti_s, td_s : dict of str to ndarray
        Per loop (``heat``, ``cool``, ``dehum``, ``hum``): Kp [fraction/K or fraction/%RH],
        Ti [s], Td [s] per zone.
    tu_s : dict of str to ndarray
        Relay period per loop and zone [s] (NaN where the fallback was used).
    tuned : dict of str to ndarray of bool
        Whether the relay experiment was accepted (False: the documented fallback gains).
    tuning_time_s : dict of str to ndarray
        Simulated tuning time [s].
    """

    kp: dict[str, Array]
    ti_s: dict[str, Array]
    td_s: dict[str, Array]
    tu_s: dict[str, Array] = field(default_factory=dict)
    tuned: dict[str, BoolArray] = field(default_factory=dict)
    tuning_time_s: dict[str, Array] = field(default_factory=dict)

    def per_sample(self, loop: str, *, dt_s: float) -> tuple[Array, Array, Array]:
        """Per-sample (Kp, Ki, Kd) of eq. (10) for a loop run every ``dt_s``."""
        out = [gains_from_standard(kp=float(k), ti_s=float(ti), td_s=float(td), dt_s=dt_s)
               for k, ti, td in zip(self.kp[loop], self.ti_s[loop], self.td_s[loop], strict=True)]
        a = np.array(out)
        return a[:, 0], a[:, 1], a[:, 2]


#: Fallback standard-form gains where a relay experiment does not converge (a zone without the
#: actuator, or a loop that cannot cross its setpoint in the test condition): a slow PI, about
#: full output per 4 K (T loops) or 20 %RH (RH loops), Ti = 15 min.
FALLBACK = {"heat": (0.25, 900.0), "cool": (0.25, 900.0), "dehum": (0.05, 900.0),
            "hum": (0.05, 900.0)}


def tune_loops(
    facility,
    *,
    control_period_s: float = 60.0,
    zone_ids: list[str] | None = None,
    max_time_s: float = 4.0 * 3600.0,
    tolerance: float = 0.05,
) -> LoopGains:
    """Relay auto-tuning of the four loops of every zone, on the twin's own zone physics.

    Each loop is tuned in a test condition where its actuator can move the process both ways:
    cooling with the lights on at 32 °C outdoors, heating with the lights off at 0 °C,
    dehumidifying and humidifying with the lights off (with the lights on the flower rooms'
    transpiration exceeds the dehumidifiers' capacity, so the dehumidifier alone cannot
    cross its setpoint),
    around 24 °C / 60 %RH (50 %RH for humidifying). Procedure per loop, all zones at once:

    1. 60 min under a PI loop to find the bias (the mean output over the last 10 min holds
       the process at the setpoint);
    2. a relay experiment, one :class:`~twin.control.relay.RelayTuner` per zone, sampled at the
       control period (so the sample-and-hold delay of the real loop is in the experiment),
       rule ``"auto"`` (ZN, or SIMC when the fitted L/T is large). The rooms' air responds
       within one 60 s sample, so a full on/off relay oscillates at the Nyquist period and
       cannot be fitted; a small relay (h <= 0.1) with hysteresis (0.1 K / 0.3 %RH) gives a
       regular cycle of several samples. Zones not accepted get up to two more tries with a
       smaller relay and a wider hysteresis ((0.05, 3x), (0.03, 6x)), which lengthen the
       cycle.

    Zones without the actuator, whose bias saturates (the actuator cannot hold the setpoint in
    the test condition), or whose experiments are not accepted within ``max_time_s`` get
    :data:`FALLBACK` and ``tuned = False``.
    """
    from twin.physics import ZoneModel, ZoneWeather, initial_state
    from twin.physics.facility import params_from_facility
    from twin.physics.layout import OUTPUT_NAMES

    fp = params_from_facility(facility)
    ids = fp.zone_ids if zone_ids is None else list(zone_ids)
    order = np.array([fp.zone_ids.index(z) for z in ids])
    n_all = len(fp.zone_ids)
    eq = ZoneEquipment.from_facility(facility, list(fp.zone_ids))
    dt = 10.0
    hold = int(round(control_period_s / dt))
    i_t, i_rh = OUTPUT_NAMES.index("t_air_c"), OUTPUT_NAMES.index("rh_pct")
    setups = {
        "cool": dict(ch=COOL, light=1.0, t_out=32.0, rh_out=30.0, pv=i_t, sp=24.0, rh0=60.0,
                     sign=-1.0, kp=0.3, eps=0.1, has=eq.has_cool),
        "heat": dict(ch=HEAT, light=0.0, t_out=0.0, rh_out=60.0, pv=i_t, sp=24.0, rh0=60.0,
                     sign=1.0, kp=0.3, eps=0.1, has=eq.has_heat),
        "dehum": dict(ch=DEHUM, light=0.0, t_out=24.0, rh_out=60.0, pv=i_rh, sp=60.0, rh0=60.0,
                      sign=-1.0, kp=0.05, eps=0.3, has=eq.has_dehum),
        "hum": dict(ch=HUMID, light=0.0, t_out=10.0, rh_out=20.0, pv=i_rh, sp=50.0, rh0=50.0,
                    sign=1.0, kp=0.05, eps=0.3, has=eq.has_hum),
    }
    gains: dict[str, dict[str, Array]] = {k: {} for k in ("kp", "ti", "td", "tu", "ok", "tt")}
    for loop, s in setups.items():
        ch, sp, sign = s["ch"], s["sp"], s["sign"]
        res: list = [None] * n_all
        static: dict[int, float] = {}
        bias = np.zeros(n_all)
        for h_max, eps_mult in ((0.1, 1.0), (0.05, 3.0), (0.03, 6.0)):
            todo = [j for j in range(n_all) if s["has"][j] and res[j] is None]
            if not todo:
                break
            st = initial_state(fp.params, t_air_c=24.0, rh_pct=s["rh0"])
            model = ZoneModel(fp.params, adjacency=fp.adjacency, dt_s=dt, state=st)
            w = ZoneWeather.constant(n_steps=hold, n_zones=n_all, t_out_c=s["t_out"],
                                     rh_out_pct=s["rh_out"])
            a = np.zeros((n_all, 10))
            a[:, LIGHT] = s["light"]
            pv = np.full(n_all, sp)
            t_air = np.full(n_all, 24.0)

            def helper(a: Array, t_air: Array, loop: str = loop) -> None:
                # during the RH experiments a proportional T loop holds the air near 24 degC
                if loop == "dehum":
                    a[:, COOL] = np.clip((t_air - 24.0) * 0.5 + 0.5, 0.0, 1.0) * eq.has_cool
                elif loop == "hum":
                    a[:, HEAT] = np.clip((24.0 - t_air) * 0.5 + 0.3, 0.0, 1.0) * eq.has_heat

            us = []
            u_i = np.full(n_all, 0.5)
            for _ in range(60):
                err = sign * (sp - pv)
                u_i = np.clip(u_i + 0.3 * s["kp"] * err, 0.0, 1.0)
                u = np.clip(u_i + s["kp"] * err, 0.0, 1.0)
                us.append(u)
                a[:, ch] = u * s["has"]
                helper(a, t_air)
                out, _ = model.advance(a, w, n_steps=hold, record_every=hold)
                pv, t_air = out[0, -1, :, s["pv"]], out[0, -1, :, i_t]
            bias = np.mean(us[-10:], axis=0)
            tuners: dict[int, RelayTuner] = {}
            for j in todo:
                h = min(h_max, bias[j], 1.0 - bias[j])
                if h < 0.03:
                    continue
                tuners[j] = RelayTuner(setpoint=sp, bias=float(bias[j]), amplitude=h,
                                       hysteresis=s["eps"] * eps_mult, dt_s=control_period_s,
                                       direction="direct" if sign > 0 else "reverse",
                                       tolerance=tolerance, max_time_s=max_time_s)
            live = set(tuners)
            hist: dict[int, list[float]] = {j: [] for j in tuners}
            while live:
                for j in list(live):
                    hist[j].append(float(pv[j]))
                    try:
                        a[j, ch] = tuners[j].step(float(pv[j]))
                    except TuningError:
                        live.discard(j)
                        a[j, ch] = bias[j]
                        # static-gain estimate from the last cycles: |dPV| per unit output
                        tail = np.asarray(hist[j][-20:])
                        static[j] = 0.5 * float(tail.max() - tail.min()) / tuners[j].amplitude
                        continue
                    if tuners[j].done:
                        res[j] = tuners[j].result
                        live.discard(j)
                helper(a, t_air)
                out, _ = model.advance(a, w, n_steps=hold, record_every=hold)
                pv, t_air = out[0, -1, :, s["pv"]], out[0, -1, :, i_t]
        vals = np.zeros((6, n_all))
        for j in range(n_all):
            r = res[j]
            if r is not None:
                vals[:, j] = (r.kp, r.ti_s, r.td_s, r.tu_s, 1.0, r.tuning_time_s)
            elif j in static and static[j] > 0:
                # the relay cycled at the Nyquist period: at this sampling the loop is a
                # static gain K with one sample of delay; SIMC with T -> 0, L = dt gives pure
                # integral action Ki = 1/(2K) per sample; a small Kp = 0.1/K is kept
                k_st = static[j]
                kp_f = 0.1 / k_st
                vals[:, j] = (kp_f, kp_f * control_period_s * 2.0 * k_st, 0.0, math.nan, 0.0,
                              math.nan)
            else:
                vals[:, j] = (*FALLBACK[loop], 0.0, math.nan, 0.0, math.nan)
        for key, row in zip(("kp", "ti", "td", "tu", "ok", "tt"), vals, strict=True):
            gains[key][loop] = row[order]
    return LoopGains(kp=gains["kp"], ti_s=gains["ti"], td_s=gains["td"], tu_s=gains["tu"],
                     tuned={k: v.astype(bool) for k, v in gains["ok"].items()},
                     tuning_time_s=gains["tt"])


# ----------------------------------------------------------------------------- policies
class _ZonePolicy:
    """Machinery shared by both policies (loops, protection, recipe actuators)."""

    name = "base"
    #: Deadbands: T ±1.5 K, RH ±3 %RH around the setpoints (module docstring).
    db_t_k = 1.5
    db_rh_pct = 3.0

    def __init__(
        self,
        facility,
        *,
        gains: LoopGains,
        zone_ids: list[str] | None = None,
        control_period_s: float = 60.0,
        lights_on_local_h: float = 19.0,
    ) -> None:
        ids = [z.id for z in facility.zones] if zone_ids is None else list(zone_ids)
        self.facility = facility
        self.zone_ids = ids
        self.n = len(ids)
        self.dt_s = float(control_period_s)
        self.runtime = RecipeRuntime(facility, lights_on_local_h=lights_on_local_h,
                                     control_period_s=control_period_s, zone_ids=ids)
        self.eq = ZoneEquipment.from_facility(facility, ids)
        self.gains = gains
        # the four loops stacked into one array: heat, cool, dehum, hum (n each)
        ks = [gains.per_sample(lp, dt_s=self.dt_s) for lp in LOOPS]
        self.pid = VecVelocityPID(
            *(np.concatenate([k[i] for k in ks]) for i in range(3)), dt_s=self.dt_s,
            n=4 * self.n, direction=[d for d in ("direct", "reverse", "reverse", "direct")
                                     for _ in range(self.n)])
        self.guard_cool = VecCompressorGuard(self.n)
        self.guard_dehum = VecCompressorGuard(self.n)
        self.interlock = VecInterlock(self.n)
        self.failsafe = VecFailsafe(self.n, safe_default=np.zeros(10))
        self.gas_usd_kwh = float(facility.tariff.gas_usd_kwh)
        self.t_sp = np.full(self.n, np.nan)
        self.rh_sp = np.full(self.n, np.nan)
        self.targets: ZoneTargets | None = None
        # zones without a recipe (spec ``setpoints``): the four loops hold the band's edges,
        # a margin inside (1 K / 2 %RH, the inner loops' swing, as the cascade keeps from recipe
        # bounds; at most a quarter of the band)
        rt = self.runtime
        self._band4 = np.tile(rt.band, 4) if rt.band.any() else None
        m_t = np.minimum(1.0, 0.25 * (rt.band_t_max_c - rt.band_t_min_c))
        m_rh = np.minimum(2.0, 0.25 * (rt.band_rh_max_pct - rt.band_rh_min_pct))
        self._band_sp = np.concatenate([rt.band_t_min_c + m_t, rt.band_t_max_c - m_t,
                                        rt.band_rh_max_pct - m_rh, rt.band_rh_min_pct + m_rh])
        # zones with ``conditioned = false`` get no actions
        self._off = ~rt.conditioned if not rt.conditioned.all() else None
        self._no_mode = np.zeros(self.n, dtype=bool)  # mode arrays of the baseline (unused)

    # hooks ----------------------------------------------------------------------------------
    def setpoints(self, obs, tg: ZoneTargets) -> tuple[Array, Array]:
        raise NotImplementedError

    def economiser_ok(self, obs, tg: ZoneTargets) -> BoolArray:
        raise NotImplementedError

    def coordinate(self, heat: Array, dehum: Array, tg: ZoneTargets, t_air: Array) -> Array:
        return heat

    def loop_setpoints(self, t_sp: Array, rh_sp: Array, t_air: Array, rh: Array) -> Array:
        """Setpoints of the stacked loops (heat, cool, dehum, hum): a symmetric deadband."""
        return np.concatenate([t_sp - self.db_t_k, t_sp + self.db_t_k, rh_sp + self.db_rh_pct,
                               rh_sp - self.db_rh_pct])

    def after(self, heat: Array, cool: Array, hum: Array, dehum: Array) -> None:
        """Hook called with the applied outputs."""

    _nn: list | None = None

    # ----------------------------------------------------------------------------------------
    def act(self, obs: Mapping[str, object]) -> Array:
        """Actions ``(n_zones, 10)`` in [0, 1] for the control period starting at ``obs``.

        The per-period arithmetic runs compiled (:func:`twin.control.fast.act_kernel`, one loop
        over zones); it computes exactly what :meth:`act_reference` computes with numpy.
        Subclasses that override a hook, the NN-tuned cooling loop, and facilities with zones
        without a recipe (setpoint bands, unconditioned zones) use :meth:`act_reference`.
        """
        if (self._nn is not None or self._band4 is not None or self._off is not None
                or type(self) not in (BaselinePolicy, CascadePolicy)):
            return self.act_reference(obs)
        tg = self.runtime.targets(obs)
        self.targets = tg
        t_air = np.asarray(obs["t_air_c"], dtype=float)
        rh = np.asarray(obs["rh_pct"], dtype=float)
        t_sp, rh_sp = self.setpoints(obs, tg)
        self.t_sp, self.rh_sp = t_sp, rh_sp
        cascade = isinstance(self, CascadePolicy)
        t_out = float(obs["t_out_c"])  # type: ignore[arg-type]
        if cascade and self.economiser == "differential":  # type: ignore[attr-defined]
            econ_kind = 1
            rh_out = float(obs["rh_out_pct"])  # type: ignore[arg-type]
            e_out = _A * math.exp(_B * t_out / (t_out + _C)) * rh_out / 100.0
        else:
            econ_kind, e_out = 0, 0.0
        if cascade and self._mode_cool is None:  # type: ignore[attr-defined]
            t_ok = np.where(np.isfinite(t_air), t_air, 24.0)
            rh_ok = np.where(np.isfinite(rh), rh, 60.0)
            self._mode_cool = t_ok > t_sp  # type: ignore[attr-defined]
            self._mode_dehum = rh_ok > rh_sp  # type: ignore[attr-defined]
        modes = (self._mode_cool, self._mode_dehum) if cascade else (  # type: ignore[attr-defined]
            self._no_mode, self._no_mode)
        eq, pid, gc, gd, il, fs = (self.eq, self.pid, self.guard_cool, self.guard_dehum,
                                   self.interlock, self.failsafe)
        out = np.empty((self.n, 10))
        act_kernel(
            cascade, econ_kind, t_air, rh, np.asarray(obs["co2_ppm"], dtype=float),
            t_out, float(obs["time_s"]),  # type: ignore[arg-type]
            np.asarray(t_sp, dtype=float), np.asarray(rh_sp, dtype=float), self.db_t_k,
            self.db_rh_pct, tg.t_min_c, tg.vent_max, tg.light_frac, tg.co2_ppm,
            tg.irrigation_frac, tg.screen_close, tg.is_day, e_out, _A, _B, _C,
            eq.has_heat, eq.has_cool, eq.has_dehum, eq.has_hum, eq.has_econ, eq.has_vent,
            eq.has_screen, eq.econ_high_limit_c,
            pid.kp, pid.ki, pid.kd, pid.sign, pid.u, pid.e1, pid.e2, pid.u_min, pid.u_max,
            modes[0], modes[1], il._last, il.conflicts,
            gc.on, gc._t_change, gc.starts, gd.on, gd._t_change, gd.starts,
            gc.min_run_s, gc.min_off_s, MIN_STAGE,
            fs._safe, fs.lost, fs._lost_s, fs.alarms, out)
        return out

    def act_reference(self, obs: Mapping[str, object]) -> Array:
        """:meth:`act` written with numpy over zones: the reference the compiled path is tested
        against, and the path of subclasses that override a hook and of the NN-tuned loop."""
        tg = self.runtime.targets(obs)
        self.targets = tg
        t_air = np.asarray(obs["t_air_c"], dtype=float)
        rh = np.asarray(obs["rh_pct"], dtype=float)
        t_ok = np.where(np.isfinite(t_air), t_air, 24.0)
        rh_ok = np.where(np.isfinite(rh), rh, 60.0)
        t_sp, rh_sp = self.setpoints(obs, tg)
        self.t_sp, self.rh_sp = t_sp, rh_sp
        eq = self.eq
        n = self.n
        sp = self.loop_setpoints(t_sp, rh_sp, t_ok, rh_ok)
        if self._band4 is not None:
            sp = np.where(self._band4, self._band_sp, sp)
        pv = np.concatenate([t_ok, t_ok, rh_ok, rh_ok])
        u = self.pid.step(sp, pv).copy()
        if self._nn is not None:
            u[n:2 * n] = self.nn_cool(sp[n:2 * n], t_ok)
        heat = u[:n] * eq.has_heat
        u_cool = u[n:2 * n] * (eq.has_cool | eq.has_econ)
        dehum = u[2 * n:3 * n] * eq.has_dehum
        hum = u[3 * n:] * eq.has_hum
        econ = self.economiser_ok(obs, tg) & eq.has_econ
        fan = np.where(econ, np.minimum(1.0, 2.0 * u_cool), 0.0) * np.minimum(tg.vent_max, 1.0)
        cool = np.where(econ, np.maximum(0.0, 2.0 * u_cool - 1.0), u_cool) * eq.has_cool
        heat = self.coordinate(heat, dehum, tg, t_ok)
        heat, cool, hum, dehum = self.interlock.step(heat=heat, cool=cool, humidify=hum,
                                                     dehumidify=dehum)
        time_s = float(obs["time_s"])  # type: ignore[arg-type]
        on_c = self.guard_cool.step(cool > 0.01, time_s=time_s)
        cool = np.where(on_c, np.maximum(cool, MIN_STAGE), 0.0) * eq.has_cool
        on_d = self.guard_dehum.step(dehum > 0.01, time_s=time_s)
        dehum = np.where(on_d, np.maximum(dehum, MIN_STAGE), 0.0) * eq.has_dehum
        # the interlock again after the guard (a guard-held cooling stage beats fresh heating)
        heat = np.where(cool > 0, 0.0, heat)
        hum = np.where(dehum > 0, 0.0, hum)
        self.after(heat, cool, hum, dehum)
        a = np.zeros((self.n, 10))
        a[:, HEAT], a[:, COOL], a[:, DEHUM], a[:, HUMID] = heat, cool, dehum, hum
        a[:, LIGHT] = tg.light_frac
        co2 = np.asarray(obs["co2_ppm"], dtype=float)
        outdoor_air = fan > 0.05
        a[:, CO2] = np.where(np.isnan(tg.co2_ppm) | outdoor_air, 0.0,
                             np.clip((np.nan_to_num(tg.co2_ppm) - co2) / 200.0, 0.0, 1.0))
        a[:, FAN] = np.where(eq.has_vent, 0.0, fan)
        a[:, VENT] = np.where(eq.has_vent, np.minimum(np.where(econ, np.minimum(1.0, 2.0 * u_cool),
                                                               0.0), tg.vent_max), 0.0)
        night_cold = (~tg.is_day) & (float(obs["t_out_c"]) < t_ok - 5.0)  # type: ignore[arg-type]
        screen = np.where(np.isnan(tg.screen_close), night_cold.astype(float), tg.screen_close)
        a[:, SCREEN] = np.where(eq.has_screen, screen, 0.0)
        a[:, IRR] = tg.irrigation_frac
        if self._off is not None:
            a[self._off] = 0.0
        a = self.failsafe.step(obs, np.clip(a, 0.0, 1.0))
        return a


class BaselinePolicy(_ZonePolicy):
    """Conventional static-setpoint control (issue #4 item 6); choices in the module docstring."""

    name = "baseline"

    def setpoints(self, obs, tg: ZoneTargets) -> tuple[Array, Array]:
        return nominal_setpoints(tg)

    def economiser_ok(self, obs, tg: ZoneTargets) -> BoolArray:
        """Fixed dry-bulb high limit (ASHRAE 90.1-2019 Table 6.5.1.1.3), outdoor below indoor."""
        t_out = float(obs["t_out_c"])  # type: ignore[arg-type]
        t_air = np.asarray(obs["t_air_c"], dtype=float)
        return (t_out < self.eq.econ_high_limit_c) & (t_out < t_air - 1.0)


class CascadePolicy(_ZonePolicy):
    """Cascading VPD control on the twin: decomposition outer loop, PID inner loops.

    Parameters
    ----------
    facility, gains, zone_ids, control_period_s, lights_on_local_h
        As for :class:`BaselinePolicy`.
    outer_period_s : float
        Outer-loop period [s] (>= 3 control periods; default 900 s, module notes).
    vpd_float : bool
        Use the energy-optimal decomposition (True) or the baseline's fixed nominal setpoints
        (False; ablation of the "VPD float" mechanism).
    economiser : {"differential", "dry_bulb"}
        Outdoor-air logic: the cascade's (cooler and no wetter) or the baseline's (ablation).
    precool : PreCooling or None
        Predictive pre-cooling / load shifting (:mod:`twin.control.precool`); None = off.
    forecast : callable, optional
        ``forecast(horizon_s=...) -> dict`` (e.g. ``FacilityEnv.forecast``) for pre-cooling.
    nn_tuning : bool
        Replace the cooling loop's fixed relay gains by the 7-3-3 self-tuner (eqs. 12-13),
        gains bounded to the relay gains ± 50 % (Sec. III-D), η = 0.02 (the value measured in
        ``docs/control.md`` not to worsen tracking). One scalar tuner per zone (slower).
    """

    name = "cascade"

    def __init__(
        self,
        facility,
        *,
        gains: LoopGains,
        zone_ids: list[str] | None = None,
        control_period_s: float = 60.0,
        lights_on_local_h: float = 19.0,
        outer_period_s: float = 900.0,
        vpd_float: bool = True,
        economiser: Literal["differential", "dry_bulb"] = "differential",
        precool: PreCooling | None = None,
        forecast=None,
        nn_tuning: bool = False,
    ) -> None:
        super().__init__(facility, gains=gains, zone_ids=zone_ids,
                         control_period_s=control_period_s, lights_on_local_h=lights_on_local_h)
        if outer_period_s < 3.0 * control_period_s:
            raise DomainError(
                f"outer_period_s: expected >= 3 x control_period_s = {3 * control_period_s:g} s "
                f"(cascade bandwidth separation), found {outer_period_s:g} s"
            )
        if economiser not in ("differential", "dry_bulb"):
            raise DomainError(
                f"economiser: expected 'differential' or 'dry_bulb', found {economiser!r}")
        self.outer_period_s = float(outer_period_s)
        self.vpd_float = bool(vpd_float)
        self.economiser = economiser
        self.precool = precool
        self.forecast = forecast
        self.nn_tuning = bool(nn_tuning)
        self._next_outer = -math.inf
        self._held: tuple[Array, Array] | None = None
        self._held_key: Array | None = None
        self._held_src: tuple | None = None
        self._held_nan = False
        self.solves = 0
        self.infeasible = 0
        self._mode_cool: BoolArray | None = None
        self._mode_dehum: BoolArray | None = None
        self._nn: list[SelfTuningPID] | None = None
        if self.nn_tuning:
            kp, ki, kd = gains.per_sample("cool", dt_s=self.dt_s)
            self._nn = []
            for j in range(self.n):
                k0 = np.array([kp[j], ki[j], kd[j]])
                tuner = NeuralGainTuner(
                    k0=k0, k_max=3.0 * np.maximum(k0, 1e-6), delta_max=0.5 * k0,
                    learning_rate=0.02, plant_sign=-1, direction="reverse",
                    input_scale=[1.0, 1.0, 1.0, 1.0, 30.0, 30.0, 1.0], seed=j)
                self._nn.append(SelfTuningPID(tuner, dt_s=self.dt_s, u_min=0.0, u_max=1.0,
                                              direction="reverse"))

    def nn_cool(self, sp: Array, t_air: Array) -> Array:
        """Cooling-loop outputs of the per-zone self-tuning PIDs."""
        assert self._nn is not None
        return np.array([c.step(float(s), float(t)) for c, s, t in zip(self._nn, sp, t_air,
                                                                        strict=True)])

    def setpoints(self, obs, tg: ZoneTargets) -> tuple[Array, Array]:
        t = float(obs["time_s"])  # type: ignore[arg-type]
        src = (tg.vpd_kpa, tg.t_min_c, tg.t_max_c, tg.rh_min_pct, tg.rh_max_pct)
        h = self._held_src
        if h is not None and not self._held_nan and src[0] is h[0] and src[1] is h[1] \
                and src[2] is h[2] and src[3] is h[3] and src[4] is h[4]:
            # the runtime handed over the very arrays of the last period (it never writes to
            # them): the key is unchanged without comparing it
            key, changed = self._held_key, False
        else:
            key = np.concatenate(src)
            changed = self._held_key is None or not np.array_equal(key, self._held_key)
            self._held_nan = bool(np.isnan(key).any())
        self._held_src = src
        if not self.vpd_float:
            t_sp, rh_sp = nominal_setpoints(tg)
        elif self._held is None or t >= self._next_outer or changed:
            t_air = np.asarray(obs["t_air_c"], dtype=float)
            rh = np.asarray(obs["rh_pct"], dtype=float)
            t_cur = np.where(np.isfinite(t_air), t_air, 0.5 * (tg.t_min_c + tg.t_max_c))
            rh_cur = np.where(np.isfinite(rh), rh, 0.5 * (tg.rh_min_pct + tg.rh_max_pct))
            price = float(obs["price_usd_kwh"])  # type: ignore[arg-type]
            ah, ac, ad, am = energy_coefficients(self.eq, price_usd_kwh=price,
                                                 gas_usd_kwh=self.gas_usd_kwh)
            # a recipe bound is a hard limit: keep the inner loops' deadband inside it
            res = solve_decomposition_air(
                vpd_target_kpa=tg.vpd_kpa, t_cur_c=t_cur, rh_cur_pct=rh_cur,
                t_min_c=tg.t_min_c + self.margin_t_k, t_max_c=tg.t_max_c - self.margin_t_k,
                rh_min_pct=tg.rh_min_pct + self.margin_rh_pct,
                rh_max_pct=tg.rh_max_pct - self.margin_rh_pct,
                alpha_heat=ah, alpha_cool=ac, alpha_dehum=ad, alpha_hum=am)
            self.solves += self.n
            self.infeasible += int((~res.feasible).sum())
            self._held = (res.t_c, res.rh_pct)
            self._next_outer = t + self.outer_period_s
            t_sp, rh_sp = self._held
        else:
            t_sp, rh_sp = self._held
        self._held_key = key
        pc = self.precool
        # PreCooling.shift_k is np.full(n, plan(t)) (zeros when disabled); a zero shift leaves the
        # setpoints as they are
        off = pc.plan(t, forecast=self.forecast) if pc is not None and pc.enabled else 0.0
        if off != 0.0:
            # the same offset on the same (never written) arrays gives the same setpoints: reuse
            ck = (t_sp, rh_sp, tg.t_min_c, tg.t_max_c, tg.vpd_kpa, tg.rh_min_pct, tg.rh_max_pct)
            c = self._shift_cache
            if type(pc) is PreCooling and c is not None and c[0] == off and all(
                    x is y for x, y in zip(c[1], ck, strict=True)):
                return c[2]
            shift = pc.shift_k(obs, forecast=self.forecast, n=self.n)  # type: ignore[union-attr]
            t_new = np.clip(t_sp + shift, tg.t_min_c + self.margin_t_k,
                            tg.t_max_c - self.margin_t_k)
            # keep the VPD target: RH follows T on the constraint curve (eq. 8)
            rh_new = np.clip(_rh_star(t_new, tg.vpd_kpa), tg.rh_min_pct, tg.rh_max_pct)
            t_sp, rh_sp = np.where(shift != 0, t_new, t_sp), np.where(shift != 0, rh_new, rh_sp)
            self._shift_cache = (off, ck, (t_sp, rh_sp))
        return t_sp, rh_sp

    _shift_cache: tuple | None = None

    def economiser_ok(self, obs, tg: ZoneTargets) -> BoolArray:
        if self.economiser == "dry_bulb":
            return BaselinePolicy.economiser_ok(self, obs, tg)  # type: ignore[arg-type]
        t_out = float(obs["t_out_c"])  # type: ignore[arg-type]
        rh_out = float(obs["rh_out_pct"])  # type: ignore[arg-type]
        t_air = np.asarray(obs["t_air_c"], dtype=float)
        rh = np.asarray(obs["rh_pct"], dtype=float)
        e_out = _A * math.exp(_B * t_out / (t_out + _C)) * rh_out / 100.0
        e_in = _A * np.exp(_B * t_air / (t_air + _C)) * rh / 100.0
        # refuse outdoor air only where it would push the moisture the wrong way: wetter air
        # into a zone above its RH setpoint, or drier air into a zone already below its band
        too_dry = rh < self.rh_sp - self.db_rh_pct
        moisture_ok = np.where(too_dry, e_out >= e_in, (e_out <= e_in) | (rh < self.rh_sp))
        return (t_out < t_air - 1.0) & moisture_ok

    #: Margins kept between the decomposition's setpoints and the recipe bounds [K], [%RH]
    #: (the inner loops swing about ±1 K around T* under the compressor guard).
    margin_t_k = 1.0
    margin_rh_pct = 2.0

    def loop_setpoints(self, t_sp: Array, rh_sp: Array, t_air: Array, rh: Array) -> Array:
        """Mode-aware inner-loop setpoints: the loop of the zone's current mode (cooling or
        heating, dehumidifying or humidifying) tracks the outer loop's setpoint exactly; the
        opposite loop waits 2 x deadband away (the same total band as the baseline, so the
        two loops cannot fight). The mode switches when the opposite actuator starts."""
        if self._mode_cool is None:
            self._mode_cool = t_air > t_sp
            self._mode_dehum = rh > rh_sp
        mc, md = self._mode_cool, self._mode_dehum
        w_t, w_rh = 2.0 * self.db_t_k, 2.0 * self.db_rh_pct
        return np.concatenate([np.where(mc, t_sp - w_t, t_sp), np.where(mc, t_sp, t_sp + w_t),
                               np.where(md, rh_sp, rh_sp - w_rh),
                               np.where(md, rh_sp + w_rh, rh_sp)])

    def after(self, heat: Array, cool: Array, hum: Array, dehum: Array) -> None:
        assert self._mode_cool is not None and self._mode_dehum is not None
        self._mode_cool = np.where(cool > 0, True, np.where(heat > 0, False, self._mode_cool))
        self._mode_dehum = np.where(dehum > 0, True, np.where(hum > 0, False, self._mode_dehum))

    def coordinate(self, heat: Array, dehum: Array, tg: ZoneTargets, t_air: Array) -> Array:
        """No heating while the dehumidifier runs (its rejected heat warms the room) unless the
        air is within 0.5 K of its lower bound."""
        return np.where((dehum > 0.01) & (t_air > tg.t_min_c + 0.5), 0.0, heat)


def make_policy(
    controller: Literal["baseline", "cascade"],
    facility,
    *,
    zone_ids: list[str] | None = None,
    control_period_s: float = 60.0,
    gains: LoopGains | None = None,
    forecast=None,
    precool: bool = True,
) -> _ZonePolicy:
    """Build a tuned policy by name (for ``canopy twin simulate --controller``).

    Parameters
    ----------
    controller : {"baseline", "cascade"}
    facility : twin.spec.Facility
    zone_ids : list of str, optional
        Zone order of the environment (``FacilityEnv.zone_ids``).
    control_period_s : float
        The environment's control period [s].
    gains : LoopGains, optional
        Relay-tuned gains; default :func:`tune_loops` at ``control_period_s``.
    forecast : callable, optional
        ``FacilityEnv.forecast`` (pre-cooling of the cascade).
    precool : bool
        Cascade only: enable pre-cooling / load shifting.
    """
    if controller not in ("baseline", "cascade"):
        raise DomainError(f"controller: expected 'baseline' or 'cascade', found {controller!r}")
    g = tune_loops(facility, control_period_s=control_period_s) if gains is None else gains
    if controller == "baseline":
        return BaselinePolicy(facility, gains=g, zone_ids=zone_ids,
                              control_period_s=control_period_s)
    pc = PreCooling(facility.tariff, time_zone=facility.location.time_zone) if precool else None
    return CascadePolicy(facility, gains=g, zone_ids=zone_ids, control_period_s=control_period_s,
                         precool=pc, forecast=forecast,
                         outer_period_s=max(900.0, 3.0 * control_period_s))
