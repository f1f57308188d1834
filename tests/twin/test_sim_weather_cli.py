"""Issue 11 item 9: ``canopy twin simulate --weather FILE`` (EPW, TMY3, Canopy weather CSV), the
actuator and weather columns of its output, and an open-loop replay of a run on the same weather.
"""

from __future__ import annotations

import calendar
import shutil
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from backend.cli import app
from twin.errors import TwinError
from twin.sim.runner import read_parquet
from twin.spec.load import DATA_DIR
from twin.weather import generate_weather

CANOPY = shutil.which("canopy", path=str(Path(sys.executable).parent))
FARM = str(DATA_DIR / "small-indoor-farm.toml")  # Columbus, Ohio: UTC-5 standard time
START = "2025-07-01T00:00:00Z"
T0 = calendar.timegm((2025, 7, 1, 0, 0, 0))


def _iso(t: float) -> str:
    return datetime.fromtimestamp(t, tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _hourly(hours: int = 30, t0: float = T0 - 3 * 3600):
    """Hourly weather (a generated Columbus series, warmed 7 K so it differs from any seed's)."""
    w = generate_weather(station="OH-columbus", start=datetime.fromtimestamp(t0, tz=timezone.utc),
                         days=hours / 24.0, seed=11, step_s=3600.0)
    return w.time_s, np.round(w.t_air_c + 7.0, 2), np.round(w.rh_pct, 1), np.round(w.ghi_w_m2, 1), \
        np.round(w.wind_m_s, 2)


def _write_csv(path: Path, *, co2: float | None = None, rows: int = 30, edit=None) -> Path:
    t, ta, rh, ghi, wind = _hourly(rows)
    head = "time,t_air_c,rh_pct,ghi_w_m2,wind_m_s" + (",co2_ppm" if co2 is not None else "")
    lines = ["# Canopy weather CSV: degC, %, W/m2, m/s, umol/mol", head]
    for i in range(t.size):
        row = [_iso(t[i]), f"{ta[i]}", f"{rh[i]}", f"{ghi[i]}", f"{wind[i]}"] + ([f"{co2}"] if co2 is not None else [])
        lines.append(",".join(row))
    if edit is not None:
        lines = edit(lines)
    path.write_text("\n".join(lines) + "\n")
    return path


def _simulate(tmp_path, *args, name="run.parquet", days="0.25", controller="baseline"):
    out = tmp_path / name
    res = CliRunner().invoke(app, ["twin", "simulate", "--facility", FARM, "--days", days, "--start", START,
                                   "--controller", controller, "--out", str(out), *args])
    return res, out


def _ok(res):
    assert res.exit_code == 0, (res.output[-1500:], res.exception)


def _one_zone(cols, name):
    z = cols["zone"]
    m = z == z[0]
    return cols["time_s"][m], cols[name][m]


def test_csv_weather_drives_the_run_and_the_output_shows_it(tmp_path):
    csv = _write_csv(tmp_path / "w.csv", co2=900.0)
    res, out = _simulate(tmp_path, "--weather", str(csv))
    _ok(res)
    cols, md = read_parquet(out)
    assert md["canopy.weather"] == str(csv)
    t_file, ta, rh, _, wind = _hourly()
    t, t_out = _one_zone(cols, "t_out_c")
    np.testing.assert_allclose(t_out, np.interp(t, t_file, ta), atol=1e-9)  # the file, interpolated
    np.testing.assert_allclose(_one_zone(cols, "rh_out_pct")[1], np.interp(t, t_file, rh), atol=1e-9)
    np.testing.assert_allclose(_one_zone(cols, "wind_m_s")[1], np.interp(t, t_file, wind), atol=1e-9)
    assert np.all(cols["co2_out_ppm"] == 900.0)
    # outdoor CO2 reaches the rooms (infiltration): same run with 420 ppm outdoors differs
    res2, out2 = _simulate(tmp_path, "--weather", str(_write_csv(tmp_path / "w420.csv", co2=420.0)),
                           name="run420.parquet")
    _ok(res2)
    cols2, _ = read_parquet(out2)
    assert cols["co2_ppm"].mean() > cols2["co2_ppm"].mean() + 1.0
    # and the run differs from the default (climate normals) weather
    res3, out3 = _simulate(tmp_path, name="normals.parquet")
    _ok(res3)
    cols3, md3 = read_parquet(out3)
    assert md3["canopy.weather"] == "normals" and np.abs(cols3["t_out_c"] - cols["t_out_c"]).max() > 1.0


def _local_label(t_utc: float, tz_h: float = -5.0) -> tuple[datetime, int]:
    """(day, hour 1-24) of the local standard hour ending at ``t_utc`` (EPW/TMY3 convention:
    midnight is hour 24 of the day before)."""
    local = t_utc + tz_h * 3600
    day = datetime.fromtimestamp(local - 1, tz=timezone.utc)
    hour = datetime.fromtimestamp(local, tz=timezone.utc).hour or 24
    return day, hour


def test_epw_weather_file(tmp_path):
    """An EPW of one actual year: records labelled with the local standard hour they end."""
    t_file, ta, rh, ghi, wind = _hourly()
    lines = ["LOCATION,Columbus Test,OH,USA,TEST,724280,40.00,-82.88,-5.0,254.0"] + [f"HEADER{i}" for i in range(7)]
    for i in range(t_file.size):
        day, hour = _local_label(t_file[i])
        f = ["0"] * 35
        f[:6] = [str(day.year), str(day.month), str(day.day), str(hour), "60", "?9?9?9?9E0?9?9?9*9*9?9*9*9?9*9"]
        f[6], f[7], f[8], f[9] = f"{ta[i]}", f"{ta[i] - 8:.1f}", f"{rh[i]}", "98600"
        f[13], f[14], f[15], f[21] = f"{ghi[i]}", "9999", "9999", f"{wind[i]}"
        lines.append(",".join(f))
    epw = tmp_path / "site.epw"
    epw.write_text("\n".join(lines) + "\n")
    res, out = _simulate(tmp_path, "--weather", str(epw))
    _ok(res)
    cols, _ = read_parquet(out)
    t, t_out = _one_zone(cols, "t_out_c")
    np.testing.assert_allclose(t_out, np.interp(t, t_file, ta), atol=1e-9)


def test_tmy3_typical_year_is_placed_in_the_run_year(tmp_path):
    t_file, ta, rh, ghi, wind = _hourly()
    lines = ["724280,COLUMBUS TEST,OH,-5.0,40.0,-82.88,254",
             "Date (MM/DD/YYYY),Time (HH:MM),GHI (W/m^2),DNI (W/m^2),DHI (W/m^2),Dry-bulb (C),Dew-point (C),"
             "RHum (%),Pressure (mbar),Wspd (m/s)"]
    for i in range(t_file.size):
        day, hour = _local_label(t_file[i])
        lines.append(f"{day.month:02d}/{day.day:02d}/1988,{hour:02d}:00,{ghi[i]},0,0,{ta[i]},{ta[i] - 8:.1f},"
                     f"{rh[i]},986,{wind[i]}")
    tmy = tmp_path / "tmy3.csv"
    tmy.write_text("\n".join(lines) + "\n")
    res, out = _simulate(tmp_path, "--weather", str(tmy))
    _ok(res)
    cols, _ = read_parquet(out)
    t, t_out = _one_zone(cols, "t_out_c")
    np.testing.assert_allclose(t_out, np.interp(t, t_file, ta), atol=1e-9)  # 1988 records on 2025 dates


def test_replaying_a_run_open_loop_on_the_same_weather_reproduces_it(tmp_path):
    csv = _write_csv(tmp_path / "w.csv")
    res, rec = _simulate(tmp_path, "--weather", str(csv), name="recorded.parquet", controller="cascade")
    _ok(res)
    res, rep = _simulate(tmp_path, "--weather", str(csv), "--actions", str(rec), name="replay.parquet",
                         controller="open-loop")
    _ok(res)
    a, _ = read_parquet(rec)
    b, _ = read_parquet(rep)
    for name in ("t_air_c", "rh_pct", "co2_ppm", "vwc_m3_m3", "e_hvac_kwh", "heat_frac", "cool_frac", "light_frac"):
        np.testing.assert_array_equal(b[name], a[name], err_msg=name)
    assert a["cool_frac"].max() > 0 and a["light_frac"].max() > 0  # the recorded run did something


@pytest.mark.parametrize("case", ["missing", "format", "columns", "range", "coverage", "unknown", "time"])
def test_weather_file_errors_are_one_clear_line(tmp_path, case):
    if case == "missing":
        path, want = tmp_path / "nowhere.csv", ["nowhere.csv", "not found"]
    elif case == "format":
        path = tmp_path / "w.txt"
        path.write_text("time,t_air_c\n")
        path, want = path, ["w.txt", "unknown format '.txt'", ".epw", ".csv"]
    elif case == "columns":
        path = _write_csv(tmp_path / "w.csv", edit=lambda ls: [",".join(l.split(",")[:4]) for l in ls])
        want = ["expected columns wind_m_s"]
    elif case == "range":
        def bad_rh(ls):
            f = ls[7].split(",")  # line 8 of the file (comment, header, 6 rows before it)
            f[2] = "130"
            ls[7] = ",".join(f)
            return ls
        path = _write_csv(tmp_path / "w.csv", edit=bad_rh)
        want = ["row 8", "rh_pct", "[0, 100] %", "found 130"]
    elif case == "coverage":
        path = _write_csv(tmp_path / "w.csv", rows=6)  # ends 02:00 UTC; the run needs to 06:00
        want = ["covers", "to 2025-07-01T02:00:00Z", "the run needs 2025-07-01T00:00:00Z to 2025-07-01T06:00:00Z"]
    elif case == "unknown":
        path = _write_csv(tmp_path / "w.csv", edit=lambda ls: [ls[0], ls[1].replace("wind_m_s", "wind_ms")] + ls[2:])
        want = ["unknown column 'wind_ms'", "did you mean 'wind_m_s'"]
    else:
        path = _write_csv(tmp_path / "w.csv", edit=lambda ls: ls[:3] + ["yesterday" + ls[3][20:]] + ls[4:])
        want = ["row 4 column time", "ISO 8601", "'yesterday'"]
    res, out = _simulate(tmp_path, "--weather", str(path))
    assert isinstance(res.exception, TwinError), (res.output, res.exception)
    msg = str(res.exception)
    assert "\n" not in msg
    for w in want:
        assert w in msg, (w, msg)
    assert not out.exists()


def test_weather_error_through_the_console_script(tmp_path):
    path = tmp_path / "w.csv"
    path.write_text("time,t_air_c,rh_pct,ghi_w_m2,wind_m_s\n2025-07-01T00:00:00Z,20,50,0,-3\n"
                    "2025-07-01T12:00:00Z,25,40,800,2\n")
    r = subprocess.run([CANOPY, "twin", "simulate", "--facility", FARM, "--days", "0.25", "--start", START,
                        "--weather", str(path), "--out", str(tmp_path / "x.parquet")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "row 2" in r.stderr and "wind_m_s" in r.stderr and "[0, 80] m/s" in r.stderr and "found -3" in r.stderr
    assert not (tmp_path / "x.parquet").exists()


def test_forecast_near_the_end_of_a_weather_file_stops_at_its_end(tmp_path):
    """The cascade's pre-cooling asks for hours of forecast; a file may end with the run."""
    from twin.sim import FacilityEnv
    from twin.spec import load_facility
    from twin.weather.files import load_weather

    fac = load_facility(FARM)
    end = T0 + 6 * 3600
    csv = _write_csv(tmp_path / "w.csv", rows=10)  # 21:00 .. 06:00 UTC: ends with the run
    w = load_weather(csv, start_s=T0, end_s=end, latitude_deg=40.0, longitude_deg=-83.0)
    assert w.time_s[-1] == end
    env = FacilityEnv(fac, start_utc=T0, days=0.25, weather=w)
    obs, _ = env.reset(seed=0)
    while env.time_s < end - 600:
        obs, *_ = env.step(np.zeros((env.n_zones, 10)))
    fc = env.forecast(horizon_s=3 * 3600.0)
    assert fc["time_s"][-1] == pytest.approx(end) and np.all(np.isfinite(fc["t_out_c"]))


def test_twin_weather_writes_the_generators_series_as_a_csv_simulate_reads(tmp_path):
    """``canopy twin weather`` writes the normals generator's series (the station the spec names)
    in the Canopy weather CSV, and ``--weather`` runs the twin on exactly those values."""
    csv = tmp_path / "week.csv"
    res = CliRunner().invoke(app, ["twin", "weather", "--facility", FARM, "--start", START, "--days", "1",
                                   "--seed", "3", "--out", str(csv)])
    assert res.exit_code == 0, res.output
    w = generate_weather(station="OH-columbus", start=START, days=1, seed=3, step_s=3600.0)
    rows = [line.split(",") for line in csv.read_text().splitlines() if not line.startswith("#")]
    assert rows[0] == ["time", "t_air_c", "rh_pct", "ghi_w_m2", "wind_m_s", "pressure_kpa"]
    t_air = np.array([float(r[1]) for r in rows[1:]])
    assert len(rows) - 1 == len(w) == 24
    np.testing.assert_allclose(t_air, w.t_air_c, atol=5e-4)
    res, out = _simulate(tmp_path, "--weather", str(csv), days="0.5")
    assert res.exit_code == 0, res.output
    t, t_out = _one_zone(read_parquet(out)[0], "t_out_c")
    np.testing.assert_allclose(t_out, np.interp(t, w.time_s, t_air), atol=1e-3)


def test_twin_weather_errors_are_one_line(tmp_path):
    both = CliRunner().invoke(app, ["twin", "weather", "--out", str(tmp_path / "w.csv")])
    assert both.exit_code != 0 and "exactly one of --station" in str(both.exception) + both.output
    r = subprocess.run([CANOPY, "twin", "weather", "--station", "XX-nowhere", "--out", str(tmp_path / "w.csv")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unknown climate station 'XX-nowhere'" in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "w.csv").exists()
