"""The wire contract in one module: keys, selectors, topic filters and the telemetry attachment."""

from __future__ import annotations

import pytest

from twin.telemetry.errors import TelemetryError
from twin.telemetry.keyspace import (ATTACHMENT_REAL, ATTACHMENT_SEQ, ATTACHMENT_SIM, ack_key, declares_timebase,
                                     history_attachment, history_key, history_selector, mqtt_topic_filters,
                                     pack_attachment, parse_attachment, parse_telemetry_key, publish_ns, recipe_key,
                                     telemetry_key, telemetry_key_exprs)
from twin.telemetry.schema import encode_zone_sample
from twin.telemetry.timebase import Timebase, TimebaseError


def test_keys_selectors_and_filters() -> None:
    assert telemetry_key("gh-1", "bay_2") == "canopy/gh-1/bay_2/telemetry"
    assert (history_key("gh-1"), recipe_key("gh-1"), ack_key("gh-1")) == (
        "canopy/gh-1/history", "canopy/gh-1/recipe", "canopy/gh-1/ack")
    assert history_selector("gh-1", zone="z1", start_ns=5, end_ns=9) == "canopy/gh-1/history?zone=z1;start=5;end=9"
    assert history_selector("gh-1", end_ns=9) == "canopy/gh-1/history?end=9"
    assert history_selector("gh-1") == "canopy/gh-1/history"
    assert telemetry_key_exprs() == ["canopy/*/*/telemetry"]
    assert telemetry_key_exprs(["b", "a"]) == ["canopy/a/*/telemetry", "canopy/b/*/telemetry"]
    assert mqtt_topic_filters() == ["canopy/+/+/telemetry"]
    assert mqtt_topic_filters(["b", "a"]) == ["canopy/a/+/telemetry", "canopy/b/+/telemetry"]
    assert parse_telemetry_key(telemetry_key("f", "z")) == ("f", "z")
    for bad in ("canopy/f/telemetry", "canopy/f//telemetry", "other/f/z/telemetry", "canopy/f/z/history"):
        assert parse_telemetry_key(bad) is None
    with pytest.raises(TelemetryError):
        telemetry_key("a/b", "z")


def test_attachment_round_trip_and_refusals() -> None:
    tb = Timebase.new(speed=60.0, sim_epoch_ns=10, wall_epoch_ns=20)
    seq_only, real, sim = pack_attachment(7), pack_attachment(7, 123), pack_attachment(7, 123, tb)
    assert (len(seq_only), len(real), len(sim)) == (ATTACHMENT_SEQ, ATTACHMENT_REAL, ATTACHMENT_SIM)
    assert parse_attachment(None) == parse_attachment(seq_only) == (-1, None)
    assert parse_attachment(real) == (123, None)
    assert parse_attachment(sim) == (123, tb)
    assert (publish_ns(None), publish_ns(seq_only), publish_ns(real), publish_ns(sim)) == (-1, -1, 123, 123)
    assert not declares_timebase(real) and not declares_timebase(seq_only) and declares_timebase(sim)
    bad = bytearray(sim)
    bad[12:16] = b"XXXX"
    with pytest.raises(TimebaseError, match="magic"):
        parse_attachment(bytes(bad))
    with pytest.raises(TimebaseError, match="found 5 bytes"):
        parse_attachment(b"12345")
    msg = encode_zone_sample(facility_id="f", zone_id="z", t_ns=1, sequence=41, values=[1.0])
    assert history_attachment(msg) == pack_attachment(41)
