"""Legacy climate-computer CSV exports through `canopy ingest --csv`, against a real PostgreSQL
server: the exports written here are messy on purpose (delimiters, decimal commas mixed with
points, day-first dates, local time across both DST jumps, sentinels, logger dropouts, monthly
files that overlap, a preamble line, Windows-1252 bytes), and what the rollups hold is compared
with the UTC truth the exports were written from."""

from __future__ import annotations

import math
import tomllib
from datetime import datetime, timedelta, timezone
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pytest
import sqlalchemy as sa
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from backend.archive import LocalStore
from backend.catalog import register_file
from backend.errors import UnknownFacility
from backend.ingest.legacy import LegacyCsvError, MappingError, import_csv, load_catalogue, suggest_map
from backend.ingest.legacy.parse import parse_number
from twin.telemetry.reader import open_telemetry
from twin.telemetry.validate import check_file

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "datasets" / "facilities" / "glass-greenhouse.toml"
FAC = "glass-greenhouse"
AMS = ZoneInfo("Europe/Amsterdam")
STEP = timedelta(minutes=10)

# Autumn 2025: CEST ends 2025-10-26 03:00 local (01:00 UTC); spring 2025: CEST starts 2025-03-30
# 02:00 local (01:00 UTC).
OCT_START = datetime(2025, 10, 25, 21, 0, tzinfo=timezone.utc)  # 23:00 CEST
OCT_ROWS = 42  # to 03:50 UTC: both passes through 02:00-02:59 local
MAR_START = datetime(2025, 3, 29, 23, 0, tzinfo=timezone.utc)  # 00:00 CET
MAR_ROWS = 24  # to 02:50 UTC: 00:00 CET .. 04:50 CEST, no local 02:xx

SENTINEL_T = datetime(2025, 10, 25, 22, 0, tzinfo=timezone.utc)  # temperature -214748000
SENTINEL_CO2 = datetime(2025, 10, 26, 3, 0, tzinfo=timezone.utc)  # CO2 32767
ZERO_T = datetime(2025, 10, 26, 2, 30, tzinfo=timezone.utc)  # a logger dropout: all zeros
OOR_T = datetime(2025, 10, 26, 0, 20, tzinfo=timezone.utc)  # RH 130 % (first pass of the repeated hour)


