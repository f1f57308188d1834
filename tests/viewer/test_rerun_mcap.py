"""Our MCAP telemetry files open in Rerun's own MCAP importer: ``rerun mcap convert -d protobuf``
turns each zone channel into an entity whose rows hold the decoded message, values as a packed
array equal to what :mod:`twin.telemetry.reader` reads."""

from __future__ import annotations

import os
import subprocess

import numpy as np

from twin.telemetry.reader import open_telemetry
from viewer.cli_export import rerun_cli_path
from viewer.sample_files import write_sample_telemetry

T0 = 1_748_822_400 * 10**9


def test_rerun_mcap_convert_decodes_the_zone_channel(tmp_path):
    from rerun.chunk import RrdReader

    src = tmp_path / "fac.mcap"
    written = write_sample_telemetry(src, facility_id="fac", zones=["z1", "z2"], t0_ns=T0, n=30, nan_every=4)
    out = tmp_path / "fac.rrd"
    r = subprocess.run([str(rerun_cli_path()), "mcap", "convert", "-d", "protobuf", "--application-id", "canopy",
                        str(src), "-o", str(out)], capture_output=True, text=True, timeout=60,
                       env={**os.environ, "RERUN_ANALYTICS": "0"})
    assert r.returncode == 0, r.stderr
    assert out.is_file() and out.stat().st_size > 0
    rows: dict[str, list] = {}
    for ch in RrdReader(out).stream():
        rb = ch.to_record_batch()
        if "canopy.ZoneTelemetry:message" in rb.schema.names:
            rows.setdefault(ch.entity_path, []).extend(
                m for batch in rb.column("canopy.ZoneTelemetry:message").to_pylist() for m in batch)
    assert set(rows) == {"/fac/z1/telemetry", "/fac/z2/telemetry"}
    with open_telemetry(src) as tf:
        ours = tf.read_zone_batch("z2")
    msgs = sorted(rows["/fac/z2/telemetry"], key=lambda m: m["t_ns"])
    assert len(msgs) == 30 and [m["t_ns"] for m in msgs] == ours.t_ns.tolist()
    assert all(m["zone_id"] == "z2" and m["facility_id"] == "fac" for m in msgs)
    vals = np.array([m["values"] for m in msgs], dtype=np.float32)
    np.testing.assert_array_equal(vals, ours.values)
    np.testing.assert_array_equal(vals, written["z2"][1])
