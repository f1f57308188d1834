"""Loading facility TOML: template resolution and error messages."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import pytest

from twin.errors import SpecError
from twin.spec import facility_from_dict, load_facility, load_recipes, load_templates
from twin.spec.load import DATA_DIR

SMALL = DATA_DIR / "small-indoor-farm.toml"


@pytest.fixture(scope="module")
def raw() -> dict:
    with open(SMALL, "rb") as fh:
        return tomllib.load(fh)


@pytest.fixture(scope="module")
def libs():
    return load_templates(), load_recipes()


def _load(data, libs):
    return facility_from_dict(data, templates=libs[0], recipes=libs[1], source="test.toml")


def test_template_values_and_overrides(raw, libs):
    fac = _load(raw, libs)
    z = fac.zone("grow-a")
    led = next(e for e in z.equipment if e.type == "led")
    tpl = libs[0]["led-bar-320w"]
    assert led.template == "led-bar-320w"
    assert led.power_w == tpl["power_w"] and led.efficacy_umol_j == tpl["efficacy_umol_j"]
    entry = next(e for e in raw["zones"][1]["equipment"] if e["id"] == "led")
    assert led.count == entry["count"] and led.photoperiod_h == entry["photoperiod_h"]


def test_nested_override_merges_key_by_key(raw, libs):
    data = copy.deepcopy(raw)
    data["zones"][1]["equipment"][0]["cooling_capacity_ft"] = {"a": 0.9}
    hp = _load(data, libs).zone("grow-a").equipment[0]
    tpl = libs[0]["split-5ton-heat-pump"]["cooling_capacity_ft"]
    assert hp.cooling_capacity_ft.a == 0.9 and hp.cooling_capacity_ft.b == tpl["b"]


def test_out_of_range_names_path_range_and_value(raw, libs):
    data = copy.deepcopy(raw)
    data["zones"][1]["equipment"][1]["capacity_l_day"] = -5.0  # the dehumidifier
    with pytest.raises(SpecError) as ei:
        _load(data, libs)
    msg = str(ei.value)
    assert "test.toml" in msg
    assert "zones[1].equipment[1].capacity_l_day" in msg
    assert "allowed 0 < x <= 5000" in msg and "found -5.0" in msg


def test_unknown_key_suggests(raw, libs):
    data = copy.deepcopy(raw)
    data["zones"][0]["floor_area_m"] = data["zones"][0].pop("floor_area_m2")
    with pytest.raises(SpecError, match=r"zones\[0\].*unknown key 'floor_area_m'; did you mean 'floor_area_m2'"):
        _load(data, libs)
    data = copy.deepcopy(raw)
    data["tarif"] = data.pop("tariff")
    with pytest.raises(SpecError, match="did you mean 'tariff'"):
        _load(data, libs)


def test_unknown_template_suggests(raw, libs):
    data = copy.deepcopy(raw)
    data["zones"][0]["equipment"][0]["template"] = "split-5ton-heatpump"
    with pytest.raises(SpecError, match=r"zones\[0\]\.equipment\[0\]\.template.*did you mean 'split-5ton-heat-pump'"):
        _load(data, libs)


def test_facility_level_checks(raw, libs):
    data = copy.deepcopy(raw)
    data["zones"][1]["id"] = data["zones"][0]["id"]
    data["adjacency"] = []
    with pytest.raises(SpecError, match="unique zone ids"):
        _load(data, libs)
    data = copy.deepcopy(raw)
    data["adjacency"][0]["zone_b"] = "grow-z"
    with pytest.raises(SpecError, match="expected an existing zone id.*found 'grow-z'"):
        _load(data, libs)
    data = copy.deepcopy(raw)
    data["zones"][0]["crop"]["cycle_days"] = 40
    with pytest.raises(SpecError, match="cycle_days equal to recipe"):
        _load(data, libs)


def test_zone_consistency_checks(raw, libs):
    data = copy.deepcopy(raw)
    z = data["zones"][0]
    z["volume_m3"] = z["floor_area_m2"] * 1.5
    with pytest.raises(SpecError, match="volume_m3 >= floor_area_m2 × 2 m"):
        _load(data, libs)
    data = copy.deepcopy(raw)
    data["zones"][0]["envelope"]["glazing_transmissivity"] = 0.7
    with pytest.raises(SpecError, match="indoor zone to have glazing_transmissivity 0"):
        _load(data, libs)
    data = copy.deepcopy(raw)
    data["zones"][0]["equipment"].append({"template": "roof-vent-venlo", "id": "v"})
    with pytest.raises(SpecError, match="no roof vents or screens in an indoor zone"):
        _load(data, libs)
    data = copy.deepcopy(raw)
    data["zones"][0]["equipment"].append({"template": "co2-tank", "id": "co2"})
    with pytest.raises(SpecError, match="unique equipment ids"):
        _load(data, libs)


def test_greenhouse_needs_glazing(libs):
    with open(DATA_DIR / "glass-greenhouse.toml", "rb") as fh:
        data = tomllib.load(fh)
    data["zones"][0]["envelope"]["glazing_transmissivity"] = 0.0
    with pytest.raises(SpecError, match="greenhouse to have glazing"):
        _load(data, libs)


def test_bad_toml_and_missing_file(tmp_path: Path):
    p = tmp_path / "bad.toml"
    p.write_text("id = \n")
    with pytest.raises(SpecError, match="valid TOML"):
        load_facility(p)
    with pytest.raises(SpecError, match="expected a TOML file"):
        load_facility(tmp_path / "none.toml")


def test_spec_error_is_value_error(raw, libs):
    data = copy.deepcopy(raw)
    data["kind"] = "spaceship"
    with pytest.raises(ValueError, match="kind"):
        _load(data, libs)
