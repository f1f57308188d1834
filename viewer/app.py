"""The facility's 3D view: a Viser server showing one facility's zones over time.

:class:`FacilityView` draws a :class:`~viewer.scene3d.FacilityScene` and adds the controls:

* a time slider over the frames of a :class:`~viewer.frames.Frames`, play/pause and a speed;
* with a second Frames (``compare``: a what-if run's proposed arm), a toggle that shows it either
  side by side (a copy of the facility east of the real one, coloured by the proposed run) or as a
  difference (the real facility coloured by proposed − current VPD);
* zone selection by clicking a zone (or from a list): its readouts (T, RH, VPD and target, CO2,
  PPFD, power, with units) and small uPlot charts of T, RH, VPD and CO2 (uPlot ships inside
  viser's client: no internet at run time);
* the colour legend (:func:`viewer.scene3d.legend_html`).

In live mode (:mod:`viewer.live`) the view is given no frames and :meth:`FacilityView.apply_live`
is called with each new zone state.
"""

from __future__ import annotations

import collections
import contextlib
import os
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from viewer.frames import Frames
from viewer.scene3d import FacilityScene, Snapshot, legend_html
from viewer.targets import ALARM_WINDOW_S, vpd_target_kpa, zone_vpd_kpa

__all__ = ["FacilityView", "load_facility_spec", "quiet_stdout", "DEFAULT_UNITS"]

#: Units shown when a Frames carries none for a quantity (Table I units, ``docs/telemetry.md``).
DEFAULT_UNITS = {"air_t": "°C", "air_rh": "%", "vpd": "kPa", "co2": "ppm", "ppfd": "µmol/m²/s",
                 "power": "W", "leaf_t": "°C"}
_READOUTS = [("air_t", "T"), ("air_rh", "RH"), ("vpd", "VPD"), ("co2", "CO2"), ("ppfd", "PPFD"),
             ("power", "Power")]
_PLOTS = [("air_t", "Air temperature"), ("air_rh", "Relative humidity"), ("vpd", "VPD"),
          ("co2", "CO2")]
_LIVE_HISTORY = 3600


def quiet_stdout():
    """Send what viser prints (its start banner, "Server stopped") to stderr, so that stdout stays
    the command's own output (``--json``)."""
    return contextlib.redirect_stdout(sys.stderr)


def load_facility_spec(facility: Any, *, api: str | None = None):
    """A :class:`twin.spec.Facility` from a spec, a TOML path, a facility id naming
    ``datasets/facilities/<id>.toml``, or (with ``api``, the backend's URL) any registered
    facility's id: its spec from ``GET /api/v1/facilities/{id}/spec``."""
    from twin.errors import SpecError
    from twin.spec import Facility, load_facility

    if isinstance(facility, Facility):
        return facility
    p = Path(os.fspath(facility))
    if p.is_file():
        return load_facility(p)
    root = Path(__file__).resolve().parent.parent / "datasets" / "facilities"
    cand = root / f"{p.name}.toml"
    if p.suffix == "" and cand.is_file():
        return load_facility(cand)
    known = sorted(q.stem for q in root.glob("*.toml") if q.stem not in ("equipment-templates", "recipes"))
    if api is not None and p.suffix == "" and "/" not in str(facility):
        import httpx

        url = f"{api.rstrip('/')}/api/v1/facilities/{p.name}/spec"
        try:
            r = httpx.get(url, timeout=30)
        except httpx.HTTPError as exc:
            raise SpecError(f"facility: {str(facility)!r} is not a shipped id and the backend at {api} "
                            f"could not be asked for it ({exc})") from None
        if r.status_code == 200:
            return Facility.model_validate(r.json())
        detail = r.json().get("detail", r.text) if r.headers.get("content-type", "").startswith("application/json") \
            else r.text
        raise SpecError(f"facility: expected a facility TOML file, a shipped id {known} or a facility registered "
                        f"at {api}, found {str(facility)!r} ({r.status_code}: {detail})")
    raise SpecError(f"facility: expected a facility TOML file or one of the shipped ids {known}, "
                    f"found {str(facility)!r}")


