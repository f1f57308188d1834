"""Relay-feedback auto-tuning (Åström-Hägglund) with an FOPDT fit and a dead-time fallback.

Procedure (paper Sec. III-C, ref. [28] there; [1]):

1. A relay with output ``bias ± h`` and hysteresis ε is closed around the loop. The process
   settles into a limit cycle at (nearly) the ultimate frequency.
2. Sustained oscillation is accepted when ``n_periods`` consecutive periods and amplitudes
   each agree within ``tolerance`` (relative to their mean).
3. Describing-function estimate [1, eq. 2.39]: :math:`K_u = 4h/(\\pi\\sqrt{a^2 - \\varepsilon^2})`
   (:math:`= 4h/(\\pi a)` without hysteresis); :math:`T_u` = the period between successive
   upward crossings of the switching level :math:`+\\varepsilon` (the zero crossings of the
   error when ε = 0), interpolated between samples. Counting crossings of the switching level
   rather than of the setpoint keeps measurement noise from adding spurious crossings (the
   hysteresis protects them).
4. FOPDT fit of the limit cycle (exact closed form, see :mod:`twin.control.fopdt`): for an FOPDT
   plant the output keeps moving for exactly :math:`L` after each relay switch, so :math:`L` is
   the switch-to-extremum time; with the half-period :math:`P/2`, the amplitude :math:`a` and
   the error at the switch instants :math:`\\varepsilon_{\\mathrm{eff}}` (ε plus the sampling
   overshoot),

   .. math:: a = |K|h(1 - q) + \\varepsilon_{\\mathrm{eff}}q, \\quad
             P/2 = L + T\\ln\\frac{|K|h + a}{|K|h - \\varepsilon_{\\mathrm{eff}}},
             \\quad q = e^{-L/T},

   solved for :math:`T` (Brent) and then :math:`|K|`. The fitted model gives the corrected
   :math:`K_{u}, T_{u}` by the phase condition (:func:`twin.control.fopdt.fopdt_ultimate`).
   The describing function ignores the harmonics of the square wave and is typically 10-20 %
   off for FOPDT plants; the fit is exact for them.
5. Tuning rule. Ziegler-Nichols [2] ``Kp = 0.6 Ku, Ti = Tu/2, Td = Tu/8`` is known to give poor,
   oscillatory loops when dead time dominates [1, Sec. 4.3]; the paper's lesson 2 reports the
   same for ~20 % of loops (chilled-water transport delay). With ``rule="auto"`` the fitted
   :math:`L/T` selects the rule: ``L/T <= dead_time_ratio_threshold`` uses ZN; above it the
   SIMC PI rule [3] with
   :math:`\\tau_c = L`: :math:`K_p = T/(|K| 2L)`, :math:`T_i = \\min(T, 8L)`, :math:`T_d = 0`.
   SIMC rather than Cohen-Coon is the default fallback because Cohen-Coon targets quarter
   amplitude decay and its robustness worsens as L/T grows [1, Sec. 4.3]; Cohen-Coon [4] is
   available with ``rule="cohen_coon"``. The default threshold 1.25 is measured, not quoted:
   on unit-step setpoint responses of FOPDT plants (IAE, K = 1, T = 10 s) ZN from the fitted
   model beats SIMC at L/T = 0.2, 0.5, 1.0 (5.4 vs 13.9, 12.9 vs 19.9, 26.8 vs 30.2) and SIMC
   beats ZN from L/T = 1.5 on (41.4 vs 42.1, 52.5 vs 57.5 at 2, 74.5 vs 87.8 at 3, 118 vs 147
   at 5); [1, Sec. 4.3] likewise places the limit of ZN-type rules near a normalised dead time
   :math:`L/(L+T) \\approx 0.5`-0.6.

On the twin, :func:`tune_loops` runs this procedure for the four loops (heating, cooling,
dehumidifying, humidifying) of every zone of a facility on the zone physics itself and returns
:class:`LoopGains`, the gains both zone policies (:mod:`twin.control.policies`) run with.

References
----------
.. [1] K. J. Åström and T. Hägglund, *PID Controllers: Theory, Design, and Tuning*, 2nd ed.
   ISA, 1995 (Sec. 2.7 relay feedback, Sec. 4.3 Ziegler-Nichols and Cohen-Coon).
.. [2] J. G. Ziegler and N. B. Nichols, "Optimum settings for automatic controllers,"
   *Trans. ASME*, vol. 64, pp. 759-768, 1942.
.. [3] S. Skogestad, "Simple analytic rules for model reduction and PID controller tuning,"
   *J. Process Control*, vol. 13, no. 4, pp. 291-309, 2003.
.. [4] G. H. Cohen and G. A. Coon, "Theoretical consideration of retarded control,"
   *Trans. ASME*, vol. 75, pp. 827-834, 1953.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import brentq

from twin.control.equipment import ZoneEquipment
from twin.control.fopdt import fopdt_ultimate
from twin.control.pid import gains_from_standard
from twin.errors import DomainError, TwinError
from twin.physics.layout import A_COOL, A_DEHUM, A_HEAT, A_HUM, A_LIGHT, ACTION_NAMES

__all__ = [
    "FALLBACK",
    "FopdtFit",
    "LoopGains",
    "RelayTuneResult",
    "RelayTuner",
    "TuningError",
    "autotune",
    "cohen_coon_pid",
    "fit_fopdt_from_limit_cycle",
    "simc_pi",
    "tune_loops",
    "ziegler_nichols_pid",
]

Rule = Literal["auto", "ziegler_nichols", "simc", "cohen_coon"]
Direction = Literal["direct", "reverse"]
Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class TuningError(TwinError, RuntimeError):
    """The relay experiment did not reach a sustained oscillation, or it cannot be fitted."""


@dataclass(frozen=True)
class FopdtFit:
    """FOPDT model fitted to the relay limit cycle.

    Attributes
    ----------
    gain : float
        |K| [process unit / output unit] (the sign is the loop's ``direction``).
    time_constant_s : float
        T [s].
    dead_time_s : float
        L [s].
    """

    gain: float
    time_constant_s: float
    dead_time_s: float

    @property
    def dead_time_ratio(self) -> float:
        """L/T [-]."""
        return self.dead_time_s / self.time_constant_s


@dataclass(frozen=True)
class RelayTuneResult:
    """Outcome of a relay auto-tune.

    Attributes
    ----------
    ku_df : float
        Describing-function ultimate gain 4h/(π sqrt(a² - ε²)) [output unit / process unit].
    tu_s : float
        Measured oscillation period from setpoint crossings [s].
    amplitude : float
        Half peak-to-peak process oscillation a [process unit].
    model : FopdtFit
        FOPDT model fitted to the limit cycle.
    ku_model : float
        Ultimate gain of the fitted model (corrected Ku).
    tu_model_s : float
        Ultimate period of the fitted model (corrected Tu) [s].
    rule : str
        ``"ziegler_nichols"``, ``"simc"`` or ``"cohen_coon"``.
    reason : str
        Why that rule was chosen.
    kp : float
        Proportional gain [output unit / process unit].
    ti_s : float
        Integral time [s].
    td_s : float
        Derivative time [s].
    tuning_time_s : float
        Simulated time from the start of the experiment until the oscillation was accepted [s].
    periods : int
        Number of full periods observed.
    """

    ku_df: float
    tu_s: float
    amplitude: float
    model: FopdtFit
    ku_model: float
    tu_model_s: float
    rule: str
    reason: str
    kp: float
    ti_s: float
    td_s: float
    tuning_time_s: float
    periods: int

    def pid_gains(self, *, dt_s: float) -> tuple[float, float, float]:
        """Per-sample gains ``(kp, ki, kd)`` of eq. (10) for a controller running every ``dt_s``."""
        return gains_from_standard(kp=self.kp, ti_s=self.ti_s, td_s=self.td_s, dt_s=dt_s)


def ziegler_nichols_pid(*, ku: float, tu_s: float) -> tuple[float, float, float]:
    """Ziegler-Nichols ultimate-cycle PID: ``(Kp, Ti, Td) = (0.6 Ku, Tu/2, Tu/8)`` [2]."""
    return 0.6 * ku, tu_s / 2.0, tu_s / 8.0


def simc_pi(
    *, gain: float, time_constant_s: float, dead_time_s: float, tau_c_s: float | None = None
) -> tuple[float, float, float]:
    """SIMC PI rule for an FOPDT plant [3]: ``Kp = T/(|K|(τc+L))``, ``Ti = min(T, 4(τc+L))``.

    ``tau_c_s`` defaults to L (Skogestad's "tight but robust" choice). Returns ``(Kp, Ti, 0)``.
    """
    tc = dead_time_s if tau_c_s is None else tau_c_s
    kp = time_constant_s / (abs(gain) * (tc + dead_time_s))
    return kp, min(time_constant_s, 4.0 * (tc + dead_time_s)), 0.0


def cohen_coon_pid(
    *, gain: float, time_constant_s: float, dead_time_s: float
) -> tuple[float, float, float]:
    """Cohen-Coon PID for an FOPDT plant [4], [1, Table 4.3], with r = L/T.

    ``Kp = (T/(|K| L))(4/3 + r/4)``, ``Ti = L(32 + 6r)/(13 + 8r)``, ``Td = 4L/(11 + 2r)``.
    """
    r = dead_time_s / time_constant_s
    kp = time_constant_s / (abs(gain) * dead_time_s) * (4.0 / 3.0 + r / 4.0)
    ti = dead_time_s * (32.0 + 6.0 * r) / (13.0 + 8.0 * r)
    td = 4.0 * dead_time_s / (11.0 + 2.0 * r)
    return kp, ti, td


def fit_fopdt_from_limit_cycle(
    *, half_period_s: float, amplitude: float, dead_time_s: float, relay_amplitude: float,
    switch_error: float,
) -> FopdtFit:
    """Solve the exact relay limit-cycle equations for |K| and T given L (see module notes).

    Parameters
    ----------
    half_period_s : float
        Half of the limit-cycle period [s].
    amplitude : float
        Half peak-to-peak output a [process unit].
    dead_time_s : float
        Switch-to-extremum time, = L for an FOPDT plant [s].
    relay_amplitude : float
        h [output unit].
    switch_error : float
        Mean |error| at the switch instants, ε_eff [process unit], < a.
    """
    ell = float(dead_time_s)
    h = float(relay_amplitude)
    eps = float(switch_error)
    a = float(amplitude)
    p2 = float(half_period_s)
    if not (ell > 0 and a > eps >= 0 and p2 > ell and h > 0):
        raise TuningError(
            "fit: expected L > 0, a > eps >= 0, half period > L; found "
            f"L={ell!r}, a={a!r}, eps={eps!r}, half period={p2!r}"
        )

    def kh_of(t: float) -> float:
        q = math.exp(-ell / t)
        return (a - eps * q) / (1.0 - q)

    def residual(t: float) -> float:
        kh = kh_of(t)
        return ell + t * math.log((kh + a) / (kh - eps)) - p2

    lo, hi = ell * 1e-4, ell * 1e5
    r_lo, r_hi = residual(lo), residual(hi)
    if r_lo * r_hi > 0:
        raise TuningError(
            f"fit: half period {p2!r} s not reachable by an FOPDT with L={ell!r} s "
            f"(residual {r_lo!r} at T={lo!r}, {r_hi!r} at T={hi!r})"
        )
    t = brentq(residual, lo, hi, xtol=1e-12 * ell, rtol=1e-12, maxiter=500)
    return FopdtFit(gain=kh_of(t) / h, time_constant_s=t, dead_time_s=ell)


class RelayTuner:
    """Step-by-step relay experiment, to run inside a simulation or on the edge.

    Block interface: input ``pv``; output ``u``. Call :meth:`step` once per sample with the
    latest measurement; it returns the relay output to apply until the next sample. When the
    oscillation is accepted, :attr:`done` becomes true, :attr:`result` holds the tuning, and
    the output returns to ``bias``.

    Parameters
    ----------
    setpoint : float
        Process value around which to oscillate [process unit].
    bias : float
        Actuator output that holds the process near the setpoint [output unit].
    amplitude : float
        Relay amplitude h [output unit], > 0.
    dt_s : float
        Sample period [s]; keep it small relative to the loop's dead time and time constant.
    hysteresis : float, optional
        ε [process unit], >= 0; set it above the noise band of the measurement.
    direction : {"direct", "reverse"}
        Whether more output raises (direct) or lowers (reverse) the process value.
    n_periods : int, optional
        Consecutive periods that must agree (default 3).
    tolerance : float, optional
        Relative agreement of periods and amplitudes (default 0.02).
    max_time_s : float, optional
        Give up (raise :class:`TuningError`) after this simulated time [s].
    rule : {"auto", "ziegler_nichols", "simc", "cohen_coon"}
        Tuning rule; ``"auto"`` picks ZN or SIMC from the fitted L/T.
    dead_time_ratio_threshold : float, optional
        L/T above which ``"auto"`` abandons ZN (default 1.25, see module notes).
    ku_source : {"model", "describing_function"}
        Which (Ku, Tu) feeds the ZN rule: the fitted model's (default) or the paper's raw
        4h/(πa) and measured period.
    """

    inputs = ("pv",)
    outputs = ("u",)

    def __init__(
        self,
        *,
        setpoint: float,
        bias: float,
        amplitude: float,
        dt_s: float,
        hysteresis: float = 0.0,
        direction: Direction = "direct",
        n_periods: int = 3,
        tolerance: float = 0.02,
        max_time_s: float = 7200.0,
        rule: Rule = "auto",
        dead_time_ratio_threshold: float = 1.25,
        ku_source: Literal["model", "describing_function"] = "model",
    ) -> None:
        if not amplitude > 0:
            raise DomainError(f"amplitude: expected > 0, found {amplitude!r}")
        if not dt_s > 0:
            raise DomainError(f"dt_s: expected > 0, found {dt_s!r}")
        if not hysteresis >= 0:
            raise DomainError(f"hysteresis: expected >= 0, found {hysteresis!r}")
        if direction not in ("direct", "reverse"):
            raise DomainError(f"direction: expected 'direct' or 'reverse', found {direction!r}")
        if rule not in ("auto", "ziegler_nichols", "simc", "cohen_coon"):
            raise DomainError(
                f"rule: expected auto|ziegler_nichols|simc|cohen_coon, found {rule!r}"
            )
        if ku_source not in ("model", "describing_function"):
            raise DomainError(
                f"ku_source: expected 'model' or 'describing_function', found {ku_source!r}"
            )
        if int(n_periods) < 2:
            raise DomainError(f"n_periods: expected >= 2, found {n_periods!r}")
        if not 0 < tolerance < 1:
            raise DomainError(f"tolerance: expected in (0, 1), found {tolerance!r}")
        self.setpoint = float(setpoint)
        self.bias = float(bias)
        self.amplitude = float(amplitude)
        self.dt_s = float(dt_s)
        self.hysteresis = float(hysteresis)
        self.direction: Direction = direction
        self.n_periods = int(n_periods)
        self.tolerance = float(tolerance)
        self.max_time_s = float(max_time_s)
        self.rule: Rule = rule
        self.dead_time_ratio_threshold = float(dead_time_ratio_threshold)
        self.ku_source = ku_source
        self._d = 1.0 if direction == "direct" else -1.0
        self._k = 0
        self._r = 1.0  # relay state: +1 drives the signal up
        self._s_prev: float | None = None
        self._t_switch: float | None = None
        self._ext_val = -math.inf
        self._ext_t = 0.0
        self._half_l: list[float] = []  # switch-to-extremum times
        self._switch_err: list[float] = []  # |signal| at switch instants
        self._switch_t: list[float] = []
        self._up_cross: list[float] = []
        self._cyc_max = -math.inf
        self._cyc_min = math.inf
        self._periods: list[float] = []
        self._amps: list[float] = []
        self.done = False
        self.result: RelayTuneResult | None = None

    @property
    def time_s(self) -> float:
        """Simulated time since the experiment started [s]."""
        return self._k * self.dt_s

    def step(self, pv: float) -> float:
        """Take the measurement at this sample; return the output to apply [output unit]."""
        if self.done:
            return self.bias
        pv = float(pv)
        if not math.isfinite(pv):
            raise TuningError(f"pv: expected a finite measurement, found {pv!r}")
        t = self.time_s
        # the output bias + d r h raises the process value while r = +1, in both directions
        s = pv - self.setpoint
        # extremum of the current half cycle
        if self._t_switch is not None:
            v = s * (-self._r)  # after a switch to -1 we track a maximum of s
            if v > self._ext_val:
                self._ext_val, self._ext_t = v, t
        self._cyc_max = max(self._cyc_max, s)
        self._cyc_min = min(self._cyc_min, s)
        # relay with hysteresis
        if (self._r > 0 and s > self.hysteresis) or (self._r < 0 and s < -self.hysteresis):
            closes_period = self._r > 0  # an upward crossing of +eps closes a period
            if closes_period:
                frac = 1.0
                if self._s_prev is not None and s != self._s_prev:
                    frac = min(max((self.hysteresis - self._s_prev) / (s - self._s_prev), 0.0), 1.0)
                tc = t - self.dt_s + self.dt_s * frac
                if self._up_cross:
                    self._periods.append(tc - self._up_cross[-1])
                    self._amps.append(0.5 * (self._cyc_max - self._cyc_min))
                self._up_cross.append(tc)
                self._cyc_max = s
                self._cyc_min = s
            if self._t_switch is not None:
                self._half_l.append(self._ext_t - self._t_switch)
            self._r = -self._r
            self._t_switch = t
            self._switch_t.append(t)
            self._switch_err.append(abs(s))
            self._ext_val = -math.inf
            if closes_period:
                self._check_accept(t)
        self._s_prev = s
        self._k += 1
        if not self.done and self.time_s > self.max_time_s:
            raise TuningError(
                f"relay: expected a sustained oscillation within {self.max_time_s!r} s, found "
                f"{len(self._periods)} periods {self._periods[-self.n_periods:]!r} s"
            )
        return self.bias if self.done else self.bias + self._d * self._r * self.amplitude

    def _agree(self, values: list[float]) -> bool:
        m = statistics.fmean(values)
        return m > 0 and all(abs(v - m) <= self.tolerance * m for v in values)

    def _check_accept(self, t: float) -> None:
        n = self.n_periods
        # the first period contains the start-up transient; require n more after it
        if len(self._periods) < n + 1:
            return
        per, amp = self._periods[-n:], self._amps[-n:]
        if not (self._agree(per) and self._agree(amp)):
            return
        period = statistics.fmean(per)
        a = statistics.fmean(amp)
        ell = statistics.median(self._half_l[-2 * n :])
        eps_eff = statistics.fmean(self._switch_err[-2 * n :])
        sw = self._switch_t[-(2 * n + 1) :]
        half = (sw[-1] - sw[0]) / (len(sw) - 1)
        h = self.amplitude
        eps = self.hysteresis
        if not a > eps:
            raise TuningError(f"relay: expected amplitude > hysteresis {eps!r}, found {a!r}")
        ku_df = 4.0 * h / (math.pi * math.sqrt(a * a - eps * eps))
        model = fit_fopdt_from_limit_cycle(
            half_period_s=half, amplitude=a, dead_time_s=max(ell, self.dt_s),
            relay_amplitude=h, switch_error=min(eps_eff, 0.999 * a),
        )
        ku_m, tu_m = fopdt_ultimate(
            gain=model.gain, time_constant_s=model.time_constant_s,
            dead_time_s=model.dead_time_s,
        )
        ratio = model.dead_time_ratio
        rule = self.rule
        if rule == "auto":
            if ratio <= self.dead_time_ratio_threshold:
                rule = "ziegler_nichols"
                reason = (
                    f"fitted L/T = {ratio:.3g} <= threshold {self.dead_time_ratio_threshold:g}: "
                    "lag-dominated loop, Ziegler-Nichols ultimate-cycle rule"
                )
            else:
                rule = "simc"
                reason = (
                    f"fitted L/T = {ratio:.3g} > threshold {self.dead_time_ratio_threshold:g}: "
                    "dead-time-dominated loop, SIMC PI from the fitted FOPDT model"
                )
        else:
            reason = f"rule {rule!r} requested (fitted L/T = {ratio:.3g})"
        if rule == "ziegler_nichols":
            ku_z, tu_z = (ku_m, tu_m) if self.ku_source == "model" else (ku_df, period)
            kp, ti, td = ziegler_nichols_pid(ku=ku_z, tu_s=tu_z)
        elif rule == "simc":
            kp, ti, td = simc_pi(
                gain=model.gain, time_constant_s=model.time_constant_s,
                dead_time_s=model.dead_time_s,
            )
        else:
            kp, ti, td = cohen_coon_pid(
                gain=model.gain, time_constant_s=model.time_constant_s,
                dead_time_s=model.dead_time_s,
            )
        self.result = RelayTuneResult(
            ku_df=ku_df, tu_s=period, amplitude=a, model=model, ku_model=ku_m,
            tu_model_s=tu_m, rule=rule, reason=reason, kp=kp, ti_s=ti, td_s=td,
            tuning_time_s=t, periods=len(self._periods),
        )
        self.done = True


def autotune(
    plant_step_fn: Callable[[float], float],
    *,
    pv0: float,
    setpoint: float,
    bias: float,
    amplitude: float,
    dt_s: float,
    **tuner_kwargs: object,
) -> RelayTuneResult:
    """Run a :class:`RelayTuner` against ``plant_step_fn`` until it accepts.

    Parameters
    ----------
    plant_step_fn : callable
        ``plant_step_fn(u) -> pv``: applies ``u`` for one sample ``dt_s`` and returns the new
        measurement.
    pv0 : float
        Measurement before the first sample [process unit].
    setpoint, bias, amplitude, dt_s
        As for :class:`RelayTuner`.
    **tuner_kwargs
        Further keyword arguments of :class:`RelayTuner`.

    Returns
    -------
    RelayTuneResult
    """
    tuner = RelayTuner(
        setpoint=setpoint, bias=bias, amplitude=amplitude, dt_s=dt_s,
        **tuner_kwargs,  # type: ignore[arg-type]
    )
    pv = float(pv0)
    while not tuner.done:
        pv = plant_step_fn(tuner.step(pv))
    assert tuner.result is not None
    return tuner.result


# ----------------------------------------------------------------------------- the twin's loops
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
    2. a relay experiment, one :class:`RelayTuner` per zone, sampled at the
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
        "cool": dict(ch=A_COOL, light=1.0, t_out=32.0, rh_out=30.0, pv=i_t, sp=24.0, rh0=60.0,
                     sign=-1.0, kp=0.3, eps=0.1, has=eq.has_cool),
        "heat": dict(ch=A_HEAT, light=0.0, t_out=0.0, rh_out=60.0, pv=i_t, sp=24.0, rh0=60.0,
                     sign=1.0, kp=0.3, eps=0.1, has=eq.has_heat),
        "dehum": dict(ch=A_DEHUM, light=0.0, t_out=24.0, rh_out=60.0, pv=i_rh, sp=60.0, rh0=60.0,
                      sign=-1.0, kp=0.05, eps=0.3, has=eq.has_dehum),
        "hum": dict(ch=A_HUM, light=0.0, t_out=10.0, rh_out=20.0, pv=i_rh, sp=50.0, rh0=50.0,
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
            a = np.zeros((n_all, len(ACTION_NAMES)))
            a[:, A_LIGHT] = s["light"]
            pv = np.full(n_all, sp)
            t_air = np.full(n_all, 24.0)

            def helper(a: Array, t_air: Array, loop: str = loop) -> None:
                # during the RH experiments a proportional T loop holds the air near 24 degC
                if loop == "dehum":
                    a[:, A_COOL] = np.clip((t_air - 24.0) * 0.5 + 0.5, 0.0, 1.0) * eq.has_cool
                elif loop == "hum":
                    a[:, A_HEAT] = np.clip((24.0 - t_air) * 0.5 + 0.3, 0.0, 1.0) * eq.has_heat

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

