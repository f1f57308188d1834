"""Truth-known calibration: telemetry of a simulated building whose true parameters differ from
its spec, the weather the generator used, and recovery errors.

:func:`generate_truth_known` runs the fleet generator (:func:`twin.fleetgen.generate.generate_facility`,
the facility's controller, sensors, MCAP writer) with ``param_overrides`` = the spec's values
times :data:`DEFAULT_PERTURBATION` (UA x1.3, capacitance x0.8, infiltration x1.5), writing a
telemetry file that still carries the *spec*: a calibration from it starts from the spec, as it
would on a real building. :func:`observations_from_file` reads such a file back as
:class:`~twin.calibration.observations.Observations` (1-minute samples; readings with quality
flags missing / out of range / device fault are gaps). :func:`generator_weather` regenerates the
weather the generator used from the facility's climate-normals station and the file's seed and
time span (:class:`twin.sim.controlled.ControlledTwin`: the environment starts one control
period before the first sample).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from twin.errors import SpecError
from twin.weather.series import WeatherSeries

from .observations import Observations

__all__ = ["DEFAULT_PERTURBATION", "generate_truth_known", "generator_weather", "observations_from_file",
           "recovery_errors", "true_values"]

#: Factors of the true parameters over the spec's in the truth-known case (the brief's example).
DEFAULT_PERTURBATION: dict[str, float] = {"ua_envelope_w_k": 1.3, "c_mass_j_k": 0.8, "ach_infiltration_per_h": 1.5}
_BAD_QUALITY = 0x01 | 0x04 | 0x08  # missing, out of range, device fault


def true_values(facility, perturbation: Mapping[str, float]) -> dict[str, np.ndarray]:
    """Per-zone true values: the spec's times the factors."""
    from twin.physics.facility import params_from_facility

    base = params_from_facility(facility).params
    return {k: np.asarray(getattr(base, k), dtype=float) * float(f) for k, f in perturbation.items()}


def generate_truth_known(entry, *, days: float, out_dir: str | Path, perturbation: Mapping[str, float] | None = None,
                         rates: Any = None, sample_period_s: int = 60) -> tuple[Path, dict[str, np.ndarray]]:
    """Write ``<out_dir>/<id>.mcap`` of ``entry`` simulated with perturbed true parameters.

    ``rates``: fault rates (default :meth:`twin.sensors.FaultRates.none`, fault-free; pass
    ``twin.sensors.FaultRates()`` for the generator's default faults). Returns the path and the
    true values of the perturbed parameters per zone."""
    from twin.fleetgen.generate import generate_facility
    from twin.sensors.faults import FaultRates

    pert = dict(DEFAULT_PERTURBATION if perturbation is None else perturbation)
    truth = true_values(entry.facility, pert)
    path = generate_facility(entry, days=days, out_dir=out_dir, rates=FaultRates.none() if rates is None else rates,
                             sample_period_s=sample_period_s, param_overrides=truth)
    return path, truth


def generator_weather(facility, *, start_s: float, days: float, seed: int) -> WeatherSeries:
    """The weather :func:`twin.fleetgen.generate.simulate_facility` generated for a run of ``days``
    [day] whose first telemetry sample is at ``start_s`` [s], with the run's ``seed``."""
    from twin.sim.controlled import CONTROL_PERIOD_S
    from twin.sim.env import FacilityEnv

    if not facility.weather_station:
        raise SpecError(f"facility {facility.id!r}: expected a weather_station to regenerate its weather")
    cp = CONTROL_PERIOD_S
    env = FacilityEnv(facility, start_utc=start_s - cp, days=days + cp / 86_400, seed=int(seed), scene=False,
                      record_every_s=cp, control_period_s=cp)
    env._build_weather()
    return env.weather


def observations_from_file(path: str | Path, facility, *, start_ns: int | None = None,
                           end_ns: int | None = None) -> tuple[Observations, dict[str, str]]:
    """A telemetry file's zones as 1-minute observations (samples averaged per minute), and the
    file's metadata record."""
    from twin.telemetry.reader import open_telemetry

    with open_telemetry(path) as tf:
        batches = tf.read_zones(None, start_ns, end_ns)
        cats = tf.catalogues
        meta = dict(tf.metadata)
    zone_ids = [z.id for z in facility.zones]
    t_all = np.concatenate([b.t_ns for b in batches.values() if b.t_ns.size]) if batches else np.zeros(0, np.int64)
    if t_all.size == 0:
        raise SpecError(f"{path}: no samples in the window")
    m0 = int(t_all.min()) // 60_000_000_000
    m1 = int(t_all.max()) // 60_000_000_000 + 1
    t_min = np.arange(m0, m1, dtype=np.int64)
    zones = {}
    for z, b in batches.items():
        if z not in zone_ids or b.t_ns.size == 0:
            continue
        v = b.values.astype(np.float64)
        v[(b.quality & _BAD_QUALITY) != 0] = np.nan
        row = b.t_ns // 60_000_000_000 - m0
        acc = np.zeros((t_min.size, v.shape[1]))
        cnt = np.zeros((t_min.size, v.shape[1]))
        ok = np.isfinite(v)
        np.add.at(acc, row, np.where(ok, v, 0.0))
        np.add.at(cnt, row, ok)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = acc / cnt
        zones[z] = (mean, [p.quantity for p in cats[z]])
    steps = np.concatenate([np.diff(b.t_ns) for b in batches.values() if b.t_ns.size > 1])
    period = float(np.median(steps)) / 1e9 if steps.size else 60.0
    obs = Observations.from_zones(t_min.astype(np.float64) * 60.0, zones, zone_ids, sample_period_s=period,
                                  notes=[f"telemetry file {Path(path).name} ({period:g} s samples), averaged "
                                         "per minute"])
    return obs, meta


def recovery_errors(fitted: Mapping[str, list[float]], truth: Mapping[str, np.ndarray],
                    zone_ids: list[str]) -> dict[str, float]:
    """Relative error (fitted - true) / true per ``name[zone]`` of the parameters with a known truth."""
    out = {}
    for n, t in truth.items():
        if n not in fitted:
            continue
        for z, zid in enumerate(zone_ids):
            tv = float(np.asarray(t).reshape(-1)[z])
            if tv != 0:
                out[f"{n}[{zid}]"] = (float(fitted[n][z]) - tv) / tv
    return out
