"""Fleet files: the shipped fleets have the paper fleet's shape, and bad entries fail naming entry and field."""

from __future__ import annotations

from pathlib import Path

import pytest

from twin.errors import SpecError
from twin.spec.fleet import STATION_CLIMATE_ZONE, facility_seed, load_fleet

FLEETS = Path(__file__).resolve().parents[2] / "datasets" / "fleets"
FAC = (FLEETS.parent / "facilities").resolve()


def test_paper_fleet_shape():
    fl = load_fleet(FLEETS / "paper-fleet.toml")
    assert len(fl.entries) >= 30
    states = {e.facility.location.state for e in fl.entries}
    assert states == {"AZ", "NV", "FL", "IL", "MI", "OH", "NJ", "PA"}
    for e in fl.entries:
        assert 10 <= e.n_zones <= 30, e.id
        assert 300 <= e.n_points <= 1800, e.id
        assert e.facility.location.state == e.facility.weather_station[:2]
        assert e.facility.climate_zone == STATION_CLIMATE_ZONE[e.facility.weather_station]
    assert len({e.seed for e in fl.entries}) == len(fl.entries)


def test_demo_fleet_is_small():
    fl = load_fleet(FLEETS / "demo-fleet.toml")
    assert 3 <= len(fl.entries) <= 5
    assert all(e.n_points <= 200 for e in fl.entries)
    nv = fl.entry("demo-nv-flower")
    assert nv.start_utc.isoformat() == "2025-06-02T00:00:00+00:00"


def _write(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "f.toml"
    p.write_text('name = "t"\nseed = 1\nstart_utc = "2025-06-01T00:00:00Z"\n' + body)
    return p


def _fac(line: str = "", **kw: str) -> str:
    out = "[[facilities]]\n" + "".join(f'{k} = {v}\n' for k, v in kw.items()) + line
    return out


def test_template_changes(tmp_path):
    p = _write(tmp_path, _fac(id='"x"', template=f'"{FAC / "small-indoor-farm.toml"}"', zones="5",
                              weather_station='"AZ-phoenix"', crop='"lettuce"'))
    e = load_fleet(p).entry("x")
    ids = [z.id for z in e.facility.zones]
    assert ids == ["propagation", "grow-a", "grow-b", "propagation-r1", "grow-a-r1"]
    # the copies are shifted north by the template's extent + 10 m: footprints do not overlap
    ys = {z.id: (z.geometry.origin_y_m, z.geometry.origin_y_m + z.geometry.width_m) for z in e.facility.zones}
    assert ys["propagation-r1"][0] >= max(b for a, b in list(ys.values())[:3]) + 10.0 - 1e-9
    loc = e.facility.location
    assert (loc.state, loc.latitude_deg, loc.longitude_deg, loc.time_zone) == ("AZ", 33.43, -112.01, "America/Phoenix")
    assert e.facility.climate_zone == "2B" and e.facility.id == "x"
    assert e.seed == facility_seed(1, "x")


@pytest.mark.parametrize("body, match", [
    (_fac(id='"a"', spec='"../nope.toml"', crop='"lettuce"'), r"facilities\[0\] \(a\)\.spec: expected an existing TOML file"),
    (_fac(id='"a"', spec=f'"{FAC / "small-indoor-farm.toml"}"'), r"facilities\[0\] \(a\)\.crop: expected one of the zones' crops \['lettuce'\], found None"),
    (_fac(id='"a"', spec=f'"{FAC / "small-indoor-farm.toml"}"', crop='"tomato"'), r"\(a\)\.crop: .*found 'tomato'"),
    (_fac(id='"a"', spec=f'"{FAC / "small-indoor-farm.toml"}"', template='"x"', crop='"lettuce"'), r"\(a\): expected exactly one of 'spec' or 'template', found both"),
    (_fac(id='"a"', crop='"lettuce"'), r"\(a\): expected exactly one of 'spec' or 'template', found neither"),
    (_fac(id='"a"', template=f'"{FAC / "small-indoor-farm.toml"}"', weather_station='"XX-nowhere"', crop='"lettuce"'), r"\(a\)\.weather_station: expected one of \[.*'AZ-phoenix'.*found 'XX-nowhere'"),
    (_fac(id='"a"', template=f'"{FAC / "small-indoor-farm.toml"}"', zones='"ten"', crop='"lettuce"'), r"\(a\)\.zones: expected an integer 1..200, found 'ten'"),
    (_fac(id='"a"', spec=f'"{FAC / "small-indoor-farm.toml"}"', zones="2", crop='"lettuce"'), r"\(a\): fields \['zones'\] need 'template'"),
    (_fac(id='"a"', spec=f'"{FAC / "small-indoor-farm.toml"}"', crop='"lettuce"', colour='"red"'), r"\(a\): unknown fields \['colour'\]"),
    (_fac(id='"a"', spec=f'"{FAC / "small-indoor-farm.toml"}"', crop='"lettuce"', start_utc='"soon"'), r"\(a\)\.start_utc: expected an ISO 8601 time"),
    (_fac(id='"A b"', spec=f'"{FAC / "small-indoor-farm.toml"}"', crop='"lettuce"'), r"facilities\[0\] \(A b\).*id"),
    (_fac(id='"a"', spec=f'"{FAC / "small-indoor-farm.toml"}"', crop='"lettuce"')
     + _fac(id='"a"', spec=f'"{FAC / "small-indoor-farm.toml"}"', crop='"lettuce"'), r"facilities\[1\] \(a\)\.id: expected a unique id"),
    (_fac(spec='"x"'), r"facilities\[0\]\.id: expected a facility id string, found None"),
    ("", r"facilities: expected a non-empty list"),
])
def test_validation_errors_name_entry_and_field(tmp_path, body, match):
    with pytest.raises(SpecError, match=match):
        load_fleet(_write(tmp_path, body))


def test_top_level_errors(tmp_path):
    p = tmp_path / "f.toml"
    p.write_text('name = "t"\nseed = -1\nstart_utc = "2025-06-01"\n')
    with pytest.raises(SpecError, match=r"seed: expected an integer >= 0, found -1"):
        load_fleet(p)
    p.write_text('name = "t"\n[[facilities]]\nid = "a"\n')
    with pytest.raises(SpecError, match=r"start_utc: expected a default start time"):
        load_fleet(p)
    p.write_text('name = "t"\nstart_utc = "2025-06-01"\nfleet_size = 3\n')
    with pytest.raises(SpecError, match=r"unknown top-level fields \['fleet_size'\]"):
        load_fleet(p)
    with pytest.raises(SpecError, match="expected an existing TOML file"):
        load_fleet(tmp_path / "missing.toml")
