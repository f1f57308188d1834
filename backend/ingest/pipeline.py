"""Ingest of one MCAP file: verify, archive, index, roll up, in one database transaction.

Steps (all inside one transaction, so a failure anywhere leaves no row, no rollup and no new
partition behind; the archive object is published just before the commit and removed again if
the commit fails):

1. Lock the file's sha256 (``pg_advisory_xact_lock``); if an archive row exists, answer
   ``already_ingested`` and change nothing.
2. One streaming pass (:func:`backend.ingest.scan.scan_mcap`) checks framing, CRCs and the
   summary. Canopy telemetry channels (schema ``canopy.ZoneTelemetry`` or ``canopy.*`` channel
   metadata) are checked against the Canopy schema and point catalogue; their facility must be in
   the catalogue. Their messages are decoded in batches (:func:`twin.telemetry.schema.decode_batch`,
   vectorised), checked for clock skew, filtered against the zone's stored coverage (overlap
   rule), rolled up with numpy and COPYed into a staging table.
3. Missing zones are registered from the file's ``facility.toml`` attachment, missing points
   from the channel's catalogue; existing points must agree with it.
4. Archive index rows (object, channels, zone coverage, events) are inserted, the staged rollups
   merged (:class:`backend.ingest.rollup.RollupStage`), the file stored in the archive, commit.

Overlap rule: a zone's time line belongs to the files that covered it first. A sample of a new
file whose time lies inside a coverage interval already stored for its zone (``start_ns <= t <=
end_ns``, both inclusive) is not rolled up again; the file is still archived and indexed in
full and its own coverage intervals are recorded. Coverage intervals of a file are the maximal
runs of its samples whose spacing does not exceed ``gap_factor`` × the median spacing.

Foreign files (no Canopy telemetry channel) are archived and indexed, with no rollups.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from concurrent.futures import Future, ThreadPoolExecutor
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import sqlalchemy as sa
from mcap import records as MR
from numpy.typing import NDArray
from sqlalchemy.engine import Connection, Engine

from twin.telemetry.errors import TelemetryFormatError
from twin.telemetry.schema import (
    FAULT_SCHEMA_NAME,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    FaultLabel,
    PointInfo,
    catalogue_from_json,
    check_id,
    decode_batch,
)
from twin.telemetry.writer import FAULTS_TOPIC, METADATA_NAME, SPEC_ATTACHMENT_NAME, telemetry_topic

from ..alarms import evaluate_alarms
from ..archive.store import ObjectStore, PutResult, sha256_file
from ..db.models import Facility, Point, Zone
from ..errors import UnknownFacility
from ..db.models_ingest import ArchiveChannel, ArchiveObject, IngestEvent, ZoneCoverage
from .errors import (
    CatalogueConflict,
    ClockSkew,
    EmptyFile,
    UnknownZone,
    WrongSchema,
)
from .archive_index import QUALITY_FLAGS, channel_row, quality_flag_event
from .coverage import coverage_intervals, covered, merge_intervals
from .quality import QualityPolicy, ZoneQuality, gap_events
from .rollup import DirectConflict, IncrementalRollups, RollupStage
from .scan import ChannelStats, ScanResult, scan_mcap, summary_channels

log = logging.getLogger(__name__)

NS = 1_000_000_000
_MAX_TAIL_VALUES = 4_000_000
"""Largest open minute carried between batches [values] (a minute of 1 kHz samples of 66 points);
a larger one is rolled up at once and the zone's rows merged with grouping."""
Source = Literal["upload", "cli", "live"]
Status = Literal["ingested", "already_ingested"]
_LIMITS = {"name": 64, "quantity": 64, "unit": 32, "sensor": 128}


@dataclass(frozen=True, slots=True)
class IngestPolicy:
    """Tolerances of the ingest checks.

    Parameters
    ----------
    future_tolerance_s : float
        A Canopy sample time may lie at most this far after the server clock [s] (edge clocks
        are NTP-disciplined; 300 s also absorbs an upload's transfer time).
    backstep_tolerance_s : float
        Largest backward step of log times within one Canopy channel [s]. Smaller steps (sensor
        timestamps jittering around a message boundary) are accepted and the samples re-sorted.
    gap_factor : float
        Coverage intervals split where consecutive samples are more than ``gap_factor`` × the
        median sample spacing apart [-].
    batch_values : int
        Values decoded and rolled up per batch [-]; bounds memory (about 40 bytes per value).
        Batches much smaller than a file let the rows of one batch be inserted by the server
        while the next is parsed.
    direct_copy : bool
        Stream the 1-minute rows of buckets outside stored coverage straight into ``rollup_1m``
        for zones whose points are all registered (:mod:`backend.ingest.rollup`); ``False``
        stages and upserts every row.
    quality : QualityPolicy or None
        Thresholds of the server-side data-quality checks (:mod:`backend.ingest.quality`; its
        ``gap_factor`` is replaced by this policy's); None turns the checks off.
    """

    future_tolerance_s: float = 300.0
    backstep_tolerance_s: float = 1.0
    gap_factor: float = 3.0
    batch_values: int = 262_144
    direct_copy: bool = True
    quality: QualityPolicy | None = QualityPolicy()


