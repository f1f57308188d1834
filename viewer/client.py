"""Data sources of :class:`viewer.frames.Frames`: the backend's HTTP API and MCAP telemetry files.

:func:`fetch_frames` asks ``GET /api/v1/facilities/{id}/frames`` (Parquet: every zone point's
series, the catalogue and the alarms of the window in one response) and :func:`frames_from_mcap`
reads Canopy telemetry files with :func:`twin.telemetry.reader.open_telemetry`. Both put the
points on one time axis (the union of their sample or bucket times) with array indexing, then
reduce each zone's points per quantity (mean; sum for ``power``) and derive ``vpd`` [kPa] from
the zone's mean air temperature and RH (:func:`twin.psychro.vpd_air_kpa`).

VPD targets come from the facility spec's recipes when the caller passes the spec
(:func:`vpd_targets`), else NaN.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Sequence
from datetime import datetime, timezone
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twin import psychro

from .frames import AlarmMark, Frames

__all__ = ["FramesError", "fetch_frames", "fetch_whatif_frames", "frames_from_mcap", "frames_from_parquet",
           "vpd_targets", "LIGHTS_ON_LOCAL_H"]

from .targets import LIGHTS_ON_LOCAL_H  # noqa: E402 - local hour the light period starts [h]

_RESOLUTIONS = ("auto", "raw", "1m", "15m", "1h")
_SUMMED = frozenset({"power"})
"""Quantities a zone's value is the sum of its points for (circuits of one zone add up)."""


class FramesError(ValueError):
    """A data source cannot give the frames asked for (bad argument, HTTP error, bad file)."""