class _Prepared:
    """A Frames reindexed to the scene's zone order, with VPD, its target and power peaks."""

    def __init__(self, frames: Frames, facility, zone_ids: list[str]) -> None:
        self.frames = frames
        self.t_ns = frames.t_ns
        n, nz = frames.n, len(zone_ids)
        col = np.array([frames.zone_ids.index(z) if z in frames.zone_ids else -1 for z in zone_ids])
        self.missing = [z for z, c in zip(zone_ids, col) if c < 0]

        def re(a, fill):
            out = np.full((n, nz), fill, dtype=a.dtype)
            out[:, col >= 0] = a[:, col[col >= 0]]
            return out

        self.values = {q: re(a, np.nan) for q, a in frames.values.items()}
        self.quality = {q: re(a, 0) for q, a in frames.quality.items()}
        if "vpd" not in self.values and "air_t" in self.values and "air_rh" in self.values:
            self.values["vpd"] = zone_vpd_kpa(self.values["air_t"], self.values["air_rh"])
        # the source's target where it has one, else the spec's (viewer.targets)
        derived = vpd_target_kpa(facility, frames.t_ns)
        if frames.vpd_target_kpa is not None:
            given = re(frames.vpd_target_kpa, np.nan)
            self.target = np.where(np.isnan(given), derived, given)
        else:
            self.target = derived
        pw = self.values.get("power")
        with np.errstate(all="ignore"):
            self.peak = (np.nanmax(np.where(np.isfinite(pw), pw, -np.inf), axis=0) if pw is not None and n
                         else np.full(nz, np.nan))
        self.peak = np.where(np.isfinite(self.peak), self.peak, np.nan)
        self.units = {**DEFAULT_UNITS, **frames.units}
        self.alarm_t = np.array([a.t_ns for a in frames.alarms], dtype=np.int64)

    def snapshot(self, i: int) -> Snapshot:
        t = int(self.t_ns[i])
        win = int(ALARM_WINDOW_S * 1e9)
        recent = (self.alarm_t <= t) & (self.alarm_t > t - win)
        return Snapshot(
            t_ns=t, values={q: a[i] for q, a in self.values.items()},
            quality={q: a[i] for q, a in self.quality.items()}, vpd_target_kpa=self.target[i],
            power_peak_w=self.peak,
            alarm_zones=[a.zone_id for a, r in zip(self.frames.alarms, recent) if r])