def truth(t: datetime) -> dict[str, float]:
    """Values at a UTC time, exact in one decimal (°C, %, ppm, tenths of °C for zone 2)."""
    m = int((t - datetime(2025, 1, 1, tzinfo=timezone.utc)).total_seconds() // 600)
    return {"t1": round(15 + (m % 97) / 10, 1), "rh2": round(60 + (m % 31) / 2, 1), "co2": float(400 + m % 200),
            "t2": float(180 + m % 50)}


def expected(t: datetime) -> dict[str, float | None]:
    """What the import must store at a UTC time (None: missing)."""
    v = truth(t)
    out: dict[str, float | None] = {"t1": v["t1"], "rh2": v["rh2"], "co2": v["co2"], "t2": v["t2"] * 0.1}
    if t == SENTINEL_T:
        out["t1"] = None
    if t == SENTINEL_CO2:
        out["co2"] = None
    if t == ZERO_T:
        out = dict.fromkeys(out)
    if t == OOR_T:
        out["rh2"] = 130.0
    return out


HEAD = ["Afd 1 Kasluchttemp [°C]", "Comp.2 RV [%]", "Abt. 3 CO2-Gehalt", "Afd 2 Kasluchttemp [0,1 °C]",
        "Afd 1 Raamstand [%]"]


def _cells(t: datetime, i: int, comma: bool) -> list[str]:
    v = truth(t)
    vals = [v["t1"], v["rh2"], v["co2"], v["t2"], 12.0]
    if t == SENTINEL_T:
        vals[0] = -214748000
    if t == SENTINEL_CO2:
        vals[2] = 32767
    if t == OOR_T:
        vals[1] = 130.0
    cells = []
    for j, x in enumerate(vals):
        s = f"{x:g}" if float(x) == int(x) else f"{x:.1f}"
        if comma and (i + j) % 3:  # decimal commas mixed with points in one file
            s = s.replace(".", ",")
        cells.append(s)
    if t == ZERO_T:
        cells = ["0", "0,0", "0.0", "0", "0"]
    return cells


def write_october(path: Path, rows: range) -> None:
    """';'-separated, Windows-1252, a preamble line, quoted Dutch headers, separate day-first
    date and time columns, local time with the autumn repeated hour."""
    lines = ["Priva export;Afdeling 1-3;", ";".join(['"Datum"', '"Tijd"'] + [f'"{h}"' for h in HEAD])]
    for i in rows:
        t = OCT_START + i * STEP
        loc = t.astimezone(AMS)
        lines.append(";".join([f"{loc:%d-%m-%Y}", f"{loc:%H:%M}"] + _cells(t, i, comma=True)))
    path.write_bytes(("\r\n".join(lines) + "\r\n").encode("cp1252"))


def write_march(path: Path) -> None:
    """','-separated UTF-8 with one 'Datum/Tijd' column (day/month/year), decimal commas in
    quoted fields, local time across the spring gap."""
    lines = [",".join(['"Datum/Tijd"'] + [f'"{h}"' for h in HEAD])]
    for i in range(MAR_ROWS):
        t = MAR_START + i * STEP
        loc = t.astimezone(AMS)
        cells = [f'"{c}"' if "," in c else c for c in _cells(t, i, comma=True)]
        lines.append(",".join([f"{loc:%d/%m/%Y %H:%M:%S}"] + cells))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


MAP = """\
timezone = "Europe/Amsterdam"
date_column = "Datum"
time_column = "Tijd"
missing_values = [-214748000, -9999, 32767]

[columns."Afd 1 Kasluchttemp [°C]"]
zone = "compartment-1"
point = "air_t_1"

[columns."Comp.2 RV [%]"]
zone = "compartment-2"
point = "air_rh_1"

[columns."Abt. 3 CO2-Gehalt"]
zone = "compartment-3"
point = "co2_1"

[columns."Afd 2 Kasluchttemp [0,1 °C]"]
zone = "compartment-2"
point = "air_t_1"
scale = 0.1
"""
MAP_MARCH = MAP.replace('date_column = "Datum"\ntime_column = "Tijd"\n', 'datetime_column = "Datum/Tijd"\n')


@pytest.fixture
def store(tmp_path) -> LocalStore:
    return LocalStore(tmp_path / "archive")


@pytest.fixture
def facility(committed_engine) -> str:
    with Session(committed_engine) as s:
        register_file(s, SPEC)
        s.commit()
    return FAC


@pytest.fixture
def exports(tmp_path) -> dict[str, Path]:
    """October in two monthly files overlapping by three rows (and a third file, November, that
    repeats the last row), March in one file with its own map."""
    d = tmp_path / "csv"
    d.mkdir()
    a, b, c = d / "2025-10a.csv", d / "2025-10b.csv", d / "2025-11.csv"
    write_october(a, range(0, 24))
    write_october(b, range(21, OCT_ROWS - 1))
    write_october(c, range(OCT_ROWS - 2, OCT_ROWS))
    m = d / "2025-03.csv"
    write_march(m)
    (tmp_path / "map.toml").write_text(MAP, encoding="utf-8")
    (tmp_path / "map-march.toml").write_text(MAP_MARCH, encoding="utf-8")
    return {"a": a, "b": b, "c": c, "march": m, "map": tmp_path / "map.toml", "map_march": tmp_path / "map-march.toml"}


def rollup_1m(engine, zone: str, point: str) -> dict[int, tuple[int, float, float, float]]:
    with engine.connect() as conn:
        rows = conn.execute(sa.text(
            "SELECT extract(epoch FROM r.bucket)::bigint, r.n, r.vsum, r.vmin, r.vmax FROM rollup_1m r "
            "JOIN points p ON p.id = r.point_id JOIN zones z ON z.id = p.zone_id "
            "WHERE z.key = :z AND p.name = :p ORDER BY r.bucket"), {"z": zone, "p": point}).all()
    return {int(b): (int(n), float(s), float(lo), float(hi)) for b, n, s, lo, hi in rows}


def counts(engine) -> dict[str, float]:
    with engine.connect() as conn:
        out = {t: conn.execute(sa.text(f"SELECT count(*) FROM {t}")).scalar()
               for t in ("archive_objects", "zone_coverage", "ingest_events", "rollup_1m", "rollup_1h")}
        out["vsum"] = float(conn.execute(sa.text("SELECT coalesce(sum(vsum), 0) FROM rollup_1m")).scalar())
    return out


POINTS = {"t1": ("compartment-1", "air_t_1"), "rh2": ("compartment-2", "air_rh_1"),
          "co2": ("compartment-3", "co2_1"), "t2": ("compartment-2", "air_t_1")}


def check_rollups(engine, times: list[datetime]) -> None:
    for key, (zone, point) in POINTS.items():
        got = rollup_1m(engine, zone, point)
        want = {int(t.timestamp()): expected(t)[key] for t in times}
        want = {b: v for b, v in want.items() if v is not None}
        assert sorted(got) == sorted(want), (key, sorted(set(got) ^ set(want)))
        for b, v in want.items():
            n, s, lo, hi = got[b]
            assert n == 1 and math.isclose(s, float(np.float32(v)), rel_tol=1e-6), (key, b, got[b], v)


def test_october_files_any_order_land_on_the_right_utc_minutes(committed_engine, facility, exports, store):
    res = import_csv([exports["c"], exports["a"], exports["b"]], facility_id=FAC, map_path=exports["map"],
                     engine=committed_engine, store=store)
    assert res.status == "ingested", res.summary_lines()
    conv = res.conv
    times = [OCT_START + i * STEP for i in range(OCT_ROWS)]
    assert conv.rows_read == 24 + 20 + 2 and conv.duplicate_rows == 4 and conv.t_ns.size == OCT_ROWS
    assert [int(t) for t in conv.t_ns] == [int(t.timestamp()) * 10**9 for t in times]
    # both passes of 02:00-02:59 local: 6 rows each, in file a and b, and no two on one UTC minute
    assert conv.flagged["dst_repeated_hour"] == 12
    assert conv.flagged["sentinel"] == 2 and conv.flagged["all_zero_row"] == 1 and conv.flagged["out_of_range"] == 1
    assert conv.ignored == {"Afd 1 Raamstand [%]": 3}
    assert conv.per_point["compartment-1/air_t_1"] == {"samples": OCT_ROWS - 2, "missing": 2, "out_of_range": 0}
    assert conv.per_point["compartment-2/air_rh_1"] == {"samples": OCT_ROWS - 1, "missing": 1, "out_of_range": 1}
    check_rollups(committed_engine, times)
    # the repeated hour: 02:10 local twice, 60 min apart on the UTC line, with each pass's value
    first, second = datetime(2025, 10, 26, 0, 10, tzinfo=timezone.utc), datetime(2025, 10, 26, 1, 10, tzinfo=timezone.utc)
    assert first.astimezone(AMS).strftime("%H:%M") == second.astimezone(AMS).strftime("%H:%M") == "02:10"
    t1 = rollup_1m(committed_engine, "compartment-1", "air_t_1")
    assert t1[int(first.timestamp())][1] != t1[int(second.timestamp())][1]
    # the dropout row and the sentinels are missing, not zero; nothing stored is 0
    assert int(ZERO_T.timestamp()) not in t1 and int(SENTINEL_T.timestamp()) not in t1
    assert all(v[1] != 0 for v in t1.values())
    with committed_engine.connect() as conn:
        ev = conn.execute(sa.text(
            "SELECT e.code, z.key, p.name, e.sample_count, e.start_ns, e.detail->>'source' FROM ingest_events e "
            "JOIN zones z ON z.id = e.zone_id LEFT JOIN points p ON p.id = e.point_id "
            "WHERE e.code IN ('out_of_range', 'device_fault') ORDER BY 1, 2, 3, 6")).all()
    sender = [(c, z, p, n, s) for c, z, p, n, s, src in ev if src is None]
    assert ("out_of_range", "compartment-2", "air_rh_1", 1, int(OOR_T.timestamp()) * 10**9) in sender
    # the dropout row is flagged DEVICE_FAULT on every mapped point (one event each)
    faults = sorted((z, p) for c, z, p, n, s in sender if c == "device_fault" and s == int(ZERO_T.timestamp()) * 10**9)
    assert faults == sorted(POINTS.values())
    # the out-of-range value is flagged, not dropped
    rh = rollup_1m(committed_engine, "compartment-2", "air_rh_1")
    assert rh[int(OOR_T.timestamp())][1] == 130.0


def test_spring_gap_datetime_column_and_reimport_stores_nothing(committed_engine, facility, exports, store):
    res = import_csv([exports["march"]], facility_id=FAC, map_path=exports["map_march"], engine=committed_engine,
                     store=store)
    assert res.status == "ingested"
    times = [MAR_START + i * STEP for i in range(MAR_ROWS)]
    # 01:50 CET is followed by 03:00 CEST: 10 minutes apart in UTC, not 70
    locs = [t.astimezone(AMS).strftime("%H:%M") for t in times]
    assert "01:50" in locs and locs[locs.index("01:50") + 1] == "03:00"
    assert [int(t) for t in res.conv.t_ns] == [int(t.timestamp()) * 10**9 for t in times]
    assert res.conv.flagged["dst_repeated_hour"] == 0
    check_rollups(committed_engine, times)
    before = counts(committed_engine)
    again = import_csv([exports["march"]], facility_id=FAC, map_path=exports["map_march"], engine=committed_engine,
                       store=store)
    assert again.status == "already_ingested" and again.mcap_sha256 == res.mcap_sha256
    assert "already ingested" in again.summary_lines()[-1]
    assert counts(committed_engine) == before
    # October: files in another order give the same MCAP; a subset of what is stored adds nothing
    o1 = import_csv([exports["a"], exports["b"], exports["c"]], facility_id=FAC, map_path=exports["map"],
                    engine=committed_engine, store=store)
    after = counts(committed_engine)
    assert o1.status == "ingested" and after["archive_objects"] == before["archive_objects"] + 1
    o2 = import_csv([exports["b"], exports["c"], exports["a"]], facility_id=FAC, map_path=exports["map"],
                    engine=committed_engine, store=store)
    assert o2.status == "already_ingested" and o2.mcap_sha256 == o1.mcap_sha256
    sub = import_csv([exports["b"]], facility_id=FAC, map_path=exports["map"], engine=committed_engine, store=store)
    assert sub.status == "nothing_new" and "nothing new stored" in sub.summary_lines()[-1]
    assert counts(committed_engine) == after
    assert len(list(store.keys())) == 2


def _edit(path: Path, old: str, new: str) -> None:
    raw = path.read_bytes().decode("cp1252")
    assert old in raw
    path.write_bytes(raw.replace(old, new, 1).encode("cp1252"))


def _line_of(path: Path, needle: str) -> int:
    return next(i for i, ln in enumerate(path.read_bytes().decode("cp1252").splitlines(), 1) if needle in ln)


@pytest.mark.parametrize("case", ["number", "date", "column", "gap", "conflict", "zone", "point", "timezone",
                                  "facility", "future"])
def test_errors_name_file_line_and_column(committed_engine, facility, exports, store, case):
    a, b, m = exports["a"], exports["b"], exports["map"]
    files = [a]
    fac = FAC
    want: list[str] = []
    exc_type: type[Exception] = LegacyCsvError
    loc5 = (OCT_START + 5 * STEP).astimezone(AMS)
    row5 = f"{loc5:%d-%m-%Y};{loc5:%H:%M};"
    if case == "number":
        line = _line_of(a, row5)
        raw = a.read_bytes().decode("cp1252").splitlines()[line - 1].split(";")
        _edit(a, row5 + raw[2], row5 + "12,3,4")
        want = [str(a), f"line {line}", "'Afd 1 Kasluchttemp [°C]'", "'12,3,4'"]
    elif case == "date":
        line = _line_of(a, row5)
        _edit(a, row5, f"32-10-2025;{loc5:%H:%M};")
        want = [str(a), f"line {line}", "column 'Datum'", "'32-10-2025'"]
    elif case == "column":
        _edit(b, '"Abt. 3 CO2-Gehalt"', '"Abt. 3 CO2"')
        files = [a, b]
        want = [str(b), "line 2", "'Abt. 3 CO2-Gehalt'", "not in the header"]
    elif case == "gap":
        files = [exports["march"]]
        m = exports["map_march"]
        raw = files[0].read_text(encoding="utf-8")
        files[0].write_text(raw.replace("30/03/2025 03:00:00", "30/03/2025 02:30:00", 1), encoding="utf-8")
        line = _line_of(files[0], "30/03/2025 02:30:00")
        want = [str(files[0]), f"line {line}", "'Datum/Tijd'", "2025-03-30 02:30:00 does not exist",
                "Europe/Amsterdam"]
    elif case == "conflict":
        t = OCT_START + 22 * STEP  # in both a and b
        loc = t.astimezone(AMS)
        row = f"{loc:%d-%m-%Y};{loc:%H:%M};"
        line = _line_of(b, row)
        raw = b.read_bytes().decode("cp1252").splitlines()[line - 1].split(";")
        _edit(b, row + raw[2], row + "40,0")
        files = [a, b]
        want = [str(a), str(b), f"line {line}", "'Afd 1 Kasluchttemp [°C]'", "expected overlapping rows to agree"]
    elif case in ("zone", "point", "timezone"):
        exc_type = MappingError
        old, new = {"zone": ('zone = "compartment-3"', 'zone = "kas-9"'),
                    "point": ('point = "air_rh_1"', 'point = "rh_99"'),
                    "timezone": ('timezone = "Europe/Amsterdam"', 'timezone = "Europe/Atlantis"')}[case]
        text = m.read_text(encoding="utf-8")
        m.write_text(text.replace(old, new), encoding="utf-8")
        line = next(i for i, ln in enumerate(m.read_text(encoding="utf-8").splitlines(), 1) if new in ln)
        want = [str(m), {"zone": "'kas-9'", "point": "'rh_99'", "timezone": "'Europe/Atlantis'"}[case],
                {"zone": "compartment-1", "point": "air_rh_2", "timezone": "IANA"}[case]]
        if case == "timezone":
            want.append(f"line {line}")
        else:  # the table's header line
            want.append("line " + str(line - (1 if case == "zone" else 2)))
    elif case == "facility":
        exc_type = UnknownFacility
        fac = "atlantis"
        want = ["'atlantis'", FAC, "canopy facility register"]
    now_ns = None
    if case == "future":  # a server clock at row 10: row 11 is 10 minutes ahead (tolerance 5 minutes)
        now_ns = int((OCT_START + 10 * STEP).timestamp()) * 10**9
        loc = (OCT_START + 11 * STEP).astimezone(AMS)
        want = [str(a), f"line {_line_of(a, f'{loc:%d-%m-%Y};{loc:%H:%M};')}", "lies in the future"]
    with pytest.raises(exc_type) as ei:
        import_csv(files, facility_id=fac, map_path=m, engine=committed_engine, store=store, now_ns=now_ns)
    msg = str(ei.value)
    for w in want:
        assert w in msg, (w, msg)
    assert counts(committed_engine)["archive_objects"] == 0 and not list(store.keys())


def test_suggested_map_maps_the_obvious_headers_and_imports(committed_engine, facility, exports, store, tmp_path):
    text = suggest_map([exports["a"], exports["b"]], load_catalogue(committed_engine, FAC))
    doc = tomllib.loads(text)
    assert doc["date_column"] == "Datum" and doc["time_column"] == "Tijd" and doc["delimiter"] == ";"
    assert doc["date_format"] == "%d-%m-%Y" and doc["time_format"] == "%H:%M" and doc["encoding"] == "cp1252"
    assert doc["timezone"] == "America/Detroit"  # the facility's, to be checked by whoever imports
    cols = doc["columns"]
    assert cols["Afd 1 Kasluchttemp [°C]"] == {"zone": "compartment-1", "point": "air_t_1"}
    assert cols["Comp.2 RV [%]"] == {"zone": "compartment-2", "point": "air_rh_1"}
    assert cols["Abt. 3 CO2-Gehalt"] == {"zone": "compartment-3", "point": "co2_1"}
    assert cols["Afd 2 Kasluchttemp [0,1 °C]"] == {"zone": "compartment-2", "point": "air_t_1", "scale": 0.1,
                                                   "offset": 0.0}  # tenths of a degree
    assert "Afd 1 Raamstand [%]" not in cols
    assert '# "Afd 1 Raamstand [%]": vent position; zone compartment-1 has no such point' in text
    # the suggestion, with the controller's zone, imports like the hand-written map
    fixed = text.replace('timezone = "America/Detroit"', 'timezone = "Europe/Amsterdam"')
    (tmp_path / "suggested.toml").write_text(fixed, encoding="utf-8")
    res = import_csv([exports["a"], exports["b"], exports["c"]], facility_id=FAC,
                     map_path=tmp_path / "suggested.toml", engine=committed_engine, store=store)
    assert res.status == "ingested"
    check_rollups(committed_engine, [OCT_START + i * STEP for i in range(OCT_ROWS)])


def test_cli_suggest_import_and_repeat(committed_engine, facility, exports, tmp_path, db_url, monkeypatch):
    from backend.cli import app
    from backend.config import get_settings

    monkeypatch.setenv("DATABASE_URL", db_url)
    monkeypatch.setenv("CANOPY_HOME", str(tmp_path / "home"))
    get_settings.cache_clear()
    arch = str(tmp_path / "arch")
    try:
        r = CliRunner().invoke(app, ["ingest", "--csv", str(exports["a"]), "--facility", FAC, "--suggest-map"])
        assert r.exit_code == 0, r.output
        assert tomllib.loads(r.output)["columns"]["Comp.2 RV [%]"]["point"] == "air_rh_1"
        args = ["ingest", "--csv", str(exports["a"]), str(exports["b"]), str(exports["c"]), "--facility", FAC,
                "--map", str(exports["map"]), "--archive", arch, "--mcap-out", str(tmp_path / "out.mcap")]
        r = CliRunner().invoke(app, args)
        assert r.exit_code == 0, r.output
        out = r.output
        assert "3 files, 46 rows read, 4 overlapping rows merged, 42 samples" in out
        assert "compartment-2/air_rh_1: 41 / 1 / 1" in out
        assert ("flagged: 2 sentinel values, 1 all-zero rows, 1 out of range, 12 rows in a DST repeated hour" in out)
        assert "ignored columns (no point mapped): 'Afd 1 Raamstand [%]'" in out
        assert f"MCAP: {tmp_path / 'out.mcap'}" in out and "ingested: canopy glass-greenhouse, 126 messages" in out
        # the file kept is a valid Canopy file; each zone packs all its registered points, the
        # unmapped ones NaN + MISSING in every message
        assert check_file(tmp_path / "out.mcap", canopy="require") == []
        with open_telemetry(tmp_path / "out.mcap") as tf:
            zb = tf.read_zone_batch("compartment-2")
            names = [p.name for p in tf.catalogues["compartment-2"]]
        assert zb.values.shape == (42, 36) and names[:6] == ["air_t_1", "air_t_2", "air_t_3", "air_t_4", "air_rh_1",
                                                             "air_rh_2"]
        mapped = [names.index("air_t_1"), names.index("air_rh_1")]
        others = [i for i in range(36) if i not in mapped]
        assert np.isnan(zb.values[:, others]).all() and (zb.quality[:, others] == 1).all()
        assert np.isfinite(zb.values[:, mapped]).sum() == 41 + 41  # t2: the dropout row; rh: the same row
        r = CliRunner().invoke(app, args)
        assert r.exit_code == 0 and "nothing new stored: this import's MCAP is already ingested" in r.output
        r = CliRunner().invoke(app, ["ingest", "--csv", str(exports["a"]), "--facility", FAC])
        assert r.exit_code == 2 and "expected --map MAP.toml" in r.output
        r = CliRunner().invoke(app, ["ingest", "--csv", str(exports["a"]), "--facility", "atlantis", "--map",
                                     str(exports["map"]), "--archive", arch])
        assert r.exit_code == 2 and "UnknownFacility" in r.output and "'atlantis'" in r.output
    finally:
        get_settings.cache_clear()
    assert len(list(LocalStore(tmp_path / "arch").keys())) == 1


# ------------------------------------------------------------------------ parsing without a database


@pytest.mark.parametrize("text,value", [("12,5", 12.5), ("12.5", 12.5), ("-0,25", -0.25), ("1.234,5", 1234.5),
                                        ("1,234.5", 1234.5), ("400", 400.0), (" 7 ", 7.0), ("", None),
                                        ("---", None), ("NaN", None), ("1.050", 1.05)])
def test_parse_number(text, value):
    x = parse_number(text)
    assert (math.isnan(x) if value is None else x == value)


@pytest.mark.parametrize("text", ["12,3,4", "1.2.3", "12a", "1,2.3", "1_000", "inf"])
def test_parse_number_rejects(text):
    with pytest.raises(ValueError, match="expected"):
        parse_number(text)


def test_repeated_hour_sorted_by_local_time(tmp_path):
    """An export sorted by local time lists both passes interleaved: each repeated time's second
    row is standard time."""
    from backend.ingest.legacy.parse import ParseSpec, parse_file

    rows = ["Datum;Tijd;T", "26-10-2025;01:30;1", "26-10-2025;02:00;2", "26-10-2025;02:00;3", "26-10-2025;02:30;4",
            "26-10-2025;02:30;5", "26-10-2025;03:00;6"]
    p = tmp_path / "sorted.csv"
    p.write_text("\n".join(rows), encoding="utf-8")
    pf = parse_file(p, ParseSpec(timezone="Europe/Amsterdam", columns=("T",), date_column="Datum", time_column="Tijd"))
    utc = [datetime.fromtimestamp(int(t) / 1e9, tz=timezone.utc).strftime("%H:%M") for t in pf.t_ns]
    assert utc == ["23:30", "00:00", "01:00", "00:30", "01:30", "02:00"]
    assert pf.values[:, 0].tolist() == [1, 2, 3, 4, 5, 6] and pf.dst_repeated_rows == 4


@pytest.mark.parametrize("header,comp,kind", [
    ("Afd 1 Kasluchttemp [°C]", 1, "air_t"), ("Comp.2 RV [%]", 2, "air_rh"), ("Abt. 3 CO2-Gehalt", 3, "co2"),
    ("Abteilung 3 Luftfeuchte [%]", 3, "air_rh"), ("Abt. 3 Lufttemperatur", 3, "air_t"),
    ("Afd 1 Raamstand lij [%]", 1, "vent_position"), ("Afd 2 Buistemp onder [°C]", 2, "pipe_t"),
    ("Afd 4 Scherm [%]", 4, "screen_position"), ("Afd 1 Belichting", 1, "lamp"), ("Kas 2 Bladtemp", 2, "leaf_t"),
    ("Straling buiten [W/m²]", None, "radiation"), ("Afd 3 PAR [µmol/m2/s]", 3, "ppfd"),
    ("Buitentemp [°C]", None, "outdoor_t"), ("Afd 1 Status", 1, None)])
def test_classify_headers(header, comp, kind):
    from backend.ingest.legacy.mapping import classify

    assert classify(header)[:2] == (comp, kind)


def test_tab_export_with_units_line_and_2400(tmp_path):
    """Tab-separated, a units line under the header (skip_after_header), 24:00 as the next day's
    midnight, thousands separators next to the other decimal mark, a fixed-offset zone."""
    from backend.ingest.legacy.parse import ParseSpec, parse_file

    rows = ["Date\tTime\tCO2\tT", "\t\t[ppm]\t[°C]", "31.12.2025\t23:30\t1.050,5\t20,1",
            "31.12.2025\t24:00\t1,100.0\t20.2", "01.01.2026\t00:30\t\t-9999"]
    p = tmp_path / "tab.txt"
    p.write_text("\n".join(rows), encoding="utf-8")
    spec = ParseSpec(timezone="Etc/GMT-1", columns=("CO2", "T"), date_column="Date", time_column="Time",
                     skip_after_header=1, missing_values=(-9999.0,))
    pf = parse_file(p, spec)
    assert pf.delimiter == "\t" and pf.date_format == "%d.%m.%Y" and pf.lines.tolist() == [3, 4, 5]
    utc = [datetime.fromtimestamp(int(t) / 1e9, tz=timezone.utc).isoformat() for t in pf.t_ns]
    assert utc == ["2025-12-31T22:30:00+00:00", "2025-12-31T23:00:00+00:00", "2025-12-31T23:30:00+00:00"]
    assert pf.values[:2].tolist() == [[1050.5, 20.1], [1100.0, 20.2]]
    assert np.isnan(pf.values[2]).all() and pf.sentinels.tolist() == [0, 1] and pf.empty.tolist() == [1, 0]


def test_short_row_names_its_line(tmp_path):
    from backend.ingest.legacy.parse import ParseSpec, parse_file

    p = tmp_path / "short.csv"
    p.write_text("Datum;Tijd;T;RV\n01-10-2025;10:00;20;70\n01-10-2025;10:05;20\n", encoding="utf-8")
    with pytest.raises(LegacyCsvError, match=r"short\.csv: line 3: expected 4 fields \(the header's, line 1\), found 3"):
        parse_file(p, ParseSpec(timezone="UTC", columns=("T",), date_column="Datum", time_column="Tijd"))
