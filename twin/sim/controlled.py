"""The twin under its controller, read as true values of every Table I point: the env ->
results -> truth loop shared by the fleet generator (:func:`twin.fleetgen.generate.simulate_facility`)
and the live edge source (:class:`twin.edge.sources.TwinSource`).

A :class:`ControlledTwin` is one :class:`twin.sim.env.FacilityEnv` episode that starts one
control period (:data:`CONTROL_PERIOD_S`) before ``start_s`` so that a physics sample exists at
the first telemetry time, records every physics step (:data:`RECORD_EVERY_S`), and runs the
facility's controller (:func:`twin.control.select.make_controller`). :meth:`ControlledTwin.truth`
turns the samples recorded since an index into true values (:func:`twin.sensors.truth.results_truth`),
:meth:`ControlledTwin.zone_values` expands them onto each zone's points.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.control.select import make_controller
from twin.physics.facility import params_from_facility
from twin.sensors.truth import results_truth, zone_circuits, zone_truth
from twin.sim.env import Disturbance, FacilityEnv

__all__ = ["CONTROL_PERIOD_S", "RECORD_EVERY_S", "ControlledTwin"]

CONTROL_PERIOD_S = 60.0
"""Control period of the generated facilities' twins [s]."""
RECORD_EVERY_S = 10.0
"""Recording interval: every physics step [s]."""


class ControlledTwin:
    """One episode of a facility's twin from ``start_s - CONTROL_PERIOD_S`` for ``days`` (+ one
    control period) under its controller.

    Parameters
    ----------
    facility : twin.spec.Facility
    start_s : float
        First telemetry time [s since the Unix epoch].
    days : float
        Telemetry length [day].
    seed : int
        Seed of the generated weather.
    disturbances : sequence of Disturbance, optional
        Times relative to the environment start (``start_s - CONTROL_PERIOD_S``).
    initial : dict, optional
        Initial state (``FacilityEnv.reset`` option ``initial``).
    params : dict, optional
        The facility's zone parameters as a dict (default from the facility).
    param_overrides : dict, optional
        Zone parameters replacing the spec's in the physics and in the true values
        (:class:`twin.sim.env.FacilityEnv` ``param_overrides``).
    policy : optional
        A controller carried on from an earlier episode (its loop state carries on; not reset);
        default a new :func:`~twin.control.select.make_controller`, reset on this episode.
    """

    def __init__(self, facility, *, start_s: float, days: float, seed: int,
                 disturbances: Sequence[Disturbance] = (), initial: dict | None = None,
                 params: dict | None = None, policy: Any = None,
                 param_overrides: dict | None = None) -> None:
        cp = CONTROL_PERIOD_S
        self.env = env = FacilityEnv(facility, start_utc=start_s - cp, days=days + cp / 86_400, seed=seed,
                                     record_every_s=RECORD_EVERY_S, control_period_s=cp,
                                     disturbances=list(disturbances), param_overrides=param_overrides)
        self.obs, _ = env.reset(options={"initial": initial} if initial else None)
        self.params = params_from_facility(facility).params.as_dict() if params is None else dict(params)
        for name, value in (param_overrides or {}).items():
            self.params[name] = np.broadcast_to(np.asarray(value, dtype=float), (env.n_zones,)).copy()
        self.zone_ids = list(env.zone_ids)
        self.points = {z.id: tuple(z.sensor_points()) for z in facility.zones}
        self.circuits = zone_circuits(self.points, self.params, self.zone_ids)
        self.policy = self.controller() if policy is None else policy

    def controller(self, facility=None) -> Any:
        """A new controller for this episode, following ``facility``'s recipes (default the
        environment's facility), reset on the current observation."""
        pol = make_controller(self.env, facility=facility)
        if hasattr(pol, "reset"):
            pol.reset(self.env, self.obs)
        return pol

    @property
    def done(self) -> bool:
        """Whether every control period of the episode has run."""
        env = self.env
        return env.time_s >= env.start_s + env.n_control * env.control_period_s - 1e-6

    def step(self, multiplier: ArrayLike | None = None) -> bool:
        """One control period under the controller; ``multiplier`` (n_zones, 10) scales its
        actions (clipped to [0, 1]: capacity degradation, irrigation anomalies). Returns the
        environment's ``truncated`` (the episode's last period)."""
        a = self.policy.act(self.obs)
        if multiplier is not None:
            a = np.clip(np.asarray(a, dtype=float) * multiplier, 0.0, 1.0)
        self.obs, _, _, truncated, _ = self.env.step(a)
        return truncated

    def truth(self, *, since: int = 0, door_open: ArrayLike | None = None,
              cop_multiplier: Mapping[str, ArrayLike] | None = None,
              res: Mapping[str, ArrayLike] | None = None) -> tuple[NDArray[np.float64], dict]:
        """Sample times and true values per quantity of the samples recorded since ``since``
        (:func:`twin.sensors.truth.results_truth`; ``res`` default ``env.results()``)."""
        env = self.env
        return results_truth(env.results() if res is None else res, since=since, start_s=env.start_s,
                             control_period_s=env.control_period_s, n_control=env.n_control,
                             params=self.params, door_open=door_open, cop_multiplier=cop_multiplier)

    def zone_values(self, zone_id: str, truth: Mapping[str, NDArray[np.float64]]) -> NDArray[np.float64]:
        """True values of ``zone_id``'s points from :meth:`truth`'s output, shape (m, n_points)."""
        return zone_truth(self.points[zone_id], truth, zone=self.zone_ids.index(zone_id),
                          circuits=self.circuits[zone_id])
