"""A facility twin as a Gymnasium environment.

:class:`FacilityEnv` couples the pieces of the twin for one facility:

- the zone physics (:class:`twin.physics.ZoneModel`, numba kernel, ``dt_s`` step),
- the weather (a :class:`twin.weather.WeatherSeries`, by default generated from the climate
  normals of the facility's ``weather_station``) and its forecast view,
- for facilities with greenhouse zones, the MuJoCo scene: roof vents and screens move with their
  real travel times (:class:`twin.scene.mechanisms.Mechanisms`) and their *positions*, not the
  commands, drive the physics; transmitted solar per zone is ray-cast from the sun position
  (:class:`twin.scene.light.LightModel`) every ``light_period_s``,
- disturbances (door-open, equipment trip) injected at known times, for recovery-time studies.

:class:`FacilityEnv` is a :class:`gymnasium.Env`: ``reset(*, seed, options) -> (obs, info)`` and
``step(action) -> (obs, reward, terminated, truncated, info)``. Actions are an array of shape
``(n_zones, 10)`` of fractions in [0, 1] in the order of :data:`twin.physics.ACTION_NAMES`
(``action_space``: a :class:`gymnasium.spaces.Box`). Observations are a dict of numpy arrays
(per zone) and Python scalars (site-wide); ``observation_space`` is the matching
:class:`gymnasium.spaces.Dict` (:func:`observation_space`: a :class:`~gymnasium.spaces.Box` per
quantity, :class:`~gymnasium.spaces.Discrete` for ``weekday`` and ``month``). The reward is the
paper's eq. 14 multi-objective reward (VPD tracking, energy cost, switching, constraint violation).
The environment's randomness (generated weather, forecast errors) follows its ``seed``;
``reset(seed=...)`` also seeds :attr:`gymnasium.Env.np_random`. A test runs
:func:`gymnasium.utils.env_checker.check_env` on it; :func:`twin.sim.check.check_twin` checks
the physics.
"""

from __future__ import annotations

import copy
import math
from collections import OrderedDict
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Literal
from zoneinfo import ZoneInfo

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from twin import psychro
from twin.errors import SimulationError, SpecError
from twin.physics import ACTION_NAMES, OUTPUT_NAMES, PARAM_NAMES, ZoneModel, ZoneWeather, initial_state
from twin.physics.facility import params_from_facility
from twin.weather.series import WeatherSeries, to_epoch_s
from twin.weather.solar import diffuse_split, sun_position

__all__ = ["Disturbance", "FacilityEnv", "RewardWeights", "N_ACTIONS", "observation_space"]

N_ACTIONS = len(ACTION_NAMES)
_A = {n: i for i, n in enumerate(ACTION_NAMES)}
_O = {n: i for i, n in enumerate(OUTPUT_NAMES)}
_P = {n: i for i, n in enumerate(PARAM_NAMES)}
_ENERGY = ("e_heating_kwh", "e_cooling_kwh", "e_dehum_kwh", "e_humidifier_kwh", "e_lights_kwh",
           "e_fans_kwh", "e_pump_kwh")
_ENERGY_WATER_IDX = np.array([_O[n] for n in (*_ENERGY, "water_use_l")])
_OBS = ("t_air_c", "rh_pct", "co2_ppm", "t_leaf_c", "vpd_air_kpa", "vpd_leaf_kpa", "vwc_m3_m3", "ec_ds_m",
        "ppfd_umol_m2_s")
_OBS_IDX = np.array([_O[n] for n in _OBS])
_SUM, _MAX = np.add.reduce, np.maximum.reduce

