"""Training data of the zone-response model: 5-minute series per zone, simulated with the twin.

Source
------
Each facility of a fleet file is run with its twin, controller and seeded faults by
:func:`twin.fleetgen.generate.simulate_facility` (the same run that ``canopy fleet generate``
turns into telemetry), and the run's **true** values are resampled onto a 5-minute grid that
starts at the facility's telemetry start. Telemetry files are not read: reading and resampling
a day of 1 Hz MCAP per facility costs more than simulating it again, and the run also gives the
controller's actions, which the files do not carry (docs/fleet.md, "Shared models and
transfer").

Per zone and step ``k`` (time ``t_k = start + k * STEP_S``) the features are

=====================  =========================================================================
state (3)              air temperature [°C], RH [%], CO2 [ppm] at ``t_k``
weather (3)            outdoor temperature [°C], RH [%], global horizontal irradiance [W/m²] of
                       the run's own weather (:meth:`twin.weather.WeatherSeries.at`) at mid-step
actions (10)           the controller's commands, mean over ``[t_k, t_k+1)``
                       (:data:`twin.physics.ACTION_NAMES`: heating, cooling, dehumidifier,
                       humidifier, CO2, lights, vents, screen, fans, irrigation) [-]
power (7)              electric (and boiler fuel) power by class over ``[t_k-1, t_k)`` per m² of
                       floor [W/m²], from the twin's cumulative energy meters ``e_*_kwh``
setpoints (7)          recipe targets at ``t_k`` (:class:`twin.control.recipe_runtime.RecipeRuntime`):
                       temperature band mid [°C], RH band mid [%], CO2 setpoint [ppm] (0 when
                       off), CO2 enrichment on [0/1], light fraction [-], day [0/1], VPD target [kPa]
time of day (2)        sin and cos of the local hour
=====================  =========================================================================

and the targets are the next-step change of the state (Δ air T [K], Δ RH [%], Δ CO2 [ppm]
from ``t_k`` to ``t_k+1``) and the zone's power over ``[t_k, t_k+1)`` [W/m²] (all classes).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from twin.errors import SpecError

__all__ = ["STEP_S", "FEATURE_NAMES", "TARGET_NAMES", "FacilitySeries", "facility_series", "fleet_series",
           "persistence", "DATA_VERSION"]

STEP_S = 300
"""Model step [s]: 5 minutes (30 physics samples of 10 s, 5 control periods of 60 s)."""
DATA_VERSION = "zone-response-data/1"
"""Changes whenever the feature definitions change (part of the cache key and of a model file)."""

_ENERGY = ("heating", "cooling", "dehum", "humidifier", "lights", "fans", "pump")
STATE_NAMES = ("t_air_c", "rh_pct", "co2_ppm")
FEATURE_NAMES: tuple[str, ...] = (
    *STATE_NAMES,
    "t_out_c", "rh_out_pct", "ghi_w_m2",
    "a_heat", "a_cool", "a_dehum", "a_humid", "a_co2", "a_light", "a_vent", "a_screen", "a_fan", "a_irrigation",
    *(f"p_{c}_w_m2" for c in _ENERGY),
    "sp_t_c", "sp_rh_pct", "sp_co2_ppm", "sp_co2_on", "sp_light_frac", "sp_is_day", "sp_vpd_kpa",
    "hour_sin", "hour_cos",
)
TARGET_NAMES: tuple[str, ...] = ("d_t_air_c", "d_rh_pct", "d_co2_ppm", "power_w_m2")
_P0 = FEATURE_NAMES.index("p_heating_w_m2")


@dataclass
class FacilitySeries:
    """One facility's 5-minute series: features ``x`` (n_zones, n_steps, F) and targets ``y``
    (n_zones, n_steps, 4) as float32, step times ``t_s`` (n_steps,) [s since epoch]."""

    facility_id: str
    zone_ids: list[str]
    t_s: NDArray[np.float64]
    x: NDArray[np.float32]
    y: NDArray[np.float32]
    base: NDArray[np.float32] | None = None
    """Optional twin prediction of ``y`` (same shape) for a residual model (:mod:`.zone_response`)."""

    @property
    def n_steps(self) -> int:
        return int(self.t_s.size)

    def days(self, first: float, last: float) -> "FacilitySeries":
        """The steps from day ``first`` to day ``last`` (exclusive) after the series start [day]."""
        rel = (self.t_s - self.t_s[0]) / 86_400.0
        sel = (rel >= first - 1e-9) & (rel < last - 1e-9)
        if not sel.any():
            raise SpecError(f"{self.facility_id}: no steps in days [{first}, {last}) of a "
                            f"{self.n_steps * STEP_S / 86_400:.3g}-day series")
        return FacilitySeries(self.facility_id, self.zone_ids, self.t_s[sel], self.x[:, sel], self.y[:, sel],
                              None if self.base is None else self.base[:, sel])

    def flat(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """All zones' steps stacked: x (n, F), y (n, 4)."""
        return self.x.reshape(-1, self.x.shape[-1]), self.y.reshape(-1, self.y.shape[-1])


