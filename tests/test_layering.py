"""The import graph points one way (docs/architecture.md, "Layout"): twin <- fleet <- backend, viewer
uses twin; inside twin each package imports only packages on a lower layer. Function-level imports
count too (a cycle hidden in a function body is still a cycle), and bench modules do not import
each other. The graph is read from the source with ``ast``, so nothing is imported."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOP = ("twin", "fleet", "backend", "viewer")

#: twin's layers, bottom first; a package may import only packages of a strictly lower layer.
TWIN_LAYERS: dict[str, int] = {
    "errors": 0, "figures": 0,
    "psychro": 1, "telemetry": 1,
    "spec": 2,
    "weather": 3,
    "physics": 4, "scene": 4,
    "sensors": 5,
    "control": 6,
    "sim": 7,
    "fleetgen": 8, "edge": 8, "validation": 8,
    "cli": 9, "whatif": 9, "calibration": 9,
}
#: top-level packages each top-level package may import.
TOP_ALLOWED = {"twin": set(), "fleet": {"twin"}, "backend": {"twin", "fleet"}, "viewer": {"twin"}}


def _modules() -> list[tuple[str, Path]]:
    out = []
    for top in TOP:
        for f in sorted((ROOT / top).rglob("*.py")):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            out.append((".".join(parts), f))
    return out


def _imports(mod: str, path: Path) -> list[tuple[str, int]]:
    """Absolute module names imported anywhere in the file, with their line."""
    is_pkg = path.name == "__init__.py"
    here = mod.split(".") if is_pkg else mod.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.append((name, node.lineno))
    return [(n, ln) for n, ln in found if n.split(".")[0] in TOP]


def _twin_pkg(name: str) -> str | None:
    parts = name.split(".")
    return parts[1] if parts[0] == "twin" and len(parts) > 1 and parts[1] != "__init__" else None


MODULES = _modules()


def test_the_scan_sees_the_project():
    names = {m for m, _ in MODULES}
    assert {"twin.sim.env", "backend.ingest.pipeline", "twin.telemetry.keyspace"} <= names
    assert set(TWIN_LAYERS) >= {_twin_pkg(m) for m in names if _twin_pkg(m)}, "a new twin package needs a layer"


@pytest.mark.parametrize("mod, path", MODULES, ids=[m for m, _ in MODULES])
def test_imports_point_down(mod, path):
    top = mod.split(".")[0]
    src_pkg = _twin_pkg(mod)
    bad = []
    for name, line in _imports(mod, path):
        tgt_top = name.split(".")[0]
        if tgt_top != top:
            if tgt_top not in TOP_ALLOWED[top]:
                bad.append(f"line {line}: {top} may not import {name}")
            continue
        tgt_pkg = _twin_pkg(name)
        if top != "twin" or src_pkg is None or tgt_pkg is None or tgt_pkg == src_pkg:
            continue
        if TWIN_LAYERS[tgt_pkg] >= TWIN_LAYERS[src_pkg]:
            bad.append(f"line {line}: twin.{src_pkg} (layer {TWIN_LAYERS[src_pkg]}) imports {name} "
                       f"(layer {TWIN_LAYERS[tgt_pkg]})")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("mod, path", [(m, p) for m, p in MODULES if p.name == "bench.py"],
                         ids=[m for m, p in MODULES if p.name == "bench.py"])
def test_bench_modules_do_not_call_each_other(mod, path):
    others = [f"line {ln}: {n}" for n, ln in _imports(mod, path) if n.endswith(".bench") and n != mod]
    assert not others, f"{mod} imports another bench module: {others}"


def test_the_rule_catches_an_upward_import(tmp_path):
    """The checker itself: control importing sim, hidden in a function body, is reported."""
    f = tmp_path / "select.py"
    f.write_text("def f():\n    from twin.sim.env import FacilityEnv\n    return FacilityEnv\n")
    names = _imports("twin.control.select", f)
    assert names == [("twin.sim.env", 2)]
    assert TWIN_LAYERS[_twin_pkg(names[0][0])] > TWIN_LAYERS["control"]
