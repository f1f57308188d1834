"""Fit a facility twin's physical parameters to its recorded telemetry.

:func:`calibrate` splits the observation window into training days and ``heldout_days``
held-out days at its end, and fits the chosen :data:`twin.physics.PARAM_SPECS` parameters of
every zone with :func:`scipy.optimize.least_squares` (trust-region reflective, bounded):

* **Scaled parameters**: the optimiser sees ``x = ln(p / p_spec)`` per (parameter, zone), with
  bounds ``ln(1/4) .. ln(4)`` intersected with the parameter's PARAM_SPECS range (a building is
  taken to be within a factor of 4 of its spec), so every unknown is O(1) whatever its unit.
* **Residuals**: normalised errors of 15-minute means of air T, RH and CO2 and of hourly electric
  energy, per zone, over the training window after a spin-up (``spinup_h``, default 6 h, that lets
  the unobserved mass temperature and the controller's integrators settle):
  ``(model - record) / sigma`` with :data:`SIGMA` (°C, %RH, ppm; energy: 5 % of the zone's mean
  hourly energy, at least 0.05 kWh). A block is used when at least half of its minutes are
  recorded; NaN minutes are masked out of both the model's and the record's mean. Means, not
  minutes, because the replay's on/off cycling has its own phase (:mod:`twin.calibration.replay`).
* **Jacobian**: forward differences (step 0.05 in ``x``) computed as variants of one batch
  kernel replay together with the residual at ``x`` (:class:`~twin.calibration.replay.ClosedLoopReplay`);
  the optimiser's evaluation at the same ``x`` is served from that replay.
* **Uncertainty**: ``cov_x = s^2 (J^T J)^-1`` at the optimum with ``s^2 = 2 cost / (m - n)``; the
  physical sd is ``p * sd_x`` (log scaling). ``n_ensemble`` parameter sets are drawn from
  ``N(x*, cov_x)`` (seeded), clipped to the bounds.
* **Identifiability**: a parameter is *not identified* when no recorded channel informs it
  (:data:`INFORMED_BY`; it is then held at the spec value and not fitted), when its Jacobian
  column is ~0 (the residuals do not depend on it), when its posterior sd exceeds
  ``max_rel_sd`` (default 50 %) of its value, or when it is collinear (|correlation| > 0.98)
  with another parameter and either has a relative sd above 10 %.
* **Held-out errors**: one replay of the whole window (training + held-out, continuous, with the
  fitted and with the spec parameters) gives RMSE and bias of air T [°C], RH [%RH], CO2 [ppm]
  over every recorded minute of the held-out days (``air_t_c`` ...) and of their 15-minute means
  (``air_t_c_15min`` ...), of hourly energy [kWh] and of the held-out total energy [%], pooled
  over zones. The minute errors include the on/off cycling's phase, which a closed-loop replay
  does not reproduce even with the true parameters.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from twin.errors import TwinError
from twin.physics import PARAM_NAMES, PARAM_SPECS
from twin.weather.series import WeatherSeries

from .observations import CHANNELS, Observations, nanmean
from .openloop import DROPS_CHANNEL, OpenLoopReplay, RecordedInputs, acts_through
from .replay import ClosedLoopReplay

__all__ = ["COVER_ZONE_PARAMS", "CalibrationError", "CalibrationResult", "DEFAULT_PARAMS", "OPEN_LOOP_PARAMS",
           "INFORMED_BY", "NEEDS", "SIGMA", "calibrate", "heldout_errors", "zone_params"]

#: Parameters fitted by default: envelope conductance, thermal capacitance, infiltration,
#: cooling efficiency (the rated COP: the facilities' HVAC runs on performance curves, where
#: ``cool_eta`` is unused) and the stomatal resistance setting transpiration.
DEFAULT_PARAMS: tuple[str, ...] = ("ua_envelope_w_k", "c_mass_j_k", "ach_infiltration_per_h", "cool_cop_rated",
                                   "r_s_min_s_m")
#: Parameters fitted by default in an open-loop replay of recorded actuators (a greenhouse export):
#: envelope, capacitance, infiltration, the pipe heating's conductance (``heat_cap_w``: the replay's
#: heat is ``heat_cap_w / heat_supply_rise_k * (T_pipe - T_air)``), the screen's insulation,
#: the lamps' power and the stomatal resistance. In a zone with a cover node the envelope and
#: screen entries are replaced per :data:`COVER_ZONE_PARAMS` (:func:`zone_params`).
OPEN_LOOP_PARAMS: tuple[str, ...] = ("ua_envelope_w_k", "c_mass_j_k", "ach_infiltration_per_h", "heat_cap_w",
                                     "screen_ua_reduction", "light_power_w", "r_s_min_s_m")
#: Default parameter -> the one fitted in its place in a zone with a cover node
#: (``cover_area_m2 > 0``, docs/physics.md): the glazing's heat loss is the cover node's, not part
#: of ``ua_envelope_w_k`` (left with the opaque walls only, which a greenhouse's air temperature
#: does not resolve), so the envelope's calibratable conductance is the multiplier on the
#: air -> cover convection ``cover_h_in_scale``, the bottleneck of the glazing's heat loss (the
#: outside convection, ``cover_h_out_scale``, is a heat *gain* of a sky-cooled cover on clear
#: nights and a loss by day: the air temperature hardly resolves it, and a fit of it on the
#: truth-known export went +19 % off its truth with a 18 % sd); a closed screen acts through its
#: air passage in series with the cover (``screen_air_exchange``), ``screen_ua_reduction`` only on
#: an opaque roof.
COVER_ZONE_PARAMS: dict[str, str] = {"ua_envelope_w_k": "cover_h_in_scale",
                                     "screen_ua_reduction": "screen_air_exchange"}
#: Parameters that act only where the zone has the property named (a positive value).
NEEDS: dict[str, str] = {"cover_h_in_scale": "cover_area_m2", "cover_h_out_scale": "cover_area_m2",
                         "screen_air_exchange": "screen_under_cover"}
#: Which recorded channels carry information on each fittable parameter (a parameter whose
#: channels are all missing is not fitted and reported as not identified).
INFORMED_BY: dict[str, tuple[str, ...]] = {
    "ua_envelope_w_k": ("air_t_c", "power_w"),
    "ua_ground_w_k": ("air_t_c", "power_w"),
    "c_mass_j_k": ("air_t_c", "power_w"),
    "ha_mass_w_k": ("air_t_c", "power_w"),
    "ach_infiltration_per_h": ("air_t_c", "rh_pct", "co2_ppm", "power_w"),
    "heat_cap_w": ("air_t_c", "power_w"),
    "heat_eta": ("power_w",),
    "cool_cap_w": ("air_t_c", "power_w"),
    "cool_eta": ("power_w",),
    "cool_cop_rated": ("power_w",),
    "heat_cop_rated": ("power_w",),
    "cool_shr": ("rh_pct", "power_w"),
    "dh_cap_kg_s": ("rh_pct", "power_w"),
    "dh_power_w": ("power_w",),
    "hum_cap_kg_s": ("rh_pct",),
    "co2_cap_kg_s": ("co2_ppm",),
    "light_power_w": ("air_t_c", "power_w"),
    "r_s_min_s_m": ("rh_pct",),
    "r_b_s_m": ("rh_pct", "air_t_c"),
    "lai": ("rh_pct", "co2_ppm"),
    "g_co2_m_s": ("co2_ppm",),
    "alpha_quantum": ("co2_ppm",),
    "r_dark_umol_m2_s": ("co2_ppm",),
    "volume_m3": ("air_t_c", "rh_pct", "co2_ppm"),
    "screen_ua_reduction": ("air_t_c", "power_w"),
    "cover_h_in_scale": ("air_t_c", "rh_pct", "power_w"),
    "cover_h_out_scale": ("air_t_c", "rh_pct", "power_w"),
    "screen_air_exchange": ("air_t_c", "rh_pct", "power_w"),
    "screen_solar_transmissivity": ("air_t_c", "rh_pct"),
    "glazing_solar_frac": ("air_t_c", "rh_pct", "co2_ppm"),
    "vent_cd": ("air_t_c", "rh_pct", "co2_ppm"),
}
#: Residual scale of each channel: about twice the Table I accuracy of a 15-minute mean of the
#: zone's sensors (air T ±0.1-0.3 °C, RH ±2-3 %RH, CO2 ±30-50 ppm) [°C, %RH, ppm].
SIGMA: dict[str, float] = {"air_t_c": 0.3, "rh_pct": 3.0, "co2_ppm": 30.0}
ENERGY_REL_SIGMA = 0.05
ENERGY_MIN_SIGMA_KWH = 0.05
BLOCK_MIN = {"air_t_c": 60, "rh_pct": 60, "co2_ppm": 60, "power_w": 60}
FACTOR = 4.0
FD_STEP = 0.1
#: Largest relative disagreement of forward and backward sensitivities of an identified parameter.
MAX_DISAGREE = 0.5
_SPEC = {s.name: s for s in PARAM_SPECS}


class CalibrationError(TwinError, ValueError):
    """A calibration request that cannot be fitted (the message says which input and why)."""


@dataclass
class CalibrationResult:
    """A fitted facility twin.

    Attributes
    ----------
    zone_ids : list of str
    params : dict of name -> list of float
        Fitted value per zone (PARAM_SPECS names, SI units); parameters not fitted keep the spec's.
    ensemble : list of dict of name -> list of float
        Parameter sets drawn from the posterior (same keys as ``params``).
    errors : dict
        Held-out (and training) RMSE and bias per quantity, fitted and spec twin.
    unidentified : list of dict
        ``{"param": "name[zone]", "why": ...}``.
    report : dict
        Spec values, posterior sd, correlations, optimiser status, evaluations, wall time, channels.
    """

    zone_ids: list[str]
    params: dict[str, list[float]]
    ensemble: list[dict[str, list[float]]]
    errors: dict[str, Any]
    unidentified: list[dict[str, str]]
    report: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _check_params(names: Sequence[str] | None) -> list[str]:
    names = list(DEFAULT_PARAMS if names is None else names)
    if not names:
        raise CalibrationError("params: expected at least one parameter name, found none")
    for n in names:
        if n not in PARAM_NAMES:
            from difflib import get_close_matches

            hint = get_close_matches(n, PARAM_NAMES, n=1)
            raise CalibrationError(f"params: unknown parameter {n!r}" + (f"; did you mean {hint[0]!r}?" if hint else ""))
        if n not in INFORMED_BY:
            raise CalibrationError(f"params: {n!r} is not calibratable; expected one of {sorted(INFORMED_BY)}")
    if len(set(names)) != len(names):
        raise CalibrationError(f"params: expected distinct names, found {names}")
    return names


def zone_params(names: Sequence[str], params, zone: int) -> list[str]:
    """The default parameter list ``names`` for zone ``zone`` (index) of ``params``
    (:class:`~twin.physics.ZoneParams`): :data:`COVER_ZONE_PARAMS` substituted where the zone has
    a cover node, as given elsewhere."""
    from .openloop import has_cover

    if not has_cover(params, zone):
        return list(names)
    out: list[str] = []
    for n in names:
        n = COVER_ZONE_PARAMS.get(n, n)
        if n not in out:
            out.append(n)
    return out


def _block_means(x: NDArray, mask: NDArray, block: int, lo: int, hi: int,
                 per_min: float = 1.0) -> tuple[NDArray, NDArray]:
    """Means over blocks of ``block`` minutes of ``x[..., lo:hi, zone]`` where ``mask``; and the
    blocks' validity (at least half the expected samples recorded: ``block * per_min``, with
    ``per_min`` = samples per minute, 0.1 for a 10-minute export)."""
    n = (hi - lo) // block
    if n <= 0:
        shape = x.shape[:-2] + (0, x.shape[-1])
        return np.zeros(shape), np.zeros((0, x.shape[-1]), dtype=bool)
    xs = x[..., lo:lo + n * block, :]
    ms = mask[lo:lo + n * block]
    xs = np.where(ms, xs, 0.0).reshape(*x.shape[:-2], n, block, x.shape[-1])
    cnt = ms.reshape(n, block, -1).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = xs.sum(axis=-2) / cnt
    return mean, cnt >= max(block * min(per_min, 1.0) / 2, 1.0)


def _per_min(obs: Observations) -> float:
    """Recorded samples per minute of the observations (1 up to 60 s sampling)."""
    return min(1.0, 60.0 / float(obs.sample_period_s))


@dataclass
class _Problem:
    obs: Observations
    lo: int
    hi: int
    names: list[str]          # requested parameter names
    pairs: list[tuple[str, int]]  # fitted (param, zone) pairs
    p0: NDArray               # spec values of the pairs
    channels: list[str]
    per_min: float = 1.0

    def residual_targets(self) -> list[tuple[str, NDArray, NDArray, NDArray, float | NDArray]]:
        """Per channel: (name, record block means, valid, mask, sigma)."""
        out = []
        for ch in self.channels:
            x = self.obs.values[ch]
            mask = np.isfinite(x)
            b = BLOCK_MIN[ch]
            if ch == "power_w":
                # hourly energy [kWh] = mean power [W] x 1 h / 1000
                mean, ok = _block_means(np.nan_to_num(x), mask, b, self.lo, self.hi, self.per_min)
                mean = mean / 1000.0
                zmean = nanmean(np.where(ok, mean, np.nan), axis=0)
                sigma = np.maximum(ENERGY_REL_SIGMA * np.nan_to_num(zmean), ENERGY_MIN_SIGMA_KWH)
            else:
                mean, ok = _block_means(np.nan_to_num(x), mask, b, self.lo, self.hi, self.per_min)
                sigma = SIGMA[ch]
            out.append((ch, mean, ok, mask, sigma))
        return out


def _residuals(model: dict[str, NDArray], targets, lo: int, hi: int) -> NDArray:
    """Residual vectors (n_variants, m) of replay outputs against the record's block means."""
    parts = []
    for ch, rec, ok, mask, sigma in targets:
        mean, _ = _block_means(model[ch], mask, BLOCK_MIN[ch], lo, hi)
        if ch == "power_w":
            mean = mean / 1000.0
        r = (mean - rec) / sigma
        parts.append(r[:, ok])
    return np.concatenate(parts, axis=1)


