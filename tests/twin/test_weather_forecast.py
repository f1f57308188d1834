"""Forecast view: seeded, exact at issue time, error spread growing as documented."""

from __future__ import annotations

import numpy as np
import pytest

from twin.errors import DomainError
from twin.weather import ForecastErrorModel, generate_weather, make_forecast


@pytest.fixture(scope="module")
def truth():
    return generate_weather(station="IL-chicago", start="2021-01-01", days=120, seed=4)


def test_same_seed_same_forecast(truth):
    t0 = truth.time_s[100]
    a = make_forecast(truth, issued_s=t0, horizon_s=3 * 86400, seed=1)
    b = make_forecast(truth, issued_s=t0, horizon_s=3 * 86400, seed=1)
    c = make_forecast(truth, issued_s=t0, horizon_s=3 * 86400, seed=2)
    assert np.array_equal(a.series.t_air_c, b.series.t_air_c)
    assert not np.array_equal(a.series.t_air_c, c.series.t_air_c)
    assert a.lead_s[0] == 0.0 and a.lead_s[-1] == 3 * 86400 and a.series.time_s[0] == t0


def test_exact_at_issue_time(truth):
    f = make_forecast(truth, issued_s=truth.time_s[50], horizon_s=86400, seed=3)
    assert f.series.t_air_c[0] == pytest.approx(f.truth.t_air_c[0])
    assert f.series.wind_m_s[0] == pytest.approx(f.truth.wind_m_s[0])


def test_error_spread_grows_as_documented(truth):
    model = ForecastErrorModel()
    issues = truth.time_s[0] + np.arange(0, 100 * 86400, 6 * 3600.0)[:400]
    err_1d, err_5d = [], []
    for k, t0 in enumerate(issues):
        f = make_forecast(truth, issued_s=t0, horizon_s=5 * 86400, seed=9, errors=model)
        e = f.series.t_air_c - f.truth.t_air_c
        err_1d.append(e[24])
        err_5d.append(e[120])
    s1, s5 = np.std(err_1d), np.std(err_5d)
    # 400 samples: the SD estimate has a relative SE of ~4 %, and issue times 6 h apart with
    # independent seeds-per-issue are independent
    assert s1 == pytest.approx(float(model.sigma("t_air_c", 86400.0)), rel=0.15)
    assert s5 == pytest.approx(float(model.sigma("t_air_c", 5 * 86400.0)), rel=0.15)
    # documented MAE: about 1.5 °C at day 1 and 3 °C at day 5
    assert np.mean(np.abs(err_1d)) == pytest.approx(1.5, abs=0.3)
    assert np.mean(np.abs(err_5d)) == pytest.approx(3.0, abs=0.5)


def test_forecast_ghi_bounded_and_rh_valid(truth):
    f = make_forecast(truth, issued_s=truth.time_s[200], horizon_s=4 * 86400, seed=5)
    cs = f.series.clear_sky_ghi()
    assert np.all(f.series.ghi_w_m2 >= 0) and np.all(f.series.ghi_w_m2 <= 1.3 * cs + 1e-9)
    assert np.all((f.series.rh_pct >= 1) & (f.series.rh_pct <= 100))


def test_bad_horizon(truth):
    with pytest.raises(DomainError):
        make_forecast(truth, issued_s=truth.time_s[0], horizon_s=0, seed=1)
    with pytest.raises(DomainError, match="expected times within"):
        make_forecast(truth, issued_s=truth.time_s[-10], horizon_s=86400, seed=1)
