"""The scene classes of D_sim: one table of ids, names, render colours, extrusion heights and social
traversability, shared by the scene builder, the renderer (class-id maps), the auto traversability
labels and the sample tags.

Ids are stable (they are written into class-id PNGs and shards): append new classes, never renumber.
Id 0 is the sky (no hit). Colours are sRGB 0..255, chosen to read as what they are in a rendered frame
(grey sidewalks, dark asphalt, white crosswalk stripes on asphalt, green lawn) while staying distinct.

Heights (metres above the ground plane) say how a blocked map cell is extruded:
    0.0          flat ground, coloured per class;
    > 0          a box of that height (low classes: flower beds, green belts a few cm; walls 2.5 m);
    None         buildings: a seeded height per connected region, within `SceneSpec.building_height_m`.
Social traversability follows the paper's appendix A.2 (`maps.SOCIALLY_TRAVERSABLE`): sidewalks,
crosswalks, plazas, trails, floors are; roads, bike lanes, lawns, flower beds are not.
"""

from __future__ import annotations

from dataclasses import dataclass

from .maps import SOCIALLY_TRAVERSABLE


@dataclass(frozen=True)
class SceneClass:
    """One class: its id in class maps, render colour, extrusion height and social traversability."""

    id: int
    name: str
    rgb: tuple[int, int, int]
    height_m: float | None = 0.0  # 0: ground; > 0: extruded box; None: per-region building height
    traversable: bool = False
    texture: float = 0.06  # amplitude of the procedural texture (fraction of the colour), so SfM finds features


CLASSES: tuple[SceneClass, ...] = (
    SceneClass(0, "sky", (150, 190, 235), None, False, 0.0),
    SceneClass(1, "sidewalk", (170, 168, 160), 0.0, True, 0.08),
    SceneClass(2, "crosswalk", (70, 70, 74), 0.0, True, 0.05),  # asphalt; its stripes are `CROSSWALK_STRIPE_RGB`
    SceneClass(3, "road", (70, 70, 74), 0.0, False, 0.05),
    SceneClass(4, "plaza", (190, 176, 150), 0.0, True, 0.08),
    SceneClass(5, "park_trail", (160, 130, 95), 0.0, True, 0.10),
    SceneClass(6, "pedestrian_street", (180, 160, 140), 0.0, True, 0.08),
    SceneClass(7, "floor", (185, 180, 170), 0.0, True, 0.04),  # indoor floors, and the free cells of plain occupancy maps
    SceneClass(8, "lawn", (80, 140, 60), 0.03, False, 0.12),
    SceneClass(9, "green_belt", (70, 125, 55), 0.05, False, 0.12),
    SceneClass(10, "flower_bed", (150, 90, 110), 0.15, False, 0.15),
    SceneClass(11, "bike_lane", (150, 70, 60), 0.0, False, 0.05),
    SceneClass(12, "water", (60, 100, 150), 0.0, False, 0.03),
    SceneClass(13, "building", (175, 160, 145), None, False, 0.05),
    SceneClass(14, "wall", (200, 195, 185), 2.5, False, 0.04),  # indoor walls, occupied cells of plain maps
    SceneClass(15, "obstacle", (120, 110, 100), 1.0, False, 0.05),
    SceneClass(16, "vegetation", (60, 110, 50), 1.5, False, 0.15),
    SceneClass(17, "unknown", (128, 128, 128), 2.5, False, 0.0),  # unknown cells are walls: never walked into
    SceneClass(18, "person", (200, 60, 60), None, False, 0.0),  # pedestrian proxies; colours vary per instance
    SceneClass(19, "mesh", (160, 160, 160), None, False, 0.0),  # faces of a loaded mesh with no class of its own
    SceneClass(20, "mesh_floor", (160, 160, 160), None, True, 0.0),  # a loaded mesh's walkable floor faces
    SceneClass(21, "staircase", (165, 160, 150), 0.0, True, 0.06),
    SceneClass(22, "vehicle_lane", (70, 70, 74), 0.0, False, 0.05),
    SceneClass(23, "footpath", (170, 168, 160), 0.0, True, 0.08),
)
CROSSWALK_STRIPE_RGB = (235, 235, 230)
CROSSWALK_STRIPE_M = 0.5  # zebra bars 0.5 m wide, 0.5 m apart (a common design)
SKY, PERSON, MESH, MESH_FLOOR = 0, 18, 19, 20
BY_NAME: dict[str, SceneClass] = {c.name: c for c in CLASSES}
BY_ID: dict[int, SceneClass] = {c.id: c for c in CLASSES}
# Names a legend may use for a class of this table.
ALIASES = {"stairs": "staircase", "indoor_floor": "floor", "walkway": "footpath", "car_lane": "vehicle_lane",
           "bus_lane": "vehicle_lane", "ornamental_lawn": "lawn"}
TRAVERSABLE_IDS: tuple[int, ...] = tuple(c.id for c in CLASSES if c.traversable)

assert all(c.id == i for i, c in enumerate(CLASSES)), "class ids must be their index"
assert all((c.name in SOCIALLY_TRAVERSABLE) == c.traversable for c in CLASSES if c.id not in (0, 19, 20)), \
    "traversability must agree with maps.SOCIALLY_TRAVERSABLE"


def lookup(name: str) -> SceneClass | None:
    """The class of a legend name (normalised as `maps.load_semantic` does), or None when unknown."""
    key = name.strip().lower().replace(" ", "_").replace("-", "_")
    return BY_NAME.get(ALIASES.get(key, key))
