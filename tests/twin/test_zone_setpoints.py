"""Issue 11 item 1: zones without a crop are simulated with their own setpoints band, or left
unconditioned, as their spec says (``[zones.setpoints]`` / ``conditioned = false``)."""

from __future__ import annotations

import copy
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from typer.testing import CliRunner

from backend.cli import app
from twin.errors import SpecError, TwinError
from twin.physics import ACTION_NAMES
from twin.sim.runner import read_parquet
from twin.spec.load import DATA_DIR, facility_from_dict

CANOPY = shutil.which("canopy", path=str(Path(sys.executable).parent))
BASE = tomllib.loads((DATA_DIR / "small-indoor-farm.toml").read_text())


def _farm(**zone_changes) -> dict:
    """The small indoor farm with zones changed: ``{zone_id: {key: value or None to drop}}``."""
    d = copy.deepcopy(BASE)
    for z in d["zones"]:
        for k, v in zone_changes.get(z["id"].replace("-", "_"), {}).items():
            if v is None:
                z.pop(k, None)
            else:
                z[k] = v
    return d


NO_CROP = {"recipe": None, "crop": None}


def _equipment(zone_id: str, **counts: int) -> list[dict]:
    """The zone's equipment list with some unit counts replaced (by unit id)."""
    z = next(z for z in BASE["zones"] if z["id"] == zone_id)
    eq = copy.deepcopy(z["equipment"])
    for e in eq:
        if e["id"] in counts:
            e["count"] = counts[e["id"]]
    return eq


def _write(tmp_path: Path, data: dict, name: str = "farm.toml") -> Path:
    p = tmp_path / name
    p.write_bytes(tomli_w.dumps(data).encode())
    return p


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["baseline", "cascade"])
def test_band_zone_is_held_in_its_band_and_unconditioned_zone_gets_nothing(tmp_path, controller):
    # grow-a becomes a cool processing room (14-18 degC, RH <= 55 %), grow-b an unconditioned store
    band = {"t_min_c": 14.0, "t_max_c": 18.0, "rh_max_pct": 55.0, "source": "test: cool processing room"}
    # a processing room keeps the 4 heat pumps and 2 dehumidifiers of the pre-sizing grow room:
    # grow-a is now sized for a transpiring lettuce crop (9 dehumidifiers), whose smallest stage
    # alone would overheat a room without one
    room = _equipment("grow-a", hp=4, dehu=2)
    spec = _write(tmp_path, _farm(grow_a={**NO_CROP, "setpoints": band, "equipment": room},
                                  grow_b={**NO_CROP, "conditioned": False}))
    out = tmp_path / "run.parquet"
    res = CliRunner().invoke(app, ["twin", "simulate", "--facility", str(spec), "--days", "0.5",
                                   "--controller", controller, "--out", str(out)])
    assert res.exit_code == 0, (res.output[-1500:], res.exception)
    cols, _ = read_parquet(out)
    z = cols["zone"]
    t = cols["time_s"]
    later = t >= t.min() + 3 * 3600  # after the pull-down from the 22 degC / 60 % start
    a_t, a_rh = cols["t_air_c"][(z == "grow-a") & later], cols["rh_pct"][(z == "grow-a") & later]
    # inside the band but for the compressor guard's short overshoots (min off time 3 min)
    assert 13.5 <= a_t.min() and a_t.max() <= 18.5, (a_t.min(), a_t.max())
    assert np.mean((a_t >= 14.0) & (a_t <= 18.0)) >= 0.95
    assert a_rh.max() <= 56.0 and np.mean(a_rh <= 55.0) >= 0.95, a_rh.max()
    for ch in ("light_frac", "co2_frac", "irrigation_frac"):  # no recipe: no lights, CO2, irrigation
        assert cols[ch][z == "grow-a"].max() == 0.0, ch
    assert cols["cool_frac"][z == "grow-a"].max() > 0.0  # the band is held by its own equipment
    for ch in ACTION_NAMES:  # unconditioned: nothing runs
        assert cols[ch][z == "grow-b"].max() == 0.0, ch
    for meter in ("e_heating_kwh", "e_cooling_kwh", "e_dehum_kwh", "e_humidifier_kwh", "e_lights_kwh",
                  "e_pump_kwh"):  # (its always-on circulation fans are physics, not control)
        assert cols[meter][z == "grow-b"].max() == 0.0, meter
    # the recipe zone is still controlled as before (lights on in its light period)
    assert cols["light_frac"][z == "propagation"].max() > 0.0


