"""Write Canopy telemetry MCAP files.

One file holds one facility. Per zone, one channel ``/<facility>/<zone>/telemetry`` with the
protobuf schema ``canopy.ZoneTelemetry`` and the point catalogue in its metadata; one
``/faults`` channel (JSON) with ground-truth fault labels; the facility spec as an attachment
``facility.toml`` (``application/toml``); a metadata record ``canopy`` with facility id, fleet,
generator version and seed; for a simulated run's edge buffer, a record ``canopy.timebase``
(its declared clock, ``twin.telemetry.timebase``). The file is chunked, zstd-compressed, indexed, with a summary
section (statistics, repeated schemas and channels, chunk/attachment/metadata indexes, summary
offsets) and a data-section CRC. Layout details: ``docs/telemetry.md``.

Records are written by :class:`twin.telemetry._chunk.McapBlockWriter`, which builds each block of
a zone's messages as one numpy array of MCAP Message records (the mcap library's per-message
``Writer.add_message`` was ~90 % of a fleet-day's generation time).

The bytes of each telemetry message are exactly what a Zenoh sample on
``canopy/<facility>/<zone>/telemetry`` carries (:mod:`twin.telemetry.keyspace`).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from twin.telemetry._chunk import McapBlockWriter
from twin.telemetry.errors import TelemetryError, TelemetryFormatError
from twin.telemetry.schema import (
    FAULT_JSON_SCHEMA,
    FAULT_SCHEMA_NAME,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    FaultLabel,
    Layout,
    PointInfo,
    catalogue_to_json,
    check_id,
    encode_block,
    file_descriptor_set,
    make_layout,
)

FAULTS_TOPIC = "/faults"
SPEC_ATTACHMENT_NAME = "facility.toml"
SPEC_MEDIA_TYPE = "application/toml"
METADATA_NAME = "canopy"
TIMEBASE_METADATA_NAME = "canopy.timebase"
"""Metadata record of a simulated run's declared clock (``twin.telemetry.timebase``): run_id, speed,
sim_epoch_ns, wall_epoch_ns."""
DEFAULT_CHUNK_SIZE = 4 * 1024 * 1024
"""Uncompressed chunk size target [bytes]: large enough for zstd to find the repetition between
consecutive samples, small enough that a time seek decompresses little it does not need."""


def telemetry_topic(facility_id: str, zone_id: str) -> str:
    """MCAP topic of a zone's telemetry: ``/<facility>/<zone>/telemetry``."""
    return f"/{check_id(facility_id, what='facility_id')}/{check_id(zone_id, what='zone_id')}/telemetry"


@dataclass(frozen=True, slots=True)
class _Zone:
    channel_id: int
    layout: Layout
    points: tuple[PointInfo, ...]


