"""Psychrometrics of moist air: saturation vapour pressure, VPD, humidity, enthalpy.

Pure, vectorised functions. Every function accepts scalars or numpy arrays (which broadcast
against each other) and returns a ``float`` for all-scalar input, an ``ndarray`` otherwise.
Temperatures are given in degrees Celsius and relative humidity in percent at this edge of the
package (named ``*_c`` and ``*_pct``); pressures are in kPa, humidity ratios in kg/kg of dry air.

Validation is vectorised (one ``min`` and one ``max`` per argument) and raises
:class:`twin.errors.DomainError` naming the argument, the allowed range and the first offending
value. Hot loops that have already validated their inputs can pass ``check=False``.

Equation numbers "paper eq. N" refer to the Canopy specification paper (IOGRUCloud, Section III)
as it compiles: eq. 1 (``eq:tetens``) saturation vapour pressure, eq. 2 (``eq:vpd``) air VPD,
eq. 3 (``eq:vpd_leaf``) leaf VPD, eq. 5 (``eq:rh_param``) the RH that yields a target VPD at a
given temperature (the project brief calls the last one "eq. 7").

References
----------
.. [1] O. A. Alduchov and R. E. Eskridge, "Improved Magnus form approximation of saturation vapor
   pressure," *J. Appl. Meteorol.*, vol. 35, no. 4, pp. 601--609, 1996.
.. [2] ASHRAE, *ASHRAE Handbook---Fundamentals (SI)*, ch. 1 "Psychrometrics". Atlanta, GA, USA:
   ASHRAE, 2017.
.. [3] R. G. Allen, L. S. Pereira, D. Raes, and M. Smith, "Crop evapotranspiration: Guidelines for
   computing crop water requirements," FAO Irrigation and Drainage Paper 56, FAO, Rome, 1998.
.. [4] W. Wagner et al., "The IAPWS industrial formulation 1997 for the thermodynamic properties of
   water and steam," *J. Eng. Gas Turbines Power*, vol. 122, no. 1, pp. 150--184, 2000.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.errors import DomainError

__all__ = [
    "MAGNUS_A_KPA",
    "MAGNUS_B",
    "MAGNUS_C_C",
    "EPSILON_MW_RATIO",
    "R_V_J_PER_KG_K",
    "T_ZERO_CELSIUS_K",
    "P_STANDARD_KPA",
    "CP_DRY_AIR_KJ_PER_KG_K",
    "CP_VAPOUR_KJ_PER_KG_K",
    "H_VAPORISATION_0C_KJ_PER_KG",
    "ISA_PRESSURE_COEFF_PER_M",
    "ISA_PRESSURE_EXPONENT",
    "T_MIN_C",
    "T_MAX_C",
    "ELEVATION_MIN_M",
    "ELEVATION_MAX_M",
    "saturation_vapour_pressure_kpa",
    "d_saturation_vapour_pressure_kpa_per_k",
    "vapour_pressure_kpa",
    "vpd_air_kpa",
    "vpd_air_sensitivities",
    "vpd_leaf_kpa",
    "vpd_canopy_kpa",
    "rh_for_vpd",
    "dew_point_c",
    "humidity_ratio_kg_per_kg",
    "rh_from_humidity_ratio",
    "absolute_humidity_kg_m3",
    "enthalpy_moist_air_kj_per_kg",
    "atmospheric_pressure_kpa",
]

# --------------------------------------------------------------------------------------------
# Constants (unit, source)
# --------------------------------------------------------------------------------------------

#: Magnus prefactor [kPa]; Alduchov & Eskridge 1996 [1] "AERK" (6.1094 hPa); paper eq. 1.
MAGNUS_A_KPA: float = 0.61094
#: Magnus exponent coefficient [-]; Alduchov & Eskridge 1996 [1]; paper eq. 1.
MAGNUS_B: float = 17.625
#: Magnus temperature offset [degC]; Alduchov & Eskridge 1996 [1]; paper eq. 1.
MAGNUS_C_C: float = 243.04

#: Ratio of molar masses of water vapour and dry air, M_w/M_da [-]; ASHRAE 2017 ch. 1 eq. 20 [2].
EPSILON_MW_RATIO: float = 0.621945
#: Specific gas constant of water vapour [J/(kg K)]; R/M_w = 8.314/0.018015, ASHRAE 2017 ch. 1 [2].
R_V_J_PER_KG_K: float = 461.5
#: Offset between the Celsius and Kelvin scales [K]; SI definition.
T_ZERO_CELSIUS_K: float = 273.15
#: Standard atmospheric pressure at sea level [kPa]; ISO 2533 / ASHRAE 2017 ch. 1 Table 1 [2].
P_STANDARD_KPA: float = 101.325

#: Specific heat of dry air used in the enthalpy equation [kJ/(kg K)]; ASHRAE 2017 ch. 1 eq. 32.
CP_DRY_AIR_KJ_PER_KG_K: float = 1.006
#: Specific heat of water vapour used in the enthalpy equation [kJ/(kg K)];
#: ASHRAE 2017 ch. 1 eq. 32.
CP_VAPOUR_KJ_PER_KG_K: float = 1.86
#: Enthalpy of saturated water vapour at 0 degC [kJ/kg]; ASHRAE 2017 ch. 1 eq. 32.
H_VAPORISATION_0C_KJ_PER_KG: float = 2501.0

#: ISA troposphere coefficient L/T0 = 0.0065/288.15 [1/m]; ASHRAE 2017 ch. 1 eq. 3 [2].
ISA_PRESSURE_COEFF_PER_M: float = 2.25577e-5
#: ISA troposphere exponent g M/(R L) [-]; ASHRAE 2017 ch. 1 eq. 3 [2].
ISA_PRESSURE_EXPONENT: float = 5.2559

#: Lowest air/leaf temperature accepted [degC]; lower end of the AERK fit range [1].
T_MIN_C: float = -40.0
#: Highest air/leaf temperature accepted [degC]; Canopy limit (AERK fitted to 50 degC [1]; the
#: error at 60 degC is +0.39 %, see ``saturation_vapour_pressure_kpa``).
T_MAX_C: float = 60.0
#: Lowest elevation accepted [m]; ASHRAE 2017 ch. 1 Table 1 starts at -500 m [2].
ELEVATION_MIN_M: float = -500.0
#: Highest elevation accepted [m]; top of the ISA troposphere, where eq. 3 of [2] stops applying.
ELEVATION_MAX_M: float = 11000.0

_FloatOrArray = float | NDArray[np.float64]


# --------------------------------------------------------------------------------------------
# Validation helpers (vectorised; the slow path only runs when an error is raised)
# --------------------------------------------------------------------------------------------


def _arr(x: ArrayLike) -> NDArray[np.float64]:
    return np.asarray(x, dtype=np.float64)


def _out(x: Any) -> _FloatOrArray:
    """Return a Python float for 0-d results, the array otherwise."""
    if np.ndim(x) == 0:
        return float(x)
    return x


def _where(mask: NDArray[np.bool_]) -> tuple[str, int | tuple[int, ...]]:
    """Describe the first True element of ``mask``: (" at index i", flat index)."""
    flat = int(np.argmax(mask))
    if mask.ndim == 0:
        return "", 0
    idx = tuple(int(i) for i in np.unravel_index(flat, mask.shape))
    return f" at index {idx[0] if len(idx) == 1 else idx}", flat


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def _check_range(
    name: str,
    x: NDArray[np.float64],
    *,
    lo: float | None,
    hi: float | None,
    unit: str,
    lo_open: bool = False,
    what: str = "",
) -> None:
    """Raise DomainError unless every element of ``x`` is finite and inside [lo, hi].

    Two reductions (min, max) on the happy path; NaN propagates through ``min``.
    """
    if x.size == 0:
        return
    xmin = float(np.min(x))
    xmax = float(np.max(x))
    ok_lo = lo is None or (xmin > lo if lo_open else xmin >= lo)
    ok_hi = hi is None or xmax <= hi
    if ok_lo and ok_hi and np.isfinite(xmin) and np.isfinite(xmax):
        return
    lo_s = "-inf" if lo is None else _fmt(lo)
    hi_s = "inf" if hi is None else _fmt(hi)
    open_b = "(" if lo_open or lo is None else "["
    close_b = ")" if hi is None else "]"
    expected = f"{name} must be finite and in {open_b}{lo_s}, {hi_s}{close_b} {unit}{what}"
    bad = ~np.isfinite(x)
    if lo is not None:
        bad |= (x <= lo) if lo_open else (x < lo)
    if hi is not None:
        bad |= x > hi
    loc, flat = _where(bad)
    found = x.reshape(-1)[flat] if x.ndim else x
    raise DomainError(f"{expected}; found {_fmt(float(found))}{loc}")


def _check_t(name: str, t: NDArray[np.float64]) -> None:
    _check_range(name, t, lo=T_MIN_C, hi=T_MAX_C, unit="degC", what=" (validity range of eq. 1)")


def _check_rh(name: str, rh: NDArray[np.float64], *, positive: bool = False) -> None:
    _check_range(name, rh, lo=0.0, hi=100.0, unit="%", lo_open=positive)


# --------------------------------------------------------------------------------------------
# Saturation vapour pressure (paper eq. 1)
# --------------------------------------------------------------------------------------------


def saturation_vapour_pressure_kpa(t_c: ArrayLike, *, check: bool = True) -> _FloatOrArray:
    r"""Saturation vapour pressure over liquid water, improved Magnus form (paper eq. 1).

    .. math:: e_s(T) = 0.61094 \exp\left(\frac{17.625\,T}{T + 243.04}\right)

    Parameters
    ----------
    t_c : numeric
        Temperature [degC], in [-40, 60]. Below 0 degC the value is over supercooled water, not
        ice.
    check : bool, default True
        Validate the input domain; ``False`` skips it (hot loops with pre-validated input).

    Returns
    -------
    numeric
        Saturation vapour pressure e_s [kPa].

    Raises
    ------
    DomainError
        ``t_c`` is NaN/inf or outside [-40, 60] degC (only when ``check``).

    Notes
    -----
    Measured relative error against the IAPWS-IF97 saturation line [4] (which reproduces the
    ASHRAE 2017 Table 3 values): at worst -0.25 % in 0--50 degC (near 24 degC; -0.045 % at 0 degC,
    -0.25 % at 20 degC, -0.24 % at 30 degC, +0.075 % at 50 degC), +0.39 % at 60 degC, and +2.6 %
    at 100 degC (104.08 kPa versus 101.418 kPa; outside the accepted range, reachable only with
    ``check=False``). The paper's statement "below 0.01 %" in 0--50 degC does not hold for
    these coefficients.

    References
    ----------
    .. [1] O. A. Alduchov and R. E. Eskridge, "Improved Magnus form approximation of saturation
       vapor pressure," J. Appl. Meteorol., vol. 35, no. 4, pp. 601--609, 1996.
    """
    t = _arr(t_c)
    if check:
        _check_t("t_c", t)
    return _out(MAGNUS_A_KPA * np.exp(MAGNUS_B * t / (t + MAGNUS_C_C)))


def d_saturation_vapour_pressure_kpa_per_k(t_c: ArrayLike, *, check: bool = True) -> _FloatOrArray:
    r"""Slope of the saturation vapour pressure curve, analytic derivative of paper eq. 1.

    .. math:: \frac{de_s}{dT} = e_s(T)\,\frac{17.625 \times 243.04}{(T + 243.04)^2}

    Parameters
    ----------
    t_c : numeric
        Temperature [degC], in [-40, 60].
    check : bool, default True
        Validate the input domain.

    Returns
    -------
    numeric
        de_s/dT [kPa/K] (the FAO-56 slope "Delta" [3], with the AERK coefficients of [1]).

    References
    ----------
    .. [1] O. A. Alduchov and R. E. Eskridge, J. Appl. Meteorol., 35(4):601--609, 1996.
    .. [3] R. G. Allen et al., FAO Irrigation and Drainage Paper 56, 1998, eq. 13.
    """
    t = _arr(t_c)
    if check:
        _check_t("t_c", t)
    s = t + MAGNUS_C_C
    es = MAGNUS_A_KPA * np.exp(MAGNUS_B * t / s)
    return _out(es * (MAGNUS_B * MAGNUS_C_C) / (s * s))


def vapour_pressure_kpa(t_c: ArrayLike, rh_pct: ArrayLike, *, check: bool = True) -> _FloatOrArray:
    r"""Partial pressure of water vapour from temperature and relative humidity.

    .. math:: e_a = e_s(T)\,\mathrm{RH}/100

    Parameters
    ----------
    t_c : numeric
        Air temperature [degC], in [-40, 60].
    rh_pct : numeric
        Relative humidity [%], in [0, 100].
    check : bool, default True
        Validate the input domain.

    Returns
    -------
    numeric
        Actual vapour pressure e_a [kPa].

    References
    ----------
    .. [3] R. G. Allen et al., FAO Irrigation and Drainage Paper 56, 1998, eq. 19 (single-RH form).
    """
    t = _arr(t_c)
    rh = _arr(rh_pct)
    if check:
        _check_t("t_c", t)
        _check_rh("rh_pct", rh)
    return _out(MAGNUS_A_KPA * np.exp(MAGNUS_B * t / (t + MAGNUS_C_C)) * (rh * 0.01))


# --------------------------------------------------------------------------------------------
# Vapour pressure deficit (paper eqs. 2, 3, 5)
# --------------------------------------------------------------------------------------------


def vpd_air_kpa(t_air_c: ArrayLike, rh_pct: ArrayLike, *, check: bool = True) -> _FloatOrArray:
    r"""Air vapour pressure deficit (paper eq. 2).

    .. math:: \mathrm{VPD} = e_s(T_\mathrm{air})\,(1 - \mathrm{RH}/100)

    Parameters
    ----------
    t_air_c : numeric
        Air temperature [degC], in [-40, 60].
    rh_pct : numeric
        Relative humidity [%], in [0, 100].
    check : bool, default True
        Validate the input domain.

    Returns
    -------
    numeric
        VPD [kPa], >= 0.

    References
    ----------
    .. [3] R. G. Allen et al., FAO Irrigation and Drainage Paper 56, 1998, ch. 3 (e_s - e_a).
    """
    t = _arr(t_air_c)
    rh = _arr(rh_pct)
    if check:
        _check_t("t_air_c", t)
        _check_rh("rh_pct", rh)
    return _out(MAGNUS_A_KPA * np.exp(MAGNUS_B * t / (t + MAGNUS_C_C)) * (1.0 - rh * 0.01))


def vpd_air_sensitivities(
    t_air_c: ArrayLike, rh_pct: ArrayLike, *, check: bool = True
) -> tuple[_FloatOrArray, _FloatOrArray]:
    r"""Partial derivatives of the air VPD (paper eq. 2) with respect to T and RH.

    .. math::
        \frac{\partial \mathrm{VPD}}{\partial T} = (1 - \mathrm{RH}/100)\,\frac{de_s}{dT},\qquad
        \frac{\partial \mathrm{VPD}}{\partial \mathrm{RH}} = -\frac{e_s(T)}{100}

    Parameters
    ----------
    t_air_c : numeric
        Air temperature [degC], in [-40, 60].
    rh_pct : numeric
        Relative humidity [%], in [0, 100].
    check : bool, default True
        Validate the input domain.

    Returns
    -------
    dvpd_dt_kpa_per_k : numeric
        dVPD/dT at constant RH [kPa/K], >= 0.
    dvpd_drh_kpa_per_pct : numeric
        dVPD/dRH at constant T [kPa per percentage point of RH], < 0.

    Notes
    -----
    The two partials have different units, so their ratio (the paper's "2--3x") compares one
    kelvin with one percentage point of RH; see ``docs/psychrometrics.md``.
    """
    t = _arr(t_air_c)
    rh = _arr(rh_pct)
    if check:
        _check_t("t_air_c", t)
        _check_rh("rh_pct", rh)
    s = t + MAGNUS_C_C
    es = MAGNUS_A_KPA * np.exp(MAGNUS_B * t / s)
    d_dt = (1.0 - rh * 0.01) * es * (MAGNUS_B * MAGNUS_C_C) / (s * s)
    d_drh = np.broadcast_to(-0.01 * es, np.shape(d_dt)).copy()
    return _out(d_dt), _out(d_drh)


def vpd_leaf_kpa(
    t_leaf_c: ArrayLike, t_air_c: ArrayLike, rh_pct: ArrayLike, *, check: bool = True
) -> _FloatOrArray:
    r"""Leaf-to-air vapour pressure deficit (paper eq. 3).

    .. math::
        \mathrm{VPD}_\mathrm{leaf} = e_s(T_\mathrm{leaf}) - e_s(T_\mathrm{air})\,\mathrm{RH}/100

    The leaf interior is taken as saturated at leaf temperature. The result is negative when the
    leaf is colder than the air's dew point (condensation on the leaf); that is physical and is
    returned as is.

    Parameters
    ----------
    t_leaf_c : numeric
        Leaf (canopy) temperature, e.g. from an infrared sensor [degC], in [-40, 60].
    t_air_c : numeric
        Air temperature [degC], in [-40, 60].
    rh_pct : numeric
        Relative humidity of the air [%], in [0, 100].
    check : bool, default True
        Validate the input domain.

    Returns
    -------
    numeric
        Leaf VPD [kPa].
    """
    tl = _arr(t_leaf_c)
    ta = _arr(t_air_c)
    rh = _arr(rh_pct)
    if check:
        _check_t("t_leaf_c", tl)
        _check_t("t_air_c", ta)
        _check_rh("rh_pct", rh)
    es_leaf = MAGNUS_A_KPA * np.exp(MAGNUS_B * tl / (tl + MAGNUS_C_C))
    es_air = MAGNUS_A_KPA * np.exp(MAGNUS_B * ta / (ta + MAGNUS_C_C))
    return _out(es_leaf - es_air * (rh * 0.01))


def vpd_canopy_kpa(
    t_leaf_c: ArrayLike,
    t_air_c: ArrayLike,
    rh_pct: ArrayLike,
    *,
    axis: int = -1,
    check: bool = True,
) -> _FloatOrArray:
    r"""Canopy VPD: spatial mean of the leaf VPD (paper eq. 3) over canopy points.

    .. math:: \mathrm{VPD}_\mathrm{canopy} = \frac{1}{N}\sum_{i=1}^{N}
        \left[e_s(T_{\mathrm{leaf},i}) - e_s(T_{\mathrm{air},i})\,\mathrm{RH}_i/100\right]

    The three inputs broadcast together with numpy rules (air readings can be per point or
    shared, e.g. a scalar or an array with a length-1 point axis); the mean is taken over
    ``axis`` of the broadcast result. This is the mean of the point VPDs, not the VPD of the
    mean leaf temperature: because e_s is convex the former is never smaller.

    Parameters
    ----------
    t_leaf_c : numeric
        Leaf temperatures at the canopy points [degC], in [-40, 60].
    t_air_c : numeric
        Air temperature(s) [degC], in [-40, 60].
    rh_pct : numeric
        Relative humidity(ies) [%], in [0, 100].
    axis : int, default -1
        Axis of the broadcast inputs that indexes the canopy points.
    check : bool, default True
        Validate the input domain.

    Returns
    -------
    numeric
        Canopy VPD [kPa], with ``axis`` removed.
    """
    leaf = _arr(vpd_leaf_kpa(t_leaf_c, t_air_c, rh_pct, check=check))
    if leaf.ndim == 0:
        raise DomainError(
            "vpd_canopy_kpa needs at least one array argument with a canopy-point axis; "
            "found only scalars (use vpd_leaf_kpa for a single point)"
        )
    if leaf.shape[axis] == 0:
        raise DomainError(f"the canopy-point axis {axis} must have >= 1 point; found 0")
    return _out(np.mean(leaf, axis=axis))


def rh_for_vpd(t_c: ArrayLike, vpd_kpa: ArrayLike, *, check: bool = True) -> _FloatOrArray:
    r"""Relative humidity that yields a target VPD at a given temperature (paper eq. 5).

    .. math:: \mathrm{RH}^*(T) = 100\left(1 - \frac{\mathrm{VPD}_\mathrm{target}}{e_s(T)}\right)

    Parameters
    ----------
    t_c : numeric
        Air temperature [degC], in [-40, 60].
    vpd_kpa : numeric
        Target VPD [kPa], in [0, e_s(t_c)].
    check : bool, default True
        Validate the input domain. With ``check=False`` an infeasible target gives RH < 0.

    Returns
    -------
    numeric
        RH* [%], in [0, 100].

    Raises
    ------
    DomainError
        ``vpd_kpa`` is negative or NaN, or exceeds e_s(t_c) so that no RH in [0, 100] exists.
    """
    t = _arr(t_c)
    vpd = _arr(vpd_kpa)
    if check:
        _check_t("t_c", t)
        _check_range("vpd_kpa", vpd, lo=0.0, hi=None, unit="kPa")
    es = MAGNUS_A_KPA * np.exp(MAGNUS_B * t / (t + MAGNUS_C_C))
    ratio = vpd / es
    if check and ratio.size and float(np.max(ratio)) > 1.0:
        bad = ratio > 1.0
        loc, flat = _where(bad)
        t_b, v_b, es_b = (np.broadcast_to(a, bad.shape).reshape(-1)[flat] for a in (t, vpd, es))
        raise DomainError(
            f"vpd_kpa must be <= e_s(t_c) so that an RH in [0, 100] % exists; found "
            f"vpd_kpa={_fmt(v_b)} kPa > e_s({_fmt(t_b)} degC)={_fmt(es_b)} kPa{loc}"
        )
    return _out(100.0 * (1.0 - ratio))


# --------------------------------------------------------------------------------------------
# Dew point, humidity ratio, absolute humidity, enthalpy
# --------------------------------------------------------------------------------------------


def dew_point_c(t_c: ArrayLike, rh_pct: ArrayLike, *, check: bool = True) -> _FloatOrArray:
    r"""Dew-point temperature, the exact inverse of paper eq. 1 (same coefficients).

    .. math:: T_d = \frac{243.04\,g}{17.625 - g},\qquad g = \ln\frac{e_a}{0.61094}
        = \ln\frac{\mathrm{RH}}{100} + \frac{17.625\,T}{T + 243.04}

    Because it inverts eq. 1 exactly, ``saturation_vapour_pressure_kpa(dew_point_c(T, RH))``
    equals ``vapour_pressure_kpa(T, RH)`` to rounding. Below 0 degC it is the dew point over
    supercooled water (not the frost point).

    Parameters
    ----------
    t_c : numeric
        Air temperature [degC], in [-40, 60].
    rh_pct : numeric
        Relative humidity [%], in (0, 100] (dry air has no dew point).
    check : bool, default True
        Validate the input domain.

    Returns
    -------
    numeric
        Dew point [degC], <= t_c.

    References
    ----------
    .. [1] O. A. Alduchov and R. E. Eskridge, J. Appl. Meteorol., 35(4):601--609, 1996.
    """
    t = _arr(t_c)
    rh = _arr(rh_pct)
    if check:
        _check_t("t_c", t)
        _check_rh("rh_pct", rh, positive=True)
    g = np.log(rh * 0.01) + MAGNUS_B * t / (t + MAGNUS_C_C)
    return _out(MAGNUS_C_C * g / (MAGNUS_B - g))


def _check_p(p: NDArray[np.float64]) -> None:
    _check_range("p_kpa", p, lo=0.0, hi=None, unit="kPa", lo_open=True)


def humidity_ratio_kg_per_kg(
    t_c: ArrayLike, rh_pct: ArrayLike, *, p_kpa: ArrayLike = P_STANDARD_KPA, check: bool = True
) -> _FloatOrArray:
    r"""Humidity ratio (mixing ratio) of moist air.

    .. math:: W = 0.621945\,\frac{e_a}{p - e_a},\qquad e_a = e_s(T)\,\mathrm{RH}/100

    Parameters
    ----------
    t_c : numeric
        Air temperature [degC], in [-40, 60].
    rh_pct : numeric
        Relative humidity [%], in [0, 100].
    p_kpa : numeric, default 101.325
        Total (barometric) pressure [kPa], > e_a.
    check : bool, default True
        Validate the input domain.

    Returns
    -------
    numeric
        W [kg water vapour / kg dry air].

    References
    ----------
    .. [2] ASHRAE Handbook---Fundamentals (SI), 2017, ch. 1, eq. 20 with e_a from eq. 1 (paper).
    """
    t = _arr(t_c)
    rh = _arr(rh_pct)
    p = _arr(p_kpa)
    if check:
        _check_t("t_c", t)
        _check_rh("rh_pct", rh)
        _check_p(p)
    e = MAGNUS_A_KPA * np.exp(MAGNUS_B * t / (t + MAGNUS_C_C)) * (rh * 0.01)
    if check:
        margin = p - e
        if margin.size and float(np.min(margin)) <= 0.0:
            bad = margin <= 0.0
            loc, flat = _where(bad)
            p_b, e_b = (np.broadcast_to(a, bad.shape).reshape(-1)[flat] for a in (p, e))
            raise DomainError(
                f"p_kpa must exceed the vapour pressure e_a; found p_kpa={_fmt(p_b)} kPa "
                f"<= e_a={_fmt(e_b)} kPa{loc}"
            )
    return _out(EPSILON_MW_RATIO * e / (p - e))


#: Relative slack [-] allowed above 100 % RH in ``rh_from_humidity_ratio`` so that a humidity
#: ratio computed at exactly 100 % RH round-trips despite floating-point rounding.
_RH_ROUNDING_SLACK_PCT: float = 1e-9


def rh_from_humidity_ratio(
    t_c: ArrayLike,
    w_kg_per_kg: ArrayLike,
    *,
    p_kpa: ArrayLike = P_STANDARD_KPA,
    check: bool = True,
) -> _FloatOrArray:
    r"""Relative humidity from humidity ratio, the inverse of ``humidity_ratio_kg_per_kg``.

    .. math:: e_a = \frac{p\,W}{0.621945 + W},\qquad \mathrm{RH} = 100\,\frac{e_a}{e_s(T)}

    Parameters
    ----------
    t_c : numeric
        Air temperature [degC], in [-40, 60].
    w_kg_per_kg : numeric
        Humidity ratio [kg/kg dry air], >= 0 and not above saturation at (t_c, p_kpa).
    p_kpa : numeric, default 101.325
        Total pressure [kPa], > 0.
    check : bool, default True
        Validate the input domain. With ``check=False`` supersaturated input gives RH > 100.

    Returns
    -------
    numeric
        RH [%], in [0, 100].

    Raises
    ------
    DomainError
        Invalid inputs, or W above the saturation humidity ratio (RH would exceed 100 %).

    References
    ----------
    .. [2] ASHRAE Handbook---Fundamentals (SI), 2017, ch. 1, eq. 20 solved for e_a.
    """
    t = _arr(t_c)
    w = _arr(w_kg_per_kg)
    p = _arr(p_kpa)
    if check:
        _check_t("t_c", t)
        _check_range("w_kg_per_kg", w, lo=0.0, hi=None, unit="kg/kg")
        _check_p(p)
    e = p * w / (EPSILON_MW_RATIO + w)
    rh = 100.0 * e / (MAGNUS_A_KPA * np.exp(MAGNUS_B * t / (t + MAGNUS_C_C)))
    if check and rh.size and float(np.max(rh)) > 100.0 * (1.0 + _RH_ROUNDING_SLACK_PCT):
        bad = rh > 100.0 * (1.0 + _RH_ROUNDING_SLACK_PCT)
        loc, flat = _where(bad)
        w_b, t_b = (np.broadcast_to(a, bad.shape).reshape(-1)[flat] for a in (w, t))
        raise DomainError(
            f"w_kg_per_kg must not exceed the saturation humidity ratio (RH <= 100 %); found "
            f"w_kg_per_kg={_fmt(w_b)} at t_c={_fmt(t_b)} degC, i.e. RH="
            f"{_fmt(rh.reshape(-1)[flat])} %{loc}"
        )
    return _out(rh)


def absolute_humidity_kg_m3(
    t_c: ArrayLike, rh_pct: ArrayLike, *, check: bool = True
) -> _FloatOrArray:
    r"""Absolute humidity (water vapour density), ideal-gas law for the vapour.

    .. math:: \rho_v = \frac{e_a}{R_v\,(T + 273.15)},\qquad R_v = 461.5\ \mathrm{J/(kg\,K)}

    Parameters
    ----------
    t_c : numeric
        Air temperature [degC], in [-40, 60].
    rh_pct : numeric
        Relative humidity [%], in [0, 100].
    check : bool, default True
        Validate the input domain.

    Returns
    -------
    numeric
        Vapour density rho_v [kg/m^3].

    References
    ----------
    .. [2] ASHRAE Handbook---Fundamentals (SI), 2017, ch. 1 (ideal-gas relations, R_w).
    """
    t = _arr(t_c)
    rh = _arr(rh_pct)
    if check:
        _check_t("t_c", t)
        _check_rh("rh_pct", rh)
    e_pa = 1000.0 * MAGNUS_A_KPA * np.exp(MAGNUS_B * t / (t + MAGNUS_C_C)) * (rh * 0.01)
    return _out(e_pa / (R_V_J_PER_KG_K * (t + T_ZERO_CELSIUS_K)))


def enthalpy_moist_air_kj_per_kg(
    t_c: ArrayLike, w_kg_per_kg: ArrayLike, *, check: bool = True
) -> _FloatOrArray:
    r"""Specific enthalpy of moist air per kg of dry air, ASHRAE 2017 ch. 1 eq. 32.

    .. math:: h = 1.006\,t + W\,(2501 + 1.86\,t)

    Reference state: h = 0 for dry air at 0 degC and liquid water at 0 degC.

    Parameters
    ----------
    t_c : numeric
        Dry-bulb temperature [degC], in [-40, 60].
    w_kg_per_kg : numeric
        Humidity ratio [kg/kg dry air], >= 0.
    check : bool, default True
        Validate the input domain.

    Returns
    -------
    numeric
        h [kJ/kg dry air].

    References
    ----------
    .. [2] ASHRAE Handbook---Fundamentals (SI), 2017, ch. 1, eq. 32.
    """
    t = _arr(t_c)
    w = _arr(w_kg_per_kg)
    if check:
        _check_t("t_c", t)
        _check_range("w_kg_per_kg", w, lo=0.0, hi=None, unit="kg/kg")
    return _out(
        CP_DRY_AIR_KJ_PER_KG_K * t + w * (H_VAPORISATION_0C_KJ_PER_KG + CP_VAPOUR_KJ_PER_KG_K * t)
    )


def atmospheric_pressure_kpa(elevation_m: ArrayLike, *, check: bool = True) -> _FloatOrArray:
    r"""Standard-atmosphere barometric pressure at an elevation, ASHRAE 2017 ch. 1 eq. 3.

    .. math:: p = 101.325\,(1 - 2.25577\times10^{-5} Z)^{5.2559}

    This is the ISA troposphere (T0 = 288.15 K, lapse rate 6.5 K/km); real pressure varies with
    weather by a few percent around it.

    Parameters
    ----------
    elevation_m : numeric
        Elevation above mean sea level Z [m], in [-500, 11000].
    check : bool, default True
        Validate the input domain.

    Returns
    -------
    numeric
        Barometric pressure [kPa].

    References
    ----------
    .. [2] ASHRAE Handbook---Fundamentals (SI), 2017, ch. 1, eq. 3 and Table 1.
    """
    z = _arr(elevation_m)
    if check:
        _check_range("elevation_m", z, lo=ELEVATION_MIN_M, hi=ELEVATION_MAX_M, unit="m")
    return _out(P_STANDARD_KPA * (1.0 - ISA_PRESSURE_COEFF_PER_M * z) ** ISA_PRESSURE_EXPONENT)
