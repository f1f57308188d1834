r"""A cost model for the VPD decomposition that sees the whole zone (the ``cascade-twin-cost``).

Eqs. (6)-(9) of the paper price a setpoint move by fixed coefficients: a kelvin of heating or
cooling costs the envelope conductance times the energy price, a percent of RH the
dehumidifier's or humidifier's specific energy. That misses what dominates a lit indoor room:
the lamps' heat, free cooling through the economiser (which shrinks as the room is held cooler),
the dehumidifier's rejected heat that the coil must remove again, and the COP at the current
outdoor conditions (docs/control.md, "Winter Nevada"). Here the cost of a candidate
:math:`(T, RH)` is the **steady HVAC power the twin's own balances need to hold it**, priced:

Sensible balance of the zone air [W] at air temperature T (steady state; the thermal mass at
its steady temperature :math:`T_m = (h T + G_g T_g + Q_{sol,m})/(h + G_g)`):

.. math::
    0 = Q_{hvac} + Q_{light,air} + H_{can}(T, VPD) + h(T_m - T)
        + (UA + \rho c_p (q_{inf} + q_{econ}))(T_{out} - T) + Q_{dh} + Q_{hum} + Q_{fan}

and the vapour balance [kg/s]

.. math::
    0 = E_{tr}(T, VPD) + \rho (q_{inf} + q_{econ})(W_{out} - W) - m_{coil} - m_{dh} + m_{hum}

with every term computed by the same formulas and parameters as the physics kernel
(:mod:`twin.physics.kernel`, its jitted helpers are called directly): lamp heat to the air
(electric power minus the radiation the canopy absorbs), transpiration by Penman-Monteith with
Stanghellini's stomatal resistance (FAO-56 eq. 3; Stanghellini 1987) at the candidate's T and
VPD, the canopy's sensible heat :math:`H = R_n - \lambda E`, the cooling coil's sensible heat
ratio and capacity/EIR curves in indoor wet-bulb and outdoor dry-bulb (EnergyPlus
Curve:Biquadratic), heating capacity/EIR curves (heat-pump cut-out, fuel or electric), the
dehumidifier's capacity at the room's vapour pressure (AHAM rating point) and its rejected heat
:math:`\lambda m_{dh} + P_{dh}`, adiabatic or isothermal humidifiers, and the supply-air
limits. The economiser (outdoor air through the fans, where the zone has one and the outdoor
air is at least 1 K cooler, as the policies' rule) is tried both off and sized to cover the
sensible load (capped by the fan flow times the recipe's vent limit) and at fixed fractions
0.1 ... 1 of that flow (dry outdoor air also removes moisture, so more air than the sensible
load needs, with heating, can beat the dehumidifier); the cheapest is kept.
The coupling (dehumidifier heat -> coil load -> coil condensate -> dehumidifier load; fan heat)
is solved, for a given outdoor-air flow, by a fixed-point iteration (8 passes; with the flow
fixed the loop gain is the coil's (1 - SHR) coupling and the dehumidifier's
heat-to-coil feedback, well below 1 for the shipped rooms).

Cost [USD/h] = electricity price x (coil + heating (electric) + dehumidifier + humidifier + fan
power) + gas price x fuel heating. A candidate the equipment cannot hold is charged
``SHORTFALL_PRICE_FACTOR`` x the electricity price per kWh of unmet sensible or latent load
(a soft constraint: the decomposition then prefers setpoints the room can actually hold).

The decomposition (:func:`solve_decomposition_twin`) evaluates this cost on
``n_candidates`` temperatures evenly spaced over the feasible interval of the iso-VPD line
(eq. 8 with the T and RH bounds, as in the paper's solver) and keeps the cheapest (ties: the
one nearest the current T). Vectorised: one compiled loop over zones x candidates.

Simplifications (stated, not hidden): wind-driven infiltration is left out (the observation has
no wind speed); substrate water is taken as non-limiting (f_w = 1); solar gain is passed in
(zero for windowless rooms); partitions between zones and the thermal mass's transient are
ignored (steady state); LED foldback and the dehumidifier's high-temperature cut-out are
applied as in the kernel.

References
----------
.. [1] Paper (seed) Sec. III-B, eqs. (6)-(9) (the decomposition this replaces the cost of).
.. [2] R. G. Allen et al., *Crop evapotranspiration*, FAO Irrigation and Drainage Paper 56,
       1998, eq. 3.
.. [3] C. Stanghellini, *Transpiration of greenhouse crops*, PhD thesis, Wageningen, 1987.
.. [4] EnergyPlus Engineering Reference, Curve:Biquadratic; DX cooling coil model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import NDArray

from twin.physics import kernel as _k
from twin.physics.constants import (
    CP_DRY_AIR_J_KG_K,
    EPSILON_MW_RATIO,
    LATENT_HEAT_J_KG,
    MAGNUS_B,
    MAGNUS_C_C,
    R_DRY_AIR_J_KG_K,
    T_REF_AIR_K,
)
from twin.psychro import rh_for_vpd

__all__ = ["SHORTFALL_PRICE_FACTOR", "HoldCost", "TwinCostModel", "solve_decomposition_twin"]

Array = NDArray[np.float64]
#: Price of a kWh of load the equipment cannot meet, as a multiple of the electricity price [-]
#: (a design choice of this controller: large against any COP, so holdable candidates win).
SHORTFALL_PRICE_FACTOR = 10.0
_N_FIXED_POINT = 8
_ECON_MIN_DT_K = 1.0  # outdoor air must be this much cooler (the policies' economiser rule)
_N_FAN = 21  # fixed economiser fractions tried: 0, 0.05, ..., 1 of the fan flow

_es = _k.es_pa
_w_of_e = _k.humidity_ratio
_pm = _k.penman_monteith_w_m2
_rs = _k.stanghellini_rs_s_m
_biq = _k._biq
_wb = _k._wet_bulb_newton


@nb.njit(cache=True)
def _hold_kernel(P, t_c, rh_pct, t_out, rh_out, light, solar, econ_ok, vent_max, price, gas,
                 cost, el_out, short_out, econ_out):
    """Steady hold power of each (zone, candidate); see the module docstring.

    ``P (1, nz, n_params)`` packed kernel parameters; ``t_c, rh_pct (nz, K)``; ``light, solar,
    vent_max (nz,)``; ``econ_ok (nz,)`` bool (the zone has an economiser); writes ``cost``
    [USD/h], ``el_out`` [W electric + fuel], ``short_out`` [W unmet], ``econ_out`` [m3/s]."""
    nz, nk = t_c.shape
    lam = LATENT_HEAT_J_KG
    for z in range(nz):
        p_atm = P[0, z, _k.P_PATM]
        rho = p_atm / (R_DRY_AIR_J_KG_K * T_REF_AIR_K)
        rho_cp = rho * CP_DRY_AIR_J_KG_K
        vol = P[0, z, _k.P_VOL]
        floor = P[0, z, _k.P_FLOOR]
        crop = P[0, z, _k.P_CROP]
        lai = P[0, z, _k.P_LAI]
        f_abs = 0.0
        if lai > 0.0 and crop > 0.0:
            f_abs = (1.0 - P[0, z, _k.P_RHOC]) * (1.0 - math.exp(-P[0, z, _k.P_KEXT] * lai))
        q_inf = P[0, z, _k.P_ACH_INF] * vol / 3600.0
        e_o = _es(t_out) * rh_out * 0.01
        w_o = _w_of_e(e_o, p_atm)
        sol_in = solar[z] * P[0, z, _k.P_GLZ] * floor
        crop_frac = min(crop / floor, 1.0) if floor > 0.0 else 0.0
        sol_can = sol_in * crop_frac * f_abs
        sol_mass = sol_in - sol_can
        h = P[0, z, _k.P_HAM]
        gg = P[0, z, _k.P_UAG]
        tg = P[0, z, _k.P_TG]
        ua = P[0, z, _k.P_UA]
        w_adp = _w_of_e(_es(P[0, z, _k.P_TADP]), p_atm)
        e_dh = _es(P[0, z, _k.P_DHT])
        e_dh_rated = max(0.60 * _es(26.7) - e_dh, 1.0)
        curves = P[0, z, _k.P_CURVES] == 1.0
        kind = P[0, z, _k.P_HKIND]
        for j in range(nk):
            ta = t_c[z, j]
            e_s = _es(ta)
            e_a = e_s * rh_pct[z, j] * 0.01
            w = _w_of_e(e_a, p_atm)
            # lamps (LED foldback above light_t_max_c, as the kernel)
            f_led = 1.0
            if ta > P[0, z, _k.P_LTMAX]:
                f_led = max(1.0 - (ta - P[0, z, _k.P_LTMAX]) / _k._LED_FOLDBACK_K, 0.0)
            el_light = light[z] * f_led * P[0, z, _k.P_LW]
            photons = el_light * P[0, z, _k.P_LEFF] * P[0, z, _k.P_LUTIL]
            rad_led = photons / P[0, z, _k.P_LRAD] * f_abs
            q_light_air = el_light - rad_led
            # canopy: Penman-Monteith at the candidate's T and VPD
            e_tr = 0.0
            h_can = 0.0
            if f_abs > 0.0:
                rn = (sol_can + rad_led) / crop
                r_a = P[0, z, _k.P_RB] / (2.0 * lai)
                r_c = _rs(P[0, z, _k.P_RSMIN], rn) / (2.0 * lai)
                tk = ta + MAGNUS_C_C
                delta = e_s * MAGNUS_B * MAGNUS_C_C / (tk * tk)
                gamma = CP_DRY_AIR_J_KG_K * p_atm / (EPSILON_MW_RATIO * lam)
                le = max(_pm(rn, e_s - e_a, delta, gamma, rho_cp, r_a, r_c), 0.0)
                e_tr = le * crop / lam
                h_can = (rn - le) * crop
            mass_to_air = h * (gg * (tg - ta) + sol_mass) / (h + gg) if h + gg > 0.0 else 0.0
            fixed = q_light_air + h_can + mass_to_air + (ua + rho_cp * q_inf) * (t_out - ta)
            # wet-bulb of the held state (cooling curves), converged
            t_wb = ta
            if curves and e_s < p_atm:
                t_wb = _wb(ta, w, p_atm, ta, 1e-9)
            cap_c = P[0, z, _k.P_CCAP]
            if curves:
                cap_c *= max(_biq(P, 0, z, _k.P_CC0, t_wb, t_out), 0.0)
            else:
                cap_c *= min(max(1.0 + P[0, z, _k.P_CSLOPE] * (t_out - _k._COOL_RATING_T_C),
                                 0.1), 1.5)
            cap_s_max = P[0, z, _k.P_CCAP] / P[0, z, _k.P_CSPAN] * max(ta - P[0, z, _k.P_TADP],
                                                                       0.0)
            cap_h = P[0, z, _k.P_HCAP]
            if curves:
                if kind == 0.0 and t_out < P[0, z, _k.P_HMINOUT]:
                    cap_h = 0.0
                else:
                    cap_h *= max(_biq(P, 0, z, _k.P_HC0, ta, t_out), 0.0)
            else:
                cap_h *= min(max(1.0 + P[0, z, _k.P_HSLOPE] * (t_out - _k._HEAT_RATING_T_C),
                                 0.1), 1.5)
            cap_h = min(cap_h, P[0, z, _k.P_HCAP] / P[0, z, _k.P_HRISE]
                        * max(P[0, z, _k.P_HSUP] - ta, 0.0))
            # dehumidifier: removal per unit action at this vapour pressure, cut-out above t_max
            f_dh = 1.0
            if ta > P[0, z, _k.P_DHTMAX]:
                f_dh = max(1.0 - (ta - P[0, z, _k.P_DHTMAX]) / _k._DH_CUTOUT_BAND_K, 0.0)
            m_dh_per_a = f_dh * P[0, z, _k.P_DHCAP] * max(e_a - e_dh, 0.0) / e_dh_rated
            best = math.inf
            best_el = 0.0
            best_short = 0.0
            best_q = 0.0
            q_e_max = P[0, z, _k.P_FAN_Q] * min(vent_max[z], 1.0)
            n_opt = _N_FAN + 2 if (econ_ok[z] and t_out < ta - _ECON_MIN_DT_K
                                   and q_e_max > 0.0) else 1
            # the kinks of the cost in the outdoor-air flow q (piecewise linear in q), in closed
            # form with the coil and heating off: (a) the flow that holds T with no HVAC
            # sensible power, the vapour balance m(q) = A + B q met by the dehumidifier (its heat
            # k_dh per kg) or the humidifier (adiabatic: -lambda per kg); (b) the flow at which
            # the dehumidifier reaches its capacity
            g_e = rho_cp * (ta - t_out)
            a_m = e_tr + rho * q_inf * (w_o - w)
            b_m = rho * (w_o - w)
            k_dh = lam + (P[0, z, _k.P_DHW] / m_dh_per_a if m_dh_per_a > 0.0 else 0.0)
            k_hum = lam if P[0, z, _k.P_HUMKIND] == 0.0 else 0.0
            base = fixed + P[0, z, _k.P_CIRCFAN]
            q_a = (base + k_dh * a_m) / (g_e - k_dh * b_m) if g_e - k_dh * b_m > 0.0 else -1.0
            if not a_m + b_m * q_a > 0.0:
                q_a = (base + k_hum * a_m) / (g_e - k_hum * b_m) if g_e - k_hum * b_m > 0.0 \
                    else -1.0
            q_b = (m_dh_per_a - a_m) / b_m if b_m < 0.0 else -1.0
            for opt in range(n_opt):
                # option 0: no outdoor air; 1, 2: the kinks above; 3..: fixed fractions of the
                # fan flow (outdoor air also dries the room)
                q_e = 0.0
                if opt == 1:
                    q_e = q_a
                elif opt == 2:
                    q_e = q_b
                elif opt >= 3:
                    q_e = q_e_max * (opt - 2) / (_N_FAN - 1)
                if q_e < 0.0 or q_e > q_e_max:
                    continue
                q_dh = 0.0
                q_hum = 0.0
                q_fan = P[0, z, _k.P_CIRCFAN]
                el_c = el_h = fuel_h = el_dh = el_hum = el_fan = 0.0
                short = 0.0
                for _ in range(_N_FIXED_POINT):
                    # heat to remove [W]
                    load = fixed + q_dh + q_hum + q_fan - rho_cp * q_e * (ta - t_out)
                    a_f = q_e / P[0, z, _k.P_FAN_Q] if q_e > 0.0 else 0.0
                    el_fan = P[0, z, _k.P_FAN_W] * a_f * a_f * a_f
                    short = 0.0
                    m_coil = 0.0
                    el_c = el_h = fuel_h = 0.0
                    a_c = a_h = 0.0
                    if load > 0.0:
                        s_need = load
                        if s_need > cap_s_max:
                            short += s_need - cap_s_max
                            s_need = cap_s_max
                        shr = P[0, z, _k.P_SHR] if w > w_adp else 1.0
                        q_cool = s_need / shr
                        if q_cool > cap_c:
                            short += (q_cool - cap_c) * shr
                            q_cool = cap_c
                        m_coil = (q_cool - q_cool * shr) / lam
                        a_c = q_cool / cap_c if cap_c > 0.0 else 0.0
                        if q_cool > 0.0:
                            if curves:
                                eir = max(_biq(P, 0, z, _k.P_CE0, t_wb, t_out), _k._EIR_MIN)
                                el_c = q_cool * eir / P[0, z, _k.P_CCOPR]
                            else:
                                t_ev = P[0, z, _k.P_TADP] - _k._EVAP_APPROACH_K
                                lift = max(t_out + _k._COND_APPROACH_K - t_ev, _k._MIN_LIFT_K)
                                cop = min(max(P[0, z, _k.P_CETA] * (t_ev + 273.15) / lift, 1.0),
                                          P[0, z, _k.P_COPMAX])
                                el_c = q_cool / cop
                    elif load < 0.0:
                        q_heat = -load
                        if q_heat > cap_h:
                            short += q_heat - cap_h
                            q_heat = cap_h
                        a_h = q_heat / P[0, z, _k.P_HCAP] if P[0, z, _k.P_HCAP] > 0.0 else 0.0
                        if q_heat > 0.0:
                            if curves:
                                eir = max(_biq(P, 0, z, _k.P_HE0, ta, t_out), _k._EIR_MIN)
                                if kind == 1.0:
                                    fuel_h = q_heat * eir / P[0, z, _k.P_HCOPR]
                                else:
                                    el_h = q_heat * eir / P[0, z, _k.P_HCOPR]
                            elif kind == 0.0:
                                t_sink = ta + _k._COND_APPROACH_K
                                lift = max(t_sink - (t_out - _k._EVAP_APPROACH_K), _k._MIN_LIFT_K)
                                cop = min(max(P[0, z, _k.P_HETA] * (t_sink + 273.15) / lift, 1.0),
                                          P[0, z, _k.P_COPMAX])
                                el_h = q_heat / cop
                            elif kind == 1.0:
                                fuel_h = q_heat / P[0, z, _k.P_HETA]
                            else:
                                el_h = q_heat
                    q_fan = P[0, z, _k.P_HVACFAN] * max(a_h, a_c) + P[0, z, _k.P_CIRCFAN]
                    # vapour to remove [kg/s]
                    m_need = e_tr + rho * (q_inf + q_e) * (w_o - w) - m_coil
                    q_dh = 0.0
                    q_hum = 0.0
                    el_dh = el_hum = 0.0
                    if m_need > 0.0:
                        m_dh = m_need
                        if m_dh > m_dh_per_a:
                            short += (m_dh - m_dh_per_a) * lam
                            m_dh = m_dh_per_a
                        a_dh = m_dh / m_dh_per_a if m_dh_per_a > 0.0 else 0.0
                        el_dh = a_dh * P[0, z, _k.P_DHW]
                        q_dh = m_dh * lam + el_dh
                    elif m_need < 0.0:
                        m_hum = -m_need
                        cap_m = P[0, z, _k.P_HUMCAP]
                        if m_hum > cap_m:
                            short += (m_hum - cap_m) * lam
                            m_hum = cap_m
                        a_m = m_hum / cap_m if cap_m > 0.0 else 0.0
                        el_hum = a_m * P[0, z, _k.P_HUMW]
                        if P[0, z, _k.P_HUMKIND] == 0.0:
                            q_hum = -m_hum * lam
                el = el_c + el_h + el_dh + el_hum + el_fan + (q_fan - P[0, z, _k.P_CIRCFAN])
                c = (price * el + gas * fuel_h + SHORTFALL_PRICE_FACTOR * price * short) / 1000.0
                if c < best:
                    best = c
                    best_el = el + fuel_h
                    best_short = short
                    best_q = q_e
            cost[z, j] = best
            el_out[z, j] = best_el
            short_out[z, j] = best_short
            econ_out[z, j] = best_q


@dataclass(frozen=True)
class HoldCost:
    """Result of :meth:`TwinCostModel.hold_cost` (arrays ``(n_zones, n_candidates)``).

    Attributes
    ----------
    cost_usd_h : ndarray
        Priced steady HVAC power incl. the shortfall charge [USD/h].
    power_w : ndarray
        HVAC electric + fuel power (coil, heating, dehumidifier, humidifier, economiser and
        supply fans; circulation fans excluded, they run anyway) [W].
    shortfall_w : ndarray
        Sensible + latent load the equipment cannot meet [W].
    econ_m3_s : ndarray
        Outdoor-air flow of the cheaper economiser option [m3/s].
    """

    cost_usd_h: Array
    power_w: Array
    shortfall_w: Array
    econ_m3_s: Array


class TwinCostModel:
    """The zone balances of the twin, evaluated for held candidate setpoints.

    Parameters
    ----------
    facility : twin.spec.Facility
    zone_ids : list of str
        Zone order (the policy's / environment's).
    has_econ : ndarray of bool, optional
        Zones whose fans may bring outdoor air (default: every zone with a fan flow > 0).
    """

    def __init__(self, facility, zone_ids: list[str], *, has_econ=None) -> None:
        from twin.physics.facility import params_from_facility

        fp = params_from_facility(facility)
        order = [fp.zone_ids.index(z) for z in zone_ids]
        packed = fp.params.pack(1)
        self.P = np.ascontiguousarray(packed[:, order, :])
        self.n = len(zone_ids)
        fan_q = self.P[0, :, _k.P_FAN_Q]
        self.has_econ = (fan_q > 0) if has_econ is None else (np.asarray(has_econ, bool)
                                                             & (fan_q > 0))

    def hold_cost(self, t_c, rh_pct, *, t_out_c: float, rh_out_pct: float, light_frac,
                  price_usd_kwh: float, gas_usd_kwh: float, solar_w_m2=0.0,
                  vent_max=1.0) -> HoldCost:
        """Cost of holding each candidate ``(t_c, rh_pct)`` (arrays ``(n_zones, K)`` or
        ``(n_zones,)``) at the current outdoor conditions [degC, %], lamp fractions [-] and
        solar irradiance at the zone [W/m2]; prices [USD/kWh]."""
        t = np.atleast_2d(np.asarray(t_c, dtype=float))
        if t.shape[0] != self.n:
            t = t.T
        t = np.ascontiguousarray(t)
        r = np.ascontiguousarray(np.broadcast_to(np.asarray(rh_pct, dtype=float).reshape(
            t.shape if np.size(rh_pct) == t.size else (-1, 1)), t.shape), dtype=float)
        n, k = t.shape
        out = [np.empty((n, k)) for _ in range(4)]
        _hold_kernel(self.P, t, r, float(t_out_c), float(rh_out_pct),
                     np.ascontiguousarray(np.broadcast_to(light_frac, (n,)), dtype=float),
                     np.ascontiguousarray(np.broadcast_to(solar_w_m2, (n,)), dtype=float),
                     np.ascontiguousarray(self.has_econ),
                     np.ascontiguousarray(np.broadcast_to(vent_max, (n,)), dtype=float),
                     float(price_usd_kwh), float(gas_usd_kwh), *out)
        return HoldCost(*out)


def iso_vpd_candidates(*, vpd_target_kpa, t_min_c, t_max_c, rh_min_pct, rh_max_pct,
                       n_candidates: int = 25) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Candidate temperatures on the iso-VPD line within the T and RH bounds.

    The RH bounds become T bounds through the inverse of eq. (1) (RH*(T) of eq. 8 increases in
    T); returns ``(t (n, K), rh (n, K), feasible (n,))``; infeasible zones get candidates at
    ``t_min_c``."""
    vpd, tmin, tmax, rmin, rmax = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (
        vpd_target_kpa, t_min_c, t_max_c, rh_min_pct, rh_max_pct)))
    from twin.control.decomposition import _t_of_es

    with np.errstate(divide="ignore", invalid="ignore"):
        t_a = np.where(rmin < 100.0, _t_of_es(vpd / (1.0 - rmin / 100.0)), np.inf)
        t_b = np.where(rmax < 100.0, _t_of_es(vpd / (1.0 - rmax / 100.0)), np.inf)
    lo = np.maximum(tmin, t_a)
    hi = np.minimum(tmax, t_b)
    feasible = lo <= hi
    lo = np.where(feasible, lo, tmin)
    hi = np.where(feasible, hi, tmin)
    s = np.linspace(0.0, 1.0, int(n_candidates))
    t = lo[:, None] + (hi - lo)[:, None] * s[None, :]
    rh = rh_for_vpd(t, vpd[:, None], check=False)
    return t, np.asarray(rh, dtype=float), feasible


