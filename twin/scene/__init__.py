"""MuJoCo facility scene: geometry, actuated mechanisms and ray-cast light.

Build a :class:`SceneLayout` by hand or from a facility spec with
:func:`layout_from_facility`, compile it with :func:`build_scene`, drive vents and screens
with :class:`Mechanisms` and compute per-zone canopy light with :class:`LightModel` (share
one ``MjData`` between the two so light sees the current mechanism positions). Conventions:
``docs/scene.md``.
"""

from twin.scene.facility import layout_from_facility
from twin.scene.layout import (
    Bench,
    EquipmentBody,
    LedFixtures,
    RoofVent,
    SceneLayout,
    Screen,
    SensorSite,
    ZoneLayout,
)
from twin.scene.light import LightModel, LightResult, cosine_hemisphere, sun_vector
from twin.scene.mechanisms import Mechanisms
from twin.scene.mjcf import CanopyPlane, MechanismSpec, Scene, build_scene, mjcf_xml

__all__ = [
    "Bench", "CanopyPlane", "EquipmentBody", "LedFixtures", "LightModel", "LightResult",
    "MechanismSpec", "Mechanisms", "RoofVent", "Scene", "SceneLayout", "Screen", "SensorSite",
    "ZoneLayout", "build_scene", "cosine_hemisphere", "layout_from_facility", "mjcf_xml",
    "sun_vector",
]
