"""Legacy CSV exports → one Canopy telemetry MCAP file → the normal ingest pipeline.

:func:`convert` parses every export (:mod:`backend.ingest.legacy.parse`) with the mapping
(:mod:`backend.ingest.legacy.mapping`), merges their rows on the UTC time line (rows that several
files hold are one sample; a value wins over a missing one; two different values at one time
are an error naming both places), applies each column's scale and offset, flags values outside
the point's plausible range (``OUT_OF_RANGE``, value kept) and packs each zone's points into the
zone's telemetry messages: all the zone's catalogue points, in index order, the unmapped ones
NaN + ``MISSING`` in every message. :func:`write_mcap` writes them with
:class:`twin.telemetry.writer.TelemetryWriter` without any wall-clock time, path or file order
in the bytes, so the same exports and mapping always give the same file, and the pipeline's
sha256 check finds a repeated import. :func:`import_csv` does all of it and runs the file
through :func:`backend.ingest.pipeline.ingest_file` (archive, index, coverage, rollups).
"""

from __future__ import annotations

import hashlib
import json
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import sqlalchemy as sa
from numpy.typing import NDArray
from sqlalchemy.engine import Engine

from twin.telemetry.schema import QUALITY_MISSING, QUALITY_OUT_OF_RANGE, PointInfo
from twin.telemetry.writer import TelemetryWriter

from ...archive.store import ObjectStore
from ...db.models_ingest import ArchiveObject, ZoneCoverage
from ..coverage import covered, merge_intervals
from ..pipeline import IngestPolicy, IngestResult, ingest_file
from .errors import LegacyCsvError, where
from .mapping import Catalogue, CatZone, Mapping, load_catalogue, load_mapping
from .parse import ParsedFile, parse_file, utc_text

GENERATOR_VERSION = "canopy-legacy-csv/1"
"""``generator_version`` of the files this importer writes (``canopy`` metadata record)."""
RECORDS_ATTACHMENT = "legacy-records.json"
"""Attachment holding the mapping's ``[records]`` channels (actuators, outdoor conditions)."""


@dataclass
class ZoneBlock:
    key: str
    points: list[PointInfo]
    t_ns: NDArray[np.int64]
    values: NDArray[np.float32]
    quality: NDArray[np.uint8]


@dataclass
class Converted:
    """The merged samples of an import, per zone, and the counts the summary prints."""

    facility_id: str
    files: list[ParsedFile]
    t_ns: NDArray[np.int64]
    zones: list[ZoneBlock]
    rows_read: int
    duplicate_rows: int
    per_point: dict[str, dict[str, int]]
    """``zone/point`` -> ``samples`` (values), ``missing``, ``out_of_range``."""
    flagged: dict[str, int]
    """``sentinel`` (values), ``all_zero_row`` (rows) and ``empty`` (values) over the rows read;
    ``out_of_range`` (values) and ``dst_repeated_hour`` (samples whose local time lay in an autumn
    repeated hour) over the merged samples."""
    ignored: dict[str, int]
    """Columns of the exports that feed no point -> in how many files."""
    records: dict | None = None
    """The ``[records]`` channels (:func:`_records`), written as the ``legacy-records.json`` attachment."""


def _merge(files: list[ParsedFile], columns: list[str]) -> tuple[NDArray[np.int64], NDArray[np.float64],
                                                                  NDArray[np.uint8], int]:
    """Rows of all files on one time line: (times, values, flags, duplicate rows merged)."""
    k = len(columns)
    if not files:
        return np.zeros(0, np.int64), np.zeros((0, k)), np.zeros((0, k), np.uint8), 0
    T = np.concatenate([f.t_ns for f in files])
    V = np.concatenate([f.values for f in files])
    F = np.concatenate([f.flags for f in files])
    S = np.concatenate([np.full(f.t_ns.size, i, np.int64) for i, f in enumerate(files)])
    L = np.concatenate([f.lines for f in files])
    o = np.lexsort((L, S, T))
    T, V, F, S, L = T[o], V[o], F[o], S[o], L[o]
    if T.size == 0:
        return T, V, F, 0
    uniq, start = np.unique(T, return_index=True)
    if uniq.size == T.size:
        return T, V, F, 0
    vmax = np.fmax.reduceat(V, start, axis=0)
    vmin = np.fmin.reduceat(V, start, axis=0)
    bad = (vmax != vmin) & ~np.isnan(vmax)
    if bad.any():
        g, c = (int(x) for x in np.argwhere(bad)[0])
        end = start[g + 1] if g + 1 < start.size else T.size
        rows = [r for r in range(start[g], end) if not math.isnan(V[r, c])]
        a = next(r for r in rows if V[r, c] == vmin[g, c])
        b = next(r for r in rows if V[r, c] == vmax[g, c])
        fa, fb = files[S[a]].path, files[S[b]].path
        raise LegacyCsvError(
            f"{where(fa, int(L[a]), columns[c])} and {where(fb, int(L[b]))}: both rows are at {utc_text(int(T[a]))} "
            f"UTC with different values {V[a, c]:g} and {V[b, c]:g}; expected overlapping rows to agree (or one "
            "to be missing)", file=fa, line=int(L[a]), column=columns[c])
    fl = np.bitwise_or.reduceat(F, start, axis=0)
    fl = np.where(np.isnan(vmax), fl, 0).astype(np.uint8)
    return uniq, vmax, fl, int(T.size - uniq.size)


