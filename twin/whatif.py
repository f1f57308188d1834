r"""What-if runs: the current and a proposed recipe on a facility's twin, under its own controller.

:func:`run_whatif` runs two *arms* on :class:`twin.sim.FacilityEnv` with the facility's
controller (:func:`twin.control.select.make_controller`, the baseline controller the fleet
twins run, following each arm's recipes):

* ``current``: the facility as it is;
* ``proposed``: the facility with the proposed recipe in place of the current one in the chosen
  zones (default: every zone that follows the current recipe).

Both arms see the same weather (generated from the facility's climate-normals station with
``seed``, or ``weather``), the same seed, the same initial state and start time. Each arm runs
for the nominal parameter set (``params``, default the spec's) and for every member of
``ensemble`` (calibration parameter sets): ``1 + len(ensemble)`` *members*.

Batching. The closed loop steps one control period at a time in Python (controller, recipe
runtime, environment); its per-period overhead, not the zone physics, dominates a 30-zone run
(about 0.3 ms per 60 s period, of which the kernel is about 0.05 ms). Variants are therefore
batched as *zone copies*: for an indoor facility every (arm, member) variant becomes a copy of
the facility's zones in one stacked facility (zone ``z`` of variant ``v`` is ``z--v<v>``;
partitions are copied within each variant, never across), so one environment, one controller
(vectorised over zones) and one kernel call per period run all variants together; each copy
gets its member's parameters. Greenhouse facilities are run one variant per environment
(their MuJoCo scene lays zones out in space; copies would shade each other).

Metrics (over the chosen zones, per arm and member; samples once per 60 s control period,
climate metrics after a 6 h start transient as in :mod:`twin.sim.study`, or a quarter of a shorter
run):

* ``hvac_kwh``: heating (electric + fuel) + cooling + dehumidifier + humidifier + fans [kWh];
  ``lamp_kwh``: lights; ``total_kwh``: HVAC + lamps + irrigation pumps.
* ``energy_cost``: every period's electric energy at the tariff's price of that period plus
  fuel-fired heating at the tariff's gas price [USD, the currency of :class:`twin.spec.Tariff`];
  no demand charge.
* ``vpd_sigma_kpa``: standard deviation of VPD_air - VPD_target over zones and samples;
  ``vpd_in_band_pct``: share of zone-samples with |VPD - target| <= 0.15 kPa (the recovery band
  of :mod:`twin.sim.study`).
* ``vpd_mean_kpa``, ``rh_mean_pct``: mean air VPD and RH (what a changed target moves).
* ``in_bounds_pct``: share of zone-samples with air T and RH both inside the stage's bounds;
  ``bound_violation_zone_h``: zone-hours outside them.
* ``water_l``: irrigation + humidifier - recovered condensate [L].
* ``yield_proxy_kg``: canopy gross CO2 assimilation (the kernel's Acock et al. 1978 canopy
  photosynthesis, :func:`twin.physics.kernel.acock_canopy_gross_umol_m2_s`, accumulated as
  ``c_uptake_gross_kg``) converted to carbohydrate (CH2O) with 30/44 g CH2O per g CO2 (molar
  masses; the assimilate unit of crop growth models, Goudriaan & van Laar 1994, *Modelling
  Potential Crop Growth Processes*, ch. 4) [kg CH2O]. Gross assimilate, not harvested mass: no
  respiration, partitioning or harvest index (no fixed yield curve is assumed).
* ``alarm_episodes``: alarm episodes as :func:`twin.sim.study.alarm_episodes` counts them (T or
  RH out of bounds or |VPD - target| > 0.3 kPa for 10 min) plus failsafe alarms.

Bands: the minimum and maximum over the members (the 10th and 90th percentiles with 10 or more
members); a point (lo = hi = value) without an ensemble. ``value`` is the nominal member's.
The difference proposed - current is taken per member (same parameters, same weather), its
band over members.

Confidence (:func:`confidence`), in [0, 1]: for each key difference (energy cost, VPD σ, time
in bounds, yield proxy), the share of members whose difference has the sign of the nominal
difference (differences within a resolution of 1e-6 relative are "no change" and agree only
with "no change"); the score is the smallest share times a calibration factor
``q = clip(1 - max(rmse_T / 2 °C, rmse_RH / 5 %), 0, 1)`` from the calibration's held-out
errors (the L3 guardrail steps: a twin whose held-out error is as large as the largest allowed
change cannot resolve it). Without held-out errors (the uncalibrated spec twin) ``q = 0.5``;
without an ensemble the sign share is unknown and taken as 0.5.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twin.errors import SpecError
from twin.physics.layout import FLOW_NAMES, OUTPUT_NAMES
from twin.physics.params import PARAM_NAMES

__all__ = ["KEY_METRICS", "METRICS", "WhatIfResult", "alarm_episodes_fast", "confidence", "current_recipe", "format_table",
           "guardrail_findings", "run_whatif", "weather_digest"]

MAX_DAYS = 365.0
CONTROL_PERIOD_S = 60.0
"""Control period of the facility's controller [s] (that of :mod:`twin.sim.controlled`)."""
WARMUP_H = 6.0
"""Start transient excluded from the climate metrics [h] (a quarter of a shorter run)."""
VPD_BAND_KPA = 0.15
"""Half-width of the VPD target band [kPa] (:func:`twin.sim.study.recovery_minutes`)."""
ALARM_VPD_KPA = 0.3
"""|VPD - target| that raises an alarm after :data:`ALARM_DELAY_S` [kPa] (:mod:`twin.sim.study`)."""
ALARM_DELAY_S = 600.0
"""Alarm delay [s]."""
CH2O_PER_CO2 = 30.0 / 44.0
"""g CH2O per g CO2 assimilated: molar masses 30.03 / 44.01 g/mol [-]."""
PERCENTILE_MIN_MEMBERS = 10
"""Members from which the band is the 10-90 % range rather than min-max."""
UNCALIBRATED_Q = 0.5
"""Calibration factor of the confidence without held-out errors [-]."""
NO_ENSEMBLE_AGREEMENT = 0.5
"""Sign agreement assumed without an ensemble [-]."""

