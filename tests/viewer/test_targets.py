"""VPD targets from the spec, as the twin's recipe runtime sets them: stage by crop day, day/night
by the light period on the facility's local clock; climate-band zones by their band's middle."""

from __future__ import annotations

from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from twin.psychro import vpd_air_kpa
from viewer.app import load_facility_spec
from viewer.targets import LIGHTS_ON_LOCAL_H, local_hours, vpd_target_kpa


def _ns(fac, y, mo, d, h, mi=0):
    return int(datetime(y, mo, d, h, mi, tzinfo=ZoneInfo(fac.location.time_zone)).timestamp()) * 10**9


def test_recipe_zones_follow_stage_and_light_period():
    fac = load_facility_spec("small-indoor-farm")
    on = _ns(fac, 2025, 6, 1, int(LIGHTS_ON_LOCAL_H), 30)  # 30 min into the light period
    off = _ns(fac, 2025, 6, 2, 15)  # 20 h after lights-on: past every stage's photoperiod (<= 18 h)
    assert local_hours(np.array([on]), fac.location.time_zone)[0] == pytest.approx(LIGHTS_ON_LOCAL_H + 0.5)
    tg = vpd_target_kpa(fac, np.array([on, off]), cycle_start_ns=on)
    for j, z in enumerate(fac.zones):
        rec = fac.recipes[z.recipe]
        assert tg[0, j] == pytest.approx(rec.stage_at(z.crop.day_at_start).vpd_day_kpa)
        st = rec.stage_at(z.crop.day_at_start + (off - on) / 86_400e9)
        assert st.photoperiod_h < 20
        assert tg[1, j] == pytest.approx(st.vpd_night_kpa)
    # the zones are at different days of their cycle: day 0, 12 and 24 of the same recipe
    stages = {fac.recipes[z.recipe].stage_at(z.crop.day_at_start).name for z in fac.zones}
    assert len(stages) > 1


def test_climate_band_zones_take_the_band_middle():
    fac = load_facility_spec("glass-greenhouse")
    tg = vpd_target_kpa(fac, np.array([_ns(fac, 2025, 1, 15, 12)]))
    for j, z in enumerate(fac.zones):
        sp = z.setpoints
        if sp is not None and sp.rh_min_pct is not None and sp.rh_max_pct is not None:
            want = vpd_air_kpa(0.5 * (sp.t_min_c + sp.t_max_c), 0.5 * (sp.rh_min_pct + sp.rh_max_pct))
            assert tg[0, j] == pytest.approx(want)
        elif not z.recipe:
            assert np.isnan(tg[0, j])