@dataclass
class IngestResult:
    """What one :func:`ingest_file` call did (``status`` says whether anything changed)."""

    sha256: str
    status: Status
    object_id: int
    kind: str
    facility_id: str | None
    size_bytes: int
    message_count: int
    channel_count: int
    zones: list[str] = field(default_factory=list)
    values_rolled_up: int = 0
    overlap_samples_skipped: int = 0
    rollup_rows: dict[str, int] = field(default_factory=dict)
    direct_rows: int = 0
    alarms_changed: int = 0
    events: int = 0
    quality_events: dict[str, int] = field(default_factory=dict)
    registered_zones: list[str] = field(default_factory=list)
    registered_points: int = 0
    elapsed_s: float = 0.0

    def summary(self) -> str:
        """One human-readable line."""
        if self.status == "already_ingested":
            return f"{self.sha256[:12]} already ingested (object {self.object_id})"
        what = f"{self.kind}" + (f" {self.facility_id}" if self.facility_id else "")
        return (f"{self.sha256[:12]} ingested: {what}, {self.message_count} messages, {self.channel_count} channels, "
                f"{self.values_rolled_up} values rolled up, {self.overlap_samples_skipped} overlapping samples "
                f"skipped, {self.events} events{self._quality_text()}, {self.elapsed_s:.2f} s")

    def _quality_text(self) -> str:
        if not self.quality_events:
            return ""
        return " (server quality checks: " + ", ".join(f"{n} {c}" for c, n in sorted(self.quality_events.items())) + ")"


@dataclass
class _Zone:
    ch: ChannelStats
    offset: int
    key: str
    points: list[PointInfo]
    zone_id: int | None
    cov_start: NDArray[np.int64]
    cov_end: NDArray[np.int64]
    msgs: list[bytes] = field(default_factory=list)
    logt: list[int] = field(default_factory=list)
    first_index: int = 0
    times: list[NDArray[np.int64]] = field(default_factory=list)
    max_t: int | None = None
    q_count: dict[str, NDArray[np.int64]] = field(default_factory=dict)
    q_first: dict[str, NDArray[np.int64]] = field(default_factory=dict)
    q_last: dict[str, NDArray[np.int64]] = field(default_factory=dict)
    point_ids: NDArray[np.int64] | None = None
    quality: ZoneQuality | None = None
    acc: IncrementalRollups = field(default_factory=lambda: IncrementalRollups(max_tail_values=_MAX_TAIL_VALUES))


