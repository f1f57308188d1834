"""Read any CSV time series: dialect, decimal mark, header and timestamp format detected.

:func:`read_series` returns a :class:`CsvSeries` (the time column's original text, its parsed
value, the numeric value columns as float64 with NaN for empty or non-numeric cells, and what was
detected). Detection reads the first :data:`SNIFF_BYTES` of the file:

* delimiter: among ``,`` ``;`` tab ``|``, the one that splits the sampled lines (quotes respected)
  into the same number (> 1) of fields on at least 90 % of lines and yields the most cells that read
  as numbers or timestamps; a one-column file is accepted;
* decimal mark: ``,`` when the delimiter is not ``,`` and the cells that look like ``12,5`` outnumber
  those that look like ``12.5``; otherwise ``.``;
* header: the first row is a header when one of its cells is neither a number nor a timestamp
  while the cell below it is (or when every first-row cell is text); without a header the columns
  are named ``column1`` .. ``columnN``;
* time format of the time column: ISO 8601 (``T`` or space, optional fraction, optional ``Z`` or
  offset; all converted to UTC, naive times read as UTC), ``YYYY/MM/DD``, day-first
  ``DD.MM.YYYY [HH:MM[:SS]]``, ``DD/MM/YYYY`` or US ``MM/DD/YYYY`` (decided by a field > 12 or, if no
  field decides it, by which reading is in time order; otherwise an error asks for
  ``time_format``), epoch seconds (values within 1e8..1e10) or milliseconds (1e11..1e14), or a
  plain integer/real index.

Errors are :class:`CsvError` and name the file, and where it applies the line and column.
"""

from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

SNIFF_BYTES = 256 * 1024
"""Bytes read for dialect detection [bytes]."""

DELIMITERS = (",", ";", "\t", "|")
LABEL_NAMES = {"anomaly", "anomalies", "is_anomaly", "label", "labels", "changepoint", "outlier", "target",
               "fault", "attack"}
"""Column names that usually hold ground-truth labels: a warning suggests leaving them out."""

_NUM_DOT = re.compile(r"^\s*[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?\s*$")
_NUM_COMMA = re.compile(r"^\s*[+-]?(\d+,?\d*|,\d+)([eE][+-]?\d+)?\s*$")
_HAS_COMMA_DEC = re.compile(r"^\s*[+-]?\d*,\d+([eE][+-]?\d+)?\s*$")
_HAS_DOT_DEC = re.compile(r"^\s*[+-]?\d*\.\d+([eE][+-]?\d+)?\s*$")
_NA = {"", "na", "nan", "n/a", "null", "none", "-", "?", "#n/a", "inf", "-inf", "+inf"}

_ISO = re.compile(r"^\d{4}-\d{2}-\d{2}([T ]\d{1,2}:\d{2}(:\d{2}([.,]\d+)?)?)?\s*(Z|[+-]\d{2}(:?\d{2})?)?$")
_YMD_SLASH = re.compile(r"^\d{4}/\d{1,2}/\d{1,2}( \d{1,2}:\d{2}(:\d{2})?)?$")
_DOTTED = re.compile(r"^(\d{1,2})\.(\d{1,2})\.(\d{4})( \d{1,2}:\d{2}(:\d{2})?)?$")
_SLASH = re.compile(r"^(\d{1,2})/(\d{1,2})/(\d{4})( \d{1,2}:\d{2}(:\d{2})?)?$")
_INT = re.compile(r"^\s*[+-]?\d+\s*$")


class CsvError(ValueError):
    """A CSV file could not be read as a time series; the message names file, line and column."""


@dataclass
class CsvSeries:
    path: Path
    time_column: str | None
    time_text: list[str]
    times: NDArray[np.float64]
    """Parsed time per row: seconds since 1970-01-01 UTC, or the index value for an index column."""
    time_kind: str
    columns: list[str]
    values: NDArray[np.float64]
    delimiter: str
    decimal: str
    header: bool
    first_data_line: int
    """1-based file line of the first data row."""
    warnings: list[str] = field(default_factory=list)
    time_detected: bool = False
    """True when the time column was not named by the caller but found (:data:`TIME_NAMES` or dates)."""

    def line_of(self, row: int) -> int:
        return self.first_data_line + row

    @property
    def dialect(self) -> dict:
        return {"delimiter": self.delimiter, "decimal": self.decimal, "header": self.header,
                "time_format": self.time_kind}


