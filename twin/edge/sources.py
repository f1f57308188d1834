"""A deterministic synthetic :class:`twin.edge.agent.SampleSource` for runs without the physics.

Until the simulation environment drives the agent, :class:`DiurnalSource` gives every point a
true value ``base + amplitude * sin(2π t / 1 day + phase)`` from :data:`DIURNAL` (illustrative
values of a lettuce grow room, ours, not a physical model; PPFD is clipped at 0 at night).
Co-located sensors of one quantity share the true value. An accepted recipe moves the bases of
air temperature (middle of the first stage's T band), RH (the RH that gives the day VPD at that
temperature, paper eq. (eq:vpd)), CO2, PPFD and EC to the recipe's first-stage targets.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from twin.spec.recipe import Recipe, _es_kpa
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
        rh = 100.0 * (1.0 - s.vpd_day_kpa / float(_es_kpa(np.asarray(t))))
        self.base.update({
            "air_t": t, "air_rh": float(np.clip(rh, s.rh_min_pct, s.rh_max_pct)), "co2": s.co2_ppm,
            "ppfd": 0.6 * s.ppfd_umol_m2_s, "sol_ec": s.ec_ms_cm, "sub_ec": 1.2 * s.ec_ms_cm,
        })
        self._refresh()
