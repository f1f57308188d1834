"""``canopy anomaly ...``: anomaly scoring from the command line.

``canopy anomaly score --csv FILE [--time-column C] [--value-columns A,B] [--baseline-rows N |
--baseline-until T] --out scores.csv`` scores every row of any CSV time series
(:mod:`fleet.anomaly.csvio` reads it, :func:`fleet.anomaly.score.score_series` scores it) and
writes ``<time column>,score,is_anomaly`` in input order. Method and defaults: ``docs/anomaly.md``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import typer

app = typer.Typer(help="Anomaly scoring of time series.", no_args_is_help=True)


@app.callback()
def _group() -> None:
    """Anomaly scoring of time series (``canopy anomaly score``)."""


def _fail(msg: object) -> None:
    print(f"error: {msg}", file=sys.stderr)
    raise typer.Exit(2)


def _names(arg: str | None) -> list[str] | None:
    if arg is None:
        return None
    out = [c.strip() for c in arg.split(",") if c.strip()]
    if not out:
        _fail(f"--value-columns/--exclude-columns got no column name in {arg!r}")
    return out


@app.command()
def score(
    csv_path: Path = typer.Option(..., "--csv", help="input CSV file"),
    out: Path = typer.Option(..., "--out", help="output CSV: time column, score, is_anomaly"),
    time_column: str = typer.Option(None, "--time-column", help="name of the time column (default: a column named "
                                    "time/timestamp/date/datetime/ts, else the first holding dates, else row numbers)"),
    value_columns: str = typer.Option(None, "--value-columns", help="comma-separated columns to score "
                                      "(default: every numeric column but the time column)"),
    exclude_columns: str = typer.Option(None, "--exclude-columns", help="comma-separated columns to leave out "
                                        "(e.g. label columns)"),
    baseline_rows: int = typer.Option(None, "--baseline-rows", help="fit on the first N rows as normal operation"),
    baseline_until: str = typer.Option(None, "--baseline-until", help="fit on the rows up to this time"),
    delimiter: str = typer.Option(None, "--delimiter", help="field delimiter (default: detected; 'tab' for tab)"),
    decimal: str = typer.Option(None, "--decimal", help="decimal mark '.' or ',' (default: detected)"),
    time_format: str = typer.Option(None, "--time-format", help="strftime format of the time column "
                                    "(default: detected)"),
    false_alarm_rate: float = typer.Option(1e-3, "--false-alarm-rate", help="fraction of normal rows flagged, "
                                           "in (0, 0.5)"),
    window: int = typer.Option(1000, "--window", help="trailing reference window [rows] when no baseline is given"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON summary on stdout"),
) -> None:
    """Score every row of a CSV time series for anomalies (no look-ahead without a baseline)."""
    from .csvio import CsvError, baseline_rows_until, read_series, write_scores
    from .score import ScoreInputError, score_series

    t0 = time.perf_counter()
    if baseline_rows is not None and baseline_until is not None:
        _fail("give --baseline-rows or --baseline-until, not both")
    if not (0.0 < false_alarm_rate < 0.5):
        _fail(f"--false-alarm-rate must be in (0, 0.5), got {false_alarm_rate}")
    if baseline_rows is not None and baseline_rows <= 0:
        _fail(f"--baseline-rows must be a positive number of rows, got {baseline_rows}")
    try:
        series = read_series(csv_path, time_column=time_column, value_columns=_names(value_columns),
                             exclude_columns=_names(exclude_columns), delimiter=delimiter, decimal=decimal,
                             time_format=time_format)
        if baseline_until is not None:
            if series.time_column is None:
                _fail("--baseline-until needs a time column: none was found; name it with --time-column")
            baseline_rows = baseline_rows_until(series, baseline_until)
            if baseline_rows == 0:
                _fail(f"--baseline-until {baseline_until!r} is before the first row ({series.time_text[0]!r})")
        res = score_series(series.values, baseline_rows=baseline_rows, false_alarm_rate=false_alarm_rate,
                           window=window, column_names=series.columns)
        write_scores(out, series.time_column or "row", series.time_text, res.score, res.is_anomaly)
    except (CsvError, ScoreInputError) as exc:
        _fail(exc)
    for w in series.warnings + res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    used = [series.columns[j] for j in res.used_columns]
    summary = {
        "csv": str(csv_path), "out": str(out), "rows": len(res.score), "time_column": series.time_column,
        "columns": used,
        "dialect": series.dialect, "mode": res.mode, "baseline_rows": baseline_rows,
        "window": window if baseline_rows is None else None,
        "false_alarm_rate": false_alarm_rate, "threshold": res.threshold,
        "anomalies": int(res.is_anomaly.sum()), "max_score": float(res.score.max()) if len(res.score) else 0.0,
        "wall_s": time.perf_counter() - t0,
    }
    if as_json:
        print(json.dumps(summary))
        return
    d = series.dialect
    delim = {"\t": "tab"}.get(d["delimiter"], d["delimiter"])
    print(f"{summary['rows']} rows, columns {', '.join(used) or '(none)'}; delimiter {delim!r}, decimal "
          f"{d['decimal']!r}, header {'yes' if d['header'] else 'no'}, time {d['time_format']}", file=sys.stderr)
    base = f"baseline first {baseline_rows} rows" if baseline_rows is not None else f"trailing window {window} rows"
    print(f"{base}; threshold score {res.threshold:.3g} (false-alarm rate {false_alarm_rate:g}); "
          f"{summary['anomalies']} rows flagged; wrote {out}", file=sys.stderr)


if __name__ == "__main__":
    app()
