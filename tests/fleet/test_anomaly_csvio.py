"""fleet.anomaly.csvio: dialects, decimal marks, headers and time formats are detected; bad input
gives an error naming the file, line and column."""

from __future__ import annotations

import numpy as np
import pytest

from fleet.anomaly.csvio import CsvError, baseline_rows_until, read_series, write_scores


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_semicolon_with_decimal_comma_and_day_first_dates(tmp_path):
    p = _write(tmp_path, "skab.csv", "datetime;Accel;Temp\n"
               "01.03.2020 10:00:00;0,0261;1,5\n01.03.2020 10:00:01;-0,0270;2,25\n13.03.2020 10:00:02;1,5;3\n")
    s = read_series(p, time_column="datetime")
    assert (s.delimiter, s.decimal, s.header) == (";", ",", True)
    assert s.columns == ["Accel", "Temp"]
    np.testing.assert_allclose(s.values, [[0.0261, 1.5], [-0.027, 2.25], [1.5, 3.0]])
    assert s.time_kind == "%d.%m.%Y %H:%M:%S"
    assert s.times[1] - s.times[0] == 1.0
    assert s.times[2] - s.times[0] == 12 * 86400 + 2  # 13 March: day first


def test_tab_delimited_quoted_header_iso_with_zone(tmp_path):
    p = _write(tmp_path, "t.tsv", '"time stamp"\t"flow, l/s"\t"p"\n'
               "2024-01-01T00:00:00Z\t1.5\t7\n2024-01-01T01:00:00+01:00\t2.5\tx\n2024-01-01T00:30:00\t\t9\n"
               "2023-12-31T23:00:00Z\t1\t1\n")
    s = read_series(p, time_column="time stamp")
    assert s.delimiter == "\t" and s.header
    assert s.columns == ["flow, l/s", "p"]
    assert s.times[1] == s.times[0]  # 01:00+01:00 is 00:00 UTC
    assert s.times[2] - s.times[0] == 1800  # naive read as UTC
    assert np.isnan(s.values[1, 1]) and np.isnan(s.values[2, 0])  # text and empty cells -> NaN
    assert any("goes back in time at line 5" in w for w in s.warnings)


def test_epoch_milliseconds_pipe_and_no_header(tmp_path):
    p = _write(tmp_path, "e.csv", "1700000000000|3.5\n1700000060000|4\n1700000120000|5\n")
    s = read_series(p, time_column="column1")
    assert s.delimiter == "|" and not s.header and s.time_kind == "epoch milliseconds"
    np.testing.assert_allclose(s.times, [1.7e9, 1.7e9 + 60, 1.7e9 + 120])
    assert s.columns == ["column2"]


def test_epoch_seconds_index_and_us_dates(tmp_path):
    s = read_series(_write(tmp_path, "a.csv", "timestamps,value\n1416722400,1\n1416726000,2\n"), time_column="timestamps")
    assert s.time_kind == "epoch seconds"
    s = read_series(_write(tmp_path, "b.csv", "i,value\n1,1\n2,2\n3,4\n"), time_column="i")
    assert s.time_kind == "index"
    s = read_series(_write(tmp_path, "c.csv", "d,v\n01/12/2024 10:00,1\n01/13/2024 10:00,2\n"), time_column="d")
    assert s.time_kind.startswith("%m/%d/%Y") and s.times[1] - s.times[0] == 86400
    s = read_series(_write(tmp_path, "d.csv", "d,v\n12/01/2024,1\n13/01/2024,2\n"), time_column="d")
    assert s.time_kind == "%d/%m/%Y"
    # no field above 12: resolved by time order (day-first 10 Jan, 11 Jan, 1 Feb; month-first goes back)
    s = read_series(_write(tmp_path, "e.csv", "d,v\n10/01/2024,1\n11/01/2024,2\n01/02/2024,3\n"), time_column="d")
    assert s.time_kind == "%d/%m/%Y"
    with pytest.raises(CsvError, match="day-first and as month-first equally well"):
        read_series(_write(tmp_path, "f.csv", "d,v\n01/02/2024,1\n02/02/2024,2\n03/02/2024,3\n"), time_column="d")


def test_unknown_column_lists_the_available_ones(tmp_path):
    p = _write(tmp_path, "x.csv", "ts,a,b\n2024-01-01,1,2\n")
    with pytest.raises(CsvError, match=r"x\.csv: no time column 'time'; the columns are: 'ts', 'a', 'b'"):
        read_series(p, time_column="time")
    with pytest.raises(CsvError, match=r"no value column 'c'"):
        read_series(p, time_column="ts", value_columns=["a", "c"])


def test_unparseable_time_names_line_and_value(tmp_path):
    p = _write(tmp_path, "bad.csv", "ts,a\n2024-01-01 00:00:00,1\n2024-01-01 00:01:00,2\n2024-13-45 00:02:00,3\n")
    with pytest.raises(CsvError, match=r"bad\.csv: time column 'ts' at line 4: '2024-13-45 00:02:00'"):
        read_series(p, time_column="ts")
    p = _write(tmp_path, "empty_t.csv", "ts,a\n2024-01-01,1\n,2\n")
    with pytest.raises(CsvError, match=r"line 3: empty cell"):
        read_series(p, time_column="ts")


