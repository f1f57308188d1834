"""The default Rerun layout of a facility recording (kept apart from the logging code).

Left: a 3D view of the facility's zone boxes (coloured by VPD deviation from target) over the
alarm text log. Right: one tab per quantity, each a time-series panel of every zone's series of
that quantity. Entity paths are those :mod:`viewer.recording` logs (:func:`entity_paths`).
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["PANEL_QUANTITIES", "default_blueprint", "zone_path", "alarms_path", "facility_path"]

PANEL_QUANTITIES: tuple[tuple[str, str], ...] = (
    ("air_t", "Air temperature [degC]"), ("air_rh", "Relative humidity [%]"), ("vpd", "VPD [kPa]"),
    ("co2", "CO2 [ppm]"), ("ppfd", "PPFD [umol/m2/s]"), ("leaf_t", "Leaf temperature [degC]"),
    ("power", "Electric power [W]"), ("energy", "Electric energy [kWh]"),
)
"""Quantities with a time-series panel, in tab order, and the panel titles."""


def facility_path(facility_id: str) -> str:
    return f"/facility/{facility_id}"


def zone_path(facility_id: str, zone_id: str) -> str:
    return f"/facility/{facility_id}/zone/{zone_id}"


def alarms_path(facility_id: str) -> str:
    return f"/facility/{facility_id}/alarms"


def default_blueprint(facility_id: str, zone_ids: Sequence[str], quantities: Sequence[str]):
    """The default layout (an ``rerun.blueprint.Blueprint``) for a recording of ``zone_ids``
    holding ``quantities`` (panels only for those present; ``vpd`` also shows ``vpd_target``)."""
    import rerun.blueprint as rrb

    fac = facility_path(facility_id)
    panels = []
    have = set(quantities)
    for q, title in PANEL_QUANTITIES:
        if q not in have:
            continue
        if q in ("power", "energy"):  # per equipment class (or circuit) below each zone
            contents = [f"+ {zone_path(facility_id, z)}/{q}/**" for z in zone_ids]
        else:
            contents = [f"+ {zone_path(facility_id, z)}/{q}" for z in zone_ids]
            if q == "vpd":
                contents += [f"+ {zone_path(facility_id, z)}/vpd_target" for z in zone_ids]
        panels.append(rrb.TimeSeriesView(name=title, origin=fac, contents=contents))
    left = rrb.Vertical(
        rrb.Spatial3DView(name="Facility", origin=fac),  # only the boxes are 3D among what is logged
        rrb.TextLogView(name="Alarms", origin=alarms_path(facility_id)),
        row_shares=[3, 1],
    )
    right = rrb.Tabs(*panels) if panels else rrb.TextLogView(name="No series", origin=fac)
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[2, 3]), collapse_panels=False)
