"""Growing recipes: stages with climate targets, and IF/THEN/ELSE rules held as data.

A stage's VPD target must be reachable inside its T and RH bounds on the constraint curve of the
paper, eq. (eq:vpd): :math:`VPD = e_s(T)\\,(1 - RH/100)`, with the saturation vapour pressure
of :func:`twin.psychro.saturation_vapour_pressure_kpa`, the Magnus form of Alduchov & Eskridge
(1996) [1]_, :math:`e_s = 0.61094\\,\\exp(17.625 T /
(T + 243.04))` [kPa], T in °C.

Rules are validated, not executed: a condition is ``<variable> <op> <number>`` clauses joined
by ``and`` / ``or``; actions set adjustment keys whose ranges follow the paper's L3 guardrails
(Table "L3 Autonomy Guardrails": temperature ±2 °C, humidity ±5 %, irrigation ±20 %, EC
±0.3 mS/cm; photoperiod and stage transitions may not be modified).

References
----------
.. [1] O. A. Alduchov and R. E. Eskridge, "Improved Magnus form approximation of saturation
   vapor pressure", J. Appl. Meteor. 35 (1996) 601-609, eq. (21).
"""

from __future__ import annotations

import math
import re

import numpy as np
from pydantic import Field, field_validator, model_validator

from twin.psychro import saturation_vapour_pressure_kpa
from twin.spec._base import SpecModel

#: Variables a rule condition may read, with their unit.
RULE_VARIABLES: dict[str, str] = {
    "outdoor_t_c": "°C", "outdoor_rh_pct": "%", "ghi_w_m2": "W/m²", "t_air_c": "°C",
    "rh_pct": "%", "vpd_kpa": "kPa", "co2_ppm": "ppm", "ppfd_umol_m2_s": "µmol/m²/s",
    "vwc_pct": "%", "hour": "h", "day_of_stage": "day", "price_usd_kwh": "USD/kWh",
}
#: Action keys a rule may set, with their allowed range (paper's L3 guardrails where listed).
RULE_ACTIONS: dict[str, tuple[float, float]] = {
    "light_scale": (0.0, 1.0),
    "t_offset_c": (-2.0, 2.0),
    "rh_offset_pct": (-5.0, 5.0),
    "irrigation_scale": (0.8, 1.2),
    "ec_offset_ms_cm": (-0.3, 0.3),
    "co2_setpoint_ppm": (300.0, 1500.0),
    "vent_max_fraction": (0.0, 1.0),
    "screen_close_fraction": (0.0, 1.0),
}
_PROHIBITED = {"photoperiod_h": "photoperiod", "stage": "growth stage transitions"}
_CLAUSE = re.compile(r"^\s*([a-z_][a-z0-9_]*)\s*(<=|>=|==|!=|<|>)\s*(-?\d+(?:\.\d+)?)\s*$")


