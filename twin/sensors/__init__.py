"""Sensor measurement model, fault injection with ground truth, and the cross-sensor check.

- :mod:`twin.sensors.measurement`: accuracy -> noise and bias, interface quantisation
  (:class:`ZoneSensors`), point catalogue for telemetry (:func:`point_infos`).
- :mod:`twin.sensors.faults`: seeded fault schedule (:func:`draw_fault_schedule`), sensor fault
  injection (:class:`FaultInjector`), equipment/process disturbance series
  (:func:`disturbance_series`).
- :mod:`twin.sensors.crosscheck`: the paper's median + z-score rule (:func:`cross_sensor_check`).
- :mod:`twin.sensors.simulate`: the whole chain for one zone (:class:`SensorSimulator`).
"""

from twin.sensors.crosscheck import Z_THRESHOLD, CrossCheck, cross_sensor_check, peer_groups
from twin.sensors.faults import (
    EVENT_KINDS,
    SENSOR_KINDS,
    Disturbances,
    Fault,
    FaultInjector,
    FaultKind,
    FaultRates,
    disturbance_series,
    draw_fault_schedule,
    faults_to_json,
)
from twin.sensors.measurement import (
    ADC_BITS,
    BIAS_FRACTION,
    COVERAGE_FACTOR,
    REGISTER_RESOLUTION,
    ZoneSensors,
    accuracy_to_sigma,
    point_infos,
    true_vector,
    zone_stream_seed,
)
from twin.sensors.simulate import SensorSimulator

__all__ = [
    "ADC_BITS", "BIAS_FRACTION", "COVERAGE_FACTOR", "EVENT_KINDS", "REGISTER_RESOLUTION",
    "SENSOR_KINDS", "Z_THRESHOLD", "CrossCheck", "Disturbances", "Fault", "FaultInjector",
    "FaultKind", "FaultRates", "SensorSimulator", "ZoneSensors", "accuracy_to_sigma",
    "cross_sensor_check", "disturbance_series", "draw_fault_schedule", "faults_to_json",
    "peer_groups", "point_infos", "true_vector", "zone_stream_seed",
]
