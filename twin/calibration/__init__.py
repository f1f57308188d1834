"""Calibrated twins: fit a facility twin's physical parameters to its recorded telemetry.

:func:`calibrate` (:mod:`twin.calibration.fit`) replays a recorded window in closed loop
(:mod:`twin.calibration.replay`: the facility's own controller in the loop, many parameter
variants in one batch kernel call), fits the chosen :data:`twin.physics.PARAM_SPECS` parameters
with bounded least squares, and reports posterior uncertainty, an ensemble, the parameters the
data could not identify and held-out errors. :mod:`twin.calibration.truth` builds truth-known
cases on the simulated fleet. A record whose actuators and outdoor conditions were recorded (a
greenhouse climate computer's export imported with the legacy CSV importer) is replayed open loop
instead (:mod:`twin.calibration.openloop`); :mod:`twin.calibration.greenhouse_case` writes a
truth-known one. See ``docs/calibration.md``.
"""

from .fit import DEFAULT_PARAMS, INFORMED_BY, OPEN_LOOP_PARAMS, CalibrationError, CalibrationResult, calibrate
from .observations import CHANNELS, Observations, zone_channels
from .openloop import OpenLoopReplay, RecordedInputs
from .replay import ClosedLoopReplay

__all__ = ["CHANNELS", "ClosedLoopReplay", "CalibrationError", "CalibrationResult", "DEFAULT_PARAMS",
           "INFORMED_BY", "OPEN_LOOP_PARAMS", "Observations", "OpenLoopReplay", "RecordedInputs", "calibrate",
           "zone_channels"]