def _is_num(cell: str, decimal: str | None = None) -> bool:
    if decimal == ",":
        return bool(_NUM_COMMA.match(cell))
    if decimal == ".":
        return bool(_NUM_DOT.match(cell))
    return bool(_NUM_DOT.match(cell) or _NUM_COMMA.match(cell))


def _is_time(cell: str) -> bool:
    c = cell.strip()
    return bool(_ISO.match(c) or _DOTTED.match(c) or _SLASH.match(c) or _YMD_SLASH.match(c))


def _read_text(path: Path) -> tuple[str, str]:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise CsvError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise CsvError(f"{path}: is a directory, not a CSV file") from None
    except OSError as exc:
        raise CsvError(f"{path}: cannot read ({exc.strerror})") from None
    for enc in ("utf-8-sig", "cp1252", "latin-1"):
        try:
            return raw.decode(enc), enc
        except UnicodeDecodeError:
            continue
    raise CsvError(f"{path}: not a text file")  # pragma: no cover - latin-1 decodes every byte


def _sample_rows(text: str, delim: str, max_lines: int = 200) -> list[list[str]]:
    lines = [ln for ln in text[:SNIFF_BYTES].splitlines() if ln.strip()][:max_lines]
    return list(csv.reader(lines, delimiter=delim))


def _detect_delimiter(text: str) -> str:
    best, best_key = None, None
    for d in DELIMITERS:
        rows = _sample_rows(text, d)
        if not rows:
            continue
        counts = [len(r) for r in rows]
        mode = max(set(counts), key=counts.count)
        consistent = counts.count(mode) / len(counts)
        if mode < 2 or consistent < 0.9:
            continue
        good = sum(1 for r in rows[1:] for c in r if _is_num(c) or _is_time(c))
        key = (good, consistent, mode)
        if best_key is None or key > best_key:
            best, best_key = d, key
    return best if best is not None else ","


def _detect_decimal(rows: list[list[str]], delim: str) -> str:
    if delim == ",":
        return "."
    comma = sum(1 for r in rows for c in r if _HAS_COMMA_DEC.match(c))
    dot = sum(1 for r in rows for c in r if _HAS_DOT_DEC.match(c))
    return "," if comma > dot else "."


def _detect_header(rows: list[list[str]], decimal: str) -> bool:
    if not rows:
        return False
    first = rows[0]
    if len(rows) == 1:
        return not any(_is_num(c, decimal) for c in first)

    def val(c: str) -> bool:
        return _is_num(c, decimal) or _is_time(c)

    below = rows[1]
    for i, c in enumerate(first):
        if not val(c) and c.strip().lower() not in _NA and i < len(below) and val(below[i]):
            return True
    return all(not val(c) for c in first) and any(val(c) for c in below)


def _to_float(cells, decimal: str) -> NDArray[np.float64]:
    import pandas as pd

    s = cells if isinstance(cells, pd.Series) else pd.Series(cells, dtype="string")
    s = s.str.strip()
    if decimal == ",":
        s = s.str.replace(",", ".", regex=False)
    try:  # fast path: every cell a number (an Arrow cast)
        out = np.array(s.astype("float64").to_numpy(dtype=np.float64, na_value=np.nan))
    except (ValueError, TypeError):
        out = np.array(pd.to_numeric(s, errors="coerce").to_numpy(dtype=np.float64, na_value=np.nan))
    out[~np.isfinite(out)] = np.nan
    return out


def _epoch_s(ts) -> NDArray[np.float64]:
    """UTC datetimes (a pandas Series, any resolution) as float seconds since 1970."""
    import pandas as pd

    return ((ts - pd.Timestamp(0, tz="UTC")) / pd.Timedelta(seconds=1)).to_numpy(dtype=np.float64)


def _time_error(path: Path, col: str, line: int, cell: str, what: str) -> CsvError:
    return CsvError(f"{path}: time column {col!r} at line {line}: {cell!r} is not {what}")


