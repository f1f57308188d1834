"""A zone controller's band inside the recipe bounds (the rule the baseline and the cascade share).

A recipe stage's ``t_min_c`` .. ``t_max_c`` and ``rh_min_pct`` .. ``rh_max_pct`` are hard limits
(the constraints of the paper's eq. 9); the VPD target is what the controller meets *within*
them. A zone controller does not regulate to a point but to a band: its loops switch at points
around the setpoint (each loop's own setpoint), and the air swings about the switch point of the
loop that runs, because a running compressor runs at least its lowest stage
(:data:`twin.control.policies.MIN_STAGE`) for at least its minimum run time: an on/off
hysteresis of about ``swing`` = 1 K / 2 %RH (the inner loops' swing the cascade has always kept
from the bounds, ``CascadePolicy.swing_t_k`` / ``swing_rh_pct``).

* :class:`twin.control.policies.BaselinePolicy`: heating below T_sp - db_T, cooling above
  T_sp + db_T, dehumidifying above RH_sp + db_RH, humidifying below RH_sp - db_RH ("symmetric").
* :class:`twin.control.policies.CascadePolicy`: the loop of the current mode tracks the setpoint,
  the opposite loop waits 2 db away (the mode switches when it starts: a hysteresis of
  2 db on one side of the setpoint).

The rule, for both controllers (it is the controller's job, not a tuning of one variant), per
zone and quantity (T, RH) with bounds [lo, hi] (:func:`zone_bands`):

1. **Setpoint box.** The setpoint lies in ``[lo + m, hi - m]``: setpoint ± deadband inside the
   bounds, and the switch point of a running loop at least the swing inside them. Baseline:
   ``m = db + swing`` (its switch points are a deadband from the setpoint); cascade:
   ``m = max(db, swing)`` (its running loop switches at the setpoint itself). The baseline's
   nominal point is clamped into the box
   (:func:`twin.control.recipe_runtime.nominal_setpoints`), the cascade solves its decomposition
   (eqs. 6-9) in it.
2. **Switch points.** Every loop's setpoint is clipped into the bounds. A loop that regulates
   keeps the swing from them: the baseline's loops all do (``[lo + swing, hi - swing]``, already
   true after 1); the cascade's running loop switches at the setpoint (inside by 1), its
   waiting loop (2 db from the setpoint) only triggers the mode change and is clipped into
   ``[lo, hi]``, so it stays at least ``max(db, swing)`` from the running one and the two cannot
   fight (clipping it to ``[lo + swing, hi - swing]`` put it 0.5 K from a setpoint at the
   box's edge: heating and cooling alternated, measured in the Nevada winter).
3. **Target not reachable in the box.** Where no point of the box meets the VPD target, the
   controller holds the box corner nearest to it (:func:`nearest_vpd_in_box`): VPD = e_s(T)
   (1 - RH/100) increases with T and decreases with RH, so the box's VPD range is
   [VPD(T_lo, RH_hi), VPD(T_hi, RH_lo)] and the nearest point to a target outside it is that
   corner. The bounds win over the VPD target.
4. **Bounds narrower than the band.** Where a stage's span is too narrow for the configured
   deadband, the zone's deadband is narrowed to what fits (``db <= span/2 - swing`` for the
   baseline, ``db <= span/2`` for the cascade) and :func:`recipe_band_notes` says so, naming the
   zone, recipe, stage, bounds and the deadband used; a span narrower than ``2 swing`` (no band
   at all fits) is refused with a :class:`twin.errors.SpecError` when the policy is built.
   Nothing regulates outside the bounds silently.

Example (the defect this fixes, docs/control.md "Effect of sizing"): flower-early at night,
T 21-28 degC, RH 45-65 %, VPD 1.0 kPa. The baseline's nominal T = 22.5 degC gives RH* = 63.2 %,
and it dehumidified only above 63.2 + 3 = 66.2 %, above the bound: the room sat out of bounds by
design. With the rule T_sp >= 21 + 2.5 = 23.5 degC, RH_sp <= 65 - 5 = 60 %: the dehumidifier
starts at 63 %, leaving its on/off swing 2 %RH below the bound. The VPD target is then missed
(23.5 degC / 60 %: 1.16 kPa): the recipe's night target cannot be met with any band inside its
bounds, and :func:`recipe_band_notes` says so.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from twin.errors import SpecError
from twin.psychro import saturation_vapour_pressure_kpa

__all__ = ["ZoneBands", "nearest_vpd_in_box", "recipe_band_notes", "setpoint_box", "zone_bands"]

Array = NDArray[np.float64]


def setpoint_box(lo, hi, margin) -> tuple[Array, Array]:
    """``(lo + margin, hi - margin)``; where the bounds are narrower than ``2 margin`` both are the
    middle of the bounds (:func:`zone_bands` narrows the deadband first, so this only guards
    the box against inverting)."""
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    a, b = lo + margin, hi - margin
    mid = 0.5 * (lo + hi)
    narrow = a > b
    return np.where(narrow, mid, a), np.where(narrow, mid, b)


def nearest_vpd_in_box(vpd_kpa, t_lo_c, t_hi_c, rh_lo_pct, rh_hi_pct) -> tuple[Array, Array]:
    """The corner of the box [t_lo, t_hi] x [rh_lo, rh_hi] whose VPD is nearest ``vpd_kpa``, for
    targets the box cannot meet (rule 3 of the module docstring): (t_lo, rh_hi) where the target
    lies below the box's lowest VPD, else (t_hi, rh_lo). Arrays, element-wise [degC, %, kPa]."""
    t_lo = np.asarray(t_lo_c, dtype=float)
    rh_hi = np.asarray(rh_hi_pct, dtype=float)
    vpd_low = saturation_vapour_pressure_kpa(t_lo, check=False) * (1.0 - rh_hi / 100.0)
    below = np.asarray(vpd_kpa, dtype=float) <= vpd_low
    return np.where(below, t_lo, t_hi_c), np.where(below, rh_hi, rh_lo_pct)


