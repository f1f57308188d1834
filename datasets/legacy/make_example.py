"""Write the example climate-computer exports of this folder (run from the repository root:
``.venv/bin/python datasets/legacy/make_example.py``).

The values are the Canopy twin's own simulation of ``datasets/facilities/glass-greenhouse.toml``
(baseline controller, seed 0, 2025-10-27 to 2025-11-05 UTC), sampled every 10 minutes and written
the way a Dutch climate computer exports them, with the traits the legacy importer handles:
one file per month (the November file repeats October's last hour), ``;`` delimiter, decimal
commas with a few points mixed in, separate ``Datum`` / ``Tijd`` columns in local time
(America/Detroit: summer time ends 2025-11-02 02:00, so 01:00-01:50 appears twice), a preamble
line, quoted Dutch headers with a compartment prefix, a sentinel ``-214748000`` for a sensor that
did not answer, rows of all zeros from a logger dropout, and columns (vents, outdoor values) that
feed no point of the facility's catalogue.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from datetime import datetime, timedelta, timezone
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pyarrow.parquet as pq

HERE = Path(__file__).resolve().parent
SPEC = HERE.parent / "facilities" / "glass-greenhouse.toml"
TZ = ZoneInfo("America/Detroit")
START = datetime(2025, 10, 27, tzinfo=timezone.utc)
DAYS = 9
STEP_S = 600
COLUMNS = [  # header, zone, twin column, scale, decimals
    ("Afd 1 Kasluchttemp [°C]", "compartment-1", "t_air_c", 1.0, 1),
    ("Afd 1 RV [%]", "compartment-1", "rh_pct", 1.0, 1),
    ("Afd 1 CO2-gehalte [ppm]", "compartment-1", "co2_ppm", 1.0, 0),
    ("Afd 1 Raamstand [%]", "compartment-1", "vent_open", 100.0, 0),
    ("Afd 2 Kasluchttemp [°C]", "compartment-2", "t_air_c", 1.0, 1),
    ("Afd 2 RV [%]", "compartment-2", "rh_pct", 1.0, 1),
    ("Afd 2 CO2-gehalte [ppm]", "compartment-2", "co2_ppm", 1.0, 0),
    ("Buitentemp [°C]", "compartment-1", "t_out_c", 1.0, 1),
    ("Straling buiten [W/m²]", "compartment-1", "ghi_w_m2", 1.0, 0),
]


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run.parquet"
        subprocess.run([str(Path(sys.executable).with_name("canopy")), "twin", "simulate", "--facility", str(SPEC),
                        "--days", str(DAYS), "--start", START.isoformat().replace("+00:00", "Z"),
                        "--out", str(out)], check=True, stdout=subprocess.DEVNULL)
        t = pq.read_table(out).to_pandas()
    rows: list[tuple[datetime, list[str]]] = []
    rng = np.random.default_rng(0)
    times = sorted(set(t["time_s"].tolist()))
    by_zone = {z: g.set_index("time_s") for z, g in t.groupby("zone")}
    for k, ts in enumerate(times):
        if int(ts) % STEP_S:
            continue
        utc = datetime.fromtimestamp(ts, timezone.utc)
        cells = []
        for _h, zone, col, scale, dec in COLUMNS:
            v = float(by_zone[zone].loc[ts, col]) * scale
            s = f"{v:.{dec}f}"
            cells.append(s if rng.random() < 0.03 else s.replace(".", ","))  # a few points among the commas
        rows.append((utc, cells))
    # a sensor that did not answer, and a logger dropout (all zeros) of 30 minutes
    rows[100][1][2] = "-214748000"
    for j in range(400, 403):
        rows[j] = (rows[j][0], ["0"] * len(COLUMNS))
    months = {10: [], 11: []}
    for utc, cells in rows:  # the controller splits its exports by local month
        months[utc.astimezone(TZ).month].append((utc, cells))
    months[11] = months[10][-6:] + months[11]  # the November export repeats October's last hour
    head = ";".join(['"Datum"', '"Tijd"'] + [f'"{h}"' for h, *_ in COLUMNS])
    for m, rs in months.items():
        lines = [f"Export klimaatcomputer glass-greenhouse {m:02d}-2025", head]
        for utc, cells in rs:
            loc = utc.astimezone(TZ)
            lines.append(";".join([loc.strftime("%d-%m-%Y"), loc.strftime("%H:%M")] + cells))
        (HERE / f"glass-greenhouse-2025-{m:02d}.csv").write_bytes(("\r\n".join(lines) + "\r\n").encode("cp1252"))


if __name__ == "__main__":
    main()
