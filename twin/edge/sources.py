"""What drives a live edge agent: the facility's twin (:class:`TwinSource`), or a synthetic
diurnal stand-in (:class:`DiurnalSource`) for benchmarks and tests without the physics.

:class:`TwinSource` runs the facility's twin under its controller
(:class:`twin.sim.controlled.ControlledTwin`, the same loop as the fleet files) ahead of the
agent's clock, in blocks of :data:`TWIN_BLOCK_S` simulated seconds, and maps the twin's state onto
every Table I point with :mod:`twin.sensors.truth` (the same mapping as the fleet files). The 10 s physics samples are
held for the agent's 1 s samples (the agent's sensor models add fresh noise every second).
Episodes are one day (``episode_days``) long and chained: each new episode starts where the
previous one ended, from its last air state (T, RH, CO2; thermal mass and substrate start
again from their initial values, a documented simplification), under the same controller
object (its loop state carries on). An accepted recipe replaces the
recipe of every zone whose recipe is for the same crop and rebuilds the controller (its PID
state starts again) from the next block on; a recipe for a crop no zone grows is rejected.

:class:`DiurnalSource` gives every point a true value ``base + amplitude * sin(2π t / 1 day +
phase)`` from :data:`DIURNAL` (illustrative values of a lettuce grow room, ours, not a
physical model; PPFD is clipped at 0 at night). Co-located sensors of one quantity share the
true value. An accepted recipe moves the bases of air temperature (middle of the first stage's
T band), RH (the RH that gives the day VPD at that temperature, paper eq. (eq:vpd)), CO2, PPFD
and EC to the recipe's first-stage targets.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from twin.errors import SimulationError
from twin.psychro import saturation_vapour_pressure_kpa
from twin.spec.recipe import Recipe
from twin.spec.sensors import SensorPoint

NS_PER_DAY = 86_400 * 1_000_000_000

#: quantity -> (base, amplitude, phase [rad]) in the quantity's Table I unit (ours, illustrative).
DIURNAL: dict[str, tuple[float, float, float]] = {
    "air_t": (22.0, 2.0, 0.0), "air_rh": (65.0, -8.0, 0.0), "co2": (800.0, 150.0, 0.5),
    "ppfd": (300.0, 500.0, 0.0), "vwc": (45.0, -4.0, 0.3), "sub_ec": (2.2, 0.2, 0.3),
    "sub_t": (20.5, 1.0, -0.3), "sol_ec": (1.8, 0.05, 0.0), "sol_ph": (5.9, 0.05, 0.0),
    "flow": (40.0, 20.0, 0.0), "dp": (5.0, 1.0, 0.0), "power": (6000.0, 3000.0, 0.0),
    "leaf_t": (21.0, 2.5, 0.0),
}


class DiurnalSource:
    """Deterministic diurnal true values for the zones' points (see module docstring).

    Parameters
    ----------
    zones : mapping of str to sequence of SensorPoint
    """

    def __init__(self, zones: Mapping[str, Sequence[SensorPoint]]) -> None:
        self.zones = {z: tuple(p) for z, p in zones.items()}
        self._q = {z: [p.quantity for p in pts] for z, pts in self.zones.items()}
        self._amp = {z: np.array([DIURNAL[q][1] for q in qs]) for z, qs in self._q.items()}
        self._phase = {z: np.array([DIURNAL[q][2] for q in qs]) for z, qs in self._q.items()}
        self._drain = {z: np.array([p.role == "drain" for p in pts]) for z, pts in self.zones.items()}
        self.base: dict[str, float] = {q: v[0] for q, v in DIURNAL.items()}
        self._refresh()

    def _refresh(self) -> None:
        self._base = {
            z: np.array([self.base[q] for q in qs]) * np.where(self._drain[z], 1.2, 1.0)
            for z, qs in self._q.items()
        }

    def next_sample(self, t_ns: int) -> dict[str, NDArray[np.float64]]:
        """True values per zone at ``t_ns`` [ns]."""
        w = 2.0 * np.pi * (t_ns % NS_PER_DAY) / NS_PER_DAY
        out = {}
        for z in self.zones:
            v = self._base[z] + self._amp[z] * np.sin(w + self._phase[z])
            out[z] = np.maximum(v, 0.0)
        return out

    def apply_recipe(self, recipe: Recipe) -> None:
        """Follow the first stage of ``recipe``."""
        s = recipe.stages[0]
        t = 0.5 * (s.t_min_c + s.t_max_c)
        rh = 100.0 * (1.0 - s.vpd_day_kpa / saturation_vapour_pressure_kpa(t, check=False))
        self.base.update({
            "air_t": t, "air_rh": float(np.clip(rh, s.rh_min_pct, s.rh_max_pct)), "co2": s.co2_ppm,
            "ppfd": 0.6 * s.ppfd_umol_m2_s, "sol_ec": s.ec_ms_cm, "sub_ec": 1.2 * s.ec_ms_cm,
        })
        self._refresh()


TWIN_BLOCK_S = 600.0
"""Simulated seconds the twin runs ahead per block [s] (ten 60 s control periods)."""


class TwinSource:
    """True point values from the facility's twin under its controller (see module docstring).

    Parameters
    ----------
    facility : twin.spec.Facility
    t0_ns : int
        Simulated time of the agent's first sample [ns since the Unix epoch].
    seed : int
        Seed of the generated weather.
    episode_days : float
        Length of one twin episode [day]; episodes are chained.
    """

    def __init__(self, facility, *, t0_ns: int, seed: int = 0, episode_days: float = 1.0) -> None:
        # the twin's stack (physics kernel, controllers) is imported when a twin source is built:
        # agents driven by other sources, and importing twin.edge, do without it
        from twin.physics.facility import params_from_facility

        if not episode_days * 86_400.0 >= TWIN_BLOCK_S:
            raise SimulationError(f"episode_days: expected >= {TWIN_BLOCK_S / 86_400:.4f}, found {episode_days}")
        self.facility = facility
        self.zone_ids = [z.id for z in facility.zones]
        self.points = {z.id: tuple(z.sensor_points()) for z in facility.zones}
        self.zones = self.points
        self.seed = int(seed)
        self.episode_days = float(episode_days)
        self.params = params_from_facility(facility).params.as_dict()
        self._t0_s = int(t0_ns) / 1e9
        self._recipes_facility = facility
        self._rebuild = False
        self.recipe_log: list[str] = []
        self._block_t: np.ndarray | None = None
        self._block: dict[str, NDArray[np.float64]] = {}
        self._episode_end_s = -np.inf
        self._twin = None
        self._start_episode(self._t0_s, initial=None)

    # ------------------------------------------------------------------ twin
    def _start_episode(self, start_s: float, *, initial: dict | None) -> None:
        from twin.sim.controlled import ControlledTwin

        # the controller is kept across episodes: its loop state carries on
        policy = None if self._twin is None else self._twin.policy
        self._twin = ControlledTwin(self.facility, start_s=start_s, days=self.episode_days, seed=self.seed,
                                    initial=initial, params=self.params, policy=policy)
        self._n_done = 0  # recorded samples already turned into blocks
        self._episode_end_s = start_s + self.episode_days * 86_400
        self.circuits = self._twin.circuits

    def _advance(self) -> None:
        """Run the twin one block further and refresh the block of true values."""
        tw = self._twin
        if self._rebuild:  # the controller follows the updated facility's recipes
            tw.policy = tw.controller(self._recipes_facility)
            self._rebuild = False
        steps = int(round(TWIN_BLOCK_S / tw.env.control_period_s))
        for _ in range(steps):
            if tw.done:
                break
            tw.step()
        t, truth = tw.truth(since=self._n_done)
        self._block_t = t
        self._block = {z: tw.zone_values(z, truth) for z in self.zone_ids}
        self._n_done += t.size

    def next_sample(self, t_ns: int) -> dict[str, NDArray[np.float64]]:
        """True values per zone at ``t_ns`` [ns] (the latest 10 s physics sample at or before it)."""
        t_s = int(t_ns) / 1e9
        if t_s < self._t0_s:
            raise SimulationError(f"TwinSource: time {t_s} s is before the start {self._t0_s} s")
        while True:
            if t_s >= self._episode_end_s:
                st = self._twin.env.results()
                last = {k: np.asarray(st[k])[-1].copy() for k in ("t_air_c", "rh_pct", "co2_ppm")}
                last["rh_pct"] = np.clip(last["rh_pct"], 1.0, 100.0)
                self._start_episode(self._episode_end_s, initial=last)
                self._block_t = None
            bt = self._block_t
            if bt is not None and bt.size and bt[0] <= t_s + 1e-9 and t_s < bt[-1] + 10.0 - 1e-9:
                break
            if self._twin.done:
                self._episode_end_s = min(self._episode_end_s, t_s)
                continue
            self._advance()
        k = int(np.searchsorted(bt, t_s + 1e-9, side="right")) - 1
        return {z: v[k] for z, v in self._block.items()}

    def apply_recipe(self, recipe: Recipe) -> None:
        """Follow ``recipe`` in every zone whose recipe is for ``recipe.crop`` (from the next block)."""
        fac = self._recipes_facility
        zones = [z for z in fac.zones if z.recipe and fac.recipes[z.recipe].crop == recipe.crop]
        if not zones:
            crops = sorted({fac.recipes[z.recipe].crop for z in fac.zones if z.recipe})
            raise SimulationError(f"recipe {recipe.id!r} is for {recipe.crop!r}; expected a crop among {crops}")
        if all(fac.recipes[z.recipe] == recipe for z in zones):
            return  # already followed
        ids = {z.id for z in zones}
        new_zones = [z.model_copy(update={"recipe": recipe.id}) if z.id in ids else z for z in fac.zones]
        self._recipes_facility = fac.model_copy(update={"zones": new_zones,
                                                        "recipes": {**fac.recipes, recipe.id: recipe}})
        self._rebuild = True
        self.recipe_log.append(recipe.id)