def _stats(model: NDArray, rec: NDArray, lo: int, hi: int) -> dict[str, float]:
    d = model[lo:hi] - rec[lo:hi]
    d = d[np.isfinite(d)]
    if d.size == 0:
        return {"rmse": math.nan, "bias": math.nan, "n": 0}
    return {"rmse": float(np.sqrt(np.mean(d**2))), "bias": float(np.mean(d)), "n": int(d.size)}


def heldout_errors(model: dict[str, NDArray], obs: Observations, lo: int, hi: int) -> dict[str, Any]:
    """RMSE and bias of one replay (arrays (n_control, n_zones)) against the record over minutes
    ``lo:hi``: air T [°C], RH [%RH], CO2 [ppm] per minute; hourly energy [kWh]; total energy [%]."""
    out: dict[str, Any] = {}
    for ch in ("air_t_c", "rh_pct", "co2_ppm"):
        out[ch] = _stats(model[ch], obs.values[ch], lo, hi)
        mask = np.isfinite(obs.values[ch])
        mm, ok = _block_means(model[ch][None], mask, 15, lo, hi, _per_min(obs))
        rr, _ = _block_means(np.nan_to_num(obs.values[ch]), mask, 15, lo, hi, _per_min(obs))
        d = (mm[0] - rr)[ok]
        out[ch + "_15min"] = {"rmse": float(np.sqrt(np.mean(d**2))) if d.size else math.nan,
                              "bias": float(np.mean(d)) if d.size else math.nan, "n": int(d.size)}
    p_rec = obs.values["power_w"]
    mask = np.isfinite(p_rec)
    if mask[lo:hi].any():
        m_e, ok = _block_means(model["power_w"][None], mask, 60, lo, hi, _per_min(obs))
        r_e, _ = _block_means(np.nan_to_num(p_rec), mask, 60, lo, hi, _per_min(obs))
        d = (m_e[0] - r_e)[ok] / 1000.0
        e_mod = float(np.sum(np.where(mask[lo:hi], model["power_w"][lo:hi], 0.0)) / 60.0 / 1000.0)
        e_rec = float(np.nansum(p_rec[lo:hi]) / 60.0 / 1000.0)
        out["energy_kwh_per_h"] = {"rmse": float(np.sqrt(np.mean(d**2))) if d.size else math.nan,
                                   "bias": float(np.mean(d)) if d.size else math.nan, "n": int(d.size)}
        out["energy_total"] = {"model_kwh": e_mod, "record_kwh": e_rec,
                               "error_pct": 100.0 * (e_mod - e_rec) / e_rec if e_rec > 0 else math.nan}
    else:
        out["energy_kwh_per_h"] = {"rmse": math.nan, "bias": math.nan, "n": 0}
        out["energy_total"] = {"model_kwh": math.nan, "record_kwh": math.nan, "error_pct": math.nan}
    return out


