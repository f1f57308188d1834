"""Canopy telemetry: message layout, MCAP writer, reader and validator.

See ``docs/telemetry.md`` for the byte layout, channels, metadata and the Zenoh key space.
"""

from twin.telemetry.errors import TelemetryError, TelemetryFormatError
from twin.telemetry.reader import TelemetryFile, open_telemetry
from twin.telemetry.schema import (
    QUALITY_DEVICE_FAULT,
    QUALITY_ESTIMATED,
    QUALITY_MISSING,
    QUALITY_OUT_OF_RANGE,
    QUALITY_STALE,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    FaultLabel,
    PointInfo,
    ZoneBatch,
    ZoneSample,
    catalogue_from_json,
    catalogue_to_json,
    decode_batch,
    decode_many,
    decode_zone_sample,
    encode_zone_sample,
)
from twin.telemetry.validate import Problem, check_file
from twin.telemetry.writer import TelemetryWriter, telemetry_topic

__all__ = [
    "QUALITY_DEVICE_FAULT", "QUALITY_ESTIMATED", "QUALITY_MISSING", "QUALITY_OUT_OF_RANGE",
    "QUALITY_STALE", "SCHEMA_NAME", "SCHEMA_VERSION", "FaultLabel", "PointInfo", "Problem",
    "TelemetryError", "TelemetryFile", "TelemetryFormatError", "TelemetryWriter", "ZoneBatch",
    "ZoneSample", "catalogue_from_json", "catalogue_to_json", "check_file", "decode_batch",
    "decode_many", "decode_zone_sample", "encode_zone_sample", "open_telemetry", "telemetry_topic",
]
