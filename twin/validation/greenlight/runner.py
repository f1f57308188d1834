"""Run GreenLight for one weather period and write hourly outputs and actuator signals.

This file is executed by ``.venv-greenlight/bin/python`` (GreenLight needs numpy < 2, so it lives in
its own virtual environment; :mod:`twin.validation.greenlight.env`); it imports nothing of Canopy.
Data come and go as files:

    python runner.py JOB.json

``JOB.json``::

    {"weather_csv": "/abs/path/gl_weather.csv",   # GreenLight input format (3 header rows, Time in s)
     "t_end_s": 691200,                          # simulated seconds from the start of the file
     "output_csv": "/abs/path/out.csv",          # written: one row per output_step_s
     "output_step_s": 600,
     "options": {"rtol": "1e-6"},                # optional GreenLight solver options
     "mods": {}}                                  # optional model modifications (GreenLight JSON)

The output CSV has one header row: ``time_s`` (seconds from the start of the weather file) and the
GreenLight variables of :data:`COLUMNS` (GreenLight's names and units, see that table); a sidecar
``<output>.meta.json`` records the GreenLight version, the model file, the options and the wall time.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import sys
import time

#: GreenLight variables written (name: unit). Katzin (2021) model definitions in the package's
#: ``models/katzin_2021/definition`` (Vanthoor 2011 chapter 8 greenhouse + Katzin 2021 extension).
COLUMNS = {
    "tAir": "degC",          # air below the screen
    "vpAir": "Pa",           # air vapour pressure
    "rhIn": "%",             # relative humidity (100 vpAir / satVp(tAir))
    "co2InPpm": "ppm",       # air CO2
    "tCan": "degC", "tFlr": "degC", "tCovIn": "degC", "tPipe": "degC", "tThScr": "degC",
    "hBoilPipe": "W m-2",    # boiler heat to the pipe rail (uBoil * pBoil / aFlr)
    "hPipeAir": "W m-2",     # pipe convection to the air
    "qLampIn": "W m-2",      # lamp electric input
    "mvCanAir": "kg m-2 s-1",  # transpiration
    "mcExtAir": "mg m-2 s-1",  # CO2 dosing
    "fVentRoof": "m3 m-2 s-1", "fVentSide": "m3 m-2 s-1", "fLeakage": "m3 m-2 s-1",
    "uBoil": "-", "uRoof": "-", "uThScr": "-", "uBlScr": "-", "uLamp": "-", "uExtCo2": "-",
    "lai": "m2 m-2", "heatSetPoint": "degC", "isDayInside": "-",
    "tOut": "degC", "iGlob": "W m-2",
    # diagnostic heat and vapour fluxes (W m-2 floor, kg m-2 s-1), for the process breakdown in docs/validation.md
    "rCovESky": "W m-2", "rThScrSky": "W m-2", "rCanSky": "W m-2", "rPipeSky": "W m-2", "rFlrSky": "W m-2",
    "rLampSky": "W m-2", "hCovEOut": "W m-2", "hAirOut": "W m-2", "hTopOut": "W m-2", "hAirFlr": "W m-2",
    "hFlrSo1": "W m-2", "rPipeCan": "W m-2", "rPipeFlr": "W m-2", "rPipeCovIn": "W m-2", "rPipeThScr": "W m-2",
    "hLampAir": "W m-2", "rParLampCan": "W m-2", "lCanAir": "W m-2", "rGlobSunAir": "W m-2",
    "mvTopCovIn": "kg m-2 s-1", "mvAirThScr": "kg m-2 s-1", "mvAirOut": "kg m-2 s-1", "mvTopOut": "kg m-2 s-1",
}
#: bump when COLUMNS or the job format change (part of the reference cache key)
RUNNER_VERSION = 2


def main(job_path: str) -> int:
    with open(job_path, encoding="utf-8") as fh:
        job = json.load(fh)
    import greenlight
    from importlib import resources

    model = str(resources.files("greenlight") / "models" / "katzin_2021" / "definition" / "main_katzin_2021.json")
    options = {"t_end": str(float(job["t_end_s"])), "output_step": str(float(job.get("output_step_s", 600))),
               **{k: str(v) for k, v in (job.get("options") or {}).items()}}
    prompt = [model, os.path.abspath(job["weather_csv"]), {"options": options}]
    if job.get("mods"):
        prompt.append(job["mods"])
    out = os.path.abspath(job["output_csv"])
    t0 = time.perf_counter()
    log = io.StringIO()
    # GreenLight prints a progress line per solver step: keep it out of the caller's pipe
    with contextlib.redirect_stdout(log):
        mdl = greenlight.GreenLight(input_prompt=prompt, output_path=out + ".greenlight.csv")
        mdl.load()
        mdl.solve()
    sol = mdl.full_sol
    missing = [c for c in COLUMNS if c not in sol.columns]
    if missing:
        print(f"greenlight runner: the model has no variables {missing}", file=sys.stderr)
        return 2
    table = sol[["Time", *COLUMNS]].rename(columns={"Time": "time_s"})
    table.to_csv(out, index=False, float_format="%.8g")
    meta = {"greenlight_version": getattr(greenlight, "__version__", "unknown"), "model": model,
            "options": options, "wall_s": time.perf_counter() - t0, "rows": int(len(table)), "units": COLUMNS}
    with open(out + ".meta.json", "w", encoding="utf-8") as fh:
        json.dump(meta, fh, indent=1)
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print("usage: runner.py JOB.json", file=sys.stderr)
        raise SystemExit(2)
    raise SystemExit(main(sys.argv[1]))
