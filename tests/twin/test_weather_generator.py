"""The normals-driven weather generator: reproducibility and agreement with the normals."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pvlib
import pytest

from twin.errors import DomainError
from twin.weather import generate_weather, load_normals, station_normals

STATES = {"AZ", "NV", "FL", "IL", "MI", "OH", "NJ", "PA"}


def test_normals_cover_the_papers_states_and_are_sane():
    table = load_normals()
    assert {n.state for n in table.values()} == STATES
    for n in table.values():
        assert np.all(n.t_max_c > n.t_min_c)
        assert np.all(n.dewpoint_c < 0.5 * (n.t_max_c + n.t_min_c))  # dew point below mean T
        assert np.all((n.ghi_kwh_m2_day > 0.5) & (n.ghi_kwh_m2_day < 9.0))
        summer = n.t_max_c[6] if n.latitude_deg > 0 else n.t_max_c[0]
        assert summer == n.t_max_c.max() or abs(summer - n.t_max_c.max()) < 1.0


def test_unknown_station_suggests():
    with pytest.raises(DomainError, match="did you mean 'NV-las-vegas'"):
        station_normals("NV-las-vega")


def test_same_seed_same_series_other_seed_differs():
    a = generate_weather(station="IL-chicago", start="2022-03-01", days=20, seed=7)
    b = generate_weather(station="IL-chicago", start="2022-03-01", days=20, seed=7)
    c = generate_weather(station="IL-chicago", start="2022-03-01", days=20, seed=8)
    for name in ("t_air_c", "rh_pct", "ghi_w_m2", "wind_m_s"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
        assert not np.array_equal(getattr(a, name), getattr(c, name))
    assert np.array_equal(a.time_s, c.time_s) and a.step_s == 3600.0


def _daily(ws, lon):
    solar_h = ws.time_s / 3600.0 + lon / 15.0
    day = np.floor(solar_h / 24.0).astype(int)
    df = pd.DataFrame({"day": day, "t": ws.t_air_c, "dew": ws.dewpoint_c, "ghi": ws.ghi_w_m2,
                       "wind": ws.wind_m_s, "m": ws.months(), "h": np.mod(solar_h, 24.0)})
    g = df.groupby("day").agg(tmax=("t", "max"), tmin=("t", "min"), dew=("dew", "mean"),
                              ghi=("ghi", "sum"), wind=("wind", "mean"), m=("m", "first"), n=("t", "size"))
    return df, g[g.n == 24]


@pytest.mark.parametrize("station", ["NV-las-vegas", "FL-miami", "MI-detroit"])
def test_monthly_means_match_normals(station):
    nm = station_normals(station)
    ws = generate_weather(station=station, start="2010-01-01", days=365 * 8, seed=11)
    _, g = _daily(ws, nm.longitude_deg)
    mm = g.groupby("m").mean()
    # 8 years × 30 days with AR(1) anomalies (σ 2.5 °C, φ 0.7): SE of a monthly mean ≈ 0.4 °C
    assert np.max(np.abs(mm.tmax.to_numpy() - nm.t_max_c)) < 1.3
    assert np.max(np.abs(mm.tmin.to_numpy() - nm.t_min_c)) < 1.3
    assert np.max(np.abs(mm.dew.to_numpy() - nm.dewpoint_c)) < 1.5
    assert np.allclose(mm.ghi.to_numpy() / 1000.0, nm.ghi_kwh_m2_day, rtol=0.06)
    assert np.allclose(mm.wind.to_numpy(), nm.wind_m_s, rtol=0.15)


def test_diurnal_cycle_min_near_sunrise_max_mid_afternoon():
    nm = station_normals("AZ-phoenix")
    ws = generate_weather(station=nm, start="2021-01-01", days=365, seed=3, step_s=600.0)
    df, _ = _daily(ws, nm.longitude_deg)
    hours = df.loc[df.groupby("day").t.idxmax(), "h"].to_numpy()
    assert np.all((hours > 13.0) & (hours < 17.0))
    hmin = df.loc[df.groupby("day").t.idxmin(), "h"].to_numpy()
    assert np.median(hmin) > 4.5 and np.median(hmin) < 7.5  # sunrise, 5-7 h solar at 33° N


def test_ghi_zero_at_night_and_below_clear_sky():
    nm = station_normals("OH-columbus")
    ws = generate_weather(station=nm, start="2021-05-01", days=60, seed=5, step_s=900.0)
    idx = pd.to_datetime(ws.time_s, unit="s", utc=True)
    sp = pvlib.solarposition.get_solarposition(idx, nm.latitude_deg, nm.longitude_deg)
    zen = sp["zenith"].to_numpy()
    assert np.all(ws.ghi_w_m2[zen > 90.05] == 0.0)
    cs = pvlib.clearsky.haurwitz(sp["zenith"])["ghi"].to_numpy()
    assert np.all(ws.ghi_w_m2 <= cs + 2.0)
    assert ws.ghi_w_m2.max() > 0.5 * cs.max()
    assert np.all((ws.rh_pct >= 1.0) & (ws.rh_pct <= 100.0)) and np.all(ws.wind_m_s >= 0.0)


def test_rh_from_dew_point_consistent():
    ws = generate_weather(station="NJ-newark", start="2021-07-01", days=5, seed=1)
    t, td = ws.t_air_c, ws.dewpoint_c
    # Magnus form with Sonntag (1990) coefficients as an independent check (agrees within ~1 %)
    es = lambda x: 6.112 * np.exp(17.62 * x / (243.12 + x))  # noqa: E731
    assert np.allclose(ws.rh_pct, 100 * es(td) / es(t), rtol=0.01)


def test_bad_arguments():
    with pytest.raises(DomainError, match="step_s"):
        generate_weather(station="NJ-newark", start=0.0, days=1, seed=1, step_s=7200.0)
    with pytest.raises(DomainError, match="days"):
        generate_weather(station="NJ-newark", start=0.0, days=0, seed=1)