@dataclass(frozen=True)
class ZoneBands:
    """Per-zone band of a controller (:func:`zone_bands`): effective deadbands ``db_t_k``,
    ``db_rh_pct`` [K], [%RH]; the setpoint box ``t_lo`` .. ``t_hi``, ``rh_lo`` .. ``rh_hi``; the
    range ``sw_*`` every loop setpoint is clipped into [degC], [%]."""

    db_t_k: Array
    db_rh_pct: Array
    t_lo: Array
    t_hi: Array
    rh_lo: Array
    rh_hi: Array
    sw_t_lo: Array
    sw_t_hi: Array
    sw_rh_lo: Array
    sw_rh_hi: Array


def _effective(lo, hi, db: float, swing: float, symmetric: bool):
    half = 0.5 * (np.asarray(hi, dtype=float) - np.asarray(lo, dtype=float))
    d = np.clip(np.minimum(db, half - swing if symmetric else half), 0.0, db)
    m = d + swing if symmetric else np.maximum(d, swing)
    # switch points: the baseline's loops all regulate (each at least the swing inside); the
    # cascade's waiting loop only triggers the mode change, inside the bounds
    return d, setpoint_box(lo, hi, m), setpoint_box(lo, hi, swing if symmetric else 0.0)


def zone_bands(t_min_c, t_max_c, rh_min_pct, rh_max_pct, *, db_t_k: float, db_rh_pct: float,
               swing_t_k: float, swing_rh_pct: float, symmetric: bool) -> ZoneBands:
    """Rules 1, 2 and 4 of the module docstring for the zones' current bounds (arrays).

    ``symmetric`` True: the baseline's loops (switch points at setpoint ± db); False: the
    cascade's (the running loop switches at the setpoint)."""
    dt, (t_lo, t_hi), (st_lo, st_hi) = _effective(t_min_c, t_max_c, db_t_k, swing_t_k, symmetric)
    dr, (r_lo, r_hi), (sr_lo, sr_hi) = _effective(rh_min_pct, rh_max_pct, db_rh_pct, swing_rh_pct,
                                                  symmetric)
    return ZoneBands(db_t_k=dt, db_rh_pct=dr, t_lo=t_lo, t_hi=t_hi, rh_lo=r_lo, rh_hi=r_hi,
                     sw_t_lo=st_lo, sw_t_hi=st_hi, sw_rh_lo=sr_lo, sw_rh_hi=sr_hi)