class _Handler:
    """Scan callbacks that check Canopy channels and stage their rollups."""

    keep_attachments = frozenset({SPEC_ATTACHMENT_NAME})

    def __init__(self, conn: Connection, stage: RollupStage, policy: IngestPolicy, now_ns: int) -> None:
        self.conn = conn
        self.stage = stage
        self.policy = policy
        self.now_ns = now_ns
        self.facility: str | None = None
        self.zones: dict[int, _Zone] = {}
        self.zone_keys: dict[str, int] = {}
        self.fault_channels: set[int] = set()
        self.faults: list[FaultLabel] = []
        self.values_rolled_up = 0
        self.skipped = 0
        self._known_facility: str | None = None
        self._pre: dict[str, tuple[int | None, NDArray[np.int64], NDArray[np.int64], dict[str, tuple]]] = {}

    def prefetch(self, channels: list[MR.Channel]) -> None:
        """Before the scan, read in one round what :meth:`on_channel` needs of the Canopy zones
        the file's summary names (facility, zone locks in key order, zone ids, coverage,
        registered points): the scan then runs no query when it meets their channels, so the
        direct COPY is not paused per channel. A hint only: the channels are checked when the
        scan reaches them, and a zone not prefetched is read then."""
        zones: set[str] = set()
        facs: set[str] = set()
        for c in channels:
            md = c.metadata
            try:
                fac = check_id(md.get("canopy.facility_id"), what="canopy.facility_id")
                zone = check_id(md.get("canopy.zone_id"), what="canopy.zone_id")
            except TelemetryFormatError:
                continue
            if c.topic == telemetry_topic(fac, zone):
                facs.add(fac)
                zones.add(zone)
        if len(facs) != 1:
            return
        self.stage.load_partitions()
        fac = facs.pop()
        if self.conn.execute(sa.select(Facility.id).where(Facility.id == fac)).scalar() is None:
            return  # on_channel reports it, naming the channel
        self._known_facility = fac
        self._pre.update(self._read_zones(fac, sorted(zones)))

    def _read_zones(self, fac: str, keys: list[str]) -> dict[str, tuple[int | None, NDArray[np.int64],
                                                                         NDArray[np.int64], dict[str, tuple]]]:
        """Lock the zones ``keys`` of ``fac`` and read what the scan needs of them: ``key ->
        (zone id or None, stored coverage as sorted disjoint (starts, ends), registered points
        from :func:`_registered_rows`)``, in four statements whatever the number of zones.

        The transaction-scoped advisory locks serialise ingests of the same zone, so the coverage
        read here stays true until the commit; taken in key order (unnest keeps the array's), so
        concurrent ingests of overlapping zone sets cannot deadlock.
        """
        self.conn.execute(sa.text("SELECT count(pg_advisory_xact_lock(hashtext(k))) FROM unnest(CAST(:k AS text[])) k"),
                          {"k": [f"canopy.zone:{fac}/{k}" for k in keys]})
        ids = dict(self.conn.execute(sa.select(Zone.key, Zone.id).where(Zone.facility_id == fac,
                                                                          Zone.key.in_(keys))).all())
        cov: dict[int, list[tuple[int, int]]] = {}
        pts: dict[int, dict[str, tuple]] = {}
        if ids:
            for zid, a, b in self.conn.execute(sa.select(ZoneCoverage.zone_id, ZoneCoverage.start_ns, ZoneCoverage.end_ns)
                                               .where(ZoneCoverage.zone_id.in_(list(ids.values())))):
                cov.setdefault(zid, []).append((a, b))
            for zid, *cols in self.conn.execute(sa.text(  # arrays per zone: 6 rows, not 1,800
                    'SELECT zone_id, array_agg(name), array_agg(id), array_agg("index"), array_agg(unit), '
                    "array_agg(quantity) FROM points WHERE zone_id = ANY(:z) GROUP BY zone_id"),
                    {"z": list(ids.values())}):
                pts[zid] = _registered_rows(*cols)
        out = {}
        for k in keys:
            zid = ids.get(k)
            c = cov.get(zid, [])
            cs, ce = merge_intervals(np.array([a for a, _ in c], np.int64), np.array([b for _, b in c], np.int64))
            out[k] = (zid, cs, ce, pts.get(zid, {}))
        return out

    # -------------------------------------------------------------- channels

    def on_channel(self, ch: ChannelStats, *, offset: int) -> None:
        md = ch.metadata
        if ch.topic == FAULTS_TOPIC and ch.schema_name == FAULT_SCHEMA_NAME:
            self.fault_channels.add(ch.id)
            return
        if not (ch.schema_name == SCHEMA_NAME or "canopy.points" in md or "canopy.zone_id" in md):
            return
        where = f"Channel {ch.id} {ch.topic!r} at byte offset {offset}"

        def bad(check: str, expected: Any, found: Any) -> WrongSchema:
            return WrongSchema(f"{where}: {check}: expected {expected}, found {found}")

        if ch.schema_name != SCHEMA_NAME:
            raise bad("schema name", repr(SCHEMA_NAME), repr(ch.schema_name))
        if ch.schema_encoding != "protobuf" or ch.message_encoding != "protobuf":
            raise bad("encodings", "schema encoding 'protobuf' and message encoding 'protobuf'",
                      f"{ch.schema_encoding!r} / {ch.message_encoding!r}")
        if md.get("canopy.schema_version") != str(SCHEMA_VERSION):
            raise bad("metadata canopy.schema_version", repr(str(SCHEMA_VERSION)), repr(md.get("canopy.schema_version")))
        for key in ("canopy.facility_id", "canopy.zone_id", "canopy.points", "canopy.n_points"):
            if key not in md:
                raise bad(f"metadata {key}", "present", f"keys {sorted(md)}")
        try:
            fac = check_id(md["canopy.facility_id"], what="canopy.facility_id")
            zone = check_id(md["canopy.zone_id"], what="canopy.zone_id")
            points = catalogue_from_json(md["canopy.points"])
        except TelemetryFormatError as exc:
            raise WrongSchema(f"{where}: point catalogue / ids: {exc}") from exc
        if ch.topic != telemetry_topic(fac, zone):
            raise bad("topic", repr(telemetry_topic(fac, zone)), repr(ch.topic))
        if md["canopy.n_points"] != str(len(points)):
            raise bad("metadata canopy.n_points", f"{len(points)} (the catalogue's length)", repr(md["canopy.n_points"]))
        for p in points:
            for attr, lim in _LIMITS.items():
                if len(getattr(p, attr)) > lim:
                    raise bad(f"point {p.name!r} {attr}", f"at most {lim} characters", len(getattr(p, attr)))
        if self.facility is None:
            if fac != self._known_facility:
                self._check_facility(fac, where)
            self.facility = fac
        elif fac != self.facility:
            raise bad("facility", f"{self.facility!r} (one facility per file)", repr(fac))
        if zone in self.zone_keys:
            raise bad("zone", f"one channel per zone ({zone!r} is already channel {self.zone_keys[zone]})", "a second")
        self.zone_keys[zone] = ch.id
        pre = self._pre.get(zone) if fac == self._known_facility else None
        if pre is None:  # a channel the summary did not name
            self.stage.pause()
            pre = self._read_zones(fac, [zone])[zone]
        zid, cs, ce, registered = pre
        z = self.zones[ch.id] = _Zone(ch=ch, offset=offset, key=zone, points=points, zone_id=zid, cov_start=cs,
                                      cov_end=ce)
        if self.policy.quality is not None:
            z.quality = ZoneQuality(points, policy=dataclasses.replace(self.policy.quality,
                                                                       gap_factor=self.policy.gap_factor))
        if zid is not None and self.policy.direct_copy:
            ids = _registered_ids(registered, points)
            if ids is not None:
                z.point_ids = ids
                self.stage.map_points(ch.id, ids.tolist())

    def _check_facility(self, fac: str, where: str) -> None:
        self.stage.pause()
        if self.conn.execute(sa.select(Facility.id).where(Facility.id == fac)).scalar() is None:
            known = self.conn.execute(sa.select(Facility.id).order_by(Facility.id).limit(10)).scalars().all()
            raise UnknownFacility(
                f"{where}: facility {fac!r} is not in the catalogue; expected a registered facility "
                f"(known: {known or 'none'}); register it first"
            )

    # -------------------------------------------------------------- messages

    def on_message(self, ch: ChannelStats, msg: MR.Message, *, index: int, offset: int) -> None:
        """A top-level Message record (outside chunks)."""
        self.on_messages(ch, [msg.log_time], [msg.data], first_index=index, offset=offset)

    def on_messages(self, ch: ChannelStats, log_times: list[int], datas: list[bytes], *, first_index: int,
                    offset: int) -> None:
        """The messages of one channel in one chunk (see :class:`backend.ingest.scan.ScanHandler`)."""
        z = self.zones.get(ch.id)
        if z is not None:
            if not z.msgs:
                z.first_index = first_index
            z.msgs.extend(datas)
            z.logt.extend(log_times)
            if len(z.msgs) * len(z.points) >= self.policy.batch_values:
                self._flush(z, final=False)
        elif ch.id in self.fault_channels:
            for i, d in enumerate(datas):
                try:
                    self.faults.append(FaultLabel.from_json(d))
                except TelemetryFormatError as exc:
                    raise WrongSchema(f"Message #{first_index + i} on {FAULTS_TOPIC!r} (record or chunk at byte "
                                      f"offset {offset}): fault label: {exc}") from exc

    def on_end(self, result: ScanResult) -> None:
        for z in self.zones.values():
            self._flush(z, final=True)

    def _flush(self, z: _Zone, *, final: bool) -> None:
        """Decode, check, filter and roll up the buffered messages of a zone
        (:class:`backend.ingest.rollup.IncrementalRollups`: rows are written as their buckets
        close; ``final`` closes them all)."""
        if not z.msgs:
            if final:
                self._write(z, z.acc.push(np.zeros(0, np.int64), np.zeros((0, len(z.points))), final=True))
            return
        logt = np.array(z.logt, dtype=np.int64)
        msgs = z.msgs
        where = f"channel {z.ch.id} {z.ch.topic!r} messages #{z.first_index}.."
        try:
            b = decode_batch(msgs)
        except TelemetryFormatError as exc:
            raise WrongSchema(f"{where}: expected canopy.ZoneTelemetry messages: {exc}") from exc
        n_pts = len(z.points)
        if b.values.shape[1] != n_pts:
            raise WrongSchema(f"{where}: expected {n_pts} values per message (the catalogue), found {b.values.shape[1]}")
        if (b.facility_id, b.zone_id) != (self.facility, z.key):
            raise WrongSchema(f"{where}: expected facility/zone ids {self.facility}/{z.key} in the messages, "
                              f"found {b.facility_id}/{b.zone_id}")
        if not np.array_equal(b.t_ns, logt):
            i = int(np.flatnonzero(b.t_ns != logt)[0])
            raise WrongSchema(f"{where}: message {i} of the batch: expected t_ns equal to the log time {int(logt[i])}, "
                              f"found {int(b.t_ns[i])}")
        t = logt
        limit = self.now_ns + int(self.policy.future_tolerance_s * 1e9)
        if t.max() > limit:
            i = int(np.argmax(t > limit))
            raise ClockSkew(
                f"{where}: message {i} of the batch: log time {int(t[i])} ns is "
                f"{(int(t[i]) - self.now_ns) / 1e9:.1f} s after the server clock; expected at most "
                f"{self.policy.future_tolerance_s:g} s (future-time check)")
        prev = int(t[0]) if z.max_t is None else z.max_t
        run = np.maximum.accumulate(np.concatenate(([prev], t)))[:-1]
        back = run - t
        tol = int(self.policy.backstep_tolerance_s * 1e9)
        if back.max() > tol:
            i = int(np.argmax(back > tol))
            raise ClockSkew(
                f"{where}: message {i} of the batch: log time {int(t[i])} ns steps back {back[i] / 1e9:.3f} s "
                f"behind an earlier message; expected at most {self.policy.backstep_tolerance_s:g} s "
                "(monotonic-time check)")
        z.max_t = int(max(prev, t.max()))
        if z.quality is not None:  # server-side checks on every sample of the file, in time order
            if t.size > 1 and bool((t[1:] < t[:-1]).any()):
                o = np.argsort(t, kind="stable")
                z.quality.push(t[o], b.values[o])
            else:
                z.quality.push(t, b.values)
        q = b.quality
        for name, bit in QUALITY_FLAGS.items():
            m = (q & bit) != 0
            cnt = m.sum(axis=0, dtype=np.int64)
            if not cnt.any():
                continue
            big = np.iinfo(np.int64).max
            first = np.where(m, t[:, None], big).min(axis=0)
            last = np.where(m, t[:, None], -1).max(axis=0)
            if name in z.q_count:
                z.q_count[name] += cnt
                z.q_first[name] = np.minimum(z.q_first[name], first)
                z.q_last[name] = np.maximum(z.q_last[name], last)
            else:
                z.q_count[name], z.q_first[name], z.q_last[name] = cnt, first, last
        z.times.append(t)
        keep = ~covered(t, z.cov_start, z.cov_end)
        v = b.values
        if not keep.all():
            self.skipped += int((~keep).sum())
            t, v = t[keep], v[keep]
        self.values_rolled_up += int(v.size - np.count_nonzero(np.isnan(v)))
        self._write(z, z.acc.push(t, v, final=final))
        z.first_index += len(msgs)
        z.msgs = []
        z.logt = []

    def _write(self, z: _Zone, rolls) -> None:
        direct = z.point_ids is not None and z.acc.unique
        self.stage.write(rolls, channel_id=z.ch.id, point_ids=z.point_ids if direct else None,
                         coverage=(z.cov_start, z.cov_end) if direct else None)