def _iso(t_ns: int) -> str:
    return datetime.fromtimestamp(t_ns // 10**9, tz=timezone.utc).replace(
        microsecond=(t_ns % 10**9) // 1000).isoformat()


def fetch_frames(api_url: str, facility_id: str, start_ns: int, end_ns: int, *, resolution: str = "auto",
                 run: str | None = None, timeout_s: float = 30, spec: Any = None, max_buckets: int | None = None,
                 cycle_start_ns: int | None = None) -> Frames:
    """A facility's frames over ``[start_ns, end_ns)`` from the backend at ``api_url``.

    Parameters
    ----------
    api_url : str
        Base URL of the Canopy API, e.g. ``http://127.0.0.1:8000``.
    resolution : {"auto", "raw", "1m", "15m", "1h"}
        ``auto``: the server picks the finest rollup with at most ``max_buckets`` buckets.
    run : str, optional
        A simulated run's id (its own time axis); default the facility's real-time data.
    spec : twin.spec.Facility, optional
        The facility's spec: VPD targets from its recipes (:func:`vpd_targets`).
    cycle_start_ns : int, optional
        Day 0 of the crop cycles (the twin run's start) for the targets; default ``start_ns``.

    Raises
    ------
    FramesError
        A bad argument, an unreachable server or an error answer (its status and detail).
    """
    if resolution not in _RESOLUTIONS:
        raise FramesError(f"resolution: expected one of {', '.join(_RESOLUTIONS)}, found {resolution!r}")
    if int(end_ns) <= int(start_ns):
        raise FramesError(f"end_ns: expected after start_ns {int(start_ns)}, found {int(end_ns)}")
    if not (timeout_s > 0):
        raise FramesError(f"timeout_s: expected > 0 s, found {timeout_s!r}")
    params: dict[str, Any] = {"start": _iso(int(start_ns)), "end": _iso(int(end_ns)), "resolution": resolution,
                              "format": "parquet"}
    if run is not None:
        params["run"] = run
    if max_buckets is not None:
        params["max_buckets"] = int(max_buckets)
    url = f"{api_url.rstrip('/')}/api/v1/facilities/{facility_id}/frames"
    content = _get(url, params, timeout_s)
    frames, _ = frames_from_parquet(content, facility_id, spec=spec, where=url,
                                    cycle_start_ns=int(start_ns) if cycle_start_ns is None else int(cycle_start_ns))
    return frames


def _get(url: str, params: dict, timeout_s: float, headers: dict | None = None) -> bytes:
    import httpx

    try:
        r = httpx.get(url, params=params, timeout=timeout_s, headers=headers)
    except httpx.HTTPError as exc:
        raise FramesError(f"api_url: could not get {url}: {type(exc).__name__}: {exc}") from exc
    if r.status_code != 200:
        try:
            detail = r.json().get("detail", r.text)
        except ValueError:
            detail = r.text
        raise FramesError(f"{url} answered {r.status_code}: {detail}")
    return r.content


def frames_from_parquet(content: bytes, facility_id: str, *, spec: Any = None, where: str = "frames",
                        cycle_start_ns: int | None = None) -> tuple[Frames, dict]:
    """A :class:`Frames` and the ``canopy.frames`` metadata of a frames answer (Parquet: the long
    table ``point, t_ns, value, count|quality``) of ``GET /api/v1/facilities/{id}/frames`` or
    ``GET /api/v1/whatif/{id}/frames``. A ``vpd`` point (a what-if run's own VPD) is kept rather
    than derived; ``vpd_target`` points become :attr:`Frames.vpd_target_kpa` (the spec's target
    where they are NaN). ``cycle_start_ns``: day 0 of the spec's targets (default: the window start)."""
    import pyarrow.parquet as pq

    table = pq.read_table(io.BytesIO(content))
    raw_meta = (table.schema.metadata or {}).get(b"canopy.frames")
    if raw_meta is None:
        raise FramesError(f"{where}: expected Parquet metadata 'canopy.frames', found none")
    meta = json.loads(raw_meta)
    if meta.get("facility_id", facility_id) != facility_id:
        raise FramesError(f"{where}: expected frames of facility {facility_id!r}, found {meta['facility_id']!r}")
    cat = meta["points"]
    zones = list(meta["zones"])
    pidx = table.column("point").to_numpy().astype(np.int64)
    t = table.column("t_ns").to_numpy().astype(np.int64)
    v = table.column("value").to_numpy(zero_copy_only=False).astype(np.float64)
    q = table.column("quality").to_numpy().astype(np.uint8) if "quality" in table.column_names else None
    t_axis = np.unique(t)
    n, p = t_axis.size, len(cat)
    vals = np.full((n, p), np.nan)
    rows = np.searchsorted(t_axis, t)
    vals[rows, pidx] = v
    qual = None
    if q is not None:
        qual = np.zeros((n, p), np.uint8)
        qual[rows, pidx] = q
    alarms = [AlarmMark(t_ns=int(a["start_ns"]), zone_id=a["zone"], category=str(a["category"]),
                        severity=str(a["severity"]), message=str(a["message"])) for a in meta["alarms"]]
    start = int(meta.get("start_ns", t_axis[0] if t_axis.size else 0))
    return _assemble(facility_id, t_axis, zones, cat, vals, qual, alarms, spec=spec,
                     cycle_start_ns=start if cycle_start_ns is None else int(cycle_start_ns)), meta


def fetch_whatif_frames(api_url: str, run_id: int, *, token: str | None, facility_id: str, spec: Any = None,
                        timeout_s: float = 60) -> tuple[Frames, Frames, dict]:
    """A stored what-if run's two arms (``current``, ``proposed``) from ``GET
    /api/v1/whatif/{run_id}/frames``, and the proposed answer's ``whatif`` metadata (run id, the
    arms' recipes, the series' SHA-256). ``token``: an API token (``canopy user token``); the
    runs are readable with any role on their facility.

    Raises
    ------
    FramesError
        An unknown run, a run without stored series, one of another facility, a refusal (the
        server's detail), or an unreachable server.
    """
    if isinstance(run_id, bool) or not isinstance(run_id, int) or run_id < 1:
        raise FramesError(f"run_id: expected a what-if run id (an integer >= 1), found {run_id!r}")
    if not (timeout_s > 0):
        raise FramesError(f"timeout_s: expected > 0 s, found {timeout_s!r}")
    headers = {"Authorization": f"Bearer {token}"} if token else None
    url = f"{api_url.rstrip('/')}/api/v1/whatif/{run_id}/frames"
    out, info = [], {}
    for arm in ("current", "proposed"):
        content = _get(url, {"arm": arm, "format": "parquet"}, timeout_s, headers)
        fr, meta = frames_from_parquet(content, facility_id, spec=spec, where=f"{url}?arm={arm}")
        out.append(fr)
        info[arm] = meta.get("whatif", {})
    info = {**info["proposed"], "recipes": {a: info[a].get("recipe") for a in ("current", "proposed")}}
    return out[0], out[1], info


def frames_from_mcap(paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]], *, spec: Any = None,
                     start_ns: int | None = None, end_ns: int | None = None,
                     cycle_start_ns: int | None = None) -> Frames:
    """Frames of one facility's Canopy telemetry files (samples of later files win where two
    files hold the same zone and time).

    Each file's zones are read with :meth:`twin.telemetry.reader.TelemetryFile.read_zones`
    (chunks decoded once, arrays gathered by numpy). ``spec`` defaults to the facility spec the
    first file carries as an attachment (VPD targets from its recipes), if it loads.

    Raises
    ------
    FramesError
        No path, a missing file, files of different facilities, or a zone whose points differ
        between files.
    twin.telemetry.errors.TelemetryFormatError
        A file that is not valid Canopy telemetry.
    """
    from twin.telemetry.reader import open_telemetry

    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = list(paths)
    if not paths:
        raise FramesError("paths: expected at least one MCAP file, found none")
    for p in paths:
        if not os.path.isfile(p):
            raise FramesError(f"paths: expected an MCAP file, found no file at {os.fspath(p)!r}")
    facility = None
    catalogues: dict[str, list[tuple[str, str, str]]] = {}
    blocks: list[tuple[str, NDArray[np.int64], NDArray[np.float32], NDArray[np.uint8]]] = []
    spec_toml = None
    for p in paths:
        with open_telemetry(p) as tf:
            if facility is None:
                facility, spec_toml = tf.facility_id, tf.spec_toml
            elif tf.facility_id != facility:
                raise FramesError(f"paths: expected files of one facility {facility!r}, found {tf.facility_id!r} "
                                  f"in {os.fspath(p)!r}")
            for z, b in tf.read_zones(None, start_ns, end_ns).items():
                c = [(pi.name, pi.quantity, pi.unit) for pi in tf.catalogues[z]]
                if catalogues.setdefault(z, c) != c:
                    raise FramesError(f"{os.fspath(p)!r}: zone {z!r}: expected the points of the earlier files, "
                                      "found a different catalogue")
                blocks.append((z, b.t_ns, b.values, b.quality))
    assert facility is not None
    if spec is None and spec_toml:
        spec = _spec_from_toml(spec_toml)
    zones = sorted(catalogues)
    cat, offset = [], {}
    for z in zones:
        offset[z] = len(cat)
        cat.extend({"zone": z, "point": nm, "quantity": qn, "unit": u} for nm, qn, u in catalogues[z])
    t_axis = np.unique(np.concatenate([b[1] for b in blocks])) if blocks else np.zeros(0, np.int64)
    vals = np.full((t_axis.size, len(cat)), np.nan)
    qual = np.zeros((t_axis.size, len(cat)), np.uint8)
    for z, t, v, q in blocks:
        rows = np.searchsorted(t_axis, t)
        cols = slice(offset[z], offset[z] + v.shape[1])
        vals[rows, cols] = v
        qual[rows, cols] = q
    first = int(t_axis[0]) if t_axis.size else 0
    return _assemble(facility, t_axis, zones, cat, vals, qual, [], spec=spec,
                     cycle_start_ns=first if cycle_start_ns is None else int(cycle_start_ns))


