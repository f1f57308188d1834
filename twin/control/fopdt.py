"""Exact discrete first-order-plus-dead-time (FOPDT) plant and its closed-form properties.

The plant is :math:`G(s) = K e^{-Ls} / (Ts + 1)`. With a zero-order hold on the input the
discrete model is exact at the sample instants (no integration error); a dead time that is not
a whole number of samples is handled exactly by splitting the sample interval.

The closed forms are the ones the relay tests compare against:

* ultimate frequency :math:`\\omega_u` from the phase condition
  :math:`-\\omega L - \\arctan(\\omega T) = -\\pi`, ultimate gain
  :math:`K_u = \\sqrt{1 + (\\omega_u T)^2}/|K|`, period :math:`T_u = 2\\pi/\\omega_u`
  [1, Sec. 2.7];
* ideal-relay (amplitude :math:`h`, hysteresis :math:`\\varepsilon`) limit cycle: half-period
  :math:`L + T \\ln\\frac{2|K|h - (|K|h - \\varepsilon)e^{-L/T}}{|K|h - \\varepsilon}` and
  amplitude :math:`|K|h(1 - e^{-L/T}) + \\varepsilon e^{-L/T}`; for :math:`\\varepsilon = 0`
  these are the classic :math:`2L + 2T\\ln(2 - e^{-L/T})` and :math:`|K|h(1 - e^{-L/T})`
  [1, Sec. 2.7], [2]. Derivation: the output crosses :math:`+\\varepsilon`, the relay switches,
  the old input still acts for :math:`L` (so the peak is reached exactly :math:`L` after the
  switch), then the output relaxes exponentially towards :math:`-|K|h` until it crosses
  :math:`-\\varepsilon`.

References
----------
.. [1] K. J. Åström and T. Hägglund, *PID Controllers: Theory, Design, and Tuning*, 2nd ed.
   Research Triangle Park, NC: ISA, 1995.
.. [2] K. J. Åström and T. Hägglund, "Automatic tuning of simple regulators with
   specifications on phase and amplitude margins," *Automatica*, vol. 20, no. 5,
   pp. 645-651, 1984.
"""

from __future__ import annotations

import math
from collections import deque

from scipy.optimize import brentq

from twin.errors import DomainError

__all__ = [
    "FOPDT",
    "fopdt_ultimate",
    "relay_limit_cycle",
]


def _check_positive(name: str, value: float, *, allow_zero: bool = False) -> float:
    value = float(value)
    ok = value >= 0.0 if allow_zero else value > 0.0
    if not (math.isfinite(value) and ok):
        bound = ">= 0" if allow_zero else "> 0"
        raise DomainError(f"{name}: expected a finite value {bound}, found {value!r}")
    return value


class FOPDT:
    """Exact zero-order-hold discretisation of :math:`K e^{-Ls}/(Ts+1)`.

    Block interface: input ``u`` (actuator), output ``y`` (process value), state: the output and
    the queue of delayed inputs.

    Parameters
    ----------
    gain : float
        Static gain K [output unit / input unit]; may be negative (reverse-acting plant).
    time_constant_s : float
        Time constant T [s], > 0.
    dead_time_s : float
        Dead time L [s], >= 0. Any value is exact; it need not be a multiple of ``dt_s``.
    dt_s : float
        Sample period [s] of the zero-order hold.
    y0 : float, optional
        Initial output [output unit]. The input history is initialised to ``u0``.
    u0 : float, optional
        Input held before time 0 [input unit].

    Notes
    -----
    With :math:`a = e^{-\\Delta t/T}`, :math:`L = (d + \\theta)\\Delta t`, :math:`d` integer,
    :math:`0 \\le \\theta < 1`, over one sample the delayed input equals
    :math:`u_{k-d-1}` for :math:`\\theta\\Delta t` and then :math:`u_{k-d}`, so

    .. math:: y_{k+1} = a y_k + K\\,(e^{-(1-\\theta)\\Delta t/T} - a)\\,u_{k-d-1}
              + K\\,(1 - e^{-(1-\\theta)\\Delta t/T})\\,u_{k-d},

    the exact solution of :math:`T\\dot y = -y + K u(t - L)` at the sample instants.
    """

    inputs = ("u",)
    outputs = ("y",)

    def __init__(
        self,
        gain: float,
        time_constant_s: float,
        dead_time_s: float,
        *,
        dt_s: float,
        y0: float = 0.0,
        u0: float = 0.0,
    ) -> None:
        if not math.isfinite(float(gain)):
            raise DomainError(f"gain: expected a finite number, found {gain!r}")
        self.gain = float(gain)
        self.time_constant_s = _check_positive("time_constant_s", time_constant_s)
        self.dead_time_s = _check_positive("dead_time_s", dead_time_s, allow_zero=True)
        self.dt_s = _check_positive("dt_s", dt_s)
        n = self.dead_time_s / self.dt_s
        d = math.floor(n + 1e-12)
        theta = n - d
        if theta < 1e-12:
            theta = 0.0
        self._d = int(d)
        self._a = math.exp(-self.dt_s / self.time_constant_s)
        a_part = math.exp(-(1.0 - theta) * self.dt_s / self.time_constant_s)
        self._b_old = self.gain * (a_part - self._a)  # weight of u[k-d-1]
        self._b_new = self.gain * (1.0 - a_part)  # weight of u[k-d]
        self._u0 = float(u0)
        self._y0 = float(y0)
        self.reset(y0=y0, u0=u0)

    @property
    def params(self) -> dict[str, float]:
        """Parameters of the block: K [-], T [s], L [s], dt [s]."""
        return {
            "gain": self.gain,
            "time_constant_s": self.time_constant_s,
            "dead_time_s": self.dead_time_s,
            "dt_s": self.dt_s,
        }

    def reset(self, *, y0: float | None = None, u0: float | None = None) -> None:
        """Reset the output to ``y0`` and the input history to ``u0``."""
        if y0 is not None:
            self._y0 = float(y0)
        if u0 is not None:
            self._u0 = float(u0)
        self.y = self._y0
        # holds u[k-d-1], ..., u[k-1]; u[k] is appended on each step
        self._hist: deque[float] = deque([self._u0] * (self._d + 1), maxlen=self._d + 2)

    def step(self, u: float) -> float:
        """Apply ``u`` over one sample and return the output at the end of it.

        Parameters
        ----------
        u : float
            Input held constant over ``[k dt, (k+1) dt)`` [input unit].

        Returns
        -------
        float
            Output :math:`y_{k+1}` [output unit].
        """
        self._hist.append(float(u))
        u_old = self._hist[0]  # u[k-d-1]
        u_new = self._hist[1]  # u[k-d]
        self.y = self._a * self.y + self._b_old * u_old + self._b_new * u_new
        return self.y