def test_ragged_row_names_the_line(tmp_path):
    p = _write(tmp_path, "r.csv", "ts,a,b\n1,1,2\n2,3,4\n3,5,6,7\n")
    with pytest.raises(CsvError, match=r"r\.csv: line 4 has 4 fields, expected 3"):
        read_series(p, time_column="ts")


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(CsvError, match="no such file"):
        read_series(tmp_path / "nope.csv")
    with pytest.raises(CsvError, match="empty"):
        read_series(_write(tmp_path, "e.csv", "\n\n"))
    with pytest.raises(CsvError, match="no numeric value column"):
        read_series(_write(tmp_path, "t.csv", "a,b\nx,y\nz,w\n"))


def test_label_columns_warned_and_excludable(tmp_path):
    p = _write(tmp_path, "l.csv", "ts,v,is_anomaly\n1,1.0,0\n2,2.0,1\n")
    s = read_series(p, time_column="ts")
    assert s.columns == ["v", "is_anomaly"] and any("label" in w for w in s.warnings)
    assert read_series(p, time_column="ts", exclude_columns=["is_anomaly"]).columns == ["v"]


def test_baseline_until_and_writer_keep_original_text(tmp_path):
    p = _write(tmp_path, "b.csv", "t;v\n01.01.2024 00:00;1\n01.01.2024 00:10;2\n01.01.2024 00:20;3\n")
    s = read_series(p, time_column="t")
    assert baseline_rows_until(s, "01.01.2024 00:10") == 2
    assert baseline_rows_until(s, "2024-01-01T00:15:00") == 2
    with pytest.raises(CsvError, match="not a time"):
        baseline_rows_until(s, "yesterday")
    out = tmp_path / "o.csv"
    write_scores(out, "t", s.time_text, np.array([0.0, 1.25, 7.0]), np.array([0, 0, 1]))
    assert out.read_text().splitlines() == ["t,score,is_anomaly", "01.01.2024 00:00,0,0", "01.01.2024 00:10,1.25,0",
                                            "01.01.2024 00:20,7,1"]


def test_explicit_delimiter_and_decimal_override_detection(tmp_path):
    p = _write(tmp_path, "o.csv", "t;a;b\n1;1,5;2\n2;2,5;3\n")
    s = read_series(p, time_column="t", decimal=".")  # told '.', so '1,5' is not a number
    assert s.decimal == "." and s.columns == ["b"] and any("'a' has no numeric value" in w for w in s.warnings)
    s = read_series(p, time_column="t", delimiter=";", decimal=",")
    np.testing.assert_allclose(s.values[:, 0], [1.5, 2.5])
    with pytest.raises(CsvError, match="cannot also be the delimiter"):
        read_series(p, delimiter=",", decimal=",")
    with pytest.raises(CsvError, match="decimal mark must be"):
        read_series(p, decimal=":")
    t = _write(tmp_path, "t.tsv", "t\tv\n1\t2\n2\t3\n")
    assert read_series(t, time_column="t", delimiter="tab").delimiter == "\t"


def test_time_column_detected_by_name_or_dates_when_not_given(tmp_path):
    s = read_series(_write(tmp_path, "y.csv", "timestamp,value,is_anomaly\n1,5.0,0\n2,6.0,0\n3,7.0,1\n"),
                    exclude_columns=["is_anomaly"])
    assert s.time_column == "timestamp" and s.time_kind == "index" and s.columns == ["value"]
    assert any("time column 'timestamp' detected" in w for w in s.warnings)
    s = read_series(_write(tmp_path, "d.csv", "when;v\n01.02.2024 10:00;1\n01.02.2024 10:05;2\n"))
    assert s.time_column == "when" and s.times[1] - s.times[0] == 300
    s = read_series(_write(tmp_path, "n.csv", "a,b\n1,2\n3,4\n"))  # numbers only: no time column, rows numbered
    assert s.time_column is None and s.columns == ["a", "b"] and s.time_text == ["0", "1"]


def test_comment_preamble_is_skipped_and_lines_still_count_from_the_file(tmp_path):
    # the provenance line `canopy twin weather` writes before its header
    p = tmp_path / "weather.csv"
    p.write_text("# generated by canopy twin weather; units: t [°C]\n\ntime,t,rh\n"
                 "2025-01-10T00:00:00Z,0.5,51\n2025-01-10T01:00:00Z,0.25,52\n2025-01-10T0X:00:00Z,0.1,53\n")
    with pytest.raises(CsvError, match=r"time column 'time' at line 6: '2025-01-10T0X:00:00Z'"):
        read_series(p, time_column="time")
    p.write_text("# provenance\ntime,t,rh\n2025-01-10T00:00:00Z,0.5,51\n2025-01-10T01:00:00Z,0.25,52\n")
    s = read_series(p, time_column="time")
    assert s.columns == ["t", "rh"] and s.first_data_line == 3
    assert s.values.shape == (2, 2) and s.values[1, 0] == 0.25
