"""Velocity-form (incremental) PID controller, paper eqs. (10)-(11).

.. math::

    \\Delta u(k) = K_p[e(k) - e(k-1)] + K_i e(k) + K_d[e(k) - 2e(k-1) + e(k-2)], \\qquad
    u(k) = u(k-1) + \\Delta u(k)

with :math:`e = SP - PV` for a direct-acting loop (more output raises the process value, e.g.
a heater) and :math:`e = PV - SP` for a reverse-acting loop (e.g. a cooling coil).

The paper writes :math:`K_i` and :math:`K_d` as per-sample gains. From the textbook
(ISA/standard) form :math:`u = K_p(e + \\frac{1}{T_i}\\int e\\,dt + T_d\\,\\dot e)`, the
backward-difference discretisation with sample period :math:`\\Delta t` gives

.. math:: K_i = K_p \\Delta t / T_i, \\qquad K_d = K_p T_d / \\Delta t

(:func:`gains_from_standard`). Anti-windup is conditional integration [1, Sec. 3.5]: the
integral increment :math:`K_i e(k)` is dropped when the output is already at a limit (after the
P and D increments) and the increment pushes further out. Because the stored state is the
*limited* output
:math:`u(k-1)`, the velocity form cannot wind up through the P and D terms either, and the
output leaves a limit on the first sample after the error changes sign.

Bumpless transfer: changing gains never changes the stored :math:`u(k-1)` or the error
history, so the output after a gain change differs from the one before only by a normal
increment; in manual mode the controller tracks the manual output and the error history, so
the first automatic output starts from the manual value.

:class:`VecVelocityPID` is the same controller on arrays (one element per loop and zone; the
zone policies stack their four loops of all zones into one), tested sample-for-sample against
:class:`VelocityPID`.

References
----------
.. [1] K. J. Åström and T. Hägglund, *PID Controllers: Theory, Design, and Tuning*, 2nd ed.
   ISA, 1995, Sec. 3.5 (windup), Sec. 3.6 (incremental algorithms), Sec. 3.7 (mode switches).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from twin.errors import DomainError

__all__ = ["VecVelocityPID", "VelocityPID", "gains_from_standard", "gains_to_standard"]

Direction = Literal["direct", "reverse"]
Mode = Literal["auto", "manual"]
Array = NDArray[np.float64]


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise DomainError(f"{name}: expected a finite number, found {value!r}")
    return value


def gains_from_standard(
    *, kp: float, ti_s: float, td_s: float, dt_s: float
) -> tuple[float, float, float]:
    """Convert standard-form PID parameters to the per-sample gains of eq. (10).

    Parameters
    ----------
    kp : float
        Proportional gain [output unit / error unit].
    ti_s : float
        Integral time T_i [s], > 0; ``math.inf`` gives no integral action.
    td_s : float
        Derivative time T_d [s], >= 0.
    dt_s : float
        Sample period [s], > 0.

    Returns
    -------
    tuple of float
        ``(kp, ki, kd)`` with :math:`K_i = K_p\\Delta t/T_i`, :math:`K_d = K_p T_d/\\Delta t`.
    """
    if not ti_s > 0:
        raise DomainError(f"ti_s: expected > 0, found {ti_s!r}")
    if not td_s >= 0:
        raise DomainError(f"td_s: expected >= 0, found {td_s!r}")
    if not dt_s > 0:
        raise DomainError(f"dt_s: expected > 0, found {dt_s!r}")
    ki = 0.0 if math.isinf(ti_s) else kp * dt_s / ti_s
    return float(kp), float(ki), float(kp * td_s / dt_s)


def gains_to_standard(
    *, kp: float, ki: float, kd: float, dt_s: float
) -> tuple[float, float, float]:
    """Inverse of :func:`gains_from_standard`: ``(kp, ti_s, td_s)``; ``ti_s`` is inf if ki = 0."""
    if kp == 0:
        raise DomainError("kp: expected a non-zero gain to define Ti and Td, found 0")
    ti = math.inf if ki == 0 else kp * dt_s / ki
    return float(kp), float(ti), float(kd * dt_s / kp)


class VelocityPID:
    """Incremental PID with output limits, conditional integration and bumpless transfer.

    Block interface: inputs ``sp``, ``pv``; output ``u``; state ``u(k-1), e(k-1), e(k-2)``.

    Parameters
    ----------
    kp : float
        Proportional gain K_p [output unit / error unit], >= 0.
    ki : float
        Integral gain per sample K_i = K_p dt / T_i [output unit / error unit], >= 0.
    kd : float
        Derivative gain per sample K_d = K_p T_d / dt [output unit / error unit], >= 0.
    dt_s : float
        Control period [s], > 0 (the gains are tied to it).
    u_min, u_max : float
        Output limits [output unit], ``u_min < u_max``.
    direction : {"direct", "reverse"}
        ``"direct"``: e = SP - PV (output raises PV); ``"reverse"``: e = PV - SP.
    u0 : float, optional
        Initial output [output unit]; default ``u_min``.
    """

    inputs = ("sp", "pv")
    outputs = ("u",)

    def __init__(
        self,
        kp: float,
        ki: float,
        kd: float,
        *,
        dt_s: float,
        u_min: float,
        u_max: float,
        direction: Direction = "direct",
        u0: float | None = None,
    ) -> None:
        self.dt_s = _finite("dt_s", dt_s)
        if self.dt_s <= 0:
            raise DomainError(f"dt_s: expected > 0, found {dt_s!r}")
        self.u_min = _finite("u_min", u_min)
        self.u_max = _finite("u_max", u_max)
        if not self.u_min < self.u_max:
            raise DomainError(f"limits: expected u_min < u_max, found {u_min!r} >= {u_max!r}")
        if direction not in ("direct", "reverse"):
            raise DomainError(f"direction: expected 'direct' or 'reverse', found {direction!r}")
        self.direction: Direction = direction
        self.set_gains(kp, ki, kd)
        self.mode: Mode = "auto"
        self.reset(u0=self.u_min if u0 is None else u0)

    @property
    def params(self) -> dict[str, float | str]:
        """Block parameters."""
        return {
            "kp": self.kp,
            "ki": self.ki,
            "kd": self.kd,
            "dt_s": self.dt_s,
            "u_min": self.u_min,
            "u_max": self.u_max,
            "direction": self.direction,
        }

    @property
    def u(self) -> float:
        """Last output u(k-1) [output unit]."""
        return self._u

    def reset(self, *, u0: float) -> None:
        """Clear the error history and set the held output to ``u0`` (clipped to the limits)."""
        self._u = min(max(_finite("u0", u0), self.u_min), self.u_max)
        self._e1: float | None = None
        self._e2: float | None = None

    def set_gains(self, kp: float, ki: float, kd: float) -> None:
        """Change the gains without a bump (state u(k-1), e(k-1), e(k-2) is kept).

        Parameters
        ----------
        kp, ki, kd : float
            New per-sample gains, each finite and >= 0.
        """
        gains = [_finite(n, v) for n, v in (("kp", kp), ("ki", ki), ("kd", kd))]
        for n, v in zip(("kp", "ki", "kd"), gains, strict=True):
            if v < 0:
                raise DomainError(f"{n}: expected >= 0 (use direction for sign), found {v!r}")
        self.kp, self.ki, self.kd = gains

    def set_mode(self, mode: Mode, *, u_manual: float | None = None) -> None:
        """Switch between ``"auto"`` and ``"manual"``.

        Parameters
        ----------
        mode : {"auto", "manual"}
            New mode.
        u_manual : float, optional
            Manual output [output unit], required when entering manual mode; clipped to limits.
            Switching to auto continues from the held (manual) output: bumpless.
        """
        if mode == "manual":
            if u_manual is None:
                raise DomainError(
                    "u_manual: expected a number when switching to manual, found None"
                )
            self._u = min(max(_finite("u_manual", u_manual), self.u_min), self.u_max)
        elif mode != "auto":
            raise DomainError(f"mode: expected 'auto' or 'manual', found {mode!r}")
        self.mode = mode

    def set_manual_output(self, u_manual: float) -> None:
        """Change the manual output while in manual mode [output unit]."""
        if self.mode != "manual":
            raise DomainError(
                f"mode: expected 'manual' to set a manual output, found {self.mode!r}"
            )
        self._u = min(max(_finite("u_manual", u_manual), self.u_min), self.u_max)

    def error(self, sp: float, pv: float) -> float:
        """Control error e [error unit] for this loop's direction."""
        return sp - pv if self.direction == "direct" else pv - sp

    def increments(self, e: float) -> tuple[float, float, float]:
        """The three factors multiplying K_p, K_i, K_d in eq. (10) for the error ``e``.

        On the first sample (no history) the differences are taken as zero, so a controller
        never kicks on its first call.
        """
        e1 = e if self._e1 is None else self._e1
        e2 = e1 if self._e2 is None else self._e2
        return e - e1, e, e - 2.0 * e1 + e2

    def step(self, sp: float, pv: float) -> float:
        """One control period: eqs. (10)-(11) with limits and conditional integration.

        Parameters
        ----------
        sp : float
            Setpoint [process unit].
        pv : float
            Measured process value [process unit].

        Returns
        -------
        float
            Output u(k) [output unit], within ``[u_min, u_max]``.
        """
        e = self.error(_finite("sp", sp), _finite("pv", pv))
        dp, di, dd = self.increments(e)
        if self.mode == "auto":
            u_pd = self._u + self.kp * dp + self.kd * dd
            du_i = self.ki * di
            # conditional integration: no integral increment that pushes an output already at
            # (or driven by P/D beyond) a limit further out; otherwise integrate, then clip
            if not ((u_pd >= self.u_max and du_i > 0) or (u_pd <= self.u_min and du_i < 0)):
                u_pd += du_i
            self._u = min(max(u_pd, self.u_min), self.u_max)
        self._e2 = self._e1 if self._e1 is not None else e
        self._e1 = e
        return self._u


class VecVelocityPID:
    """Velocity-form PID (paper eqs. 10-11) on arrays of zones.

    The same equations, limits, conditional integration and first-sample rule (no derivative
    kick) as :class:`VelocityPID`, element-wise over zones.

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

