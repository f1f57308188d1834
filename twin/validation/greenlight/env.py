"""GreenLight's own virtual environment ``.venv-greenlight`` at the repository root.

GreenLight (PyPI ``GreenLight``, Katzin et al.; BSD-3-Clause-Clear) needs numpy < 2, Canopy numpy 2:
the two never share an interpreter. :func:`ensure_venv` creates the environment on demand with
``python3.11 -m venv`` and ``pip install GreenLight==2.0.5`` (the latest 2.0.x on PyPI when this was
written: ``pip index versions GreenLight`` lists 2.0.5, 2.0.4, 2.0.3, 2.0.2); it is idempotent (an
environment whose ``greenlight`` imports at that version is kept) and git-ignored. It is never a
runtime dependency of Canopy: only the validation harness (``canopy bench greenlight``) uses it, through
subprocesses (:func:`run_greenlight`).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from twin.errors import SimulationError

__all__ = ["GREENLIGHT_VERSION", "VENV_DIR", "GreenLightUnavailable", "venv_python", "site_packages",
           "ensure_venv", "run_greenlight"]

GREENLIGHT_VERSION = "2.0.5"
REPO_ROOT = Path(__file__).resolve().parents[3]
VENV_DIR = REPO_ROOT / ".venv-greenlight"
RUNNER = Path(__file__).resolve().with_name("runner.py")


class GreenLightUnavailable(SimulationError):
    """The GreenLight environment cannot be created (no python3.11, no registry)."""


def venv_python(venv: Path = VENV_DIR) -> Path:
    return venv / "bin" / "python"


def site_packages(venv: Path = VENV_DIR) -> Path:
    return venv / "lib" / "python3.11" / "site-packages"


def _installed_version(venv: Path) -> str | None:
    py = venv_python(venv)
    if not py.exists():
        return None
    r = subprocess.run([str(py), "-c", "import importlib.metadata as m; print(m.version('greenlight'))"],
                       capture_output=True, text=True, timeout=120)
    return r.stdout.strip() if r.returncode == 0 else None


def ensure_venv(venv: Path = VENV_DIR, *, version: str = GREENLIGHT_VERSION, python: str | None = None,
                timeout_s: float = 900.0) -> Path:
    """Create ``venv`` with GreenLight ``version`` unless it is already there; return its python.

    Raises :class:`GreenLightUnavailable` naming what failed: no ``python3.11`` on PATH, ``venv``
    failing, or pip unable to reach the package registry (its last lines are quoted)."""
    if _installed_version(venv) == version:
        return venv_python(venv)
    py311 = python or shutil.which("python3.11")
    if py311 is None:
        raise GreenLightUnavailable("GreenLight environment: expected python3.11 on PATH (GreenLight 2.0.x needs "
                                    "numpy < 2, so it runs in its own Python 3.11 venv); found none")
    if not venv_python(venv).exists():
        r = subprocess.run([py311, "-m", "venv", str(venv)], capture_output=True, text=True, timeout=300)
        if r.returncode != 0:
            raise GreenLightUnavailable(f"GreenLight environment: '{py311} -m venv {venv}' failed: "
                                        f"{(r.stderr or r.stdout).strip()[-500:]}")
    r = subprocess.run([str(venv_python(venv)), "-m", "pip", "install", "--disable-pip-version-check", "-q",
                        f"GreenLight=={version}"], capture_output=True, text=True, timeout=timeout_s)
    if r.returncode != 0 or _installed_version(venv) != version:
        tail = "\n".join((r.stderr or r.stdout).strip().splitlines()[-5:])
        raise GreenLightUnavailable(f"GreenLight environment: 'pip install GreenLight=={version}' into {venv} failed "
                                    f"(is the package registry reachable?):\n{tail}")
    return venv_python(venv)


def run_greenlight(job: dict, job_path: str | Path, *, venv: Path = VENV_DIR, timeout_s: float = 3600.0) -> dict:
    """Run :mod:`twin.validation.greenlight.runner` in the GreenLight venv on ``job`` (written to
    ``job_path``); return the sidecar metadata. Errors quote the runner's stderr."""
    py = ensure_venv(venv)
    job_path = Path(job_path)
    job_path.parent.mkdir(parents=True, exist_ok=True)
    job_path.write_text(json.dumps(job, indent=1), encoding="utf-8")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    r = subprocess.run([str(py), str(RUNNER), str(job_path)], capture_output=True, text=True, timeout=timeout_s,
                       env=env, cwd=str(job_path.parent))
    if r.returncode != 0:
        raise SimulationError(f"GreenLight run {job_path} failed (exit {r.returncode}): "
                              f"{(r.stderr or r.stdout).strip()[-1500:]}")
    return json.loads(Path(str(job["output_csv"]) + ".meta.json").read_text(encoding="utf-8"))


if __name__ == "__main__":  # python -m twin.validation.greenlight.env
    print(ensure_venv())
    sys.exit(0)