def _parse_times(path: Path, col: str, cells: list[str], first_line: int, time_format: str | None,
                 warnings: list[str]) -> tuple[NDArray[np.float64], str]:
    """Parsed times (UTC seconds or index values) and a description of the detected format."""
    import pandas as pd

    stripped = [c.strip() for c in cells]
    for i, c in enumerate(stripped):
        if c == "":
            raise CsvError(f"{path}: time column {col!r} at line {first_line + i}: empty cell")

    def via_format(fmt: str, what: str, **kw) -> NDArray[np.float64]:
        ts = pd.to_datetime(pd.Series(stripped), format=fmt, errors="coerce", utc=True, **kw)
        bad = ts.isna().to_numpy()
        if bad.any():
            i = int(np.argmax(bad))
            raise _time_error(path, col, first_line + i, cells[i], what)
        return _epoch_s(ts)

    if time_format:
        return via_format(time_format, f"a time in the format {time_format!r}"), time_format
    sample = stripped[:500]
    s0 = sample[0]
    if all(_NUM_DOT.match(c) for c in sample):
        vals = _to_float(stripped, ".")
        bad = np.isnan(vals)
        if bad.any():
            i = int(np.argmax(bad))
            raise _time_error(path, col, first_line + i, cells[i], "a number like the rows above it")
        lo, hi = float(np.nanmin(vals)), float(np.nanmax(vals))
        if lo >= 1e8 and hi < 1e10:
            return vals, "epoch seconds"
        if lo >= 1e11 and hi < 1e14:
            return vals / 1e3, "epoch milliseconds"
        return vals, "index"
    if _ISO.match(s0):
        return via_format("ISO8601", "an ISO 8601 time"), "ISO 8601"
    if _YMD_SLASH.match(s0):
        fmt = "%Y/%m/%d %H:%M:%S" if s0.count(":") == 2 else "%Y/%m/%d %H:%M" if ":" in s0 else "%Y/%m/%d"
        return via_format(fmt, f"a time like {s0!r}"), fmt
    for rx, sep in ((_DOTTED, "."), (_SLASH, "/")):
        if not rx.match(s0):
            continue
        tail = " %H:%M:%S" if s0.count(":") == 2 else " %H:%M" if ":" in s0 else ""
        dayfirst = f"%d{sep}%m{sep}%Y{tail}"
        if sep == ".":
            return via_format(dayfirst, f"a day-first time like {s0!r}"), dayfirst
        usfirst = f"%m{sep}%d{sep}%Y{tail}"
        a = [rx.match(c) for c in stripped]
        if not all(a):
            i = next(i for i, m in enumerate(a) if not m)
            raise _time_error(path, col, first_line + i, cells[i], f"a time like {s0!r}")
        f1 = max(int(m.group(1)) for m in a)
        f2 = max(int(m.group(2)) for m in a)
        if f1 > 12 and f2 <= 12:
            return via_format(dayfirst, "a DD/MM/YYYY time"), dayfirst
        if f2 > 12 and f1 <= 12:
            return via_format(usfirst, "a MM/DD/YYYY time"), usfirst
        if f1 > 12 and f2 > 12:
            raise CsvError(f"{path}: time column {col!r}: dates like {s0!r} have values above 12 in both the "
                           "first and second field; pass the format explicitly (--time-format)")
        t_d, t_u = via_format(dayfirst, "a date"), via_format(usfirst, "a date")
        mono_d, mono_u = bool(np.all(np.diff(t_d) >= 0)), bool(np.all(np.diff(t_u) >= 0))
        if mono_d != mono_u:
            return (t_d, dayfirst) if mono_d else (t_u, usfirst)
        raise CsvError(f"{path}: time column {col!r}: dates like {s0!r} read as day-first and as month-first "
                       "equally well; pass the format explicitly (--time-format '%d/%m/%Y' or '%m/%d/%Y')")
    raise _time_error(path, col, first_line, cells[0],
                      "a recognised time (ISO 8601, DD.MM.YYYY, DD/MM/YYYY, MM/DD/YYYY, YYYY/MM/DD, epoch "
                      "seconds or milliseconds, or an integer index); pass --time-format")


