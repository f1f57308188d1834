"""Load facility specifications from TOML.

``load_facility(path)`` reads a facility TOML file, resolves equipment ``template = "..."``
references from the template library (``datasets/facilities/equipment-templates.toml``;
keys given in the facility override the template's, nested tables merge key by key), pulls the
recipes its zones name from the recipe library (``datasets/facilities/recipes.toml``) and
validates the result. Every failure is a :class:`twin.errors.SpecError` whose message names the
file, the field path (``zones[2].equipment[0].capacity_l_day``), the allowed range and the value
found.
"""

from __future__ import annotations

import copy
import difflib
import tomllib
import types
import typing
from pathlib import Path
from typing import Any

import annotated_types
from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo

from twin.errors import SpecError
from twin.spec.equipment import EQUIPMENT_TYPES
from twin.spec.facility import Facility
from twin.spec.recipe import Recipe

DATA_DIR = Path(__file__).resolve().parents[2] / "datasets" / "facilities"
DEFAULT_TEMPLATES = DATA_DIR / "equipment-templates.toml"
DEFAULT_RECIPES = DATA_DIR / "recipes.toml"


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as exc:
        raise SpecError(f"expected a TOML file at {str(path)!r}; found none") from exc
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path}: expected valid TOML; found a syntax error: {exc}") from exc


def _unwrap(ann: Any) -> Any:
    while True:
        origin = typing.get_origin(ann)
        if origin is typing.Annotated:
            ann = typing.get_args(ann)[0]
            continue
        if origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(ann) if a is not type(None)]
            if len(args) == 1:
                ann = args[0]
                continue
        return ann


def _walk(root: type[BaseModel], loc: tuple[Any, ...]) -> tuple[str, FieldInfo | None]:
    """Human path for a pydantic ``loc`` and the FieldInfo it ends on (None if unknown)."""
    ann: Any = root
    info: FieldInfo | None = None
    path = ""
    for item in loc:
        ann = _unwrap(ann)
        origin = typing.get_origin(ann)
        if isinstance(item, int) and origin in (list, tuple):
            path += f"[{item}]"
            args = typing.get_args(ann)
            ann = args[0] if args else Any
            info = None
            continue
        if origin is dict:
            path += f"[{item!r}]" if not isinstance(item, str) else f".{item}"
            ann = typing.get_args(ann)[1]
            info = None
            continue
        if origin in (typing.Union, types.UnionType):
            members = {
                getattr(m.model_fields.get("type"), "default", None): m
                for m in typing.get_args(ann)
                if isinstance(m, type) and issubclass(m, BaseModel)
            }
            if item in members:  # discriminator tag: not part of the user's path
                ann = members[item]
                continue
            path += f".{item}"
            ann, info = Any, None
            continue
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            fields = ann.model_fields
            name = item
            if item not in fields:
                for fname, finfo in fields.items():
                    if finfo.alias == item:
                        name = fname
                        break
            if name in fields:
                info = fields[name]
                ann = info.annotation
                path += f".{item}" if path else str(item)
                continue
        path += f".{item}" if path and not isinstance(item, int) else (
            f"[{item}]" if isinstance(item, int) else str(item)
        )
        ann, info = Any, None
    return path or "(top level)", info


def _range_text(info: FieldInfo | None) -> str:
    if info is None:
        return ""
    lo = hi = ""
    for m in info.metadata:
        if isinstance(m, annotated_types.Ge):
            lo = f"{m.ge} <= "
        elif isinstance(m, annotated_types.Gt):
            lo = f"{m.gt} < "
        elif isinstance(m, annotated_types.Le):
            hi = f" <= {m.le}"
        elif isinstance(m, annotated_types.Lt):
            hi = f" < {m.lt}"
    text = f"allowed {lo}x{hi}" if (lo or hi) else ""
    if info.description:
        text = f"{text} ({info.description})" if text else f"({info.description})"
    return text