#: name -> (unit, which direction is better, description)
METRICS: dict[str, tuple[str, str, str]] = {
    "hvac_kwh": ("kWh", "lower", "HVAC energy: heating (electric + fuel), cooling, dehumidifier, humidifier, fans"),
    "lamp_kwh": ("kWh", "lower", "lamp energy"),
    "total_kwh": ("kWh", "lower", "HVAC + lamps + irrigation pumps"),
    "energy_cost": ("USD", "lower", "energy cost at the tariff (electricity per period, fuel at the gas price)"),
    "vpd_sigma_kpa": ("kPa", "lower", "standard deviation of VPD - target"),
    "vpd_in_band_pct": ("%", "higher", f"time with |VPD - target| <= {VPD_BAND_KPA} kPa"),
    "vpd_mean_kpa": ("kPa", "target", "mean air VPD"),
    "rh_mean_pct": ("%", "target", "mean air RH"),
    "in_bounds_pct": ("%", "higher", "time with air T and RH inside the stage bounds"),
    "bound_violation_zone_h": ("zone-h", "lower", "zone-hours with T or RH outside the stage bounds"),
    "water_l": ("L", "lower", "irrigation + humidifier - recovered condensate"),
    "yield_proxy_kg": ("kg CH2O", "higher", "gross canopy CO2 assimilation x 30/44 (Acock 1978 canopy model)"),
    "alarm_episodes": ("count", "lower", "T/RH out of bounds or |VPD - target| > 0.3 kPa for 10 min, plus failsafe"),
}
#: Differences the confidence score is built from.
KEY_METRICS = ("energy_cost", "vpd_sigma_kpa", "in_bounds_pct", "yield_proxy_kg")

_F = {n: i for i, n in enumerate(FLOW_NAMES)}
_EL = np.array([_F[n] for n in ("el_heating_j", "el_cooling_j", "el_dehum_j", "el_humidifier_j",
                                "el_lights_j", "el_fans_j", "el_pump_j")])
_HVAC_J = np.array([_F[n] for n in ("el_heating_j", "fuel_heating_j", "el_cooling_j", "el_dehum_j",
                                    "el_humidifier_j", "el_fans_j")])
_J_PER_KWH = 3.6e6
_O_WATER = OUTPUT_NAMES.index("water_use_l")

SERIES_PERIOD_S = 900.0
"""Default averaging period of a run's stored time series [s]: 15-minute means (a 30-day run of
a 30-zone facility is 2,880 rows per zone and arm)."""
#: Climate series of a run: (name as in viewer frames, observation, unit); ``vpd_target`` is the
#: controller's VPD target of the arm's recipe (``pol.targets.vpd_kpa``).
SERIES_CLIMATE: tuple[tuple[str, str | None, str], ...] = (
    ("air_t", "t_air_c", "°C"), ("air_rh", "rh_pct", "%"), ("vpd", "vpd_air_kpa", "kPa"),
    ("co2", "co2_ppm", "ppm"), ("ppfd", "ppfd_umol_m2_s", "µmol/m²/s"), ("vpd_target", None, "kPa"))
#: Mean power per equipment class over a series period [W], from the kernel's flow accumulators
#: (:data:`twin.physics.layout.FLOW_NAMES`): energy in the period / its length.
SERIES_POWER: tuple[tuple[str, str], ...] = (
    ("heating", "el_heating_j"), ("heating_fuel", "fuel_heating_j"), ("cooling", "el_cooling_j"),
    ("dehumidifier", "el_dehum_j"), ("humidifier", "el_humidifier_j"), ("lights", "el_lights_j"),
    ("fans", "el_fans_j"), ("pump", "el_pump_j"))


