"""``canopy bench legacy-csv``: import speed of a month of legacy CSV exports.

One synthetic month (October 2025, so it crosses the autumn DST jump) of 5-minute rows of a
4-compartment greenhouse export, ``;``-separated with decimal commas, a date and a time column,
20 value columns (per compartment: air temperature, humidity, CO2, vent position, pipe
temperature; the last two feed no catalogue point and are ignored), written into a scratch
database on the configured server with the ``glass-greenhouse`` spec registered. Timed stages:
parse + merge + pack (``convert``), MCAP write, the pipeline's ingest, and the repeated import
(nothing new). Run it as ``canopy bench legacy-csv --json`` or ``python -m
backend.ingest.legacy.bench --json``.
"""

from __future__ import annotations

import json
import tempfile
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path
from zoneinfo import ZoneInfo

import typer

_SPEC = Path(__file__).resolve().parents[3] / "datasets" / "facilities" / "glass-greenhouse.toml"


def write_month(path: Path, *, days: int = 31, step_min: int = 5) -> int:
    """Write the benchmark export; returns its data rows."""
    import math

    tz = ZoneInfo("Europe/Amsterdam")
    t0 = datetime(2025, 9, 30, 22, 0, tzinfo=timezone.utc)  # 2025-10-01 00:00 CEST
    n = days * 24 * 60 // step_min
    head = ["Datum", "Tijd"]
    for c in range(1, 5):
        head += [f"Afd {c} Kasluchttemp [°C]", f"Afd {c} RV [%]", f"Afd {c} CO2 [ppm]", f"Afd {c} Raamstand [%]",
                 f"Afd {c} Buistemp [°C]"]
    lines = [";".join(f'"{h}"' for h in head)]
    for i in range(n):
        t = t0 + timedelta(minutes=step_min * i)
        loc = t.astimezone(tz)
        ph = 2 * math.pi * (i % 288) / 288
        cells = [f"{loc:%d-%m-%Y}", f"{loc:%H:%M}"]
        for c in range(4):
            cells += [f"{20 + 4 * math.sin(ph) + c * 0.1:.1f}", f"{75 + 10 * math.cos(ph):.1f}",
                      f"{600 + 200 * math.sin(ph):.0f}", f"{max(0.0, 30 * math.sin(ph)):.1f}",
                      f"{45 + 5 * math.cos(ph):.1f}"]
        lines.append(";".join(x.replace(".", ",") for x in cells))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return n


def _map_text() -> str:
    out = ['timezone = "Europe/Amsterdam"', 'date_column = "Datum"', 'time_column = "Tijd"', ""]
    for c in range(1, 5):
        for head, point in ((f"Afd {c} Kasluchttemp [°C]", "air_t_1"), (f"Afd {c} RV [%]", "air_rh_1"),
                            (f"Afd {c} CO2 [ppm]", "co2_1")):
            out += [f'[columns."{head}"]', f'zone = "compartment-{c}"', f'point = "{point}"', ""]
    return "\n".join(out)


def run_bench(*, days: int = 31) -> dict:
    from sqlalchemy.orm import Session

    from ...archive.store import LocalStore
    from ...catalog import register_file
    from ...config import get_settings
    from ...db.engine import scratch_database
    from ..pipeline import ingest_file
    from .convert import convert, import_csv, write_mcap
    from .mapping import load_catalogue, load_mapping

    engine, drop = scratch_database("canopy_csvbench", get_settings())
    try:
        with Session(engine) as s:
            register_file(s, _SPEC)
            s.commit()
        with tempfile.TemporaryDirectory(prefix="canopy-csvbench-") as tmp:
            d = Path(tmp)
            csv_path, map_path, mcap = d / "2025-10.csv", d / "map.toml", d / "import.mcap"
            rows = write_month(csv_path, days=days)
            map_path.write_text(_map_text(), encoding="utf-8")
            t0 = time.perf_counter()
            cat = load_catalogue(engine, "glass-greenhouse")
            mapping = load_mapping(map_path, cat)
            t1 = time.perf_counter()
            conv = convert([csv_path], mapping, cat)
            t2 = time.perf_counter()
            write_mcap(conv, mcap)
            t3 = time.perf_counter()
            res = ingest_file(mcap, engine=engine, store=LocalStore(d / "archive"), source="cli")
            t4 = time.perf_counter()
            again = import_csv([csv_path], facility_id="glass-greenhouse", map_path=map_path, engine=engine,
                               store=LocalStore(d / "archive"))
            t5 = time.perf_counter()
            cols = 20
            return {"csv_rows": rows, "csv_value_columns": cols, "csv_mapped_columns": len(mapping.columns),
                    "csv_bytes": csv_path.stat().st_size, "mcap_bytes": mcap.stat().st_size,
                    "catalogue_and_map_s": t1 - t0, "convert_s": t2 - t1, "write_mcap_s": t3 - t2,
                    "ingest_s": t4 - t3, "total_s": t4 - t0, "convert_rows_per_s": rows / (t2 - t1),
                    "import_rows_per_s": rows / (t4 - t0), "values_rolled_up": res.values_rolled_up,
                    "dst_repeated_hour_samples": conv.flagged["dst_repeated_hour"],
                    "reimport_status": again.status, "reimport_s": t5 - t4}
    finally:
        drop()


def bench(json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
          days: int = typer.Option(31, min=1, max=366, help="days of 5-minute rows in the export")) -> None:
    """Import speed of a month of 5-minute legacy CSV rows with 20 value columns."""
    figures = run_bench(days=days)
    if json_out:
        typer.echo(json.dumps(figures))
        return
    for k, v in figures.items():
        typer.echo(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}")


if __name__ == "__main__":
    typer.run(bench)
