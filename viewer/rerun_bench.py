"""``canopy bench rerun``: a day of a 30-zone facility from the API to a Rerun recording.

1. Generates one day of ``datasets/facilities/illinois-continental-120k.toml`` (30 zones,
   1,266 points) with the fleet generator (:func:`twin.fleetgen.generate.generate_facility`) at
   its default sample period (1 s), cached under the temporary folder
   (``canopy-bench-rerun-<key>``, the key hashing the spec, the length and the twin's code).
2. In a fresh ``CANOPY_HOME`` (its own embedded PostgreSQL), as a user does: ``canopy db
   upgrade``, ``canopy facility register``, ``canopy ingest`` of the file, ``canopy serve`` on a
   free 127.0.0.1 port (the commands run as child processes: the viewer package talks to the
   backend only over HTTP).
3. ``export_s``: what ``canopy export rerun`` does for the day: ``GET
   /api/v1/facilities/{id}/frames`` (``resolution=auto``: 1 min rollups), Frames, ``.rrd``
   (:func:`viewer.client.fetch_frames` then :func:`viewer.recording.write_rrd`); target 30 s.
   Beside it ``fetch_s`` (the HTTP part with the Frames), ``rrd_s`` (in-memory Frames to
   ``.rrd``), ``rrd_mib``, ``series``, and ``mcap_frames_s`` (:func:`viewer.client.frames_from_mcap`
   of the raw 1 Hz file) with ``mcap_rrd_s`` for a raw hour of it.

``--hours`` shortens the day (a quick look; the figures are then labelled by ``hours``).
Generation and ingest times are printed too (``generate_s`` is 0 when the cache was used).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import typer

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "datasets" / "facilities" / "illinois-continental-120k.toml"
FACILITY = "illinois-continental-120k"
START_UTC = "2025-06-02T00:00:00Z"
EXPORT_TARGET_S = 30.0
"""Target of ``export_s`` for a day of the 30-zone facility [s]."""


def _fleet_file(dirpath: Path) -> Path:
    p = dirpath / "fleet.toml"
    p.write_text(f'name = "rerun-bench"\nseed = 2024\nstart_utc = "{START_UTC}"\n\n[[facilities]]\n'
                 f'id = "{FACILITY}"\nspec = "{SPEC.as_posix()}"\ncrop = "cannabis"\n')
    return p


def day_file(hours: float = 24.0, *, cache_root: Path | None = None) -> tuple[Path, float]:
    """The generated telemetry file for ``hours`` (cached), and the seconds spent generating it
    now (0 when cached)."""
    from twin.fleetgen.generate import GENERATOR_VERSION, generate_facility
    from twin.spec.fleet import load_fleet

    h = hashlib.sha256(f"{GENERATOR_VERSION}|{hours!r}|{START_UTC}|".encode() + SPEC.read_bytes())
    for src in sorted((ROOT / "twin").rglob("*.py")):
        h.update(src.read_bytes())
    root = Path(cache_root or tempfile.gettempdir())
    cache = root / f"canopy-bench-rerun-{h.hexdigest()[:12]}"
    path = cache / f"{FACILITY}.mcap"
    if path.is_file():
        return path, 0.0
    part = Path(tempfile.mkdtemp(prefix=cache.name + "-", dir=root))
    try:
        t0 = time.perf_counter()
        entry = load_fleet(_fleet_file(part)).entries[0]
        generate_facility(entry, days=hours / 24.0, out_dir=part)
        took = time.perf_counter() - t0
        try:
            os.rename(part, cache)
        except OSError:
            if not path.is_file():
                shutil.rmtree(cache, ignore_errors=True)
                os.rename(part, cache)
    finally:
        shutil.rmtree(part, ignore_errors=True)
    return path, took


def _canopy(args: list[str], env: dict[str, str], **kw) -> subprocess.CompletedProcess:
    code = "import sys; sys.argv[0] = 'canopy'; from backend.cli import main; main()"
    return subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True, **kw)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run_benchmark(*, hours: float = 24.0) -> dict:
    import httpx
    import numpy as np

    from .client import fetch_frames, frames_from_mcap
    from .recording import write_rrd

    path, gen_s = day_file(hours)
    home = Path(tempfile.mkdtemp(prefix="canopy-bench-rerun-home-"))
    env = {**os.environ, "CANOPY_HOME": str(home), "RERUN_ANALYTICS": "0"}
    env.pop("DATABASE_URL", None)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    server = None
    out: dict = {"hours": hours, "zones": 30}
    try:
        for args in (["db", "upgrade"], ["facility", "register", str(SPEC)]):
            r = _canopy(args, env, timeout=600)
            if r.returncode:
                raise RuntimeError(f"canopy {' '.join(args)} failed: {r.stderr or r.stdout}")
        t0 = time.perf_counter()
        r = _canopy(["ingest", str(path)], env, timeout=3600)
        ingest_s = time.perf_counter() - t0
        if r.returncode:
            raise RuntimeError(f"canopy ingest failed: {r.stderr or r.stdout}")
        port = _free_port()
        code = "import sys; sys.argv[0] = 'canopy'; from backend.cli import main; main()"
        server = subprocess.Popen([sys.executable, "-c", code, "serve", "--port", str(port)], env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if server.poll() is not None:
                raise RuntimeError(f"canopy serve exited: {server.stderr.read() if server.stderr else ''}")
            time.sleep(0.2)
        else:
            raise RuntimeError("canopy serve did not answer /healthz within 120 s")
        from datetime import datetime

        s_ns = int(datetime.fromisoformat(START_UTC).timestamp()) * 10**9
        e_ns = s_ns + int(hours * 3600) * 10**9
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            frames = fetch_frames(url, FACILITY, s_ns, e_ns, timeout_s=600)
            t1 = time.perf_counter()
            summary = write_rrd(frames, Path(d) / "day.rrd")
            t2 = time.perf_counter()
            # in-memory Frames -> .rrd alone, a second time (warm)
            t3 = time.perf_counter()
            write_rrd(frames, Path(d) / "again.rrd")
            rrd_s = time.perf_counter() - t3
            t4 = time.perf_counter()
            hour = frames_from_mcap(path, start_ns=s_ns, end_ns=s_ns + 3600 * 10**9)
            mcap_s = time.perf_counter() - t4
            t5 = time.perf_counter()
            write_rrd(hour, Path(d) / "hour.rrd")
            mcap_rrd_s = time.perf_counter() - t5
        series = sum(1 for k in summary.samples if not k.endswith("/box"))
        out.update({
            "export_s": t2 - t0, "export_target_s": EXPORT_TARGET_S, "fetch_s": t1 - t0, "rrd_s": rrd_s,
            "frames": frames.n, "series": series, "values": int(sum(summary.samples.values())),
            "rrd_mib": summary.size_bytes / 2**20, "mcap_hour_frames_s": mcap_s, "mcap_hour_rrd_s": mcap_rrd_s,
            "mcap_hour_samples": hour.n, "file_mib": path.stat().st_size / 2**20, "generate_s": gen_s,
            "ingest_s": ingest_s, "vpd_mean_kpa": float(np.nanmean(frames.values["vpd"])),
        })
    finally:
        if server is not None:
            server.terminate()
            try:
                server.wait(timeout=60)
            except subprocess.TimeoutExpired:
                server.kill()
        _canopy(["db", "stop"], env, timeout=120)
        shutil.rmtree(home, ignore_errors=True)
    return out


def bench(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    hours: float = typer.Option(24.0, min=1.0, max=24.0, help="hours of 1 Hz telemetry (default a day)"),
) -> None:
    """A day of a 30-zone facility: API -> Frames -> .rrd (``canopy bench rerun``)."""
    from twin.figures import emit

    emit("canopy bench rerun", run_benchmark(hours=hours), json_out=json_out)


if __name__ == "__main__":
    typer.run(bench)
