"""Resize the equipment counts of shipped facility specs with twin.physics.sizing.

Run once to regenerate the counts of datasets/facilities/*.toml (``--write``) or to list the
changes (default). For each zone and each failing check, the count of the unit that covers it
is raised to ``ceil(count * required / installed)`` (cooling: the zone's first cooling unit;
heating: its first heating unit or pipe-rail boiler; dehumidification / humidification: its
dehumidifier / humidifier, added from the ``dehu-500pt`` / ``humidifier-ultrasonic-5kg``
templates when the zone has none; ventilation: roof vents), then the zone is sized again,
until every check passes. Counts are never lowered. Prints ``zone, equipment, old -> new``.

    PYTHONPATH=$PWD python scripts/resize_facilities.py datasets/facilities/nevada-desert-40k.toml --write
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import tempfile
from pathlib import Path

from twin.physics.sizing import design_conditions, size_zone
from twin.spec import load_facility

_HVAC = ("heat_pump", "rooftop_unit", "split", "chilled_water")
_ADD = {"dehumidification": ("dehu-500pt", "dehu"), "humidification": ("humidifier-ultrasonic-5kg", "hum")}


def _zone_blocks(text: str) -> list[tuple[int, int]]:
    starts = [m.start() for m in re.finditer(r"^\[\[zones\]\][ \t]*$", text, flags=re.M)]
    return [(s, starts[k + 1] if k + 1 < len(starts) else len(text)) for k, s in enumerate(starts)]


def _block_of(text: str, zone_id: str) -> tuple[int, int]:
    for a, b in _zone_blocks(text):
        if re.search(rf'^id = "{re.escape(zone_id)}"[ \t]*$', text[a:b], flags=re.M):
            return a, b
    raise KeyError(zone_id)


def _set_count(block: str, eq_id: str, n: int) -> str:
    inline = re.compile(r'\{[^{}\n]*\bid = "' + re.escape(eq_id) + r'"[^{}\n]*\}')
    m = inline.search(block)
    if m:
        s = m.group(0)
        s2 = re.sub(r"count = \d+", f"count = {n}", s) if "count =" in s else \
            s.replace(f'id = "{eq_id}"', f'id = "{eq_id}", count = {n}')
        return block[:m.start()] + s2 + block[m.end():]
    parts = re.split(r"(?m)^(?=\[\[zones\.equipment\]\][ \t]*$|\[zones\.)", block)
    for k, part in enumerate(parts):
        if part.startswith("[[zones.equipment]]") and re.search(
                rf'^id = "{re.escape(eq_id)}"[ \t]*$', part, flags=re.M):
            if re.search(r"^count = \d+[ \t]*$", part, flags=re.M):
                parts[k] = re.sub(r"(?m)^count = \d+[ \t]*$", f"count = {n}", part)
            else:
                parts[k] = re.sub(rf'(?m)^(id = "{re.escape(eq_id)}")[ \t]*$', rf"\1\ncount = {n}", part)
            return "".join(parts)
    raise KeyError(eq_id)


def _add_unit(block: str, template: str, eq_id: str, n: int) -> str:
    m = re.search(r"(?m)^equipment = \[\n(.*?)^\]", block, flags=re.S)
    if m:
        line = f'    {{ template = "{template}", id = "{eq_id}", count = {n} }},\n'
        return block[:m.end() - 1] + line + block[m.end() - 1:]
    entry = f'[[zones.equipment]]\ntemplate = "{template}"\nid = "{eq_id}"\ncount = {n}\n\n'
    k = block.find("[zones.sensors]")
    if k < 0:
        return block.rstrip("\n") + "\n\n" + entry
    return block[:k] + entry + block[k:]


def _unit_for(zone, check_name: str):
    eq = zone.equipment
    if check_name == "cooling_sensible":
        c = [e for e in eq if e.type in _HVAC and e.rated_cooling_capacity_w > 0]
    elif check_name == "heating":
        c = [e for e in eq if e.type in _HVAC and e.rated_heating_capacity_w > 0] + \
            [e for e in eq if e.type == "boiler_pipe_heating"]
    elif check_name == "dehumidification":
        c = [e for e in eq if e.type == "dehumidifier"]
    elif check_name == "humidification":
        c = [e for e in eq if e.type == "humidifier"]
    elif check_name == "ventilation":
        c = [e for e in eq if e.type == "roof_vent"]
    else:
        c = []
    return c[0] if c else None


def resize(path: Path) -> tuple[str, list[str]]:
    text = path.read_text()
    orig = load_facility(path)
    design = design_conditions(orig.weather_station)
    changes: dict[tuple[str, str], list] = {}
    tmpdir = Path(tempfile.mkdtemp())
    for z0 in orig.zones:
        for _ in range(12):
            tmp = tmpdir / path.name
            tmp.write_text(text)
            fac = load_facility(tmp)
            zs = size_zone(fac, z0.id, design=design)
            bad = [c for c in zs.checks if not c.ok]
            if not bad:
                break
            zone = fac.zone(z0.id)
            a, b = _block_of(text, z0.id)
            block = text[a:b]
            for c in bad:
                u = _unit_for(zone, c.name)
                if u is None:
                    if c.name not in _ADD:
                        raise SystemExit(f"{path.name} {z0.id}: {c.name} undersized and no unit to scale")
                    tpl, eid = _ADD[c.name]
                    block = _add_unit(block, tpl, eid, 1)
                    changes.setdefault((z0.id, eid), [0, 1, tpl])
                    continue
                per_unit = c.installed / u.count if c.installed > 0 else 0.0
                n = u.count + 1 if per_unit <= 0 else max(u.count + 1, math.ceil(
                    c.required / per_unit - 1e-9))
                block = _set_count(block, u.id, n)
                rec = changes.setdefault((z0.id, u.id), [u.count, n, u.template or u.type])
                rec[1] = n
                if c.name == "cooling_sensible" and u.type == "rooftop_unit":
                    # one economiser per rooftop unit: keep the pairing
                    for e in zone.equipment:
                        if e.type == "economiser" and e.count == u.count:
                            block = _set_count(block, e.id, n)
                            r2 = changes.setdefault((z0.id, e.id), [e.count, n, e.template or e.type])
                            r2[1] = n
            text = text[:a] + block + text[b:]
        else:
            raise SystemExit(f"{path.name} {z0.id}: not sized after 12 rounds")
    lines = [f"{z}: {eid} ({tpl}) count {old} -> {new}" for (z, eid), (old, new, tpl) in changes.items()]
    return text, lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", type=Path)
    ap.add_argument("--write", action="store_true", help="rewrite the files in place")
    a = ap.parse_args(argv)
    for f in a.files:
        text, lines = resize(f)
        print(f"## {f.name}")
        print("\n".join(lines) if lines else "(no change)")
        if a.write:
            f.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