def _registered_rows(names, ids, indexes, units, quantities) -> dict[str, tuple[int, int, str, str]]:
    """Registered points by name: ``(id, index, unit, quantity)``."""
    return {n: (i, x, u, q) for n, i, x, u, q in zip(names, ids, indexes, units, quantities)}


def _registered_ids(registered: dict[str, tuple[int, int, str, str]], points: list[PointInfo]
                    ) -> NDArray[np.int64] | None:
    """Point ids of the catalogue's columns when every point is registered (``registered``, from
    :func:`_registered_rows`) exactly as the file describes it; else None (:func:`_register`
    checks and registers after the scan)."""
    ids = []
    for p in points:
        r = registered.get(p.name)
        if r is None or r[1:] != (p.index, p.unit, p.quantity):
            return None
        ids.append(r[0])
    return np.array(ids, dtype=np.int64)


def _zone_from_spec(spec: bytes | None, facility: str, key: str) -> dict[str, Any]:
    hint = (f"zone {key!r} of facility {facility!r} is not registered and the file's {SPEC_ATTACHMENT_NAME} "
            f"attachment does not describe it")
    if spec is None:
        raise UnknownZone(f"{hint} (no attachment); expected [[zones]] id = {key!r} with floor_area_m2 and volume_m3")
    try:
        doc = tomllib.loads(spec.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UnknownZone(f"{hint} (attachment is not TOML: {exc})") from exc
    for z in doc.get("zones", []) if isinstance(doc.get("zones"), list) else []:
        if isinstance(z, dict) and z.get("id") == key:
            try:
                area, vol = float(z["floor_area_m2"]), float(z["volume_m3"])
            except (KeyError, TypeError, ValueError) as exc:
                raise UnknownZone(f"{hint}: expected numeric floor_area_m2 and volume_m3, found {exc!r}") from exc
            if not (area > 0 and vol > 0):
                raise UnknownZone(f"{hint}: expected floor_area_m2 > 0 and volume_m3 > 0, found {area}, {vol}")
            return {"name": str(z.get("name", key))[:200], "floor_area_m2": area, "volume_m3": vol}
    raise UnknownZone(f"{hint}; expected [[zones]] id = {key!r} with floor_area_m2 and volume_m3")


def _register(conn: Connection, facility: str, z: _Zone, spec: bytes | None) -> tuple[list[int], bool, int]:
    """Point ids of the zone's catalogue columns; registers the zone and missing points."""
    created_zone = False
    if z.zone_id is None:
        info = _zone_from_spec(spec, facility, z.key)
        z.zone_id = conn.execute(sa.insert(Zone).values(facility_id=facility, key=z.key, **info)
                                 .returning(Zone.id)).scalar_one()
        created_zone = True
    existing = {r.name: r for r in conn.execute(
        sa.select(Point.id, Point.name, Point.index, Point.unit, Point.quantity).where(Point.zone_id == z.zone_id)).all()}
    by_index = {r.index: r.name for r in existing.values()}
    ids: dict[int, int] = {}
    missing = []
    for p in z.points:
        r = existing.get(p.name)
        if r is not None:
            if (r.index, r.unit, r.quantity) != (p.index, p.unit, p.quantity):
                raise CatalogueConflict(
                    f"channel {z.ch.id} {z.ch.topic!r}: point {p.name!r}: expected index/unit/quantity "
                    f"{r.index}/{r.unit!r}/{r.quantity!r} (registered), found {p.index}/{p.unit!r}/{p.quantity!r}")
            ids[p.index] = r.id
            continue
        if p.index in by_index:
            raise CatalogueConflict(
                f"channel {z.ch.id} {z.ch.topic!r}: index {p.index}: expected point {by_index[p.index]!r} "
                f"(registered), found {p.name!r}")
        missing.append(dict(zone_id=z.zone_id, name=p.name, quantity=p.quantity, unit=p.unit, sensor=p.sensor,
                            index=p.index))
    if missing:  # one statement over arrays (an executemany of many rows costs seconds here)
        cols = ("zone_id", "name", "quantity", "unit", "sensor", "index")
        types = ("int[]", "text[]", "text[]", "text[]", "text[]", "int[]")
        sel = ", ".join(f"CAST(:{c} AS {t})" for c, t in zip(cols, types))
        rows = conn.execute(sa.text(
            f'INSERT INTO points (zone_id, name, quantity, unit, sensor, "index") SELECT * FROM unnest({sel}) '
            'RETURNING id, "index"'), {c: [m[c] for m in missing] for c in cols})
        for pid, idx in rows:
            ids[idx] = pid
    new = len(missing)
    return [ids[p.index] for p in z.points], created_zone, new


def ingest_file(
    path: str | Path,
    *,
    engine: Engine,
    store: ObjectStore,
    source: Source = "cli",
    original_name: str | None = None,
    sha256: str | None = None,
    move: bool = False,
    policy: IngestPolicy | None = None,
    now_ns: int | None = None,
    on_stage: Callable[[str], None] | None = None,
) -> IngestResult:
    """Ingest one MCAP file (see the module docstring for the steps and rules).

    Parameters
    ----------
    path : path-like
        The file. With ``move`` it must lie in the store's temporary folder and is consumed.
    engine : Engine
        Database (migrated to ``0002_ingest`` or later).
    store : ObjectStore
        Archive.
    source : {"upload", "cli", "live"}
        Recorded in the archive index.
    original_name : str, optional
        File name as the client knew it.
    sha256 : str, optional
        Digest computed while the bytes were received; computed here when omitted.
    move : bool
        Let the archive take the file itself instead of a copy (streamed uploads).
    policy : IngestPolicy, optional
    now_ns : int, optional
        Server clock for the future-time check [ns]; ``time.time_ns()`` when omitted.
    on_stage : callable, optional
        Called with ``"staged"``, ``"indexed"``, ``"merged"`` and ``"stored"`` as the transaction
        progresses (tests inject failures here).

    Raises
    ------
    backend.ingest.errors.IngestError
        A subclass naming the record and the failed check; nothing stored has changed.
    backend.errors.UnknownFacility
        The file's channels name a facility that is not registered; nothing stored has changed.
    """
    t0 = time.perf_counter()
    p = Path(path)
    policy = policy or IngestPolicy()
    now_ns = time.time_ns() if now_ns is None else int(now_ns)
    hook = on_stage or (lambda stage: None)
    size = p.stat().st_size
    try:
        if size == 0:
            raise EmptyFile(f"{original_name or p.name}: file is empty (0 bytes); expected MCAP magic, records, "
                            "Footer, magic")
        digest = sha256 or sha256_file(p)[0]
        with engine.connect() as conn:
            trans = conn.begin()
            put: PutResult | None = None
            background: Future[PutResult] | None = None
            stage = None
            try:
                conn.execute(sa.text("SELECT pg_advisory_xact_lock(hashtext(:k))"), {"k": f"canopy.object:{digest}"})
                row = conn.execute(sa.select(ArchiveObject).where(ArchiveObject.sha256 == digest)).first()
                if row is not None:
                    trans.rollback()
                    if move:
                        p.unlink(missing_ok=True)
                    return IngestResult(
                        sha256=digest, status="already_ingested", object_id=row.id, kind=row.kind,
                        facility_id=row.facility_id, size_bytes=row.size_bytes, message_count=row.message_count,
                        channel_count=row.channel_count, elapsed_s=time.perf_counter() - t0)
                if not move:  # copy (re-hashed) and fsync into the archive while the scan runs
                    pool = ThreadPoolExecutor(1, thread_name_prefix="canopy-ingest-put")
                    background = pool.submit(store.put_file, p, sha256=digest)
                    pool.shutdown(wait=False)  # the copy runs on; its thread ends with it
                # The direct COPY path first; should a direct row meet an existing key, the whole
                # file once more with every row staged and upserted.
                attempts = [policy] + ([dataclasses.replace(policy, direct_copy=False)] if policy.direct_copy else [])
                hint = summary_channels(p)
                for i, attempt in enumerate(attempts):
                    stage = RollupStage(conn)
                    handler = _Handler(conn, stage, attempt, now_ns)
                    handler.prefetch(hint)
                    try:
                        scan = scan_mcap(p, handler)
                        stage.pause()
                        break
                    except DirectConflict:
                        if i == len(attempts) - 1:  # pragma: no cover - the staged path never raises it
                            raise
                        log.warning("ingest %s: a direct rollup row met an existing key; retrying with every row "
                                    "staged and upserted", original_name or p.name)
                        trans.rollback()
                        trans = conn.begin()
                        conn.execute(sa.text("SELECT pg_advisory_xact_lock(hashtext(:k))"),
                                     {"k": f"canopy.object:{digest}"})
                hook("staged")
                result = _index(conn, scan, handler, digest=digest, size=size, source=source,
                                original_name=original_name or p.name, policy=policy)
                hook("indexed")
                result.rollup_rows = stage.merge(unique=all(z.acc.unique for z in handler.zones.values()))
                result.direct_rows = sum(stage.direct_rows.values())
                hook("merged")
                put = background.result() if background is not None else store.put_file(p, sha256=digest, move=True)
                hook("stored")
                trans.commit()
            except BaseException as exc:
                if stage is not None:
                    stage.abort(exc)
                if trans.is_active:
                    trans.rollback()
                if put is None and background is not None and background.exception() is None:
                    put = background.result()
                if put is not None and put.created:
                    store.delete(digest)
                raise
    except BaseException:
        if move:
            p.unlink(missing_ok=True)
        raise
    zone_ids = [z.zone_id for z in handler.zones.values() if z.zone_id is not None]
    if zone_ids and result.values_rolled_up and scan.start_ns is not None:
        result.alarms_changed = _evaluate_alarms(engine, zone_ids, scan.start_ns, scan.end_ns)
    result.elapsed_s = time.perf_counter() - t0
    return result


def _evaluate_alarms(engine: Engine, zone_ids: list[int], start_ns: int, end_ns: int) -> int:
    """Alarm rules on the rollups just committed (:func:`backend.alarms.evaluate_alarms`).

    After the ingest's commit: the data is stored whatever happens here; a failure is logged
    and ``canopy alarm evaluate`` catches up.
    """
    try:
        with engine.begin() as conn:
            return evaluate_alarms(conn, zone_ids=zone_ids, start_ns=start_ns, end_ns=end_ns)
    except Exception:
        log.exception("alarm evaluation after ingest failed (zones %s); run `canopy alarm evaluate`", zone_ids)
        return 0


def _index(conn: Connection, scan: ScanResult, h: _Handler, *, digest: str, size: int, source: Source,
           original_name: str, policy: IngestPolicy) -> IngestResult:
    kind = "canopy" if h.zones else "foreign"
    facility = h.facility
    if kind == "canopy":
        meta = next((m for n, m in scan.metadata if n == METADATA_NAME), None)
        if meta is not None and meta.get("facility_id") not in (None, facility):
            raise WrongSchema(f"Metadata record {METADATA_NAME!r}: facility_id: expected {facility!r} (the channels'), "
                              f"found {meta.get('facility_id')!r}")
    spec = scan.attachments.get(SPEC_ATTACHMENT_NAME)
    registered_zones: list[str] = []
    registered_points = 0
    for z in h.zones.values():
        if z.point_ids is not None:
            continue  # registered and mapped when its channel was read
        ids, created, new = _register(conn, facility, z, spec)
        h.stage.map_points(z.ch.id, ids)
        registered_points += new
        if created:
            registered_zones.append(z.key)
    obj_id = conn.execute(sa.insert(ArchiveObject).values(
        sha256=digest, facility_id=facility if kind == "canopy" else None, kind=kind, source=source,
        original_name=original_name[:255], size_bytes=size, start_ns=scan.start_ns, end_ns=scan.end_ns,
        message_count=scan.message_count, channel_count=len(scan.channels)).returning(ArchiveObject.id)).scalar_one()
    if scan.channels:
        conn.execute(sa.insert(ArchiveChannel), [
            channel_row(object_id=obj_id, channel_id=c.id, topic=c.topic, message_encoding=c.message_encoding,
                        schema_name=c.schema_name, schema_encoding=c.schema_encoding, message_count=c.count,
                        start_ns=c.start_ns, end_ns=c.end_ns,
                        zone_id=h.zones[c.id].zone_id if c.id in h.zones else None)
            for c in sorted(scan.channels.values(), key=lambda c: c.id)])
    cov_rows = []
    events: list[dict[str, Any]] = []
    quality_counts: dict[str, int] = {}
    for z in h.zones.values():
        intervals = []
        if z.times:
            t = np.sort(np.concatenate(z.times), kind="stable")
            intervals = coverage_intervals(t, gap_factor=policy.gap_factor)
            for s, e, n, per in intervals:
                cov_rows.append(dict(zone_id=z.zone_id, object_id=obj_id, start_ns=s, end_ns=e, n_samples=n, period_ns=per))
        found = []
        if z.quality is not None:
            found = _new_findings(z, z.quality.events() + gap_events(intervals, gap_factor=policy.gap_factor))
        if not z.q_count and not found:
            continue
        pid = dict(conn.execute(sa.select(Point.index, Point.id).where(Point.zone_id == z.zone_id)).all())
        for f in found:
            quality_counts[f["code"]] = quality_counts.get(f["code"], 0) + 1
            events.append(dict(object_id=obj_id, facility_id=facility, zone_id=z.zone_id,
                               point_id=pid[f["col"]] if f["col"] >= 0 else None, kind="quality", code=f["code"],
                               start_ns=f["start_ns"], end_ns=f["end_ns"], sample_count=f["sample_count"],
                               detail=f["detail"]))
        for name, cnt in z.q_count.items():
            for col in np.flatnonzero(cnt).tolist():
                events.append(quality_flag_event(
                    object_id=obj_id, facility_id=facility, zone_id=z.zone_id, point_id=pid[col],
                    point_name=z.points[col].name, code=name, start_ns=int(z.q_first[name][col]),
                    end_ns=int(z.q_last[name][col]), sample_count=int(cnt[col])))
    zone_ids = {z.key: z.zone_id for z in h.zones.values()}
    for f in h.faults:
        events.append(dict(object_id=obj_id, facility_id=facility, zone_id=zone_ids.get(f.zone_id), point_id=None,
                           kind="fault", code=f.kind[:64], start_ns=f.start_ns, end_ns=f.end_ns, sample_count=None,
                           detail={"fault_id": f.fault_id, "zone": f.zone_id, "points": list(f.points),
                                   "params": f.params}))
    if cov_rows:
        conn.execute(sa.insert(ZoneCoverage), cov_rows)
    if events:
        conn.execute(sa.insert(IngestEvent), events)
    return IngestResult(
        sha256=digest, status="ingested", object_id=obj_id, kind=kind, facility_id=facility if kind == "canopy" else None,
        size_bytes=size, message_count=scan.message_count, channel_count=len(scan.channels),
        zones=sorted(z.key for z in h.zones.values()), values_rolled_up=h.values_rolled_up,
        overlap_samples_skipped=h.skipped, events=len(events), quality_events=quality_counts,
        registered_zones=registered_zones,
        registered_points=registered_points)


def _new_findings(z: _Zone, found: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Server-side findings of a zone less those lying wholly inside one coverage interval
    stored before this file: that stretch of the zone's time line belongs to the file that
    covered it first, which was checked then (so a second file of the same samples, a re-export
    or a backfill, does not repeat its events)."""
    if not found or z.cov_start.size == 0:
        return found
    s = np.array([f["start_ns"] for f in found], np.int64)
    e = np.array([f["end_ns"] for f in found], np.int64)
    i = np.searchsorted(z.cov_start, s, side="right") - 1
    inside = (i >= 0) & (e <= z.cov_end[np.maximum(i, 0)])
    return [f for f, dup in zip(found, inside.tolist()) if not dup]


def default_store() -> ObjectStore:
    """The archive of the environment's settings (``CANOPY_ARCHIVE_URL`` for S3, else
    ``CANOPY_ARCHIVE_DIR`` or ``$CANOPY_HOME/archive``)."""
    from ..archive import open_store

    return open_store()
