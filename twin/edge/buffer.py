"""Rolling local MCAP buffer of an edge agent.

Every published message is also written to a segment file through
:class:`twin.telemetry.writer.TelemetryWriter` (chunked, zstd, indexed), with the agent's
sequence numbers, so a segment holds exactly the bytes that went out on Zenoh.

Policy
------
- The open segment is written as ``<facility>_<index>.mcap.part`` and renamed to
  ``<facility>_<index>.mcap`` when it is complete (summary and footer written). It is closed
  when its file reaches ``segment_bytes`` or when its uncompressed messages reach
  ``raw_segment_bytes`` (which bounds the memory of the open segment's index). Chunks are
  ``min(segment_bytes / 4, 128 KiB)`` uncompressed. Each segment repeats the zones' point
  catalogues (channel metadata, ~0.3 MB for 30 zones of 60 points), so segments should be
  megabytes, not kilobytes.
- After a segment closes, the oldest closed segments are deleted, each with a WARNING log line
  on logger ``twin.edge.buffer``, until closed segments plus one open segment fit in
  ``max_bytes``. The total on disk is thus at most ``max_bytes`` plus one compressed chunk.
- History is served from the closed segments (read through their chunk index, re-encoded with
  the telemetry encoder: byte-identical) and from the open segment's in-memory index.
- On start, complete segments of the facility already in the folder are adopted (an edge that
  restarts keeps its history) and sequence numbers continue after theirs; ``.part`` files left
  by a crash have no summary and are deleted with a log line.
"""

from __future__ import annotations

import logging
import os
import re
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Iterator, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from twin.errors import TwinError
from twin.telemetry.errors import TelemetryError
from twin.telemetry.reader import open_telemetry
from twin.telemetry.schema import FaultLabel, Layout, PointInfo, encode_block, make_layout
from twin.telemetry.writer import TelemetryWriter

log = logging.getLogger("twin.edge.buffer")

GENERATOR_VERSION = "canopy-edge/0.1"
MAX_CHUNK_BYTES = 128 * 1024
"""Largest uncompressed MCAP chunk of a segment [bytes] (``segment_bytes / 4`` when smaller):
small enough that a crash loses little and history seeks decompress little."""


class EdgeBufferError(TwinError, OSError):
    """The local buffer could not be written or read."""


@dataclass
class _Open:
    path: Path
    file: IO[bytes]
    writer: TelemetryWriter
    index: int
    raw_bytes: int = 0
    t_min: int = 1 << 63
    t_max: int = -1
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)


