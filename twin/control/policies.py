"""Zone-level control policies: the baseline and the cascade, as physics actions for the twin.

A competent conventional baseline and the paper's cascading VPD controller (Sec. III, Fig. 2)
wired to the twin. A policy maps an
observation of :class:`twin.sim.FacilityEnv` to the ``(n_zones, 10)`` action array in the order
of :data:`twin.physics.ACTION_NAMES` (heat, cool, dehum, humid, co2, light, vent, screen, fan,
irrigation). Both policies run the same machinery, vectorised over zones (one numpy operation
per quantity and control period instead of one Python object per zone and loop; the study needs
about 45 000 control periods per facility-month):

* four velocity-form PID loops per zone (eqs. 10-11), :class:`twin.control.pid.VecVelocityPID`
  - the equations of :class:`twin.control.pid.VelocityPID` on arrays (tested sample-for-sample
  against it);
* gains from the relay procedure run on the twin itself (:func:`twin.control.relay.tune_loops`,
  :func:`twin.control.relay.autotune` semantics, one :class:`~twin.control.relay.RelayTuner`
  per zone and loop);
* equipment protection: ``VecCompressorGuard``, ``VecInterlock``, ``VecFailsafe`` of
  :mod:`twin.control.protection` - the semantics of its scalar blocks on arrays (tested
  against them);
* the recipe runtime (:class:`twin.control.recipe_runtime.RecipeRuntime`) for every target.

The two differ only in the mechanisms the before/after study compares (:mod:`.study`):

========================  ===================================  ===================================
                          :class:`BaselinePolicy`              :class:`CascadePolicy`
========================  ===================================  ===================================
T / RH setpoints          fixed nominal point (day/night)      energy-optimal decomposition (6-9)
                          meeting the VPD target               re-solved every outer period
coordination              none: heating and dehumidifying      no heating while the dehumidifier
                          can coincide (reheat)                runs unless T is at its lower bound
outdoor air (economiser)  fixed dry-bulb high limit (ASHRAE    differential: when outdoor air is
                          90.1), split range before the coil   cooler and does not push moisture
                                                               the wrong way (module text)
pre-cooling               no                                   optional (:mod:`.precool`)
NN gain tuning            no                                   optional (7-3-3 tuner on cooling)
========================  ===================================  ===================================

Baseline choices (a competent conventional static-setpoint system, each a documented choice):

* setpoints: T_day = middle of the stage's T bounds, T_night = 2 K lower (a common day/night DIF),
  RH = RH*(T) of eq. (8) so the VPD target is met at that point, both clipped into the setpoint
  box that keeps the band inside the recipe bounds (below);
* deadbands: heating starts below T_sp - 1.5 K, cooling above T_sp + 1.5 K; dehumidifying above
  RH_sp + 3 %RH, humidifying below RH_sp - 3 %RH (typical thermostat/humidistat deadbands of
  0.5-2 K and 3-5 %RH; ASHRAE Handbook HVAC Applications ch. 48 describes the deadband practice);
* loops: independent PI(D) per actuator, gains from the same relay procedure as the cascade;
* protection: same compressor guard (5 min on, 3 min off), same interlock and failsafe.

Cascade choices:

* outer loop every ``outer_period_s`` (default 900 s): it must be slow against the inner loops
  (paper: 3-10x bandwidth separation). The relay-tuned inner loops of the shipped rooms are a
  static gain behind one sample of delay with (nearly) pure integral action Ki = 1/(2K) per
  sample (:func:`twin.control.relay.tune_loops`): a closed-loop pole at 0.5 per sample, time
  constant about 1.4 control periods (170 s at 120 s, 90 s at 60 s), so 900 s is 5-10x slower;
  the constructor refuses outer < 3 x control period, like
  :class:`twin.control.decomposition.CascadeVPD`;
* α coefficients from the equipment and the tariff
  (:func:`twin.control.decomposition.energy_coefficients`); or, with ``cost_model="twin"``
  (the study's ``cascade-twin-cost``), the steady power the zone's balances need to hold each
  candidate on the iso-VPD line (:mod:`twin.control.twin_cost`);
* the decomposition is the exact air-mode solver of eqs. (6)-(9) on arrays
  (:func:`twin.control.decomposition.solve_decomposition_air`), tested against the library's
  scalar exact solver and a brute-force grid.

Band inside the bounds (both, :mod:`twin.control.bands`): the setpoint keeps setpoint ±
deadband inside the recipe bounds, every loop's switch point inside them and the switch point of
a regulating loop at least the on/off swing of a running compressor stage (1 K, 2 %RH) inside
them: the baseline's setpoint box is the bounds less
deadband + swing, the cascade's the bounds less the larger of deadband and swing, and the
cascade's waiting loop (2 deadbands from the setpoint) is clipped into the bounds.
Where the VPD target cannot be met in the box the controllers hold the box corner nearest to it;
where a stage is too narrow for the deadband the deadband is narrowed there and
``band_notes`` says so.

Actuator mapping (both): compressors (cooling coil, dehumidifier) get the guard; a running
compressor runs at least its lowest stage (``MIN_STAGE = 0.15``, one compressor of about six in
the shipped flower rooms); lights and CO2 follow the recipe (CO2 by a proportional rule, no
injection while outdoor air is being drawn); irrigation follows the recipe's events; vents and
screens (greenhouses) follow the economiser decision and a night energy-screen rule.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from twin.control.bands import ZoneBands, nearest_vpd_in_box, recipe_band_notes, zone_bands
from twin.control.decomposition import energy_coefficients, solve_decomposition_air
from twin.control.equipment import ZoneEquipment
from twin.control.fast import act_kernel
from twin.control.nn_tuner import NeuralGainTuner, SelfTuningPID
from twin.control.pid import VecVelocityPID
from twin.control.precool import PreCooling
from twin.control.protection import VecCompressorGuard, VecFailsafe, VecInterlock
from twin.control.recipe_runtime import RecipeRuntime, ZoneTargets, nominal_setpoints
from twin.control.relay import LoopGains, tune_loops
from twin.errors import DomainError
from twin.physics.layout import (
    A_CO2,
    A_COOL,
    A_DEHUM,
    A_FAN,
    A_HEAT,
    A_HUM,
    A_IRR,
    A_LIGHT,
    A_SCREEN,
    A_VENT,
    ACTION_NAMES,
)
from twin.psychro import rh_for_vpd, saturation_vapour_pressure_kpa

__all__ = [
    "BaselinePolicy",
    "CascadePolicy",
    "MIN_STAGE",
    "make_zone_policy",
]

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
#: Lowest stage of a running compressor [fraction of capacity]: one compressor of about six
#: (three packaged units with two stages each, as in the shipped flower rooms).
MIN_STAGE = 0.15
LOOPS = ("heat", "cool", "dehum", "hum")


# ----------------------------------------------------------------------------- policies
class _ZonePolicy:
    """Machinery shared by both policies (loops, protection, recipe actuators)."""

    name = "base"
    #: Deadbands: T ±1.5 K, RH ±3 %RH around the setpoints (module docstring).
    db_t_k = 1.5
    db_rh_pct = 3.0
    #: On/off swing of a running compressor stage about its loop's switch point [K], [%RH]
    #: (lowest stage MIN_STAGE, 5 min minimum run): kept between every switch point and the
    #: recipe bounds (:mod:`twin.control.bands`).
    swing_t_k = 1.0
    swing_rh_pct = 2.0
    #: Switch points at setpoint ± deadband (the baseline); False: the running loop switches at
    #: the setpoint (the cascade's mode-aware loops).
    symmetric_band = True

    def __init__(
        self,
        facility,
        *,
        gains: LoopGains,
        zone_ids: list[str] | None = None,
        control_period_s: float = 60.0,
        lights_on_local_h: float = 19.0,
        deadbands: tuple[float, float] | None = None,
    ) -> None:
        ids = [z.id for z in facility.zones] if zone_ids is None else list(zone_ids)
        if deadbands is not None:
            db_t, db_rh = (float(x) for x in deadbands)
            if not (db_t > 0 and db_rh > 0):
                raise DomainError(f"deadbands: expected (T [K], RH [%RH]) > 0, found {deadbands!r}")
            self.db_t_k, self.db_rh_pct = db_t, db_rh
        # a band that cannot lie inside a recipe stage's bounds is narrowed there and said so
        # (or refused when nothing fits), never regulated outside them (twin.control.bands)
        self.band_notes: list[str] = recipe_band_notes(
            facility, ids, db_t_k=self.db_t_k, db_rh_pct=self.db_rh_pct,
            swing_t_k=self.swing_t_k, swing_rh_pct=self.swing_rh_pct,
            symmetric=self.symmetric_band, controller=self.name)
        self._bands_key: tuple | None = None
        self._bands: ZoneBands | None = None
        self.facility = facility
        self.zone_ids = ids
        self.n = len(ids)
        self.dt_s = float(control_period_s)
        self.runtime = RecipeRuntime(facility, lights_on_local_h=lights_on_local_h,
                                     control_period_s=control_period_s, zone_ids=ids)
        self.eq = ZoneEquipment.from_facility(facility, ids)
        self.gains = gains
        # the four loops stacked into one array: heat, cool, dehum, hum (n each)
        ks = [gains.per_sample(lp, dt_s=self.dt_s) for lp in LOOPS]
        self.pid = VecVelocityPID(
            *(np.concatenate([k[i] for k in ks]) for i in range(3)), dt_s=self.dt_s,
            n=4 * self.n, direction=[d for d in ("direct", "reverse", "reverse", "direct")
                                     for _ in range(self.n)])
        self.guard_cool = VecCompressorGuard(self.n)
        self.guard_dehum = VecCompressorGuard(self.n)
        self.interlock = VecInterlock(self.n)
        self.failsafe = VecFailsafe(self.n, safe_default=np.zeros(len(ACTION_NAMES)))
        self.gas_usd_kwh = float(facility.tariff.gas_usd_kwh)
        self.t_sp = np.full(self.n, np.nan)
        self.rh_sp = np.full(self.n, np.nan)
        self.targets: ZoneTargets | None = None
        # zones without a recipe (spec ``setpoints``): the four loops hold the band's edges,
        # a margin inside (1 K / 2 %RH, the inner loops' swing, as the cascade keeps from recipe
        # bounds; at most a quarter of the band)
        rt = self.runtime
        self._band4 = np.tile(rt.band, 4) if rt.band.any() else None
        m_t = np.minimum(1.0, 0.25 * (rt.band_t_max_c - rt.band_t_min_c))
        m_rh = np.minimum(2.0, 0.25 * (rt.band_rh_max_pct - rt.band_rh_min_pct))
        self._band_sp = np.concatenate([rt.band_t_min_c + m_t, rt.band_t_max_c - m_t,
                                        rt.band_rh_max_pct - m_rh, rt.band_rh_min_pct + m_rh])
        # zones with ``conditioned = false`` get no actions
        self._off = ~rt.conditioned if not rt.conditioned.all() else None
        self._no_mode = np.zeros(self.n, dtype=bool)  # mode arrays of the baseline (unused)

    # hooks ----------------------------------------------------------------------------------
    def setpoints(self, obs, tg: ZoneTargets) -> tuple[Array, Array]:
        raise NotImplementedError

    def economiser_ok(self, obs, tg: ZoneTargets) -> BoolArray:
        raise NotImplementedError

    def coordinate(self, heat: Array, dehum: Array, tg: ZoneTargets, t_air: Array) -> Array:
        return heat

    def loop_setpoints(self, t_sp: Array, rh_sp: Array, t_air: Array, rh: Array,
                       b: ZoneBands) -> Array:
        """Setpoints of the stacked loops (heat, cool, dehum, hum): a symmetric deadband (the
        zones' effective deadbands ``b``)."""
        return np.concatenate([t_sp - b.db_t_k, t_sp + b.db_t_k, rh_sp + b.db_rh_pct,
                               rh_sp - b.db_rh_pct])

    def bands(self, tg: ZoneTargets) -> ZoneBands:
        """The zones' effective deadbands, setpoint box and switch-point range for the current
        bounds (:func:`twin.control.bands.zone_bands`; recomputed when the bounds change)."""
        src = (tg.t_min_c, tg.t_max_c, tg.rh_min_pct, tg.rh_max_pct)
        k = self._bands_key
        db = (self.db_t_k, self.db_rh_pct)
        if (k is not None and self._bands is not None and k[4] == db
                and all(a is b or np.array_equal(a, b) for a, b in zip(k[:4], src, strict=True))):
            return self._bands
        self._bands = zone_bands(*src, db_t_k=float(db[0]), db_rh_pct=float(db[1]),
                                 swing_t_k=self.swing_t_k, swing_rh_pct=self.swing_rh_pct,
                                 symmetric=self.symmetric_band)
        self._bands_key = (*src, db)
        return self._bands

    def switch_points(self, t_sp: Array, rh_sp: Array, t_air: Array, rh: Array,
                      tg: ZoneTargets) -> Array:
        """The loops' setpoints ``(4, n)`` (heat, cool, dehum, hum) as the loops get them: each
        clipped into the switch-point range of :meth:`bands` (:mod:`twin.control.bands`
        rule 2). The compiled path computes the same (tested in lock-step)."""
        b = self.bands(tg)
        sp = self.loop_setpoints(t_sp, rh_sp, t_air, rh, b)
        lo = np.concatenate([b.sw_t_lo, b.sw_t_lo, b.sw_rh_lo, b.sw_rh_lo])
        hi = np.concatenate([b.sw_t_hi, b.sw_t_hi, b.sw_rh_hi, b.sw_rh_hi])
        return np.minimum(np.maximum(sp, lo), hi).reshape(4, self.n)

    def after(self, heat: Array, cool: Array, hum: Array, dehum: Array) -> None:
        """Hook called with the applied outputs."""

    _nn: list | None = None

    # ----------------------------------------------------------------------------------------
    def act(self, obs: Mapping[str, object]) -> Array:
        """Actions ``(n_zones, 10)`` in [0, 1] for the control period starting at ``obs``.

        The per-period arithmetic runs compiled (:func:`twin.control.fast.act_kernel`, one loop
        over zones); it computes exactly what :meth:`act_reference` computes with numpy.
        Subclasses that override a hook, the NN-tuned cooling loop, and facilities with zones
        without a recipe (setpoint bands, unconditioned zones) use :meth:`act_reference`.
        """
        if (self._nn is not None or self._band4 is not None or self._off is not None
                or type(self) not in (BaselinePolicy, CascadePolicy)):
            return self.act_reference(obs)
        tg = self.runtime.targets(obs)
        self.targets = tg
        t_air = np.asarray(obs["t_air_c"], dtype=float)
        rh = np.asarray(obs["rh_pct"], dtype=float)
        t_sp, rh_sp = self.setpoints(obs, tg)
        self.t_sp, self.rh_sp = t_sp, rh_sp
        cascade = isinstance(self, CascadePolicy)
        t_out = float(obs["t_out_c"])  # type: ignore[arg-type]
        if cascade and self.economiser == "differential":  # type: ignore[attr-defined]
            econ_kind = 1
            rh_out = float(obs["rh_out_pct"])  # type: ignore[arg-type]
        else:
            econ_kind, rh_out = 0, 0.0
        if cascade and self._mode_cool is None:  # type: ignore[attr-defined]
            t_ok = np.where(np.isfinite(t_air), t_air, 24.0)
            rh_ok = np.where(np.isfinite(rh), rh, 60.0)
            self._mode_cool = t_ok > t_sp  # type: ignore[attr-defined]
            self._mode_dehum = rh_ok > rh_sp  # type: ignore[attr-defined]
        modes = (self._mode_cool, self._mode_dehum) if cascade else (  # type: ignore[attr-defined]
            self._no_mode, self._no_mode)
        eq, pid, gc, gd, il, fs = (self.eq, self.pid, self.guard_cool, self.guard_dehum,
                                   self.interlock, self.failsafe)
        b = self.bands(tg)
        out = np.empty((self.n, len(ACTION_NAMES)))
        act_kernel(
            cascade, econ_kind, t_air, rh, np.asarray(obs["co2_ppm"], dtype=float),
            t_out, float(obs["time_s"]),  # type: ignore[arg-type]
            np.asarray(t_sp, dtype=float), np.asarray(rh_sp, dtype=float), b.db_t_k,
            b.db_rh_pct, tg.t_min_c, b.sw_t_lo, b.sw_t_hi, b.sw_rh_lo, b.sw_rh_hi, tg.vent_max,
            tg.light_frac, tg.co2_ppm,
            tg.irrigation_frac, tg.screen_close, tg.is_day, rh_out,
            eq.has_heat, eq.has_cool, eq.has_dehum, eq.has_hum, eq.has_econ, eq.has_vent,
            eq.has_screen, eq.econ_high_limit_c,
            pid.kp, pid.ki, pid.kd, pid.sign, pid.u, pid.e1, pid.e2, pid.u_min, pid.u_max,
            modes[0], modes[1], il._last, il.conflicts,
            gc.on, gc._t_change, gc.starts, gd.on, gd._t_change, gd.starts,
            gc.min_run_s, gc.min_off_s, MIN_STAGE,
            fs._safe, fs.lost, fs._lost_s, fs.alarms, out)
        return out

    def act_reference(self, obs: Mapping[str, object]) -> Array:
        """:meth:`act` written with numpy over zones: the reference the compiled path is tested
        against, and the path of subclasses that override a hook and of the NN-tuned loop."""
        tg = self.runtime.targets(obs)
        self.targets = tg
        t_air = np.asarray(obs["t_air_c"], dtype=float)
        rh = np.asarray(obs["rh_pct"], dtype=float)
        t_ok = np.where(np.isfinite(t_air), t_air, 24.0)
        rh_ok = np.where(np.isfinite(rh), rh, 60.0)
        t_sp, rh_sp = self.setpoints(obs, tg)
        self.t_sp, self.rh_sp = t_sp, rh_sp
        eq = self.eq
        n = self.n
        sp = self.switch_points(t_sp, rh_sp, t_ok, rh_ok, tg).reshape(-1)
        if self._band4 is not None:
            sp = np.where(self._band4, self._band_sp, sp)
        pv = np.concatenate([t_ok, t_ok, rh_ok, rh_ok])
        u = self.pid.step(sp, pv).copy()
        if self._nn is not None:
            u[n:2 * n] = self.nn_cool(sp[n:2 * n], t_ok)
        heat = u[:n] * eq.has_heat
        u_cool = u[n:2 * n] * (eq.has_cool | eq.has_econ)
        dehum = u[2 * n:3 * n] * eq.has_dehum
        hum = u[3 * n:] * eq.has_hum
        econ = self.economiser_ok(obs, tg) & eq.has_econ
        fan = np.where(econ, np.minimum(1.0, 2.0 * u_cool), 0.0) * np.minimum(tg.vent_max, 1.0)
        cool = np.where(econ, np.maximum(0.0, 2.0 * u_cool - 1.0), u_cool) * eq.has_cool
        heat = self.coordinate(heat, dehum, tg, t_ok)
        heat, cool, hum, dehum = self.interlock.step(heat=heat, cool=cool, humidify=hum,
                                                     dehumidify=dehum)
        time_s = float(obs["time_s"])  # type: ignore[arg-type]
        on_c = self.guard_cool.step(cool > 0.01, time_s=time_s)
        cool = np.where(on_c, np.maximum(cool, MIN_STAGE), 0.0) * eq.has_cool
        on_d = self.guard_dehum.step(dehum > 0.01, time_s=time_s)
        dehum = np.where(on_d, np.maximum(dehum, MIN_STAGE), 0.0) * eq.has_dehum
        # the interlock again after the guard (a guard-held cooling stage beats fresh heating)
        heat = np.where(cool > 0, 0.0, heat)
        hum = np.where(dehum > 0, 0.0, hum)
        self.after(heat, cool, hum, dehum)
        a = np.zeros((self.n, len(ACTION_NAMES)))
        a[:, A_HEAT], a[:, A_COOL], a[:, A_DEHUM], a[:, A_HUM] = heat, cool, dehum, hum
        a[:, A_LIGHT] = tg.light_frac
        co2 = np.asarray(obs["co2_ppm"], dtype=float)
        outdoor_air = fan > 0.05
        a[:, A_CO2] = np.where(np.isnan(tg.co2_ppm) | outdoor_air, 0.0,
                             np.clip((np.nan_to_num(tg.co2_ppm) - co2) / 200.0, 0.0, 1.0))
        a[:, A_FAN] = np.where(eq.has_vent, 0.0, fan)
        a[:, A_VENT] = np.where(eq.has_vent, np.minimum(
            np.where(econ, np.minimum(1.0, 2.0 * u_cool), 0.0), tg.vent_max), 0.0)
        night_cold = (~tg.is_day) & (float(obs["t_out_c"]) < t_ok - 5.0)  # type: ignore[arg-type]
        screen = np.where(np.isnan(tg.screen_close), night_cold.astype(float), tg.screen_close)
        a[:, A_SCREEN] = np.where(eq.has_screen, screen, 0.0)
        a[:, A_IRR] = tg.irrigation_frac
        if self._off is not None:
            a[self._off] = 0.0
        a = self.failsafe.step(obs, np.clip(a, 0.0, 1.0))
        return a


class BaselinePolicy(_ZonePolicy):
    """Conventional static-setpoint control; choices in the module docstring.

    ``deadbands = (db_t_k, db_rh_pct)`` [K], [%RH] replaces the default half-widths (1.5 K,
    3 %RH; the study's frontier sweep); where a recipe stage cannot hold that band inside its
    bounds the zone's deadband is narrowed there and :attr:`band_notes` lists each case
    (:mod:`twin.control.bands`)."""

    name = "baseline"

    def setpoints(self, obs, tg: ZoneTargets) -> tuple[Array, Array]:
        b = self.bands(tg)
        return nominal_setpoints(tg, box=(b.t_lo, b.t_hi, b.rh_lo, b.rh_hi))

    def economiser_ok(self, obs, tg: ZoneTargets) -> BoolArray:
        """Fixed dry-bulb high limit (ASHRAE 90.1-2019 Table 6.5.1.1.3), outdoor below indoor."""
        t_out = float(obs["t_out_c"])  # type: ignore[arg-type]
        t_air = np.asarray(obs["t_air_c"], dtype=float)
        return (t_out < self.eq.econ_high_limit_c) & (t_out < t_air - 1.0)


class CascadePolicy(_ZonePolicy):
    """Cascading VPD control on the twin: decomposition outer loop, PID inner loops.

    Parameters
    ----------
    facility, gains, zone_ids, control_period_s, lights_on_local_h
        As for :class:`BaselinePolicy`.
    outer_period_s : float
        Outer-loop period [s] (>= 3 control periods; default 900 s, module notes).
    vpd_float : bool
        Use the energy-optimal decomposition (True) or the baseline's fixed nominal setpoints
        (False; ablation of the "VPD float" mechanism).
    economiser : {"differential", "dry_bulb"}
        Outdoor-air logic: the cascade's (cooler and no wetter) or the baseline's (ablation).
    precool : PreCooling or None
        Predictive pre-cooling / load shifting (:mod:`twin.control.precool`); None = off.
    forecast : callable, optional
        ``forecast(horizon_s=...) -> dict`` (e.g. ``FacilityEnv.forecast``) for pre-cooling.
    nn_tuning : bool
        Replace the cooling loop's fixed relay gains by the 7-3-3 self-tuner (eqs. 12-13),
        gains bounded to the relay gains ± 50 % (Sec. III-D), η = 0.02 (the value measured in
        ``docs/control.md`` not to worsen tracking). One scalar tuner per zone (slower).
    cost_model : {"paper", "twin"}
        How the decomposition prices a setpoint: ``"paper"`` the α coefficients of eq. (6)
        (:func:`twin.control.decomposition.energy_coefficients`, the paper's method, unchanged);
        ``"twin"`` the steady HVAC power the zone's balances need to hold each candidate on the
        iso-VPD line (:mod:`twin.control.twin_cost`: lamp and solar gains, transpiration,
        economiser, dehumidifier reheat, COP at the current outdoor conditions) - the
        ``cascade-twin-cost`` controller of the study.
    """

    name = "cascade"

    def __init__(
        self,
        facility,
        *,
        gains: LoopGains,
        zone_ids: list[str] | None = None,
        control_period_s: float = 60.0,
        lights_on_local_h: float = 19.0,
        outer_period_s: float = 900.0,
        vpd_float: bool = True,
        economiser: Literal["differential", "dry_bulb"] = "differential",
        precool: PreCooling | None = None,
        forecast=None,
        nn_tuning: bool = False,
        cost_model: Literal["paper", "twin"] = "paper",
        deadbands: tuple[float, float] | None = None,
    ) -> None:
        super().__init__(facility, gains=gains, zone_ids=zone_ids,
                         control_period_s=control_period_s, lights_on_local_h=lights_on_local_h,
                         deadbands=deadbands)
        if cost_model not in ("paper", "twin"):
            raise DomainError(f"cost_model: expected 'paper' or 'twin', found {cost_model!r}")
        self.cost_model = cost_model
        self.twin_cost = None
        if cost_model == "twin":
            from twin.control.twin_cost import TwinCostModel

            self.twin_cost = TwinCostModel(facility, self.zone_ids, has_econ=self.eq.has_econ)
            self.name = "cascade-twin-cost"
        if outer_period_s < 3.0 * control_period_s:
            raise DomainError(
                f"outer_period_s: expected >= 3 x control_period_s = {3 * control_period_s:g} s "
                f"(cascade bandwidth separation), found {outer_period_s:g} s"
            )
        if economiser not in ("differential", "dry_bulb"):
            raise DomainError(
                f"economiser: expected 'differential' or 'dry_bulb', found {economiser!r}")
        self.outer_period_s = float(outer_period_s)
        self.vpd_float = bool(vpd_float)
        self.economiser = economiser
        self.precool = precool
        self.forecast = forecast
        self.nn_tuning = bool(nn_tuning)
        self._next_outer = -math.inf
        self._held: tuple[Array, Array] | None = None
        self._held_key: Array | None = None
        self._held_src: tuple | None = None
        self._held_nan = False
        self.solves = 0
        self.infeasible = 0
        self._mode_cool: BoolArray | None = None
        self._mode_dehum: BoolArray | None = None
        self._nn: list[SelfTuningPID] | None = None
        if self.nn_tuning:
            kp, ki, kd = gains.per_sample("cool", dt_s=self.dt_s)
            self._nn = []
            for j in range(self.n):
                k0 = np.array([kp[j], ki[j], kd[j]])
                tuner = NeuralGainTuner(
                    k0=k0, k_max=3.0 * np.maximum(k0, 1e-6), delta_max=0.5 * k0,
                    learning_rate=0.02, plant_sign=-1, direction="reverse",
                    input_scale=[1.0, 1.0, 1.0, 1.0, 30.0, 30.0, 1.0], seed=j)
                self._nn.append(SelfTuningPID(tuner, dt_s=self.dt_s, u_min=0.0, u_max=1.0,
                                              direction="reverse"))

    def nn_cool(self, sp: Array, t_air: Array) -> Array:
        """Cooling-loop outputs of the per-zone self-tuning PIDs."""
        assert self._nn is not None
        return np.array([c.step(float(s), float(t)) for c, s, t in zip(self._nn, sp, t_air,
                                                                        strict=True)])

    def setpoints(self, obs, tg: ZoneTargets) -> tuple[Array, Array]:
        t = float(obs["time_s"])  # type: ignore[arg-type]
        src = (tg.vpd_kpa, tg.t_min_c, tg.t_max_c, tg.rh_min_pct, tg.rh_max_pct)
        h = self._held_src
        if h is not None and not self._held_nan and src[0] is h[0] and src[1] is h[1] \
                and src[2] is h[2] and src[3] is h[3] and src[4] is h[4]:
            # the runtime handed over the very arrays of the last period (it never writes to
            # them): the key is unchanged without comparing it
            key, changed = self._held_key, False
        else:
            key = np.concatenate(src)
            changed = self._held_key is None or not np.array_equal(key, self._held_key)
            self._held_nan = bool(np.isnan(key).any())
        self._held_src = src
        if not self.vpd_float:
            t_sp, rh_sp = nominal_setpoints(tg, box=self._box(tg))
        elif self._held is None or t >= self._next_outer or changed:
            t_air = np.asarray(obs["t_air_c"], dtype=float)
            rh = np.asarray(obs["rh_pct"], dtype=float)
            t_cur = np.where(np.isfinite(t_air), t_air, 0.5 * (tg.t_min_c + tg.t_max_c))
            rh_cur = np.where(np.isfinite(rh), rh, 0.5 * (tg.rh_min_pct + tg.rh_max_pct))
            price = float(obs["price_usd_kwh"])  # type: ignore[arg-type]
            # a recipe bound is a hard limit: the setpoint box keeps the band inside it
            # (twin.control.bands rule 1)
            box = self._box(tg)
            if self.twin_cost is not None:
                res = self._solve_twin(obs, tg, t_cur, price, box)
            else:
                ah, ac, ad, am = energy_coefficients(self.eq, price_usd_kwh=price,
                                                     gas_usd_kwh=self.gas_usd_kwh)
                res = solve_decomposition_air(
                    vpd_target_kpa=tg.vpd_kpa, t_cur_c=t_cur, rh_cur_pct=rh_cur,
                    t_min_c=box[0], t_max_c=box[1], rh_min_pct=box[2], rh_max_pct=box[3],
                    alpha_heat=ah, alpha_cool=ac, alpha_dehum=ad, alpha_hum=am)
            self.solves += self.n
            self.infeasible += int((~res.feasible).sum())
            t_c, rh_c = res.t_c, res.rh_pct
            if not res.feasible.all():
                # no point of the box meets the VPD target: the box corner nearest to it
                # (rule 3), not the solver's clip of T_cur
                t_n, rh_n = nearest_vpd_in_box(tg.vpd_kpa, *box)
                t_c = np.where(res.feasible, t_c, t_n)
                rh_c = np.where(res.feasible, rh_c, rh_n)
            self._held = (t_c, rh_c)
            self._next_outer = t + self.outer_period_s
            t_sp, rh_sp = self._held
        else:
            t_sp, rh_sp = self._held
        self._held_key = key
        pc = self.precool
        # PreCooling.shift_k is np.full(n, plan(t)) (zeros when disabled); a zero shift leaves the
        # setpoints as they are
        off = pc.plan(t, forecast=self.forecast) if pc is not None and pc.enabled else 0.0
        if off != 0.0:
            # the same offset on the same (never written) arrays gives the same setpoints: reuse
            ck = (t_sp, rh_sp, tg.t_min_c, tg.t_max_c, tg.vpd_kpa, tg.rh_min_pct, tg.rh_max_pct)
            c = self._shift_cache
            if type(pc) is PreCooling and c is not None and c[0] == off and all(
                    x is y for x, y in zip(c[1], ck, strict=True)):
                return c[2]
            shift = pc.shift_k(obs, forecast=self.forecast, n=self.n)  # type: ignore[union-attr]
            t_lo, t_hi, rh_lo, rh_hi = self._box(tg)
            t_new = np.clip(t_sp + shift, t_lo, t_hi)
            # keep the VPD target: RH follows T on the constraint curve (eq. 8), in the box
            rh_new = np.clip(rh_for_vpd(t_new, tg.vpd_kpa, check=False), rh_lo, rh_hi)
            t_sp, rh_sp = np.where(shift != 0, t_new, t_sp), np.where(shift != 0, rh_new, rh_sp)
            self._shift_cache = (off, ck, (t_sp, rh_sp))
        return t_sp, rh_sp

    _shift_cache: tuple | None = None

    def _solve_twin(self, obs, tg: ZoneTargets, t_cur: Array, price: float, box):
        """The decomposition under :class:`twin.control.twin_cost.TwinCostModel`: the cheapest
        held (T, RH) on the iso-VPD line within the same margins inside the recipe bounds.
        Solar gain: the observation's GHI for zones with glazing actuators (vents or screens),
        0 for windowless rooms."""
        from twin.control.twin_cost import solve_decomposition_twin

        glazed = self.eq.has_vent | self.eq.has_screen
        ghi = float(obs.get("ghi_w_m2", 0.0)) if hasattr(obs, "get") else 0.0
        return solve_decomposition_twin(
            self.twin_cost, vpd_target_kpa=tg.vpd_kpa, t_cur_c=t_cur,
            t_min_c=box[0], t_max_c=box[1], rh_min_pct=box[2], rh_max_pct=box[3],
            t_out_c=float(obs["t_out_c"]), rh_out_pct=float(obs["rh_out_pct"]),
            light_frac=tg.light_frac, price_usd_kwh=price, gas_usd_kwh=self.gas_usd_kwh,
            solar_w_m2=np.where(glazed, ghi, 0.0), vent_max=tg.vent_max)

    def economiser_ok(self, obs, tg: ZoneTargets) -> BoolArray:
        if self.economiser == "dry_bulb":
            return BaselinePolicy.economiser_ok(self, obs, tg)  # type: ignore[arg-type]
        t_out = float(obs["t_out_c"])  # type: ignore[arg-type]
        rh_out = float(obs["rh_out_pct"])  # type: ignore[arg-type]
        t_air = np.asarray(obs["t_air_c"], dtype=float)
        rh = np.asarray(obs["rh_pct"], dtype=float)
        e_out = saturation_vapour_pressure_kpa(t_out, check=False) * rh_out / 100.0
        e_in = saturation_vapour_pressure_kpa(t_air, check=False) * rh / 100.0
        # refuse outdoor air only where it would push the moisture the wrong way: wetter air
        # into a zone above its RH setpoint, or drier air into a zone already below its band
        too_dry = rh < self.rh_sp - self.bands(tg).db_rh_pct
        moisture_ok = np.where(too_dry, e_out >= e_in, (e_out <= e_in) | (rh < self.rh_sp))
        return (t_out < t_air - 1.0) & moisture_ok

    #: The running loop switches at the setpoint; the waiting one 2 deadbands away.
    symmetric_band = False

    def _box(self, tg: ZoneTargets) -> tuple[Array, Array, Array, Array]:
        """The setpoint box ``(t_lo, t_hi, rh_lo, rh_hi)`` of the zones' current bounds: the
        larger of the deadband and the on/off swing from each bound
        (:mod:`twin.control.bands` rule 1)."""
        b = self.bands(tg)
        return b.t_lo, b.t_hi, b.rh_lo, b.rh_hi

    def loop_setpoints(self, t_sp: Array, rh_sp: Array, t_air: Array, rh: Array,
                       b: ZoneBands) -> Array:
        """Mode-aware inner-loop setpoints: the loop of the zone's current mode (cooling or
        heating, dehumidifying or humidifying) tracks the outer loop's setpoint exactly; the
        opposite loop waits 2 x deadband away (the same total band as the baseline, so the
        two loops cannot fight): below T* for heating while cooling, above RH* for
        dehumidifying while humidifying and vice versa. The mode switches when the opposite
        actuator starts. The caller clips the waiting loop into the recipe bounds
        (:mod:`twin.control.bands` rule 2)."""
        if self._mode_cool is None:
            self._mode_cool = t_air > t_sp
            self._mode_dehum = rh > rh_sp
        mc, md = self._mode_cool, self._mode_dehum
        w_t, w_rh = 2.0 * b.db_t_k, 2.0 * b.db_rh_pct
        return np.concatenate([np.where(mc, t_sp - w_t, t_sp), np.where(mc, t_sp, t_sp + w_t),
                               np.where(md, rh_sp, rh_sp + w_rh),
                               np.where(md, rh_sp - w_rh, rh_sp)])

    def after(self, heat: Array, cool: Array, hum: Array, dehum: Array) -> None:
        assert self._mode_cool is not None and self._mode_dehum is not None
        self._mode_cool = np.where(cool > 0, True, np.where(heat > 0, False, self._mode_cool))
        self._mode_dehum = np.where(dehum > 0, True, np.where(hum > 0, False, self._mode_dehum))

    def coordinate(self, heat: Array, dehum: Array, tg: ZoneTargets, t_air: Array) -> Array:
        """No heating while the dehumidifier runs (its rejected heat warms the room) unless the
        air is within 0.5 K of its lower bound."""
        return np.where((dehum > 0.01) & (t_air > tg.t_min_c + 0.5), 0.0, heat)


def make_zone_policy(
    controller: Literal["baseline", "cascade"],
    facility,
    *,
    zone_ids: list[str] | None = None,
    control_period_s: float = 60.0,
    gains: LoopGains | None = None,
    forecast=None,
    precool: bool = True,
) -> _ZonePolicy:
    """Build a tuned policy by name (for ``canopy twin simulate --controller``).

    Parameters
    ----------
    controller : {"baseline", "cascade"}
    facility : twin.spec.Facility
    zone_ids : list of str, optional
        Zone order of the environment (``FacilityEnv.zone_ids``).
    control_period_s : float
        The environment's control period [s].
    gains : LoopGains, optional
        Relay-tuned gains; default :func:`twin.control.relay.tune_loops` at
        ``control_period_s``.
    forecast : callable, optional
        ``FacilityEnv.forecast`` (pre-cooling of the cascade).
    precool : bool
        Cascade only: enable pre-cooling / load shifting.
    """
    if controller not in ("baseline", "cascade"):
        raise DomainError(f"controller: expected 'baseline' or 'cascade', found {controller!r}")
    g = tune_loops(facility, control_period_s=control_period_s) if gains is None else gains
    if controller == "baseline":
        return BaselinePolicy(facility, gains=g, zone_ids=zone_ids,
                              control_period_s=control_period_s)
    pc = PreCooling(facility.tariff, time_zone=facility.location.time_zone) if precool else None
    return CascadePolicy(facility, gains=g, zone_ids=zone_ids, control_period_s=control_period_s,
                         precool=pc, forecast=forecast,
                         outer_period_s=max(900.0, 3.0 * control_period_s))
