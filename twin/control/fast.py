"""Compiled per-period arithmetic of the zone policies (the fast path of ``act``).

:meth:`twin.control.policies._ZonePolicy.act` runs, every control period, the four stacked PID
loops, the economiser split, the coordination rule, the interlock, the two compressor guards,
the mode update of the cascade, the actuator assembly and the failsafe. Written with numpy over
zones (:meth:`~twin.control.policies._ZonePolicy.act_reference`) that is about 150 small array
operations per period, each costing a few microseconds of interpreter and dispatch overhead
for a handful of zones; :func:`act_kernel` does the same arithmetic in one compiled loop over
zones and mutates the protection blocks' state arrays in place, so the objects
(:class:`~twin.control.pid.VecVelocityPID` and :mod:`twin.control.protection`'s
``VecCompressorGuard``, ``VecInterlock``, ``VecFailsafe``) keep their meaning and can be
inspected as before.

The arithmetic is written operation for operation like the numpy version (same order of
floating-point operations, no ``fastmath``), so both give the same actions to the last bit;
``tests/twin/control/test_control_fast.py`` checks it against ``act_reference`` and against
trajectories stored from the code before this module existed. Transcendental functions (the
economiser's vapour pressures, the decomposition) use libm's ``exp``/``log``, which numpy's
equal on x86-64 without AVX-512 (numpy's AVX-512 versions may differ in the last ulp).

Eq. (1) is :func:`es_kpa`, the compiled copy of :func:`twin.psychro.saturation_vapour_pressure_kpa`
(the same constants and operations; ``tests/twin/control/test_control_fast.py`` checks that the
two agree over 0-50 degC).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from twin.physics.layout import (
    A_CO2,
    A_COOL,
    A_DEHUM,
    A_FAN,
    A_HEAT,
    A_HUM,
    A_IRR,
    A_LIGHT,
    A_SCREEN,
    A_VENT,
    ACTION_NAMES,
)
from twin.psychro import MAGNUS_A_KPA, MAGNUS_B, MAGNUS_C_C

__all__ = ["act_kernel", "decomposition_kernel", "es_kpa", "irrigation_fraction"]

_N_ACTIONS = len(ACTION_NAMES)


@nb.njit(cache=True, inline="always")
def es_kpa(t_c):
    """Saturation vapour pressure [kPa] at ``t_c`` [degC], paper eq. (1): the compiled copy of
    :func:`twin.psychro.saturation_vapour_pressure_kpa` (no domain check)."""
    return MAGNUS_A_KPA * math.exp(MAGNUS_B * t_c / (t_c + MAGNUS_C_C))


@nb.njit(cache=True, inline="always")
def _clip(x, lo, hi):
    # np.clip: minimum(maximum(x, lo), hi), NaN propagates
    if x != x:
        return x
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


@nb.njit(cache=True, inline="always")
def _guard(z, u, time_s, g_on, g_t_change, g_starts, min_run_s, min_off_s, min_stage, has):
    """One zone's compressor guard step (VecCompressorGuard.step): minimum run and off times,
    start counting; returns the output held at ``min_stage`` while on, 0 while off."""
    demand = u > 0.01
    on = g_on[z]
    elapsed = time_s - g_t_change[z]
    start = demand and (not on) and elapsed >= min_off_s
    stop = (not demand) and on and elapsed >= min_run_s
    on = (on or start) and not stop
    g_on[z] = on
    if start or stop:
        g_t_change[z] = time_s
    if start:
        g_starts[z] += 1
    return (max(u, min_stage) if on else 0.0) * (1.0 if has else 0.0)


@nb.njit(cache=True)
def act_kernel(
    cascade, econ_kind,
    t_air, rh, co2, t_out, time_s,
    t_sp, rh_sp, db_t, db_rh,
    t_min, sw_t_lo, sw_t_hi, sw_rh_lo, sw_rh_hi, vent_max, light_frac, co2_sp, irr_frac, screen_close, is_day,
    rh_out,
    has_heat, has_cool, has_dehum, has_hum, has_econ, has_vent, has_screen, econ_high_limit,
    kp, ki, kd, sign, u, e1, e2, u_min, u_max,
    mode_cool, mode_dehum,
    il_last, il_conflicts,
    gc_on, gc_t_change, gc_starts, gd_on, gd_t_change, gd_starts,
    min_run_s, min_off_s, min_stage,
    fs_safe, fs_lost, fs_lost_s, fs_alarms,
    out,
):
    """One control period of :meth:`~twin.control.policies._ZonePolicy.act_reference` for all
    zones; writes the actions into ``out (n, 10)`` and updates the state arrays in place.

    ``cascade``: mode-aware loop setpoints, coordination and mode update (CascadePolicy);
    ``econ_kind`` 0 = dry-bulb high limit (BaselinePolicy), 1 = differential (CascadePolicy's
    default). The PID state ``u, e1, e2`` and gains are stacked (heat, cool, dehum, hum) x n.
    ``mode_cool`` / ``mode_dehum`` must already be initialised by the caller (first call).
    Non-finite readings are replaced by 24 degC and 60 %RH for the loops (the failsafe holds
    those zones' outputs anyway); ``rh_out`` [%] with ``t_out`` gives the outdoor vapour
    pressure of the differential economiser (unused for ``econ_kind`` 0). ``db_t``, ``db_rh``
    are the zones' effective deadbands [K], [%RH] and ``sw_*`` the range every loop setpoint is
    clipped into (:meth:`~twin.control.policies._ZonePolicy.bands`).
    """
    n = t_air.shape[0]
    e_out = es_kpa(t_out) * rh_out / 100.0 if econ_kind == 1 else 0.0
    for z in range(n):
        ts = t_sp[z]
        rs = rh_sp[z]
        dbt = db_t[z]
        dbr = db_rh[z]
        w_t = 2.0 * dbt
        w_rh = 2.0 * dbr
        t_okz = t_air[z] if np.isfinite(t_air[z]) else 24.0
        rh_okz = rh[z] if np.isfinite(rh[z]) else 60.0
        # ---- loop setpoints and process values (heat, cool, dehum, hum)
        if cascade:
            mc = mode_cool[z]
            md = mode_dehum[z]
            sp0 = ts - w_t if mc else ts
            sp1 = ts if mc else ts + w_t
            sp2 = rs if md else rs + w_rh
            sp3 = rs - w_rh if md else rs
        else:
            sp0 = ts - dbt
            sp1 = ts + dbt
            sp2 = rs + dbr
            sp3 = rs - dbr
        # every switch point inside its range (twin.control.bands rule 2)
        sp0 = min(max(sp0, sw_t_lo[z]), sw_t_hi[z])
        sp1 = min(max(sp1, sw_t_lo[z]), sw_t_hi[z])
        sp2 = min(max(sp2, sw_rh_lo[z]), sw_rh_hi[z])
        sp3 = min(max(sp3, sw_rh_lo[z]), sw_rh_hi[z])
        # ---- velocity PID (VecVelocityPID.step), element z of each of the four loops
        uu0 = 0.0
        uu1 = 0.0
        uu2 = 0.0
        uu3 = 0.0
        for lp in range(4):
            j = lp * n + z
            if lp == 0:
                sp, pv = sp0, t_okz
            elif lp == 1:
                sp, pv = sp1, t_okz
            elif lp == 2:
                sp, pv = sp2, rh_okz
            else:
                sp, pv = sp3, rh_okz
            e = sign[j] * (sp - pv)
            first = np.isnan(e1[j])
            e1v = e if first else e1[j]
            e2v = e1v if np.isnan(e2[j]) else e2[j]
            u_pd = u[j] + kp[j] * (e - e1v) + kd[j] * (e - 2.0 * e1v + e2v)
            du_i = ki[j] * e
            block = ((u_pd >= u_max) and (du_i > 0)) or ((u_pd <= u_min) and (du_i < 0))
            uj = _clip(u_pd if block else u_pd + du_i, u_min, u_max)
            u[j] = uj
            e2[j] = e if first else e1[j]
            e1[j] = e
            if lp == 0:
                uu0 = uj
            elif lp == 1:
                uu1 = uj
            elif lp == 2:
                uu2 = uj
            else:
                uu3 = uj
        heat = uu0 * (1.0 if has_heat[z] else 0.0)
        u_cool = uu1 * (1.0 if (has_cool[z] or has_econ[z]) else 0.0)
        dehum = uu2 * (1.0 if has_dehum[z] else 0.0)
        hum = uu3 * (1.0 if has_hum[z] else 0.0)
        # ---- economiser decision
        if econ_kind == 0:
            ok = (t_out < econ_high_limit[z]) and (t_out < t_air[z] - 1.0)
        else:
            e_in = es_kpa(t_air[z]) * rh[z] / 100.0
            too_dry = rh[z] < rs - dbr
            if too_dry:
                moisture_ok = e_out >= e_in
            else:
                moisture_ok = (e_out <= e_in) or (rh[z] < rs)
            ok = (t_out < t_air[z] - 1.0) and moisture_ok
        econ = ok and has_econ[z]
        vm = vent_max[z]
        oa = min(1.0, 2.0 * u_cool) if econ else 0.0
        fan = oa * min(vm, 1.0)
        cool = (max(0.0, 2.0 * u_cool - 1.0) if econ else u_cool) * (1.0 if has_cool[z] else 0.0)
        if cascade and dehum > 0.01 and t_okz > t_min[z] + 0.5:
            heat = 0.0
        # ---- interlock (VecInterlock.step): heat/cool, then humidify/dehumidify
        conf = 0
        if heat > 0 and cool > 0:
            conf += 1
            a_was, b_was = il_last[0, z], il_last[1, z]
            if b_was > 0 and a_was == 0:  # cooling was running and keeps running
                heat = 0.0
            elif a_was > 0 and b_was == 0:
                cool = 0.0
            else:
                heat = 0.0  # fresh conflict: cooling wins
        if hum > 0 and dehum > 0:
            conf += 1
            a_was, b_was = il_last[2, z], il_last[3, z]
            if b_was > 0 and a_was == 0:
                hum = 0.0
            elif a_was > 0 and b_was == 0:
                dehum = 0.0
            else:
                hum = 0.0  # fresh conflict: dehumidifying wins
        il_conflicts[z] += conf
        il_last[0, z] = heat
        il_last[1, z] = cool
        il_last[2, z] = hum
        il_last[3, z] = dehum
        # ---- compressor guards (VecCompressorGuard.step)
        cool = _guard(z, cool, time_s, gc_on, gc_t_change, gc_starts, min_run_s, min_off_s, min_stage,
                      has_cool[z])
        dehum = _guard(z, dehum, time_s, gd_on, gd_t_change, gd_starts, min_run_s, min_off_s, min_stage,
                       has_dehum[z])
        if cool > 0:
            heat = 0.0
        if dehum > 0:
            hum = 0.0
        # ---- mode update (CascadePolicy.after)
        if cascade:
            if cool > 0:
                mode_cool[z] = True
            elif heat > 0:
                mode_cool[z] = False
            if dehum > 0:
                mode_dehum[z] = True
            elif hum > 0:
                mode_dehum[z] = False
        # ---- actions (written into the zone's row of ``out``, then clipped and failsafe-checked)
        row = out[z]
        row[A_HEAT] = heat
        row[A_COOL] = cool
        row[A_DEHUM] = dehum
        row[A_HUM] = hum
        row[A_LIGHT] = light_frac[z]
        c_sp = co2_sp[z]
        if np.isnan(c_sp) or fan > 0.05:
            row[A_CO2] = 0.0
        else:
            row[A_CO2] = _clip((c_sp - co2[z]) / 200.0, 0.0, 1.0)
        row[A_FAN] = 0.0 if has_vent[z] else fan
        row[A_VENT] = min(oa, vm) if has_vent[z] else 0.0
        night_cold = (not is_day[z]) and (t_out < t_okz - 5.0)
        sc = screen_close[z]
        scr = (1.0 if night_cold else 0.0) if np.isnan(sc) else sc
        row[A_SCREEN] = scr if has_screen[z] else 0.0
        row[A_IRR] = irr_frac[z]
        # ---- failsafe (VecFailsafe.step): sensors t_air_c, rh_pct
        bad_t = not np.isfinite(t_air[z])
        bad_rh = not np.isfinite(rh[z])
        if bad_t and not fs_lost_s[0, z]:
            fs_alarms[z] += 1
        if bad_rh and not fs_lost_s[1, z]:
            fs_alarms[z] += 1
        fs_lost_s[0, z] = bad_t
        fs_lost_s[1, z] = bad_rh
        bad = bad_t or bad_rh
        fs_lost[z] = bad
        for c in range(_N_ACTIONS):
            v = _clip(row[c], 0.0, 1.0)
            if bad:
                row[c] = fs_safe[z, c]
            else:
                row[c] = v
                fs_safe[z, c] = v


@nb.njit(cache=True)
def irrigation_fraction(since_on_h, per_h, events_h, dur_h, is_day, out):
    """Valve duty over ``[since_on_h, since_on_h + per_h)`` per zone (RecipeRuntime.targets):
    the summed overlap with each event (NaN events skipped) over ``per_h``, capped at 1, 0 by
    night; ``dur_h`` is the event length times the rule's irrigation scale [h]."""
    n, m = events_h.shape
    end = since_on_h + per_h
    for z in range(n):
        if not is_day[z]:
            out[z] = 0.0
            continue
        d = dur_h[z]
        s = 0.0
        for k in range(m):
            e0 = events_h[z, k]
            if np.isnan(e0):
                continue
            ov = min(end, e0 + d) - max(since_on_h, e0)
            if ov > 0.0:
                s += ov
        out[z] = min(s / per_h, 1.0)


# ----------------------------------------------------------------------------- decomposition
@nb.njit(cache=True, inline="always")
def _t_of_es(e):
    x = math.log(max(e, 1e-12) / MAGNUS_A_KPA)
    return MAGNUS_C_C * x / (MAGNUS_B - x)


@nb.njit(cache=True, inline="always")
def _rh_star(t, vpd):
    return 100.0 * (1.0 - vpd / es_kpa(t))


@nb.njit(cache=True, inline="always")
def _drh_dt(t, vpd):
    es = es_kpa(t)
    return 100.0 * vpd * MAGNUS_B * MAGNUS_C_C / ((t + MAGNUS_C_C) * (t + MAGNUS_C_C) * es)


@nb.njit(cache=True, inline="always")
def _cost(t, vpd, tc, rc, ah, ac, ad, am):
    r = _rh_star(t, vpd)
    return (ah * max(t - tc, 0.0) + ac * max(tc - t, 0.0)
            + ad * max(rc - r, 0.0) + am * max(r - rc, 0.0))


@nb.njit(cache=True)
def decomposition_kernel(vpd, tc, rc, tmin, tmax, rmin, rmax, ah, ac, ad, am,
                         t_out, rh_out, cost_out, feasible_out):
    """:func:`twin.control.decomposition.solve_decomposition_air` for 1-D arrays (one loop over
    zones, the numpy version's operations in the same order)."""
    inf = np.inf
    ct = np.empty(5)
    cc = np.empty(5)
    for z in range(vpd.shape[0]):
        v, tcz, rcz = vpd[z], tc[z], rc[z]
        t_a = _t_of_es(v / (1.0 - rmin[z] / 100.0)) if rmin[z] < 100.0 else inf
        t_b = _t_of_es(v / (1.0 - rmax[z] / 100.0)) if rmax[z] < 100.0 else inf
        t_rh = _t_of_es(v / max(1.0 - rcz / 100.0, 1e-12)) if rcz < 100.0 else inf
        lo = max(tmin[z], t_a)
        hi = min(tmax[z], t_b)
        feas = lo <= hi
        lo_f = lo if feas else tmin[z]
        hi_f = hi if feas else tmin[z]
        ct[0] = lo_f
        ct[1] = hi_f
        ct[2] = tcz if (lo_f < tcz and tcz < hi_f) else lo_f
        ct[3] = t_rh if (lo_f <= t_rh and t_rh <= hi_f) else lo_f
        p0 = max(tcz, lo_f)
        p1 = min(t_rh if np.isfinite(t_rh) else hi_f, hi_f)
        ratio = ah[z] / ad[z] if ad[z] > 0 else inf
        has = (p1 > p0) and (ad[z] > 0) and (_drh_dt(p0, v) >= ratio) and (
            _drh_dt(p1, v) <= ratio)
        x = lo_f
        if has:
            a_, b_ = p0, p1
            for _ in range(16):
                mid = 0.5 * (a_ + b_)
                if _drh_dt(mid, v) > ratio:
                    a_ = mid
                else:
                    b_ = mid
            x = 0.5 * (a_ + b_)
            for _ in range(4):
                d1 = _drh_dt(x, v)
                d2 = -d1 * (2.0 / (x + MAGNUS_C_C)
                            + MAGNUS_B * MAGNUS_C_C / ((x + MAGNUS_C_C) * (x + MAGNUS_C_C)))
                x = min(max(x - (d1 - ratio) / d2, a_), b_)
        ct[4] = x
        best = inf
        for k in range(5):
            cc[k] = _cost(ct[k], v, tcz, rcz, ah[z], ac[z], ad[z], am[z])
            if cc[k] < best:
                best = cc[k]
        lim = best + 1e-12 * (1.0 + abs(best))
        kbest = 0
        dbest = inf
        for k in range(5):
            dist = abs(ct[k] - tcz) if cc[k] <= lim else inf
            if dist < dbest:
                dbest = dist
                kbest = k
        t_fb = min(max(tcz, tmin[z]), tmax[z])
        if feas:
            t_out[z] = ct[kbest]
            rh_out[z] = _rh_star(ct[kbest], v)
            cost_out[z] = cc[kbest]
        else:
            t_out[z] = t_fb
            rh_out[z] = min(max(_rh_star(t_fb, v), rmin[z]), rmax[z])
            cost_out[z] = np.nan
        feasible_out[z] = feas
