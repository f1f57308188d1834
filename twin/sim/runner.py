"""Running the twin: policies, whole episodes, batches, Parquet output (replayed open loop by
:mod:`twin.control.replay`)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.control.replay import WEATHER_UNITS
from twin.errors import SimulationError, SpecError
from twin.physics import ACTION_NAMES, ACTIONS, OUTPUTS, ZoneModel, ZoneParams, ZoneWeather
from twin.physics.facility import params_from_facility
from twin.sim.env import FacilityEnv

__all__ = ["Policy", "ConstantPolicy", "run_episode", "write_parquet", "read_parquet", "run_variants",
           "BatchResult"]

UNITS = {c.name: c.unit for c in OUTPUTS}
#: Actuator columns (fractions, :data:`twin.physics.ACTION_NAMES`) and the time each took effect.
ACTION_UNITS = {"action_time_s": "s", **{c.name: c.unit for c in ACTIONS}}


class Policy(Protocol):
    """Anything that maps an observation to actions of shape ``(n_zones, 10)``."""

    def act(self, obs: dict) -> NDArray: ...


@dataclass
class ConstantPolicy:
    """The same actions every step (open-loop experiments, benchmarks)."""

    actions: NDArray

    def act(self, obs: dict) -> NDArray:
        return self.actions


def run_episode(env: FacilityEnv, policy: Policy, *, seed: int | None = None,
                progress: Callable[[int, int], None] | None = None) -> dict:
    """Reset ``env``, run ``policy`` to the end of the episode, return :meth:`FacilityEnv.results`
    plus ``wall_s`` and ``total_reward``."""
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset(env, obs)
    total = 0.0
    done = False
    k = 0
    while not done:
        obs, r, terminated, truncated, _ = env.step(policy.act(obs))
        total += r
        k += 1
        done = terminated or truncated
        if progress is not None and (k % 60 == 0 or done):
            progress(k, env.n_control)
    res = env.results()
    res["wall_s"] = time.perf_counter() - t0
    res["total_reward"] = total
    w = env.weather.at(res["time_s"])
    res["weather"] = {"t_out_c": w.t_air_c, "rh_out_pct": w.rh_pct, "ghi_w_m2": w.ghi_w_m2, "wind_m_s": w.wind_m_s}
    if w.co2_ppm is not None:
        res["weather"]["co2_out_ppm"] = w.co2_ppm
    return res


def write_parquet(res: dict, path: str | Path, *, facility_id: str, meta: dict | None = None) -> Path:
    """Write results as a long table: one row per (sample, zone), one column per output (unit in the
    name), with the units and run metadata in the Parquet key-value metadata.

    With ``res["actions"]`` (as :meth:`FacilityEnv.results` gives) each row also carries the
    actuator fractions in force during the sample's interval (one column per channel of
    :data:`twin.physics.ACTION_NAMES`) and ``action_time_s``, when they took effect: the file is
    an ``--actions`` file for ``--controller open-loop``
    (:meth:`twin.control.replay.ActionSeries.from_file`). With
    ``res["weather"]`` (:func:`run_episode`) the outdoor conditions at the sample time follow
    (:data:`WEATHER_UNITS`)."""
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    zones = res["zone_ids"]
    n = res["time_s"].size
    cols = {"time_s": np.repeat(res["time_s"], len(zones)),
            "zone": np.tile(np.asarray(zones, dtype=object), n)}
    for name in UNITS:
        cols[name] = res[name].reshape(-1)
    units = dict(UNITS)
    for name, v in (res.get("weather") or {}).items():
        cols[name] = np.repeat(np.asarray(v, dtype=float), len(zones))
        units[name] = WEATHER_UNITS[name]
    if "actions" in res:
        acts = np.asarray(res["actions"])
        n_ctl = acts.shape[0]
        if n_ctl == 0 or n % n_ctl:
            raise SimulationError(f"results: expected samples ({n}) to be a multiple of the control periods ({n_ctl})")
        per = n // n_ctl  # samples per control period
        a_t = res.get("action_time_s")
        if a_t is None:
            raise SimulationError("results: expected 'action_time_s' with 'actions' (FacilityEnv.results gives both)")
        cols["action_time_s"] = np.repeat(np.asarray(a_t, dtype=float), per * len(zones))
        flat = np.repeat(acts, per, axis=0).reshape(-1, acts.shape[-1])
        for c, name in enumerate(ACTION_NAMES):
            cols[name] = flat[:, c]
        units.update(ACTION_UNITS)
    table = pa.table(cols)
    md = {"canopy.facility_id": facility_id, "canopy.units": json.dumps(units), **(meta or {})}
    table = table.replace_schema_metadata({k: str(v) for k, v in md.items()})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path, compression="zstd")
    return path


def read_parquet(path: str | Path) -> tuple[dict[str, NDArray], dict[str, str]]:
    """Read a file written by :func:`write_parquet`: columns and metadata."""
    import pyarrow.parquet as pq

    t = pq.read_table(path)
    md = {k.decode(): v.decode() for k, v in (t.schema.metadata or {}).items()}
    return {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names}, md


@dataclass
class BatchResult:
    """Physics-only batch: per-variant totals and the wall time."""

    zone_ids: list[str]
    energy_kwh: NDArray  # (n_variants, n_zones) e_hvac at the end
    t_air_mean_c: NDArray  # (n_variants, n_zones)
    wall_s: float
    sim_s: float


def run_variants(facility, *, overrides: list[dict[str, ArrayLike]], days: float, actions: ArrayLike,
                 weather: ZoneWeather | None = None, t_out_c: float = 30.0, rh_out_pct: float = 30.0,
                 dt_s: float = 10.0, record_every: int = 360, threads: str = "serial") -> BatchResult:
    """Advance many parameter variants of one facility together (one kernel call over the variant
    axis). ``overrides[i]`` maps parameter names of :data:`twin.physics.PARAM_NAMES` to values
    (scalar or per zone) for variant ``i``; ``actions`` is held (open loop)."""
    if not overrides:
        raise SpecError("overrides: expected at least one variant, found none")
    fp = params_from_facility(facility)
    base = fp.params
    variants = []
    for i, ov in enumerate(overrides):
        vals = base.as_dict()
        for k, v in ov.items():
            if k not in vals:
                from difflib import get_close_matches

                hint = get_close_matches(k, list(vals), n=1)
                raise SpecError(f"overrides[{i}]: unknown parameter {k!r}" + (f"; did you mean {hint[0]!r}?" if hint else ""))
            vals[k] = np.broadcast_to(np.asarray(v, dtype=float), (base.n_zones,)).copy()
        variants.append(ZoneParams(base.n_zones, **{k: np.broadcast_to(v, (base.n_zones,)) for k, v in vals.items()}))
    params = ZoneParams.stack(variants)
    n_steps = int(round(days * 86400.0 / dt_s))
    if weather is None:
        weather = ZoneWeather.constant(n_steps=n_steps, n_zones=base.n_zones, t_out_c=t_out_c, rh_out_pct=rh_out_pct)
    model = ZoneModel(params, adjacency=fp.adjacency, dt_s=dt_s, threads=threads)
    t0 = time.perf_counter()
    out, _ = model.advance(actions, weather, n_steps=n_steps, record_every=record_every)
    wall = time.perf_counter() - t0
    from twin.physics import OUTPUT_NAMES

    o = {n: i for i, n in enumerate(OUTPUT_NAMES)}
    if not np.all(np.isfinite(out)):
        raise SimulationError("batch: non-finite outputs")
    return BatchResult(fp.zone_ids, out[:, -1, :, o["e_hvac_kwh"]], out[:, :, :, o["t_air_c"]].mean(axis=1), wall,
                       n_steps * dt_s)
