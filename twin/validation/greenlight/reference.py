"""GreenLight reference runs, cached: one run per (weather input, options, version).

:func:`greenlight_run` writes GreenLight's weather input for a case (:func:`weather.greenlight_weather_csv`),
runs it in the GreenLight venv (:func:`env.run_greenlight`) and reads the output back. A finished run
is kept under ``.gl/cache/<key>/`` (git-ignored), the key a SHA-256 of the weather input, the options,
the simulated length and the GreenLight version, so ``canopy bench greenlight`` reruns only the
Canopy side; ``fresh=True`` ignores the cache.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from twin.validation.greenlight.env import GREENLIGHT_VERSION, REPO_ROOT, run_greenlight
from twin.validation.greenlight.weather import Case, greenlight_weather_csv, read_case_weather

__all__ = ["GreenLightRun", "greenlight_run", "CACHE_DIR", "read_output"]

CACHE_DIR = REPO_ROOT / ".gl" / "cache"
OUTPUT_STEP_S = 300.0


@dataclass
class GreenLightRun:
    """A GreenLight run: ``time_s`` [s since epoch] on the output grid and GreenLight's variables
    (runner.COLUMNS, GreenLight units) as arrays; ``meta`` from the runner."""

    case: Case
    time_s: NDArray
    cols: dict[str, NDArray]
    meta: dict
    path: Path

    def __getitem__(self, k: str) -> NDArray:
        return self.cols[k]


def _runner_version() -> int:
    """``RUNNER_VERSION`` of runner.py, read from its text (runner.py runs under GreenLight's python)."""
    import re

    from twin.validation.greenlight.env import RUNNER

    m = re.search(r"^RUNNER_VERSION = (\d+)", RUNNER.read_text(encoding="utf-8"), re.M)
    return int(m.group(1)) if m else 0


def read_output(path: Path) -> tuple[NDArray, dict[str, NDArray]]:
    data = np.genfromtxt(path, delimiter=",", names=True, dtype=float, encoding="utf-8")
    cols = {n: np.asarray(data[n], dtype=float) for n in data.dtype.names}
    return cols.pop("time_s"), cols


def greenlight_run(case: Case, *, days: float | None = None, options: dict | None = None,
                   fresh: bool = False, cache_dir: Path = CACHE_DIR) -> GreenLightRun:
    days = case.days if days is None else float(days)
    series = read_case_weather(case)
    tmp = cache_dir / "_inputs" / f"{case.name}-{days:g}d-{os.getpid()}.csv"  # per process: runs may overlap
    greenlight_weather_csv(series, case, tmp, days=days)
    h = hashlib.sha256(tmp.read_bytes())
    h.update(json.dumps({"options": options or {}, "days": days, "version": GREENLIGHT_VERSION,
                         "step": OUTPUT_STEP_S, "runner": _runner_version()}, sort_keys=True).encode())
    d = cache_dir / f"{case.name}-{days:g}d-{h.hexdigest()[:16]}"
    out = d / "greenlight_out.csv"
    meta_p = Path(str(out) + ".meta.json")
    if fresh or not meta_p.exists():
        d.mkdir(parents=True, exist_ok=True)
        weather = d / "greenlight_weather.csv"
        weather.write_bytes(tmp.read_bytes())
        job = {"weather_csv": str(weather), "t_end_s": days * 86400.0, "output_csv": str(out),
               "output_step_s": OUTPUT_STEP_S, "options": options or {}}
        meta = run_greenlight(job, d / "job.json")
    else:
        meta = json.loads(meta_p.read_text(encoding="utf-8"))
    tmp.unlink(missing_ok=True)
    t_rel, cols = read_output(out)
    return GreenLightRun(case, case.start_s + t_rel, cols, meta, d)
