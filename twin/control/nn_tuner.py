"""Neural-network PID self-tuning, paper eqs. (12)-(13) and Sec. III-D.

A 7-3-3 network maps the input vector of eq. (12)

.. math:: x(k) = [e(k), e(k-1), e(k-2), \\Delta e(k), SP(k), PV(k), u(k-1)] / s

(divided element-wise by ``input_scale`` s so the sigmoid hidden units work in their useful
range; the paper gives no scaling, raw engineering units of order 20-60 saturate them) through
3 sigmoid hidden units to 3 sigmoid outputs scaled to [0, K_max] (eq. 13):
:math:`K_n = \\sigma(r_n) K_{n,max}`. The gains drive a velocity-form PID
(:class:`twin.control.pid.VelocityPID`).

Learning [paper Sec. III-C; Zeng et al., ref. 12 there]: gradient descent on
:math:`E(k) = \\tfrac12 e(k)^2`. The error at k is the result of the output u(k-1), computed with
gains :math:`K(k-1)`; with the plant Jacobian replaced by its sign,

.. math:: \\frac{\\partial E(k)}{\\partial K_n(k-1)} = e(k)\\,
          \\operatorname{sign}\\!\\Big(\\frac{\\partial e}{\\partial u}\\Big)\\,
          \\frac{\\partial u(k-1)}{\\partial K_n(k-1)},

where :math:`\\partial u/\\partial K_p = e - e_1`, :math:`\\partial u/\\partial K_i = e`,
:math:`\\partial u/\\partial K_d = e - 2e_1 + e_2` (the increments of eq. 10 at k-1) and
:math:`\\operatorname{sign}(\\partial e/\\partial u) =
-\\operatorname{sign}(\\partial y/\\partial u)`
for a direct loop (e = SP - PV) and :math:`+\\operatorname{sign}(\\partial y/\\partial u)` for a
reverse one. The derivative is back-propagated through the output sigmoids and the hidden layer
(standard back-propagation), weights updated with learning rate η.

Bounds (Sec. III-D): the gains are clipped to ``[K0 - Δmax, K0 + Δmax] ∩ [0, K_max]`` around the
relay-tuned gains K0, and an output already at a bound receives no gradient that would push it
further out, so the weights cannot drift behind a clip.

Initialisation: the hidden weights are drawn from a seeded ``numpy.random.Generator``
(normal, σ = ``init_scale``), the output weights start at zero and the output biases at
:math:`\\sigma^{-1}(K_0/K_{max})`, so the initial gains equal the relay gains exactly for every
input and the run is reproducible from the seed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np

from twin.control.pid import VelocityPID
from twin.errors import DomainError

__all__ = ["NeuralGainTuner", "SelfTuningPID"]


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


class NeuralGainTuner:
    """The 7-3-3 gain network with its online back-propagation and hard gain bounds.

    Parameters
    ----------
    k0 : sequence of 3 floats
        Relay-tuned per-sample gains (K_p, K_i, K_d) [output unit / error unit], each >= 0.
    k_max : sequence of 3 floats
        Output scale K_max of eq. (13), each > K0 (so the sigmoid can express K0).
    delta_max : sequence of 3 floats
        Δmax, the largest allowed deviation from K0 per gain, each >= 0.
    learning_rate : float
        η [1 / (error unit² · output unit)], >= 0.
    plant_sign : {1, -1}
        sign(∂y/∂u) of the plant (+1: more output raises the process value).
    direction : {"direct", "reverse"}
        The PID's error convention (see :class:`VelocityPID`).
    input_scale : sequence of 7 floats, optional
        Divisors of the eq. (12) inputs (default ones).
    seed : int, optional
        Seed of the weight initialisation.
    init_scale : float, optional
        Standard deviation of the initial hidden weights.
    """

    def __init__(
        self,
        *,
        k0: Sequence[float],
        k_max: Sequence[float],
        delta_max: Sequence[float],
        learning_rate: float,
        plant_sign: Literal[1, -1] = 1,
        direction: Literal["direct", "reverse"] = "direct",
        input_scale: Sequence[float] | None = None,
        seed: int = 0,
        init_scale: float = 0.5,
    ) -> None:
        self.k0 = np.asarray(k0, dtype=float)
        self.k_max = np.asarray(k_max, dtype=float)
        self.delta_max = np.asarray(delta_max, dtype=float)
        for name, arr in (("k0", self.k0), ("k_max", self.k_max), ("delta_max", self.delta_max)):
            if arr.shape != (3,) or not np.all(np.isfinite(arr)):
                raise DomainError(f"{name}: expected 3 finite values, found {arr.tolist()!r}")
        if np.any(self.k0 < 0) or np.any(self.delta_max < 0):
            raise DomainError(
                f"k0, delta_max: expected >= 0, found {self.k0.tolist()!r}, "
                f"{self.delta_max.tolist()!r}"
            )
        if np.any(self.k_max <= self.k0):
            raise DomainError(
                f"k_max: expected > k0 = {self.k0.tolist()!r} element-wise, found "
                f"{self.k_max.tolist()!r}"
            )
        if not (math.isfinite(learning_rate) and learning_rate >= 0):
            raise DomainError(
                f"learning_rate: expected a finite value >= 0, found {learning_rate!r}"
            )
        if plant_sign not in (1, -1):
            raise DomainError(f"plant_sign: expected 1 or -1, found {plant_sign!r}")
        if direction not in ("direct", "reverse"):
            raise DomainError(f"direction: expected 'direct' or 'reverse', found {direction!r}")
        scale = np.ones(7) if input_scale is None else np.asarray(input_scale, dtype=float)
        if scale.shape != (7,) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
            raise DomainError(
                f"input_scale: expected 7 finite values > 0, found {scale.tolist()!r}"
            )
        self.input_scale = scale
        self.learning_rate = float(learning_rate)
        # sign(de/du): direct e = SP - y -> -sign(dy/du); reverse e = y - SP -> +sign(dy/du)
        self.de_du_sign = float(-plant_sign if direction == "direct" else plant_sign)
        self.lower = np.maximum(self.k0 - self.delta_max, 0.0)
        self.upper = np.minimum(self.k0 + self.delta_max, self.k_max)
        rng = np.random.default_rng(seed)
        self.w1 = rng.normal(0.0, init_scale, size=(3, 7))
        self.b1 = rng.normal(0.0, init_scale, size=3)
        self.w2 = np.zeros((3, 3))
        frac = self.k0 / self.k_max
        frac = np.clip(frac, 1e-9, 1 - 1e-9)
        self.b2 = np.log(frac / (1.0 - frac))
        # forward-pass cache and its reusable buffers (no per-step array growth)
        self._x = np.zeros(7)
        self._h = np.zeros(3)
        self._k_raw = self.k0.copy()
        self.gains = self.k0.copy()

    def forward(self, x: np.ndarray) -> np.ndarray:
        """Gains for input ``x`` (eq. 12 vector, unscaled), clipped to the bounds; caches x, h."""
        np.divide(x, self.input_scale, out=self._x)
        self._h = _sigmoid(self.w1 @ self._x + self.b1)
        self._k_raw = _sigmoid(self.w2 @ self._h + self.b2) * self.k_max
        self.gains = np.clip(self._k_raw, self.lower, self.upper)
        return self.gains

    def learn(self, *, e_now: float, du_dk: np.ndarray) -> None:
        """One back-propagation step on ½ e(k)² for the gains of the last :meth:`forward`.

        Parameters
        ----------
        e_now : float
            e(k), the error that followed the output computed with the cached gains.
        du_dk : ndarray, shape (3,)
            ∂u/∂K at that output: the eq. (10) increments (e-e1, e, e-2e1+e2) at k-1.
        """
        if self.learning_rate == 0.0:
            return
        g_k = e_now * self.de_du_sign * du_dk  # dE/dK
        # no gradient that pushes a clipped gain further out of its bound
        at_hi = self._k_raw >= self.upper
        at_lo = self._k_raw <= self.lower
        g_k = np.where((at_hi & (g_k < 0)) | (at_lo & (g_k > 0)), 0.0, g_k)
        s = self._k_raw / self.k_max
        delta2 = g_k * self.k_max * s * (1.0 - s)  # dE/dr
        delta1 = (self.w2.T @ delta2) * self._h * (1.0 - self._h)
        self.w2 -= self.learning_rate * np.outer(delta2, self._h)
        self.b2 -= self.learning_rate * delta2
        self.w1 -= self.learning_rate * np.outer(delta1, self._x)
        self.b1 -= self.learning_rate * delta1


class SelfTuningPID:
    """Velocity PID whose gains come from a :class:`NeuralGainTuner` each period.

    Block interface: inputs ``sp``, ``pv``; output ``u``. Per step: learn from e(k) for the
    previous gains, forward the eq. (12) inputs to get K(k), then apply eq. (10)-(11) with
    limits and conditional integration.

    Parameters
    ----------
    tuner : NeuralGainTuner
        The gain network (its ``direction`` must match ``dt_s``-consistent gains).
    dt_s, u_min, u_max, direction, u0
        As for :class:`VelocityPID`.
    """

    inputs = ("sp", "pv")
    outputs = ("u",)

    def __init__(
        self,
        tuner: NeuralGainTuner,
        *,
        dt_s: float,
        u_min: float,
        u_max: float,
        direction: Literal["direct", "reverse"] = "direct",
        u0: float | None = None,
    ) -> None:
        self.tuner = tuner
        k = tuner.gains
        self.pid = VelocityPID(float(k[0]), float(k[1]), float(k[2]), dt_s=dt_s, u_min=u_min,
                               u_max=u_max, direction=direction, u0=u0)
        self._x = np.zeros(7)
        self._du_dk_prev: np.ndarray | None = None

    @property
    def gains(self) -> tuple[float, float, float]:
        """Gains in use (K_p, K_i, K_d)."""
        return self.pid.kp, self.pid.ki, self.pid.kd

    def step(self, sp: float, pv: float) -> float:
        """One control period; returns u(k) [output unit]."""
        e = self.pid.error(sp, pv)
        dp, di, dd = self.pid.increments(e)
        if self._du_dk_prev is not None:
            self.tuner.learn(e_now=e, du_dk=self._du_dk_prev)
        x = self._x
        x[0] = e
        x[1] = e - dp  # e(k-1)
        x[2] = dd - e + 2.0 * x[1]  # e(k-2) from dd = e - 2e1 + e2
        x[3] = dp  # Δe(k)
        x[4] = sp
        x[5] = pv
        x[6] = self.pid.u
        k = self.tuner.forward(x)
        self.pid.set_gains(float(k[0]), float(k[1]), float(k[2]))
        u = self.pid.step(sp, pv)
        if self._du_dk_prev is None:
            self._du_dk_prev = np.empty(3)
        self._du_dk_prev[:] = (dp, di, dd)
        return u