def _point_infos(z: CatZone, mapped: dict[str, tuple[float, float]]) -> list[PointInfo]:
    from twin.spec.sensors import TABLE_I

    out = []
    for i, p in enumerate(z.points):
        if p.index != i:
            raise LegacyCsvError(f"zone {z.key!r}: expected registered point indices 0..{len(z.points) - 1}, found "
                                 f"{p.name!r} at index {p.index}")
        row = TABLE_I.get(p.quantity)
        acc, kind = (float(row.accuracy), "absolute" if row.accuracy_kind == "abs" else "relative") \
            if row is not None and row.unit == p.unit else (float("nan"), "absolute")
        if p.name in mapped:
            lo, hi = mapped[p.name]
            iface = "legacy CSV export" + (f", plausible range {lo:g}..{hi:g} {p.unit}"
                                           if math.isfinite(lo) and math.isfinite(hi) else "")
        else:
            iface = "legacy CSV export: no column mapped"
        out.append(PointInfo(index=i, name=p.name, quantity=p.quantity, unit=p.unit, sensor=p.sensor,
                             interface=iface, accuracy=acc, accuracy_kind=kind))  # type: ignore[arg-type]
    return out


def convert(paths: list[Path], mapping: Mapping, catalogue: Catalogue) -> Converted:
    """Parse, merge, scale, range-check and pack the exports (no database access)."""
    if not paths:
        raise LegacyCsvError("--csv: expected at least one CSV export, found none")
    files = [parse_file(Path(p), mapping.spec) for p in paths]
    cols = list(mapping.spec.columns)  # the point columns, then the record columns
    t, v_all, f_all, dups = _merge(files, cols)
    n_pts = len(mapping.columns)
    v, f = v_all[:, :n_pts], f_all[:, :n_pts]
    records = _records(t, v_all[:, n_pts:], mapping)
    scale = np.array([c.scale for c in mapping.columns])
    offset = np.array([c.offset for c in mapping.columns])
    v = v * scale + offset
    lo = np.array([c.low for c in mapping.columns])
    hi = np.array([c.high for c in mapping.columns])
    with np.errstate(invalid="ignore"):
        oor = (v < lo) | (v > hi)
    f = f | np.where(oor, QUALITY_OUT_OF_RANGE, 0).astype(np.uint8)
    per_point: dict[str, dict[str, int]] = {}
    zones = []
    for key in sorted({c.zone for c in mapping.columns}):
        z = catalogue.zones[key]
        mine = [(j, c) for j, c in enumerate(mapping.columns) if c.zone == key]
        pts = _point_infos(z, {c.point: (c.low, c.high) for _, c in mine})
        vals = np.full((t.size, len(pts)), np.nan, np.float32)
        qual = np.full((t.size, len(pts)), QUALITY_MISSING, np.uint8)
        for j, c in mine:
            idx = z.point(c.point).index  # type: ignore[union-attr]
            vals[:, idx] = v[:, j]
            qual[:, idx] = f[:, j]
            per_point[f"{key}/{c.point}"] = {"samples": int(np.count_nonzero(~np.isnan(v[:, j]))),
                                             "missing": int(np.count_nonzero(np.isnan(v[:, j]))),
                                             "out_of_range": int(np.count_nonzero(oor[:, j]))}
        # float32 rounding never turns a value into NaN; keep MISSING exactly where NaN
        qual = np.where(np.isnan(vals), qual | QUALITY_MISSING, qual & ~np.uint8(QUALITY_MISSING)).astype(np.uint8)
        zones.append(ZoneBlock(key, pts, t, vals, qual))
    ignored: dict[str, int] = {}
    for pf in files:
        for h in pf.ignored:
            if h not in mapping.ignore:
                ignored[h] = ignored.get(h, 0) + 1
    flagged = {"sentinel": int(sum(int(pf.sentinels.sum()) for pf in files)),
               "all_zero_row": sum(pf.zero_rows for pf in files),
               "out_of_range": int(np.count_nonzero(oor)),
               "dst_repeated_hour": int(np.unique(np.concatenate([pf.dst_t_ns for pf in files])).size),
               "empty": int(sum(int(pf.empty.sum()) for pf in files))}
    return Converted(facility_id=catalogue.facility_id, files=files, t_ns=t, zones=zones,
                     rows_read=sum(int(pf.t_ns.size) for pf in files), duplicate_rows=dups, per_point=per_point,
                     flagged=flagged, ignored=ignored, records=records)


