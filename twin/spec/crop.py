"""Crop specification: species parameters and leaf area index over the cropping cycle.

LAI over the cycle is a piecewise-linear curve through ``(day, lai)`` points; the cycle repeats
(harvest and replanting reset the LAI). Typical parameter sources: leaf width and minimum
stomatal resistance from Stanghellini (1987) [1]_ (tomato: 100 s/m, leaf width ~0.05 m) and
Graamans et al. (2017) [2]_ (lettuce); light extinction coefficient 0.7-0.9 for PAR [3]_.

References
----------
.. [1] C. Stanghellini, "Transpiration of greenhouse crops", PhD thesis, Wageningen, 1987.
.. [2] L. Graamans, A. van den Dobbelsteen, E. Meinen, C. Stanghellini, "Plant factories;
   crop transpiration and energy balance", Agricultural Systems 153 (2017) 138-147.
.. [3] J. Goudriaan and H. H. van Laar, "Modelling Potential Crop Growth Processes", 1994.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Field, model_validator

from twin.spec._base import SpecModel


class CropSpec(SpecModel):
    """The crop grown in a zone."""

    species: str = Field(min_length=1, description="crop species / cultivar group")
    cycle_days: float = Field(gt=0, le=400, description="planting-to-harvest cycle [day]")
    lai_points: list[tuple[float, float]] = Field(
        min_length=2,
        description="(day of cycle [day], leaf area index [m²/m²]) points, days increasing",
    )
    day_at_start: float = Field(0.0, ge=0, description="day of cycle at simulation start [day]")
    planted_fraction: float = Field(
        0.8, gt=0, le=1, description="share of zone floor under canopy [-]"
    )
    canopy_height_m: float = Field(0.3, gt=0, le=6, description="canopy height [m]")
    leaf_width_m: float = Field(0.05, gt=0.001, le=0.5, description="characteristic leaf width [m] [1]")
    r_s_min_s_m: float = Field(
        100.0, ge=20, le=2000, description="minimum stomatal resistance [s/m] [1]"
    )
    extinction_coefficient: float = Field(
        0.8, ge=0.3, le=1.2, description="PAR extinction coefficient k [-] [3]"
    )
    source: str = Field("", description="reference of the parameters")

    @model_validator(mode="after")
    def _curve(self) -> "CropSpec":
        days = [p[0] for p in self.lai_points]
        if any(b <= a for a, b in zip(days, days[1:])):
            raise ValueError(f"expected lai_points days strictly increasing; found {days}")
        if days[0] < 0 or days[-1] > self.cycle_days:
            raise ValueError(
                f"expected lai_points days within [0, cycle_days={self.cycle_days}]; found {days}"
            )
        bad = [p[1] for p in self.lai_points if not 0 <= p[1] <= 15]
        if bad:
            raise ValueError(f"expected LAI within [0, 15] m²/m²; found {bad}")
        if self.day_at_start > self.cycle_days:
            raise ValueError(
                f"expected day_at_start <= cycle_days={self.cycle_days}; found {self.day_at_start}"
            )
        return self

    def lai_at(self, day: ArrayLike) -> NDArray[np.float64]:
        """Leaf area index [m²/m²] at ``day`` days since simulation start (cycle repeats)."""
        d = np.mod(np.asarray(day, dtype=float) + self.day_at_start, self.cycle_days)
        xs = np.array([p[0] for p in self.lai_points])
        ys = np.array([p[1] for p in self.lai_points])
        return np.interp(d, xs, ys)
