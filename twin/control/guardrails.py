"""Recipe guardrails: validate a recipe before it is used (the edge on every received recipe,
the backend before it proposes or applies one, the MPC on every setpoint it issues). In
``twin.control`` because the controllers below the edge use the same limits.

Three layers, checked in order; the first failure is the reason of the rejection:

1. the recipe model :class:`twin.spec.Recipe` (schema, ranges, VPD reachable within the T/RH
   bounds, rule actions within the paper's L3 ranges);
2. the facility's operator envelope :class:`Guardrails` (absolute limits on setpoints);
3. with ``autonomy="L3"`` and a current recipe, the paper's L3 autonomy guardrails (Table
   "L3 Autonomy Guardrails"): temperature ±2 °C and humidity ±5 % from the current recipe,
   irrigation volume ±20 %, EC ±0.3 mS/cm, photoperiod and growth-stage transitions (stage names
   and durations) unchanged. With ``autonomy="L4"`` (an operator-approved recipe) only 1 and 2.

The default envelope values are operator-defined in the paper; ours are conservative defaults
for leafy greens and fruiting crops, to be overridden per facility.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import ValidationError

from twin.spec.recipe import Recipe

Autonomy = Literal["L3", "L4"]


@dataclass(frozen=True)
class Guardrails:
    """Operator envelope and autonomy level of an edge.

    Parameters
    ----------
    t_min_c, t_max_c : float
        Lowest / highest air-temperature bound a stage may set [°C].
    rh_min_pct, rh_max_pct : float
        Lowest / highest RH bound a stage may set [%].
    co2_max_ppm : float
        Highest CO2 setpoint [ppm].
    ppfd_max_umol_m2_s : float
        Highest PPFD target [µmol/m²/s].
    ec_max_ms_cm : float
        Highest feed EC [mS/cm].
    autonomy : {"L3", "L4"}
        L3 additionally bounds changes against the current recipe (paper's L3 table).
    l3_t_c, l3_rh_pct, l3_irrigation_frac, l3_ec_ms_cm : float
        The L3 bounds: ±2 °C, ±5 % RH, ±20 % volume, ±0.3 mS/cm (paper, Table "L3 Autonomy
        Guardrails").
    """

    t_min_c: float = 12.0
    t_max_c: float = 35.0
    rh_min_pct: float = 30.0
    rh_max_pct: float = 95.0
    co2_max_ppm: float = 1500.0
    ppfd_max_umol_m2_s: float = 1500.0
    ec_max_ms_cm: float = 4.0
    autonomy: Autonomy = "L4"
    l3_t_c: float = 2.0
    l3_rh_pct: float = 5.0
    l3_irrigation_frac: float = 0.20
    l3_ec_ms_cm: float = 0.3


@dataclass(frozen=True)
class RecipeDecision:
    """Outcome of :func:`check_recipe`; :meth:`ack` is the ``canopy/<facility>/ack`` payload."""

    accepted: bool
    reason: str
    recipe_id: str | None
    recipe: Recipe | None

    def ack(self, *, facility_id: str, t_ns: int) -> dict[str, Any]:
        """``{"accepted", "reason", "recipe_id", "facility_id", "t_ns"}``."""
        return {
            "accepted": self.accepted, "reason": self.reason, "recipe_id": self.recipe_id,
            "facility_id": facility_id, "t_ns": int(t_ns),
        }


def _reject(reason: str, recipe_id: str | None) -> RecipeDecision:
    return RecipeDecision(accepted=False, reason=reason, recipe_id=recipe_id, recipe=None)


def check_recipe(
    payload: bytes | str | dict[str, Any] | Recipe,
    *,
    current: Recipe | None = None,
    guardrails: Guardrails | None = None,
) -> RecipeDecision:
    """Validate a recipe received by the edge (see module docstring for the layers).

    Parameters
    ----------
    payload : bytes, str, dict or Recipe
        The recipe as JSON (UTF-8), a parsed dict, or a model.
    current : Recipe, optional
        The recipe in force (needed for the L3 change bounds).
    guardrails : Guardrails, optional
        Defaults to :class:`Guardrails()`.

    Returns
    -------
    RecipeDecision
        ``accepted`` with reason ``"ok"``, or rejected with the first violated rule phrased as
        "expected ..., found ...".
    """
    g = guardrails or Guardrails()
    recipe_id: str | None = None
    if isinstance(payload, Recipe):
        recipe = payload
    else:
        if isinstance(payload, (bytes, bytearray, str)):
            try:
                data = json.loads(payload)
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                return _reject(f"expected a JSON recipe object, found unparseable data ({exc})", None)
        else:
            data = payload
        if not isinstance(data, dict):
            return _reject(f"expected a JSON recipe object, found {type(data).__name__}", None)
        rid = data.get("id")
        recipe_id = rid if isinstance(rid, str) else None
        try:
            recipe = Recipe.model_validate(data)
        except ValidationError as exc:
            first = exc.errors()[0]
            loc = ".".join(str(x) for x in first["loc"]) or "recipe"
            return _reject(f"invalid recipe at {loc}: {first['msg']}", recipe_id)
    recipe_id = recipe.id
    for s in recipe.stages:
        where = f"stage {s.name!r}"
        checks = (
            (s.t_min_c >= g.t_min_c, f"{where}: t_min_c expected >= {g.t_min_c} °C (guardrail), found {s.t_min_c}"),
            (s.t_max_c <= g.t_max_c, f"{where}: t_max_c expected <= {g.t_max_c} °C (guardrail), found {s.t_max_c}"),
            (s.rh_min_pct >= g.rh_min_pct, f"{where}: rh_min_pct expected >= {g.rh_min_pct} % (guardrail), found {s.rh_min_pct}"),
            (s.rh_max_pct <= g.rh_max_pct, f"{where}: rh_max_pct expected <= {g.rh_max_pct} % (guardrail), found {s.rh_max_pct}"),
            (s.co2_ppm <= g.co2_max_ppm, f"{where}: co2_ppm expected <= {g.co2_max_ppm} ppm (guardrail), found {s.co2_ppm}"),
            (s.ppfd_umol_m2_s <= g.ppfd_max_umol_m2_s,
             f"{where}: ppfd_umol_m2_s expected <= {g.ppfd_max_umol_m2_s} (guardrail), found {s.ppfd_umol_m2_s}"),
            (s.ec_ms_cm <= g.ec_max_ms_cm, f"{where}: ec_ms_cm expected <= {g.ec_max_ms_cm} mS/cm (guardrail), found {s.ec_ms_cm}"),
        )
        for ok, reason in checks:
            if not ok:
                return _reject(reason, recipe_id)
    if g.autonomy == "L3" and current is not None:
        reason = _l3_violation(recipe, current, g)
        if reason:
            return _reject(reason, recipe_id)
    return RecipeDecision(accepted=True, reason="ok", recipe_id=recipe_id, recipe=recipe)


def _l3_violation(new: Recipe, old: Recipe, g: Guardrails) -> str:
    """First violation of the paper's L3 change bounds, or ``""``."""
    old_plan = [(s.name, s.duration_days) for s in old.stages]
    new_plan = [(s.name, s.duration_days) for s in new.stages]
    if old_plan != new_plan:
        return (
            f"L3: growth stage transitions may not be modified; expected stages {old_plan}, "
            f"found {new_plan}"
        )
    for a, b in zip(old.stages, new.stages):
        w = f"L3 stage {b.name!r}"
        if b.photoperiod_h != a.photoperiod_h:
            return f"{w}: photoperiod may not be modified; expected {a.photoperiod_h} h, found {b.photoperiod_h} h"
        for key, lim, unit in (("t_min_c", g.l3_t_c, "°C"), ("t_max_c", g.l3_t_c, "°C"),
                               ("rh_min_pct", g.l3_rh_pct, "%"), ("rh_max_pct", g.l3_rh_pct, "%"),
                               ("ec_ms_cm", g.l3_ec_ms_cm, "mS/cm")):
            va, vb = getattr(a, key), getattr(b, key)
            if abs(vb - va) > lim + 1e-9:
                return f"{w}: {key} expected within ±{lim} {unit} of {va}, found {vb}"
        va, vb = a.irrigation.volume_l_m2, b.irrigation.volume_l_m2
        if abs(vb - va) > g.l3_irrigation_frac * va + 1e-12:
            return (
                f"{w}: irrigation volume_l_m2 expected within ±{g.l3_irrigation_frac:.0%} of {va}, "
                f"found {vb}"
            )
    return ""