def test_zone_without_recipe_setpoints_or_conditioned_is_a_clear_cli_error(tmp_path):
    spec = _write(tmp_path, _farm(grow_b=NO_CROP))
    res = CliRunner().invoke(app, ["twin", "simulate", "--facility", str(spec), "--days", "0.01",
                                   "--out", str(tmp_path / "x.parquet")])
    assert isinstance(res.exception, TwinError)  # main() prints TwinErrors as one line, exit 2
    msg = str(res.exception)
    assert "grow-b" in msg and "setpoints" in msg and "conditioned = false" in msg
    assert not (tmp_path / "x.parquet").exists()


def test_setpoints_spec_errors_name_the_field(tmp_path):
    cases = [
        ({"setpoints": {"t_min_c": 20.0, "t_max_c": 20.5}}, True, "zones[1].setpoints", "t_max_c >= t_min_c + 1 K"),
        ({"setpoints": {"t_min_c": 18.0, "t_max_c": 26.0, "rh_min_pct": 50.0, "rh_max_pct": 52.0}}, True,
         "zones[1].setpoints", "rh_max_pct >= rh_min_pct + 5"),
        ({"setpoints": {"t_min_c": 18.0, "t_max_c": 99.0}}, True, "zones[1].setpoints.t_max_c", "45"),
        ({"setpoints": {"t_min_c": 18.0, "t_max_c": 26.0, "rh_max": 60.0}}, True, "zones[1].setpoints",
         "did you mean 'rh_max_pct'"),
        ({"setpoints": {"t_min_c": 18.0, "t_max_c": 26.0}}, False, "zones[1]", "either recipe or setpoints"),
        ({"conditioned": False}, False, "zones[1]", "conditioned = false"),
    ]
    for change, drop_crop, where, what in cases:
        data = _farm(grow_a={**(NO_CROP if drop_crop else {}), **change})
        with pytest.raises(SpecError) as exc:
            facility_from_dict(data)
        assert where in str(exc.value) and what in str(exc.value), (change, str(exc.value))
    # and through the console script: a short message, exit code 2, no traceback
    spec = _write(tmp_path, _farm(grow_a={**NO_CROP, "setpoints": {"t_min_c": 20.0, "t_max_c": 20.5}}))
    r = subprocess.run([CANOPY, "twin", "simulate", "--facility", str(spec), "--days", "0.01",
                        "--out", str(tmp_path / "x.parquet")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "zones[1].setpoints" in r.stderr and "t_max_c" in r.stderr


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["baseline", "cascade"])
def test_band_zone_in_winter_is_heated_only_to_the_bottom_of_its_band(tmp_path, controller):
    """A 16-26 degC packing shed in an Ohio January: heating holds it just above 16 degC (the band's
    edge plus the 1 K loop margin), not at a crop's day/night setpoint; nothing cools it."""
    band = {"t_min_c": 16.0, "t_max_c": 26.0}
    data = _farm(grow_a={**NO_CROP, "setpoints": band})
    shed = next(z for z in data["zones"] if z["id"] == "grow-a")
    # a draughty, uninsulated shed (single-skin metal walls and roof, a door often open), so the
    # 22 degC start cools to the band's edge within hours
    shed["envelope"].update(wall_u_w_m2k=5.0, roof_u_w_m2k=5.0)
    shed["infiltration"]["ach_per_h"] = 3.0
    spec = _write(tmp_path, data)
    out = tmp_path / "run.parquet"
    res = CliRunner().invoke(app, ["twin", "simulate", "--facility", str(spec), "--days", "0.5",
                                   "--start", "2025-01-15T00:00:00Z", "--controller", controller,
                                   "--out", str(out)])
    assert res.exit_code == 0, (res.output[-1500:], res.exception)
    cols, _ = read_parquet(out)
    m = cols["zone"] == "grow-a"
    later = m & (cols["time_s"] >= cols["time_s"].min() + 4 * 3600)  # after the drift down from 22 degC
    t = cols["t_air_c"][later]
    assert cols["t_out_c"][later].max() < 10.0  # it is winter outside
    assert 15.5 <= t.min() and t.max() <= 18.5 and 16.5 <= t.mean() <= 17.8, (t.min(), t.max(), t.mean())
    assert cols["heat_frac"][later].max() > 0.0 and cols["e_cooling_kwh"][m].max() == 0.0