TIME_NAMES = {"time", "timestamp", "timestamps", "date", "datetime", "date_time", "ts", "time_stamp", "zeit",
              "datum", "fecha", "heure", "horodatage"}
"""Header names taken as the time column when none is given (case-insensitive)."""


def _detect_time_column(df, names: list[str]) -> str | None:
    """The first column named like a time (:data:`TIME_NAMES`), else the first whose first cells are
    dates/times (not bare numbers: a numeric column may be a value), else None."""
    for c in names:
        if c.strip().lower() in TIME_NAMES:
            return c
    head = df.head(20)
    for c in names:
        cells = [str(v).strip() for v in head[c].tolist() if str(v).strip()]
        if cells and all(_is_time(v) for v in cells):
            return c
    return None


def read_series(path: str | Path, *, time_column: str | None = None, value_columns: list[str] | None = None,
                exclude_columns: list[str] | None = None, delimiter: str | None = None,
                decimal: str | None = None, time_format: str | None = None) -> CsvSeries:
    """Read ``path`` as a time series (see the module docstring for what is detected).

    ``time_column``: its name (or None: detected by name or by holding dates, see
    :func:`_detect_time_column`; without one rows are numbered 0..n-1). ``value_columns``: names to score
    (default: every other column that holds at least one number). Raises :class:`CsvError`."""
    import pandas as pd

    path = Path(path)
    text, _enc = _read_text(path)
    if not text.strip():
        raise CsvError(f"{path}: the file is empty")
    if delimiter is not None:
        delimiter = {"tab": "\t", "\\t": "\t", "comma": ",", "semicolon": ";", "pipe": "|"}.get(delimiter, delimiter)
        if len(delimiter) != 1 or delimiter in "\"'\r\n":
            raise CsvError(f"{path}: delimiter must be one character (or 'tab'), got {delimiter!r}")
    # a preamble of blank and '#' comment lines (e.g. `canopy twin weather`'s provenance line) is
    # skipped; error line numbers still count the file's physical lines
    all_lines = text.splitlines()
    lead_blank = 0
    while lead_blank < len(all_lines) and (not all_lines[lead_blank].strip()
                                           or all_lines[lead_blank].lstrip().startswith("#")):
        lead_blank += 1
    text = "\n".join(all_lines[lead_blank:])
    if not text.strip():
        raise CsvError(f"{path}: no data rows (only comment lines)")
    delim = delimiter or _detect_delimiter(text)
    rows = _sample_rows(text, delim)
    if decimal is not None and decimal not in (".", ","):
        raise CsvError(f"{path}: decimal mark must be '.' or ',', got {decimal!r}")
    if decimal == "," and delim == ",":
        raise CsvError(f"{path}: the decimal mark ',' cannot also be the delimiter")
    dec = decimal or _detect_decimal(rows[1:] if len(rows) > 1 else rows, delim)
    header = _detect_header(rows, dec)
    try:
        df = pd.read_csv(io.StringIO(text), sep=delim, header=0 if header else None, dtype=str,
                         keep_default_na=False, na_filter=False, skip_blank_lines=True, engine="c",
                         skipinitialspace=True)
    except pd.errors.ParserError as exc:
        msg = str(exc)
        m = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", msg)
        if m:
            raise CsvError(f"{path}: line {m.group(2)} has {m.group(3)} fields, expected {m.group(1)} "
                           f"(delimiter {delim!r})") from None
        raise CsvError(f"{path}: cannot parse as CSV with delimiter {delim!r}: {msg}") from None
    except pd.errors.EmptyDataError:
        raise CsvError(f"{path}: no data rows") from None
    if header:
        names = [str(c).strip() for c in df.columns]
        seen: dict[str, int] = {}
        for i, nm in enumerate(names):
            if nm in seen or nm == "" or nm.startswith("Unnamed: "):
                names[i] = nm if nm and not nm.startswith("Unnamed: ") and nm not in seen else f"column{i + 1}"
            seen[names[i]] = i
    else:
        names = [f"column{i + 1}" for i in range(df.shape[1])]
    df.columns = names
    first_line = lead_blank + (2 if header else 1)
    n = len(df)
    if n == 0:
        raise CsvError(f"{path}: a header but no data rows")
    warnings: list[str] = []

    def check(col: str, what: str) -> None:
        if col not in names:
            raise CsvError(f"{path}: no {what} column {col!r}; the columns are: {', '.join(repr(c) for c in names)}")

    time_detected = False
    if time_column is None:
        time_column = _detect_time_column(df, [c for c in names if c not in (value_columns or [])])
        time_detected = time_column is not None
    if time_column is not None:
        check(time_column, "time")
        t_text = df[time_column].tolist()
        times, kind = _parse_times(path, time_column, t_text, first_line, time_format, warnings)
        if np.any(np.diff(times) < 0):
            i = int(np.argmax(np.diff(times) < 0)) + 1
            warnings.append(f"time column {time_column!r} goes back in time at line {first_line + i}; rows are "
                            "scored in file order")
    else:
        t_text = [str(i) for i in range(n)]
        times, kind = np.arange(n, dtype=np.float64), "row number"
    if value_columns:
        for c in value_columns:
            check(c, "value")
        if time_column in value_columns:
            raise CsvError(f"{path}: the time column {time_column!r} cannot also be a value column")
        cols = list(value_columns)
    else:
        cols = [c for c in names if c != time_column]
    if exclude_columns:
        for c in exclude_columns:
            check(c, "excluded")
        cols = [c for c in cols if c not in exclude_columns]
    vals = np.empty((n, len(cols)))
    keep = []
    for j, c in enumerate(cols):
        v = _to_float(df[c], dec)
        vals[:, j] = v
        if np.isnan(v).all():
            warnings.append(f"column {c!r} has no numeric value; ignored")
            continue
        keep.append(j)
        if c.strip().lower() in LABEL_NAMES:
            warnings.append(f"column {c!r} looks like a ground-truth label; it is scored as a value unless you "
                            "leave it out (--value-columns or --exclude-columns)")
    if value_columns is None and not keep:
        raise CsvError(f"{path}: no numeric value column; the columns are: {', '.join(repr(c) for c in names)}")
    if time_detected:
        warnings.append(f"time column {time_column!r} detected ({kind}); name another with --time-column")
    if value_columns is None:
        cols = [cols[j] for j in keep]
        vals = vals[:, keep]
    return CsvSeries(path, time_column, [str(t) for t in t_text], times, kind, cols, vals, delim, dec, header,
                     first_line, warnings, time_detected)