def format_validation_error(
    exc: ValidationError, *, root: type[BaseModel], source: str
) -> str:
    """One line per error: ``source: path: message; allowed range; found value``."""
    lines = [f"{source}: invalid {root.__name__} specification ({exc.error_count()} error(s))"]
    for err in exc.errors(include_url=False):
        path, info = _walk(root, tuple(err["loc"]))
        msg = err["msg"].removeprefix("Value error, ")
        rng = _range_text(info)
        found = err.get("input")
        found_txt = "" if isinstance(found, dict) else f"; found {found!r}"
        lines.append(f"  {path}: {msg}" + (f"; {rng}" if rng else "") + found_txt)
    return "\n".join(lines)


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def load_templates(path: str | Path = DEFAULT_TEMPLATES) -> dict[str, dict[str, Any]]:
    """Read and validate the equipment template library.

    The file holds ``[templates.<name>]`` tables with a ``type`` key and the datasheet fields
    (without ``id``). Each template is validated as its equipment model.
    """
    path = Path(path)
    data = _read_toml(path)
    unknown = set(data) - {"templates"}
    if unknown:
        raise SpecError(f"{path}: expected only a 'templates' table; found keys {sorted(unknown)}")
    templates = data.get("templates", {})
    for name, tpl in templates.items():
        kind = tpl.get("type")
        if kind not in EQUIPMENT_TYPES:
            close = difflib.get_close_matches(str(kind), EQUIPMENT_TYPES, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise SpecError(
                f"{path}: templates.{name}.type: expected one of {sorted(EQUIPMENT_TYPES)}{hint}; "
                f"found {kind!r}"
            )
        model = EQUIPMENT_TYPES[kind]
        try:
            model.model_validate({"id": "template", "template": name, **tpl})
        except ValidationError as exc:
            raise SpecError(
                format_validation_error(exc, root=model, source=f"{path}: templates.{name}")
            ) from None
    return templates


def load_recipes(path: str | Path = DEFAULT_RECIPES) -> dict[str, Recipe]:
    """Read the recipe library: ``[[recipes]]`` tables, returned by id."""
    path = Path(path)
    data = _read_toml(path)
    out: dict[str, Recipe] = {}
    for i, raw in enumerate(data.get("recipes", [])):
        try:
            rec = Recipe.model_validate(raw)
        except ValidationError as exc:
            raise SpecError(
                format_validation_error(exc, root=Recipe, source=f"{path}: recipes[{i}]")
            ) from None
        if rec.id in out:
            raise SpecError(f"{path}: recipes[{i}]: expected a unique id; found {rec.id!r} again")
        out[rec.id] = rec
    return out


def resolve_templates(
    data: dict[str, Any], *, templates: dict[str, dict[str, Any]], source: str = "<dict>"
) -> dict[str, Any]:
    """Return a copy of facility ``data`` with equipment ``template`` references expanded."""
    data = copy.deepcopy(data)
    for zi, zone in enumerate(data.get("zones", []) or []):
        if not isinstance(zone, dict):
            continue
        for ei, entry in enumerate(zone.get("equipment", []) or []):
            if not isinstance(entry, dict) or "template" not in entry:
                continue
            name = entry["template"]
            if name not in templates:
                close = difflib.get_close_matches(str(name), templates, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise SpecError(
                    f"{source}: zones[{zi}].equipment[{ei}].template: unknown template "
                    f"{name!r}{hint} (expected one of {sorted(templates)})"
                )
            zone["equipment"][ei] = _deep_merge(templates[name], entry)
    return data


def facility_from_dict(
    data: dict[str, Any],
    *,
    templates: dict[str, dict[str, Any]] | None = None,
    recipes: dict[str, Recipe] | None = None,
    source: str = "<dict>",
) -> Facility:
    """Validate a facility given as a (TOML-shaped) dict; see :func:`load_facility`."""
    templates = load_templates() if templates is None else templates
    recipes = load_recipes() if recipes is None else recipes
    data = resolve_templates(data, templates=templates, source=source)
    own = data.get("recipes", {})
    if isinstance(own, dict):
        wanted = {z.get("recipe") for z in data.get("zones", []) if isinstance(z, dict)}
        merged = {k: v for k, v in recipes.items() if k in wanted}
        merged.update(own)
        data["recipes"] = merged
    try:
        return Facility.model_validate(data)
    except ValidationError as exc:
        raise SpecError(format_validation_error(exc, root=Facility, source=source)) from None


def load_facility(
    path: str | Path,
    *,
    templates_path: str | Path | None = None,
    recipes_path: str | Path | None = None,
) -> Facility:
    """Load and validate a facility TOML file.

    Parameters
    ----------
    path : str or Path
        Facility TOML file.
    templates_path : str or Path, optional
        Equipment template library; default ``datasets/facilities/equipment-templates.toml``.
    recipes_path : str or Path, optional
        Recipe library; default ``datasets/facilities/recipes.toml``.

    Returns
    -------
    Facility

    Raises
    ------
    twin.errors.SpecError
        On unreadable TOML, unknown templates or keys, or any validation failure; the message
        names the field path, the allowed range and the value found.
    """
    path = Path(path)
    data = _read_toml(path)
    return facility_from_dict(
        data,
        templates=load_templates(templates_path or DEFAULT_TEMPLATES),
        recipes=load_recipes(recipes_path or DEFAULT_RECIPES),
        source=str(path),
    )
