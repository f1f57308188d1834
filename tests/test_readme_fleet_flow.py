"""The README's fleet flow, verbatim, through the installed ``canopy`` script (issue 11, item 2).

The commands below are the README's lines (run in a fresh folder where ``datasets/`` is the
repository's): a fleet's facilities are registered with ``canopy facility register --fleet``,
its telemetry generated, then every file ingested. Before the fix every file was rejected as an
unknown facility.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import sqlalchemy as sa

from backend.db.engine import make_engine

CANOPY = shutil.which("canopy", path=str(Path(sys.executable).parent))
ROOT = Path(__file__).resolve().parents[1]

#: The README's lines, in its order (the comment after each command dropped).
README_FLOW = """
canopy db upgrade
canopy facility register datasets/facilities/nevada-desert-40k.toml
canopy facility register --fleet datasets/fleets/demo-fleet.toml
canopy fleet generate --fleet datasets/fleets/demo-fleet.toml --days 1 --out fleet/
canopy ingest fleet/
"""

FLEET_IDS = ["demo-fl-lettuce", "demo-mi-greenhouse", "demo-nv-flower", "demo-oh-vertical"]


@pytest.mark.slow
def test_readme_fleet_flow_verbatim(tmp_path, new_database):
    (tmp_path / "datasets").symlink_to(ROOT / "datasets", target_is_directory=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith("CANOPY_") and k != "DATABASE_URL"}
    url = new_database()  # empty: `canopy db upgrade` migrates it
    env.update(DATABASE_URL=url, CANOPY_HOME=str(tmp_path / ".canopy"))
    outputs = []
    for line in README_FLOW.strip().splitlines():
        argv = shlex.split(line)
        assert argv[0] == "canopy"
        r = subprocess.run([CANOPY, *argv[1:]], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, f"{line}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
        outputs.append(r.stdout)
    ingest_out = outputs[-1]
    assert "4 of 4 files ingested or already present, 0 rejected" in ingest_out
    for fid in FLEET_IDS:
        assert f"ok fleet/{fid}.mcap: " in ingest_out
    eng = make_engine(url)
    with eng.connect() as c:
        objs = c.execute(sa.text("SELECT facility_id, original_name FROM archive_objects ORDER BY facility_id")).all()
        rolled = c.execute(sa.text("SELECT count(DISTINCT z.facility_id) FROM rollup_1m r JOIN points p "
                                   "ON p.id = r.point_id JOIN zones z ON z.id = p.zone_id")).scalar()
    eng.dispose()
    assert [tuple(o) for o in objs] == [(f, f"{f}.mcap") for f in FLEET_IDS]
    assert rolled == 4
