"""Python orchestration of the zone kernel: state, weather, actions, runs, results and budgets.

:class:`ZoneModel` holds parameters, partitions, the state and the flow accumulators of one
facility (optionally a batch of variants of it) and advances them with :meth:`ZoneModel.advance`,
which a Gymnasium-style environment can call once per control step. :func:`simulate` is the
one-shot form. Results are columnar: one numpy array per quantity, shape
``(n_variants, n_samples, n_zones)``, names carrying units.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin import psychro
from twin.errors import SimulationError, SpecError
from twin.physics import kernel as _k
from twin.physics.constants import (
    CP_DRY_AIR_J_KG_K,
    LATENT_HEAT_J_KG,
    M_CO2_KG_MOL,
    R_DRY_AIR_J_KG_K,
    R_UNIVERSAL_J_MOL_K,
    RHO_WATER_KG_M3,
    T_REF_AIR_K,
)
from twin.physics.layout import ACTIONS, FLOW_NAMES, OUTPUT_NAMES, STATE_NAMES
from twin.physics.params import Adjacency, ZoneParams

__all__ = ["ZoneWeather", "ZoneModel", "SimResult", "simulate", "initial_state", "DEFAULT_DT_S"]

#: Physics time step [s]: 10 s resolves the fastest lumped state (zone air, time constant of
#: minutes) with the explicit integrator and matches the 10 s telemetry of the edge tier.
DEFAULT_DT_S: float = 10.0
N_ACTIONS = len(ACTIONS)


@dataclass(frozen=True)
class ZoneWeather:
    """Outdoor conditions on the physics step grid.

    Attributes
    ----------
    t_out_c : ndarray, shape (n_steps,)
        Outdoor dry-bulb temperature [degC].
    rh_out_pct : ndarray, shape (n_steps,)
        Outdoor relative humidity [%].
    wind_m_s : ndarray, shape (n_steps,)
        Wind speed [m/s] (drives vent flow).
    solar_w_m2 : ndarray, shape (n_steps, n_zones)
        Transmitted solar irradiance at the canopy/floor plane of each zone [W/m2], screen open
        (from the MuJoCo scene, or 0 for windowless rooms). The kernel applies screen position.
    t_sky_c : ndarray, shape (n_steps,), optional
        Apparent sky temperature [degC] for the long-wave loss of greenhouse covers (the weather
        file's ``t_sky_c``); None: estimated by :func:`twin.weather.sky.sky_temperature_c` from
        air temperature and humidity as a clear sky (use :attr:`sky_c`).
    """

    t_out_c: NDArray[np.float64]
    rh_out_pct: NDArray[np.float64]
    wind_m_s: NDArray[np.float64]
    solar_w_m2: NDArray[np.float64]
    t_sky_c: NDArray[np.float64] | None = None

    @property
    def sky_c(self) -> NDArray[np.float64]:
        """The sky temperature the kernel gets [degC]: ``t_sky_c`` or the clear-sky estimate."""
        if self.t_sky_c is not None:
            return np.ascontiguousarray(self.t_sky_c, dtype=np.float64)
        from twin.weather.sky import sky_temperature_c

        return np.ascontiguousarray(sky_temperature_c(self.t_out_c, self.rh_out_pct))

    @classmethod
    def constant(
        cls, *, n_steps: int, n_zones: int, t_out_c: float, rh_out_pct: float,
        wind_m_s: float = 0.0, solar_w_m2: float = 0.0,
    ) -> "ZoneWeather":
        """Constant conditions (used by closed-form tests)."""
        return cls(
            np.full(n_steps, float(t_out_c)), np.full(n_steps, float(rh_out_pct)),
            np.full(n_steps, float(wind_m_s)), np.full((n_steps, n_zones), float(solar_w_m2)),
        )

    @property
    def n_steps(self) -> int:
        """Number of steps covered."""
        return int(self.t_out_c.shape[0])

    def check(self, *, n_zones: int) -> None:
        """Raise :class:`SimulationError` on wrong shapes or out-of-range values."""
        n = self.n_steps
        for name in ("t_out_c", "rh_out_pct", "wind_m_s", "t_sky_c"):
            a = getattr(self, name)
            if a is None:
                continue
            if a.shape != (n,):
                raise SimulationError(f"weather {name}: expected shape ({n},), found {a.shape}")
        if self.solar_w_m2.shape != (n, n_zones):
            raise SimulationError(
                f"weather solar_w_m2: expected shape ({n}, {n_zones}), found {self.solar_w_m2.shape}"
            )
        for name, lo, hi in (("t_out_c", -60.0, 60.0), ("rh_out_pct", 0.0, 100.0),
                             ("wind_m_s", 0.0, 80.0), ("solar_w_m2", 0.0, 1500.0),
                             ("t_sky_c", -100.0, 60.0)):
            a = getattr(self, name)
            if a is None:
                continue
            if a.size and (not np.all(np.isfinite(a)) or a.min() < lo or a.max() > hi):
                raise SimulationError(
                    f"weather {name}: expected finite values in [{lo:g}, {hi:g}], "
                    f"found [{np.nanmin(a):g}, {np.nanmax(a):g}]"
                )

    def slice(self, start: int, stop: int) -> "ZoneWeather":
        """Steps ``start:stop`` as a new object (views, contiguous)."""
        return ZoneWeather(
            self.t_out_c[start:stop], self.rh_out_pct[start:stop], self.wind_m_s[start:stop],
            self.solar_w_m2[start:stop],
            None if self.t_sky_c is None else self.t_sky_c[start:stop],
        )


def initial_state(
    params: ZoneParams,
    *,
    t_air_c: ArrayLike = 20.0,
    rh_pct: ArrayLike = 60.0,
    co2_ppm: ArrayLike = 420.0,
    vwc_m3_m3: ArrayLike | None = None,
    ec_ds_m: ArrayLike | None = None,
    t_mass_c: ArrayLike | None = None,
    t_cover_c: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Initial state, shape ``(n_variants, n_zones, n_state)``.

    Parameters
    ----------
    params : ZoneParams
    t_air_c : numeric
        Air temperature [degC]; also the mass temperature unless ``t_mass_c`` is given.
    rh_pct : numeric
        Relative humidity [%], converted with :func:`twin.psychro.humidity_ratio_kg_per_kg`.
    co2_ppm : numeric
        CO2 mole fraction [umol/mol].
    vwc_m3_m3 : numeric, optional
        Substrate water content [m3/m3]; default ``theta_fc``.
    ec_ds_m : numeric, optional
        Substrate EC [dS/m]; default ``irr_ec_ds_m``.
    t_mass_c : numeric, optional
        Thermal-mass temperature [degC].
    t_cover_c : numeric, optional
        Cover temperature [degC] of zones with a cover node (default: the air temperature).
    """
    nv, nz = params.n_variants, params.n_zones
    shape = (nv, nz)

    def b(x: ArrayLike) -> NDArray[np.float64]:
        return np.broadcast_to(np.asarray(x, dtype=np.float64), shape)

    p_kpa = b(params.p_atm_pa) / 1000.0
    st = np.empty((nv, nz, len(STATE_NAMES)))
    ta = b(t_air_c)
    st[..., 0] = ta
    st[..., 1] = ta if t_mass_c is None else b(t_mass_c)
    st[..., 2] = psychro.humidity_ratio_kg_per_kg(ta, b(rh_pct), p_kpa=p_kpa)
    st[..., 3] = b(co2_ppm)
    vsub = b(params.sub_volume_m3)
    vwc = b(params.theta_fc) if vwc_m3_m3 is None else b(vwc_m3_m3)
    ec = b(params.irr_ec_ds_m) if ec_ds_m is None else b(ec_ds_m)
    st[..., 4] = vwc * vsub
    st[..., 5] = ec * vwc * vsub
    st[..., 6] = ta
    st[..., 7] = ta if t_cover_c is None else b(t_cover_c)
    if not np.all(np.isfinite(st)):
        raise SimulationError("initial state: expected finite values, found NaN or inf")
    return st


@dataclass
class SimResult:
    """Columnar outputs of a run, flow integrals and the start/end states.

    Attributes
    ----------
    time_s : ndarray, shape (n_samples,)
        Sample times since the start of the run [s].
    outputs : dict of name -> ndarray (n_variants, n_samples, n_zones)
        Recorded quantities; names and units in :data:`twin.physics.layout.OUTPUTS`.
    flows : dict of name -> ndarray (n_variants, n_zones)
        Time-integrated flows over the run [J, kg, ...]; see :data:`~twin.physics.layout.FLOWS`.
    state_start, state_end : ndarray (n_variants, n_zones, n_state)
    params : ZoneParams
    """

    time_s: NDArray[np.float64]
    outputs: dict[str, NDArray[np.float64]]
    flows: dict[str, NDArray[np.float64]]
    state_start: NDArray[np.float64]
    state_end: NDArray[np.float64]
    params: ZoneParams
    wall_s: float = 0.0
    extra: dict[str, float] = field(default_factory=dict)

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        return self.outputs[name]

    def energy_kwh(self) -> dict[str, NDArray[np.float64]]:
        """Electric (and boiler fuel) energy per equipment class over the run [kWh], per zone."""
        f = self.flows
        j = 3.6e6
        return {
            "heating_electric_kwh": f["el_heating_j"] / j,
            "heating_fuel_kwh": f["fuel_heating_j"] / j,
            "cooling_kwh": f["el_cooling_j"] / j,
            "dehumidifier_kwh": f["el_dehum_j"] / j,
            "humidifier_kwh": f["el_humidifier_j"] / j,
            "lights_kwh": f["el_lights_j"] / j,
            "fans_kwh": f["el_fans_j"] / j,
            "pumps_kwh": f["el_pump_j"] / j,
            "heating_thermal_kwh": f["q_heating_j"] / j,
            "cooling_thermal_kwh": f["q_cooling_total_j"] / j,
        }

    def water_use_l(self) -> NDArray[np.float64]:
        """Irrigation + humidifier water minus recovered condensate [L], per zone."""
        f = self.flows
        rec = np.broadcast_to(self.params.condensate_recovered, f["m_irrigation_kg"].shape)
        kg = f["m_irrigation_kg"] + f["m_humidifier_kg"] - rec * (f["m_condensate_kg"] + f["m_dehum_kg"])
        return kg / RHO_WATER_KG_M3 * 1000.0

    # --- budgets: storage change from the states vs the independently accumulated flows -----
    def _zone_constants(self) -> dict[str, NDArray[np.float64]]:
        nv, nz = self.state_end.shape[:2]
        p = np.broadcast_to(self.params.p_atm_pa, (nv, nz))
        vol = np.broadcast_to(self.params.volume_m3, (nv, nz))
        m_air = p / (R_DRY_AIR_J_KG_K * T_REF_AIR_K) * vol
        n_air = p / (R_UNIVERSAL_J_MOL_K * T_REF_AIR_K) * vol
        c_mass = np.broadcast_to(self.params.c_mass_j_k, (nv, nz))
        c_cover = np.broadcast_to(self.params.cover_area_m2 * self.params.cover_heat_cap_j_m2k, (nv, nz))
        return {"m_air": m_air, "n_air": n_air, "c_air": m_air * CP_DRY_AIR_J_KG_K, "c_mass": c_mass,
                "c_cover": c_cover}

    def heat_budget(self) -> dict[str, NDArray[np.float64]]:
        """Sensible-heat budget of air + mass (+ cover) nodes and of the canopy [J], per zone.

        Returns ``storage_j`` (C_a dT_a + C_m dT_m + C_c dT_c), ``flows_j`` (sum of all external flows),
        ``throughput_j`` (sum of absolute flows), ``residual_j`` and ``canopy_residual_j``
        (absorbed radiation minus latent minus sensible).
        """
        c = self._zone_constants()
        s0, s1 = self.state_start, self.state_end
        storage = (c["c_air"] * (s1[..., 0] - s0[..., 0]) + c["c_mass"] * (s1[..., 1] - s0[..., 1])
                   + c["c_cover"] * (s1[..., 7] - s0[..., 7]))
        f = self.flows
        air = ["q_heating_j", "q_cooling_sensible_j", "q_dehum_j", "q_humidifier_j",
               "q_lights_air_j", "q_fans_air_j", "q_canopy_sensible_j", "q_vent_j", "q_infiltration_j",
               "q_envelope_j", "q_partition_j", "q_surface_condensation_j"]
        mass = ["q_solar_mass_j", "q_ground_j"]
        # cover node: the sky, outside air, condensation and the canopy's FIR come from outside
        # the air + mass + cover system; cover <-> air and mass <-> cover are internal
        cover = ["q_cover_outside_j", "q_cover_sky_j", "q_cover_condensation_j",
                 "q_cover_fir_canopy_j"]
        terms = [f[n] for n in air + mass + cover]
        total = np.sum(terms, axis=0)
        through = (np.sum(np.abs(terms), axis=0) + np.abs(f["q_mass_to_air_j"])
                   + np.abs(f["q_cover_to_air_j"]) + np.abs(f["q_cover_fir_mass_j"]))
        canopy = (f["q_canopy_rad_lights_j"] + f["q_canopy_rad_solar_j"]
                  - f["q_canopy_latent_j"] - f["q_canopy_sensible_j"] - f["q_cover_fir_canopy_j"])
        return {"storage_j": storage, "flows_j": total, "throughput_j": through,
                "residual_j": storage - total, "canopy_residual_j": canopy}

    def water_budget(self) -> dict[str, NDArray[np.float64]]:
        """Water budget of air vapour + substrate [kg], per zone (same keys as the heat budget)."""
        c = self._zone_constants()
        s0, s1 = self.state_start, self.state_end
        st_air = c["m_air"] * (s1[..., 2] - s0[..., 2])
        st_sub = RHO_WATER_KG_M3 * (s1[..., 4] - s0[..., 4])
        f = self.flows
        terms = [f["m_humidifier_kg"], -f["m_condensate_kg"], -f["m_dehum_kg"],
                 -f["m_surface_condensate_kg"], -f["m_cover_condensate_kg"],
                 f["m_vent_vapour_kg"], f["m_inf_vapour_kg"], f["m_irrigation_kg"],
                 -f["m_drain_kg"]]
        total = np.sum(terms, axis=0)
        through = np.sum(np.abs(terms), axis=0) + 2.0 * np.abs(f["m_transpiration_kg"])
        storage = st_air + st_sub
        return {"storage_kg": storage, "flows_kg": total, "throughput_kg": through,
                "residual_kg": storage - total, "air_storage_kg": st_air, "substrate_storage_kg": st_sub}

    def co2_budget(self) -> dict[str, NDArray[np.float64]]:
        """CO2 budget of the zone air [kg], per zone."""
        c = self._zone_constants()
        s0, s1 = self.state_start, self.state_end
        storage = (s1[..., 3] - s0[..., 3]) * 1e-6 * c["n_air"] * M_CO2_KG_MOL
        f = self.flows
        terms = [f["c_injected_kg"], -f["c_uptake_gross_kg"], f["c_respiration_kg"],
                 f["c_vent_kg"], f["c_inf_kg"]]
        total = np.sum(terms, axis=0)
        return {"storage_kg": storage, "flows_kg": total,
                "throughput_kg": np.sum(np.abs(terms), axis=0), "residual_kg": storage - total}


class ZoneModel:
    """A facility's zones (optionally a batch of parameter variants) with state and accumulators.

    Parameters
    ----------
    params : ZoneParams
    adjacency : Adjacency, optional
        Partitions between zones.
    dt_s : float, default 10
        Physics step [s]; must satisfy ``dt * k <= 1`` for the air--mass coupling (checked).
    state : ndarray, optional
        Initial state from :func:`initial_state` (default: its defaults).
    threads : {"serial", "parallel"}
        Run variants serially (one core) or over numba threads.
    """

    def __init__(
        self,
        params: ZoneParams,
        *,
        adjacency: Adjacency | None = None,
        dt_s: float = DEFAULT_DT_S,
        state: NDArray[np.float64] | None = None,
        threads: Literal["serial", "parallel"] = "serial",
    ) -> None:
        if threads not in ("serial", "parallel"):
            raise SpecError(f"threads: expected 'serial' or 'parallel', found {threads!r}")
        if not (0.0 < float(dt_s) <= 60.0):
            raise SpecError(f"dt_s: expected a step in (0, 60] s, found {dt_s}")
        params.validate()
        has_crop = (params.lai > 0) & (params.crop_area_m2 > 0)
        if np.any(has_crop & (params.sub_volume_m3 <= 0)):
            raise SpecError("sub_volume_m3: expected > 0 m3 in zones with a crop (lai > 0), found 0")
        self.params = params
        self.n_variants = params.n_variants
        self.n_zones = params.n_zones
        self.dt_s = float(dt_s)
        self.adjacency = adjacency if adjacency is not None else Adjacency.empty()
        self.adjacency.check(self.n_zones)
        self._P = np.ascontiguousarray(params.pack(self.n_variants))
        self._edge_ua = self.adjacency.packed_ua(self.n_variants)
        self._check_stiffness()
        st = initial_state(params) if state is None else np.array(state, dtype=np.float64)
        if st.shape != (self.n_variants, self.n_zones, len(STATE_NAMES)):
            raise SimulationError(
                f"state: expected shape {(self.n_variants, self.n_zones, len(STATE_NAMES))}, found {st.shape}"
            )
        self.state = np.ascontiguousarray(st)
        self.acc = np.zeros((self.n_variants, self.n_zones, len(FLOW_NAMES)))
        self._run = _k.run_kernel_parallel if threads == "parallel" else _k.run_kernel

    def _check_stiffness(self) -> None:
        """Refuse parameter sets whose explicit couplings are too fast for ``dt_s``."""
        c = ZoneModel._air_capacity(self.params)
        part = np.zeros((self.n_variants, self.n_zones))
        ua = self._edge_ua
        for e in range(self.adjacency.zone_a.size):
            part[:, self.adjacency.zone_a[e]] += ua[:, e]
            part[:, self.adjacency.zone_b[e]] += ua[:, e]
        rate = part / c * self.dt_s
        if np.any(rate > 0.5):
            raise SpecError(
                "adjacency: partition UA too large for the explicit step; expected "
                f"sum(UA) * dt / C_air <= 0.5, found {rate.max():.3g}"
            )
        # operating envelopes act as explicit conductances on the air node [W/K]
        p = self.params
        g_env = (p.heat_cap_w / p.heat_supply_rise_k + p.cool_cap_w / p.cool_coil_span_k
                 + p.light_power_w / _k._LED_FOLDBACK_K
                 + (p.dh_power_w + p.dh_cap_kg_s * LATENT_HEAT_J_KG) / _k._DH_CUTOUT_BAND_K)
        rate = np.broadcast_to(g_env, c.shape) / c * self.dt_s
        if np.any(rate > 1.0):
            raise SpecError(
                "equipment: operating-envelope gain too large for the explicit step (zone air "
                "volume too small for its equipment); expected (heat_cap/rise + cool_cap/span + "
                "light_power/10 K + dehumidifier heat/5 K) * dt / C_air <= 1, found "
                f"{rate.max():.3g}"
            )

    @staticmethod
    def _air_capacity(params: ZoneParams) -> NDArray[np.float64]:
        p = np.broadcast_to(params.p_atm_pa, (params.n_variants, params.n_zones))
        vol = np.broadcast_to(params.volume_m3, (params.n_variants, params.n_zones))
        return p / (R_DRY_AIR_J_KG_K * T_REF_AIR_K) * vol * CP_DRY_AIR_J_KG_K

    def check_actions(self, actions: ArrayLike) -> NDArray[np.float64]:
        """Return actions as ``(n_ctrl, 1|n_variants, n_zones, 10)`` float64, checked in [0, 1].

        Accepts ``(n_zones, 10)`` (one held action), ``(n_ctrl, n_zones, 10)`` or the full 4-D form.
        """
        a = np.asarray(actions, dtype=np.float64)
        if a.ndim == 2:
            a = a[None, None]
        elif a.ndim == 3:
            a = a[:, None]
        ok_shape = (a.ndim == 4 and a.shape[2] == self.n_zones and a.shape[3] == N_ACTIONS
                    and a.shape[1] in (1, self.n_variants) and a.shape[0] >= 1)
        if not ok_shape:
            raise SimulationError(
                f"actions: expected shape (n_ctrl, 1 or {self.n_variants}, {self.n_zones}, "
                f"{N_ACTIONS}), found {np.shape(actions)}"
            )
        if not np.all(np.isfinite(a)) or a.min() < 0.0 or a.max() > 1.0:
            bad = ~np.isfinite(a) | (a < 0.0) | (a > 1.0)
            ch = int(np.argwhere(bad)[0][3])
            raise SimulationError(
                f"actions: expected every channel in [0, 1], found {a[bad][0]!r} in channel "
                f"{ACTIONS[ch].name!r}"
            )
        return np.ascontiguousarray(a)

    def advance(
        self,
        actions: ArrayLike,
        weather: ZoneWeather,
        *,
        n_steps: int | None = None,
        hold_steps: int | None = None,
        record_every: int = 1,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Advance ``n_steps`` physics steps (default: the weather length).

        Parameters
        ----------
        actions : array_like
            See :meth:`check_actions`; each control row is held ``hold_steps`` steps
            (default: ``n_steps`` divided evenly over the rows).
        weather : ZoneWeather
            At least ``n_steps`` steps, starting at the current time.
        n_steps : int, optional
        hold_steps : int, optional
        record_every : int, default 1
            Record a sample every this many steps.

        Returns
        -------
        out : ndarray (n_variants, n_samples, n_zones, n_outputs)
            Recorded samples (column order :data:`~twin.physics.layout.OUTPUT_NAMES`).
        state : ndarray
            The state after the last step (the model's own array; copy before mutating).
        """
        n = weather.n_steps if n_steps is None else int(n_steps)
        if n < 1 or n > weather.n_steps:
            raise SimulationError(f"n_steps: expected 1..{weather.n_steps} (weather length), found {n}")
        weather.check(n_zones=self.n_zones)
        a = self.check_actions(actions)
        hold = int(hold_steps) if hold_steps is not None else -(-n // a.shape[0])
        if hold < 1 or a.shape[0] * hold < n:
            raise SimulationError(
                f"actions: expected n_ctrl * hold_steps >= n_steps = {n}, found "
                f"{a.shape[0]} * {hold}"
            )
        rec = int(record_every)
        if rec < 1:
            raise SimulationError(f"record_every: expected >= 1, found {record_every}")
        out = np.zeros((self.n_variants, n // rec, self.n_zones, len(OUTPUT_NAMES)))
        w = weather.slice(0, n)
        self._run(
            self._P, self.adjacency.zone_a, self.adjacency.zone_b, self._edge_ua, self.state,
            self.acc, a, hold, np.ascontiguousarray(w.t_out_c), np.ascontiguousarray(w.rh_out_pct),
            np.ascontiguousarray(w.wind_m_s), np.ascontiguousarray(w.solar_w_m2), w.sky_c, self.dt_s,
            n, rec, 0, out,
        )
        if not np.all(np.isfinite(self.state)):
            raise SimulationError("state: expected finite values after the step, found NaN or inf")
        return out, self.state

    def advance_checked(
        self, actions: NDArray[np.float64], t_out_c: NDArray[np.float64],
        rh_out_pct: NDArray[np.float64], wind_m_s: NDArray[np.float64],
        solar_w_m2: NDArray[np.float64], *, n_steps: int, record_every: int,
        t_sky_c: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """:meth:`advance` for a caller that has already validated its inputs once, e.g.
        :class:`twin.sim.FacilityEnv` stepping one control period at a time: ``actions`` of
        shape ``(1, 1 | n_variants, n_zones, 10)`` in [0, 1] held for all ``n_steps``, weather
        arrays of ``n_steps`` rows in the ranges :meth:`ZoneWeather.check` enforces, all
        C-contiguous float64; ``t_sky_c`` the sky temperature [degC] (default: the outdoor air
        temperature, no sky depression, for callers of zones without a cover node). Skips those
        checks (they cost more than the kernel for one control period of a few dozen zones); the
        state is still checked to be finite afterwards.
        Returns the recorded samples
        ``(n_variants, n_steps // record_every, n_zones, n_outputs)``."""
        n, rec = int(n_steps), int(record_every)
        out = np.zeros((self.n_variants, n // rec, self.n_zones, len(OUTPUT_NAMES)))
        self._run(
            self._P, self.adjacency.zone_a, self.adjacency.zone_b, self._edge_ua, self.state,
            self.acc, actions, n, t_out_c, rh_out_pct, wind_m_s, solar_w_m2,
            t_out_c if t_sky_c is None else t_sky_c, self.dt_s, n, rec, 0, out,
        )
        if not np.isfinite(self.state).all():
            raise SimulationError("state: expected finite values after the step, found NaN or inf")
        return out

    def flows(self) -> dict[str, NDArray[np.float64]]:
        """Copies of the flow accumulators by name, shape (n_variants, n_zones)."""
        return {n: self.acc[..., i].copy() for i, n in enumerate(FLOW_NAMES)}


def simulate(
    params: ZoneParams,
    weather: ZoneWeather,
    actions: ArrayLike,
    *,
    adjacency: Adjacency | None = None,
    dt_s: float = DEFAULT_DT_S,
    state: NDArray[np.float64] | None = None,
    hold_steps: int | None = None,
    record_every: int = 1,
    threads: Literal["serial", "parallel"] = "serial",
) -> SimResult:
    """Run the zone physics over the whole weather series and return columnar results.

    Parameters are as in :class:`ZoneModel` and :meth:`ZoneModel.advance`.
    """
    import time

    model = ZoneModel(params, adjacency=adjacency, dt_s=dt_s, state=state, threads=threads)
    s0 = model.state.copy()
    t0 = time.perf_counter()
    out, _ = model.advance(actions, weather, hold_steps=hold_steps, record_every=record_every)
    wall = time.perf_counter() - t0
    ns = out.shape[1]
    outputs = {n: np.ascontiguousarray(out[..., i]) for i, n in enumerate(OUTPUT_NAMES)}
    del out
    time_s = (np.arange(ns, dtype=np.float64) + 1.0) * record_every * model.dt_s
    return SimResult(time_s, outputs, model.flows(), s0, model.state.copy(), params, wall_s=wall)
