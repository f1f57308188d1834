"""Energy-optimal VPD decomposition (paper eqs. 6-9) and the cascading VPD outer loop.

The outer loop of the cascade (paper Sec. III-A/B, Fig. 2) picks the temperature and humidity
setpoints ``(T*, RH*)`` on the VPD constraint surface that minimise the energy proxy of eq. (6)

.. math::

    E(T, RH) = \\alpha_h\\max(T - T_{cur}, 0) + \\alpha_c\\max(T_{cur} - T, 0)
             + \\alpha_d\\max(RH_{cur} - RH, 0) + \\alpha_m\\max(RH - RH_{cur}, 0)

subject to the VPD constraint, :math:`T_{min} \\le T \\le T_{max}`,
:math:`RH_{min} \\le RH \\le RH_{max}`. On the constraint (eq. 8, air mode)
:math:`RH^*(T) = 100(1 - VPD/e_s(T))`, which is strictly increasing in T, so the RH bounds are
an interval of T and the problem is 1-D (eq. 9).

Exact solution. The breakpoints :math:`T_{cur}` and :math:`T_{rh}` (where
:math:`RH^*(T_{rh}) = RH_{cur}`) split the feasible interval into at most three pieces; on each
piece :math:`E = a T + b\\,RH^*(T) + c` with constants a, b, c:

* :math:`T > \\max(T_{cur}, T_{rh})`: heating and humidifying, E increasing;
* :math:`T < \\min(T_{cur}, T_{rh})`: cooling and dehumidifying, E decreasing;
* :math:`T_{rh} < T < T_{cur}`: cooling and humidifying, :math:`-\\alpha_c T + \\alpha_m RH^*`,
  concave (RH* is concave in T because :math:`1/e_s` is convex), so its minimum is at an end;
* :math:`T_{cur} < T < T_{rh}`: heating and dehumidifying, :math:`\\alpha_h T - \\alpha_d RH^*`,
  **convex**, so the minimum can be interior, where :math:`dRH^*/dT = \\alpha_h/\\alpha_d`.

The candidate set is therefore the feasible interval's ends, :math:`T_{cur}`, :math:`T_{rh}`
and the stationary points of each piece; evaluating all of them gives the global minimum. (A
candidate list of ends and breakpoints alone, without the stationary point, misses the
interior optimum of the heat-and-dehumidify piece; ``tests/twin/control`` has a case.)
Roots are found by Brent's method to 1e-9 in T.

Leaf and canopy modes (eqs. 3 and the multi-point average of Sec. III-A). The leaf-air
temperature offsets :math:`\\Delta_i = T_{leaf,i} - T_{air}` measured at the outer-loop sample
are held constant over the outer period, and the air's vapour pressure
:math:`e_a = e_s(T)RH/100` is taken as uniform over the canopy (well-mixed moisture), so

.. math:: VPD_{canopy}(T, RH) = \\frac{1}{n}\\sum_i e_s(T + \\Delta_i) - e_s(T)\\frac{RH}{100},
          \\qquad RH^*(T) = 100\\,\\frac{\\bar e_s(T+\\Delta) - VPD}{e_s(T)}.

Leaf mode is the case n = 1 (eq. 3); air mode is :math:`\\Delta = 0` (eq. 2). RH*(T) is
checked to be increasing on the bounds (it is for leaf offsets of a few kelvin); stationary
points are bracketed on a 256-interval grid of each piece and refined by Brent (in air mode
g is monotone, so the piece's ends bracket its only root). dRH*/dT is analytic.

Many zones at once (the zone policies): :func:`solve_decomposition_air` solves air mode
element-wise over arrays in closed form (same candidates; the RH bounds and T_rh through the
inverse of eq. 1, the stationary point by bisection and Newton steps), compiled
(:func:`twin.control.fast.decomposition_kernel`) with :func:`solve_decomposition_air_reference`
as its numpy twin. :func:`energy_coefficients` gives the α of eq. (6) per zone from the
equipment (:class:`twin.control.equipment.ZoneEquipment`) and the tariff.

Units: T in degC, RH in %, VPD in kPa; :math:`\\alpha_h, \\alpha_c` in cost per K and
:math:`\\alpha_d, \\alpha_m` in cost per %RH (any consistent cost unit, e.g. kWh).

References
----------
.. [1] Paper (seed) Sec. III-B, eqs. (1)-(3), (6)-(9).
.. [2] R. P. Brent, *Algorithms for Minimization without Derivatives*, Prentice-Hall, 1973.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import brentq

from twin.control.equipment import ZoneEquipment
from twin.control.fast import decomposition_kernel
from twin.errors import DomainError, TwinError
from twin.psychro import (
    MAGNUS_A_KPA,
    MAGNUS_B,
    MAGNUS_C_C,
    d_saturation_vapour_pressure_kpa_per_k,
    rh_for_vpd,
    saturation_vapour_pressure_kpa,
)

__all__ = [
    "AirDecomposition",
    "CascadeVPD",
    "DecompositionResult",
    "EnergyCoefficients",
    "InfeasibleVPDError",
    "energy_coefficients",
    "energy_cost",
    "rh_star_pct",
    "solve_decomposition",
    "solve_decomposition_air",
    "solve_decomposition_air_reference",
    "t_for_rh_star",
]

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

VPDMode = Literal["air", "leaf", "canopy"]
_XTOL = 1e-12
_GRID = 256


class InfeasibleVPDError(TwinError, ValueError):
    """No temperature within the bounds meets the VPD target with RH inside its bounds."""


@dataclass(frozen=True)
class EnergyCoefficients:
    """Energy cost coefficients of eq. (6), each >= 0.

    Attributes
    ----------
    heat : float
        α_h, cost of raising T [cost/K].
    cool : float
        α_c, cost of lowering T [cost/K].
    dehum : float
        α_d, cost of lowering RH [cost/%RH].
    hum : float
        α_m, cost of raising RH [cost/%RH].
    """

    heat: float
    cool: float
    dehum: float
    hum: float

    def __post_init__(self) -> None:
        for name in ("heat", "cool", "dehum", "hum"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise DomainError(f"alpha {name}: expected a finite value >= 0, found {v!r}")


@dataclass(frozen=True)
class DecompositionResult:
    """Solution of eq. (9).

    Attributes
    ----------
    t_c : float
        T* [degC].
    rh_pct : float
        RH* [%].
    cost : float
        E(T*, RH*) [cost].
    t_feasible_c : tuple of float
        Feasible interval of T (T bounds intersected with the RH bounds) [degC].
    candidates_c : tuple of float
        Every candidate temperature evaluated [degC].
    """

    t_c: float
    rh_pct: float
    cost: float
    t_feasible_c: tuple[float, float]
    candidates_c: tuple[float, ...]


def energy_cost(
    t_c: float, rh_pct: float, *, t_cur_c: float, rh_cur_pct: float, alpha: EnergyCoefficients
) -> float:
    """Energy proxy E(T, RH) of eq. (6) [cost]."""
    return (
        alpha.heat * max(t_c - t_cur_c, 0.0)
        + alpha.cool * max(t_cur_c - t_c, 0.0)
        + alpha.dehum * max(rh_cur_pct - rh_pct, 0.0)
        + alpha.hum * max(rh_pct - rh_cur_pct, 0.0)
    )


def rh_star_pct(
    t_c: float, *, vpd_kpa: float, leaf_offsets_k: Sequence[float] = (0.0,)
) -> float:
    """RH on the VPD constraint at air temperature ``t_c`` (eq. 8; leaf/canopy form above).

    Parameters
    ----------
    t_c : float
        Air temperature [degC].
    vpd_kpa : float
        VPD target [kPa].
    leaf_offsets_k : sequence of float
        Leaf (or canopy point) minus air temperature [K]; ``(0.0,)`` is air VPD.

    Returns
    -------
    float
        RH* [%]; may lie outside [0, 100] where the target is unreachable at ``t_c``.
    """
    if len(leaf_offsets_k) == 1 and leaf_offsets_k[0] == 0.0:
        return float(rh_for_vpd(t_c, vpd_kpa, check=False))
    es_air = float(saturation_vapour_pressure_kpa(t_c, check=False))
    es_leaf = float(
        np.mean(saturation_vapour_pressure_kpa(t_c + np.asarray(leaf_offsets_k), check=False))
    )
    return 100.0 * (es_leaf - vpd_kpa) / es_air


def _drh_dt(t_c, *, vpd_kpa: float, leaf_offsets_k: Sequence[float]):
    """dRH*/dT [%/K] (scalar or array ``t_c``), analytic from e_s and de_s/dT of eq. (1).

    .. math:: \\frac{dRH^*}{dT} = 100\\,\\frac{\\bar e_s'(T+\\Delta)e_s(T)
              - (\\bar e_s(T+\\Delta) - VPD)e_s'(T)}{e_s(T)^2}
    """
    t = np.asarray(t_c, dtype=float)
    offs = np.asarray(leaf_offsets_k, dtype=float).reshape((-1,) + (1,) * t.ndim)
    es_a = saturation_vapour_pressure_kpa(t, check=False)
    des_a = d_saturation_vapour_pressure_kpa_per_k(t, check=False)
    es_l = np.mean(saturation_vapour_pressure_kpa(t + offs, check=False), axis=0)
    des_l = np.mean(d_saturation_vapour_pressure_kpa_per_k(t + offs, check=False), axis=0)
    out = 100.0 * (des_l * es_a - (es_l - vpd_kpa) * des_a) / es_a**2
    return float(out) if out.ndim == 0 else out


def _rh_star_vec(t_c: np.ndarray, *, vpd_kpa: float, leaf_offsets_k: Sequence[float]) -> np.ndarray:
    offs = np.asarray(leaf_offsets_k, dtype=float).reshape(-1, 1)
    es_a = saturation_vapour_pressure_kpa(t_c, check=False)
    es_l = np.mean(saturation_vapour_pressure_kpa(t_c + offs, check=False), axis=0)
    return 100.0 * (es_l - vpd_kpa) / es_a


def t_for_rh_star(
    rh_pct: float,
    *,
    vpd_kpa: float,
    t_lo_c: float,
    t_hi_c: float,
    leaf_offsets_k: Sequence[float] = (0.0,),
) -> float | None:
    """Temperature in ``[t_lo_c, t_hi_c]`` where RH*(T) = ``rh_pct`` (Brent, |ΔT| < 1e-9 K).

    Returns None when ``rh_pct`` is outside [RH*(t_lo), RH*(t_hi)] (RH* increasing).
    """

    def f(t: float) -> float:
        return rh_star_pct(t, vpd_kpa=vpd_kpa, leaf_offsets_k=leaf_offsets_k) - rh_pct

    f_lo, f_hi = f(t_lo_c), f(t_hi_c)
    if f_lo == 0.0:
        return t_lo_c
    if f_hi == 0.0:
        return t_hi_c
    if f_lo > 0.0 or f_hi < 0.0:
        return None
    return float(brentq(f, t_lo_c, t_hi_c, xtol=_XTOL, rtol=4 * np.finfo(float).eps))


def _check_increasing(*, vpd_kpa: float, t_min_c: float, t_max_c: float,
                      leaf_offsets_k: Sequence[float]) -> None:
    ts = np.linspace(t_min_c, t_max_c, _GRID + 1)
    rh = _rh_star_vec(ts, vpd_kpa=vpd_kpa, leaf_offsets_k=leaf_offsets_k)
    if np.any(np.diff(rh) <= 0):
        i = int(np.argmax(np.diff(rh) <= 0))
        raise DomainError(
            "RH*(T): expected increasing in T on the bounds (needed for the exact solution), "
            f"found RH*({ts[i]:.3f}) = {rh[i]:.4f} % >= RH*({ts[i + 1]:.3f}) = {rh[i + 1]:.4f} % "
            f"with leaf offsets {list(leaf_offsets_k)!r} K"
        )


def solve_decomposition(
    *,
    vpd_target_kpa: float,
    t_cur_c: float,
    rh_cur_pct: float,
    t_min_c: float,
    t_max_c: float,
    rh_min_pct: float,
    rh_max_pct: float,
    alpha: EnergyCoefficients,
    leaf_offsets_k: Sequence[float] = (0.0,),
) -> DecompositionResult:
    """Solve eq. (9) exactly: the global minimum of E(T, RH*(T)) over the feasible T interval.

    Parameters
    ----------
    vpd_target_kpa : float
        VPD target [kPa], > 0.
    t_cur_c, rh_cur_pct : float
        Current air temperature [degC] and RH [%] (the reference point of eq. 6).
    t_min_c, t_max_c : float
        Temperature bounds [degC], within [-40, 60].
    rh_min_pct, rh_max_pct : float
        RH bounds [%], within [0, 100].
    alpha : EnergyCoefficients
        α_h, α_c, α_d, α_m.
    leaf_offsets_k : sequence of float
        Leaf/canopy minus air temperatures [K]; ``(0.0,)`` for air VPD.

    Returns
    -------
    DecompositionResult

    Raises
    ------
    InfeasibleVPDError
        No T in the bounds meets the VPD with RH in its bounds (the message says which bound).
    DomainError
        Bounds out of order or outside the psychrometric range, VPD <= 0, RH*(T) not increasing.
    """
    vals = dict(vpd_target_kpa=vpd_target_kpa, t_cur_c=t_cur_c, rh_cur_pct=rh_cur_pct,
                t_min_c=t_min_c, t_max_c=t_max_c, rh_min_pct=rh_min_pct, rh_max_pct=rh_max_pct)
    for k, v in vals.items():
        if not math.isfinite(float(v)):
            raise DomainError(f"{k}: expected a finite number, found {v!r}")
    if not vpd_target_kpa > 0:
        raise DomainError(f"vpd_target_kpa: expected > 0, found {vpd_target_kpa!r}")
    if not -40.0 <= t_min_c <= t_max_c <= 60.0:
        raise DomainError(
            "T bounds: expected -40 <= t_min_c <= t_max_c <= 60 degC, found "
            f"[{t_min_c!r}, {t_max_c!r}]"
        )
    if not 0.0 <= rh_min_pct <= rh_max_pct <= 100.0:
        raise DomainError(
            f"RH bounds: expected 0 <= rh_min_pct <= rh_max_pct <= 100 %, found "
            f"[{rh_min_pct!r}, {rh_max_pct!r}]"
        )
    offs = tuple(float(x) for x in leaf_offsets_k)
    if not offs or not all(math.isfinite(x) for x in offs):
        raise DomainError(f"leaf_offsets_k: expected >= 1 finite offset, found {offs!r}")
    air = offs == (0.0,)
    if not air and t_max_c > t_min_c:
        _check_increasing(vpd_kpa=vpd_target_kpa, t_min_c=t_min_c, t_max_c=t_max_c,
                          leaf_offsets_k=offs)

    def rh(t: float) -> float:
        return rh_star_pct(t, vpd_kpa=vpd_target_kpa, leaf_offsets_k=offs)

    rh_at_min, rh_at_max = rh(t_min_c), rh(t_max_c)
    if rh_at_max < rh_min_pct:
        raise InfeasibleVPDError(
            f"VPD {vpd_target_kpa:g} kPa: expected RH* >= rh_min {rh_min_pct:g} % somewhere in "
            f"[{t_min_c:g}, {t_max_c:g}] degC, found at most RH*({t_max_c:g} degC) = "
            f"{rh_at_max:.3f} % (target too dry for the RH floor; raise t_max or lower rh_min)"
        )
    if rh_at_min > rh_max_pct:
        raise InfeasibleVPDError(
            f"VPD {vpd_target_kpa:g} kPa: expected RH* <= rh_max {rh_max_pct:g} % somewhere in "
            f"[{t_min_c:g}, {t_max_c:g}] degC, found at least RH*({t_min_c:g} degC) = "
            f"{rh_at_min:.3f} % (target too humid for the RH ceiling; lower t_min or raise rh_max)"
        )
    t_lo = t_for_rh_star(rh_min_pct, vpd_kpa=vpd_target_kpa, t_lo_c=t_min_c, t_hi_c=t_max_c,
                         leaf_offsets_k=offs)
    t_hi = t_for_rh_star(rh_max_pct, vpd_kpa=vpd_target_kpa, t_lo_c=t_min_c, t_hi_c=t_max_c,
                         leaf_offsets_k=offs)
    t_lo = float(t_min_c) if t_lo is None else max(float(t_min_c), t_lo)
    t_hi = float(t_max_c) if t_hi is None else min(float(t_max_c), t_hi)

    cands = [t_lo, t_hi]
    if t_lo < t_cur_c < t_hi:
        cands.append(float(t_cur_c))
    t_rh = t_for_rh_star(rh_cur_pct, vpd_kpa=vpd_target_kpa, t_lo_c=t_lo, t_hi_c=t_hi,
                         leaf_offsets_k=offs)
    if t_rh is not None:
        cands.append(t_rh)
    # stationary points of each piece: a + b dRH*/dT = 0 with the piece's signs
    edges = sorted(set(cands))
    for left, right in zip(edges[:-1], edges[1:], strict=False):
        if right - left <= 1e-9:
            continue
        mid = 0.5 * (left + right)
        a = alpha.heat if mid > t_cur_c else -alpha.cool
        b = alpha.hum if rh(mid) > rh_cur_pct else -alpha.dehum
        if b == 0.0:
            continue

        def g(t: float, a: float = a, b: float = b) -> float:
            return a + b * _drh_dt(t, vpd_kpa=vpd_target_kpa, leaf_offsets_k=offs)

        if air:
            # air mode: dRH*/dT = 100 VPD e_s'/e_s^2 is strictly decreasing (RH* concave), so
            # g is monotone on the piece and has at most one root, bracketed by the ends
            g_l, g_r = g(left), g(right)
            if g_l * g_r < 0.0:
                cands.append(float(brentq(g, left, right, xtol=_XTOL)))
            continue
        grid = np.linspace(left, right, _GRID + 1)
        gv = a + b * _drh_dt(grid, vpd_kpa=vpd_target_kpa, leaf_offsets_k=offs)
        for i in range(_GRID):
            if gv[i] == 0.0:
                cands.append(float(grid[i]))
            elif gv[i] * gv[i + 1] < 0.0:
                cands.append(float(brentq(g, grid[i], grid[i + 1], xtol=_XTOL)))

    best: tuple[float, float, float] | None = None
    for t in cands:
        r = rh(t)
        c = energy_cost(t, r, t_cur_c=t_cur_c, rh_cur_pct=rh_cur_pct, alpha=alpha)
        key = (c, abs(t - t_cur_c))
        if best is None or key < (best[2], abs(best[0] - t_cur_c)):
            best = (t, r, c)
    assert best is not None
    return DecompositionResult(
        t_c=best[0], rh_pct=best[1], cost=best[2], t_feasible_c=(t_lo, t_hi),
        candidates_c=tuple(sorted(cands)),
    )


class CascadeVPD:
    """Outer loop of the cascading VPD controller (paper Fig. 2).

    Block interface: inputs ``t_air_c``, ``rh_pct``, ``vpd_target_kpa`` (and ``t_leaf_c`` in
    leaf mode, ``canopy_t_c`` in canopy mode); outputs ``t_sp_c``, ``rh_sp_pct``, the setpoints
    of the inner temperature and humidity PID loops. The decomposition is re-solved once per
    ``outer_period_s``; between solves the last setpoints are held.

    Bandwidth separation. A cascade is well behaved when the inner loops settle well within one
    outer period, so the outer loop sees them as (nearly) static [Sec. III-A, ref. 10 there]:
    the paper asks for inner loops 3-10× faster. With the closed-loop bandwidth of a sampled
    loop at most a fixed fraction of its sampling rate, the constructor enforces
    ``outer_period_s >= separation * inner_period_s`` with ``separation >= 3`` (default 3;
    up to 10 is the paper's range, more is allowed and only slows the outer loop).

    Parameters
    ----------
    mode : {"air", "leaf", "canopy"}
        Which VPD the target refers to (eqs. 2, 3, multi-point average).
    t_min_c, t_max_c : float
        Temperature bounds [degC].
    rh_min_pct, rh_max_pct : float
        RH bounds [%].
    alpha : EnergyCoefficients
        α_h, α_c, α_d, α_m of eq. (6).
    outer_period_s : float
        Outer-loop period [s].
    inner_period_s : float
        Period of the slowest inner loop [s].
    separation : float, optional
        Minimum ratio outer/inner period (>= 3).
    """

    inputs = ("t_air_c", "rh_pct", "vpd_target_kpa", "t_leaf_c", "canopy_t_c")
    outputs = ("t_sp_c", "rh_sp_pct")

    def __init__(
        self,
        *,
        mode: VPDMode = "air",
        t_min_c: float,
        t_max_c: float,
        rh_min_pct: float,
        rh_max_pct: float,
        alpha: EnergyCoefficients,
        outer_period_s: float,
        inner_period_s: float,
        separation: float = 3.0,
    ) -> None:
        if mode not in ("air", "leaf", "canopy"):
            raise DomainError(f"mode: expected 'air', 'leaf' or 'canopy', found {mode!r}")
        if not separation >= 3.0:
            raise DomainError(f"separation: expected >= 3 (paper: 3-10x), found {separation!r}")
        if not (inner_period_s > 0 and outer_period_s > 0):
            raise DomainError(
                f"periods: expected > 0, found outer {outer_period_s!r} s, "
                f"inner {inner_period_s!r} s"
            )
        if outer_period_s < separation * inner_period_s:
            raise DomainError(
                f"outer_period_s: expected >= {separation:g} x inner_period_s = "
                f"{separation * inner_period_s:g} s (cascade bandwidth separation), found "
                f"{outer_period_s:g} s"
            )
        self.mode: VPDMode = mode
        self.t_min_c, self.t_max_c = float(t_min_c), float(t_max_c)
        self.rh_min_pct, self.rh_max_pct = float(rh_min_pct), float(rh_max_pct)
        self.alpha = alpha
        self.outer_period_s = float(outer_period_s)
        self.inner_period_s = float(inner_period_s)
        self.separation = float(separation)
        self._next_solve_s = -math.inf
        self.setpoints: tuple[float, float] | None = None
        self.last: DecompositionResult | None = None

    def offsets_k(
        self, *, t_air_c: float, t_leaf_c: float | None, canopy_t_c: Sequence[float] | None
    ) -> tuple[float, ...]:
        """Leaf/canopy minus air temperature offsets for the current mode [K]."""
        if self.mode == "air":
            return (0.0,)
        if self.mode == "leaf":
            if t_leaf_c is None or not math.isfinite(t_leaf_c):
                raise DomainError(
                    f"t_leaf_c: expected a finite leaf temperature in leaf mode, found {t_leaf_c!r}"
                )
            return (float(t_leaf_c) - t_air_c,)
        if canopy_t_c is None or len(canopy_t_c) == 0:
            raise DomainError(
                f"canopy_t_c: expected >= 1 canopy temperature in canopy mode, found {canopy_t_c!r}"
            )
        pts = [float(x) for x in canopy_t_c]
        if not all(math.isfinite(x) for x in pts):
            raise DomainError(f"canopy_t_c: expected finite temperatures, found {pts!r}")
        return tuple(x - t_air_c for x in pts)

    def step(
        self,
        *,
        time_s: float,
        t_air_c: float,
        rh_pct: float,
        vpd_target_kpa: float,
        t_leaf_c: float | None = None,
        canopy_t_c: Sequence[float] | None = None,
    ) -> tuple[float, float]:
        """Return ``(t_sp_c, rh_sp_pct)``, re-solving eq. (9) when an outer period has passed.

        Raises
        ------
        InfeasibleVPDError
            From :func:`solve_decomposition`; the held setpoints are kept unchanged.
        """
        if self.setpoints is not None and time_s < self._next_solve_s:
            return self.setpoints
        offs = self.offsets_k(t_air_c=t_air_c, t_leaf_c=t_leaf_c, canopy_t_c=canopy_t_c)
        res = solve_decomposition(
            vpd_target_kpa=vpd_target_kpa, t_cur_c=t_air_c, rh_cur_pct=rh_pct,
            t_min_c=self.t_min_c, t_max_c=self.t_max_c, rh_min_pct=self.rh_min_pct,
            rh_max_pct=self.rh_max_pct, alpha=self.alpha, leaf_offsets_k=offs,
        )
        self.last = res
        self.setpoints = (res.t_c, res.rh_pct)
        self._next_solve_s = time_s + self.outer_period_s
        return self.setpoints


# ----------------------------------------------------------------------------- many zones
def _t_of_es(e_kpa: Array) -> Array:
    """Inverse of eq. (1): the temperature whose e_s is ``e_kpa`` [degC]."""
    x = np.log(np.maximum(e_kpa, 1e-12) / MAGNUS_A_KPA)
    return MAGNUS_C_C * x / (MAGNUS_B - x)


def _drh_dt_air(t_c: Array, vpd: Array) -> Array:
    """dRH*/dT of air mode [%/K], element-wise: 100·VPD·B·C/((T + C)² e_s(T))."""
    es = saturation_vapour_pressure_kpa(t_c, check=False)
    return 100.0 * vpd * MAGNUS_B * MAGNUS_C_C / ((t_c + MAGNUS_C_C) ** 2 * es)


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
    decomposition_kernel(*flat, t, rh, cost, feasible)
    return AirDecomposition(t_c=t.reshape(shape), rh_pct=rh.reshape(shape),
                            cost=cost.reshape(shape), feasible=feasible.reshape(shape))


def solve_decomposition_air_reference(
    *, vpd_target_kpa, t_cur_c, rh_cur_pct, t_min_c, t_max_c, rh_min_pct, rh_max_pct,
    alpha_heat, alpha_cool, alpha_dehum, alpha_hum,
) -> AirDecomposition:
    """Exact air-mode solution of eqs. (6)-(9) for many zones at once, with numpy (the
    reference of the compiled :func:`solve_decomposition_air`).

    Same candidates as :func:`solve_decomposition` (air mode): the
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
        r = rh_for_vpd(t, vpd, check=False)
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
    has = (p1 > p0) & (ad > 0) & (_drh_dt_air(p0, vpd) >= ratio) & (
        _drh_dt_air(p1, vpd) <= ratio)
    x_all = lo_f.copy()
    if has.any():
        # the root search only where the piece has a root (element-wise: the same numbers as
        # over all zones, whose other results would be discarded)
        sel = np.flatnonzero(has) if has.ndim else ()
        a_, b_, rr, vs = p0[sel].copy(), p1[sel], ratio[sel], vpd[sel]
        for _ in range(16):
            mid = 0.5 * (a_ + b_)
            up = _drh_dt_air(mid, vs) > rr  # root lies to the right
            a_ = np.where(up, mid, a_)
            b_ = np.where(up, b_, mid)
        # Newton on g(T) = dRH*/dT - ratio, kept inside the bracket:
        # g'(T) = -dRH*/dT (2/(T+C) + B C/(T+C)^2)
        x = 0.5 * (a_ + b_)
        for _ in range(4):
            d1 = _drh_dt_air(x, vs)
            d2 = -d1 * (2.0 / (x + MAGNUS_C_C) + MAGNUS_B * MAGNUS_C_C / (x + MAGNUS_C_C) ** 2)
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
    rh_out = np.where(feasible, rh_for_vpd(t_out, vpd, check=False),
                      np.clip(rh_for_vpd(t_fb, vpd, check=False), rmin, rmax))
    return AirDecomposition(t_c=t_out, rh_pct=rh_out, cost=np.where(feasible, c_best, np.nan),
                            feasible=feasible)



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