#: Bounds of the per-zone observations, in their units: the physical domain where one exists
#: (fractions, non-negative quantities), the validity range of the psychrometrics for
#: temperatures (:data:`twin.psychro.T_MIN_C` .. :data:`~twin.psychro.T_MAX_C`), |VPD| below the
#: saturation pressure at its upper end (19.9 kPa at 60 °C), RH up to 150 % (the lumped air node
#: can briefly hold more vapour than saturation), and ceilings far above any grow room otherwise.
ZONE_OBS_BOUNDS: dict[str, tuple[float, float]] = {
    "t_air_c": (psychro.T_MIN_C, psychro.T_MAX_C), "rh_pct": (0.0, 150.0), "co2_ppm": (0.0, 100_000.0),
    "t_leaf_c": (psychro.T_MIN_C, psychro.T_MAX_C), "vpd_air_kpa": (-20.0, 20.0),
    "vpd_leaf_kpa": (-20.0, 20.0), "vwc_m3_m3": (0.0, 1.0), "ec_ds_m": (0.0, 100.0),
    "ppfd_umol_m2_s": (0.0, 5000.0),
}
#: Bounds of the site-wide scalar observations: epoch seconds, local hour, outdoor conditions
#: (air temperature beyond the recorded extremes, RH, GHI below the solar constant), the
#: tariff's price [USD/kWh] and the time since the episode start [s].
SITE_OBS_BOUNDS: dict[str, tuple[float, float]] = {
    "time_s": (0.0, 1.0e11), "local_hour": (0.0, 24.0), "t_out_c": (-100.0, 100.0),
    "rh_out_pct": (0.0, 100.0), "ghi_w_m2": (0.0, 1400.0), "price_usd_kwh": (-1000.0, 1000.0),
    "elapsed_s": (0.0, 1.0e11),
}


def observation_space(n_zones: int) -> spaces.Dict:
    """The observation space of a facility of ``n_zones`` zones (keys in observation order)."""
    box = {k: spaces.Box(lo, hi, shape=(n_zones,), dtype=np.float64) for k, (lo, hi) in ZONE_OBS_BOUNDS.items()}
    site = {k: spaces.Box(lo, hi, shape=(), dtype=np.float64) for k, (lo, hi) in SITE_OBS_BOUNDS.items()}
    return spaces.Dict(OrderedDict({  # an OrderedDict keeps the observation order (a dict is sorted)
        **{k: box[k] for k in _OBS},
        "time_s": site["time_s"], "local_hour": site["local_hour"], "weekday": spaces.Discrete(2),
        "month": spaces.Discrete(12, start=1), "t_out_c": site["t_out_c"], "rh_out_pct": site["rh_out_pct"],
        "ghi_w_m2": site["ghi_w_m2"], "price_usd_kwh": site["price_usd_kwh"], "elapsed_s": site["elapsed_s"],
    }))