def write_scores(path: str | Path, time_header: str, time_text: list[str], score: NDArray, flags: NDArray) -> None:
    """Write ``time_header,score,is_anomaly`` with one row per input row, in order."""
    path = Path(path)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([time_header, "score", "is_anomaly"])
    w.writerows(zip(time_text, (f"{s:.6g}" for s in score), (int(f) for f in flags)))
    try:
        path.write_text(buf.getvalue())
    except OSError as exc:
        raise CsvError(f"{path}: cannot write ({exc.strerror})") from None


def baseline_rows_until(series: CsvSeries, until: str) -> int:
    """Number of leading rows whose time is <= ``until`` (read in the time column's own format, or
    as ISO 8601, or as a number for epoch/index columns)."""
    import pandas as pd

    kind = series.time_kind
    t: float | None = None
    u = until.strip()
    if kind in ("epoch seconds", "epoch milliseconds", "index", "row number") and _NUM_DOT.match(u):
        t = float(u) / (1e3 if kind == "epoch milliseconds" else 1.0)
    else:
        fmts = [] if kind in ("ISO 8601", "index", "row number", "epoch seconds", "epoch milliseconds") else [kind]
        for fmt in fmts + ["ISO8601"]:
            ts = pd.to_datetime(pd.Series([u]), format=fmt, errors="coerce", utc=True)
            if not ts.isna().iloc[0]:
                t = float(_epoch_s(ts)[0])
                break
    if t is None:
        raise CsvError(f"--baseline-until {until!r} is not a time in the time column's format ({kind}) nor ISO 8601")
    after = np.nonzero(series.times > t)[0]
    return int(after[0]) if after.size else len(series.times)
