"""Calibrated twins: fit a facility twin's physical parameters to its recorded telemetry.

:func:`calibrate` (:mod:`twin.calibration.fit`) replays a recorded window in closed loop
(:mod:`twin.calibration.replay`: the facility's own controller in the loop, many parameter
variants in one batch kernel call), fits the chosen :data:`twin.physics.PARAM_SPECS` parameters
with bounded least squares, and reports posterior uncertainty, an ensemble, the parameters the
data could not identify and held-out errors. :mod:`twin.calibration.truth` builds truth-known
cases on the simulated fleet. See ``docs/calibration.md``.
"""

from .fit import DEFAULT_PARAMS, INFORMED_BY, CalibrationError, CalibrationResult, calibrate
from .observations import CHANNELS, Observations, zone_channels
from .replay import ClosedLoopReplay

__all__ = ["CHANNELS", "ClosedLoopReplay", "CalibrationError", "CalibrationResult", "DEFAULT_PARAMS",
           "INFORMED_BY", "Observations", "calibrate", "zone_channels"]