def parse_condition(text: str) -> list[tuple[str, str, str, float]]:
    """Parse a rule condition into ``(joiner, variable, op, value)`` clauses.

    The first clause's joiner is ``""``. Raises ``ValueError`` naming the bad part.
    """
    tokens = re.split(r"\s+(and|or)\s+", text.strip())
    out: list[tuple[str, str, str, float]] = []
    joiner = ""
    for i, tok in enumerate(tokens):
        if i % 2 == 1:
            joiner = tok
            continue
        m = _CLAUSE.match(tok)
        if not m:
            raise ValueError(
                f"expected a condition '<variable> <op> <number>' (ops < <= > >= == !=, joined "
                f"by and/or); found {tok!r} in {text!r}"
            )
        var, op, num = m.group(1), m.group(2), float(m.group(3))
        if var not in RULE_VARIABLES:
            import difflib

            close = difflib.get_close_matches(var, RULE_VARIABLES, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(
                f"unknown rule variable {var!r}{hint} (expected one of {sorted(RULE_VARIABLES)})"
            )
        out.append((joiner, var, op, num))
    return out


def _check_actions(actions: dict[str, float], where: str) -> None:
    for key, value in actions.items():
        if key in _PROHIBITED:
            raise ValueError(
                f"{where}: {key!r} may not be set by a rule ({_PROHIBITED[key]} modifications are "
                "prohibited by the L3 guardrails)"
            )
        if key not in RULE_ACTIONS:
            import difflib

            close = difflib.get_close_matches(key, RULE_ACTIONS, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(
                f"{where}: unknown action {key!r}{hint} (expected one of {sorted(RULE_ACTIONS)})"
            )
        lo, hi = RULE_ACTIONS[key]
        if not lo <= value <= hi:
            raise ValueError(f"{where}: {key} expected within [{lo}, {hi}]; found {value}")


class Rule(SpecModel):
    """``{if = "outdoor_t_c > 35", then = {light_scale = 0.8}, else = {...}}``."""

    if_: str = Field(alias="if", description="condition over RULE_VARIABLES")
    then: dict[str, float] = Field(min_length=1)
    else_: dict[str, float] | None = Field(None, alias="else")

    @field_validator("if_")
    @classmethod
    def _cond(cls, v: str) -> str:
        parse_condition(v)
        return v

    @model_validator(mode="after")
    def _acts(self) -> "Rule":
        _check_actions(self.then, "then")
        if self.else_ is not None:
            _check_actions(self.else_, "else")
        return self


class IrrigationSchedule(SpecModel):
    """Irrigation events during the light period (dry-back strategy)."""

    events_per_day: int = Field(ge=0, le=48, description="irrigation events per day [-]")
    first_event_h: float = Field(1.0, ge=0, le=24, description="first event after lights-on [h]")
    interval_h: float = Field(1.0, gt=0, le=24, description="time between events [h]")
    volume_l_m2: float = Field(ge=0, le=20, description="water per event per m² of canopy [L/m²]")
    dryback_target_pct: float = Field(
        0.0, ge=0, le=60, description="target overnight VWC dry-back [percentage points]"
    )


class Stage(SpecModel):
    """One recipe stage."""

    name: str = Field(min_length=1)
    duration_days: float = Field(gt=0, le=365, description="stage length [day]")
    vpd_day_kpa: float = Field(ge=0.2, le=3.0, description="day (lights-on) VPD target [kPa]")
    vpd_night_kpa: float = Field(ge=0.2, le=3.0, description="night VPD target [kPa]")
    t_min_c: float = Field(ge=5, le=40, description="lowest allowed air temperature [°C]")
    t_max_c: float = Field(ge=5, le=45, description="highest allowed air temperature [°C]")
    rh_min_pct: float = Field(ge=10, le=100, description="lowest allowed RH [%]")
    rh_max_pct: float = Field(ge=10, le=100, description="highest allowed RH [%]")
    photoperiod_h: float = Field(ge=0, le=24, description="light period [h/day]")
    ppfd_umol_m2_s: float = Field(ge=0, le=2000, description="canopy PPFD target [µmol/m²/s]")
    co2_ppm: float = Field(ge=300, le=2000, description="CO2 setpoint during light [ppm]")
    ec_ms_cm: float = Field(ge=0, le=6, description="feed EC [mS/cm]")
    irrigation: IrrigationSchedule

    @model_validator(mode="after")
    def _feasible(self) -> "Stage":
        if self.t_min_c >= self.t_max_c or self.rh_min_pct >= self.rh_max_pct:
            raise ValueError(
                f"stage {self.name!r}: expected t_min_c < t_max_c and rh_min_pct < rh_max_pct; "
                f"found T [{self.t_min_c}, {self.t_max_c}], RH [{self.rh_min_pct}, {self.rh_max_pct}]"
            )
        t = np.linspace(self.t_min_c, self.t_max_c, 401)
        es = saturation_vapour_pressure_kpa(t, check=False)
        for label, vpd in (("vpd_day_kpa", self.vpd_day_kpa), ("vpd_night_kpa", self.vpd_night_kpa)):
            rh = 100.0 * (1.0 - vpd / es)
            ok = (rh >= self.rh_min_pct - 1e-9) & (rh <= self.rh_max_pct + 1e-9)
            if not ok.any():
                lo = self.vpd_for(t_c=self.t_min_c, rh_pct=self.rh_max_pct)
                hi = self.vpd_for(t_c=self.t_max_c, rh_pct=self.rh_min_pct)
                raise ValueError(
                    f"stage {self.name!r}: {label}={vpd} kPa is not reachable within T "
                    f"[{self.t_min_c}, {self.t_max_c}] °C and RH [{self.rh_min_pct}, "
                    f"{self.rh_max_pct}] %; expected within [{lo:.2f}, {hi:.2f}] kPa"
                )
        return self

    @staticmethod
    def vpd_for(*, t_c: float, rh_pct: float) -> float:
        """Air VPD [kPa] from the paper's eq. (eq:vpd) with Alduchov-Eskridge e_s."""
        return float(saturation_vapour_pressure_kpa(t_c, check=False) * (1.0 - rh_pct / 100.0))


class Recipe(SpecModel):
    """A growing recipe: ordered stages plus rules."""

    id: str = Field(pattern=r"^[a-z0-9][a-z0-9_-]*$")
    crop: str = Field(min_length=1, description="species the recipe is for")
    source: str = Field("", description="reference of the targets")
    stages: list[Stage] = Field(min_length=1)
    rules: list[Rule] = Field(default_factory=list)

    @property
    def cycle_days(self) -> float:
        """Total recipe length [day]."""
        return math.fsum(s.duration_days for s in self.stages)

    def stage_at(self, day: float) -> Stage:
        """The stage in force ``day`` days after the start (the last stage after the end)."""
        if day < 0:
            raise ValueError(f"expected day >= 0; found {day}")
        acc = 0.0
        for s in self.stages:
            acc += s.duration_days
            if day < acc:
                return s
        return self.stages[-1]