class TelemetryWriter:
    """Writer of one facility's telemetry MCAP file.

    Parameters
    ----------
    path : str or Path or binary file object
        Output; a path is created/truncated and closed by :meth:`close`.
    facility_id : str
        Facility identifier ([A-Za-z0-9_-], 1..64 characters).
    fleet : str
        Fleet name the facility belongs to (``""`` for none).
    seed : int
        Seed of the generator run, so the file is reproducible.
    generator_version : str
        Version of the generating software.
    spec_toml : bytes, optional
        Facility spec (TOML), stored as the attachment ``facility.toml``.
    chunk_size : int
        Target uncompressed chunk size [bytes].
    compression : {"zstd", "lz4", "none"}
        Chunk compression; zstd unless there is a reason.
    timebase : mapping of str to str, optional
        A simulated run's declared clock, written as the metadata record ``canopy.timebase``
        (:meth:`twin.telemetry.timebase.Timebase.metadata`); absent for real-time data.
    attachments : mapping of name to (media type, bytes), optional
        Further attachments (written in name order, log/create time 0: deterministic bytes), e.g.
        the legacy CSV importer's ``legacy-records.json``.

    Notes
    -----
    Log times per channel must not decrease (readers seek by time); :meth:`write` and
    :meth:`write_block` raise :class:`TelemetryFormatError` otherwise. Fault labels are buffered
    and written, sorted by start time, on :meth:`close`. Usable as a context manager.
    """

    def __init__(
        self,
        path: str | os.PathLike[str] | IO[bytes],
        *,
        facility_id: str,
        fleet: str,
        seed: int,
        generator_version: str,
        spec_toml: bytes | None = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "zstd",
        timebase: Mapping[str, str] | None = None,
        attachments: Mapping[str, tuple[str, bytes]] | None = None,
    ) -> None:
        self.facility_id = check_id(facility_id, what="facility_id")
        comp = {"zstd": "zstd", "lz4": "lz4", "none": ""}
        if compression not in comp:
            raise TelemetryFormatError(
                f"compression: expected one of {sorted(comp)}, found {compression!r}"
            )
        if not isinstance(seed, int):
            raise TelemetryFormatError(f"seed: expected int, found {type(seed).__name__}")
        if spec_toml is not None and not isinstance(spec_toml, (bytes, bytearray)):
            raise TelemetryFormatError(
                f"spec_toml: expected bytes or None, found {type(spec_toml).__name__}"
            )
        if isinstance(path, (str, os.PathLike)):
            self._file: IO[bytes] = open(Path(path), "wb")
            self._owns_file = True
        else:
            self._file = path
            self._owns_file = False
        self._mcap = McapBlockWriter(self._file, chunk_size=chunk_size, compression=comp[compression])  # type: ignore[arg-type]
        self._mcap.start(profile="", library=f"canopy-telemetry/{generator_version}")
        self._schema_id = self._mcap.register_schema(
            name=SCHEMA_NAME, encoding="protobuf", data=file_descriptor_set()
        )
        self._fault_schema_id = self._mcap.register_schema(
            name=FAULT_SCHEMA_NAME,
            encoding="jsonschema",
            data=json.dumps(FAULT_JSON_SCHEMA, sort_keys=True).encode(),
        )
        self._fault_channel = self._mcap.register_channel(
            topic=FAULTS_TOPIC,
            message_encoding="json",
            schema_id=self._fault_schema_id,
            metadata={"canopy.facility_id": self.facility_id},
        )
        self._mcap.add_metadata(
            METADATA_NAME,
            {
                "facility_id": self.facility_id,
                "fleet": str(fleet),
                "generator_version": str(generator_version),
                "seed": str(seed),
                "schema_version": str(SCHEMA_VERSION),
            },
        )
        if timebase is not None:  # a simulated run's declared clock (twin.telemetry.timebase)
            self._mcap.add_metadata(TIMEBASE_METADATA_NAME, {str(k): str(v) for k, v in timebase.items()})
        if spec_toml is not None:
            self._mcap.add_attachment(
                create_time=0, log_time=0, name=SPEC_ATTACHMENT_NAME,
                media_type=SPEC_MEDIA_TYPE, data=bytes(spec_toml),
            )
        for name, (media, data) in sorted((attachments or {}).items()):  # e.g. legacy-records.json
            if name == SPEC_ATTACHMENT_NAME:
                raise TelemetryFormatError(f"attachments: {name!r} is the spec attachment; pass spec_toml")
            self._mcap.add_attachment(create_time=0, log_time=0, name=str(name), media_type=str(media),
                                      data=bytes(data))
        self._zones: dict[str, _Zone] = {}
        self._last_t: dict[str, int] = {}
        self._next_seq: dict[str, int] = {}
        self._faults: list[FaultLabel] = []
        self._closed = False

    # ------------------------------------------------------------------ zones

    def add_zone(self, zone_id: str, points: Sequence[PointInfo], *, first_sequence: int = 0) -> int:
        """Register a zone's telemetry channel; returns the MCAP channel id.

        The catalogue is stored as JSON in channel metadata ``canopy.points``; metadata also
        holds ``canopy.facility_id``, ``canopy.zone_id``, ``canopy.schema_version`` and
        ``canopy.n_points``. The zone's messages are numbered ``first_sequence``,
        ``first_sequence + 1``, ... (mod 2**32 on the wire): a file that continues a stream (a
        rolling buffer's next segment) keeps the stream's numbers.
        """
        self._check_open()
        if isinstance(first_sequence, bool) or not isinstance(first_sequence, (int, np.integer)) or first_sequence < 0:
            raise TelemetryFormatError(f"first_sequence: expected an integer >= 0, found {first_sequence!r}")
        check_id(zone_id, what="zone_id")
        if zone_id in self._zones:
            raise TelemetryFormatError(f"add_zone: zone {zone_id!r} is already registered")
        pts = tuple(points)
        cat = catalogue_to_json(pts)
        layout = make_layout(facility_id=self.facility_id, zone_id=zone_id, n_points=len(pts))
        ch = self._mcap.register_channel(
            topic=telemetry_topic(self.facility_id, zone_id),
            message_encoding="protobuf",
            schema_id=self._schema_id,
            metadata={
                "canopy.facility_id": self.facility_id,
                "canopy.zone_id": zone_id,
                "canopy.schema_version": str(SCHEMA_VERSION),
                "canopy.n_points": str(len(pts)),
                "canopy.points": cat,
            },
        )
        self._zones[zone_id] = _Zone(channel_id=ch, layout=layout, points=pts)
        self._next_seq[zone_id] = int(first_sequence)
        return ch

    def zone_layout(self, zone_id: str) -> Layout:
        """Byte layout of a registered zone's messages."""
        return self._zone(zone_id).layout

    # ------------------------------------------------------------------ samples

    def write(
        self,
        zone_id: str,
        t_ns: int,
        values: NDArray[np.floating] | Sequence[float],
        *,
        quality: NDArray[np.integer] | Sequence[int] | None = None,
    ) -> None:
        """Write one sample of a zone (values in catalogue order and units; NaN = missing)."""
        v = np.asarray(values, dtype=np.float32).reshape(1, -1)
        q = None if quality is None else np.asarray(quality).reshape(1, -1)
        self.write_block(zone_id, np.array([int(t_ns)], dtype=np.int64), v, quality=q)

    def write_block(
        self,
        zone_id: str,
        t_ns: NDArray[np.integer] | Sequence[int],
        values: NDArray[np.floating],
        *,
        quality: NDArray[np.integer] | None = None,
    ) -> None:
        """Write many samples of one zone; encoding is vectorised.

        Parameters
        ----------
        zone_id : str
        t_ns : int array, shape (n,)
            Sample times [ns] since the Unix epoch, non-decreasing and not before the zone's
            previous sample.
        values : float array, shape (n, n_points)
        quality : uint8 array, shape (n, n_points), optional
        """
        self._check_open()
        zone = self._zone(zone_id)
        t = np.asarray(t_ns, dtype=np.int64)
        if t.ndim != 1:
            raise TelemetryFormatError(f"t_ns: expected a 1-D array, found shape {t.shape}")
        n = t.size
        if n == 0:
            return
        if np.any(np.diff(t) < 0):
            i = int(np.flatnonzero(np.diff(t) < 0)[0])
            raise TelemetryFormatError(
                f"t_ns: expected non-decreasing times, found t[{i + 1}]={int(t[i + 1])} < "
                f"t[{i}]={int(t[i])}"
            )
        last = self._last_t.get(zone_id)
        if last is not None and t[0] < last:
            raise TelemetryFormatError(
                f"t_ns: zone {zone_id!r}: expected >= previous sample {last}, found {int(t[0])}"
            )
        seq0 = self._next_seq[zone_id]
        seq = (np.arange(seq0, seq0 + n, dtype=np.int64)) & 0xFFFFFFFF
        rows = encode_block(zone.layout, t_ns=t, sequence=seq, values=values, quality=quality)
        self._mcap.add_messages(zone.channel_id, log_time=t, sequence=seq, data=rows)
        self._last_t[zone_id] = int(t[-1])
        self._next_seq[zone_id] = seq0 + n

    # ------------------------------------------------------------------ faults

    def add_fault(self, label: FaultLabel) -> None:
        """Add a ground-truth fault label; written on ``/faults`` at :meth:`close`.

        The zone must be registered and every affected point must be in its catalogue.
        """
        self._check_open()
        if not isinstance(label, FaultLabel):
            raise TelemetryFormatError(f"add_fault: expected FaultLabel, found {type(label).__name__}")
        zone = self._zone(label.zone_id)
        names = {p.name for p in zone.points}
        unknown = [p for p in label.points if p not in names]
        if unknown:
            raise TelemetryFormatError(
                f"fault {label.fault_id!r}: points {unknown} are not in zone {label.zone_id!r}'s catalogue"
            )
        if any(f.fault_id == label.fault_id for f in self._faults):
            raise TelemetryFormatError(f"fault {label.fault_id!r}: duplicate fault_id")
        self._faults.append(label)

    # ------------------------------------------------------------------ end

    def close(self) -> None:
        """Write the fault labels, the summary section and the footer; close the file."""
        if self._closed:
            return
        for i, f in enumerate(sorted(self._faults, key=lambda f: (f.start_ns, f.fault_id))):
            self._mcap.add_message(self._fault_channel, log_time=f.start_ns, sequence=i, data=f.to_json())
        self._mcap.finish()
        self._closed = True
        if self._owns_file:
            self._file.close()
        else:
            self._file.flush()

    def __enter__(self) -> "TelemetryWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _zone(self, zone_id: str) -> _Zone:
        try:
            return self._zones[zone_id]
        except KeyError:
            raise TelemetryFormatError(
                f"zone {zone_id!r}: not registered; expected one of {sorted(self._zones)} "
                "(call add_zone first)"
            ) from None

    def _check_open(self) -> None:
        if self._closed:
            raise TelemetryError("TelemetryWriter: the file is already closed")