def persistence(x: NDArray[np.float32]) -> NDArray[np.float32]:
    """The naive baseline's targets for features ``x`` (..., F): no change of the state, and the
    previous step's power for the next step."""
    out = np.zeros(x.shape[:-1] + (len(TARGET_NAMES),), dtype=np.float32)
    out[..., 3] = x[..., _P0:_P0 + len(_ENERGY)].sum(axis=-1)
    return out


def _from_run(run, entry) -> FacilitySeries:
    """Resample a :class:`twin.fleetgen.generate.FacilityRun` onto the 5-minute grid."""
    from twin.control.recipe_runtime import RecipeRuntime

    env = run.env
    res = env.results()
    nz = env.n_zones
    start = run.start_ns / 1e9
    n_steps = run.n_samples // STEP_S  # complete steps (a target needs t_k+1)
    if n_steps < 2:
        raise SpecError(f"{entry.id}: days: expected at least 2 steps of {STEP_S} s, found {run.n_samples} s")
    grid = start + np.arange(n_steps + 1) * STEP_S  # t_0 .. t_n
    ts = run.sample_t_s
    # latest physics sample at or before each grid time (the telemetry's zero-order hold)
    idx = np.searchsorted(ts, grid + 1e-6, side="right") - 1
    if idx[0] < 0:
        raise SpecError(f"{entry.id}: no physics sample at the series start")
    state = np.stack([res[n][idx] for n in STATE_NAMES], axis=-1)  # (n+1, nz, 3)
    area = np.array([entry.facility.zone(z).floor_area_m2 for z in env.zone_ids], dtype=float)
    # energy per class over each step [W/m2]; the meters are 0 at the env start (start - 60 s)
    e = np.stack([res[f"e_{c}_kwh"] for c in _ENERGY], axis=-1)  # (m, nz, 7) kWh
    e_grid = e[idx]  # (n+1, nz, 7)
    pre = np.searchsorted(ts, grid[0] - STEP_S + 1e-6, side="right") - 1
    e_before = e[pre] if pre >= 0 else np.zeros_like(e_grid[0])
    e_all = np.concatenate([e_before[None], e_grid], axis=0)  # (n+2, nz, 7)
    p = np.diff(e_all, axis=0) * 3.6e6 / STEP_S / area[None, :, None]  # (n+1, nz, 7): [t_k-1, t_k)
    # actions: mean of the control periods that start in [t_k, t_k+1)
    at = np.asarray(res["action_time_s"], dtype=float)
    acts = np.asarray(res["actions"], dtype=float)
    k_of = np.floor((at - start) / STEP_S + 1e-9).astype(np.int64)
    a = np.zeros((n_steps, nz, acts.shape[-1]))
    cnt = np.zeros(n_steps)
    ok = (k_of >= 0) & (k_of < n_steps)
    np.add.at(a, k_of[ok], acts[ok])
    np.add.at(cnt, k_of[ok], 1.0)
    a /= np.maximum(cnt, 1.0)[:, None, None]
    # weather at mid-step
    w = env.weather.at(grid[:-1] + STEP_S / 2)
    # recipe targets at each step start, with the recorded state as the observation
    rt = RecipeRuntime(entry.facility, control_period_s=float(env.control_period_s), zone_ids=list(env.zone_ids))
    rt.reset(start_s=float(env.start_s))
    sp = np.zeros((n_steps, nz, 7))
    hour = np.zeros(n_steps)
    w0 = env.weather.at(grid[:-1])
    for k in range(n_steps):
        t = float(grid[k])
        lt = env.local_time(t)
        hour[k] = lt.hour + lt.minute / 60.0 + lt.second / 3600.0
        obs = {n: res[n][idx[k]] for n in ("t_air_c", "rh_pct", "co2_ppm", "t_leaf_c", "vpd_air_kpa",
                                          "vpd_leaf_kpa", "vwc_m3_m3", "ec_ds_m", "ppfd_umol_m2_s")}
        obs.update(time_s=t, local_hour=hour[k], weekday=lt.weekday() < 5, month=lt.month,
                   t_out_c=float(w0.t_air_c[k]), rh_out_pct=float(w0.rh_pct[k]), ghi_w_m2=float(w0.ghi_w_m2[k]),
                   price_usd_kwh=float(env.price_usd_kwh(t)), elapsed_s=t - env.start_s)
        tg = rt.targets(obs)
        co2 = np.asarray(tg.co2_ppm, dtype=float)
        sp[k] = np.stack([
            np.nan_to_num((tg.t_min_c + tg.t_max_c) / 2.0, nan=20.0),
            np.nan_to_num((tg.rh_min_pct + tg.rh_max_pct) / 2.0, nan=60.0),
            np.where(np.isfinite(co2), co2, 0.0), np.isfinite(co2).astype(float),
            np.nan_to_num(tg.light_frac), tg.is_day.astype(float), np.nan_to_num(tg.vpd_kpa),
        ], axis=-1)
    hs = np.sin(2 * np.pi * hour / 24.0)
    hc = np.cos(2 * np.pi * hour / 24.0)
    wx = np.stack([w.t_air_c, w.rh_pct, w.ghi_w_m2], axis=-1)  # (n, 3)
    x = np.concatenate([
        state[:-1],
        np.broadcast_to(wx[:, None, :], (n_steps, nz, 3)),
        a,
        p[:-1],
        sp,
        np.broadcast_to(np.stack([hs, hc], -1)[:, None, :], (n_steps, nz, 2)),
    ], axis=-1)
    y = np.concatenate([state[1:] - state[:-1], p[1:].sum(axis=-1, keepdims=True)], axis=-1)
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise SpecError(f"{entry.id}: non-finite values in the resampled series")
    return FacilitySeries(entry.id, list(env.zone_ids), grid[:-1].copy(),
                          np.ascontiguousarray(x.transpose(1, 0, 2), dtype=np.float32),
                          np.ascontiguousarray(y.transpose(1, 0, 2), dtype=np.float32))


