"""Cross-sensor check of co-located redundant sensors (paper, Section II-A).

The paper: "median filtering across co-located sensors of the same type ... When the z-score of
any individual sensor reading exceeds 2.5 relative to its co-located peers, the reading is
flagged for maintenance review and excluded from the control signal."

Implementation: for a group of ``k`` co-located sensors of one quantity the reference is the
group median :math:`\\tilde x` and the score of sensor ``i`` is

.. math:: z_i = (x_i - \\tilde x) / u_i

with :math:`u_i` the sensor's stated standard uncertainty (accuracy / k, see
:mod:`twin.sensors.measurement`). The scale is the *stated* uncertainty, not the sample
standard deviation of the group: with Table I's 2-8 sensors the sample z-score (standard
deviation with the n - 1 denominator) is bounded by
Samuelson's inequality, :math:`|z| \\le (k-1)/\\sqrt{k}` [1]_ (0.71 for k = 2, 1.5 for k = 4,
2.47 for k = 8), so it could never exceed 2.5. The aggregate (control signal) is the median of
the readings that are neither flagged nor missing. With k = 2 both sensors get the same
``|z|``: when they disagree, both are flagged and the aggregate is NaN (two sensors cannot
say which one is wrong).

References
----------
.. [1] P. A. Samuelson, "How deviant can you be?", J. Amer. Statist. Assoc. 63 (1968) 1522-1525.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.errors import DomainError
from twin.spec.sensors import SensorPoint

Z_THRESHOLD = 2.5
"""Flagging threshold on |z| (paper, Section II-A) [-]."""


@dataclass(frozen=True)
class CrossCheck:
    """Result of :func:`cross_sensor_check` for readings of shape (..., k).

    Attributes
    ----------
    aggregate : ndarray, shape (...)
        Median of the readings kept (not flagged, not NaN) [unit]; NaN when none is kept.
    median : ndarray, shape (...)
        Median of all non-missing readings (the z reference) [unit].
    z : ndarray, shape (..., k)
        Scores (NaN for missing readings) [-].
    flagged : bool ndarray, shape (..., k)
        ``|z| > z_threshold``.
    n_used : int ndarray, shape (...)
        Number of readings in ``aggregate``.
    """

    aggregate: NDArray[np.float64]
    median: NDArray[np.float64]
    z: NDArray[np.float64]
    flagged: NDArray[np.bool_]
    n_used: NDArray[np.int64]


def _nanmedian(x: NDArray[np.float64]) -> NDArray[np.float64]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices give NaN, as intended
        return np.nanmedian(x, axis=-1)


def cross_sensor_check(
    readings: ArrayLike, *, sigma: ArrayLike, z_threshold: float = Z_THRESHOLD
) -> CrossCheck:
    """Median and z-score rule over co-located sensors (paper, Section II-A).

    Parameters
    ----------
    readings : array_like, shape (..., k)
        Readings of the ``k >= 2`` sensors of one group [unit]; NaN = missing.
    sigma : array_like, broadcastable to readings
        Stated standard uncertainty of each reading [unit] (e.g.
        :meth:`twin.sensors.measurement.ZoneSensors.standard_uncertainty`), > 0.
    z_threshold : float
        Flag when ``|z|`` exceeds this [-]; 2.5 in the paper.

    Returns
    -------
    CrossCheck
    """
    x = np.asarray(readings, dtype=float)
    if x.ndim < 1 or x.shape[-1] < 2:
        raise DomainError(
            f"cross_sensor_check: expected readings of shape (..., k) with k >= 2 co-located "
            f"sensors, found shape {x.shape}"
        )
    s = np.broadcast_to(np.asarray(sigma, dtype=float), x.shape)
    if np.any(~(s > 0)):
        raise DomainError("cross_sensor_check: expected sigma > 0 for every reading, found <= 0 or NaN")
    if not z_threshold > 0:
        raise DomainError(f"z_threshold: expected > 0, found {z_threshold}")
    med = _nanmedian(x)
    z = (x - med[..., None]) / s
    with np.errstate(invalid="ignore"):
        flagged = np.abs(z) > z_threshold
    kept = np.where(flagged | np.isnan(x), np.nan, x)
    agg = _nanmedian(kept)
    n_used = np.sum(~np.isnan(kept), axis=-1).astype(np.int64)
    return CrossCheck(aggregate=agg, median=med, z=z, flagged=flagged, n_used=n_used)


def peer_groups(points: Sequence[SensorPoint]) -> dict[str, list[int]]:
    """Groups of co-located sensors of the same quantity in a zone, with two or more members.

    Keys are the quantity (``"air_t"``), or ``"{quantity}_{role}"`` for solution sensors whose
    supply and drain measure different water; values are column indices into the zone's points.
    """
    groups: dict[str, list[int]] = {}
    for i, p in enumerate(points):
        key = f"{p.quantity}_{p.role}" if p.role else p.quantity
        groups.setdefault(key, []).append(i)
    return {k: v for k, v in groups.items() if len(v) >= 2}