def recipe_band_notes(facility, zone_ids: Iterable[str], *, db_t_k: float, db_rh_pct: float,
                      swing_t_k: float, swing_rh_pct: float, symmetric: bool,
                      controller: str) -> list[str]:
    """Rule 4 over every stage of the recipes of ``zone_ids``: one message per recipe stage and
    quantity (naming the zones that follow it) whose bounds narrow the controller's deadband
    (rule offsets move both bounds together and keep the spans), and one per stage and
    day/night VPD target that the setpoint box cannot meet (rule 3: the controller then holds
    the nearest corner; computed for the stage's own bounds, before rule offsets).

    Raises
    ------
    SpecError
        A stage spans less than ``2 swing`` in T or RH: no band fits inside it. The message
        names the zone, the recipe and stage, the bounds and the band.
    """
    by_id = {z.id: z for z in facility.zones}
    notes: list[str] = []
    done: set[str] = set()
    for zid in zone_ids:
        z = by_id.get(zid)
        if z is None or z.recipe is None:
            continue
        rec = facility.recipes[z.recipe]
        if rec.id in done:  # one message per recipe stage, naming every zone it concerns
            continue
        done.add(rec.id)
        zids = [i for i in zone_ids if i in by_id and by_id[i].recipe == z.recipe]
        zid = ", ".join(repr(i) for i in zids)
        for st in rec.stages:
            for q, lo, hi, db, h, unit, fields in (
                    ("T", st.t_min_c, st.t_max_c, db_t_k, swing_t_k, "K", "t_min_c/t_max_c"),
                    ("RH", st.rh_min_pct, st.rh_max_pct, db_rh_pct, swing_rh_pct, "%RH",
                     "rh_min_pct/rh_max_pct")):
                span = hi - lo
                where = (f"zones {zid}, recipe {rec.id!r} stage {st.name!r}: {q} bounds "
                         f"[{lo:g}, {hi:g}] span {span:g} {unit}")
                if span < 2.0 * h - 1e-9:
                    raise SpecError(
                        f"{where}, narrower than the {controller} controller's on/off swing "
                        f"(± {h:g} {unit} = {2 * h:g} {unit}): no band fits inside the bounds; "
                        f"widen the stage's {fields}")
                d, _, _ = _effective(lo, hi, db, h, symmetric)
                if float(d) < db - 1e-9:
                    need = (f"setpoint ± ({db:g} + {h:g}) {unit}" if symmetric
                            else f"setpoint ± {db:g} {unit}")
                    notes.append(
                        f"{where} cannot hold the {controller} controller's band ({need}): its "
                        f"deadband there is narrowed to ± {float(d):g} {unit}")
            b = zone_bands(np.array([st.t_min_c]), np.array([st.t_max_c]),
                           np.array([st.rh_min_pct]), np.array([st.rh_max_pct]), db_t_k=db_t_k,
                           db_rh_pct=db_rh_pct, swing_t_k=swing_t_k, swing_rh_pct=swing_rh_pct,
                           symmetric=symmetric)
            t_lo, t_hi, rh_lo, rh_hi = (float(x[0]) for x in (b.t_lo, b.t_hi, b.rh_lo, b.rh_hi))
            v_lo = float(saturation_vapour_pressure_kpa(t_lo, check=False)) * (1 - rh_hi / 100)
            v_hi = float(saturation_vapour_pressure_kpa(t_hi, check=False)) * (1 - rh_lo / 100)
            for part, vpd in (("day", st.vpd_day_kpa), ("night", st.vpd_night_kpa)):
                if v_lo - 1e-9 <= vpd <= v_hi + 1e-9:
                    continue
                tc, rc, vc = (t_lo, rh_hi, v_lo) if vpd < v_lo else (t_hi, rh_lo, v_hi)
                notes.append(
                    f"zones {zid}, recipe {rec.id!r} stage {st.name!r}: the {part} VPD target "
                    f"{vpd:g} kPa lies outside what the {controller} controller's setpoint box "
                    f"(T [{t_lo:g}, {t_hi:g}] degC x RH [{rh_lo:g}, {rh_hi:g}] %) can hold "
                    f"(VPD {v_lo:.3f}-{v_hi:.3f} kPa): it holds {tc:g} degC / {rc:g} % "
                    f"(VPD {vc:.3f} kPa); the bounds win over the target")
    return notes