_TWIN_HASH: str | None = None


def _twin_code_hash() -> str:
    """SHA-256 of the ``twin`` package's source: a cached series is used only with the twin that made it."""
    global _TWIN_HASH
    if _TWIN_HASH is None:
        import twin

        root = Path(twin.__file__).resolve().parent
        h = hashlib.sha256()
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes())
        _TWIN_HASH = h.hexdigest()
    return _TWIN_HASH


def _cache_dir() -> Path:
    base = os.environ.get("CANOPY_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "canopy")
    return Path(base) / "fleet-models"


def facility_series(entry, *, days: float, cache: bool = True) -> FacilitySeries:
    """The facility's 5-minute series over ``days`` simulated days [day] (see the module notes).

    The simulation is deterministic for the entry's seed, so results are cached under
    ``$CANOPY_CACHE_DIR/fleet-models`` (default ``~/.cache/canopy``) keyed by the facility's spec
    text, seed, start, days, :data:`DATA_VERSION` and a hash of the ``twin`` source; ``cache=False`` always simulates."""
    from twin.fleetgen.generate import simulate_facility

    if not (isinstance(days, (int, float)) and days > 0):
        raise SpecError(f"days: expected a number > 0, found {days!r}")
    if days * 86_400 < 2 * STEP_S:
        raise SpecError(f"days: expected at least {2 * STEP_S / 86_400:.4g} (two {STEP_S} s steps), found {days!r}")
    h = hashlib.sha256()
    for part in (DATA_VERSION, entry.id, str(entry.seed), entry.start_utc.isoformat(), repr(float(days)), _twin_code_hash()):
        h.update(part.encode() + b"\0")
    h.update(entry.spec_toml)
    key = h.hexdigest()[:24]
    path = _cache_dir() / f"{entry.id}-{key}.npz"
    if cache and path.exists():
        try:
            with np.load(path, allow_pickle=False) as z:
                return FacilitySeries(entry.id, [str(s) for s in z["zone_ids"]], z["t_s"], z["x"], z["y"])
        except (OSError, ValueError, KeyError):
            pass  # a damaged cache entry is rebuilt
    fs = _from_run(simulate_facility(entry, days=days), entry)
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez(tmp, zone_ids=np.array(fs.zone_ids), t_s=fs.t_s, x=fs.x, y=fs.y)
        os.replace(tmp, path)
    return fs


def fleet_series(fleet_path: str | os.PathLike[str], *, days: float, facilities: Sequence[str] | None = None,
                 cache: bool = True, progress: Callable[[str, int, int], None] | None = None) -> list[FacilitySeries]:
    """:func:`facility_series` of each facility of a fleet file (``facilities``: only these ids,
    in this order; unknown ids are a :class:`SpecError` naming them and the ids the file has)."""
    from twin.spec.fleet import load_fleet

    fl = load_fleet(fleet_path)
    ids = [e.id for e in fl.entries]
    chosen = list(facilities) if facilities else ids
    unknown = [f for f in chosen if f not in ids]
    if unknown:
        raise SpecError(f"{fleet_path}: facility {unknown[0]!r} is not in the fleet; expected one of {ids}")
    out = []
    for i, fid in enumerate(chosen):
        if progress is not None:
            progress(fid, i, len(chosen))
        out.append(facility_series(fl.entry(fid), days=days, cache=cache))
    if progress is not None:
        progress("", len(chosen), len(chosen))
    return out
