"""Reading legacy climate-computer CSV exports: dialect, numbers, local time.

Exports of greenhouse climate computers (Priva, Hoogendoorn, Ridder, Argus, ...) differ from
one another and from one month to the next; this module reads what they have in common:

* **Dialect.** ``;``, ``,`` or tab between fields (the one that splits the header line into
  the most fields, unless the mapping names it), optional quotes, UTF-8 (with or without BOM)
  or, when the bytes are not UTF-8, Windows-1252 (the ``°`` of an old Windows export). Lines
  before the header (a title, an export date) are skipped: the header is the first line with
  the date (or datetime) column among its fields. Blank lines are skipped.
* **Numbers** (:func:`parse_number`): a decimal comma or a decimal point, mixed freely within a
  file; a thousands separator only together with the other decimal mark (``1.234,5``,
  ``1,234.5``, groups of three digits). A lone point is always a decimal point (``1.050`` is
  1.05). Anything else (``12,3,4``, ``1.2.3``, text) is an error naming file, line and column.
  Empty cells and the texts of :data:`MISSING_TEXT` are missing values.
* **Time.** A date column and a time column, or one datetime column; formats from the mapping
  or detected from the first rows among :data:`DATE_FORMATS` (day-first) and
  :data:`TIME_FORMATS`; ``24:00`` is midnight of the next day. Local times are converted to UTC
  with the mapping's IANA zone (:mod:`zoneinfo`). A local time in the spring-forward gap does
  not exist and is an error. A local time in the autumn repeated hour is read by row order:
  the first pass through that hour is summer time (``fold=0``), the second standard time
  (``fold=1``). The second pass starts at the first row of that hour whose local time is
  earlier than the row before it, or at a local time the file already had in that hour (an
  export sorted by local time lists both passes interleaved). A file that begins inside the
  repeated hour's second pass cannot be told from the first pass and is read as the first.
* **Missing values.** Sentinel codes (the mapping's ``missing_values``, default
  :data:`DEFAULT_MISSING_VALUES`) compared with the value as written, before scale and
  offset. A row whose value fields are all zero (at least two, none non-zero or text) is a
  logger dropout: every value of it is missing and flagged (``DEVICE_FAULT``), not zero.
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass, field
from datetime import date, datetime, timedelta, timezone
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
from numpy.typing import NDArray

from twin.telemetry.schema import QUALITY_DEVICE_FAULT, QUALITY_MISSING

from .errors import LegacyCsvError, where

DEFAULT_MISSING_VALUES: tuple[float, ...] = (-214748000.0, -2147483648.0, -9999.0, 32767.0, -32768.0)
"""Sentinel codes read as missing when the mapping names none [value as written]: -214748000 and
-2147483648 (a 32-bit controller's "no value"), -9999 (the common spreadsheet/logger code), 32767
and -32768 (a 16-bit register's limits, written for a sensor that is not connected)."""
MISSING_TEXT = frozenset({"", "-", "--", "---", "n/a", "na", "nan", "#n/a", "null", "none", "?", "*"})
"""Cell texts (compared case-insensitively, stripped) that mean "no value"."""
DATE_FORMATS: tuple[str, ...] = ("%d-%m-%Y", "%d/%m/%Y", "%d.%m.%Y", "%Y-%m-%d", "%d-%m-%y", "%d/%m/%y",
                                 "%d.%m.%y", "%Y/%m/%d")
"""Date formats tried in order when the mapping names none (day first before year first; a
month-first export needs ``date_format = "%m/%d/%Y"``)."""
TIME_FORMATS: tuple[str, ...] = ("%H:%M:%S", "%H:%M", "%H.%M.%S", "%H.%M")
"""Time formats tried in order when the mapping names none."""
DELIMITERS = (";", "\t", ",")
_HEADER_SCAN_LINES = 50
_DETECT_ROWS = 50
_ZERO_RE = re.compile(r"^[+-]?(?:0+(?:[.,]0*)?|[.,]0+)$")
_THOUSANDS_DOT = re.compile(r"^[+-]?\d{1,3}(?:\.\d{3})+,\d*$")
_THOUSANDS_COMMA = re.compile(r"^[+-]?\d{1,3}(?:,\d{3})+\.\d*$")
_EPOCH_ORD = date(1970, 1, 1).toordinal()


def normalise_header(text: str) -> str:
    """A header as compared with the mapping: outer quotes and whitespace stripped, inner runs
    of whitespace made one space."""
    return " ".join(text.strip().strip('"').split())


def parse_number(text: str) -> float:
    """The number a cell writes (NaN for a missing-value text); ``ValueError`` saying why not."""
    s = text.strip().replace("\u00a0", "")
    if s.lower() in MISSING_TEXT:
        return math.nan
    if "_" not in s:
        try:
            x = float(s)
        except ValueError:
            pass
        else:
            if math.isnan(x):
                return math.nan
            if math.isinf(x):
                raise ValueError(f"expected a finite number, found {text!r}")
            return x
    nc, nd = s.count(","), s.count(".")
    if nc == 1 and nd == 0:
        body = s.replace(",", ".")
    elif nc == 1 and nd >= 1 and _THOUSANDS_DOT.match(s):
        body = s.replace(".", "").replace(",", ".")
    elif nd == 1 and nc >= 1 and _THOUSANDS_COMMA.match(s):
        body = s.replace(",", "")
    else:
        raise ValueError(f"expected a number with one decimal comma or point (thousands separators only "
                         f"in groups of three before the other mark), found {text!r}")
    if "_" in body:
        raise ValueError(f"expected a number, found {text!r}")
    try:
        x = float(body)
    except ValueError:
        raise ValueError(f"expected a number, found {text!r}") from None
    if math.isinf(x):
        raise ValueError(f"expected a finite number, found {text!r}")
    return x


@dataclass(frozen=True)
class ParseSpec:
    """How to read the exports of one mapping (:mod:`backend.ingest.legacy.mapping`)."""

    timezone: str
    columns: tuple[str, ...]
    """Header texts of the mapped value columns (normalised), in mapping order."""
    date_column: str | None = None
    time_column: str | None = None
    datetime_column: str | None = None
    date_format: str | None = None
    time_format: str | None = None
    datetime_format: str | None = None
    delimiter: str | None = None
    encoding: str | None = None
    missing_values: tuple[float, ...] = DEFAULT_MISSING_VALUES
    zero_rows_missing: bool = True
    skip_after_header: int = 0

    @property
    def time_columns(self) -> tuple[str, ...]:
        if self.datetime_column is not None:
            return (self.datetime_column,)
        return tuple(c for c in (self.date_column, self.time_column) if c is not None)


@dataclass
class Table:
    """The cells of an export below its header."""

    path: str
    encoding: str
    delimiter: str
    header_line: int
    header: list[str]
    rows: list[tuple[int, list[str]]]
    """(line number, fields) per data row."""


def decode(path: Path, encoding: str | None) -> tuple[str, str]:
    """The text of an export and the encoding read (the mapping's, else UTF-8, else cp1252)."""
    data = path.read_bytes()
    if encoding is not None:
        try:
            return data.decode(encoding), encoding
        except (UnicodeDecodeError, LookupError) as exc:
            raise LegacyCsvError(f"{path}: cannot decode with encoding {encoding!r} (the mapping's): {exc}",
                                 file=str(path)) from None
    try:
        return data.decode("utf-8-sig"), "utf-8"
    except UnicodeDecodeError:
        return data.decode("cp1252", errors="replace"), "cp1252"


def _split(line: str, delimiter: str) -> list[str]:
    return next(csv.reader([line], delimiter=delimiter, quotechar='"'), [])


def find_header(path: str, text: str, *, delimiter: str | None, is_header,
                expect: str = "a line holding the mapping's date/time column names") -> tuple[int, str, list[str]]:
    """(1-based line, delimiter, fields) of the header: the first of the first lines that
    ``is_header(fields)`` accepts, split by the delimiter that gives the most fields."""
    lines = text.splitlines()
    for i, line in enumerate(lines[:_HEADER_SCAN_LINES]):
        if not line.strip():
            continue
        cands = [delimiter] if delimiter else list(DELIMITERS)
        best = None
        for d in cands:
            fields = [normalise_header(f) for f in _split(line, d)]
            if is_header(fields) and (best is None or len(fields) > len(best[1])):
                best = (d, fields)
        if best is not None:
            return i + 1, best[0], best[1]
    raise LegacyCsvError(f"{path}: no header line found in the first {_HEADER_SCAN_LINES} lines; expected {expect}" +
                         (f" separated by {delimiter!r}" if delimiter else " (separated by ';', tab or ',')"),
                         file=path)


def read_table(path: Path, *, delimiter: str | None, encoding: str | None, is_header,
               skip_after_header: int = 0, expect: str | None = None) -> Table:
    """The header and data rows of an export (blank lines skipped)."""
    text, enc = decode(path, encoding)
    hline, d, header = find_header(str(path), text, delimiter=delimiter, is_header=is_header,
                                   **({"expect": expect} if expect else {}))
    body = io.StringIO(text)
    for _ in range(hline):
        body.readline()
    reader = csv.reader(body, delimiter=d, quotechar='"')
    rows = []
    skip = skip_after_header
    for fields in reader:
        line = hline + reader.line_num
        if not fields or all(not f.strip() for f in fields):
            continue
        if skip:
            skip -= 1
            continue
        rows.append((line, fields))
    return Table(path=str(path), encoding=enc, delimiter=d, header_line=hline, header=header, rows=rows)


# ------------------------------------------------------------------------------------------ time


def _detect(path: str, values: list[tuple[int, str]], formats: tuple[str, ...], what: str, column: str) -> str:
    for fmt in formats:
        try:
            for _, v in values:
                datetime.strptime(v, fmt)
        except ValueError:
            continue
        return fmt
    line, v = values[0]
    for ln, v in values:  # name the first value no format reads
        if not any(_ok(v, f) for f in formats):
            line = ln
            break
    raise LegacyCsvError(f"{where(path, line, column)}: cannot parse {v!r} as a {what}; tried {list(formats)} "
                         f"(set {what}_format in the mapping)", file=path, line=line, column=column)


def _ok(v: str, fmt: str) -> bool:
    try:
        datetime.strptime(v, fmt)
        return True
    except ValueError:
        return False


def _split_datetime(s: str) -> tuple[str, str]:
    s = s.strip()
    m = re.match(r"^(\S+?)(?:T|\s+)(\S.*)$", s)
    if m is None:
        return s, ""
    return m.group(1), m.group(2).strip()


class _Clock:
    """Local wall-clock rows → UTC [ns], with the repeated-hour rule of the module docstring."""

    def __init__(self, tz_name: str) -> None:
        self.tz_name = tz_name
        self.tz = ZoneInfo(tz_name)

    def offsets(self, local_s: int) -> tuple[int, int]:
        """UTC offsets [s] of a naive local time (seconds since 1970-01-01 local) for fold 0 and 1."""
        dt = datetime(1970, 1, 1) + timedelta(seconds=local_s)
        a = dt.replace(tzinfo=self.tz).utcoffset()
        b = dt.replace(tzinfo=self.tz, fold=1).utcoffset()
        return int(a.total_seconds()), int(b.total_seconds())  # type: ignore[union-attr]


@dataclass
class ParsedFile:
    """One export, parsed: sample times, the mapped columns' values as written, and flags."""

    path: str
    encoding: str
    delimiter: str
    header_line: int
    lines: NDArray[np.int64]
    t_ns: NDArray[np.int64]
    values: NDArray[np.float64]
    """(n, k) values as written (NaN: missing), columns in the spec's order."""
    flags: NDArray[np.uint8]
    """(n, k) quality bits (MISSING; MISSING|DEVICE_FAULT for all-zero rows)."""
    sentinels: NDArray[np.int64]
    """(k,) sentinel codes read as missing, per column."""
    empty: NDArray[np.int64]
    """(k,) empty or missing-text cells, per column."""
    zero_rows: int = 0
    dst_repeated_rows: int = 0
    """Rows in the autumn repeated hour (both passes), placed by row order."""
    dst_t_ns: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    """UTC times [ns] of those rows."""
    ignored: list[str] = field(default_factory=list)
    """Header fields neither mapped nor a date/time column."""
    date_format: str | None = None
    time_format: str | None = None


def _index_of(path: str, header: list[str], name: str, line: int, what: str) -> int:
    if name in header:
        return header.index(name)
    folded = [h.casefold() for h in header]
    if name.casefold() in folded:
        return folded.index(name.casefold())
    import difflib

    close = difflib.get_close_matches(name, header, n=3, cutoff=0.6)
    raise LegacyCsvError(f"{where(path, line)}: the {what} {name!r} is not in the header; expected one of its "
                         f"{len(header)} fields {header}" + (f" (close: {close})" if close else ""),
                         file=path, line=line, column=name)


def parse_file(path: Path, spec: ParseSpec) -> ParsedFile:
    """Read one export with ``spec`` (see the module docstring)."""
    p = str(path)
    tcols = spec.time_columns
    want = {c.casefold() for c in tcols}
    table = read_table(path, delimiter=spec.delimiter, encoding=spec.encoding,
                       is_header=lambda fields: bool(want) and want <= {f.casefold() for f in fields},
                       skip_after_header=spec.skip_after_header)
    header = table.header
    hl = table.header_line
    tidx = [_index_of(p, header, c, hl, "date/time column") for c in tcols]
    cidx = [_index_of(p, header, c, hl, "mapped column") for c in spec.columns]
    used = set(tidx) | set(cidx)
    ignored = [h for j, h in enumerate(header) if j not in used and h]
    value_idx = [j for j in range(len(header)) if j not in set(tidx)]
    n_fields = len(header)
    rows = table.rows
    n, k = len(rows), len(cidx)
    lines = np.fromiter((ln for ln, _ in rows), dtype=np.int64, count=n)
    for ln, fields in rows:
        if len(fields) < n_fields or any(f.strip() for f in fields[n_fields:]):
            raise LegacyCsvError(f"{where(p, ln)}: expected {n_fields} fields (the header's, line {hl}), found "
                                 f"{len(fields)}", file=p, line=ln)
    # ----- time
    if spec.datetime_column is not None:
        col = spec.datetime_column
        j = tidx[0]
        parts = [(ln, *_split_datetime(f[j])) for ln, f in rows]
        dates = [(ln, d) for ln, d, _ in parts]
        times = [(ln, t) for ln, _, t in parts]
        dcol = tcol = col
        dfmt, tfmt = spec.date_format, spec.time_format
        if spec.datetime_format is not None:
            dfmt, tfmt = _split_format(spec.datetime_format)
    else:
        dcol, tcol = spec.date_column, spec.time_column
        dates = [(ln, f[tidx[0]].strip()) for ln, f in rows]
        times = [(ln, f[tidx[1]].strip()) for ln, f in rows] if tcol is not None else [(ln, "") for ln, _ in rows]
        dfmt, tfmt = spec.date_format, spec.time_format
    if n == 0:
        return ParsedFile(path=p, encoding=table.encoding, delimiter=table.delimiter, header_line=hl,
                          lines=lines, t_ns=np.zeros(0, np.int64), values=np.zeros((0, k)),
                          flags=np.zeros((0, k), np.uint8), sentinels=np.zeros(k, np.int64),
                          empty=np.zeros(k, np.int64), ignored=ignored)
    for ln, t in times:
        if tcol is not None and not t:
            raise LegacyCsvError(f"{where(p, ln, tcol)}: expected a time, found {'nothing' if not t else repr(t)}",
                                 file=p, line=ln, column=tcol)
    if dfmt is None:
        dfmt = _detect(p, dates[:_DETECT_ROWS], DATE_FORMATS, "date", dcol)  # type: ignore[arg-type]
    if tcol is not None and tfmt is None:
        sample = [(ln, "00:00" if t.startswith("24:00") else t) for ln, t in times[:_DETECT_ROWS]]
        tfmt = _detect(p, sample, TIME_FORMATS, "time", tcol)
    date_cache: dict[str, int] = {}
    time_cache: dict[str, int] = {}
    local = np.empty(n, dtype=np.int64)
    for i in range(n):
        ln, ds = dates[i]
        day = date_cache.get(ds)
        if day is None:
            try:
                day = datetime.strptime(ds, dfmt).toordinal() - _EPOCH_ORD
            except ValueError:
                raise LegacyCsvError(f"{where(p, ln, dcol)}: cannot parse {ds!r} as a date with format {dfmt!r}"
                                     f"{' (detected from the first rows)' if spec.date_format is None else ''}",
                                     file=p, line=ln, column=dcol) from None
            date_cache[ds] = day
        sec = 0
        if tcol is not None:
            ts = times[i][1]
            sec = time_cache.get(ts)  # type: ignore[assignment]
            if sec is None:
                try:
                    if ts.startswith("24:00") and set(ts[5:]) <= set(":0"):
                        sec = 86400
                    else:
                        tm = datetime.strptime(ts, tfmt)  # type: ignore[arg-type]
                        sec = tm.hour * 3600 + tm.minute * 60 + tm.second
                except ValueError:
                    raise LegacyCsvError(f"{where(p, ln, tcol)}: cannot parse {ts!r} as a time with format {tfmt!r}"
                                         f"{' (detected from the first rows)' if spec.time_format is None else ''}",
                                         file=p, line=ln, column=tcol) from None
                time_cache[ts] = sec
        local[i] = day * 86400 + sec
    clock = _Clock(spec.timezone)
    t_ns, dst_mask = _to_utc(p, clock, local, lines, dcol or "")
    # ----- values
    vals = np.full((n, k), np.nan)
    flags = np.zeros((n, k), np.uint8)
    sentinel_set = set(float(x) for x in spec.missing_values)
    sentinels = np.zeros(k, np.int64)
    empty = np.zeros(k, np.int64)
    zero_rows = 0
    for i, (ln, fields) in enumerate(rows):
        row = vals[i]
        for c, j in enumerate(cidx):
            cell = fields[j]
            try:
                x = parse_number(cell)
            except ValueError as exc:
                raise LegacyCsvError(f"{where(p, ln, header[j], j + 1)}: {exc}", file=p, line=ln,
                                     column=header[j]) from None
            if x != x:
                empty[c] += 1
                flags[i, c] = QUALITY_MISSING
            elif x in sentinel_set:
                sentinels[c] += 1
                flags[i, c] = QUALITY_MISSING
            else:
                row[c] = x
        if spec.zero_rows_missing and len(value_idx) >= 2:
            present = [fields[j].strip() for j in value_idx if fields[j].strip()]
            if len(present) >= 2 and all(_ZERO_RE.match(s) for s in present):
                zero_rows += 1
                row[:] = np.nan
                flags[i, :] = QUALITY_MISSING | QUALITY_DEVICE_FAULT
    return ParsedFile(path=p, encoding=table.encoding, delimiter=table.delimiter, header_line=hl, lines=lines,
                      t_ns=t_ns, values=vals, flags=flags, sentinels=sentinels, empty=empty, zero_rows=zero_rows,
                      dst_repeated_rows=int(dst_mask.sum()), dst_t_ns=t_ns[dst_mask], ignored=ignored, date_format=dfmt, time_format=tfmt)


def _split_format(fmt: str) -> tuple[str, str | None]:
    d, t = _split_datetime(fmt)
    return d, (t or None)


def _to_utc(path: str, clock: _Clock, local: NDArray[np.int64], lines: NDArray[np.int64],
            column: str) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """UTC [ns] of naive local seconds in row order, and which rows lay in a repeated hour
    (placed by row order)."""
    n = local.size
    off = np.empty(n, dtype=np.int64)
    second_pass = False
    prev_amb: int | None = None
    seen: set[int] = set()
    dst = np.zeros(n, dtype=bool)
    cache: dict[int, tuple[int, int]] = {}
    for i in range(n):
        L = int(local[i])
        key = L // 60
        o = cache.get(key)
        if o is None:
            o = cache[key] = clock.offsets(L)
        o0, o1 = o
        if o0 == o1:
            off[i] = o0
            prev_amb = None
            if seen:
                second_pass = False
                seen.clear()
            continue
        if o1 > o0:  # fold=1 later than fold=0 on the UTC line: a gap (the local time does not exist)
            dt = datetime(1970, 1, 1) + timedelta(seconds=L)
            raise LegacyCsvError(
                f"{where(path, int(lines[i]), column)}: local time {dt:%Y-%m-%d %H:%M:%S} does not exist in "
                f"{clock.tz_name} (the spring-forward gap); expected a time outside the gap (a controller clock "
                "kept on standard time all year needs a fixed-offset zone such as timezone = \"Etc/GMT-1\")",
                file=path, line=int(lines[i]), column=column)
        dst[i] = True
        if prev_amb is not None and L < prev_amb:
            second_pass = True
        fold1 = second_pass or L in seen
        seen.add(L)
        off[i] = o1 if fold1 else o0
        prev_amb = L
    return (local - off) * 1_000_000_000, dst


def utc_text(t_ns: int) -> str:
    """ISO 8601 UTC of a time [ns]."""
    return datetime.fromtimestamp(t_ns / 1e9, tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
