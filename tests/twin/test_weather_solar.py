"""Sun position and clear-sky irradiance against pvlib (an independent implementation)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pvlib
import pytest

from twin.weather.solar import clear_sky_ghi, sun_position, sunrise_solar_h

SITES = [(36.08, -115.15), (41.98, -87.90), (25.79, -80.32), (-33.9, 151.2), (64.8, -147.7)]


@pytest.fixture(scope="module")
def times():
    idx = pd.date_range("2023-01-01", "2024-01-01", freq="97min", tz="UTC")
    return idx, idx.as_unit("ns").asi8 / 1e9


@pytest.mark.parametrize("lat,lon", SITES)
def test_zenith_azimuth_match_pvlib_spa(times, lat, lon):
    idx, ts = times
    ours = sun_position(ts, latitude_deg=lat, longitude_deg=lon)
    ref = pvlib.solarposition.get_solarposition(idx, lat, lon, method="nrel_numpy")
    assert np.max(np.abs(ours.zenith_deg - ref["zenith"].to_numpy())) < 0.02
    zr = ref["zenith"].to_numpy()
    up = (zr > 5.0) & (zr < 85.0)  # azimuth is ill-conditioned with the sun overhead
    daz = (ours.azimuth_deg - ref["azimuth"].to_numpy() + 180.0) % 360.0 - 180.0
    assert np.max(np.abs(daz[up])) < 0.1
    assert np.max(np.abs(ours.equation_of_time_min - ref["equation_of_time"].to_numpy())) < 0.1  # 6 s = 0.025° of hour angle


def test_direction_is_unit_and_points_up_at_noon():
    ts = pd.Timestamp("2023-06-21 19:00", tz="UTC").value / 1e9  # ~solar noon at -105°
    sp = sun_position([ts], latitude_deg=40.0, longitude_deg=-105.0)
    v = sp.direction()[0]
    assert np.linalg.norm(v) == pytest.approx(1.0)
    assert v[2] == pytest.approx(np.cos(np.radians(40.0 - 23.44)), abs=0.01)
    assert v[1] < 0  # sun to the south at northern mid-latitudes


def test_sunrise_hand_values():
    # equinox (δ = 0): sunrise at 6 h solar time anywhere; equator: always 6 h.
    assert float(sunrise_solar_h(latitude_deg=45.0, declination_deg=0.0)) == pytest.approx(6.0)
    assert float(sunrise_solar_h(latitude_deg=0.0, declination_deg=23.44)) == pytest.approx(6.0)
    # 40° N at the June solstice: ω_s = acos(-tan40 tan23.44) = 111.4° -> 12 - 7.43 h
    ws = np.degrees(np.arccos(-np.tan(np.radians(40)) * np.tan(np.radians(23.44))))
    assert float(sunrise_solar_h(latitude_deg=40.0, declination_deg=23.44)) == pytest.approx(12 - ws / 15)
    assert float(sunrise_solar_h(latitude_deg=80.0, declination_deg=23.44)) == 0.0  # polar day


def test_haurwitz_matches_pvlib():
    z = np.linspace(0.0, 100.0, 201)
    ref = pvlib.clearsky.haurwitz(pd.Series(z))["ghi"].to_numpy()
    assert np.allclose(clear_sky_ghi(z), ref, atol=1e-6)
    assert np.all(clear_sky_ghi(z[z >= 90]) == 0.0)


@pytest.mark.parametrize("ghi, zenith, doy", [(800, 30, 180), (300, 60, 10), (50, 80, 100), (120, 45, 300)])
def test_diffuse_split_follows_the_published_erbs_correlation(ghi, zenith, doy):
    """Erbs, Klein & Duffie (1982), Solar Energy 28(4) 293-302, eq. 1: the diffuse fraction as a
    function of the clearness index, written out here from the paper (not from pvlib)."""
    from twin.weather.solar import diffuse_split

    t_s = 1735689600.0 + (doy - 1) * 86400.0  # 2025-01-01 + doy - 1, UTC
    dni, dhi = diffuse_split(ghi, zenith, t_s)
    cosz = np.cos(np.radians(zenith))
    # extraterrestrial normal irradiance, Duffie & Beckman eq. 1.4.1a (solar constant 1367 W/m²)
    i0 = 1367.0 * (1 + 0.033 * np.cos(2 * np.pi * doy / 365))
    kt = ghi / (i0 * cosz)
    if kt <= 0.22:
        fd = 1 - 0.09 * kt
    elif kt <= 0.80:
        fd = 0.9511 - 0.1604 * kt + 4.388 * kt**2 - 16.638 * kt**3 + 12.336 * kt**4
    else:
        fd = 0.165
    # the two extraterrestrial formulas differ by < 0.3 %, which moves kt and so fd by < 1 %
    assert dhi / ghi == pytest.approx(fd, rel=0.01)
    assert dhi + dni * cosz == pytest.approx(ghi, rel=1e-9)
