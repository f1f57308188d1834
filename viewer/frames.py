"""What the viewers draw: a facility's zone telemetry over time, as arrays.

:class:`Frames` is the one in-memory shape shared by the Viser 3D view (:mod:`viewer`), the Rerun
recordings and their data sources (the backend's HTTP API, MCAP files, a twin run, live Zenoh
samples). Every array is indexed (time, zone) so a frame is one row; a viewer never loops over
sensors per frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = ["Frames", "AlarmMark"]


@dataclass(frozen=True)
class AlarmMark:
    """An alarm to mark in a view: when [ns since the Unix epoch], where, what."""

    t_ns: int
    zone_id: str | None
    category: str
    severity: str
    message: str


@dataclass
class Frames:
    """Zone telemetry of one facility on a common time axis.

    Attributes
    ----------
    facility_id : str
    t_ns : ndarray of int64, shape (n,)
        Sample or bucket times [ns since the Unix epoch], increasing.
    zone_ids : list of str
        Column order of every (n, n_zones) array.
    values : dict of str to ndarray of float64, shape (n, n_zones)
        Per quantity (Table I names: ``air_t``, ``air_rh``, ``co2``, ``ppfd``, ``leaf_t``, ``power``,
        ... plus derived ``vpd`` [kPa]) the zone's value: the mean of the zone's points of that
        quantity (the sum for ``power``); NaN where the zone has no such point or no sample.
    units : dict of str to str
        Unit of each quantity in ``values``.
    quality : dict of str to ndarray of uint8, shape (n, n_zones)
        Per quantity the OR of the points' data-quality flag bits (``docs/telemetry.md``); empty
        when the source has none (rollups).
    points : dict of (zone_id, point) to ndarray of float64, shape (n,)
        Every point's own series, for a zone's readouts and plots.
    vpd_target_kpa : ndarray of float64, shape (n, n_zones)
        The zone's VPD target at each time (NaN where unknown): the colour scale's zero.
    alarms : list of AlarmMark
    """

    facility_id: str
    t_ns: NDArray[np.int64]
    zone_ids: list[str]
    values: dict[str, NDArray[np.float64]]
    units: dict[str, str] = field(default_factory=dict)
    quality: dict[str, NDArray[np.uint8]] = field(default_factory=dict)
    points: dict[tuple[str, str], NDArray[np.float64]] = field(default_factory=dict)
    vpd_target_kpa: NDArray[np.float64] | None = None
    alarms: list[AlarmMark] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.t_ns = np.asarray(self.t_ns, dtype=np.int64)
        n, z = self.t_ns.shape[0], len(self.zone_ids)
        if self.t_ns.ndim != 1 or (n > 1 and not np.all(np.diff(self.t_ns) > 0)):
            raise ValueError("Frames: t_ns must be 1-D and strictly increasing")
        for name, arr in list(self.values.items()):
            a = np.asarray(arr, dtype=np.float64)
            if a.shape != (n, z):
                raise ValueError(f"Frames: values[{name!r}] expected shape {(n, z)}, found {a.shape}")
            self.values[name] = a
        for name, arr in list(self.quality.items()):
            a = np.asarray(arr, dtype=np.uint8)
            if a.shape != (n, z):
                raise ValueError(f"Frames: quality[{name!r}] expected shape {(n, z)}, found {a.shape}")
            self.quality[name] = a
        if self.vpd_target_kpa is not None:
            v = np.asarray(self.vpd_target_kpa, dtype=np.float64)
            if v.shape != (n, z):
                raise ValueError(f"Frames: vpd_target_kpa expected shape {(n, z)}, found {v.shape}")
            self.vpd_target_kpa = v

    @property
    def n(self) -> int:
        """Number of frames (time steps)."""
        return int(self.t_ns.shape[0])

    def at(self, t_ns: int) -> int:
        """Index of the last frame at or before ``t_ns`` (0 before the first)."""
        return max(0, int(np.searchsorted(self.t_ns, t_ns, side="right")) - 1)
