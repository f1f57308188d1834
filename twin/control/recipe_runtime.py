"""Recipe runtime: the stage schedule and the IF/THEN/ELSE rules of a facility's recipes.

Each zone follows its recipe (``twin.spec.Recipe``): the stage in force is read
from the day of the crop cycle (the zone's ``crop.day_at_start`` plus the elapsed days, cycling:
the zones of a facility are in rotation, so a room that finishes a cycle starts the next one),
and day or night from the photoperiod and the local time. The runtime returns, per zone, the
targets the controllers track: VPD target, T and RH bounds, light fraction, CO2 setpoint,
irrigation valve fraction, feed EC, plus the rule adjustments (T / RH offsets, vent and screen
limits).

Lights-on time. The spec gives the photoperiod, not its clock position. The light period starts
at ``lights_on_local_h`` (default 19:00 local) and lasts ``photoperiod_h``. Running the lights
at night is the usual practice of indoor farms on time-of-use tariffs (the lamps are the largest
load, and their heat is cheaper to remove at night); with 19:00 an 18 h photoperiod ends at
13:00 and a 12 h one at 07:00, both outside the Nevada 13-19 h on-peak window. Both controllers
of the study use the same schedule, so the choice does not bias the comparison.

Rules. A rule's condition is parsed by a small recursive-descent parser (no ``eval``) over the
whitelist :data:`twin.spec.recipe.RULE_VARIABLES`:

.. code-block:: text

    expr    := and_expr ("or" and_expr)*
    and_expr:= not_expr ("and" not_expr)*
    not_expr:= "not" not_expr | "(" expr ")" | operand OP operand
    operand := NAME | NUMBER          OP := < <= > >= == !=

and evaluated element-wise over zones (numpy). When several rules set the same action key
they combine as documented in :func:`combine_actions`: scales multiply, offsets add (then
clipped to the L3 guardrail range of :data:`twin.spec.recipe.RULE_ACTIONS`), set-points and
limits take the last rule's value. A rule whose condition is false applies its ``else`` branch
if it has one.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from twin import psychro
from twin.control.fast import irrigation_fraction
from twin.errors import SpecError
from twin.spec.recipe import RULE_ACTIONS, RULE_VARIABLES, Recipe, Rule

__all__ = [
    "CompiledRule",
    "RecipeRuntime",
    "RuleExpr",
    "ZoneTargets",
    "combine_actions",
    "compile_condition",
    "nominal_setpoints",
]

Array = NDArray[np.float64]
_TOKEN = re.compile(
    r"\s*(?:(?P<num>-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?|-?\.\d+(?:[eE][-+]?\d+)?)"
    r"|(?P<op><=|>=|==|!=|<|>)|(?P<par>[()])|(?P<name>[A-Za-z_][A-Za-z0-9_]*))"
)
_OPS: dict[str, Callable[[Array, Array], NDArray[np.bool_]]] = {
    "<": np.less, "<=": np.less_equal, ">": np.greater, ">=": np.greater_equal,
    "==": np.equal, "!=": np.not_equal,
}
_KEYWORDS = {"and", "or", "not"}
#: How repeated action keys combine (see :func:`combine_actions`).
_SCALE_KEYS = {"light_scale", "irrigation_scale"}
_OFFSET_KEYS = {"t_offset_c", "rh_offset_pct", "ec_offset_ms_cm"}


def _tokenize(text: str) -> list[tuple[str, str]]:
    pos, out = 0, []
    text = text.rstrip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None or m.end() == pos:
            raise SpecError(
                f"rule condition: expected a name, number, comparison or parenthesis at "
                f"position {pos}, found {text[pos:pos + 10]!r} in {text!r}"
            )
        kind = m.lastgroup
        assert kind is not None
        val = m.group(kind)
        if kind == "name" and val in _KEYWORDS:
            kind = val
        out.append((kind, val))
        pos = m.end()
    return out


class RuleExpr:
    """A parsed condition: ``evaluate(variables) -> bool array``; :attr:`names` lists its inputs.

    Built by :func:`compile_condition`; a tree of closures, never ``eval``.
    """

    def __init__(self, fn: Callable[[Mapping[str, Array]], NDArray[np.bool_]],
                 names: frozenset[str], text: str) -> None:
        self._fn = fn
        self.names = names
        self.text = text

    def evaluate(self, variables: Mapping[str, Array | float]) -> NDArray[np.bool_]:
        """Evaluate over arrays (broadcast) of the variables; missing names raise SpecError."""
        missing = sorted(self.names - set(variables))
        if missing:
            raise SpecError(f"rule {self.text!r}: expected values for {missing}, found none")
        arrs = {k: np.asarray(variables[k], dtype=float) for k in self.names}
        return np.asarray(self._fn(arrs), dtype=bool)


def compile_condition(text: str) -> RuleExpr:
    """Parse a rule condition (grammar in the module docstring) into a :class:`RuleExpr`.

    Raises
    ------
    SpecError
        Unknown variable (not in ``RULE_VARIABLES``), syntax error, or trailing input.
    """
    toks = _tokenize(text)
    pos = 0
    names: set[str] = set()

    def peek() -> str | None:
        return toks[pos][0] if pos < len(toks) else None

    def take(kind: str) -> str:
        nonlocal pos
        if peek() != kind:
            found = toks[pos][1] if pos < len(toks) else "end of text"
            raise SpecError(f"rule condition {text!r}: expected {kind!r}, found {found!r}")
        pos += 1
        return toks[pos - 1][1]

    def operand() -> Callable[[Mapping[str, Array]], Array]:
        kind = peek()
        if kind == "num":
            v = float(take("num"))
            return lambda env, v=v: np.float64(v)  # type: ignore[misc]
        if kind == "name":
            n = take("name")
            if n not in RULE_VARIABLES:
                raise SpecError(
                    f"rule condition {text!r}: expected a variable among "
                    f"{sorted(RULE_VARIABLES)}, found {n!r}"
                )
            names.add(n)
            return lambda env, n=n: env[n]  # type: ignore[misc]
        found = toks[pos][1] if pos < len(toks) else "end of text"
        raise SpecError(f"rule condition {text!r}: expected a variable or number, found {found!r}")

    def atom() -> Callable[[Mapping[str, Array]], NDArray[np.bool_]]:
        if peek() == "not":
            take("not")
            inner = atom()
            return lambda env: np.logical_not(inner(env))
        if peek() == "par" and toks[pos][1] == "(":
            take("par")
            inner = expr()
            if peek() != "par" or toks[pos][1] != ")":
                found = toks[pos][1] if pos < len(toks) else "end of text"
                raise SpecError(f"rule condition {text!r}: expected ')', found {found!r}")
            take("par")
            return inner
        left = operand()
        op = take("op")
        right = operand()
        f = _OPS[op]
        return lambda env: f(left(env), right(env))

    def and_expr() -> Callable[[Mapping[str, Array]], NDArray[np.bool_]]:
        parts = [atom()]
        while peek() == "and":
            take("and")
            parts.append(atom())
        if len(parts) == 1:
            return parts[0]
        return lambda env: np.logical_and.reduce([p(env) for p in parts])

    def expr() -> Callable[[Mapping[str, Array]], NDArray[np.bool_]]:
        parts = [and_expr()]
        while peek() == "or":
            take("or")
            parts.append(and_expr())
        if len(parts) == 1:
            return parts[0]
        return lambda env: np.logical_or.reduce([p(env) for p in parts])

    if not toks:
        raise SpecError("rule condition: expected an expression, found an empty string")
    fn = expr()
    if pos != len(toks):
        raise SpecError(
            f"rule condition {text!r}: unexpected {toks[pos][1]!r} after the expression")
    return RuleExpr(fn, frozenset(names), text)


@dataclass(frozen=True)
class CompiledRule:
    """A recipe rule with its parsed condition."""

    condition: RuleExpr
    then: Mapping[str, float]
    else_: Mapping[str, float] | None

    @classmethod
    def from_rule(cls, rule: Rule) -> "CompiledRule":
        """Compile a validated ``twin.spec.Rule``."""
        return cls(compile_condition(rule.if_), dict(rule.then),
                   None if rule.else_ is None else dict(rule.else_))


def _neutral(key: str) -> float:
    if key in _SCALE_KEYS:
        return 1.0
    if key in _OFFSET_KEYS:
        return 0.0
    return math.nan  # "not set": the controller keeps its own value


def combine_actions(
    rules: list[CompiledRule], variables: Mapping[str, Array], *, n: int
) -> dict[str, Array]:
    """Evaluate ``rules`` in order over ``n`` zones and combine their actions.

    Scales (``light_scale``, ``irrigation_scale``) multiply, offsets (``t_offset_c``,
    ``rh_offset_pct``, ``ec_offset_ms_cm``) add, and both are clipped to the guardrail range
    of ``RULE_ACTIONS``; other keys (set-points and limits) take the value of the last rule that
    sets them, NaN where none does.

    Returns
    -------
    dict of str to ndarray, shape (n,)
        One entry per key of ``RULE_ACTIONS``.
    """
    out = {k: np.full(n, _neutral(k)) for k in RULE_ACTIONS}
    for r in rules:
        cond = np.broadcast_to(r.condition.evaluate(variables), (n,))
        for branch, mask in ((r.then, cond), (r.else_, ~cond)):
            if not branch:
                continue
            for k, v in branch.items():
                if k in _SCALE_KEYS:
                    out[k] = np.where(mask, out[k] * v, out[k])
                elif k in _OFFSET_KEYS:
                    out[k] = np.where(mask, out[k] + v, out[k])
                else:
                    out[k] = np.where(mask, v, out[k])
    for k in _SCALE_KEYS | _OFFSET_KEYS:
        lo, hi = RULE_ACTIONS[k]
        out[k] = np.clip(out[k], lo, hi)
    return out


@dataclass(frozen=True)
class ZoneTargets:
    """Per-zone targets for one control period (arrays of shape (n_zones,)).

    Attributes
    ----------
    is_day : ndarray of bool
        Lights-on period.
    stage : ndarray of int
        Index of the stage in force in the zone's recipe (-1: a zone without a recipe).
    day_of_stage : ndarray
        Days since the stage began [day].
    vpd_kpa : ndarray
        VPD target (day or night) [kPa].
    t_min_c, t_max_c : ndarray
        Temperature bounds after the rule offset [degC].
    rh_min_pct, rh_max_pct : ndarray
        RH bounds after the rule offset [%].
    t_offset_c, rh_offset_pct : ndarray
        Rule offsets applied [K], [%RH].
    light_frac : ndarray
        LED output fraction (PPFD target / installed PPFD, times the rule scale; 0 at night).
    co2_ppm : ndarray
        CO2 setpoint during the light period [ppm] (NaN at night: no enrichment).
    irrigation_frac : ndarray
        Valve duty over the control period [-].
    ec_ms_cm : ndarray
        Feed EC target [mS/cm] (= dS/m).
    vent_max : ndarray
        Largest vent / outdoor-air fraction allowed [-] (1 when no rule limits it).
    screen_close : ndarray
        Screen position requested by a rule [-] (NaN: controller decides).
    """

    is_day: NDArray[np.bool_]
    stage: NDArray[np.int64]
    day_of_stage: Array
    vpd_kpa: Array
    t_min_c: Array
    t_max_c: Array
    rh_min_pct: Array
    rh_max_pct: Array
    t_offset_c: Array
    rh_offset_pct: Array
    light_frac: Array
    co2_ppm: Array
    irrigation_frac: Array
    ec_ms_cm: Array
    vent_max: Array
    screen_close: Array


class RecipeRuntime:
    """Stage schedule and rules for every zone of a facility.

    Parameters
    ----------
    facility : twin.spec.Facility
        Zones with recipes follow them. A zone without a recipe is held in its own
        ``setpoints`` band (:class:`twin.spec.ZoneSetpoints`: fixed T and RH bounds, no lights,
        CO2, irrigation or feed; :attr:`band` marks these zones) or, with
        ``conditioned = false``, left alone (:attr:`conditioned` is False; its targets are the
        ones of an empty band and the controllers send it no actions). A zone that says neither
        is a :class:`SpecError` naming the fields to add.
    lights_on_local_h : float
        Local clock hour at which the light period starts [h] (module notes: default 19).
    control_period_s : float
        Control period [s]; irrigation events are converted to a valve duty over it.
    zone_ids : sequence of str, optional
        Zone order of the arrays (default: the facility order).

    Notes
    -----
    Irrigation: event k of a day starts ``first_event_h + k * interval_h`` after lights-on and
    delivers ``volume_l_m2`` per m² of canopy (floor area x planted fraction x tiers), times the
    rule's ``irrigation_scale``; the valve is open for volume / valve flow
    (valves x flow per valve of the zone's irrigation equipment). Installed PPFD = sum of fixture
    power x efficacy x 0.9 utilisation / canopy area (the same utilisation as the physics
    default, DLC layout practice).
    """

    def __init__(
        self,
        facility,
        *,
        lights_on_local_h: float = 19.0,
        control_period_s: float = 60.0,
        zone_ids: list[str] | None = None,
    ) -> None:
        if not (0.0 <= lights_on_local_h < 24.0):
            raise SpecError(f"lights_on_local_h: expected in [0, 24), found {lights_on_local_h!r}")
        if not control_period_s > 0:
            raise SpecError(f"control_period_s: expected > 0, found {control_period_s!r}")
        ids = [z.id for z in facility.zones] if zone_ids is None else list(zone_ids)
        self.zone_ids = ids
        self.lights_on_local_h = float(lights_on_local_h)
        self.control_period_s = float(control_period_s)
        zones = [facility.zone(i) for i in ids]
        #: the zone's recipe; None for a zone held in its setpoints band or left unconditioned
        self.recipes: list[Recipe | None] = []
        self.rules: list[list[CompiledRule]] = []
        compiled: dict[str, list[CompiledRule]] = {}
        n = len(zones)
        self.day_at_start = np.zeros(n)
        self.canopy_m2 = np.zeros(n)
        self.ppfd_installed = np.zeros(n)
        self.irr_flow_l_s = np.zeros(n)
        #: zones the controllers act on (False: ``conditioned = false``)
        self.conditioned = np.ones(n, dtype=bool)
        #: zones held in their own setpoints band (no recipe)
        self.band = np.zeros(n, dtype=bool)
        # band bounds; an RH bound not given is out of reach (the loop never acts)
        self.band_t_min_c = np.full(n, np.nan)
        self.band_t_max_c = np.full(n, np.nan)
        self.band_rh_min_pct = np.full(n, np.nan)
        self.band_rh_max_pct = np.full(n, np.nan)
        for i, z in enumerate(zones):
            if z.recipe is None:
                self.recipes.append(None)
                self.rules.append([])
                sp = z.setpoints
                if sp is None and z.conditioned:
                    raise SpecError(
                        f"zone {z.id!r}: expected a recipe, a [setpoints] table (t_min_c, t_max_c, "
                        f"optional rh_min_pct, rh_max_pct) or conditioned = false for a zone "
                        f"without a crop; found none of them (docs/facility-spec.md)")
                self.conditioned[i] = z.conditioned
                self.band[i] = sp is not None
                # an unconditioned zone gets a harmless 15-30 degC band (its actions are zeroed)
                self.band_t_min_c[i] = sp.t_min_c if sp is not None else 15.0
                self.band_t_max_c[i] = sp.t_max_c if sp is not None else 30.0
                self.band_rh_min_pct[i] = (sp.rh_min_pct if sp is not None and sp.rh_min_pct
                                           is not None else -100.0)
                self.band_rh_max_pct[i] = (sp.rh_max_pct if sp is not None and sp.rh_max_pct
                                           is not None else 200.0)
                continue
            rec = facility.recipes[z.recipe]
            self.recipes.append(rec)
            if rec.id not in compiled:
                compiled[rec.id] = [CompiledRule.from_rule(r) for r in rec.rules]
            self.rules.append(compiled[rec.id])
            if z.crop is not None:
                self.day_at_start[i] = z.crop.day_at_start
                self.canopy_m2[i] = z.floor_area_m2 * z.crop.planted_fraction * z.geometry.tiers
            ppf = sum(e.count * e.power_w * e.efficacy_umol_j for e in z.equipment
                      if e.type == "led")
            self.ppfd_installed[i] = 0.9 * ppf / self.canopy_m2[i] if self.canopy_m2[i] > 0 else 0.0
            self.irr_flow_l_s[i] = sum(e.count * e.valves * e.flow_l_min_per_valve / 60.0
                                       for e in z.equipment if e.type == "irrigation")
        # group zones by recipe for vectorised rule evaluation
        self._groups: dict[str, NDArray[np.int64]] = {}
        for i, rec in enumerate(self.recipes):
            if rec is None:
                continue
            self._groups.setdefault(rec.id, np.empty(0, dtype=np.int64))
            self._groups[rec.id] = np.append(self._groups[rec.id], i)
        self._start_s: float | None = None
        self._stage_key: int | None = None
        self._rule_next = -math.inf

    @property
    def n_zones(self) -> int:
        """Number of zones."""
        return len(self.zone_ids)

    def reset(self, *, start_s: float | None = None) -> None:
        """Set (or clear, to take the next call's time) the time of day 0 [UTC epoch s]."""
        self._start_s = start_s
        self._stage_key = None
        self._rule_next = -math.inf

    _FIELDS = ("vpd_day_kpa", "vpd_night_kpa", "t_min_c", "t_max_c", "rh_min_pct",
               "rh_max_pct", "photoperiod_h", "ppfd_umol_m2_s", "co2_ppm", "ec_ms_cm")

    def _stage_arrays(self, day_cycle: Array) -> dict[str, Array]:
        """Stage index, day of stage, stage fields and irrigation events per zone.

        The stage boundaries of each recipe and each zone's fields and events per stage are
        worked out once (:meth:`_stage_row`); an hourly call only locates the stages."""
        n = self.n_zones
        n_ev = max((s.irrigation.events_per_day for r in self.recipes if r is not None
                    for s in r.stages), default=0)
        m = max(n_ev, 1)
        rows, evs, durs, stage, dos = [], [], [], [], []
        for i, rec in enumerate(self.recipes):
            if rec is None:
                rows.append(self._band_row(i))
                evs.append([math.nan] * m)
                durs.append(0.0)
                stage.append(-1.0)
                dos.append(0.0)
                continue
            d = float(day_cycle[i])
            accs, ends = self._stage_bounds(rec)
            k = len(rec.stages) - 1
            acc = accs[-1]  # past every stage: the last one, counted from the cycle's end
            for j, end in enumerate(ends):
                if d < end:
                    k, acc = j, accs[j]
                    break
            vals, ev, du = self._stage_row(i, k, m)
            rows.append(vals)
            evs.append(ev)
            durs.append(du)
            stage.append(float(k))
            dos.append(d - acc)
        cols = np.array(rows, dtype=float).reshape(n, len(self._FIELDS)).T.copy()
        out: dict[str, Array] = dict(zip(self._FIELDS, cols))
        out["stage"] = np.array(stage, dtype=float)
        out["dos"] = np.array(dos, dtype=float)
        out["events_h"] = np.array(evs, dtype=float).reshape(n, m)  # type: ignore[assignment]
        out["event_dur_h"] = np.array(durs, dtype=float)
        return out

    def _stage_bounds(self, rec: Recipe) -> tuple[list[float], list[float]]:
        """Cumulative start of each stage and its end [day] (summed in stage order)."""
        memo = self.__dict__.setdefault("_bounds_memo", {})
        if rec.id not in memo:
            accs, ends, acc = [], [], 0.0
            for st in rec.stages:
                accs.append(acc)
                ends.append(acc + st.duration_days)
                acc += st.duration_days
            accs.append(acc)
            memo[rec.id] = (accs, ends)
        return memo[rec.id]

    def _stage_row(self, i: int, k: int, m: int) -> tuple[list[float], list[float], float]:
        """Zone ``i`` in stage ``k``: the stage fields, ``m`` event times [h] (NaN-padded) and
        the event duration [h]."""
        memo = self.__dict__.setdefault("_row_memo", {})
        key = (i, k, m)
        if key not in memo:
            st = self.recipes[i].stages[k]
            vals = [float(getattr(st, f)) for f in self._FIELDS]
            ev = np.full(m, np.nan)
            du = 0.0
            sch = st.irrigation
            if sch.events_per_day > 0 and self.irr_flow_l_s[i] > 0:
                ev[: sch.events_per_day] = sch.first_event_h + sch.interval_h * np.arange(
                    sch.events_per_day)
                du = sch.volume_l_m2 * self.canopy_m2[i] / self.irr_flow_l_s[i] / 3600.0
            memo[key] = (vals, ev.tolist(), float(du))
        return memo[key]

    def _band_row(self, i: int) -> list[float]:
        """Stage fields of a zone without a recipe: its band, never a light period, no CO2 or
        feed; the VPD target is the one at the middle of the band (it only keeps the
        decomposition finite: the controllers hold such a zone at the band's edges)."""
        t_mid = 0.5 * (self.band_t_min_c[i] + self.band_t_max_c[i])
        rh_lo = max(self.band_rh_min_pct[i], 0.0)
        rh_hi = min(self.band_rh_max_pct[i], 100.0)
        vpd = float(psychro.vpd_air_kpa(t_mid, 0.5 * (rh_lo + rh_hi), check=False))
        vals = {"vpd_day_kpa": vpd, "vpd_night_kpa": vpd, "t_min_c": self.band_t_min_c[i],
                "t_max_c": self.band_t_max_c[i], "rh_min_pct": rh_lo, "rh_max_pct": rh_hi,
                "photoperiod_h": 0.0, "ppfd_umol_m2_s": 0.0, "co2_ppm": math.nan,
                "ec_ms_cm": math.nan}
        return [float(vals[f]) for f in self._FIELDS]

    #: Rules are evaluated every this many seconds (the edge rule engine's period) and their
    #: actions held in between [s].
    rule_period_s = 300.0

    def _rule_actions(
        self, obs: Mapping[str, object], *, local_h: float, dos: Array
    ) -> dict[str, Array]:
        n = self.n_zones
        if self._rule_plan is None:
            # every rule once, with the mask of the zones whose recipe has it (None: all zones).
            # Conditions are element-wise, so evaluating them over all zones and applying the
            # actions under the mask gives each zone what evaluating its group alone gives; the
            # groups are disjoint, so their order does not matter, and the neutral values lie
            # inside the guardrail ranges, so clipping zones no rule touched changes nothing.
            plan = []
            for idx in self._groups.values():
                mask = np.zeros(n, dtype=bool)
                mask[idx] = True
                for r in self.rules[int(idx[0])]:
                    plan.append((r, None if mask.all() else mask))
            self._rule_plan = plan
            self._rule_names = frozenset().union(*(r.condition.names for r, _ in plan))
            # shared by every evaluation: the actions below replace arrays, never write into them
            self._neutral_acts = {k: np.full(n, _neutral(k)) for k in RULE_ACTIONS}
        acts = dict(self._neutral_acts)
        if not self._rule_plan:
            return acts
        variables: dict[str, Array] = {k: self._variable(k, obs, local_h=local_h, dos=dos)
                                       for k in self._rule_names}
        conds: dict[str, NDArray[np.bool_]] = {}
        touched: set[str] = set()
        for r, mask in self._rule_plan:
            cond = conds.get(r.condition.text)
            if cond is None:
                cond = r.condition.evaluate(variables)
                if cond.shape != (n,):
                    cond = np.broadcast_to(cond, (n,))
                conds[r.condition.text] = cond
            for branch, m in ((r.then, cond), (r.else_, None)):
                if not branch:
                    continue
                if m is None:
                    m = ~cond
                if mask is not None:
                    m = m & mask
                for k, v in branch.items():  # as in combine_actions
                    if k in _SCALE_KEYS:
                        acts[k] = np.where(m, acts[k] * v, acts[k])
                    elif k in _OFFSET_KEYS:
                        acts[k] = np.where(m, acts[k] + v, acts[k])
                    else:
                        acts[k] = np.where(m, v, acts[k])
                    touched.add(k)
        for k in (_SCALE_KEYS | _OFFSET_KEYS) & touched:
            lo, hi = RULE_ACTIONS[k]
            acts[k] = np.minimum(np.maximum(acts[k], lo), hi)  # np.clip's own definition
        return acts

    _rule_plan: list | None = None

    def _variable(self, name: str, obs: Mapping[str, object], *, local_h: float,
                  dos: Array) -> Array:
        """One rule variable of :data:`twin.spec.recipe.RULE_VARIABLES` over all zones."""
        n = self.n_zones
        if name in self._OBS_ZONE:
            a = np.asarray(obs[self._OBS_ZONE[name]], dtype=float)
            return 100.0 * a if name == "vwc_pct" else a
        if name in self._OBS_SITE:
            return np.full(n, float(obs[self._OBS_SITE[name]]))  # type: ignore[arg-type]
        if name == "hour":
            return np.full(n, local_h)
        assert name == "day_of_stage", name
        return dos

    _OBS_ZONE = {"t_air_c": "t_air_c", "rh_pct": "rh_pct", "vpd_kpa": "vpd_air_kpa",
                 "co2_ppm": "co2_ppm", "ppfd_umol_m2_s": "ppfd_umol_m2_s", "vwc_pct": "vwc_m3_m3"}
    _OBS_SITE = {"outdoor_t_c": "t_out_c", "outdoor_rh_pct": "rh_out_pct", "ghi_w_m2": "ghi_w_m2",
                 "price_usd_kwh": "price_usd_kwh"}

    def _stage_now(self, obs: Mapping[str, object]) -> tuple[float, float, dict[str, Array]]:
        """Time, local hour and the stage arrays for ``obs`` (the stage re-read every simulated
        hour; the first call sets day 0). Shared by :meth:`targets` and :meth:`targets_reference`."""
        t = float(obs["time_s"])  # type: ignore[arg-type]
        if self._start_s is None:
            self._start_s = t
            self._stage_key = None
            self._rule_next = -math.inf
        local_h = float(obs["local_hour"]) % 24.0  # type: ignore[arg-type]
        key = int((t - self._start_s) // 3600.0)
        if key != self._stage_key:
            elapsed_d = (t - self._start_s) / 86400.0
            day_cycle = np.array([(self.day_at_start[i] + elapsed_d) % rec.cycle_days
                                  if rec is not None else 0.0
                                  for i, rec in enumerate(self.recipes)])
            self._v = self._stage_arrays(day_cycle)
            self._stage_key = key
        return t, local_h, self._v

    def targets(self, obs: Mapping[str, object]) -> ZoneTargets:
        """Targets for the control period that starts at ``obs["time_s"]``.

        Parameters
        ----------
        obs : mapping
            The environment observation (``time_s`` [UTC epoch s], ``local_hour`` [h, may be
            fractional], zone arrays ``t_air_c``, ``rh_pct``, ``vpd_air_kpa``, ``co2_ppm``,
            ``ppfd_umol_m2_s``, ``vwc_m3_m3``; scalars ``t_out_c``, ``rh_out_pct``, ``ghi_w_m2``,
            ``price_usd_kwh``).

        Notes
        -----
        The stage is re-read every simulated hour and the rules every :attr:`rule_period_s`.
        Targets other than the irrigation duty are held until the stage hour, the rule actions
        or day/night change, and the whole object is returned again while nothing changed
        (its arrays are shared between periods and must not be written to);
        :meth:`targets_reference` recomputes everything on every call.
        """
        n = self.n_zones
        t, local_h, v = self._stage_now(obs)
        if t >= self._rule_next:
            new = self._rule_actions(obs, local_h=local_h, dos=v["dos"])
            old = getattr(self, "_acts", None)
            # the same actions to the bit keep the held targets (and their identity, which the
            # cascade's setpoint cache keys on)
            if old is None or any(new[k].tobytes() != old[k].tobytes() for k in new):
                self._acts = new
                self._cache = None
            self._rule_next = t + self.rule_period_s
        acts = self._acts
        since_on_h = (local_h - self.lights_on_local_h) % 24.0
        is_day = since_on_h < v["photoperiod_h"]
        # every target but the irrigation duty depends only on the stage, the rule actions and
        # day/night: computed when one of them changes, held otherwise (the arrays are never
        # written to after they are made, so sharing them between periods is safe)
        c = self._cache
        day_key = is_day.tobytes()
        if c is None or c[0] is not v or c[1] != day_key:
            c = self._cache = (v, day_key, self._fixed_targets(v, acts, is_day))
            self._last = None
        f = c[2]
        irr_frac = np.empty(n)
        irrigation_fraction(since_on_h, self.control_period_s / 3600.0, v["events_h"],
                            f["dur_h"], is_day, irr_frac)
        last = self._last
        if last is not None and last[0] == irr_frac.tobytes():
            return last[1]  # nothing changed since the last period: the same (frozen) targets
        tg = ZoneTargets(
            is_day=is_day, stage=f["stage"], day_of_stage=v["dos"], vpd_kpa=f["vpd"],
            t_min_c=f["t_min"], t_max_c=f["t_max"], rh_min_pct=f["rh_min"], rh_max_pct=f["rh_max"],
            t_offset_c=acts["t_offset_c"], rh_offset_pct=acts["rh_offset_pct"],
            light_frac=f["light"], co2_ppm=f["co2"], irrigation_frac=irr_frac, ec_ms_cm=f["ec"],
            vent_max=f["vent_max"], screen_close=acts["screen_close_fraction"],
        )
        self._last = (irr_frac.tobytes(), tg)
        return tg

    _cache: tuple | None = None
    _last: tuple | None = None

    def _fixed_targets(self, v: dict, acts: dict, is_day: NDArray[np.bool_]) -> dict:
        """The targets :meth:`targets_reference` computes that do not change within a stage
        hour, a rule period and a day or night (all but the irrigation duty)."""
        n = self.n_zones
        t_off, rh_off = acts["t_offset_c"], acts["rh_offset_pct"]
        frac_ppfd = np.divide(v["ppfd_umol_m2_s"], self.ppfd_installed,
                              out=np.zeros(n), where=self.ppfd_installed > 0)
        co2_rule = acts["co2_setpoint_ppm"]
        co2_sp = np.where(np.isnan(co2_rule), v["co2_ppm"], co2_rule)
        return {
            "stage": v["stage"].astype(np.int64),
            "vpd": np.where(is_day, v["vpd_day_kpa"], v["vpd_night_kpa"]),
            "t_min": v["t_min_c"] + t_off, "t_max": v["t_max_c"] + t_off,
            "rh_min": np.clip(v["rh_min_pct"] + rh_off, 0.0, 100.0),
            "rh_max": np.clip(v["rh_max_pct"] + rh_off, 0.0, 100.0),
            "light": np.where(is_day, np.clip(frac_ppfd, 0.0, 1.0) * acts["light_scale"], 0.0),
            "co2": np.where(is_day, co2_sp, np.nan),
            "dur_h": v["event_dur_h"] * acts["irrigation_scale"],
            "ec": v["ec_ms_cm"] + acts["ec_offset_ms_cm"],
            "vent_max": np.where(np.isnan(acts["vent_max_fraction"]), 1.0,
                                 acts["vent_max_fraction"]),
        }

    def targets_reference(self, obs: Mapping[str, object]) -> ZoneTargets:
        """:meth:`targets` computed afresh every call with numpy (the reference the cached,
        compiled :meth:`targets` is tested against). Shares the stage and rule state."""
        n = self.n_zones
        t, local_h, v = self._stage_now(obs)
        if t >= self._rule_next:
            self._acts = self._rule_actions(obs, local_h=local_h, dos=v["dos"])
            self._rule_next = t + self.rule_period_s
            self._cache = None
        acts = self._acts
        since_on_h = (local_h - self.lights_on_local_h) % 24.0
        is_day = since_on_h < v["photoperiod_h"]
        vpd = np.where(is_day, v["vpd_day_kpa"], v["vpd_night_kpa"])
        t_off, rh_off = acts["t_offset_c"], acts["rh_offset_pct"]
        frac_ppfd = np.divide(v["ppfd_umol_m2_s"], self.ppfd_installed,
                              out=np.zeros(n), where=self.ppfd_installed > 0)
        light = np.where(is_day, np.clip(frac_ppfd, 0.0, 1.0) * acts["light_scale"], 0.0)
        co2_rule = acts["co2_setpoint_ppm"]
        co2_sp = np.where(np.isnan(co2_rule), v["co2_ppm"], co2_rule)
        co2_sp = np.where(is_day, co2_sp, np.nan)
        # irrigation valve duty over [since_on, since_on + period): overlap with each event
        per_h = self.control_period_s / 3600.0
        dur = (v["event_dur_h"] * acts["irrigation_scale"])[:, None]
        e0 = v["events_h"]
        with np.errstate(invalid="ignore"):
            ov = np.minimum(since_on_h + per_h, e0 + dur) - np.maximum(since_on_h, e0)
        open_h = np.nansum(np.maximum(ov, 0.0), axis=1)
        irr_frac = np.where(is_day, np.minimum(open_h / per_h, 1.0), 0.0)
        vent_max = np.where(np.isnan(acts["vent_max_fraction"]), 1.0, acts["vent_max_fraction"])
        return ZoneTargets(
            is_day=is_day, stage=v["stage"].astype(np.int64), day_of_stage=v["dos"], vpd_kpa=vpd,
            t_min_c=v["t_min_c"] + t_off, t_max_c=v["t_max_c"] + t_off,
            rh_min_pct=np.clip(v["rh_min_pct"] + rh_off, 0.0, 100.0),
            rh_max_pct=np.clip(v["rh_max_pct"] + rh_off, 0.0, 100.0),
            t_offset_c=t_off, rh_offset_pct=rh_off, light_frac=light, co2_ppm=co2_sp,
            irrigation_frac=irr_frac, ec_ms_cm=v["ec_ms_cm"] + acts["ec_offset_ms_cm"],
            vent_max=vent_max, screen_close=acts["screen_close_fraction"],
        )


def nominal_setpoints(targets: ZoneTargets, *, night_drop_k: float = 2.0,
                      box: tuple | None = None) -> tuple[Array, Array]:
    """Fixed (static) T and RH setpoints that meet the VPD target at the nominal point.

    T_nom = the middle of the T bounds by day, ``night_drop_k`` lower at night; RH_nom =
    RH*(T_nom) of eq. (8) (paper eq. 5 in ``twin.psychro``). Both are clipped into
    ``box = (t_lo, t_hi, rh_lo, rh_hi)``, a controller's setpoint box
    (:func:`twin.control.bands.zone_bands`: its band inside the recipe bounds), or without it
    into the recipe bounds themselves (as the sizing calculation uses it). Returns
    ``(t_sp_c, rh_sp_pct)``.
    """
    if box is None:
        box = (targets.t_min_c, targets.t_max_c, targets.rh_min_pct, targets.rh_max_pct)
    t_lo, t_hi, rh_lo, rh_hi = box
    mid = 0.5 * (targets.t_min_c + targets.t_max_c)
    t_sp = np.clip(np.where(targets.is_day, mid, mid - night_drop_k), t_lo, t_hi)
    rh = psychro.rh_for_vpd(t_sp, targets.vpd_kpa, check=False)
    return t_sp, np.clip(rh, rh_lo, rh_hi)
