"""One zone's sensors end to end: true values -> sensed -> faults -> interface -> readings."""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.sensors.faults import Fault, FaultInjector
from twin.sensors.measurement import ADC_BITS, BIAS_FRACTION, COVERAGE_FACTOR, ZoneSensors, point_infos
from twin.spec.sensors import SensorPoint
from twin.telemetry.schema import PointInfo


class SensorSimulator:
    """Readings of one zone's sensors, with injected faults.

    The pipeline per sample is :meth:`ZoneSensors.sense` (bias, noise) ->
    :meth:`FaultInjector.apply` (sensor faults, inside their windows) ->
    :meth:`ZoneSensors.digitise` (interface quantisation, saturation flags).

    Parameters
    ----------
    points : sequence of SensorPoint
        The zone's points, in catalogue order.
    zone_id : str
    seed : int
        Seeds biases and noise (the fault schedule is drawn separately by
        :func:`twin.sensors.faults.draw_fault_schedule`).
    faults : sequence of Fault
        The zone's faults (equipment/process faults are ignored here).
    coverage_factor, bias_fraction, adc_bits
        See :class:`ZoneSensors`.
    """

    def __init__(
        self,
        points: Sequence[SensorPoint],
        *,
        zone_id: str,
        seed: int,
        faults: Sequence[Fault] = (),
        coverage_factor: float = COVERAGE_FACTOR,
        bias_fraction: float = BIAS_FRACTION,
        adc_bits: int = ADC_BITS,
    ) -> None:
        self.sensors = ZoneSensors(
            points, zone_id=zone_id, seed=seed, coverage_factor=coverage_factor,
            bias_fraction=bias_fraction, adc_bits=adc_bits,
        )
        self.faults = tuple(f for f in faults if f.zone_id == zone_id)
        self.injector = FaultInjector(self.faults, self.sensors.names)

    @property
    def catalogue(self) -> list[PointInfo]:
        """Telemetry point catalogue of the zone."""
        return point_infos(self.sensors.points)

    def read(self, t_ns: ArrayLike, true_values: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
        """Readings and quality flags at times ``t_ns`` [ns] of true values, shape (n,) or (m, n)."""
        raw = self.sensors.sense(true_values)
        return self.sensors.digitise(self.injector.apply(t_ns, raw))
