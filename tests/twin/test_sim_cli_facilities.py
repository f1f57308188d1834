"""Issue 11 item 1 (and the replay promise of item 9): every shipped facility simulates under every
controller through ``canopy twin simulate``, and replaying a run's recorded actuator columns
open-loop reproduces its zone states.

One simulated day per facility and controller (the greenhouse runs the MuJoCo scene; the
30-zone Illinois facility is the largest). In-process through typer's CliRunner so the numba
kernel and the imports are paid once; the console-script path is covered in test_cli.py and
test_sim_weather_cli.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from backend.cli import app
from twin.physics import ACTION_NAMES
from twin.sim.runner import read_parquet
from twin.spec import load_facility
from twin.spec.load import DATA_DIR

FILES = sorted(p for p in DATA_DIR.glob("*.toml") if p.stem not in ("equipment-templates", "recipes"))
START = "2025-07-01T00:00:00Z"


def _simulate(tmp_path, facility, controller, *extra):
    out = tmp_path / f"{facility.stem}-{controller}.parquet"
    res = CliRunner().invoke(app, ["twin", "simulate", "--facility", str(facility), "--days", "1",
                                   "--start", START, "--controller", controller, "--out", str(out), *extra])
    assert res.exit_code == 0, f"{facility.stem} {controller}: {res.output[-1500:]} {res.exception!r}"
    return read_parquet(out)


_FILE_PARAMS = [pytest.param(p, id=p.stem) for p in FILES]


@pytest.mark.slow
@pytest.mark.parametrize("facility", _FILE_PARAMS)
def test_every_shipped_facility_simulates_under_every_controller(tmp_path, facility):
    spec = load_facility(facility)
    n_zones = len(spec.zones)
    runs = {c: _simulate(tmp_path, facility, c) for c in ("baseline", "cascade")}
    for controller, (cols, md) in runs.items():
        assert md["canopy.controller"] == controller
        assert cols["t_air_c"].size == 1440 * n_zones  # 1 day at 60 s
        assert np.all(np.isfinite(cols["t_air_c"])) and 5.0 < cols["t_air_c"].mean() < 40.0
        for name in ACTION_NAMES:  # the actuator columns an --actions file needs
            a = cols[name]
            assert a.size == cols["t_air_c"].size and np.all((a >= 0) & (a <= 1)), name
        assert (cols["heat_frac"].max() + cols["cool_frac"].max() + cols["fan_frac"].max()
                + cols["vent_open"].max() > 0)  # something ran (a greenhouse in July: its roof vents)
    # replay the baseline's recorded actuator columns open-loop, same (generated) weather
    base, _ = runs["baseline"]
    replay, md = _simulate(tmp_path, facility, "open-loop", "--actions",
                           str(tmp_path / f"{facility.stem}-baseline.parquet"))
    assert md["canopy.controller"] == "open-loop"
    for name in ACTION_NAMES:  # the replay applied what was recorded
        # vents and screens are MuJoCo mechanisms: the recorded column is the reached position,
        # and commanding it again lands within a few thousandths of it (the actuator's servo)
        tol = 5e-3 if name in ("vent_open", "screen_pos") else 2e-3
        np.testing.assert_allclose(replay[name], base[name], atol=tol, err_msg=name)
    dt = np.abs(replay["t_air_c"] - base["t_air_c"])
    drh = np.abs(replay["rh_pct"] - base["rh_pct"])
    if spec.kind == "greenhouse":
        # the mechanisms re-travel to the recorded screen/vent positions, a little differently
        assert dt.max() < 0.5 and drh.max() < 3.0 and dt.mean() < 0.02, (dt.max(), drh.max(), dt.mean())
    else:  # indoor rooms: the same actions on the same weather give the same trajectory
        np.testing.assert_array_equal(replay["t_air_c"], base["t_air_c"])
        np.testing.assert_array_equal(replay["rh_pct"], base["rh_pct"])
        np.testing.assert_array_equal(replay["e_hvac_kwh"], base["e_hvac_kwh"])
    zones_wo_recipe = [z for z in spec.zones if z.recipe is None]
    for z in zones_wo_recipe:  # glass greenhouse headhouse: held in its own band
        sp = z.setpoints
        assert sp is not None, f"shipped zone {z.id!r} should state its setpoints or conditioned = false"
        for controller, (cols, _) in runs.items():
            t = cols["t_air_c"][cols["zone"] == z.id]
            assert sp.t_min_c - 0.5 <= t.min() and t.max() <= sp.t_max_c + 0.5, (controller, t.min(), t.max())