def _spec_from_toml(text: bytes) -> Any:
    """The facility spec a telemetry file carries, or None when it does not load here."""
    import tempfile

    from twin.spec.load import load_facility

    try:
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "facility.toml")
            with open(path, "wb") as f:
                f.write(text)
            return load_facility(path)
    except Exception:  # noqa: BLE001 - a spec that does not load leaves the targets unknown
        return None


def _assemble(facility_id: str, t_axis: NDArray[np.int64], zones: list[str], cat: list[dict],
              vals: NDArray[np.float64], qual: NDArray[np.uint8] | None, alarms: list[AlarmMark], *,
              spec: Any, cycle_start_ns: int) -> Frames:
    """Frames from the (time, point) matrix ``vals`` whose columns are the catalogue ``cat``."""
    n, nz = t_axis.size, len(zones)
    zi = {z: i for i, z in enumerate(zones)}
    groups: dict[str, dict[str, list[int]]] = {}
    units: dict[str, str] = {}
    for i, c in enumerate(cat):
        groups.setdefault(c["quantity"], {}).setdefault(c["zone"], []).append(i)
        units.setdefault(c["quantity"], c["unit"])
    values: dict[str, NDArray[np.float64]] = {}
    quality: dict[str, NDArray[np.uint8]] = {}
    given_vpd = "vpd" in groups  # a source's own VPD (a what-if run's): kept, not derived
    for qty, by_zone in groups.items():
        out = np.full((n, nz), np.nan)
        qo = np.zeros((n, nz), np.uint8) if qual is not None else None
        for z, cols in by_zone.items():
            block = vals[:, cols]
            have = np.isfinite(block)
            k = have.sum(axis=1)
            s = np.where(have, block, 0.0).sum(axis=1)
            out[:, zi[z]] = np.where(k > 0, s if qty in _SUMMED else s / np.maximum(k, 1), np.nan)
            if qo is not None:
                qo[:, zi[z]] = np.bitwise_or.reduce(qual[:, cols], axis=1) if cols else 0
        values[qty] = out
        if qo is not None:
            quality[qty] = qo
    if "air_t" in values and "air_rh" in values and not given_vpd:
        with np.errstate(invalid="ignore"):
            rh = np.clip(values["air_rh"], 0.0, 100.0)
            values["vpd"] = np.asarray(psychro.vpd_air_kpa(values["air_t"], rh, check=False), dtype=np.float64)
        units["vpd"] = "kPa"
    points = {(c["zone"], c["point"]): vals[:, i] for i, c in enumerate(cat)}
    target = vpd_targets(spec, zones, t_axis, cycle_start_ns=cycle_start_ns) if spec is not None else (
        np.full((n, nz), np.nan))
    given_target = values.pop("vpd_target", None)  # the source's own target (a what-if arm's recipe)
    quality.pop("vpd_target", None)
    if given_target is not None:
        target = np.where(np.isfinite(given_target), given_target, target)
    return Frames(facility_id=facility_id, t_ns=t_axis, zone_ids=list(zones), values=values,
                  units={k: units[k] for k in values}, quality=quality, points=points, vpd_target_kpa=target,
                  alarms=alarms)


def vpd_targets(spec: Any, zone_ids: Sequence[str], t_ns: NDArray[np.int64], *, cycle_start_ns: int,
                lights_on_local_h: float = LIGHTS_ON_LOCAL_H) -> NDArray[np.float64]:
    """Each zone's VPD target [kPa] at each time, shape (n, zones), in ``zone_ids`` order: the rule of
    :func:`viewer.targets.vpd_target_kpa` (the twin's recipe runtime; rule adjustments not applied);
    NaN for a zone the spec does not have or that has no target."""
    from .targets import vpd_target_kpa

    t_ns = np.asarray(t_ns, dtype=np.int64)
    full = vpd_target_kpa(spec, t_ns, cycle_start_ns=cycle_start_ns, lights_on_local_h=lights_on_local_h)
    col = {z.id: j for j, z in enumerate(spec.zones)}
    out = np.full((t_ns.size, len(zone_ids)), np.nan)
    for j, zid in enumerate(zone_ids):
        if zid in col:
            out[:, j] = full[:, col[zid]]
    return out