@dataclass(frozen=True)
class Disturbance:
    """A disturbance injected into one zone for a time window.

    Attributes
    ----------
    kind : {"door_open", "equipment_trip"}
        ``door_open`` adds ``magnitude`` air changes per hour of outdoor air [1/h] (a loading-dock
        door open is 5-20 ACH for a room of a few hundred m³; ASHRAE Fundamentals 2021 ch. 16);
        ``equipment_trip`` removes the fraction ``magnitude`` [-] of the ``channel`` equipment's
        output (1 = the unit trips off).
    zone : str
        Zone id.
    start_s : float
        Start, seconds after the environment's start [s].
    duration_s : float
        Length [s].
    magnitude : float
        See ``kind``.
    channel : str
        Action channel an equipment trip affects (default the cooling coil).
    """

    kind: Literal["door_open", "equipment_trip"]
    zone: str
    start_s: float
    duration_s: float
    magnitude: float = 10.0
    channel: str = "cool_frac"

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.duration_s


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the paper's eq. 14 reward (one control step).

    ``w1`` on squared VPD error summed over zones [1/kPa²], ``w2`` on energy cost [1/USD], ``w3`` on
    actuator switching (sum of |Δaction| over zones and channels) [-], ``w4`` on squared bound
    violations of T [1/K²], RH [1/%²] and CO2 [1/(100 ppm)²]. Defaults weigh 0.1 kPa of VPD error
    in one zone like 1 cent of energy (a design choice, documented in docs/sim.md).
    """

    w1: float = 1.0
    w2: float = 1.0
    w3: float = 0.001
    w4: float = 0.1


class _Recorder:
    """The episode's samples, written in place into buffers sized for the whole episode (memory
    is only committed as it is written, one contiguous block per control period);
    :meth:`FacilityEnv.results` turns the outputs into columns in one transposing copy."""

    def __init__(self, *, n_control: int, samples_per_control: int, n_zones: int) -> None:
        n = n_control * samples_per_control
        self.time_s = np.empty(n)
        self.outputs = np.empty((n, n_zones, len(OUTPUT_NAMES)))
        self.actions = np.empty((n_control, n_zones, N_ACTIONS))
        self.n = 0  # samples written
        self.k = 0  # control periods written

    def add(self, time_s: NDArray, out: NDArray, action: NDArray) -> None:
        m = out.shape[0]
        self.time_s[self.n:self.n + m] = time_s
        self.outputs[self.n:self.n + m] = out
        self.actions[self.k] = action
        self.n += m
        self.k += 1


class FacilityEnv(gym.Env):
    """The twin of one facility, stepped one control period at a time.

    Parameters
    ----------
    facility : twin.spec.Facility
        A validated facility specification.
    start_utc : datetime, str or float
        Start of the run (naive datetimes are UTC).
    days : float
        Length of the episode [day]; ``truncated`` turns true at its end.
    seed : int
        Seed of the generated weather and forecast errors; the run is deterministic for a seed.
    dt_s : float
        Physics step [s] (10 s, ``twin.physics.zone.DEFAULT_DT_S``).
    control_period_s : float
        Time one :meth:`step` advances [s]; a multiple of ``dt_s``.
    record_every_s : float, optional
        Sample spacing of :meth:`results` [s] (default ``control_period_s``); divides it.
    weather : WeatherSeries, optional
        Outdoor weather covering the episode (e.g. :func:`twin.weather.files.load_weather`; its
        ``co2_ppm``, where given, sets the zones' outdoor CO2 each control period); default
        generated from the facility's climate normals station with ``seed``.
    disturbances : sequence of Disturbance
    light_period_s : float
        How often transmitted solar is ray-cast for greenhouse zones [s].
    scene : bool, optional
        Build the MuJoCo scene (vents, screens, ray-cast light). Default: when the facility has
        greenhouse zones (indoor rooms see no sun and have no mechanisms).
    initial : dict, optional
        Initial air state: ``t_air_c``, ``rh_pct``, ``co2_ppm`` (default 22 °C, 60 %, 420 ppm).
    param_overrides : mapping, optional
        Zone parameters (names of :data:`twin.physics.PARAM_NAMES`, scalar or per zone, SI units
        of :data:`twin.physics.PARAM_SPECS`) replacing the spec's values in the physics: a
        building that differs from its spec (truth-known calibration tests), or a calibrated twin.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        facility,
        *,
        start_utc: datetime | str | float,
        days: float,
        seed: int = 0,
        dt_s: float = 10.0,
        control_period_s: float = 60.0,
        record_every_s: float | None = None,
        weather: WeatherSeries | None = None,
        disturbances: tuple[Disturbance, ...] | list[Disturbance] = (),
        light_period_s: float = 900.0,
        scene: bool | None = None,
        initial: dict | None = None,
        reward_weights: RewardWeights = RewardWeights(),
        param_overrides: dict | None = None,
    ) -> None:
        if days <= 0:
            raise SpecError(f"days: expected > 0, found {days}")
        ratio = control_period_s / dt_s
        if dt_s <= 0 or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise SpecError(f"control_period_s: expected a positive multiple of dt_s={dt_s}, found {control_period_s}")
        rec = control_period_s if record_every_s is None else record_every_s
        rratio = control_period_s / rec
        if abs(rratio - round(rratio)) > 1e-9 or abs(rec / dt_s - round(rec / dt_s)) > 1e-9:
            raise SpecError(f"record_every_s: expected a multiple of dt_s dividing control_period_s, found {rec}")
        self.facility = facility
        self.seed = int(seed)
        self.dt_s = float(dt_s)
        self.control_period_s = float(control_period_s)
        self.steps_per_control = int(round(ratio))
        self.record_every = int(round(rec / dt_s))
        self.start_s = to_epoch_s(start_utc)
        self.days = float(days)
        self.n_control = int(math.ceil(days * 86400.0 / control_period_s))
        self.light_period_s = float(light_period_s)
        self.reward_weights = reward_weights
        self._initial = {"t_air_c": 22.0, "rh_pct": 60.0, "co2_ppm": 420.0, **(initial or {})}
        kinds = {z.kind for z in facility.zones}
        self.use_scene = ("greenhouse" in kinds) if scene is None else bool(scene)
        fp = params_from_facility(facility)
        if self.use_scene:
            # the ray-cast light already passes through the screens in their current positions;
            # the kernel's own screen attenuation would count them twice (its UA saving stays)
            fp.params.set("screen_solar_transmissivity", 1.0)
        for name, value in (param_overrides or {}).items():
            if name not in _P:
                raise SpecError(f"param_overrides: unknown parameter {name!r}; expected one of PARAM_NAMES")
            fp.params.set(name, np.broadcast_to(np.asarray(value, dtype=float), (len(fp.zone_ids),)).copy())
        fp.params.validate()
        self.zone_ids: list[str] = list(fp.zone_ids)
        self.n_zones = len(self.zone_ids)
        self.action_names = ACTION_NAMES
        self.action_space = spaces.Box(0.0, 1.0, shape=(self.n_zones, N_ACTIONS), dtype=np.float64)
        self.observation_space = observation_space(self.n_zones)
        self._params = fp.params
        self._adjacency = fp.adjacency
        self.param_notes = fp.notes
        self._zone_index = {z: i for i, z in enumerate(self.zone_ids)}
        for d in disturbances:
            if d.zone not in self._zone_index:
                raise SpecError(f"disturbance zone: expected one of {self.zone_ids}, found {d.zone!r}")
            if d.channel not in _A:
                raise SpecError(f"disturbance channel: expected one of {list(ACTION_NAMES)}, found {d.channel!r}")
        self.disturbances = tuple(disturbances)
        self._tz = ZoneInfo(facility.location.time_zone)
        self._weather_in = weather
        self._scene = None
        self._model: ZoneModel | None = None

    # ------------------------------------------------------------------ set-up
    def _build_weather(self) -> None:
        end_s = self.start_s + self.n_control * self.control_period_s
        if self._weather_in is None:
            from twin.weather.normals import generate_weather

            station = self.facility.weather_station
            if not station:
                raise SpecError(f"facility {self.facility.id!r}: expected a weather_station (or pass weather=)")
            start = datetime.fromtimestamp(self.start_s - 3600.0, tz=timezone.utc)
            self.weather = generate_weather(station=station, start=start, days=self.days + 2.0 / 24.0 + 1e-6,
                                            seed=self.seed, step_s=3600.0)
        else:
            self.weather = self._weather_in
        w = self.weather
        if w.time_s[0] > self.start_s or w.time_s[-1] < end_s:
            a, b, c, d = (datetime.fromtimestamp(t, tz=timezone.utc).isoformat()
                          for t in (self.start_s, end_s, w.time_s[0], w.time_s[-1]))
            raise SimulationError(f"weather: expected coverage of the run, {a} to {b}; found {c} to {d}")
        # physics-step grid (mid-step values)
        t_steps = self.start_s + (np.arange(self.n_control * self.steps_per_control) + 0.5) * self.dt_s
        on = w.at(t_steps)
        self._t_out = np.ascontiguousarray(on.t_air_c)
        self._rh_out = np.ascontiguousarray(np.clip(on.rh_pct, 0.0, 100.0))
        self._wind = np.ascontiguousarray(on.wind_m_s)
        self._ghi = on.ghi_w_m2
        self._step_times = t_steps
        # apparent sky temperature for greenhouse covers: the file's t_sky_c where it has one,
        # else clear-sky emissivity from the dew point with the cloud fraction from the
        # clear-sky index (twin.weather.sky)
        if on.t_sky_c is not None:
            self._t_sky = np.ascontiguousarray(on.t_sky_c, dtype=np.float64)
        else:
            from twin.weather.sky import cloud_fraction, sky_temperature_c

            cloud = cloud_fraction(on.ghi_w_m2, w.clear_sky_ghi(t_steps))
            self._t_sky = np.ascontiguousarray(sky_temperature_c(self._t_out, self._rh_out, cloud))
        # outdoor CO2 from the weather, where it has it: the co2_outdoor_ppm parameter of every
        # zone, set each control period to the mid-period value [umol/mol]
        self._co2_out = None
        if w.co2_ppm is not None:
            t_ctl = self.start_s + (np.arange(self.n_control) + 0.5) * self.control_period_s
            self._co2_out = np.interp(t_ctl, w.time_s, w.co2_ppm)
        # checked once here, so that each step can hand its slice to the kernel unchecked
        ZoneWeather(self._t_out, self._rh_out, self._wind, np.zeros((t_steps.size, 0)),
                    self._t_sky).check(n_zones=0)

    def _build_scene(self) -> None:
        from twin.scene.facility import layout_from_facility
        from twin.scene.light import LightModel
        from twin.scene.mechanisms import Mechanisms
        from twin.scene.mjcf import build_scene

        scene = build_scene(layout_from_facility(self.facility))
        self._scene = scene
        self._mech = Mechanisms(scene)
        self._light = LightModel(scene, self._mech.data)
        names = [z.name for z in scene.layout.zones]
        try:
            self._scene_order = np.array([names.index(z) for z in self.zone_ids])
        except ValueError as exc:
            raise SimulationError(f"scene zones {names} do not match facility zones {self.zone_ids}") from exc
        env_of_scene = np.empty(len(names), dtype=np.int64)
        env_of_scene[self._scene_order] = np.arange(self.n_zones)
        self._mech_env_zone = env_of_scene[np.asarray(self._mech.zone_index, dtype=np.int64)]
        kinds = np.asarray(self._mech.kinds)
        self._mech_sel = {k: np.flatnonzero(kinds == k) for k in ("vent", "screen")}
        self._mech_cmd = {k: None for k in ("vent", "screen")}
        self._has_mech = {}
        for k in ("vent", "screen"):
            m = np.zeros(self.n_zones, dtype=bool)
            m[self._mech_env_zone[self._mech_sel[k]]] = True
            self._has_mech[k] = m

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Start a new episode. ``seed`` replaces the constructor's seed (weather, forecast errors)."""
        super().reset(seed=seed)
        if seed is not None:
            self.seed = int(seed)
        if options:
            unknown = set(options) - {"initial"}
            if unknown:
                raise SpecError(f"reset options: expected only 'initial', found {sorted(unknown)}")
            self._initial.update(options.get("initial", {}))
        self._build_weather()
        if self.use_scene:
            self._build_scene()
        st = initial_state(self._params, t_air_c=self._initial["t_air_c"], rh_pct=self._initial["rh_pct"],
                           co2_ppm=self._initial["co2_ppm"])
        self._model = ZoneModel(self._params, adjacency=self._adjacency, dt_s=self.dt_s, state=st)
        self._base_infiltration = self._model._P[:, :, _P["ach_infiltration_per_h"]].copy()
        self._k = 0
        self._solar = np.zeros((self.steps_per_control, self.n_zones))
        self._next_light_s = self.start_s
        self._light_now = np.zeros(self.n_zones)
        self._led_ppfd = np.zeros(self.n_zones)
        self._prev_action = np.zeros((self.n_zones, N_ACTIONS))
        self._energy_water_prev = np.zeros((self.n_zones, len(_ENERGY) + 1))
        self._rec = _Recorder(n_control=self.n_control, n_zones=self.n_zones,
                              samples_per_control=self.steps_per_control // self.record_every)
        self._last_out = None
        self._clock_key = None
        self._no_solar = np.zeros((self.steps_per_control, self.n_zones))
        self._rec_offsets = np.zeros(0)
        i_obs = np.minimum(np.arange(self.n_control + 1) * self.steps_per_control, len(self._step_times) - 1)
        self._obs_t_out = self._t_out[i_obs].tolist()
        self._obs_rh_out = self._rh_out[i_obs].tolist()
        self._obs_ghi = np.asarray(self._ghi)[i_obs].tolist()
        self._totals = {"cost_usd": 0.0, "energy_kwh": np.zeros(len(_ENERGY))}
        obs = self._observe(self._initial_outputs())
        return obs, {"zone_ids": list(self.zone_ids), "param_notes": copy.deepcopy(self.param_notes)}

    def _initial_outputs(self) -> NDArray:
        out = np.zeros((self.n_zones, len(OUTPUT_NAMES)))
        st = self._model.state[0]
        t = st[:, 0]
        out[:, _O["t_air_c"]] = t
        out[:, _O["t_leaf_c"]] = st[:, 6]
        p_kpa = self._params.p_atm_pa / 1000.0 if np.ndim(self._params.p_atm_pa) else float(self._params.p_atm_pa) / 1000.0
        rh = psychro.rh_from_humidity_ratio(t, st[:, 2], p_kpa=p_kpa, check=False)
        out[:, _O["rh_pct"]] = rh
        out[:, _O["vpd_air_kpa"]] = psychro.vpd_air_kpa(t, np.clip(rh, 0, 100), check=False)
        out[:, _O["vpd_leaf_kpa"]] = psychro.vpd_leaf_kpa(st[:, 6], t, np.clip(rh, 0, 100), check=False)
        out[:, _O["co2_ppm"]] = st[:, 3]
        return out

    @property
    def time_s(self) -> float:
        """Current simulated time [s since epoch, UTC]."""
        return self.start_s + self._k * self.control_period_s

    def local_time(self, t_s: float | None = None) -> datetime:
        return datetime.fromtimestamp(self.time_s if t_s is None else t_s, tz=self._tz)

    def price_usd_kwh(self, t_s: float | None = None) -> float:
        if t_s is None:
            return self._clock()[2]
        lt = self.local_time(t_s)
        return self.facility.tariff.price_usd_kwh(hour=lt.hour, weekday=lt.weekday() < 5, month=lt.month)

    def _clock(self) -> tuple[float, datetime, float]:
        """(UTC offset [s], local time at the start of the current 15-min UTC block, tariff price)
        for :attr:`time_s`. Every IANA offset is a multiple of 15 min, so local hour, weekday,
        month and the offset itself are constant within a 900 s block of UTC time: they are
        looked up once per block rather than once or twice per step."""
        t = self.time_s
        key = int(t // 900.0)
        if key != self._clock_key:
            lt = datetime.fromtimestamp(key * 900.0, tz=self._tz)
            off = lt.utcoffset().total_seconds()  # type: ignore[union-attr]
            if off % 900.0 != 0.0:  # a historical local mean time: no block is safe
                lt = datetime.fromtimestamp(t, tz=self._tz)
                off = lt.utcoffset().total_seconds()  # type: ignore[union-attr]
                key = None
            price = self.facility.tariff.price_usd_kwh(hour=lt.hour, weekday=lt.weekday() < 5, month=lt.month)
            self._clock_key = key
            self._clock_val = (off, lt, price)
        return self._clock_val

    def _observe(self, out: NDArray) -> dict:
        k = self._k
        off, lt, price = self._clock()
        t = self.time_s
        minute = int(((t + off) % 3600.0) // 60.0)  # lt.minute of the local time now
        cols = np.ascontiguousarray(out[:, _OBS_IDX].T)  # one copy; each row a contiguous array
        obs = dict(zip(_OBS, cols))
        # outdoor values at the period's first physics step (the last one after the episode),
        # as Python floats listed once in reset()
        obs.update(time_s=t, local_hour=lt.hour + minute / 60.0, weekday=lt.weekday() < 5,
                   month=lt.month, t_out_c=self._obs_t_out[k], rh_out_pct=self._obs_rh_out[k],
                   ghi_w_m2=self._obs_ghi[k], price_usd_kwh=price,
                   elapsed_s=k * self.control_period_s)
        return obs

    def forecast(self, *, horizon_s: float, step_s: float = 3600.0) -> dict:
        """Weather forecast issued now (seeded error growing with lead time; :mod:`twin.weather.forecast`)."""
        from twin.weather.forecast import make_forecast

        horizon = min(horizon_s, self.weather.time_s[-1] - self.time_s)
        # a weather file may end with the run: then the last forecasts reach only its end
        step = min(step_s, horizon) if horizon > 0 else step_s
        fc = make_forecast(self.weather, issued_s=self.time_s, horizon_s=max(horizon, step), seed=self.seed,
                           step_s=step)
        s = fc.series
        return {"time_s": s.time_s, "t_out_c": s.t_air_c, "rh_out_pct": s.rh_pct, "ghi_w_m2": s.ghi_w_m2}

    def _apply_disturbances(self, a: NDArray, t_rel_s: float) -> None:
        if not self.disturbances:
            return
        inf = self._base_infiltration.copy()
        for d in self.disturbances:
            if not d.active(t_rel_s):
                continue
            z = self._zone_index[d.zone]
            if d.kind == "door_open":
                inf[:, z] += d.magnitude
            else:
                a[z, _A[d.channel]] *= max(0.0, 1.0 - d.magnitude)
        self._model._P[:, :, _P["ach_infiltration_per_h"]] = inf

    def _solar_for_period(self, a: NDArray) -> NDArray:
        """Move vents/screens toward the commanded positions (real travel times), write their actual
        positions into ``a``, and return transmitted solar per zone on this period's physics steps [W/m²]."""
        if not self.use_scene:
            return self._no_solar
        mech = self._mech
        for kind, ch in (("vent", "vent_open"), ("screen", "screen_pos")):
            sel = self._mech_sel[kind]
            if sel.size == 0:
                continue
            target = a[self._mech_env_zone[sel], _A[ch]]
            if not np.array_equal(target, self._mech_cmd[kind]):
                mech.command(**{kind: {mech.names[j]: float(v) for j, v in zip(sel, target)}})
                self._mech_cmd[kind] = target
        if not mech.at_rest():
            mech.advance(self.control_period_s)
        for kind, ch in (("vent", "vent_open"), ("screen", "screen_pos")):
            has = self._has_mech[kind]
            if has.any():
                pos = mech.zone_positions(kind)[self._scene_order]
                a[has, _A[ch]] = np.clip(pos[has], 0.0, 1.0)
        if self.time_s >= self._next_light_s:
            i0 = self._k * self.steps_per_control
            self._next_light_s = self.time_s + self.light_period_s
            t_mid = self.time_s + 0.5 * self.light_period_s
            sp = sun_position(np.array([t_mid]), latitude_deg=self.facility.location.latitude_deg,
                              longitude_deg=self.facility.location.longitude_deg)
            zen, azi = float(sp.zenith_deg[0]), float(sp.azimuth_deg[0])
            ghi = float(np.mean(self._ghi[i0:i0 + self.steps_per_control]))
            dni, dhi = diffuse_split(ghi, zen, t_mid)
            if dni + dhi > 0.0:
                res = self._light.compute(zenith_deg=zen, azimuth_deg=azi, dni_w_m2=dni, dhi_w_m2=dhi)
                self._light_now = res.transmitted_w_m2[self._scene_order]
            else:
                self._light_now = np.zeros(self.n_zones)
            self._solar_now = np.ascontiguousarray(
                np.broadcast_to(self._light_now, (self.steps_per_control, self.n_zones)))
            ZoneWeather(self._t_out[:1], self._rh_out[:1], self._wind[:1], self._solar_now[:1]).check(
                n_zones=self.n_zones)
        return self._solar_now

    def step(self, action: ArrayLike) -> tuple[dict, float, bool, bool, dict]:
        """Advance one control period with ``action`` held; see the module docstring."""
        if self._model is None:
            raise SimulationError("step() before reset(): call reset(seed=...) first")
        if self._k >= self.n_control:
            raise SimulationError(f"episode over after {self.n_control} steps: call reset()")
        a = np.array(action, dtype=np.float64)
        if a.shape != (self.n_zones, N_ACTIONS):
            raise SimulationError(f"action: expected shape ({self.n_zones}, {N_ACTIONS}), found {a.shape}")
        if not (a.min() >= 0.0 and a.max() <= 1.0):  # false for NaN too
            bad = np.argwhere(~np.isfinite(a) | (a < 0) | (a > 1))[0]
            raise SimulationError(
                f"action: expected fractions in [0, 1], found {a[tuple(bad)]!r} for zone "
                f"{self.zone_ids[bad[0]]!r} channel {ACTION_NAMES[bad[1]]!r}"
            )
        t_rel = self._k * self.control_period_s
        self._apply_disturbances(a, t_rel)
        if self._co2_out is not None:
            self._model._P[:, :, _P["co2_outdoor_ppm"]] = self._co2_out[self._k]
        solar = self._solar_for_period(a)
        i0 = self._k * self.steps_per_control
        i1 = i0 + self.steps_per_control
        # the weather was checked in reset(), the action above and the solar where it is made
        out = self._model.advance_checked(a.reshape(1, 1, self.n_zones, N_ACTIONS), self._t_out[i0:i1], self._rh_out[i0:i1],
                                          self._wind[i0:i1], solar, n_steps=self.steps_per_control,
                                          record_every=self.record_every, t_sky_c=self._t_sky[i0:i1])
        out = out[0]  # one variant
        last = out[-1]
        ew = last[:, _ENERGY_WATER_IDX]  # the energy meters and the water meter, one gather
        d_ew = ew - self._energy_water_prev
        self._energy_water_prev = ew
        # (a gather along axis 1 comes out column-major, and so do these views, like the separate
        # gathers before: numpy's summation order, and so the cost's last bit, follows the layout)
        d_energy, d_water = d_ew[:, :-1], d_ew[:, -1]
        price = self._clock()[2]
        # (np.add.reduce is what ndarray.sum calls, without its Python wrappers)
        cost = float(_SUM(d_energy, axis=None) * price)
        e_zone_sum = _SUM(d_energy, axis=0)
        self._totals["cost_usd"] += cost
        self._totals["energy_kwh"] += e_zone_sum
        if self._rec_offsets.shape[0] != out.shape[0]:
            self._rec_offsets = (np.arange(out.shape[0]) + 1) * self.record_every * self.dt_s
        self._rec.add(self.time_s + self._rec_offsets, out, a)
        switching = float(_SUM(np.abs(a - self._prev_action), axis=None))
        self._prev_action = a
        self._k += 1
        obs = self._observe(last)
        reward = self._reward(obs, cost, switching)
        truncated = self._k >= self.n_control
        info = {"energy_kwh": dict(zip(_ENERGY, e_zone_sum.tolist())), "cost_usd": cost,
                "water_l": float(_SUM(d_water, axis=None)), "price_usd_kwh": price, "switching": switching}
        return obs, reward, False, truncated, info

    def _reward(self, obs: dict, cost: float, switching: float) -> float:
        """Paper eq. 14 against each zone's current recipe targets when known (else VPD 1.0 kPa)."""
        w = self.reward_weights
        target = getattr(self, "vpd_target_kpa", None)
        vpd_t = 1.0 if target is None else np.asarray(target, dtype=float)
        err = float(_SUM((vpd_t - obs["vpd_air_kpa"]) ** 2, axis=None))
        rh = obs["rh_pct"]
        # (a sum of zeros when no zone is above 95 %; NaN still propagates)
        viol = 0.0 if _MAX(rh, axis=None) <= 95.0 else float(_SUM(np.maximum(0.0, rh - 95.0) ** 2, axis=None))
        return -w.w1 * err - w.w2 * cost - w.w3 * switching - w.w4 * viol

    def results(self) -> dict[str, NDArray]:
        """Columnar results so far: ``time_s`` (n_samples,), each output (n_samples, n_zones), actions
        (n_control, n_zones, 10) under ``actions`` with the time each took effect under
        ``action_time_s`` (n_control,), and ``zone_ids``."""
        rec = self._rec
        if rec.k == 0:
            raise SimulationError("results(): no step taken yet")
        res: dict = {"time_s": rec.time_s[:rec.n].copy(), "zone_ids": list(self.zone_ids)}
        # this call's own copy, by column; transposed in blocks of samples that stay in cache
        # (about 3x faster than one strided copy of the whole episode)
        cols = np.empty((len(OUTPUT_NAMES), rec.n, self.n_zones))
        for s in range(0, rec.n, 1024):
            cols[:, s:s + 1024] = rec.outputs[s:min(s + 1024, rec.n)].transpose(2, 0, 1)
        for name, i in _O.items():
            res[name] = cols[i]
        res["actions"] = rec.actions[:rec.k].copy()
        res["action_time_s"] = self.start_s + np.arange(rec.k) * self.control_period_s
        res["cost_usd"] = self._totals["cost_usd"]
        return res

    def flows(self) -> dict[str, NDArray]:
        """Flow accumulators of the physics (per zone), for budgets."""
        return {k: v[0] for k, v in self._model.flows().items()}