class RollingBuffer:
    """Bounded, segmented MCAP buffer of one facility.

    Parameters
    ----------
    directory : str or Path
        Folder of the segments (created).
    facility_id : str
    zones : mapping of str to sequence of PointInfo
        Point catalogue per zone.
    max_bytes : int
        Bound of the total size of the segments [bytes].
    segment_bytes : int, optional
        File size at which a segment is closed [bytes]; default ``max_bytes // 8``, at most
        ``max_bytes // 2``.
    raw_segment_bytes : int, optional
        Uncompressed message bytes at which a segment is closed; default
        ``8 * segment_bytes``.
    fleet : str
    seed : int
        Written into each segment's ``canopy`` metadata record.
    faults : sequence of FaultLabel
        Ground-truth labels; each segment's ``/faults`` channel gets those whose window
        overlaps the segment's samples.
    """

    def __init__(
        self,
        directory: str | os.PathLike[str],
        *,
        facility_id: str,
        zones: Mapping[str, Sequence[PointInfo]],
        max_bytes: int,
        segment_bytes: int | None = None,
        raw_segment_bytes: int | None = None,
        fleet: str = "",
        seed: int = 0,
        faults: Sequence[FaultLabel] = (),
    ) -> None:
        if max_bytes < 2 * 16384:
            raise EdgeBufferError(f"max_bytes: expected >= {2 * 16384} bytes, found {max_bytes}")
        seg = max_bytes // 8 if segment_bytes is None else int(segment_bytes)
        if not 4096 <= seg <= max_bytes // 2:
            raise EdgeBufferError(
                f"segment_bytes: expected within [4096, max_bytes // 2 = {max_bytes // 2}], found {seg}"
            )
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.facility_id = facility_id
        self.zones = {z: tuple(p) for z, p in zones.items()}
        self.layouts: dict[str, Layout] = {
            z: make_layout(facility_id=facility_id, zone_id=z, n_points=len(p)) for z, p in self.zones.items()
        }
        self.max_bytes = int(max_bytes)
        self.segment_bytes = seg
        self.raw_segment_bytes = 8 * seg if raw_segment_bytes is None else int(raw_segment_bytes)
        self.chunk_bytes = max(4096, min(seg // 4, MAX_CHUNK_BYTES))
        self.fleet = fleet
        self.seed = seed
        self.faults = tuple(faults)
        self.timebase: dict[str, str] | None = None
        """A simulated run's timebase declaration (:meth:`twin.telemetry.timebase.Timebase.metadata`),
        written as the ``canopy.timebase`` metadata record of every segment opened after it is set."""
        self._lock = threading.RLock()
        self._closed: list[tuple[int, Path, int]] = []  # (index, path, size)
        self._open: _Open | None = None
        self.dropped_segments: list[Path] = []
        self.next_sequence: dict[str, int] = {z: 0 for z in self.zones}
        self._adopt()

    # ------------------------------------------------------------------ start-up

    def _pattern(self) -> re.Pattern[str]:
        return re.compile(rf"^{re.escape(self.facility_id)}_(\d{{8}})\.mcap(\.part)?$")

    def _adopt(self) -> None:
        pat = self._pattern()
        found: list[tuple[int, Path]] = []
        for p in sorted(self.directory.iterdir()):
            m = pat.match(p.name)
            if not m:
                continue
            if m.group(2):
                log.warning("deleted incomplete buffer segment %s (no summary: writer did not finish)", p)
                p.unlink(missing_ok=True)
                continue
            found.append((int(m.group(1)), p))
        for idx, p in sorted(found):
            try:
                tf = open_telemetry(p)
            except (TelemetryError, OSError, ValueError) as exc:
                log.warning("ignored unreadable buffer segment %s: %s", p, exc)
                continue
            try:
                for z in self.zones:
                    if z in tf.zones:
                        b = tf.read_zone_batch(z)
                        if b.sequence.size:
                            self.next_sequence[z] = max(self.next_sequence[z], int(b.sequence.max()) + 1)
            finally:
                tf.close()
            self._closed.append((idx, p, p.stat().st_size))
        self._next_index = max([i for i, _ in found], default=-1) + 1
        self._enforce(reserve=0)

    # ------------------------------------------------------------------ writing

    @property
    def total_bytes(self) -> int:
        """Bytes on disk: closed segments plus the open one [bytes]."""
        with self._lock:
            n = sum(s for _, _, s in self._closed)
            if self._open is not None:
                n += self._open.file.tell()
            return n

    @property
    def segments(self) -> list[Path]:
        """Closed segments, oldest first."""
        with self._lock:
            return [p for _, p, _ in self._closed]

    def _new_segment(self) -> _Open:
        idx = self._next_index
        self._next_index += 1
        path = self.directory / f"{self.facility_id}_{idx:08d}.mcap.part"
        f = open(path, "wb")
        w = TelemetryWriter(
            f, facility_id=self.facility_id, fleet=self.fleet, seed=self.seed,
            generator_version=GENERATOR_VERSION, chunk_size=self.chunk_bytes, timebase=self.timebase,
        )
        for z, pts in self.zones.items():
            # the agent's numbers continue across segments
            w.add_zone(z, pts, first_sequence=self.next_sequence[z])
        return _Open(path=path, file=f, writer=w, index=idx)

    def append(
        self,
        zone_id: str,
        *,
        t_ns: int,
        sequence: int,
        values: NDArray[np.floating],
        quality: NDArray[np.integer],
        message: bytes,
    ) -> None:
        """Buffer one zone sample; ``message`` is its encoded bytes (as published)."""
        with self._lock:
            if int(sequence) != self.next_sequence.get(zone_id):
                raise EdgeBufferError(
                    f"zone {zone_id!r}: expected the next sequence number "
                    f"{self.next_sequence.get(zone_id)}, found {sequence} (sequence numbers of a "
                    "zone are contiguous)"
                )
            if self._open is None:
                self._open = self._new_segment()
            o = self._open
            o.writer.write(zone_id, t_ns, values, quality=quality)
            o.messages.setdefault(zone_id, []).append((int(t_ns), message))
            o.raw_bytes += len(message)
            o.t_min = min(o.t_min, int(t_ns))
            o.t_max = max(o.t_max, int(t_ns))
            self.next_sequence[zone_id] = int(sequence) + 1
            if o.raw_bytes >= self.raw_segment_bytes or o.file.tell() >= self.segment_bytes:
                self._roll()

    def _roll(self) -> None:
        o = self._open
        if o is None:
            return
        for lab in self.faults:
            if lab.zone_id in self.zones and lab.start_ns <= o.t_max and lab.end_ns >= o.t_min:
                o.writer.add_fault(lab)
        o.writer.close()
        o.file.close()
        final = o.path.with_name(o.path.name[: -len(".part")])
        os.replace(o.path, final)
        self._closed.append((o.index, final, final.stat().st_size))
        self._open = None
        self._enforce(reserve=self.segment_bytes)

    def _enforce(self, *, reserve: int) -> None:
        while self._closed and sum(s for _, _, s in self._closed) + reserve > self.max_bytes:
            idx, p, size = self._closed.pop(0)
            p.unlink(missing_ok=True)
            self.dropped_segments.append(p)
            log.warning(
                "dropped oldest buffer segment %s (%d bytes) to keep the buffer of %s under %d bytes",
                p.name, size, self.facility_id, self.max_bytes,
            )

    def flush(self) -> None:
        """Close the open segment now (it becomes a complete, readable file)."""
        with self._lock:
            self._roll()

    def close(self) -> None:
        """Close the open segment; the buffer keeps its files."""
        self.flush()

    # ------------------------------------------------------------------ reading

    def query(
        self, *, zone: str | None = None, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[tuple[str, bytes]]:
        """Buffered messages with ``start_ns <= t < end_ns`` [ns], per zone in time order.

        Yields ``(zone_id, message bytes)``. Segments deleted meanwhile are skipped.
        """
        zones = list(self.zones) if zone is None else [zone]
        for z in zones:
            if z not in self.zones:
                raise EdgeBufferError(f"zone {z!r}: expected one of {sorted(self.zones)}")
        lo = 0 if start_ns is None else int(start_ns)
        hi = (1 << 64) if end_ns is None else int(end_ns)
        with self._lock:
            closed = [p for _, p, _ in self._closed]
            mem = {z: list(self._open.messages.get(z, [])) for z in zones} if self._open else {}
        per_zone: dict[str, list[bytes]] = {z: [] for z in zones}
        for p in closed:
            try:
                tf = open_telemetry(p)
            except (FileNotFoundError, TelemetryError):
                continue
            try:
                batches = tf.read_zones([z for z in zones if z in tf.zones], lo, hi)
            finally:
                tf.close()
            for z, b in batches.items():
                if b.t_ns.size:
                    rows = encode_block(self.layouts[z], t_ns=b.t_ns, sequence=b.sequence,
                                        values=b.values, quality=b.quality)
                    per_zone[z].extend(r.tobytes() for r in rows)
        for z in zones:
            per_zone[z].extend(m for t, m in mem.get(z, []) if lo <= t < hi)
            for m in per_zone[z]:
                yield z, m