def calibrate(facility, obs: Observations, *, weather: WeatherSeries, params: Sequence[str] | None = None,
              heldout_days: float = 3.0, spinup_h: float = 6.0, seed: int = 0, n_ensemble: int = 16,
              max_nfev: int = 12, max_rel_sd: float = 0.5,
              progress: Callable[[str], None] | None = None,
              inputs: RecordedInputs | None = None) -> CalibrationResult:
    """Fit ``params`` (default :data:`DEFAULT_PARAMS`) of every zone of ``facility`` to ``obs``.

    Parameters
    ----------
    facility : twin.spec.Facility
        The spec the twin starts from (its values are the starting point and the scale).
    obs : Observations
        The record, training days followed by ``heldout_days`` held-out days.
    weather : WeatherSeries
        Outdoor conditions covering the record.
    params : sequence of str, optional
        PARAM_SPECS names to fit (keys of :data:`INFORMED_BY`).
    heldout_days : float
        Days at the end of the record kept out of the fit (0: no held-out errors) [day].
    spinup_h : float
        Hours at the start of the record excluded from the residuals [h].
    seed : int
        Seed of the ensemble draw.
    n_ensemble : int
        Parameter sets in the ensemble.
    max_nfev : int
        Most optimiser iterations (each a batch replay with the Jacobian).
    max_rel_sd : float
        Posterior sd / value above which a parameter is reported as not identified.
    progress : callable, optional
        ``progress(message)`` after each replay.
    inputs : RecordedInputs, optional
        Recorded actuator positions and outdoor conditions (a greenhouse export): the replay is
        then open loop (:class:`~twin.calibration.openloop.OpenLoopReplay`), ``weather`` only
        fills outdoor channels the record lacks, ``params`` defaults to :data:`OPEN_LOOP_PARAMS`,
        and every actuator the zone has but the record lacks is reported with the parameters
        acting through it (not fitted).
    """
    from scipy.optimize import least_squares

    t_wall = time.perf_counter()
    say = progress or (lambda m: None)
    default_names = params is None
    names = _check_params(params if params is not None or inputs is None else OPEN_LOOP_PARAMS)
    gh = [z.id for z in facility.zones if z.kind == "greenhouse"]
    if gh and inputs is None:
        raise CalibrationError(f"facility {facility.id!r}: greenhouse zones {gh} need their recorded actuators "
                               "(vents, screen, pipe temperature, lamps) and outdoor T and radiation; import the "
                               "export's columns as [records.\"<header>\"] of the legacy CSV mapping (docs/ingest.md)")
    if list(obs.zone_ids) != [z.id for z in facility.zones]:
        raise CalibrationError(f"obs.zone_ids: expected the facility's zones {[z.id for z in facility.zones]}, "
                               f"found {obs.zone_ids}")
    if not (0 <= heldout_days) or not math.isfinite(heldout_days):
        raise CalibrationError(f"heldout_days: expected >= 0, found {heldout_days}")
    if not (0 <= spinup_h <= 48):
        raise CalibrationError(f"spinup_h: expected 0..48 h, found {spinup_h}")
    if not (1 <= n_ensemble <= 1000):
        raise CalibrationError(f"n_ensemble: expected 1..1000, found {n_ensemble}")
    m = obs.n_minutes
    n_held = int(round(heldout_days * 1440))
    hi = m - n_held
    lo = int(round(spinup_h * 60))
    if hi - lo < 240:
        raise CalibrationError(f"window: expected at least 4 h of training after the {spinup_h:g} h spin-up, found "
                               f"{max(hi - lo, 0) / 60:.3g} h ({m / 1440:.3g} days recorded, {heldout_days:g} held out)")
    nz = len(obs.zone_ids)
    from twin.physics.facility import params_from_facility

    base = params_from_facility(facility).params
    # open loop: actuators the zone has and the record lacks (replayed off), the parameters acting
    # only through them, and fitted channels an unrecorded source would corrupt (CO2 dosing)
    missing: list[tuple[int, str, str, tuple[str, ...]]] = []
    dropped: list[dict[str, str]] = []
    if inputs is not None:
        vals = dict(obs.values)
        for z, zid in enumerate(obs.zone_ids):
            for ch, (action, equip, acts) in acts_through(base, z).items():
                cap = float(np.asarray(getattr(base, equip))[z])
                if cap > 0 and not inputs.recorded(zid, ch):
                    missing.append((z, ch, f"{equip} = {cap:.4g} {_SPEC[equip].unit}", acts))
                    fitted_ch = DROPS_CHANNEL.get(ch)
                    if fitted_ch is not None and np.isfinite(vals[fitted_ch][:, z]).any():
                        vals[fitted_ch] = vals[fitted_ch].copy()
                        vals[fitted_ch][:, z] = np.nan
                        dropped.append({"channel": f"{fitted_ch}[{zid}]",
                                        "why": f"the record has no {ch!r} channel ({action}) and the zone has the "
                                               f"equipment ({equip} = {cap:.4g} {_SPEC[equip].unit}): an unrecorded "
                                               "source would be absorbed by the fitted parameters"})
        fit_obs = Observations(obs.t_s, list(obs.zone_ids), {k: v for k, v in vals.items()}, list(obs.notes),
                               obs.sample_period_s)
    else:
        fit_obs = obs
    present = {ch: fit_obs.channel_present(ch) & np.isfinite(fit_obs.values[ch][lo:hi]).any(axis=0)
               for ch in CHANNELS}
    channels = [ch for ch in CHANNELS if present[ch].any()]
    if not channels:
        raise CalibrationError("obs: no recorded air T, RH, CO2 or power in the training window")
    # which (param, zone) pairs any recorded channel informs
    # the default list per zone (a zone with a cover node fits the cover path's parameters);
    # names asked for explicitly are fitted as asked in every zone
    per_zone = [zone_params(names, base, z) if default_names else list(names) for z in range(nz)]
    all_names: list[str] = []
    for zn in per_zone:
        all_names += [n for n in zn if n not in all_names]
    names = all_names
    pairs: list[tuple[str, int]] = []
    unidentified: list[dict[str, str]] = []
    for n in names:
        for z in range(nz):
            if n not in per_zone[z]:
                continue
            label = f"{n}[{obs.zone_ids[z]}]"
            chans = [ch for ch in INFORMED_BY[n] if present[ch][z]]
            p_spec = float(np.asarray(getattr(base, n))[z])
            through = [(ch, eq) for zz, ch, eq, acts in missing if zz == z and n in acts]
            if through:
                ch, eq = through[0]
                unidentified.append({"param": label, "why": f"the record has no {ch!r} channel for this zone, which "
                                     f"has the equipment ({eq}); the replay holds it off/closed, so {n} (acting "
                                     "only through it) cannot be identified; held at the spec value"})
            elif n in NEEDS and float(np.asarray(getattr(base, NEEDS[n]))[z]) <= 0:
                unidentified.append({"param": label, "why": f"the zone has no {NEEDS[n]} ({NEEDS[n]} = 0), so "
                                     f"{n} does not act in it; held at the spec value"})
            elif not chans:
                unidentified.append({"param": label, "why": f"none of its channels {list(INFORMED_BY[n])} is "
                                     "recorded in this zone's training window; held at the spec value"})
            elif p_spec <= 0:
                unidentified.append({"param": label, "why": f"spec value {p_spec:g} is not positive (the zone "
                                     "has no such equipment/property to scale); held at the spec value"})
            else:
                pairs.append((n, z))
    if not pairs:
        raise CalibrationError("params: no parameter can be fitted (" +
                               "; ".join(f"{u['param']}: {u['why']}" for u in unidentified) + ")")
    p0 = np.array([float(np.asarray(getattr(base, n))[z]) for n, z in pairs])
    lo_b = np.array([max(math.log(1 / FACTOR), math.log(max(_SPEC[n].lo, 1e-300) / p)) for (n, _), p in zip(pairs, p0)])
    hi_b = np.array([min(math.log(FACTOR), math.log(_SPEC[n].hi / p)) for (n, _), p in zip(pairs, p0)])
    prob = _Problem(fit_obs, lo, hi, names, pairs, p0, channels, _per_min(obs))
    targets = prob.residual_targets()
    n_res = sum(int(ok.sum()) for _, _, ok, _, _ in targets)
    if n_res < 4 * len(pairs):
        raise CalibrationError(f"obs: too few recorded samples: {n_res} residual blocks for {len(pairs)} unknowns "
                               f"(expected at least {4 * len(pairs)})")
    init = obs.initial()
    if inputs is not None:
        replay = OpenLoopReplay(facility, inputs=inputs, weather=weather, start_s=float(obs.t_s[0]), n_control=hi,
                                initial=init, air_t_record=obs.values["air_t_c"][:hi])
    else:
        replay = ClosedLoopReplay(facility, weather=weather, start_s=float(obs.t_s[0]), n_control=hi, initial=init)
    fitted_names = sorted({n for n, _ in pairs}, key=names.index)
    counts = {"replays": 0, "variants": 0}

    def values_of(X: NDArray) -> dict[str, NDArray]:
        """(n_variants, n_pairs) scaled points -> per-parameter (n_variants, n_zones) values."""
        nv = X.shape[0]
        out = {n: np.broadcast_to(np.asarray(getattr(base, n), dtype=float), (nv, nz)).copy() for n in fitted_names}
        for j, (n, z) in enumerate(pairs):
            # inside the parameter's range (p0 exp(ln(hi / p0)) may round past hi)
            out[n][:, z] = np.clip(p0[j] * np.exp(X[:, j]), _SPEC[n].lo, _SPEC[n].hi)
        return out

    def replay_residuals(X: NDArray) -> NDArray:
        t0 = time.perf_counter()
        res = replay.run(values_of(X), sample_period_s=obs.sample_period_s)
        counts["replays"] += 1
        counts["variants"] += X.shape[0]
        r = _residuals(res, targets, lo, hi)
        say(f"replay {counts['replays']}: {X.shape[0]} variants x {hi / 1440:.2f} days in "
            f"{time.perf_counter() - t0:.1f} s, cost {0.5 * float(r[0] @ r[0]):.4g}")
        return r

    cache: dict[bytes, tuple[NDArray, NDArray | None]] = {}

    def fun(x: NDArray) -> NDArray:
        key = np.asarray(x, dtype=float).tobytes()
        if key not in cache:
            cache[key] = (replay_residuals(np.asarray(x, dtype=float)[None])[0], None)
        return cache[key][0]

    def jac(x: NDArray) -> NDArray:
        x = np.asarray(x, dtype=float)
        key = x.tobytes()
        if key in cache and cache[key][1] is not None:
            return cache[key][1]
        n = x.size
        steps = np.where(x + FD_STEP <= hi_b, FD_STEP, -FD_STEP)  # stay inside the bounds
        X = np.repeat(x[None], n + 1, axis=0)
        X[1:][np.arange(n), np.arange(n)] += steps
        R = replay_residuals(X)
        J = ((R[1:] - R[0]) / steps[:, None]).T
        cache[key] = (R[0], J)
        return J

    x0 = np.clip(np.zeros(len(pairs)), lo_b, hi_b)
    jac(x0)  # residual and Jacobian at the start in one replay
    sol = least_squares(fun, x0, jac=jac, bounds=(lo_b, hi_b), method="trf", x_scale=1.0, max_nfev=max_nfev,
                        xtol=1e-3, ftol=1e-4, gtol=1e-6)
    x = sol.x
    # at the optimum: forward and backward differences in one replay (2n + 1 variants); their
    # central mean is the Jacobian of the posterior, their disagreement the sensitivity test
    n_par = x.size
    hp = np.minimum(x + FD_STEP, hi_b) - x  # steps inside the bounds (one side may be 0 at a bound)
    hm = x - np.maximum(x - FD_STEP, lo_b)
    X = np.repeat(x[None], 2 * n_par + 1, axis=0)
    X[1:n_par + 1][np.arange(n_par), np.arange(n_par)] += hp
    X[n_par + 1:][np.arange(n_par), np.arange(n_par)] -= hm
    say("sensitivity replay at the optimum (forward and backward differences)")
    R = replay_residuals(X)
    r = R[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        J_f = ((R[1:n_par + 1] - r) / hp[:, None]).T
        J_b = ((r - R[n_par + 1:]) / hm[:, None]).T
    J_f = np.where(hp > 0, J_f, J_b)
    J_b = np.where(hm > 0, J_b, J_f)
    h = np.maximum(hp, hm)
    J = 0.5 * (J_f + J_b)
    with np.errstate(invalid="ignore", divide="ignore"):
        disagree = np.linalg.norm(J_f - J_b, axis=0) / (np.linalg.norm(J_f, axis=0) + np.linalg.norm(J_b, axis=0))
    m_res = J.shape[0]
    dof = max(m_res - n_par, 1)
    s2 = float(r @ r) / dof
    # residuals of successive hours are correlated (the replay's switching phase wanders slowly):
    # inflate the covariance by the AR(1) factor (1 + rho) / (1 - rho) of the residual sequence
    rho = float(np.clip(np.corrcoef(r[:-1], r[1:])[0, 1], 0.0, 0.95)) if r.size > 3 else 0.0
    inflation = (1.0 + rho) / (1.0 - rho)
    JTJ = J.T @ J
    col = np.sqrt(np.diag(JTJ))
    cov = inflation * s2 * np.linalg.pinv(JTJ, rcond=1e-12)
    sd_x = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd_x, sd_x)
    p_fit = p0 * np.exp(x)
    rel_sd = np.sqrt(np.expm1(np.minimum(sd_x**2, 50.0)))  # sd / mean of a lognormal
    labels = [f"{n}[{obs.zone_ids[z]}]" for n, z in pairs]
    col_max = float(col.max()) if col.size else 0.0
    for j, lab in enumerate(labels):
        why = None
        if col[j] <= 1e-6 * max(col_max, 1e-300) or col[j] < 1e-9:
            why = "the residuals do not depend on it (Jacobian column ~0)"
        elif disagree[j] > MAX_DISAGREE:
            why = (f"its effect is not resolved above the closed-loop switching noise: forward and backward "
                   f"sensitivities (step {h[j]:.2g} in ln p) disagree by {100 * disagree[j]:.0f} %")
        elif rel_sd[j] > max_rel_sd:
            why = f"posterior sd {100 * rel_sd[j]:.0f} % of its value (> {100 * max_rel_sd:.0f} %)"
        else:
            partners = [labels[k] for k in range(len(labels)) if k != j and abs(corr[j, k]) > 0.98
                        and max(rel_sd[j], rel_sd[k]) > 0.1]
            if partners:
                why = "collinear with " + ", ".join(f"{p} (r={corr[j, labels.index(p)]:+.3f})" for p in partners)
        if why is not None:
            unidentified.append({"param": lab, "why": why})
    # ensemble from the posterior, clipped to the bounds
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xCA1B]))
    try:
        L = np.linalg.cholesky(cov + 1e-12 * np.eye(n_par))
        draws = x + rng.standard_normal((n_ensemble, n_par)) @ L.T
    except np.linalg.LinAlgError:
        draws = x + rng.standard_normal((n_ensemble, n_par)) * sd_x
    draws = np.clip(draws, lo_b, hi_b)

    def as_lists(vals: dict[str, NDArray], i: int) -> dict[str, list[float]]:
        return {n: [float(v) for v in vals[n][i]] for n in fitted_names}

    fitted = values_of(x[None])
    ens_vals = values_of(draws)
    ensemble = [as_lists(ens_vals, i) for i in range(n_ensemble)]
    # held-out errors: the whole window, continuous, fitted and spec twin in one replay
    errors: dict[str, Any] = {}
    if inputs is not None:
        full = OpenLoopReplay(facility, inputs=inputs, weather=weather, start_s=float(obs.t_s[0]), n_control=m,
                              initial=init, air_t_record=obs.values["air_t_c"])
    else:
        full = ClosedLoopReplay(facility, weather=weather, start_s=float(obs.t_s[0]), n_control=m, initial=init)
    say("held-out replay of the whole window (fitted and spec twin)")
    both = full.run(values_of(np.stack([x, np.zeros_like(x)])), sample_period_s=obs.sample_period_s)
    fit_run = {k: v[0] for k, v in both.items()}
    spec_run = {k: v[1] for k, v in both.items()}
    errors["train"] = heldout_errors(fit_run, obs, lo, hi)
    errors["train_spec"] = heldout_errors(spec_run, obs, lo, hi)
    if n_held > 0:
        errors["heldout"] = heldout_errors(fit_run, obs, hi, m)
        errors["heldout_spec"] = heldout_errors(spec_run, obs, hi, m)
    spec_vals = {n: [float(v) for v in np.asarray(getattr(base, n), dtype=float)] for n in fitted_names}
    report = {
        "method": "scipy.optimize.least_squares trf, log-scaled bounded parameters, forward-difference "
                  "Jacobian as batch-kernel variants",
        "replay": ("open loop: recorded actuators and outdoor conditions (" + inputs.source + "); " +
                   "; ".join(replay.notes) if inputs is not None else
                   "closed loop: the facility's own controller (twin.control.select.make_controller) runs in the "
                   "loop, one copy per variant; the telemetry records no actuator commands"),
        "missing_actuators": [{"zone": obs.zone_ids[z], "channel": ch, "equipment": eq, "params": list(acts)}
                              for z, ch, eq, acts in missing],
        "dropped_channels": dropped,
        "held_minutes": dict(getattr(replay, "held_minutes", {})),
        "initial_state": "air T/RH/CO2 from the first 30 recorded minutes; mass temperature from sub_t where "
                         "recorded, else the air temperature; substrate water from vwc where recorded",
        "fitted": labels,
        "zones": list(obs.zone_ids),
        "spec": spec_vals,
        "value": {lab: float(v) for lab, v in zip(labels, p_fit)},
        "sd": {lab: float(v * s) for lab, v, s in zip(labels, p_fit, rel_sd)},
        "rel_sd": {lab: float(v) for lab, v in zip(labels, rel_sd)},
        "correlation": {lab: {labels[k]: float(corr[j, k]) for k in range(n_par) if k != j and abs(corr[j, k]) > 0.5}
                        for j, lab in enumerate(labels)},
        "channels": channels,
        "residuals": int(m_res),
        "residual_sd": math.sqrt(s2),
        "residual_lag1_autocorrelation": rho,
        "covariance_inflation": inflation,
        "sensitivity_disagreement": {lab: float(v) for lab, v in zip(labels, disagree)},
        "cost": float(sol.cost),
        "status": int(sol.status),
        "message": str(sol.message),
        "nfev": int(sol.nfev),
        "njev": int(sol.njev if sol.njev is not None else 0),
        "replays": counts["replays"],
        "variants": counts["variants"],
        "train_minutes": [lo, hi],
        "heldout_minutes": [hi, m],
        "spinup_h": spinup_h,
        "wall_s": time.perf_counter() - t_wall,
        "notes": list(obs.notes),
    }
    params_out = as_lists(fitted, 0)
    return CalibrationResult(list(obs.zone_ids), params_out, ensemble, errors, unidentified, report)
