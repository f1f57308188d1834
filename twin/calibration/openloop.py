"""Open-loop replay of a record whose actuator positions and outdoor conditions were recorded.

A greenhouse climate computer's export (imported by the legacy CSV importer, its actuator and
outdoor columns kept as *records*) holds what the closed-loop replay of
:mod:`twin.calibration.replay` has to reconstruct: vent opening, screen position, lamps, the
heating pipe temperature, outdoor temperature and global radiation. :class:`OpenLoopReplay`
feeds them to the zone physics as they were recorded (no controller), many parameter variants
in one kernel call per hour (:meth:`twin.physics.ZoneModel.advance`, the kernel's public run
interface).

Inputs, per 1-minute control period (the kernel's 10 s steps hold them):

===============  =====================================================================
action           from
===============  =====================================================================
``vent_open``    record ``vent_open`` [0..1]
``screen_pos``   record ``screen_pos`` [0..1] (both screens of a zone move together)
``light_frac``   record ``light_frac`` [0..1]
``heat_frac``    record ``pipe_t_c``: the kernel's pipe-rail delivery law (the conductance
                 ``heat_cap_w / heat_supply_rise_k`` of :func:`twin.physics.facility.params_from_facility`,
                 from the spec's boiler capacity and ``max_water_c``: EN 442 rating at 20 °C room),
                 ``q = g (T_pipe - T_air)``, i.e. ``heat_frac = (T_pipe - T_air,rec) / rise``
                 clipped to 0..1, with the *recorded* air temperature (open loop)
``co2_frac``     record ``co2_frac`` [0..1]
===============  =====================================================================

Outdoor: ``outdoor_t_c`` and ``solar_w_m2`` (global horizontal; the kernel applies the glazing
transmissivity, ``params_from_facility(solar_input="horizontal")``) from the record, linearly
interpolated onto the 10 s steps, gaps bridged by interpolation and, where the record never has
them, by the fallback weather; outdoor RH and wind from the record where present, else the
fallback weather (the facility's climate-normals station). Vent and screen positions (they travel
for minutes) and the pipe temperature (a water circuit responds smoothly) are interpolated
linearly between samples; switched channels (lamps, CO2 valve) are held (zero-order hold, as the
controller held them) until the next sample; a gap bridges linearly / holds the last value.

A **missing actuator channel** whose equipment the zone has (vents, screens, lamps, heating,
CO2 dosing, or any HVAC/fan the export cannot show) is replayed as off/closed; :meth:`missing`
lists it with the parameters that act only through it (:func:`acts_through`: :data:`ACTS_THROUGH`,
in a zone with a cover node :data:`COVER_ACTS_THROUGH` for the screen), which the fit then
holds at the spec value and reports as not identified, naming the channel. CO2 dosing is never
in the usual exports: a zone with CO2 equipment and no ``co2_frac`` record has its CO2 residuals
dropped (:data:`DROPS_CHANNEL`), since an unknown source would be absorbed by infiltration.
Irrigation is not recorded either: the substrate is held at field capacity (a greenhouse crop
on drip irrigation is watered several times a day), so transpiration is not limited by it.

Not modelled: the spatial solar distribution of the MuJoCo scene (the replay uses the spec's
uniform glazing transmissivity) and the vents' and screens' travel (the record is their position).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np
from numpy.typing import NDArray

from twin.errors import SpecError
from twin.physics import OUTPUT_NAMES, PARAM_NAMES, ZoneModel, ZoneParams, initial_state
from twin.physics.layout import ACTION_NAMES, STATE_NAMES
from twin.weather.series import WeatherSeries

__all__ = ["ACTS_THROUGH", "COVER_ACTS_THROUGH", "DROPS_CHANNEL", "OpenLoopReplay", "RecordedInputs", "SITE_CHANNELS",
           "ZONE_CHANNELS", "acts_through", "has_cover"]

MINUTE_S = 60.0
DT_S = 10.0
STEPS = int(MINUTE_S / DT_S)
#: Recorded per-zone channels and their plausible ranges (values outside are gaps).
ZONE_CHANNELS: dict[str, tuple[float, float]] = {"vent_open": (0.0, 1.0), "screen_pos": (0.0, 1.0),
                                                 "light_frac": (0.0, 1.0), "pipe_t_c": (-10.0, 110.0),
                                                 "co2_frac": (0.0, 1.0)}
#: Recorded site channels and their plausible ranges.
SITE_CHANNELS: dict[str, tuple[float, float]] = {"outdoor_t_c": (-60.0, 60.0), "outdoor_rh_pct": (0.0, 100.0),
                                                 "solar_w_m2": (0.0, 1500.0), "wind_m_s": (0.0, 60.0)}
#: Recorded channel -> (kernel action, the zone parameter that says the zone has the equipment,
#: the parameters acting only through that actuator).
ACTS_THROUGH: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "vent_open": ("vent_open", "vent_area_m2", ("vent_area_m2", "vent_cd", "vent_cw", "vent_height_m")),
    "screen_pos": ("screen_pos", "screen_ua_reduction", ("screen_solar_transmissivity", "screen_ua_reduction")),
    "light_frac": ("light_frac", "light_power_w", ("light_power_w", "light_efficacy_umol_j")),
    "pipe_t_c": ("heat_frac", "heat_cap_w", ("heat_cap_w", "heat_eta", "heat_supply_rise_k")),
    "co2_frac": ("co2_frac", "co2_cap_kg_s", ("co2_cap_kg_s",)),
    # actuators no greenhouse export records: off when the zone has the equipment
    "cool_frac": ("cool_frac", "cool_cap_w", ("cool_cap_w", "cool_eta", "cool_cop_rated", "cool_shr")),
    "dehum_frac": ("dehum_frac", "dh_cap_kg_s", ("dh_cap_kg_s", "dh_power_w")),
    "humid_frac": ("humid_frac", "hum_cap_kg_s", ("hum_cap_kg_s",)),
    "fan_frac": ("fan_frac", "fan_flow_m3_s", ("fan_flow_m3_s", "fan_power_w")),
}
#: In a zone with a cover node (``cover_area_m2 > 0``: the glazing is a thermal node of its own,
#: docs/physics.md) a closed screen acts through its air passage in series with the cover
#: (``screen_air_exchange``, Katzin 2020) rather than by removing envelope UA, and the zone has a
#: screen when ``screen_under_cover`` is 1 (``screen_ua_reduction`` then covers only an opaque
#: roof, 0 for an all-glass house): these entries replace those of :data:`ACTS_THROUGH`.
COVER_ACTS_THROUGH: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "screen_pos": ("screen_pos", "screen_under_cover",
                   ("screen_solar_transmissivity", "screen_air_exchange", "screen_ua_reduction")),
}


def has_cover(params, zone: int) -> bool:
    """Whether zone ``zone`` (index) of ``params`` (:class:`~twin.physics.ZoneParams`) has a cover node."""
    return float(np.asarray(params.cover_area_m2)[zone]) > 0.0


def acts_through(params, zone: int) -> dict[str, tuple[str, str, tuple[str, ...]]]:
    """:data:`ACTS_THROUGH` for zone ``zone`` of ``params``: with :data:`COVER_ACTS_THROUGH`'s
    entries in a zone with a cover node."""
    if not has_cover(params, zone):
        return dict(ACTS_THROUGH)
    return {**ACTS_THROUGH, **COVER_ACTS_THROUGH}


#: Missing recorded channel -> fitted channel whose residuals are dropped in that zone.
DROPS_CHANNEL: dict[str, str] = {"co2_frac": "co2_ppm", "humid_frac": "rh_pct", "dehum_frac": "rh_pct"}
#: Channels interpolated linearly between samples (the others are held).
_SMOOTH = ("vent_open", "screen_pos", "pipe_t_c")
_A = {n: i for i, n in enumerate(ACTION_NAMES)}
_O = {n: i for i, n in enumerate(OUTPUT_NAMES)}
_S_WAT = STATE_NAMES.index("sub_water_m3")


@dataclass
class RecordedInputs:
    """Recorded actuator positions per zone and outdoor conditions of the site.

    Attributes
    ----------
    t_s : ndarray (k,)
        Sample times [s since the Unix epoch], increasing (the export's interval, gaps allowed).
    site : dict of channel -> ndarray (k,)
        :data:`SITE_CHANNELS`, NaN gaps.
    zones : dict of zone id -> dict of channel -> ndarray (k,)
        :data:`ZONE_CHANNELS`, NaN gaps; a channel not in a zone's dict was not recorded.
    source : str
        Where they came from (reported).
    """

    t_s: NDArray[np.float64]
    site: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    zones: dict[str, dict[str, NDArray[np.float64]]] = field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        t = np.asarray(self.t_s, dtype=np.float64)
        if t.ndim != 1 or t.size < 2 or not np.all(np.diff(t) > 0):
            raise SpecError(f"inputs.t_s: expected at least 2 increasing sample times, found {t.size}")
        self.t_s = t

        def clean(name: str, a, rng) -> NDArray[np.float64]:
            x = np.array(a, dtype=np.float64)
            if x.shape != t.shape:
                raise SpecError(f"inputs {name}: expected shape {t.shape}, found {x.shape}")
            with np.errstate(invalid="ignore"):
                x[(x < rng[0]) | (x > rng[1])] = np.nan
            return x

        for k in list(self.site):
            if k not in SITE_CHANNELS:
                raise SpecError(f"inputs.site: unknown channel {k!r}; expected one of {sorted(SITE_CHANNELS)}")
            self.site[k] = clean(f"site/{k}", self.site[k], SITE_CHANNELS[k])
        for z, d in self.zones.items():
            for k in list(d):
                if k not in ZONE_CHANNELS:
                    raise SpecError(f"inputs.zones[{z!r}]: unknown channel {k!r}; expected one of "
                                    f"{sorted(ZONE_CHANNELS)}")
                d[k] = clean(f"{z}/{k}", d[k], ZONE_CHANNELS[k])

    def recorded(self, zone_id: str, channel: str) -> bool:
        """Whether the zone's channel has any value."""
        x = self.zones.get(zone_id, {}).get(channel)
        return x is not None and bool(np.isfinite(x).any())

    @classmethod
    def from_json(cls, doc: Mapping, *, source: str = "") -> "RecordedInputs":
        """From the legacy importer's ``legacy-records.json`` document (null = gap)."""
        def arr(v) -> NDArray[np.float64]:
            return np.array([np.nan if x is None else float(x) for x in v], dtype=np.float64)

        t = np.asarray(doc["t_ns"], dtype=np.int64) / 1e9
        return cls(t, {k: arr(v) for k, v in doc.get("site", {}).items()},
                   {z: {k: arr(v) for k, v in d.items()} for z, d in doc.get("zones", {}).items()}, source)


def _hold(t_rec: NDArray, x: NDArray, t: NDArray) -> NDArray:
    """Zero-order hold of the last finite sample at or before each ``t`` (NaN before the first)."""
    ok = np.isfinite(x)
    if not ok.any():
        return np.full(t.shape, np.nan)
    tr, xr = t_rec[ok], x[ok]
    i = np.searchsorted(tr, t, side="right") - 1
    out = xr[np.clip(i, 0, None)]
    return np.where(i >= 0, out, xr[0])  # before the first sample: the first sample


def _interp(t_rec: NDArray, x: NDArray, t: NDArray) -> NDArray:
    ok = np.isfinite(x)
    if not ok.any():
        return np.full(t.shape, np.nan)
    return np.interp(t, t_rec[ok], x[ok])


class OpenLoopReplay:
    """``n_control`` minutes from ``start_s`` of ``facility`` driven by ``inputs`` (module docstring).

    ``weather`` is the fallback for outdoor channels the record lacks; ``initial`` as in
    :class:`twin.calibration.replay.ClosedLoopReplay` (air T/RH/CO2, mass temperature per zone)."""

    def __init__(self, facility, *, inputs: RecordedInputs, weather: WeatherSeries | None, start_s: float,
                 n_control: int, initial: Mapping[str, NDArray[np.float64]],
                 air_t_record: NDArray[np.float64] | None = None) -> None:
        from twin.physics.facility import params_from_facility

        if int(n_control) < 2:
            raise SpecError(f"n_control: expected at least 2 minutes, found {n_control}")
        self.facility = facility
        self.n_control = n = int(n_control)
        fp = params_from_facility(facility, solar_input="horizontal")
        self.base = fp.params
        self.adjacency = fp.adjacency
        self.zone_ids = list(fp.zone_ids)
        nz = self.n_zones = len(self.zone_ids)
        self.initial = {k: np.asarray(v, dtype=float) for k, v in initial.items()}
        t_min = float(start_s) + MINUTE_S * np.arange(n)
        t_step = float(start_s) + DT_S * np.arange(n * STEPS)  # step j covers [t, t + 10 s)
        self.notes: list[str] = []
        # outdoor conditions
        ns = n * STEPS
        w = {}
        fallback = {"outdoor_t_c": "t_air_c", "outdoor_rh_pct": "rh_pct", "wind_m_s": "wind_m_s",
                    "solar_w_m2": "ghi_w_m2"}
        for ch, wname in fallback.items():
            rec = inputs.site.get(ch)
            x = _interp(inputs.t_s, rec, t_step) if rec is not None else np.full(ns, np.nan)
            if np.isfinite(x).all():
                self.notes.append(f"{ch}: recorded")
            else:
                if weather is None:
                    raise SpecError(f"inputs: outdoor {ch!r} is not recorded and no fallback weather was given")
                wv = np.interp(t_step, weather.time_s, np.asarray(getattr(weather, wname), dtype=float))
                self.notes.append(f"{ch}: {'fallback weather (not recorded)' if not np.isfinite(x).any() else 'recorded, gaps from the fallback weather'}")
                x = np.where(np.isfinite(x), x, wv)
            w[ch] = x
        self.t_out = np.ascontiguousarray(w["outdoor_t_c"])
        self.rh_out = np.ascontiguousarray(np.clip(w["outdoor_rh_pct"], 1.0, 100.0))
        self.wind = np.ascontiguousarray(np.clip(w["wind_m_s"], 0.0, 40.0))
        sol = np.clip(w["solar_w_m2"], 0.0, 1500.0)
        has_glazing = np.asarray(self.base.glazing_solar_frac, dtype=float) > 0
        self.solar = np.ascontiguousarray(np.where(has_glazing[None, :], sol[:, None], 0.0))
        # actions per minute (n, nz, 10)
        acts = np.zeros((n, nz, len(ACTION_NAMES)))
        self._missing: list[tuple[str, str, str, tuple[str, ...]]] = []  # (zone, channel, equipment param, params)
        self.held_minutes: dict[str, int] = {}
        b = self.base
        if air_t_record is None:
            air_t_record = np.full((n, nz), np.nan)
        for zi, z in enumerate(self.zone_ids):
            rec = inputs.zones.get(z, {})
            for ch, (action, equip, params) in acts_through(b, zi).items():
                has_equip = float(np.asarray(getattr(b, equip))[zi]) > 0
                x = rec.get(ch)
                if x is None or not np.isfinite(x).any():
                    if has_equip:
                        self._missing.append((z, ch, equip, params))
                    continue
                # vents and screens travel and the pipe water responds smoothly: interpolated;
                # switched channels (lamps, CO2 valve) are held as the controller held them
                v = _interp(inputs.t_s, x, t_min) if ch in _SMOOTH else _hold(inputs.t_s, x, t_min)
                gap = ~np.isfinite(np.interp(t_min, inputs.t_s, x))  # minutes between samples around a NaN
                self.held_minutes[f"{z}/{ch}"] = int(gap.sum())
                if ch == "pipe_t_c":
                    rise = float(np.asarray(b.heat_supply_rise_k)[zi])
                    ta = air_t_record[:, zi]
                    ta = _hold(t_min, ta, t_min) if np.isfinite(ta).any() else np.full(n, np.nan)
                    ta = np.where(np.isfinite(ta), ta, self.initial["air_t_c"][zi])
                    v = np.clip((v - ta) / rise, 0.0, 1.0)
                acts[:, zi, _A[action]] = np.clip(v, 0.0, 1.0)
        self.actions = acts

    def missing(self) -> list[tuple[str, str, str, tuple[str, ...]]]:
        """(zone id, recorded channel, equipment parameter, parameters acting only through it) of
        every actuator the zone has and the record lacks (replayed off / closed)."""
        return list(self._missing)

    def params_for(self, values: Mapping[str, NDArray[np.float64]]) -> ZoneParams:
        """The spec's parameters with ``values[name]`` of shape (n_variants, n_zones) replacing them."""
        d = self.base.as_dict()
        nv = None
        for name, v in values.items():
            if name not in PARAM_NAMES:
                raise SpecError(f"parameter {name!r}: not a zone parameter (twin.physics.PARAM_NAMES)")
            a = np.asarray(v, dtype=float)
            if a.ndim != 2 or a.shape[1] != self.n_zones or (nv is not None and a.shape[0] != nv):
                raise SpecError(f"parameter {name!r}: expected shape (n_variants, {self.n_zones}), found {a.shape}")
            nv = a.shape[0]
        p = ZoneParams(self.n_zones, **{k: v for k, v in d.items() if np.ndim(v) == 1})
        for name, v in values.items():
            p.set(name, np.asarray(v, dtype=float))
        p.validate()
        return p

    def run(self, values: Mapping[str, NDArray[np.float64]], *, sample_period_s: float = 60.0,
            progress: Callable[[int, int], None] | None = None, chunk_min: int = 60) -> dict[str, NDArray[np.float64]]:
        """Replay every variant; returns per minute ``t_i`` arrays (n_variants, n_control, n_zones)
        of ``air_t_c``, ``rh_pct``, ``co2_ppm`` (the state at ``t_i``: an export holds the sample
        taken at its time stamp) and ``power_w`` (electric power of the minute's steps)."""
        from twin.physics.zone import ZoneWeather

        params = self.params_for(values)
        nv, nz, n = params.n_variants, self.n_zones, self.n_control
        ini = self.initial
        st = initial_state(params, t_air_c=ini["air_t_c"], rh_pct=ini["rh_pct"], co2_ppm=ini["co2_ppm"],
                           t_mass_c=ini["t_mass_c"], vwc_m3_m3=None)
        model = ZoneModel(params, adjacency=self.adjacency, dt_s=DT_S, state=st)
        fc = np.asarray(params.theta_fc, dtype=float) * np.asarray(params.sub_volume_m3, dtype=float)
        fc = np.broadcast_to(fc, (nv, nz)) if np.ndim(fc) else fc
        res = {k: np.empty((nv, n, nz)) for k in ("air_t_c", "rh_pct", "co2_ppm", "power_w")}
        cols = {"air_t_c": _O["t_air_c"], "rh_pct": _O["rh_pct"], "co2_ppm": _O["co2_ppm"]}
        from .replay import electric_energy_kwh

        heat_el = np.asarray(self.base.heat_kind) != 1.0
        e_prev = np.zeros((nv, nz))
        prev = None
        for k0 in range(0, n, chunk_min):
            k1 = min(k0 + chunk_min, n)
            m = k1 - k0
            s0, s1 = k0 * STEPS, k1 * STEPS
            model.state[..., _S_WAT] = fc  # irrigation not recorded: substrate at field capacity
            a = np.ascontiguousarray(self.actions[k0:k1, None])  # (m, 1, nz, 10): same for every variant
            wz = ZoneWeather(self.t_out[s0:s1], self.rh_out[s0:s1], self.wind[s0:s1], self.solar[s0:s1])
            out, _ = model.advance(a, wz, n_steps=m * STEPS, hold_steps=STEPS, record_every=1)
            ends = out[:, STEPS - 1::STEPS]  # state at the end of each minute (nv, m, nz, n_out)
            for key, c in cols.items():
                first = np.broadcast_to(ini[key], (nv, nz))[:, None] if prev is None \
                    else prev[key][:, None]
                res[key][:, k0:k1] = np.concatenate([first, ends[:, :-1, :, c]], axis=1)
            prev = {key: ends[:, -1, :, c] for key, c in cols.items()}
            e = electric_energy_kwh(out, heat_el[None, None])  # cumulative kWh (nv, steps, nz)
            e_end = e[:, STEPS - 1::STEPS]
            de = np.diff(np.concatenate([e_prev[:, None], e_end], axis=1), axis=1)
            res["power_w"][:, k0:k1] = de * 3.6e6 / MINUTE_S
            e_prev = e_end[:, -1]
            if progress is not None:
                progress(k1, n)
        return res