def _fmt_time(t_ns: int) -> str:
    return datetime.fromtimestamp(t_ns / 1e9, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


class FacilityView:
    """A Viser server showing ``facility_spec`` coloured by ``frames`` (see module docstring).

    Parameters
    ----------
    facility_spec : twin.spec.Facility, path or facility id
    frames : Frames or None
        What to scrub through; None for a live view (:meth:`apply_live`).
    port : int
        TCP port of the viewer's web page and websocket.
    host : str
        Address to listen on (default loopback only).
    compare : Frames, optional
        A second run of the same facility (a what-if run's proposed arm) to overlay.
    env_map : bool
        Image-based lighting (viser's bundled HDRI); False draws with the default lights only,
        which software WebGL (headless Chromium, no GPU) renders an order of magnitude faster.
    overlay : {"side by side", "difference"}, optional
        With ``compare``: start with the what-if overlay on, in this display (default off).
    note : str, optional
        A line under the title (what is shown, e.g. the what-if run and its recipes).
    """

    OVERLAY_MODES = ("side by side", "difference")

    def __init__(self, facility_spec, frames: Frames | None, *, port: int, host: str = "127.0.0.1",
                 compare: Frames | None = None, env_map: bool = True, overlay: str | None = None,
                 note: str | None = None) -> None:
        import viser

        if not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"port: expected an integer in [0, 65535], found {port!r}")
        self.facility = load_facility_spec(facility_spec)
        if overlay is not None and (compare is None or overlay not in self.OVERLAY_MODES):
            raise ValueError(f"overlay: expected one of {list(self.OVERLAY_MODES)} with a compare run, found "
                             f"{overlay!r}" + ("" if compare is not None else " without one"))
        self._overlay0, self._note = overlay, note
        for name, fr in (("frames", frames), ("compare", compare)):
            if fr is not None and fr.n == 0:
                raise ValueError(f"{name}: expected at least one frame, found none")
            if fr is not None and fr.facility_id != self.facility.id:
                raise ValueError(f"{name}: expected telemetry of facility {self.facility.id!r}, found "
                                 f"{fr.facility_id!r}")
            if fr is not None and not set(fr.zone_ids) & {z.id for z in self.facility.zones}:
                raise ValueError(f"{name}: expected columns of the facility's zones "
                                 f"{[z.id for z in self.facility.zones]}, found {fr.zone_ids}")
        t0 = time.perf_counter()
        with quiet_stdout():
            self.server = viser.ViserServer(host=host, port=port, label=f"Canopy: {self.facility.id}",
                                            verbose=False)
        self.server.scene.configure_default_lights(cast_shadow=False)
        if not env_map:
            self.server.scene.configure_environment_map(None)
        self.scene = FacilityScene(self.server, self.facility)
        self.scene_build_s = time.perf_counter() - t0
        self.zone_ids = self.scene.zone_ids
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._playing = threading.Event()
        self.selected: str | None = None
        self.current: Snapshot | None = None
        self.updates = 0
        self._live_t: collections.deque = collections.deque(maxlen=_LIVE_HISTORY)
        self._live_v: collections.deque = collections.deque(maxlen=_LIVE_HISTORY)
        self._last_plot = 0.0
        self._syncing = False
        self.data = None if frames is None else _Prepared(frames, self.facility, self.zone_ids)
        self.compare = None if compare is None else _Prepared(compare, self.facility, self.zone_ids)
        self.whatif: FacilityScene | None = None
        self._camera()
        self._gui()
        if self.data is not None:
            self.show_frame(0)
        self._player = threading.Thread(target=self._play_loop, name="viewer-play", daemon=True)
        self._player.start()

    # ------------------------------------------------------------------ setup
    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.port}"

    def _camera(self) -> None:
        lo, hi = self.scene.extent_m
        c = (lo + hi) / 2
        span = float(max(hi[0] - lo[0], hi[1] - lo[1], 10.0))
        cam = self.server.initial_camera
        cam.up = (0.0, 0.0, 1.0)
        # from the south, ~65 degrees up, the facility a little left of centre (the panel is right)
        x = float(c[0]) + 0.12 * span
        cam.look_at = (x, float(c[1]), 0.0)
        cam.position = (x, float(c[1]) - 0.27 * span, 0.6 * span)
        cam.far = 20.0 * span

    def _gui(self) -> None:  # noqa: C901 - the panel, top to bottom
        gui = self.server.gui
        self.title = gui.add_markdown(f"**{self.facility.id}**: {len(self.zone_ids)} zones"
                                      + (f"  \n{self._note}" if self._note else ""))
        self.clock = gui.add_markdown("live: waiting for telemetry" if self.data is None else "")
        n = 1 if self.data is None else self.data.frames.n
        self.slider = gui.add_slider("Frame", min=0, max=max(n - 1, 1), step=1, initial_value=0,
                                     disabled=self.data is None or n < 2, visible=self.data is not None)
        self.play = gui.add_button("Play", visible=self.data is not None and n > 1)
        self.fps = gui.add_slider("Frames/s", min=1, max=30, step=1, initial_value=5,
                                  visible=self.data is not None and n > 1)

        @self.slider.on_update
        def _(_event) -> None:
            if not self._syncing:
                self.show_frame(int(self.slider.value))

        @self.play.on_click
        def _(_event) -> None:
            self.set_playing(not self._playing.is_set())

        if self.compare is not None:
            self.overlay = gui.add_checkbox("What-if overlay (proposed arm)", initial_value=self._overlay0 is not None)
            self.overlay_mode = gui.add_dropdown("What-if display", self.OVERLAY_MODES,
                                                 initial_value=self._overlay0 or "side by side")

            @self.overlay.on_update
            def _(_event) -> None:
                self._refresh()

            @self.overlay_mode.on_update
            def _(_event) -> None:
                self._refresh()
        else:
            self.overlay = self.overlay_mode = None
        with gui.add_folder("Legend"):
            self.legend = gui.add_html(legend_html())
            self.legend_note = gui.add_markdown("")
        with gui.add_folder("Zone"):
            self.zone_pick = gui.add_dropdown("Zone", ("(click a zone)", *self.zone_ids),
                                              initial_value="(click a zone)")
            self.readout = gui.add_markdown("Click a zone in the 3D view.")
            import viser.uplot as up

            t0 = np.array([0.0, 1.0])
            self.plots = {}
            for q, label in _PLOTS:
                self.plots[q] = gui.add_uplot(
                    data=(t0, np.array([np.nan, np.nan])),
                    series=(up.Series(label="time"), up.Series(label=label, stroke="#1565c0", width=1.5)),
                    title=f"{label} [{self._unit(q)}]", scales={"x": up.Scale(time=True)},
                    aspect=2.5, visible=False)

        @self.zone_pick.on_update
        def _(_event) -> None:
            v = self.zone_pick.value
            if v in self.zone_ids and v != self.selected:
                self.select_zone(v)

        def on_click(event) -> None:
            zone = self.scene.zone_at_ray(event.ray_origin, event.ray_direction)
            if zone is not None:
                self.select_zone(zone)

        self.scene.zones.on_click(on_click)
        self.scene.floors.on_click(on_click)

    def _unit(self, q: str) -> str:
        units = self.data.units if self.data is not None else DEFAULT_UNITS
        return units.get(q, DEFAULT_UNITS.get(q, ""))

    # ------------------------------------------------------------------ drawing
    def show_frame(self, i: int) -> None:
        """Draw frame ``i`` of the frames (clamped to the range); the slider follows."""
        if self.data is None:
            raise RuntimeError("show_frame: this view has no frames (a live view)")
        with self._lock:
            i = int(np.clip(i, 0, self.data.frames.n - 1))
            self.index = i
            if int(self.slider.value) != i:  # its callback then finds the frame drawn
                self._syncing = True
                try:
                    self.slider.value = i
                finally:
                    self._syncing = False
            snap = self.data.snapshot(i)
            self._draw(snap)
            self.clock.content = f"{_fmt_time(snap.t_ns)} (frame {i + 1} of {self.data.frames.n})"

    def _refresh(self) -> None:
        if self.data is not None:
            self.show_frame(self.index)
        elif self.current is not None:
            self._draw(self.current)

    def _draw(self, snap: Snapshot) -> None:
        self.current = snap
        cmp = None
        on = self.compare is not None and bool(self.overlay.value)
        mode = self.overlay_mode.value if on else None
        if on:
            cmp = self.compare.snapshot(self.compare.frames.at(snap.t_ns))
        if mode == "difference":
            self.scene.update(snap, color_vpd=cmp.values.get("vpd"), color_target=snap.values.get("vpd"))
            self.legend_note.content = ("What-if difference: zone colour = proposed − current VPD "
                                        "(red: proposed drier).")
        else:
            self.scene.update(snap)
            self.legend_note.content = ("What-if side by side: the proposed arm is the copy east of "
                                        "the facility." if on else "")
        if mode == "side by side":
            if self.whatif is None:
                lo, hi = self.scene.extent_m
                self.whatif = FacilityScene(self.server, self.facility, root="/whatif",
                                            offset_m=(float(hi[0] - lo[0]) + 8.0, 0.0, 0.0))
                self.whatif.zones.on_click(lambda e: self._click_whatif(e))
            self.whatif.frame.visible = True
            self.whatif.update(cmp)
        elif self.whatif is not None:
            self.whatif.frame.visible = False
        self.updates += 1
        if self.selected is not None:
            self._readout()

    def _click_whatif(self, event) -> None:
        zone = self.whatif.zone_at_ray(event.ray_origin, event.ray_direction) if self.whatif else None
        if zone is not None:
            self.select_zone(zone)

    def apply_live(self, snap: Snapshot) -> None:
        """Draw a live zone state (:mod:`viewer.live`); keeps a history for the zone charts."""
        with self._lock:
            self._live_t.append(snap.t_ns)
            self._live_v.append({q: np.array(a, copy=True) for q, a in snap.values.items()})
            self._draw(snap)
            self.clock.content = f"live: {_fmt_time(snap.t_ns)}"
            now = time.monotonic()
            if self.selected is not None and now - self._last_plot > 2.0:
                self._last_plot = now
                self._plot()

    # ------------------------------------------------------------------ zone panel
    def select_zone(self, zone_id: str) -> None:
        """Show ``zone_id``'s readouts and charts."""
        if zone_id not in self.zone_ids:
            raise ValueError(f"zone: expected one of {self.zone_ids}, found {zone_id!r}")
        with self._lock:
            self.selected = zone_id
            if self.zone_pick.value != zone_id:
                self.zone_pick.value = zone_id
            self._readout()
            self._plot()

    def readout_values(self) -> dict[str, float]:
        """The selected zone's current values per quantity (NaN: no data)."""
        if self.selected is None or self.current is None:
            return {}
        j = self.zone_ids.index(self.selected)
        out = {q: float(self.current.values[q][j]) for q, _ in _READOUTS if q in self.current.values}
        out["vpd_target"] = float(self.current.vpd_target_kpa[j])
        return out

    def _readout(self) -> None:
        vals = self.readout_values()
        lines = [f"**Zone {self.selected}**"]
        if self.current is None:
            lines.append("no data yet")
        for q, label in _READOUTS:
            if q in vals:
                v = vals[q]
                s = "n/a" if not np.isfinite(v) else f"{v:.2f}" if abs(v) < 100 else f"{v:.0f}"
                extra = ""
                if q == "vpd" and np.isfinite(vals.get("vpd_target", np.nan)):
                    extra = f" (target {vals['vpd_target']:.2f} {self._unit('vpd')})"
                lines.append(f"- {label}: {s} {self._unit(q)}{extra}")
        self.readout.content = "\n".join(lines)

    def zone_series(self, zone_id: str) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]]]:
        """Times [s since the epoch] and values per plotted quantity of ``zone_id``."""
        j = self.zone_ids.index(zone_id)
        if self.data is not None:
            t = self.data.t_ns / 1e9
            return t, {q: self.data.values[q][:, j] for q, _ in _PLOTS if q in self.data.values}
        t = np.array(self._live_t, dtype=np.float64) / 1e9
        hist = list(self._live_v)
        return t, {q: np.array([h.get(q, np.full(len(self.zone_ids), np.nan))[j] for h in hist])
                   for q, _ in _PLOTS}

    def _plot(self) -> None:
        t, series = self.zone_series(self.selected)
        for q, h in self.plots.items():
            y = series.get(q)
            if y is None or len(t) < 2 or not np.isfinite(y).any():
                h.visible = False
                continue
            h.data = (t.astype(np.float64), np.asarray(y, dtype=np.float64))
            h.visible = True

    # ------------------------------------------------------------------ play
    def set_playing(self, playing: bool) -> None:
        """Start or pause advancing the time slider."""
        if playing:
            self._playing.set()
            self.play.label = "Pause"
        else:
            self._playing.clear()
            self.play.label = "Play"

    def _play_loop(self) -> None:
        while not self._stop.is_set():
            if self._playing.wait(timeout=0.2) and self.data is not None and not self._stop.is_set():
                nxt = (self.index + 1) % self.data.frames.n
                self.slider.value = nxt
                time.sleep(1.0 / max(1, int(self.fps.value)))

    def stop(self) -> None:
        """Stop the player and the server."""
        self._stop.set()
        self._playing.clear()
        self._player.join(timeout=2.0)
        with quiet_stdout():
            self.server.stop()

    def block(self) -> None:
        """Serve until interrupted (Ctrl-C)."""
        try:
            while not self._stop.wait(1.0):
                pass
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()
