"""FacilityView: the time slider scrubs Frames, play advances, zone readouts carry units, the
what-if overlay shows the proposed arm side by side or as a difference."""

from __future__ import annotations

import numpy as np
import pytest

from twin.errors import SpecError
from viewer.app import FacilityView, load_facility_spec
from viewer.frames import AlarmMark, Frames
from viewer.scene3d import DRY_COLOR, HUMID_COLOR, NEUTRAL_COLOR

pytestmark = pytest.mark.network

T0 = 1_750_000_000 * 10**9


def _frames(fac, vpd_rows, *, alarms=()):
    z = [zz.id for zz in fac.zones]
    v = np.asarray(vpd_rows, dtype=float)
    n = v.shape[0]
    return Frames(fac.id, T0 + np.arange(n) * 60 * 10**9, z,
                  {"vpd": v, "air_t": np.full((n, len(z)), 24.5), "co2": np.full((n, len(z)), 900.0)},
                  units={"air_t": "degC", "co2": "ppm", "vpd": "kPa"},
                  vpd_target_kpa=np.full((n, len(z)), 1.0), alarms=list(alarms))


@pytest.fixture
def fac():
    return load_facility_spec("small-indoor-farm")


def test_slider_scrubs_frames_and_readouts_have_units(fac, wait_for):
    fr = _frames(fac, [[1.0, 1.0, 1.0], [2.0, 0.2, 1.0], [1.0, 1.0, 2.0]],
                 alarms=[AlarmMark(T0 + 60 * 10**9, "grow-a", "climate", "high", "VPD high")])
    v = FacilityView(fac, fr, port=0)
    try:
        c = v.scene.zone_colors
        assert (c == NEUTRAL_COLOR).all()
        v.slider.value = 1  # what a user's drag does: the slider callback draws that frame
        assert wait_for(lambda: v.index == 1, 5.0)
        c = v.scene.zone_colors
        assert (c[0] == DRY_COLOR).all() and (c[1] == HUMID_COLOR).all()
        assert np.asarray(v.scene.alarms.batched_scales)[1] > 0  # grow-a's alarm is recent
        v.select_zone("grow-a")
        text = v.readout.content
        assert "Zone grow-a" in text and "VPD: 0.20 kPa (target 1.00 kPa)" in text
        assert "T: 24.50 degC" in text and "CO2: 900 ppm" in text
        assert v.plots["vpd"].visible and list(v.plots["vpd"].data[1]) == [1.0, 0.2, 1.0]
        assert not v.plots["air_rh"].visible  # no RH in these frames
        v.show_frame(0)  # drawn from code: the slider follows
        assert v.slider.value == 0 and (v.scene.zone_colors == NEUTRAL_COLOR).all()
        v.set_playing(True)
        assert wait_for(lambda: v.index == 2, 5.0)
        v.set_playing(False)
        with pytest.raises(ValueError, match="zone: expected one of"):
            v.select_zone("nope")
    finally:
        v.stop()


def test_what_if_overlay_side_by_side_and_difference(fac):
    cur = _frames(fac, [[1.0, 1.0, 1.0]])
    prop = _frames(fac, [[1.6, 1.0, 0.5]])
    v = FacilityView(fac, cur, port=0, compare=prop)
    try:
        assert v.whatif is None
        v.overlay.value = True
        v.overlay_mode.value = "side by side"
        v.show_frame(0)
        assert v.whatif is not None and v.whatif.frame.visible
        wc = v.whatif.zone_colors
        assert (wc[0] == DRY_COLOR).all() and (wc[2] == HUMID_COLOR).all()
        assert (v.scene.zone_colors == NEUTRAL_COLOR).all()  # the real facility stays current
        assert v.whatif.offset_m[0] > v.scene.extent_m[1][0]  # east of the real facility
        v.overlay_mode.value = "difference"
        v.show_frame(0)
        assert not v.whatif.frame.visible
        c = v.scene.zone_colors  # proposed - current: +0.6 dry, 0, -0.5 humid
        assert (c[0] == DRY_COLOR).all() and (c[1] == NEUTRAL_COLOR).all() and (c[2] == HUMID_COLOR).all()
        v.overlay.value = False
        v.show_frame(0)
        assert (v.scene.zone_colors == NEUTRAL_COLOR).all()
    finally:
        v.stop()


def test_frames_of_other_zones_and_bad_input(fac):
    z = [zz.id for zz in fac.zones]
    fr = Frames(fac.id, np.array([T0]), [z[1], "elsewhere"], {"vpd": np.array([[2.0, 0.1]])},
                vpd_target_kpa=np.array([[1.0, 1.0]]))
    v = FacilityView(fac, fr, port=0)
    try:
        c = v.scene.zone_colors  # columns matched by zone id; zones without data are grey
        assert (c[1] == DRY_COLOR).all() and (c[0] == (150, 150, 150)).all()
        assert v.data.missing == [z[0], z[2]]
    finally:
        v.stop()
    with pytest.raises(ValueError, match=r"port: expected an integer in \[0, 65535\], found 70000"):
        FacilityView(fac, fr, port=70000)
    other = Frames("elsewhere-farm", np.array([T0]), [z[0]], {"vpd": np.array([[1.0]])})
    with pytest.raises(ValueError, match="frames: expected telemetry of facility 'small-indoor-farm', found 'elsewhere-farm'"):
        FacilityView(fac, other, port=0)
    alien = Frames(fac.id, np.array([T0]), ["x1"], {"vpd": np.array([[1.0]])})
    with pytest.raises(ValueError, match="compare: expected columns of the facility's zones"):
        FacilityView(fac, fr, port=0, compare=alien)
    with pytest.raises(SpecError, match="facility: expected a facility TOML file or one of the shipped ids"):
        load_facility_spec("no-such-facility")