def _records(t: NDArray[np.int64], v: NDArray[np.float64], mapping: Mapping) -> dict | None:
    """The ``[records]`` columns (scaled) as the JSON document of the ``legacy-records.json``
    attachment: ``{"version", "t_ns", "site": {channel: [...]}, "zones": {zone: {channel: [...]}},
    "columns": {"zone/channel" or "site/channel": header}}``, NaN (gaps, sentinels, all-zero rows)
    as null. None when the mapping has no records."""
    if not mapping.records:
        return None
    doc: dict = {"version": 1, "t_ns": [int(x) for x in t], "site": {}, "zones": {}, "columns": {}}
    for j, r in enumerate(mapping.records):
        x = v[:, j] * r.scale + r.offset
        vals = [None if not math.isfinite(float(a)) else round(float(a), 6) for a in x]
        if r.zone is None:
            doc["site"][r.channel] = vals
        else:
            doc["zones"].setdefault(r.zone, {})[r.channel] = vals
        doc["columns"][f"{r.zone or 'site'}/{r.channel}"] = r.column
    return doc


def write_mcap(conv: Converted, out: Path) -> None:
    """Write the converted samples as a Canopy telemetry file (deterministic bytes)."""
    extra = None
    if conv.records is not None:
        extra = {RECORDS_ATTACHMENT: ("application/json",
                                      json.dumps(conv.records, sort_keys=True, separators=(",", ":")).encode())}
    with TelemetryWriter(out, facility_id=conv.facility_id, fleet="", seed=0,
                         generator_version=GENERATOR_VERSION, attachments=extra) as w:
        for z in conv.zones:
            w.add_zone(z.key, z.points)
            if z.t_ns.size:
                w.write_block(z.key, z.t_ns, z.values, quality=z.quality)


@dataclass
class ImportResult:
    """What :func:`import_csv` did."""

    conv: Converted
    mcap_path: str
    mcap_sha256: str
    mcap_bytes: int
    status: str
    """``ingested``, ``already_ingested`` (this very file was ingested before) or ``nothing_new``
    (every sample lies in coverage stored by earlier files; nothing was stored)."""
    ingest: IngestResult | None = None
    detail: str = ""

    def summary_lines(self) -> list[str]:
        c = self.conv
        out = [f"{len(c.files)} files, {c.rows_read} rows read, {c.duplicate_rows} overlapping rows merged, "
               f"{c.t_ns.size} samples" + (f" from {utc_text(int(c.t_ns[0]))} to {utc_text(int(c.t_ns[-1]))} UTC"
                                          if c.t_ns.size else "")]
        for pf in c.files:
            out.append(f"  {pf.path}: {pf.t_ns.size} rows (header line {pf.header_line}, delimiter {pf.delimiter!r}, "
                       f"{pf.encoding}, date {pf.date_format}" + (f", time {pf.time_format}" if pf.time_format else "")
                       + f"), {pf.zero_rows} all-zero rows, {pf.dst_repeated_rows} rows in a repeated hour")
        out.append("samples per point (values / missing / out of range):")
        for name, d in sorted(c.per_point.items()):
            out.append(f"  {name}: {d['samples']} / {d['missing']} / {d['out_of_range']}")
        fl = c.flagged
        out.append(f"flagged: {fl['sentinel']} sentinel values, {fl['all_zero_row']} all-zero rows, "
                   f"{fl['out_of_range']} out of range, {fl['dst_repeated_hour']} rows in a DST repeated hour "
                   f"(placed by row order), {fl['empty']} empty cells")
        if c.records is not None:
            out.append("recorded channels (values / missing): " + ", ".join(
                f"{k}: {sum(x is not None for x in vals)} / {sum(x is None for x in vals)}"
                for k, vals in sorted([(f"site/{n}", a) for n, a in c.records["site"].items()]
                                      + [(f"{z}/{n}", a) for z, d in c.records["zones"].items() for n, a in d.items()])))
        if c.ignored:
            out.append("ignored columns (no point mapped): " + ", ".join(repr(h) for h in sorted(c.ignored)))
        out.append(f"MCAP: {self.mcap_path} ({self.mcap_bytes} bytes, sha256 {self.mcap_sha256[:12]})")
        if self.status == "ingested" and self.ingest is not None:
            out.append(f"ingest: {self.ingest.summary()}")
        else:
            out.append(f"ingest: nothing new stored: {self.detail}")
        return out