def solve_decomposition_twin(
    model: TwinCostModel, *, vpd_target_kpa, t_cur_c, t_min_c, t_max_c, rh_min_pct, rh_max_pct,
    t_out_c: float, rh_out_pct: float, light_frac, price_usd_kwh: float, gas_usd_kwh: float,
    solar_w_m2=0.0, vent_max=1.0, n_candidates: int = 25,
):
    """The cheapest candidate on the iso-VPD line under :class:`TwinCostModel` (per zone).

    Returns a :class:`twin.control.decomposition.AirDecomposition` (``cost`` in USD/h); where
    the bounds admit no T on the VPD line (``feasible`` False) the result is, as for the
    paper's solver, T = clip(T_cur) and RH = RH*(T) clipped to its bounds.
    """
    from twin.control.decomposition import AirDecomposition

    t, rh, feas = iso_vpd_candidates(vpd_target_kpa=vpd_target_kpa, t_min_c=t_min_c,
                                     t_max_c=t_max_c, rh_min_pct=rh_min_pct,
                                     rh_max_pct=rh_max_pct, n_candidates=n_candidates)
    hc = model.hold_cost(t, rh, t_out_c=t_out_c, rh_out_pct=rh_out_pct, light_frac=light_frac,
                         price_usd_kwh=price_usd_kwh, gas_usd_kwh=gas_usd_kwh,
                         solar_w_m2=solar_w_m2, vent_max=vent_max)
    c = hc.cost_usd_h
    best = c.min(axis=1, keepdims=True)
    tc = np.broadcast_to(np.asarray(t_cur_c, dtype=float), (t.shape[0],))[:, None]
    tie = c <= best + 1e-9 * (1.0 + np.abs(best))
    k = np.argmin(np.where(tie, np.abs(t - tc), np.inf), axis=1)
    idx = np.arange(t.shape[0])
    t_best, rh_best, c_best = t[idx, k], rh[idx, k], c[idx, k]
    vpd = np.broadcast_to(np.asarray(vpd_target_kpa, dtype=float), (t.shape[0],))
    tmin = np.broadcast_to(np.asarray(t_min_c, dtype=float), (t.shape[0],))
    tmax = np.broadcast_to(np.asarray(t_max_c, dtype=float), (t.shape[0],))
    t_fb = np.clip(tc[:, 0], tmin, tmax)
    rh_fb = np.clip(rh_for_vpd(t_fb, vpd, check=False), rh_min_pct, rh_max_pct)
    return AirDecomposition(t_c=np.where(feas, t_best, t_fb), rh_pct=np.where(feas, rh_best, rh_fb),
                            cost=np.where(feas, c_best, np.nan), feasible=feas)