def fopdt_ultimate(
    *, gain: float, time_constant_s: float, dead_time_s: float
) -> tuple[float, float]:
    """Ultimate gain and period of an FOPDT plant.

    Solves the phase condition :math:`\\omega L + \\arctan(\\omega T) = \\pi` for
    :math:`\\omega_u` (Brent, tolerance 1e-13), then :math:`K_u = \\sqrt{1+(\\omega_u T)^2}/|K|`.

    Parameters
    ----------
    gain : float
        Static gain K [-], non-zero.
    time_constant_s : float
        Time constant T [s], > 0.
    dead_time_s : float
        Dead time L [s], > 0 (a first-order lag without delay never reaches -180°).

    Returns
    -------
    tuple of float
        ``(ku, tu_s)``: ultimate gain [1/K unit] and ultimate period [s].

    References
    ----------
    Åström and Hägglund (1995), Sec. 2.7.
    """
    t = _check_positive("time_constant_s", time_constant_s)
    ell = _check_positive("dead_time_s", dead_time_s)
    k = abs(float(gain))
    if not (math.isfinite(k) and k > 0.0):
        raise DomainError(f"gain: expected a finite non-zero value, found {gain!r}")

    def phase(w: float) -> float:
        return w * ell + math.atan(w * t) - math.pi

    # phase(0) = -pi < 0; at w = pi/L, phase = atan(pi T / L) > 0
    w_u = brentq(phase, 1e-15, math.pi / ell, xtol=1e-14, rtol=1e-14, maxiter=500)
    ku = math.sqrt(1.0 + (w_u * t) ** 2) / k
    return ku, 2.0 * math.pi / w_u


def relay_limit_cycle(
    *,
    gain: float,
    time_constant_s: float,
    dead_time_s: float,
    relay_amplitude: float,
    hysteresis: float = 0.0,
) -> tuple[float, float]:
    """Exact period and amplitude of the relay limit cycle of an FOPDT plant.

    Parameters
    ----------
    gain : float
        Static gain K [-], non-zero.
    time_constant_s : float
        Time constant T [s], > 0.
    dead_time_s : float
        Dead time L [s], >= 0.
    relay_amplitude : float
        Relay amplitude h [input unit], > 0; the relay output is bias ± h.
    hysteresis : float, optional
        Hysteresis half-width ε [output unit], 0 <= ε < |K| h.

    Returns
    -------
    tuple of float
        ``(period_s, amplitude)``: full period [s] and half peak-to-peak amplitude of the
        output [output unit].
    """
    t = _check_positive("time_constant_s", time_constant_s)
    ell = _check_positive("dead_time_s", dead_time_s, allow_zero=True)
    h = _check_positive("relay_amplitude", relay_amplitude)
    eps = _check_positive("hysteresis", hysteresis, allow_zero=True)
    kh = abs(float(gain)) * h
    if not kh > eps:
        raise DomainError(f"hysteresis: expected < |K| h = {kh!r}, found {eps!r}")
    q = math.exp(-ell / t)
    amplitude = kh * (1.0 - q) + eps * q
    half = ell + t * math.log((kh + amplitude) / (kh - eps))
    return 2.0 * half, amplitude