class _SeriesRecorder:
    """Means over ``period_s`` of the zones ``sl`` of an environment: the observations of
    :data:`SERIES_CLIMATE` after each control period, and the energy per equipment class from
    the kernel's flow accumulators ``acc`` (read at each period's end). Period ``b`` holds the
    control periods ``[b m, (b + 1) m)`` (``m = period_s / 60 s``); it is labelled by its start
    ``start_s + b period_s``; the last one may be shorter (``count``)."""

    def __init__(self, acc: NDArray, sl: slice, period_s: float, *, start_s: float, n_control: int) -> None:
        self.m = int(round(period_s / CONTROL_PERIOD_S))
        self.period_s, self.start_s = float(period_s), float(start_s)
        nb = -(-int(n_control) // self.m)
        nsel = sl.stop - sl.start
        self.acc, self.sl = acc, sl
        self.flows = np.array([_F[f] for _, f in SERIES_POWER], dtype=np.int64)
        self.clim = np.full((len(SERIES_CLIMATE), nb, nsel), np.nan)
        self.energy = np.zeros((len(SERIES_POWER), nb, nsel))
        self.count = np.zeros(nb, dtype=np.int64)
        self.sum = np.zeros((len(SERIES_CLIMATE), nsel))
        self.obs_names = [o for _, o, _ in SERIES_CLIMATE if o is not None]
        self.mark = acc[0, sl][:, self.flows]
        self.k = 0
        self.b = 0

    def add(self, obs: Mapping, vpd_target: NDArray) -> None:
        s, sl = self.sum, self.sl
        for i, name in enumerate(self.obs_names):
            s[i] += obs[name][sl]
        s[-1] += np.asarray(vpd_target, dtype=float)[sl]
        self.k += 1
        if self.k == self.m:
            self._close()

    def _close(self) -> None:
        b = self.b
        self.clim[:, b] = self.sum / self.k
        e = self.acc[0, self.sl][:, self.flows]
        self.energy[:, b] = (e - self.mark).T
        self.mark = e
        self.count[b] = self.k
        self.sum[:] = 0.0
        self.k = 0
        self.b += 1

    def finish(self) -> dict:
        if self.k:
            self._close()
        nb = self.b
        dur_s = self.count[:nb] * CONTROL_PERIOD_S
        return {"period_s": self.period_s, "t_s": self.start_s + np.arange(nb) * self.period_s,
                "count": self.count[:nb].copy(),
                "values": {n: self.clim[i, :nb] for i, (n, _, _) in enumerate(SERIES_CLIMATE)},
                "power_w": {n: self.energy[i, :nb] / dur_s[:, None] for i, (n, _) in enumerate(SERIES_POWER)}}


def _split_series(g: dict, offsets: Sequence[int], n: int) -> list[dict]:
    """Per offset, the zones ``offset:offset + n`` of a recorded series."""
    out = []
    for o in offsets:
        out.append({"values": {k: np.ascontiguousarray(v[:, o:o + n]) for k, v in g["values"].items()},
                    "power_w": {k: np.ascontiguousarray(v[:, o:o + n]) for k, v in g["power_w"].items()}})
    return out


# ----------------------------------------------------------------------------- inputs

def _fail(msg: str) -> None:
    raise SpecError(msg)


def current_recipe(facility, proposed, current=None):
    """The recipe ``proposed`` replaces: ``current`` when given, else the facility's recipe with
    the proposal's id, else its only recipe (followed by a zone) for the proposal's crop."""
    if current is not None:
        return current
    if proposed.id in facility.recipes:
        return facility.recipes[proposed.id]
    used = sorted({z.recipe for z in facility.zones if z.recipe
                   and facility.recipes[z.recipe].crop == proposed.crop})
    if len(used) == 1:
        return facility.recipes[used[0]]
    if not used:
        crops = sorted({r.crop for r in facility.recipes.values()})
        _fail(f"proposed.crop: expected a crop grown at facility {facility.id!r} (one of {crops}); "
              f"found {proposed.crop!r}")
    _fail(f"current: facility {facility.id!r} has several recipes for {proposed.crop!r} ({used}); "
          f"name the current one (current=...)")


def _check_members(facility, params, ensemble) -> list[dict | None]:
    n = len(facility.zones)
    members: list[dict | None] = [params]
    if ensemble is not None:
        if not isinstance(ensemble, (list, tuple)):
            _fail(f"ensemble: expected a list of parameter sets, found {type(ensemble).__name__}")
        members += list(ensemble)
    for i, m in enumerate(members):
        if m is None:
            if i > 0:
                _fail(f"ensemble[{i - 1}]: expected a parameter set {{name: [per-zone values]}}, found None")
            continue
        where = "params" if i == 0 else f"ensemble[{i - 1}]"
        if not isinstance(m, Mapping):
            _fail(f"{where}: expected {{parameter: [per-zone values]}}, found {type(m).__name__}")
        for name, vals in m.items():
            if name not in PARAM_NAMES:
                import difflib

                close = difflib.get_close_matches(str(name), PARAM_NAMES, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                _fail(f"{where}: unknown twin parameter {name!r}{hint}")
            arr = np.asarray(vals, dtype=float)
            if arr.ndim == 0:
                arr = np.full(n, float(arr))
            if arr.shape != (n,):
                _fail(f"{where}.{name}: expected {n} per-zone values (one per zone of {facility.id!r}), "
                      f"found shape {arr.shape}")
            if not np.all(np.isfinite(arr)):
                _fail(f"{where}.{name}: expected finite values, found {arr.tolist()}")
    return members


def _proposed_facility(facility, current, proposed, zones: Sequence[str]):
    """The facility with ``proposed`` in place of ``current`` in ``zones``."""
    from twin.spec import Facility

    data = facility.model_dump(by_alias=True)
    whole = {z.id for z in facility.zones if z.recipe == current.id} == set(zones)
    rid = current.id if whole else f"{current.id}-proposed"
    rec = proposed.model_dump(by_alias=True)
    rec["id"] = rid
    data["recipes"][rid] = rec
    for z in data["zones"]:
        if z["id"] in zones:
            z["recipe"] = rid
            z["crop"]["cycle_days"] = proposed.cycle_days
    try:
        return Facility.model_validate(data)
    except ValueError as exc:
        raise SpecError(f"proposed: the facility with the proposed recipe does not validate: {exc}") from None


def _stack(arms: Sequence, n_copies: int):
    """One facility holding ``n_copies`` copies of the zones: copy ``v`` is arm ``v % len(arms)``
    (its zones renamed ``<zone>--v<v>``, its recipes ``<recipe>--arm<i>`` for arms after the
    first); partitions are copied within each copy, never across."""
    from twin.spec import Facility

    dumps = [a.model_dump(by_alias=True) for a in arms]
    zones, adjacency, recipes = [], [], {}
    for i, d in enumerate(dumps):
        for key, r in d["recipes"].items():
            new = key if i == 0 else f"{key}--arm{i}"
            recipes[new] = {**r, "id": new}
    for v in range(n_copies):
        i = v % len(arms)
        d = dumps[i]
        for z in d["zones"]:
            z = {**z, "id": f"{z['id']}--v{v}"}
            if z.get("recipe"):
                z["recipe"] = z["recipe"] if i == 0 else f"{z['recipe']}--arm{i}"
            zones.append(z)
        for a in d["adjacency"]:
            adjacency.append({**a, "zone_a": f"{a['zone_a']}--v{v}", "zone_b": f"{a['zone_b']}--v{v}"})
    return Facility.model_validate({**dumps[0], "zones": zones, "adjacency": adjacency, "recipes": recipes})


# ----------------------------------------------------------------------------- guardrails

def guardrail_findings(proposed, current) -> dict:
    """The proposal against the current recipe under the paper's L3 guardrails (Table III,
    :class:`twin.control.guardrails.Guardrails` limits): every changed field with its limit and
    whether it exceeds it, plus :func:`twin.control.guardrails.check_recipe`'s decision (its first
    violation) under ``autonomy="L3"``."""
    from twin.control.guardrails import Guardrails, check_recipe

    g = Guardrails(autonomy="L3")
    dec = check_recipe(proposed, current=current, guardrails=g)
    out: list[dict] = []
    old_plan = [(s.name, s.duration_days) for s in current.stages]
    new_plan = [(s.name, s.duration_days) for s in proposed.stages]
    if old_plan != new_plan:
        out.append({"stage": None, "field": "stages", "current": old_plan, "proposed": new_plan,
                    "limit": "unchanged (growth-stage transitions)", "exceeds": True})
    for a, b in zip(current.stages, proposed.stages):
        if a.photoperiod_h != b.photoperiod_h:
            out.append({"stage": b.name, "field": "photoperiod_h", "current": a.photoperiod_h,
                        "proposed": b.photoperiod_h, "limit": "unchanged", "exceeds": True})
        for key, lim, unit in (("t_min_c", g.l3_t_c, "°C"), ("t_max_c", g.l3_t_c, "°C"),
                               ("rh_min_pct", g.l3_rh_pct, "%"), ("rh_max_pct", g.l3_rh_pct, "%"),
                               ("ec_ms_cm", g.l3_ec_ms_cm, "mS/cm")):
            va, vb = getattr(a, key), getattr(b, key)
            if va != vb:
                out.append({"stage": b.name, "field": key, "current": va, "proposed": vb,
                            "limit": f"±{lim:g} {unit}", "exceeds": abs(vb - va) > lim + 1e-9})
        va, vb = a.irrigation.volume_l_m2, b.irrigation.volume_l_m2
        if va != vb:
            out.append({"stage": b.name, "field": "irrigation.volume_l_m2", "current": va, "proposed": vb,
                        "limit": f"±{g.l3_irrigation_frac:.0%}",
                        "exceeds": abs(vb - va) > g.l3_irrigation_frac * va + 1e-12})
        for key in ("vpd_day_kpa", "vpd_night_kpa", "ppfd_umol_m2_s", "co2_ppm"):
            va, vb = getattr(a, key), getattr(b, key)
            if va != vb:
                out.append({"stage": b.name, "field": key, "current": va, "proposed": vb,
                            "limit": "not bounded by L3 (operator envelope only)", "exceeds": False})
    if [r.model_dump(by_alias=True) for r in current.rules] != [r.model_dump(by_alias=True) for r in proposed.rules]:
        out.append({"stage": None, "field": "rules", "current": len(current.rules),
                    "proposed": len(proposed.rules), "limit": "rule actions within the L3 ranges (validated)",
                    "exceeds": False})
    return {"accepted_l3": dec.accepted, "reason": dec.reason, "findings": out,
            "exceeded": [f["field"] if f["stage"] is None else f"{f['stage']}.{f['field']}"
                         for f in out if f["exceeds"]]}


# ----------------------------------------------------------------------------- metrics helpers

def alarm_episodes_fast(bad: NDArray[np.bool_], *, delay_steps: int) -> NDArray[np.int64]:
    """Per column, the episodes :func:`twin.sim.study.alarm_episodes` counts (runs of True at
    least ``delay_steps`` long), vectorised; returns counts per column."""
    b = np.asarray(bad, dtype=bool)
    if b.shape[0] == 0:
        return np.zeros(b.shape[1], dtype=np.int64)
    pad = np.zeros((1, b.shape[1]), dtype=np.int8)
    d = np.diff(np.vstack([pad, b.astype(np.int8), pad]), axis=0)
    counts = np.zeros(b.shape[1], dtype=np.int64)
    starts = np.argwhere(d == 1)
    ends = np.argwhere(d == -1)
    # argwhere orders by row then column: sort both by (column, row) so they pair up
    starts = starts[np.lexsort((starts[:, 0], starts[:, 1]))]
    ends = ends[np.lexsort((ends[:, 0], ends[:, 1]))]
    long = (ends[:, 0] - starts[:, 0]) >= delay_steps
    np.add.at(counts, starts[long, 1], 1)
    return counts


def weather_digest(w) -> str:
    """SHA-256 of a :class:`twin.weather.WeatherSeries`' arrays (time, T, RH, GHI, wind, CO2)."""
    h = hashlib.sha256()
    for name in ("time_s", "t_air_c", "rh_pct", "ghi_w_m2", "wind_m_s", "co2_ppm"):
        a = getattr(w, name, None)
        h.update(name.encode())
        if a is not None:
            h.update(np.ascontiguousarray(np.asarray(a, dtype=np.float64)).tobytes())
    return h.hexdigest()


def _band(values: NDArray) -> tuple[float, float]:
    v = np.asarray(values, dtype=float)
    if v.size >= PERCENTILE_MIN_MEMBERS:
        return float(np.percentile(v, 10)), float(np.percentile(v, 90))
    return float(v.min()), float(v.max())


def _sign(x: float, scale: float) -> int:
    return 0 if abs(x) <= 1e-6 * max(scale, 1e-12) else (1 if x > 0 else -1)


def confidence(diffs: Mapping[str, NDArray], scales: Mapping[str, float], *,
               heldout_rmse: Mapping[str, float] | None = None) -> dict:
    """The confidence score of the module docstring from per-member differences (nominal first)."""
    agree: dict[str, float] = {}
    for k in KEY_METRICS:
        d = np.asarray(diffs[k], dtype=float)
        if d.size < 2:
            agree[k] = NO_ENSEMBLE_AGREEMENT
            continue
        s0 = _sign(float(d[0]), scales[k])
        agree[k] = float(np.mean([_sign(float(x), scales[k]) == s0 for x in d]))
    if heldout_rmse:
        t = heldout_rmse.get("t_air_c")
        rh = heldout_rmse.get("rh_pct")
        parts = [x for x in ((t / 2.0) if t is not None else None, (rh / 5.0) if rh is not None else None)
                 if x is not None]
        q = float(np.clip(1.0 - max(parts), 0.0, 1.0)) if parts else UNCALIBRATED_Q
    else:
        q = UNCALIBRATED_Q
    score = min(agree.values()) * q
    return {"score": float(score), "sign_agreement": agree, "calibration_factor": q,
            "heldout_rmse": dict(heldout_rmse or {}),
            "definition": ("min over key differences (" + ", ".join(KEY_METRICS) + ") of the share of "
                           "members whose difference has the nominal sign (0.5 without an ensemble), times "
                           "q = clip(1 - max(rmse_T/2 °C, rmse_RH/5 %), 0, 1) from the calibration's held-out "
                           "errors (0.5 without them)")}


# ----------------------------------------------------------------------------- result

@dataclass
class WhatIfResult:
    """Outcome of :func:`run_whatif`; :meth:`to_dict` is its JSON form."""

    facility_id: str
    current_recipe: str
    proposed_recipe: str
    zones: list[str]
    start_s: float
    days: float
    seed: int
    members: int
    metrics: dict[str, dict]
    per_member: dict[str, dict[str, list[float]]]
    guardrails: dict
    confidence: dict
    weather_sha256: str
    batch: dict
    wall_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    series: dict | None = None
    """The nominal member's time series of both arms (``run_whatif(series_period_s=...)``):
    ``period_s``, ``t_s`` (period starts [s since the epoch]), ``count`` (control periods in
    each), ``zones`` (every zone, the facility's order), ``units``, and ``arms[arm]`` (``current``,
    ``proposed``) with ``recipe``, ``values[name]`` and ``power_w[class]``, arrays (n, zones).
    Arrays, not JSON: :meth:`to_dict` leaves it out (the backend stores it in the archive)."""

    def to_dict(self) -> dict:
        return _clean({f.name: getattr(self, f.name) for f in fields(self) if f.name != "series"})


def _clean(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return None if not math.isfinite(float(x)) else float(x)
    return x


# ----------------------------------------------------------------------------- the run

AUTO_WORKERS = 2
"""Most processes a run uses by default (the 2-core deployment target)."""
PARALLEL_MIN_ZONE_DAYS = 2000.0
"""Smallest run (variants x zones x days) split over processes by default: below it, starting
a process (imports, compiled-kernel cache) costs more than it saves."""


def _workers(workers: int | None, *, n_mem: int, zone_days: float) -> int:
    import os

    if workers is None:
        if zone_days < PARALLEL_MIN_ZONE_DAYS:
            return 1
        workers = AUTO_WORKERS
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        _fail(f"workers: expected an integer >= 1, found {workers!r}")
    return max(1, min(workers, n_mem, os.cpu_count() or 1))


_SHARED = None


def _init_worker(shared) -> None:
    global _SHARED
    _SHARED = shared


def _group_job(i: int, arms, base, members, n_base, start_s, days, seed, weather, series=None) -> dict:
    n = 2 * len(members)

    def prog(f: float) -> None:
        _SHARED[i] = f

    return _run_group(_stack(arms, n), [members[v // 2] for v in range(n)], base=base, n_base=n_base,
                      start_s=start_s, days=days, seed=seed, weather=weather, progress=prog,
                      done_before=0.0, share=1.0, series=series)


def _run_parallel(arms, base, members, groups, *, n_base, start_s, days, seed, weather, progress,
                  series_period_s: float | None = None) -> list[dict]:
    """Each group of members in its own process (``spawn``: safe from a threaded server); the
    group holding the nominal member (the first) records the series of both its arms."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait

    ctx = mp.get_context("spawn")
    shared = ctx.Array("d", len(groups), lock=False)
    with ProcessPoolExecutor(max_workers=len(groups), mp_context=ctx, initializer=_init_worker,
                             initargs=(shared,)) as ex:
        futs = [ex.submit(_group_job, i, arms, base, [members[m] for m in grp], n_base, start_s, days, seed, weather,
                          (0, 2 * n_base, series_period_s) if series_period_s and grp[0] == 0 else None)
                for i, grp in enumerate(groups)]
        pending = set(futs)
        while pending:
            _, pending = wait(pending, timeout=0.5, return_when=FIRST_EXCEPTION)
            if progress is not None:
                progress(min(1.0, sum(shared[i] * len(g) for i, g in enumerate(groups)) / sum(map(len, groups))))
            if any(f.done() and f.exception() is not None for f in futs):
                break
        return [f.result() for f in futs]

def _targets_full(pol, n: int) -> Any:
    """The controller's targets over all ``n`` zones (a :class:`SubsetPolicy` only has its
    zones': the others get NaN)."""
    tg = pol.targets
    sel = getattr(pol, "sel", None)
    if sel is None or tg is None:
        return tg.vpd_kpa, tg.t_min_c, tg.t_max_c, tg.rh_min_pct, tg.rh_max_pct
    out = []
    for name in ("vpd_kpa", "t_min_c", "t_max_c", "rh_min_pct", "rh_max_pct"):
        a = np.full(n, np.nan)
        a[sel] = getattr(tg, name)
        out.append(a)
    return tuple(out)


def _controller(env, base, n_copies: int, make_controller):
    """The facility's controller (:func:`twin.control.select.make_controller`) for an
    environment of ``n_copies`` zone copies of ``base``. The relay tuning runs at fixed test
    conditions on the spec's zone physics, independent of the recipe and of the (calibrated)
    parameters the copies run with, so it is done once on ``base`` and its gains repeated for
    each copy (the stacked tuning would repeat identical experiments). Facilities whose
    controller is not the plain baseline (zones without a recipe) get :func:`make_controller`
    on the whole environment."""
    from twin.control.policies import make_zone_policy
    from twin.control.relay import LoopGains, tune_loops

    if n_copies > 1:
        try:
            g = tune_loops(base, control_period_s=env.control_period_s)
            tiled = LoopGains(**{f: {k: np.tile(np.asarray(v), n_copies) for k, v in getattr(g, f).items()}
                                 for f in ("kp", "ti_s", "td_s", "tu_s", "tuned", "tuning_time_s")})
            return make_zone_policy("baseline", env.facility, zone_ids=env.zone_ids,
                                    control_period_s=env.control_period_s, gains=tiled, forecast=env.forecast)
        except SpecError:
            pass
    return make_controller(env)


def _run_group(fac, member_params: list[dict | None], *, base, n_base: int, start_s: float, days: float,
               seed: int, weather, progress: Callable[[float], None] | None,
               done_before: float, share: float, series: tuple[int, int, float] | None = None) -> dict:
    """One environment over ``fac`` (``len(member_params)`` copies of ``n_base`` zones, copy
    ``v`` with parameters ``member_params[v]``); per-zone totals and counters.

    ``series = (first, stop, period_s)``: also keep the time series of the environment's zones
    ``first:stop`` as ``period_s`` means (:class:`_SeriesRecorder`), under ``"series"``."""
    from twin.control.select import make_controller
    from twin.sim.env import FacilityEnv

    env = FacilityEnv(fac, start_utc=start_s, days=days, seed=seed, control_period_s=CONTROL_PERIOD_S,
                      record_every_s=CONTROL_PERIOD_S, weather=weather)
    nz = env.n_zones
    for v, m in enumerate(member_params):
        for name, vals in (m or {}).items():
            cur = np.array(getattr(env._params, name), dtype=float)
            cur[v * n_base:(v + 1) * n_base] = np.broadcast_to(np.asarray(vals, dtype=float), (n_base,))
            env._params.set(name, cur)
    obs, _ = env.reset()
    srec = None if series is None else _SeriesRecorder(env._model.acc, slice(series[0], series[1]), series[2],
                                                       start_s=start_s, n_control=env.n_control)
    pol = _controller(env, base, len(member_params), make_controller)
    if hasattr(pol, "reset"):
        pol.reset(env, obs)
    nc = env.n_control
    gas = fac.tariff.gas_usd_kwh
    # the start transient: WARMUP_H, or a quarter of a shorter run
    warm_k = int(math.ceil(min(WARMUP_H * 3600.0, 0.25 * days * 86400.0) / CONTROL_PERIOD_S))
    sums = {k: np.zeros(nz) for k in ("s1", "s2", "n_band", "s_vpd", "s_rh", "n_in")}
    bad = np.zeros((max(nc - warm_k, 0), nz), dtype=bool)
    acc = env._model.acc  # (1, nz, n_flows): the flow accumulators the kernel writes in place
    rec = env._rec
    f_fuel = _F["fuel_heating_j"]
    # per-period samples go to a day-long buffer, reduced once per day (cheaper than a dozen
    # small array operations every period); rows: VPD, T, RH, VPD target, T/RH bounds
    chunk = min(1440, max(nc - warm_k, 1))
    buf = np.empty((8, chunk, nz))
    j = 0
    n_warm = 0

    def flush(m: int) -> None:
        nonlocal n_warm
        vpd, t, rh, vt, tlo, thi, rlo, rhi = buf[:, :m]
        err = vpd - vt
        sums["s1"] += err.sum(axis=0)
        sums["s2"] += (err * err).sum(axis=0)
        sums["n_band"] += (np.abs(err) <= VPD_BAND_KPA).sum(axis=0)
        sums["s_vpd"] += vpd.sum(axis=0)
        sums["s_rh"] += rh.sum(axis=0)
        inb = (t >= tlo) & (t <= thi) & (rh >= rlo) & (rh <= rhi)
        sums["n_in"] += inb.sum(axis=0)
        bad[n_warm:n_warm + m] = ~inb | (np.abs(err) > ALARM_VPD_KPA)
        n_warm += m

    # electricity is priced per period; the price only changes at tariff-period boundaries, so
    # the energy meters are read there (and at the end) rather than every period
    cost = np.zeros(nz)
    e_mark = np.zeros(nz)
    price_now = None
    tick = max(1, nc // 100)
    for k in range(nc):
        a = pol.act(obs)
        tg = _targets_full(pol, nz)
        price = obs["price_usd_kwh"]
        if price != price_now:
            if price_now is not None:
                e = acc[0][:, _EL].sum(axis=1)
                cost += (e - e_mark) * (price_now / _J_PER_KWH)
                e_mark = e
            price_now = price
        obs, _, _, _, _ = env.step(a)
        if srec is not None:
            srec.add(obs, tg[0])
        if k == nc - 1:
            water = rec.outputs[rec.n - 1][:, _O_WATER].copy()
        # the samples are read here, one period at a time: rewind the recorder so a long
        # stacked run does not hold every sample (results() is not used)
        rec.n = 0
        rec.k = 0
        if k >= warm_k:
            buf[0, j] = obs["vpd_air_kpa"]
            buf[1, j] = obs["t_air_c"]
            buf[2, j] = obs["rh_pct"]
            buf[3:, j] = tg
            j += 1
            if j == chunk:
                flush(j)
                j = 0
        if progress is not None and (k % tick == 0 or k == nc - 1):
            progress(min(1.0, done_before + share * (k + 1) / nc))
    if j:
        flush(j)
    A = acc[0]
    cost += (A[:, _EL].sum(axis=1) - e_mark) * (price_now / _J_PER_KWH) + A[:, f_fuel] * (gas / _J_PER_KWH)
    fs = getattr(getattr(pol, "failsafe", None), "alarms", None)
    failsafe = np.zeros(nz)
    if fs is not None:
        fs = np.asarray(fs, dtype=float)
        sel = getattr(pol, "sel", None)
        if sel is None:
            failsafe[:] = fs
        else:
            failsafe[sel] = fs
    return {
        "hvac_kwh": A[:, _HVAC_J].sum(axis=1) / _J_PER_KWH,
        "lamp_kwh": A[:, _F["el_lights_j"]] / _J_PER_KWH,
        "total_kwh": (A[:, _EL].sum(axis=1) + A[:, f_fuel]) / _J_PER_KWH,
        "energy_cost": cost, "water_l": water,
        "yield_kg": A[:, _F["c_uptake_gross_kg"]] * CH2O_PER_CO2,
        **sums, "n_warm": n_warm,
        "alarms": alarm_episodes_fast(bad, delay_steps=max(1, int(round(ALARM_DELAY_S / CONTROL_PERIOD_S))))
        + failsafe,
        "weather_sha256": weather_digest(env.weather),
        "series": None if srec is None else srec.finish(),
    }


def _variant_metrics(g: dict, cols: NDArray[np.int64]) -> dict[str, float]:
    n = g["n_warm"] * cols.size
    s1, s2 = float(g["s1"][cols].sum()), float(g["s2"][cols].sum())
    var = max(s2 / n - (s1 / n) ** 2, 0.0) if n else math.nan
    out_h = (g["n_warm"] * cols.size - float(g["n_in"][cols].sum())) * CONTROL_PERIOD_S / 3600.0
    return {
        "hvac_kwh": float(g["hvac_kwh"][cols].sum()), "lamp_kwh": float(g["lamp_kwh"][cols].sum()),
        "total_kwh": float(g["total_kwh"][cols].sum()), "energy_cost": float(g["energy_cost"][cols].sum()),
        "vpd_sigma_kpa": math.sqrt(var) if n else math.nan,
        "vpd_mean_kpa": float(g["s_vpd"][cols].sum()) / n if n else math.nan,
        "rh_mean_pct": float(g["s_rh"][cols].sum()) / n if n else math.nan,
        "vpd_in_band_pct": 100.0 * float(g["n_band"][cols].sum()) / n if n else math.nan,
        "in_bounds_pct": 100.0 * float(g["n_in"][cols].sum()) / n if n else math.nan,
        "bound_violation_zone_h": out_h, "water_l": float(g["water_l"][cols].sum()),
        "yield_proxy_kg": float(g["yield_kg"][cols].sum()), "alarm_episodes": float(g["alarms"][cols].sum()),
    }


def run_whatif(
    facility,
    proposed,
    *,
    current=None,
    zones: Sequence[str] | None = None,
    start_s: float,
    days: float,
    seed: int = 0,
    weather=None,
    params: dict | None = None,
    ensemble: list[dict] | None = None,
    progress: Callable[[float], None] | None = None,
    heldout_rmse: Mapping[str, float] | None = None,
    batch: bool = True,
    workers: int | None = 1,
    series_period_s: float | None = SERIES_PERIOD_S,
) -> WhatIfResult:
    """Run the current and the proposed recipe on ``facility``'s twin (see the module docstring).

    Parameters
    ----------
    facility : twin.spec.Facility
    proposed : twin.spec.Recipe
        The proposed recipe (same crop as the current one).
    current : twin.spec.Recipe, optional
        The recipe it replaces; default the facility's recipe with the proposal's id, else its only
        recipe for the proposal's crop.
    zones : sequence of str, optional
        Zones that get the proposal; default every zone following the current recipe.
    start_s : float
        Start [s since the Unix epoch, UTC].
    days : float
        Horizon (0, 365] [day].
    seed : int
        Seed of the generated weather and forecast errors.
    weather : twin.weather.WeatherSeries, optional
        Outdoor weather covering the run (default generated from the facility's station).
    params : dict, optional
        Nominal parameters ``{name: [per-zone values]}`` (names of :data:`twin.physics.PARAM_SPECS`,
        SI units, zones in the facility's order) overriding the spec's; default the spec's.
    ensemble : list of dict, optional
        Further parameter sets of the same form (calibration ensemble members).
    progress : callable, optional
        Called with the fraction done, in [0, 1].
    heldout_rmse : mapping, optional
        The calibration's held-out RMSE of ``t_air_c`` [K] and ``rh_pct`` [%] (confidence).
    batch : bool
        Stack variants as zone copies in one environment (indoor facilities); False runs one
        environment per variant (the reference the batched path is tested against).
    workers : int or None
        Processes the members are split over (each stacks both arms of its members; never more
        than the CPUs or the members); default 1 (this process). ``None``: :data:`AUTO_WORKERS`
        when the run is at least :data:`PARALLEL_MIN_ZONE_DAYS` zone-days, else 1. Processes are
        started with ``spawn`` (safe from a threaded server), which re-imports the caller's main
        module: a script calling this with ``workers != 1`` needs the ``if __name__ ==
        "__main__":`` guard.
    series_period_s : float or None
        Keep the nominal member's time series of both arms, every zone, as means over this
        period [s] (a multiple of the 60 s control period, at most a day): the result's
        :attr:`WhatIfResult.series` (:data:`SERIES_CLIMATE`, :data:`SERIES_POWER`). None: none.
    """
    from twin.spec import Facility, Recipe

    t0 = time.perf_counter()
    if not isinstance(facility, Facility):
        _fail(f"facility: expected a twin.spec.Facility, found {type(facility).__name__}")
    if not isinstance(proposed, Recipe):
        _fail(f"proposed: expected a twin.spec.Recipe, found {type(proposed).__name__}")
    if not isinstance(days, (int, float)) or not math.isfinite(days) or not 0.0 < days <= MAX_DAYS:
        _fail(f"days: expected within (0, {MAX_DAYS:g}], found {days}")
    if not isinstance(start_s, (int, float)) or not math.isfinite(start_s) or not 0 <= start_s < 4.1e9:
        _fail(f"start_s: expected seconds since the Unix epoch in [0, 4.1e9), found {start_s}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2**63:
        _fail(f"seed: expected an integer in [0, 2**63), found {seed!r}")
    cur = current_recipe(facility, proposed, current)
    if not isinstance(cur, Recipe):
        _fail(f"current: expected a twin.spec.Recipe, found {type(cur).__name__}")
    if proposed.crop != cur.crop:
        _fail(f"proposed.crop: expected {cur.crop!r} (the crop of current recipe {cur.id!r}), "
              f"found {proposed.crop!r}")
    following = [z.id for z in facility.zones if z.recipe == cur.id]
    if zones is None:
        zones = following
        if not zones:
            _fail(f"zones: no zone of {facility.id!r} follows recipe {cur.id!r}; name the zones")
    else:
        zones = list(zones)
        if not zones:
            _fail("zones: expected at least one zone id, found none")
        known = [z.id for z in facility.zones]
        for z in zones:
            if z not in known:
                _fail(f"zones: expected zone ids of {facility.id!r} (one of {known}), found {z!r}")
            if facility.zone(z).recipe != cur.id:
                _fail(f"zones: expected zones following the current recipe {cur.id!r} ({following}); "
                      f"zone {z!r} follows {facility.zone(z).recipe!r}")
    if series_period_s is not None:
        sp = series_period_s
        if isinstance(sp, bool) or not isinstance(sp, (int, float)) or not math.isfinite(sp) \
                or not CONTROL_PERIOD_S <= sp <= 86_400.0 or abs(sp / CONTROL_PERIOD_S - round(sp / CONTROL_PERIOD_S)) > 1e-9:
            _fail(f"series_period_s: expected a multiple of {CONTROL_PERIOD_S:g} s in [{CONTROL_PERIOD_S:g}, 86400] "
                  f"or None, found {sp!r}")
    members = _check_members(facility, params, ensemble)
    prop_fac = _proposed_facility(facility, cur, proposed, zones)
    arms = [facility, prop_fac]
    n_base = len(facility.zones)
    idx = np.array([[z.id for z in facility.zones].index(z) for z in zones], dtype=np.int64)
    greenhouse = any(z.kind == "greenhouse" for z in facility.zones)
    n_var = 2 * len(members)  # variant v: arm v % 2, member v // 2
    stacked = batch and not greenhouse and n_var > 1
    per_var: list[dict[str, float]] = [None] * n_var  # type: ignore[list-item]
    w_sha = None
    n_workers = _workers(workers, n_mem=len(members), zone_days=n_var * n_base * days)
    n_workers = n_workers if stacked else 1
    if stacked and n_workers > 1:
        # members split over processes, each stacking both arms of its members (the stacked
        # result is bit-identical to one environment per variant, so the split changes nothing)
        groups = [list(range(len(members)))[i::n_workers] for i in range(n_workers)]
        outs = _run_parallel(arms, facility, members, groups, n_base=n_base, start_s=start_s, days=days,
                             seed=int(seed), weather=weather, progress=progress, series_period_s=series_period_s)
        rec = outs[0]["series"]
        arm_series = _split_series(rec, (0, n_base), n_base) if rec is not None else None
        for grp, g in zip(groups, outs):
            if w_sha is None:
                w_sha = g["weather_sha256"]
            for j, m in enumerate(grp):
                for arm in (0, 1):
                    per_var[2 * m + arm] = _variant_metrics(g, (2 * j + arm) * n_base + idx)
        mode = {"mode": "stacked-zones", "environments": n_workers, "processes": n_workers,
                "zones_per_environment": max(len(g) for g in groups) * 2 * n_base}
    elif stacked:
        fac = _stack(arms, n_var)
        g = _run_group(fac, [members[v // 2] for v in range(n_var)], base=facility, n_base=n_base, start_s=start_s,
                       days=days, seed=int(seed), weather=weather, progress=progress, done_before=0.0,
                       share=1.0, series=(0, 2 * n_base, series_period_s) if series_period_s else None)
        w_sha = g["weather_sha256"]
        arm_series = _split_series(g["series"], (0, n_base), n_base) if series_period_s else None
        rec = g["series"]
        for v in range(n_var):
            per_var[v] = _variant_metrics(g, v * n_base + idx)
        mode = {"mode": "stacked-zones", "environments": 1, "processes": 1, "zones_per_environment": n_var * n_base}
    else:
        arm_series = [None, None] if series_period_s else None
        rec = None
        for v in range(n_var):
            g = _run_group(arms[v % 2], [members[v // 2]], base=facility, n_base=n_base, start_s=start_s, days=days,
                           seed=int(seed), weather=weather, progress=progress, done_before=v / n_var,
                           share=1.0 / n_var, series=(0, n_base, series_period_s) if series_period_s and v < 2 else None)
            if arm_series is not None and v < 2:
                rec = g["series"]
                arm_series[v] = _split_series(rec, (0,), n_base)[0]
            if w_sha is None:
                w_sha = g["weather_sha256"]
            elif g["weather_sha256"] != w_sha:  # a generated series must not differ between arms
                raise SpecError("weather: the arms saw different weather; expected one series")
            per_var[v] = _variant_metrics(g, idx)
        mode = {"mode": "per-variant", "environments": n_var, "zones_per_environment": n_base,
                "why": "greenhouse scene (zones laid out in space)" if greenhouse else "batch=False"}
    n_mem = len(members)
    per_member: dict[str, dict[str, list[float]]] = {}
    metrics: dict[str, dict] = {}
    diffs: dict[str, NDArray] = {}
    scales: dict[str, float] = {}
    for name, (unit, better, desc) in METRICS.items():
        c = np.array([per_var[2 * m][name] for m in range(n_mem)])
        p = np.array([per_var[2 * m + 1][name] for m in range(n_mem)])
        d = p - c
        diffs[name] = d
        both = np.abs(np.concatenate([c, p]))
        scales[name] = float(max(np.max(both[np.isfinite(both)], initial=0.0), 1e-9))
        per_member[name] = {"current": c.tolist(), "proposed": p.tolist()}
        entry = {"unit": unit, "better": better, "description": desc}
        for arm, arr in (("current", c), ("proposed", p), ("diff", d)):
            lo, hi = _band(arr)
            entry[arm] = {"value": float(arr[0]), "lo": lo, "hi": hi}
        metrics[name] = entry
    conf = confidence(diffs, scales, heldout_rmse=heldout_rmse)
    gr = guardrail_findings(proposed, cur)
    notes = [f"metrics over zones {list(zones)}; climate metrics after a "
             f"{min(WARMUP_H, 6.0 * days):g} h start transient",
             "yield_proxy_kg: gross CO2 assimilation x 30/44 g CH2O/g CO2, not harvested mass"]
    series = None
    if arm_series is not None:
        series = {"period_s": float(series_period_s), "t_s": rec["t_s"], "count": rec["count"],
                  "zones": [z.id for z in facility.zones],
                  "units": {**{n: u for n, _, u in SERIES_CLIMATE}, "power": "W"},
                  "arms": {"current": {"recipe": cur.id, **arm_series[0]},
                           "proposed": {"recipe": proposed.id, **arm_series[1]}}}
    return WhatIfResult(
        facility_id=facility.id, current_recipe=cur.id, proposed_recipe=proposed.id, zones=list(zones),
        start_s=float(start_s), days=float(days), seed=int(seed), members=n_mem, metrics=metrics,
        per_member=per_member, guardrails=gr, confidence=conf, weather_sha256=w_sha or "",
        batch=mode, wall_s=time.perf_counter() - t0, notes=notes, series=series)


def format_table(result: Mapping) -> str:
    """Plain-text KPI table of a :meth:`WhatIfResult.to_dict` result: current and proposed with
    their bands, the difference, then the guardrail findings and the confidence."""

    def num(x: Any) -> str:
        if x is None:
            return "-"
        return f"{x:.4g}" if abs(x) < 1e5 else f"{x:.0f}"

    def cell(e: Mapping, signed: bool = False) -> str:
        v = num(e["value"]) if not signed or e["value"] is None else f"{e['value']:+.4g}"
        if e["lo"] == e["hi"]:
            return v
        return f"{v} [{num(e['lo'])}, {num(e['hi'])}]"

    rows = [("metric", "unit", "current", "proposed", "proposed - current")]
    for name, m in result["metrics"].items():
        rows.append((name, m["unit"], cell(m["current"]), cell(m["proposed"]), cell(m["diff"], True)))
    w = [max(len(r[i]) for r in rows) for i in range(5)]
    lines = [f"{result['facility_id']}: {result['current_recipe']} (current) vs {result['proposed_recipe']} "
             f"(proposed), zones {', '.join(result['zones'])}; {result['days']:g} days from "
             f"{result['start_s']:.0f} s, seed {result['seed']}, {result['members']} member(s)"]
    for i, r in enumerate(rows):
        lines.append("  ".join(c.ljust(w[j]) if j < 2 else c.rjust(w[j]) for j, c in enumerate(r)))
        if i == 0:
            lines.append("  ".join("-" * x for x in w))
    g = result["guardrails"]
    lines.append("")
    lines.append(f"L3 guardrails: {'accepted' if g['accepted_l3'] else 'REJECTED: ' + g['reason']}")
    for f in g["findings"]:
        where = f"{f['stage']}." if f["stage"] else ""
        if f["exceeds"]:
            flag = f"EXCEEDS {f['limit']}"
        elif str(f["limit"]).startswith(("not bounded", "rule actions")):
            flag = f["limit"]
        else:
            flag = f"within {f['limit']}"
        show = (lambda v: f"{v:.6g}" if isinstance(v, float) else str(v))  # noqa: E731
        lines.append(f"  {where}{f['field']}: {show(f['current'])} -> {show(f['proposed'])} ({flag})")
    c = result["confidence"]
    lines.append(f"confidence {c['score']:.2f} (sign agreement "
                 + ", ".join(f"{k} {v:.2f}" for k, v in c["sign_agreement"].items())
                 + f"; calibration factor {c['calibration_factor']:.2f})")
    return "\n".join(lines)