def _all_covered(engine: Engine, catalogue: Catalogue, conv: Converted) -> bool:
    if conv.t_ns.size == 0:
        return True
    ids = [catalogue.zones[z.key].id for z in conv.zones]
    with engine.connect() as conn:
        rows = conn.execute(sa.select(ZoneCoverage.zone_id, ZoneCoverage.start_ns, ZoneCoverage.end_ns)
                            .where(ZoneCoverage.zone_id.in_(ids))).all()
    for zid in ids:
        a = np.array([r.start_ns for r in rows if r.zone_id == zid], np.int64)
        b = np.array([r.end_ns for r in rows if r.zone_id == zid], np.int64)
        cs, ce = merge_intervals(a, b)
        if not covered(conv.t_ns, cs, ce).all():
            return False
    return True


def import_csv(paths: list[Path], *, facility_id: str, map_path: Path, engine: Engine, store: ObjectStore,
               mcap_out: Path | None = None, now_ns: int | None = None) -> ImportResult:
    """Convert the exports with the mapping and ingest the result (module docstring).

    Raises :class:`backend.errors.UnknownFacility`, :class:`MappingError`, :class:`LegacyCsvError`
    (file, line, column) or the pipeline's :class:`IngestError`; nothing is stored then.
    """
    catalogue = load_catalogue(engine, facility_id)
    mapping = load_mapping(Path(map_path), catalogue)
    conv = convert([Path(p) for p in paths], mapping, catalogue)
    if conv.t_ns.size == 0:
        raise LegacyCsvError(f"{', '.join(pf.path for pf in conv.files)}: expected data rows below the header, "
                             "found none")
    limit = (time.time_ns() if now_ns is None else int(now_ns)) + int(IngestPolicy().future_tolerance_s * 1e9)
    for pf in conv.files:  # the pipeline would refuse them too, naming only the message
        late = np.flatnonzero(pf.t_ns > limit)
        if late.size:
            i = int(late[0])
            raise LegacyCsvError(f"{where(pf.path, int(pf.lines[i]))}: the row's time {utc_text(int(pf.t_ns[i]))} "
                                 "UTC lies in the future; expected a time before now (check the mapping's timezone "
                                 "and date_format)", file=pf.path, line=int(pf.lines[i]))
    tmpdir = None
    if mcap_out is None:
        tmpdir = tempfile.TemporaryDirectory(prefix="canopy-legacy-csv-")
        name = "import.mcap"
        if conv.t_ns.size:
            name = (f"legacy-{facility_id}-{utc_text(int(conv.t_ns[0]))}-{utc_text(int(conv.t_ns[-1]))}.mcap"
                    .replace(":", ""))
        out = Path(tmpdir.name) / name
    else:
        out = Path(mcap_out)
    try:
        write_mcap(conv, out)
        data = out.read_bytes()
        digest = hashlib.sha256(data).hexdigest()
        res = ImportResult(conv=conv, mcap_path=str(out) if tmpdir is None else f"(temporary) {out.name}",
                           mcap_sha256=digest, mcap_bytes=len(data), status="ingested")
        with engine.connect() as conn:
            obj = conn.execute(sa.select(ArchiveObject.id).where(ArchiveObject.sha256 == digest)).scalar()
        if obj is not None:
            res.status, res.detail = "already_ingested", f"this import's MCAP is already ingested (object {obj})"
            return res
        if _all_covered(engine, catalogue, conv):
            res.status = "nothing_new"
            res.detail = (f"all {conv.t_ns.size} samples lie in coverage already stored for the zones "
                          f"{[z.key for z in conv.zones]} (the first import of a time range stands)")
            return res
        ir = ingest_file(out, engine=engine, store=store, source="cli", original_name=out.name, now_ns=now_ns)
        res.ingest = ir
        if ir.status == "already_ingested":
            res.status, res.detail = "already_ingested", f"this import's MCAP is already ingested (object {ir.object_id})"
        return res
    finally:
        if tmpdir is not None:
            tmpdir.cleanup()
