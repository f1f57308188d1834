"""Rows of the archive index (``archive_channels``, ``ingest_events``) that both the file pipeline
(:mod:`backend.ingest.pipeline`) and the live segment archiving (:mod:`backend.ingest.live.segments`)
write, built in one place so both index an archived file the same way."""

from __future__ import annotations

from typing import Any

from twin.telemetry.schema import QUALITY_DEVICE_FAULT, QUALITY_OUT_OF_RANGE, QUALITY_STALE, SCHEMA_NAME

QUALITY_FLAGS = {"stale": QUALITY_STALE, "out_of_range": QUALITY_OUT_OF_RANGE, "device_fault": QUALITY_DEVICE_FAULT}
"""Quality bits indexed as ``quality`` events (code -> bit): one event per flagged point and file."""


def channel_row(*, object_id: int, channel_id: int, topic: str, message_count: int, start_ns: int | None,
                end_ns: int | None, zone_id: int | None, message_encoding: str = "protobuf",
                schema_name: str = SCHEMA_NAME, schema_encoding: str = "protobuf") -> dict[str, Any]:
    """An ``archive_channels`` row (defaults: a Canopy telemetry channel)."""
    return dict(object_id=object_id, channel_id=channel_id, topic=topic, message_encoding=message_encoding,
                schema_name=schema_name, schema_encoding=schema_encoding, message_count=message_count,
                start_ns=start_ns, end_ns=end_ns, zone_id=zone_id)


def quality_flag_event(*, object_id: int, facility_id: str, zone_id: int, point_id: int, point_name: str, code: str,
                       start_ns: int, end_ns: int, sample_count: int) -> dict[str, Any]:
    """An ``ingest_events`` row: a point's samples of a file that carry the quality bit ``code``
    (:data:`QUALITY_FLAGS`), first to last."""
    return dict(object_id=object_id, facility_id=facility_id, zone_id=zone_id, point_id=point_id, kind="quality",
                code=code, start_ns=start_ns, end_ns=end_ns, sample_count=sample_count,
                detail={"point": point_name})
