"""EPW and TMY3 readers cross-checked against pvlib's readers on pvlib's shipped data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pvlib
import pytest

from twin.errors import DomainError
from twin.weather import WeatherSeries, read_epw, read_tmy3

DATA = Path(pvlib.__file__).parent / "data"
TMY3 = [DATA / "723170TYA.CSV", DATA / "703165TY.csv"]


def _utc_s(index) -> np.ndarray:
    return index.tz_convert("UTC").as_unit("ns").asi8 / 1e9


@pytest.mark.parametrize("path", TMY3, ids=lambda p: p.name)
def test_tmy3_matches_pvlib(path):
    ours = read_tmy3(path, coerce_year=1990)
    df, meta = pvlib.iotools.read_tmy3(path, coerce_year=1990, map_variables=True)
    assert len(ours) == len(df) == 8760
    assert np.array_equal(ours.time_s, _utc_s(df.index))
    for mine, theirs in [("t_air_c", "temp_air"), ("rh_pct", "relative_humidity"), ("ghi_w_m2", "ghi"),
                         ("dewpoint_c", "temp_dew"),
                         ("dni_w_m2", "dni"), ("dhi_w_m2", "dhi"), ("wind_m_s", "wind_speed")]:
        assert np.allclose(getattr(ours, mine), df[theirs].to_numpy()), mine
    assert np.allclose(ours.pressure_kpa * 10.0, df["pressure"].to_numpy())
    assert ours.latitude_deg == meta["latitude"] and ours.longitude_deg == meta["longitude"]
    assert ours.irradiance_label == "hour_ending"


def _write_epw(path: Path, src: WeatherSeries, tz_h: float) -> None:
    """An EPW file holding the TMY3 data (local standard time, hour-ending 1-24)."""
    head = [f"LOCATION,TEST,NC,USA,TMY3,723170,{src.latitude_deg},{src.longitude_deg},{tz_h},{src.elevation_m}"]
    head += ["DESIGN CONDITIONS,0", "TYPICAL/EXTREME PERIODS,0", "GROUND TEMPERATURES,0",
             "HOLIDAYS/DAYLIGHT SAVINGS,No,0,0,0", "COMMENTS 1,test", "COMMENTS 2,test",
             "DATA PERIODS,1,1,Data,Sunday, 1/ 1,12/31"]
    rows = []
    local = src.time_s + tz_h * 3600.0 - 3600.0  # start of each hour, local standard time
    dts = local.astype("datetime64[s]")
    for i, d in enumerate(dts):
        y, m, day = (int(x) for x in str(d.astype("datetime64[D]")).split("-"))
        hour = int((local[i] % 86400) // 3600) + 1
        rh = src.rh_pct[i]
        dew = src.dewpoint_c[i]
        fields = [y, m, day, hour, 60, "?9?9?9?9E0", f"{src.t_air_c[i]:.1f}", f"{dew:.1f}", f"{rh:.0f}",
                  f"{src.pressure_kpa[i] * 1000:.0f}", 9999, 9999, 9999, f"{src.ghi_w_m2[i]:.0f}",
                  f"{src.dni_w_m2[i]:.0f}", f"{src.dhi_w_m2[i]:.0f}", 999999, 999999, 999999, 9999, 180,
                  f"{src.wind_m_s[i]:.1f}", 5, 5, 9999, 99999, 9, 999999999, 999, 0.1, 0, 88, 0.2, 0, 1.0]
        if i == 100:
            fields[6] = "99.9"  # a missing dry-bulb value
        rows.append(",".join(str(f) for f in fields))
    path.write_text("\n".join(head + rows) + "\n")


def test_epw_matches_pvlib(tmp_path):
    src = read_tmy3(TMY3[0], coerce_year=1990)
    p = tmp_path / "test.epw"
    _write_epw(p, src, tz_h=-5.0)
    ours = read_epw(p)
    df, meta = pvlib.iotools.read_epw(p)
    # pvlib labels each EPW record with the start of its hour; we keep the EPW hour-ending stamp
    assert np.array_equal(ours.time_s, _utc_s(df.index) + 3600.0)
    assert np.array_equal(ours.time_s, src.time_s)
    t_ref = df["temp_air"].to_numpy().copy()
    assert np.isnan(ours.t_air_c[100]) and t_ref[100] == pytest.approx(99.9)
    t_ref[100] = np.nan
    assert np.allclose(ours.t_air_c, t_ref, equal_nan=True)
    for mine, theirs in [("rh_pct", "relative_humidity"), ("ghi_w_m2", "ghi"), ("dni_w_m2", "dni"),
                         ("dewpoint_c", "temp_dew"),
                         ("dhi_w_m2", "dhi"), ("wind_m_s", "wind_speed")]:
        assert np.allclose(getattr(ours, mine), df[theirs].to_numpy()), mine
    assert np.allclose(ours.pressure_kpa * 1000.0, df["atmospheric_pressure"].to_numpy())
    assert ours.latitude_deg == meta["latitude"] and ours.elevation_m == meta["altitude"]
    # the EPW holds the TMY3 values, so both readers agree with each other too
    assert np.allclose(ours.ghi_w_m2, src.ghi_w_m2)


def test_epw_bad_header(tmp_path):
    p = tmp_path / "x.epw"
    p.write_text("NOT AN EPW\n")
    with pytest.raises(DomainError, match="LOCATION"):
        read_epw(p)


def test_series_interpolation():
    src = read_tmy3(TMY3[0], coerce_year=1990)
    mid = 0.5 * (src.time_s[1000] + src.time_s[1001])
    out = src.at([mid, src.time_s[2000]])
    assert out.t_air_c[0] == pytest.approx(0.5 * (src.t_air_c[1000] + src.t_air_c[1001]))
    assert out.t_air_c[1] == pytest.approx(src.t_air_c[2000])
    assert out.wind_m_s[0] == pytest.approx(0.5 * (src.wind_m_s[1000] + src.wind_m_s[1001]))
    assert out.dewpoint_c[0] == pytest.approx(0.5 * (src.dewpoint_c[1000] + src.dewpoint_c[1001]))
    assert len(src.slice(src.time_s[10], src.time_s[20])) == 11
    # irradiance on a 10-minute grid: 0 whenever pvlib says the sun is down, never negative
    fine = np.arange(src.time_s[0], src.time_s[-1], 600.0)
    ghi = src.at(fine).ghi_w_m2
    import pandas as pd

    idx = pd.to_datetime(fine, unit="s", utc=True)
    zen = pvlib.solarposition.get_solarposition(idx, src.latitude_deg, src.longitude_deg)["zenith"].to_numpy()
    assert np.all(ghi[zen > 90.0] == 0.0) and np.all(ghi >= 0.0)
    # daily irradiation is conserved to within 10 % over the year (hour averages vs resampled)
    assert ghi.sum() * 600 == pytest.approx(src.ghi_w_m2.sum() * 3600, rel=0.10)
    with pytest.raises(DomainError, match="expected times within"):
        src.at([src.time_s[0] - 10.0])
    held = src.at([src.time_s[0] - 10.0], extrapolate=True)
    assert len(held) == 1 and held.t_air_c[0] == src.t_air_c[0]


def test_series_rejects_unsorted_times():
    with pytest.raises(DomainError, match="strictly increasing"):
        WeatherSeries(time_s=np.array([0.0, 2.0, 1.0]), t_air_c=np.zeros(3), rh_pct=np.zeros(3),
                      ghi_w_m2=np.zeros(3), wind_m_s=np.zeros(3), pressure_kpa=np.zeros(3),
                      latitude_deg=0.0, longitude_deg=0.0)
