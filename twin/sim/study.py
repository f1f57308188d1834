"""The before/after study: baseline vs cascade (and other controllers) on the same facilities,
weather and seed.

For each facility (Nevada desert, Illinois continental, Florida humid-subtropical) and season
(summer: from 1 July; winter: from 1 January; 2025, ``days`` long) every controller
(``baseline``, ``cascade``, ``cascade-twin-cost``, plus any given to :func:`run_study`) runs on
:class:`twin.sim.FacilityEnv` with the same seed (same generated weather and forecast errors)
and the same relay-tuned gains. Energy, VPD σ, in-bounds and alarm figures come from
**fault-free** runs; recovery from separate **disturbed** runs (``recovery_days``, the
disturbances of :func:`default_disturbances`). The baseline also runs at several deadband
widths (:data:`BASELINE_SWEEP`): its energy / VPD-σ frontier, against which every other
controller is compared at equal control quality (:mod:`twin.sim.frontier`). A table in the
shape of the paper's Tables IV-VI is built from the runs, plus one line per mechanism of the
cascade (ablation runs, Nevada summer by default). The episodes run on a process pool.

Metric definitions (all computed from the recorded samples, one per control period):

* ``hvac_kwh`` - heating (electric + fuel) + cooling + dehumidifier + humidifier + fan
  energy, summed over zones [kWh]; lights and pumps are excluded (same for both controllers).
* ``energy_cost`` - that energy priced per control period: electricity at the tariff's price of
  the period, fuel-fired heating at the tariff's gas price [USD] (no demand charge).
* ``water_l`` - irrigation + humidifier water - recovered condensate, summed over zones [L].
* ``vpd_sigma_kpa`` - standard deviation of VPD_air - VPD_target over all zones and samples,
  after the first ``warmup_h`` hours [kPa].
* ``recovery_min`` - for each injected disturbance: minutes from its end until
  |VPD - target| of its zone enters the band ``band_kpa`` (0.15 kPa) and stays in it for
  ``hold_min`` (15 min); 0 if the zone never left the band; the mean over the disturbances;
  a disturbance not recovered within 6 h counts 360 min (censored).
* ``alarms_per_zone_month`` - ``alarms_per_month`` divided by the number of zones.
* ``alarms_per_month`` - alarm episodes per 30 days summed over zones: an episode starts when
  a zone's air T leaves its recipe bounds, its RH leaves its bounds, or |VPD - target| exceeds
  0.3 kPa, continuously for 10 min (the usual alarm delay of climate computers), and ends when
  the condition clears; plus failsafe (sensor-loss) alarms.
* ``conflict_min`` - zone-minutes of conflicting actuation, summed over zones: heating while
  dehumidifying, heating while cooling, or humidifying while dehumidifying (each output
  > 1 %).
* ``on_peak_hvac_kwh`` - the HVAC energy in periods priced >= 1.5 x the run's lowest price.

Disturbances (:func:`default_disturbances`, recovery runs only): a door-open (10 ACH of
outdoor air for 30 min) in the first zone on day 3 at 14:00 UTC+offset, and a trip of the cooling equipment of the
second zone (60 min) on day 5; both well away from the start transient.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from twin.control.policies import BaselinePolicy, CascadePolicy
from twin.control.precool import PreCooling
from twin.control.relay import LoopGains, tune_loops
from twin.errors import DomainError
from twin.physics.layout import A_COOL, A_DEHUM, A_HEAT, A_HUM

__all__ = [
    "FACILITIES",
    "EpisodeResult",
    "RunMetrics",
    "alarm_episodes",
    "default_disturbances",
    "format_table",
    "recovery_minutes",
    "run_episode",
    "run_study",
    "summaries",
    "to_json",
]

Array = NDArray[np.float64]
Controller = Literal["baseline", "cascade", "cascade-twin-cost"]
#: Controllers :func:`run_episode` builds itself (others come with a ``policy_factory``).
CONTROLLERS: tuple[str, ...] = ("baseline", "cascade", "cascade-twin-cost")
#: Facilities of the study (file stems in ``datasets/facilities``), by role.
FACILITIES: dict[str, str] = {
    "nevada": "nevada-desert-40k",
    "illinois": "illinois-continental-120k",
    "florida": "florida-subtropical",
}
SEASON_START = {"summer": datetime(2025, 7, 1, tzinfo=timezone.utc),
                "winter": datetime(2025, 1, 1, tzinfo=timezone.utc)}
_DATA = Path(__file__).resolve().parents[2] / "datasets" / "facilities"


@dataclass
class RunMetrics:
    """One row of the study table (definitions in the module docstring)."""

    facility: str
    season: str
    controller: str
    hvac_kwh: float
    energy_cost: float
    water_l: float
    vpd_sigma_kpa: float
    recovery_min: float
    alarms_per_month: float
    conflict_min: float
    on_peak_hvac_kwh: float = 0.0
    heating_kwh: float = 0.0
    cooling_kwh: float = 0.0
    dehum_kwh: float = 0.0
    fans_kwh: float = 0.0
    in_bounds_pct: float = 0.0
    wall_s: float = 0.0
    variant: str = ""
    alarms_per_zone_month: float = 0.0
    n_zones: int = 0
    days: float = 0.0
    disturbances: int = 0
    db_t_k: float | None = None
    db_rh_pct: float | None = None
    #: Recipe stages where the controller's deadband was narrowed to keep its band inside the
    #: bounds (:func:`twin.control.bands.recipe_band_notes`), one message each.
    band_notes: list = field(default_factory=list)
    #: Outer-layer solves and the step of the predictive model [s] of a controller that has them
    #: (the MPC: ``n_solves``, ``model.dt_s``); None for the others.
    solves: int | None = None
    model_dt_s: float | None = None


@dataclass
class EpisodeResult:
    """Metrics plus the arrays they came from (per control period, per zone)."""

    metrics: RunMetrics
    time_s: Array
    vpd_kpa: Array
    vpd_target_kpa: Array
    hvac_kwh_step: Array
    price: Array
    actions: Array
    extra: dict = field(default_factory=dict)


def default_disturbances(zone_ids: Sequence[str], *, days: float) -> list:
    """Door-open in the first zone (day 3, 30 min, 10 ACH), cooling trip in the second (day 5,
    60 min); only those that fit in ``days``."""
    from twin.sim.env import Disturbance

    out = []
    z0 = zone_ids[0]
    z1 = zone_ids[1] if len(zone_ids) > 1 else zone_ids[0]
    if days > 2.7:
        out.append(Disturbance(kind="door_open", zone=z0, start_s=2 * 86400 + 14 * 3600.0,
                               duration_s=1800.0, magnitude=10.0))
    if days > 4.7:
        out.append(Disturbance(kind="equipment_trip", zone=z1, start_s=4 * 86400 + 20 * 3600.0,
                               duration_s=3600.0, magnitude=1.0, channel="cool_frac"))
    return out


def recovery_minutes(
    err_kpa: Array, *, t_rel_s: Array, end_s: float, band_kpa: float = 0.15,
    hold_min: float = 15.0, max_min: float = 360.0,
) -> float:
    """Minutes from ``end_s`` until |err| is within ``band_kpa`` for ``hold_min`` minutes.

    Parameters
    ----------
    err_kpa : ndarray
        VPD - target of the disturbed zone at the sample times [kPa].
    t_rel_s : ndarray
        Sample times relative to the run start [s], increasing, evenly spaced.
    end_s : float
        End of the disturbance [s].

    Returns
    -------
    float
        0 if the zone stays in the band from ``end_s`` on (it never needed to recover),
        ``max_min`` if it does not recover within ``max_min`` minutes.
    """
    dt = float(t_rel_s[1] - t_rel_s[0])
    i0 = int(np.searchsorted(t_rel_s, end_s))
    i1 = min(len(err_kpa), i0 + int(math.ceil(max_min * 60.0 / dt)) + 1)
    ok = np.abs(err_kpa[i0:i1]) <= band_kpa
    need = max(1, int(math.ceil(hold_min * 60.0 / dt)))
    run = 0
    for k, v in enumerate(ok):
        run = run + 1 if v else 0
        if run >= need:
            start = k - need + 1
            return 0.0 if start == 0 else max(0.0, (float(t_rel_s[i0 + start]) - end_s) / 60.0)
    return float(max_min)


def alarm_episodes(bad: NDArray[np.bool_], *, delay_steps: int) -> int:
    """Number of episodes where ``bad`` (samples x zones) holds ``delay_steps`` samples in a row."""
    count = 0
    b = np.asarray(bad, dtype=bool)
    for z in range(b.shape[1]):
        run = 0
        fired = False
        for v in b[:, z]:
            if v:
                run += 1
                if run >= delay_steps and not fired:
                    count += 1
                    fired = True
            else:
                run = 0
                fired = False
    return count


def _load(name: str):
    from twin.spec import load_facility

    return load_facility(_DATA / f"{FACILITIES.get(name, name)}.toml")


def run_episode(
    facility,
    *,
    controller: Controller,
    gains: LoopGains,
    start: datetime,
    days: float,
    seed: int = 0,
    control_period_s: float = 60.0,
    disturbances: Sequence | None = None,
    season: str = "",
    facility_label: str = "",
    variant: str = "",
    vpd_float: bool = True,
    economiser: Literal["differential", "dry_bulb"] = "differential",
    precool: bool = False,
    nn_tuning: bool = False,
    warmup_h: float = 6.0,
    policy_factory: Callable[[Any], Any] | None = None,
    deadbands: tuple[float, float] | None = None,
) -> EpisodeResult:
    """Run one controller on one facility episode and compute its metrics.

    ``vpd_float``, ``economiser``, ``precool`` and ``nn_tuning`` configure the cascade (see
    :class:`twin.control.policies.CascadePolicy`); they are ignored for the baseline.
    ``policy_factory(env)``, when given, builds the policy instead (any other controller, e.g.
    the MPC); ``controller`` is then only the row's label. The policy must have ``act(obs)``,
    ``targets`` (a :class:`twin.control.recipe_runtime.ZoneTargets`), ``eq`` and ``failsafe``.
    ``"cascade-twin-cost"`` is the cascade with ``cost_model="twin"``
    (:mod:`twin.control.twin_cost`). ``deadbands = (db_t_k, db_rh_pct)`` sets the baseline's
    half-widths (the frontier sweep; default the class's 1.5 K and 3 %RH).
    """
    from twin.sim.env import FacilityEnv

    if policy_factory is None and controller not in CONTROLLERS:
        raise DomainError(f"controller: expected one of {list(CONTROLLERS)}, found {controller!r}")
    t0 = time.perf_counter()
    ids = [z.id for z in facility.zones]
    dist = default_disturbances(ids, days=days) if disturbances is None else list(disturbances)
    env = FacilityEnv(facility, start_utc=start, days=days, seed=seed,
                      control_period_s=control_period_s, disturbances=dist)
    obs, _ = env.reset(seed=seed)
    if policy_factory is not None:
        pol = policy_factory(env)
    elif controller == "baseline":
        pol = BaselinePolicy(facility, gains=gains, zone_ids=env.zone_ids,
                             control_period_s=control_period_s, deadbands=deadbands)
    else:
        pc = PreCooling(facility.tariff, time_zone=facility.location.time_zone) if precool else None
        pol = CascadePolicy(facility, gains=gains, zone_ids=env.zone_ids,
                            control_period_s=control_period_s, vpd_float=vpd_float,
                            economiser=economiser, precool=pc, forecast=env.forecast,
                            nn_tuning=nn_tuning,
                            outer_period_s=max(900.0, 3.0 * control_period_s),
                            cost_model="twin" if controller == "cascade-twin-cost" else "paper")
    nc, nz = env.n_control, env.n_zones
    tgt = np.empty((nc, nz))
    bounds = np.empty((nc, 4, nz))
    price = np.empty(nc)
    for k in range(nc):
        a = pol.act(obs)
        tg = pol.targets
        assert tg is not None
        tgt[k] = tg.vpd_kpa
        bounds[k, 0], bounds[k, 1] = tg.t_min_c, tg.t_max_c
        bounds[k, 2], bounds[k, 3] = tg.rh_min_pct, tg.rh_max_pct
        price[k] = obs["price_usd_kwh"]
        env.vpd_target_kpa = tg.vpd_kpa
        obs, _, _, _, _ = env.step(a)
    res = env.results()
    wall = time.perf_counter() - t0
    # per-step energies [kWh] (cumulative outputs, one sample per control period)
    def d(name: str) -> Array:
        c = res[name]
        return np.diff(np.vstack([np.zeros((1, nz)), c]), axis=0)

    e_heat, e_cool, e_dh, e_hum, e_fan = (d(n) for n in ("e_heating_kwh", "e_cooling_kwh",
                                                           "e_dehum_kwh", "e_humidifier_kwh",
                                                           "e_fans_kwh"))
    el = e_cool + e_dh + e_hum + e_fan
    fuel = pol.eq.heat_fuel[None, :]
    p = price[:, None]
    cost = float(np.sum(el * p) + np.sum(np.where(fuel, e_heat * facility.tariff.gas_usd_kwh,
                                                  e_heat * p)))
    hvac_step = el + e_heat
    on_peak = price >= 1.5 * price.min()
    t_rel = res["time_s"] - env.start_s
    warm = t_rel > warmup_h * 3600.0
    vpd = res["vpd_air_kpa"]
    err = vpd - tgt
    sigma = float(np.std(err[warm]))
    # recovery
    rec = []
    for dd in dist:
        z = env.zone_ids.index(dd.zone)
        rec.append(recovery_minutes(err[:, z], t_rel_s=t_rel, end_s=dd.start_s + dd.duration_s))
    recovery = float(np.mean(rec)) if rec else math.nan
    T, RH = res["t_air_c"], res["rh_pct"]
    out_t = (T < bounds[:, 0]) | (T > bounds[:, 1])
    out_rh = (RH < bounds[:, 2]) | (RH > bounds[:, 3])
    bad = (out_t | out_rh | (np.abs(err) > 0.3)) & warm[:, None]
    delay = max(1, int(round(600.0 / control_period_s)))
    alarms = alarm_episodes(bad, delay_steps=delay) + int(pol.failsafe.alarms.sum())
    A = res["actions"]
    on = A > 0.01
    conflict = ((on[..., A_HEAT] & on[..., A_DEHUM]) | (on[..., A_HEAT] & on[..., A_COOL])
                | (on[..., A_HUM] & on[..., A_DEHUM]))
    conflict_min = float(conflict.sum() * control_period_s / 60.0)
    in_bounds = float(np.mean(~(out_t | out_rh)[warm]) * 100.0)
    m = RunMetrics(
        facility=facility_label or facility.id, season=season, controller=controller,
        hvac_kwh=float(hvac_step.sum()), energy_cost=cost,
        water_l=float(res["water_use_l"][-1].sum()), vpd_sigma_kpa=sigma,
        recovery_min=recovery, alarms_per_month=alarms * 30.0 / days,
        conflict_min=conflict_min, on_peak_hvac_kwh=float(hvac_step[on_peak].sum()),
        heating_kwh=float(e_heat.sum()), cooling_kwh=float(e_cool.sum()),
        dehum_kwh=float(e_dh.sum()), fans_kwh=float(e_fan.sum()), in_bounds_pct=in_bounds,
        wall_s=wall, variant=variant, alarms_per_zone_month=alarms * 30.0 / days / nz,
        n_zones=nz, days=float(days), disturbances=len(dist),
        db_t_k=float(getattr(pol, "db_t_k", math.nan)) if controller == "baseline" else None,
        db_rh_pct=float(getattr(pol, "db_rh_pct", math.nan)) if controller == "baseline" else None,
        band_notes=list(getattr(pol, "band_notes", [])),
        solves=getattr(pol, "n_solves", None),
        model_dt_s=getattr(getattr(pol, "model", None), "dt_s", None),
    )
    return EpisodeResult(metrics=m, time_s=res["time_s"], vpd_kpa=vpd, vpd_target_kpa=tgt,
                         hvac_kwh_step=hvac_step, price=price, actions=A,
                         extra={"t_air_c": T, "rh_pct": RH, "bounds": bounds,
                                "recoveries_min": rec})


#: Ablation variants of the cascade: each replaces one mechanism by the baseline's version.
ABLATIONS: dict[str, dict] = {
    "VPD float": {"vpd_float": False},
    "economiser": {"economiser": "dry_bulb"},
    "pre-cooling": {"precool": False},
    "NN tuning": {"nn_tuning": False},
}
#: Baseline deadband half-widths (T [K], RH [%RH]) of the frontier sweep; the second is the
#: baseline's default (:class:`twin.control.policies.BaselinePolicy`), whose run is the
#: baseline row. Narrower bands hold VPD tighter and cost more; wider ones the opposite. Where a
#: recipe stage cannot hold a band inside its bounds (setpoint ± (deadband + on/off swing),
#: :mod:`twin.control.bands`) the zone's deadband is narrowed there and the row's
#: ``band_notes`` says so: the two widest pairs are 2.5 K at most in the 7 K flower bands,
#: 2 K in the 6 K vegetative and 1.5 K in the 5 K clone bands.
BASELINE_SWEEP: tuple[tuple[float, float], ...] = ((0.5, 1.0), (1.5, 3.0), (2.5, 5.0),
                                                   (4.0, 8.0))
DEFAULT_DEADBANDS = (1.5, 3.0)


# ----------------------------------------------------------------------------- task runner
_FAC_CACHE: dict[str, Any] = {}


def _facility(fname: str):
    if fname not in _FAC_CACHE:
        _FAC_CACHE[fname] = _load(fname)
    return _FAC_CACHE[fname]


def _tune_task(args: tuple[str, float]):
    fname, control_period_s = args
    return fname, tune_loops(_facility(fname), control_period_s=control_period_s)


def _run_task(task: dict) -> dict:
    """One episode of the study (a picklable description in, the row dict out); the unit of
    work of the process pool."""
    fac = _facility(task["facility"])
    kw = dict(task["kwargs"])
    factory = task.get("factory")
    if factory is not None:
        kw["policy_factory"] = (lambda env, f=factory, fa=fac, g=task["gains"],
                                cp=task["control_period_s"]: f(env, facility=fa, gains=g,
                                                                control_period_s=cp))
    r = run_episode(fac, controller=task["controller"], gains=task["gains"],
                    start=SEASON_START[task["season"]], days=task["days"], seed=task["seed"],
                    control_period_s=task["control_period_s"], season=task["season"],
                    facility_label=task["facility"], **kw)
    out = asdict(r.metrics)
    out["role"] = task["role"]
    return out


def _map(tasks: list, fn, *, pool) -> list:
    """``[fn(t) for t in tasks]``, on the process pool ``pool`` when given (longest tasks
    submitted first; results in task order)."""
    if pool is None or len(tasks) <= 1:
        return [fn(t) for t in tasks]
    order = sorted(range(len(tasks)), key=lambda i: -_task_weight(tasks[i]))
    futs = [(pool.submit(fn, tasks[i]), i) for i in order]
    out: list = [None] * len(tasks)
    for f, i in futs:
        out[i] = f.result()
    return out


def _pool(workers: int):
    """A spawn-started process pool of ``workers`` (None for 1: run in this process). Numba
    kernels load from their on-disk cache in each worker."""
    if workers <= 1:
        return contextlib.nullcontext(None)
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))


def _task_weight(t) -> float:
    if isinstance(t, tuple):
        return 1e9  # tuning first
    return float(t["days"]) * len(_facility(t["facility"]).zones)


def _case_controllers(extra: Mapping[str, Callable] | None) -> list[tuple[str, Callable | None]]:
    return [("cascade", None), ("cascade-twin-cost", None), *((k, v) for k, v in
                                                               (extra or {}).items())]


def _study_tasks(tuned, *, facilities, seasons, days, seed, control_period_s, ablation,
                 ablation_days, recovery_days, sweep, ctrls) -> list[dict]:
    """Every episode of the study as a picklable task description (see :func:`run_study`)."""
    precool_kw = {"precool": True}
    tasks: list[dict] = []

    def add(role, fname, season, controller, d, kwargs, factory=None):
        tasks.append({"role": role, "facility": fname, "season": season, "controller": controller,
                      "days": d, "seed": seed, "control_period_s": control_period_s,
                      "gains": tuned[fname], "kwargs": kwargs, "factory": factory})

    for fname in facilities:
        for season in seasons:
            for db in sweep:
                add("sweep", fname, season, "baseline", days,
                    {"disturbances": [], "deadbands": tuple(db),
                     "variant": f"db ±{db[0]:g} K/±{db[1]:g} %RH"})
            for name, fac_fn in ctrls:
                kw = {"disturbances": []} | ({} if fac_fn else precool_kw)
                add("main", fname, season, name, days, kw, fac_fn)
            rd = min(recovery_days, days)
            for name, fac_fn in [("baseline", None), *ctrls]:
                kw = {} if fac_fn or name == "baseline" else dict(precool_kw)
                add("recovery", fname, season, name, rd, kw, fac_fn)
            if ablation is not None and (fname, season) == tuple(ablation):
                ad = days if ablation_days is None else ablation_days
                add("ablation-base", fname, season, "baseline", ad, {"disturbances": []})
                add("ablation-cascade", fname, season, "cascade", ad,
                    {"disturbances": [], **precool_kw})
                full = {"vpd_float": True, "economiser": "differential", "precool": True,
                        "nn_tuning": False}
                for mech, change in ABLATIONS.items():
                    cfg = dict(full)
                    if mech == "NN tuning":
                        cfg["nn_tuning"] = True  # the variant adds the tuner
                    else:
                        cfg.update(change)
                    add("ablation", fname, season, "cascade", ad,
                        {"disturbances": [], "variant": mech, **cfg})
    return tasks


def run_study(
    *,
    facilities: Sequence[str] = ("nevada", "illinois", "florida"),
    seasons: Sequence[str] = ("summer", "winter"),
    days: float = 30.0,
    seed: int = 0,
    control_period_s: float = 120.0,
    ablation: tuple[str, str] | None = ("nevada", "summer"),
    ablation_days: float | None = None,
    recovery_days: float = 7.0,
    sweep: Sequence[tuple[float, float]] = BASELINE_SWEEP,
    workers: int = 2,
    extra_controllers: Mapping[str, Callable] | None = None,
) -> dict:
    """Run the whole study; returns ``{"wall_s", "rows", "frontier", "recovery", "cases",
    "ablation", "settings", "tuning", ...summaries}`` (fields in docs/control.md).

    Energy, VPD σ, in-bounds and alarm figures come from **fault-free** runs of ``days``
    (no injected disturbance). Recovery comes from separate disturbed runs of
    ``recovery_days`` (door-open on day 3, cooling trip on day 5,
    :func:`default_disturbances`) of every controller; their recovery time is copied into the
    main rows (``recovery_min``) and their whole rows are in ``recovery``.

    The baseline is run at every deadband pair of ``sweep`` (the default pair's run is the
    baseline row); each case's Pareto frontier of (VPD σ, HVAC kWh) gives every other
    controller ``saving_at_equal_vpd_sigma_pct`` and ``vpd_sigma_reduction_at_equal_energy_pct``
    (:mod:`twin.sim.frontier`; None outside the frontier).

    The cascade of the main rows has every mechanism on: VPD float (decomposition),
    differential economiser, pre-cooling, and no NN tuning (the tuner is an ablation line of its
    own: cascade + NN tuning vs cascade); ``cascade-twin-cost`` is the same with the
    decomposition priced by :mod:`twin.control.twin_cost`. Each ablation line (fault-free,
    ``ablation_days``) is the cascade with one mechanism replaced by the baseline's version, and
    its share is (cascade - variant) / baseline HVAC energy (negative = the mechanism saves).

    ``extra_controllers`` maps a row label (e.g. ``"mpc"``) to a factory
    ``f(env, *, facility, gains, control_period_s) -> policy`` (picklable, i.e. a module-level
    function, when ``workers > 1``); its rows get the same per-case fields, and its episodes run
    after the others, timed on their own: ``<label>_wall_s`` (e.g. ``mpc_wall_s``), not counted in
    ``wall_s``. ``workers``
    processes (spawn) run the episodes; a script calling this with ``workers > 1`` needs the
    usual ``if __name__ == "__main__":`` guard (the CLI and pytest have it).
    """
    t0 = time.perf_counter()
    if DEFAULT_DEADBANDS not in [tuple(x) for x in sweep]:
        sweep = (DEFAULT_DEADBANDS, *sweep)
    ctrls = _case_controllers(extra_controllers)
    with _pool(workers) as pool:
        tuned = dict(_map([(f, control_period_s) for f in facilities], _tune_task, pool=pool))
        tasks = _study_tasks(tuned, facilities=facilities, seasons=seasons, days=days, seed=seed,
                             control_period_s=control_period_s, ablation=ablation,
                             ablation_days=ablation_days, recovery_days=recovery_days,
                             sweep=sweep, ctrls=ctrls)
        extra = set(extra_controllers or ())
        results = _map([t for t in tasks if t["controller"] not in extra], _run_task, pool=pool)
        t_runs = time.perf_counter() - t0
        extra_wall: dict[str, float] = {}
        for name in extra_controllers or ():  # each timed on its own (e.g. mpc_wall_s)
            t1 = time.perf_counter()
            results += _map([t for t in tasks if t["controller"] == name], _run_task, pool=pool)
            extra_wall[name] = time.perf_counter() - t1
    tuning: dict[str, dict] = {}
    for fname in facilities:
        tuning[fname] = {k: int(v.sum()) for k, v in tuned[fname].tuned.items()}
        tuning[fname]["zones"] = len(_facility(fname).zones)

    from twin.sim.frontier import compare_to_frontier, pareto_frontier

    rows: list[dict] = []
    sweep_rows: list[dict] = []
    rec_rows: list[dict] = []
    ablation_rows: list[dict] = []
    cases: list[dict] = []
    by = {}
    for r in results:
        by.setdefault((r["facility"], r["season"], r["role"]), []).append(r)
    for fname in facilities:
        for season in seasons:
            sw = by.get((fname, season, "sweep"), [])
            sweep_rows.extend(sw)
            base = next(r for r in sw if (r["db_t_k"], r["db_rh_pct"]) == DEFAULT_DEADBANDS)
            rec = {r["controller"]: r for r in by.get((fname, season, "recovery"), [])}
            fr = pareto_frontier((r["vpd_sigma_kpa"], r["hvac_kwh"]) for r in sw)
            case = {"facility": fname, "season": season,
                    "frontier": [{"vpd_sigma_kpa": s_, "hvac_kwh": e_} for s_, e_ in fr],
                    "sweep": [{"db_t_k": r["db_t_k"], "db_rh_pct": r["db_rh_pct"],
                               "vpd_sigma_kpa": r["vpd_sigma_kpa"], "hvac_kwh": r["hvac_kwh"]}
                              for r in sw],
                    "controllers": {}}
            main = [dict(base)] + [dict(r) for r in by.get((fname, season, "main"), [])]
            for r in main:
                rr = rec.get(r["controller"])
                r["recovery_min"] = rr["recovery_min"] if rr is not None else math.nan
                r["recovery_days"] = rr["days"] if rr is not None else None
                if r["controller"] == "baseline":
                    r.update({"saving_at_equal_vpd_sigma_pct": None,
                              "vpd_sigma_reduction_at_equal_energy_pct": None,
                              "frontier_note": ""})
                else:
                    cmp_ = compare_to_frontier(r, fr)
                    r.update(cmp_)
                    case["controllers"][r["controller"]] = cmp_
                r.pop("role", None)
                rows.append(r)
            rec_rows.extend(rec.values())
            cases.append(case)
            ab = by.get((fname, season, "ablation"), [])
            if ab:
                b = by[(fname, season, "ablation-base")][0]
                c = by[(fname, season, "ablation-cascade")][0]
                for v in ab:
                    mech = v["variant"]
                    if mech == "NN tuning":
                        share = (v["hvac_kwh"] - c["hvac_kwh"]) / b["hvac_kwh"] * 100.0
                        dcost = v["energy_cost"] - c["energy_cost"]
                        dsig = v["vpd_sigma_kpa"] - c["vpd_sigma_kpa"]
                    else:
                        share = (c["hvac_kwh"] - v["hvac_kwh"]) / b["hvac_kwh"] * 100.0
                        dcost = c["energy_cost"] - v["energy_cost"]
                        dsig = c["vpd_sigma_kpa"] - v["vpd_sigma_kpa"]
                    ablation_rows.append({
                        "mechanism": mech, "facility": fname, "season": season,
                        "days": v["days"], "hvac_share_pct": share, "cost_change_usd": dcost,
                        "vpd_sigma_change_kpa": dsig,
                        "on_peak_kwh_variant": v["on_peak_hvac_kwh"],
                        "on_peak_kwh_cascade": c["on_peak_hvac_kwh"],
                        "variant_hvac_kwh": v["hvac_kwh"], "wall_s": v["wall_s"],
                    })
    out = {"wall_s": time.perf_counter() - t0 - sum(extra_wall.values()), "runs_wall_s": t_runs,
           **{f"{k.replace('-', '_')}_wall_s": v for k, v in extra_wall.items()}, "rows": rows,
           "frontier": sweep_rows, "recovery": rec_rows, "cases": cases,
           "ablation": ablation_rows,
           "settings": {"days": days, "recovery_days": min(recovery_days, days), "seed": seed,
                        "control_period_s": control_period_s, "workers": workers,
                        "episodes": len(tasks), "fault_free_energy_rows": True,
                        "baseline_sweep_deadbands": [list(x) for x in sweep],
                        "facilities": {f: FACILITIES.get(f, f) for f in facilities},
                        "seasons": {s: SEASON_START[s].date().isoformat() for s in seasons}},
           "tuning": tuning}
    out.update(summaries(rows, controllers=[c for c, _ in ctrls]))
    return out


def _mean(xs) -> float | None:
    v = [x for x in xs if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else None


def summaries(rows: Sequence[Mapping], *, controllers: Sequence[str] = ()) -> dict:
    """Top-level figures of the study over its (fault-free) main rows.

    ``<c>_mean_saving_at_equal_vpd_sigma_pct`` and
    ``<c>_mean_vpd_sigma_reduction_at_equal_energy_pct`` for every non-baseline controller
    ``c`` (name with ``-`` as ``_``): the mean over the cases where the figure is defined
    (inside the frontier), with ``<c>_cases_inside_frontier`` counting them; None when no case
    is; ``mpc_*`` always present (None without MPC rows). ``min_in_bounds_pct`` and
    ``max_alarms_per_zone_month`` over every main row (all controllers), and per controller in
    ``by_controller``.
    """
    names = list(dict.fromkeys([*controllers, *(r["controller"] for r in rows)]))
    names = [n for n in names if n != "baseline"]
    if "mpc" not in names:
        names.append("mpc")
    out: dict = {}
    for n in names:
        rs = [r for r in rows if r["controller"] == n]
        k = n.replace("-", "_")
        sv = [r.get("saving_at_equal_vpd_sigma_pct") for r in rs]
        red = [r.get("vpd_sigma_reduction_at_equal_energy_pct") for r in rs]
        out[f"{k}_mean_saving_at_equal_vpd_sigma_pct"] = _mean(sv)
        out[f"{k}_mean_vpd_sigma_reduction_at_equal_energy_pct"] = _mean(red)
        out[f"{k}_cases_inside_frontier"] = {
            "saving": sum(x is not None for x in sv), "sigma_reduction":
                sum(x is not None for x in red), "cases": len(rs)}
    out["min_in_bounds_pct"] = min((r["in_bounds_pct"] for r in rows), default=None)
    out["max_alarms_per_zone_month"] = max((r["alarms_per_zone_month"] for r in rows),
                                           default=None)
    out["by_controller"] = {
        c: {"min_in_bounds_pct": min(r["in_bounds_pct"] for r in rows if r["controller"] == c),
            "max_alarms_per_zone_month": max(r["alarms_per_zone_month"] for r in rows
                                             if r["controller"] == c)}
        for c in dict.fromkeys(r["controller"] for r in rows)}
    return out


def _f(x, fmt: str, width: int) -> str:
    return f"{'—':>{width}}" if x is None or (isinstance(x, float) and not math.isfinite(x)) \
        else f"{format(x, fmt):>{width}}"


def format_table(result: dict) -> str:
    """Plain-text table in the shape of the paper's Tables IV-VI (fault-free runs; recovery from
    the disturbed runs), the equal-quality figures (— = outside the baseline frontier), the
    frontier points and the ablation lines."""
    rows = result["rows"]
    lines = []
    hdr = (f"{'facility':<9} {'season':<7} {'controller':<17} {'HVAC kWh':>10} {'HVAC %':>7} "
           f"{'cost USD':>9} {'VPD σ':>6} {'in bd %':>7} {'alarm/z·mo':>10} {'recov min':>9} "
           f"{'conflict':>8} {'save@σ %':>8} {'σ↓@E %':>7}")
    lines.append(hdr)
    lines.append("-" * len(hdr))
    base = {(r["facility"], r["season"]): r for r in rows if r["controller"] == "baseline"}
    for r in rows:
        b = base.get((r["facility"], r["season"]))
        pct = "" if b is None or r["controller"] == "baseline" else \
            f"{(r['hvac_kwh'] - b['hvac_kwh']) / b['hvac_kwh'] * 100:+.1f}"
        lines.append(
            f"{r['facility']:<9} {r['season']:<7} {r['controller']:<17} {r['hvac_kwh']:>10.0f} "
            f"{pct:>7} {r['energy_cost']:>9.0f} {r['vpd_sigma_kpa']:>6.3f} "
            f"{r['in_bounds_pct']:>7.1f} {r['alarms_per_zone_month']:>10.1f} "
            f"{_f(r.get('recovery_min'), '.1f', 9)} {r['conflict_min']:>8.0f} "
            f"{_f(r.get('saving_at_equal_vpd_sigma_pct'), '+.1f', 8)} "
            f"{_f(r.get('vpd_sigma_reduction_at_equal_energy_pct'), '+.1f', 7)}"
        )
    if result.get("cases"):
        lines.append("")
        lines.append("baseline frontier (deadband ±K/±%RH: VPD σ kPa, HVAC kWh):")
        for c in result["cases"]:
            pts = ", ".join(f"{p['db_t_k']:g}/{p['db_rh_pct']:g}: {p['vpd_sigma_kpa']:.3f}, "
                            f"{p['hvac_kwh']:.0f}" for p in c["sweep"])
            lines.append(f"  {c['facility']}/{c['season']}: {pts}")
    summ = [(k, v) for k, v in result.items() if k.endswith("_pct") or k.endswith("_month")]
    if summ:
        lines.append("")
        lines.extend(f"{k} = {'null' if v is None else f'{v:.2f}'}" for k, v in summ)
    if result.get("ablation"):
        lines.append("")
        lines.append("mechanism share of the HVAC-energy change (% of baseline HVAC energy; "
                     "negative saves), cost change [USD], VPD σ change [kPa]:")
        for a in result["ablation"]:
            lines.append(
                f"  {a['mechanism']:<12} {a['facility']}/{a['season']} ({a['days']:g} d): "
                f"{a['hvac_share_pct']:+.2f} %, {a['cost_change_usd']:+.0f} USD, "
                f"{a['vpd_sigma_change_kpa']:+.4f} kPa")
    lines.append(f"wall {result['wall_s']:.1f} s" + "".join(
        f", {k} {v:.1f} s" for k, v in result.items()
        if k.endswith("_wall_s") and k not in ("runs_wall_s",) and isinstance(v, float)))
    return "\n".join(lines)


def _clean(x):
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    return x


def to_json(result: dict) -> str:
    """``--json`` form: ``wall_s`` and ``rows`` (plus ``ablation``, ``settings``, ``tuning``);
    non-finite numbers become ``null`` (strict JSON)."""
    return json.dumps(_clean(result), allow_nan=False)
