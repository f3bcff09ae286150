"""Render scenes of D_sim: triangle meshes in the map frame with a class, an instance and a colour per face.

Frames: the scene's world is the map frame (metres, x east, y north, z up); the ground or floor lies at
`floor_z_m` (0 for map scenes). Vertices are float32, as open3d casts them: keep map origins within about
10 km of zero (float32 resolves ~1 mm there, ~6 cm at 10^6 m: put UTM maps' origin offsets elsewhere).

**From a map** (`scene_from_map`; map_server YAML, semantic legend, MovingAI):
- *Classes per cell.* Semantic maps: each legend class by name -> `classes.lookup(name)`; a legend
  `render: {rgb, height_m}` entry overrides the class's colour and height. A name outside the class
  table needs a `render` entry with both keys (else `MapError`): it renders with them and takes the id
  of `floor` (traversable) or `obstacle` (not) in class maps. Plain maps (map_server, MovingAI): free
  cells -> `SceneSpec.free_as` (default `floor`), occupied and unknown cells -> `SceneSpec.unknown_as`
  (default `unknown`: 2.5 m walls). For a street look use `free_as="sidewalk", unknown_as="building"`.
- *Ground.* One quad (2 triangles, faces 0 and 1) at z = 0 under the whole map. Its colour and class
  come from `Ground`: a texel raster of `texels_per_cell` x `texels_per_cell` texels per map cell
  (round(resolution / `texel_m`), at least 1, fewer when the raster would pass `MAX_GROUND_TEXELS`),
  so texel edges fall on cell edges and the colour edges on the class edges. Texel colour: the cell's
  class colour times (1 + amplitude x value noise), the amplitude being the class's `texture`
  (`classes.py`; 0 with `SceneSpec.texture` off). Crosswalk cells get zebra bars
  (`classes.CROSSWALK_STRIPE_RGB`, `CROSSWALK_STRIPE_M` wide and apart) parallel to each 8-connected
  crosswalk component's long axis (its principal axis: the walking direction of a crosswalk that spans
  a road), the bar pattern centred on the component's centroid. Stripe texels stay class `crosswalk`.
- *Extrusion.* Blocked cells with a height > 0 become merged boxes: cells of one (class, colour,
  instance, height) are grouped into rectangles (runs along rows, merged down identical runs) for the
  tops; walls are emitted only on cell edges between a cell and a lower neighbour (or the map's edge),
  from the neighbour's height to the cell's, merged along each edge line. Heights: the class's
  `height_m`, or the legend's; buildings (height None) get one seeded uniform height in
  `SceneSpec.building_height_m` per 8-connected region, and their faces' instance is the region number
  (1, 2, ... in scan order), their colour a seeded tint (0.85-1.1) of the class colour. Every face of a
  map scene winds outward.
- *Texture.* Tops are raster faces: the renderer colours them, like the ground, from the texel under the
  hit (so a lawn's top carries the lawn's texture, a roof the building's). Walls are split into tiles
  of `WALL_TILE_M` (those under `WALL_TILE_MIN_M` tall stay whole), each tile its own shade, 1 +
  amplitude x (half a smooth value-noise field, half seeded per-tile jitter): texture at no per-pixel
  cost. The city's walls come to a few 10^4 triangles.
- *Sky.* A vertical gradient from `sky_horizon_rgb` (at and below the horizon) to `sky_top_rgb`
  (straight up), linear in the sine of the ray's elevation.

**From a mesh file** (`load_mesh_scene`): see its docstring. Deterministic: same inputs and seed, same
arrays, byte for byte.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import yaml
from annotated_types import Interval
from scipy.ndimage import find_objects
from scipy.ndimage import label as label_regions

from ..config import NonNegativeFloat, PositiveFloat, Seed, raise_problems
from ..errors import MapError, SceneError
from ..io import meshes
from ..manifest import sha256_file
from . import classes
from .maps import DEFAULT_LIMITS, MapLimits, OccupancyMap, load_map, read_utf8

Channel = Annotated[int, Interval(ge=0, le=255)]
RGB = tuple[Channel, Channel, Channel]

WALL_TILE_M = 2.0  # walls are split into tiles of this size, each its own shade: texture without per-pixel work
WALL_TILE_MIN_M = 0.5  # walls lower than this (lawn and flower-bed edges) stay whole
MAX_GROUND_TEXELS = 40_000_000  # ~160 MB as the renderer's packed raster: beyond it texels get coarser
NOISE_TILE = 1024  # texels a side of the periodic value-noise tile (51 m at 5 cm): a power of two
NOISE_OCTAVES = ((64, 0.45), (16, 0.3), (4, 0.17), (2, 0.08))  # (lattice period in texels, weight)
BUILDING_TINT = (0.85, 1.1)
SKIN_RGB = (205, 160, 130)
FLOOR_MAX_TILT_DEG = 20.0  # faces whose normal is within this of vertical can be floor
FLOOR_LARGE_SHARE = 0.2  # the floor: the lowest horizontal area of at least this share of the largest one
DEFAULT_FLAT_RGB = meshes.DEFAULT_RGB
FLAG_MISSING_TEXTURE = "missing_texture_flat_colour"
FLAG_NO_FLOOR = "no_floor_found"
FLAT, VERTEX, TEXTURE = 0, 1, 2  # `Scene.face_source` values


@dataclass(frozen=True)
class SceneSpec:
    """How scenes are built from maps and meshes (a section of the render stage's config)."""

    building_height_m: tuple[PositiveFloat, PositiveFloat] = (6.0, 30.0)  # seeded uniform per connected region
    texel_m: PositiveFloat = 0.05  # ground texture cell (world metres) for map scenes
    texture: bool = True  # procedural value-noise texture on ground and walls, so SfM-like features exist
    sky_top_rgb: RGB = (110, 160, 225)
    sky_horizon_rgb: RGB = (200, 220, 240)
    unknown_as: str = "unknown"  # class of occupied/unknown cells of plain maps (walls 2.5 m)
    free_as: str = "floor"  # class of free cells of plain occupancy maps (ROS map_server, MovingAI)
    seed: Seed = 0
    # mesh -> occupancy (occupancy_from_scene)
    slice_band_m: tuple[NonNegativeFloat, PositiveFloat] = (0.1, 1.8)  # above the floor: anything here blocks
    floor_tolerance_m: PositiveFloat = 0.05

    def __post_init__(self) -> None:
        problems: list[tuple[str, str]] = []
        lo, hi = self.building_height_m
        if not 0 < lo <= hi <= 1000:
            problems.append(("building_height_m", f"({lo}, {hi}): need 0 < low <= high <= 1000 m"))
        if not 0 < self.texel_m <= 10:
            problems.append(("texel_m", f"{self.texel_m}: need 0 < texel_m <= 10 m"))
        for name in ("sky_top_rgb", "sky_horizon_rgb"):
            rgb = getattr(self, name)
            if len(rgb) != 3 or not all(0 <= int(v) <= 255 for v in rgb):
                problems.append((name, f"{rgb} is not (r, g, b) in 0..255"))
        for name in ("unknown_as", "free_as"):
            if classes.lookup(getattr(self, name)) is None:
                problems.append((name, f"'{getattr(self, name)}' is not a scene class; known: "
                                       f"{', '.join(c.name for c in classes.CLASSES)}"))
        b0, b1 = self.slice_band_m
        if not 0 <= b0 < b1:
            problems.append(("slice_band_m", f"({b0}, {b1}): need 0 <= low < high (metres above the floor)"))
        if not 0 < self.floor_tolerance_m < max(b0, 1e-9) + 1e-12 and self.floor_tolerance_m > 0 and b0 > 0:
            problems.append(("floor_tolerance_m", f"{self.floor_tolerance_m} must be below the band's low edge {b0}"))
        if not self.floor_tolerance_m > 0:
            problems.append(("floor_tolerance_m", f"{self.floor_tolerance_m}: need > 0"))
        if self.seed < 0:
            problems.append(("seed", f"{self.seed}: need a non-negative integer"))
        raise_problems(problems)


@dataclass(frozen=True)
class Ground:
    """The ground of a map scene: class per map cell and colour per texel, looked up by world xy.

    Grids follow the map image: row 0 at the top (north edge in the map's own frame). World (x, y) ->
    map-local (lx, ly) by the map origin and yaw; cell (row, col) = (H - 1 - floor(ly / res), floor(lx / res)).
    """

    class_id: np.ndarray  # [H, W] uint8 class per map cell
    rgb: np.ndarray  # [H*k, W*k, 3] uint8 texels (k = texels_per_cell), unshaded
    resolution_m: float
    texels_per_cell: int
    origin_xy_m: tuple[float, float] = (0.0, 0.0)
    origin_yaw_rad: float = 0.0
    z_m: float = 0.0
    faces: tuple[int, int] = (0, 2)  # [start, stop) of the faces coloured by this raster: the ground quad, the box tops
    # The renderer's shaded, packed copy of the raster by shade factor: renderers of one scene (one per
    # trajectory, with its people added) share it instead of rebuilding ~10^7 texels each.
    cache: dict[float, np.ndarray] = field(default_factory=dict, compare=False, repr=False)

    def __getstate__(self) -> dict[str, Any]:  # pickled to worker processes without the renderer's copy
        return {**self.__dict__, "cache": {}}

    @property
    def texel_m(self) -> float:
        return self.resolution_m / self.texels_per_cell

    def local_xy(self, xy_m: np.ndarray) -> np.ndarray:
        """[N, 2] world (x, y) metres -> [N, 2] map-local metres (from the map's bottom-left corner)."""
        xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
        dx, dy = xy[:, 0] - self.origin_xy_m[0], xy[:, 1] - self.origin_xy_m[1]
        c, s = math.cos(self.origin_yaw_rad), math.sin(self.origin_yaw_rad)
        return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=1)

    def _index(self, xy_m: np.ndarray, size_m: float, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        loc = self.local_xy(xy_m)
        col = np.floor(loc[:, 0] / size_m).astype(np.int64)
        row = shape[0] - 1 - np.floor(loc[:, 1] / size_m).astype(np.int64)
        inside = (row >= 0) & (row < shape[0]) & (col >= 0) & (col < shape[1])
        return np.clip(row, 0, shape[0] - 1), np.clip(col, 0, shape[1] - 1), inside

    def class_at(self, xy_m: np.ndarray) -> np.ndarray:
        """[N] uint8 class id of the ground under world points (`classes.SKY`, 0, outside the map)."""
        r, c, inside = self._index(xy_m, self.resolution_m, self.class_id.shape)
        return np.where(inside, self.class_id[r, c], classes.SKY).astype(np.uint8)

    def rgb_at(self, xy_m: np.ndarray) -> np.ndarray:
        """[N, 3] uint8 unshaded texel colour under world points (0 outside the map)."""
        r, c, inside = self._index(xy_m, self.texel_m, self.rgb.shape[:2])
        return np.where(inside[:, None], self.rgb[r, c], 0).astype(np.uint8)


@dataclass(frozen=True)
class Scene:
    """Triangles in the map frame with per-face class, instance and colour source (see the module doc).

    Colour of a face, by `face_source` (None: TEXTURE for every face if `uv` and `texture` are set, else
    VERTEX if `vertex_rgb` is, else FLAT): FLAT `face_rgb`; VERTEX `vertex_rgb` interpolated at the hit's
    barycentric coordinates; TEXTURE `texture` looked up (nearest texel, repeating) at the interpolated
    `uv` (v = 0 at the image's bottom row). The raster faces of map scenes (`ground.faces`: the ground
    quad, the box tops) take colour and class from `ground`'s texel under the hit.
    """

    scene_id: str
    vertices: np.ndarray  # [V, 3] float32 world (map frame) metres, z up, ground at floor_z_m
    faces: np.ndarray  # [F, 3] uint32
    face_class: np.ndarray  # [F] uint8 class id (classes.CLASSES)
    face_instance: np.ndarray  # [F] int32: 0 none, k > 0 the object (pedestrian k, building region k)
    face_rgb: np.ndarray | None = None  # [F, 3] uint8 flat colour per face
    vertex_rgb: np.ndarray | None = None  # [V, 3] uint8
    uv: np.ndarray | None = None  # [V, 2] float32 texture coordinates
    texture: np.ndarray | None = None  # [Ht, Wt, 3] uint8
    ground: Ground | None = None
    sky_top_rgb: tuple[int, int, int] = (110, 160, 225)
    sky_horizon_rgb: tuple[int, int, int] = (200, 220, 240)
    floor_z_m: float = 0.0
    bounds_xy_m: tuple[float, float, float, float] | None = None  # where a camera may stand; None: the vertices' extent
    source: dict[str, Any] = field(default_factory=dict)  # kind ("map" | "mesh"), files, map_id, transform, seed ...
    flags: tuple[str, ...] = ()  # e.g. "missing_texture_flat_colour"
    face_source: np.ndarray | None = None  # [F] uint8 FLAT / VERTEX / TEXTURE; None: one source for all (above)
    faces_outward: bool = False  # every face winds outward (map scenes): shading needs no per-pixel side test

    def __post_init__(self) -> None:
        v, f = self.vertices, self.faces
        problems = []
        if v.ndim != 2 or v.shape[1] != 3 or v.dtype != np.float32:
            problems.append(f"vertices: need [V, 3] float32, got {v.dtype} {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or f.dtype != np.uint32 or len(f) == 0:
            problems.append(f"faces: need [F, 3] uint32 with F >= 1, got {f.dtype} {f.shape}")
        elif len(v) and int(f.max()) >= len(v):
            problems.append(f"faces: index {int(f.max())} for {len(v)} vertices")
        n = len(f)
        for name, dtype, shape in (("face_class", np.uint8, (n,)), ("face_instance", np.int32, (n,)),
                                   ("face_rgb", np.uint8, (n, 3)), ("vertex_rgb", np.uint8, (len(v), 3)),
                                   ("uv", np.float32, (len(v), 2)), ("texture", np.uint8, None),
                                   ("face_source", np.uint8, (n,))):
            a = getattr(self, name)
            if a is None:
                continue
            bad_shape = a.shape != shape if shape is not None else (a.ndim != 3 or a.shape[2] != 3)
            if a.dtype != dtype or bad_shape:
                problems.append(f"{name}: need {np.dtype(dtype)} {shape or '[H, W, 3]'}, got {a.dtype} {a.shape}")
        if (self.uv is None) != (self.texture is None) and self.face_source is None:
            problems.append("uv and texture: give both or neither")
        if self.face_source is not None and self.face_source.shape == (n,):
            if (self.face_source == TEXTURE).any() and (self.uv is None or self.texture is None):
                problems.append("face_source: TEXTURE faces need uv and texture")
            if (self.face_source == VERTEX).any() and self.vertex_rgb is None:
                problems.append("face_source: VERTEX faces need vertex_rgb")
        if problems:
            raise SceneError(None, self.scene_id, "; ".join(problems))
        if self.bounds_xy_m is None:
            lo, hi = v[:, :2].min(axis=0), v[:, :2].max(axis=0)
            object.__setattr__(self, "bounds_xy_m", (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])))

    def face_sources(self) -> np.ndarray:
        """[F] uint8 colour source of each face (FLAT, VERTEX, TEXTURE), `face_source` resolved."""
        if self.face_source is not None:
            return self.face_source
        kind = TEXTURE if self.texture is not None else VERTEX if self.vertex_rgb is not None else FLAT
        return np.full(len(self.faces), kind, dtype=np.uint8)

    def flat_rgb(self) -> np.ndarray:
        """[F, 3] uint8 one colour per face: `face_rgb`, else the mean of its vertex colours, else its class colour."""
        if self.face_rgb is not None:
            return self.face_rgb
        if self.vertex_rgb is not None:
            return np.round(self.vertex_rgb[self.faces].astype(np.float32).mean(axis=1)).astype(np.uint8)
        return np.array([c.rgb for c in classes.CLASSES], dtype=np.uint8)[self.face_class]

    def ground_class_at(self, xy_m: np.ndarray) -> np.ndarray:
        """[N] uint8 class id of the ground under world points: map scenes by their ground raster
        (`classes.SKY` outside the map), mesh scenes `classes.MESH_FLOOR` everywhere."""
        xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
        if self.ground is not None:
            return self.ground.class_at(xy)
        return np.full(len(xy), classes.MESH_FLOOR, dtype=np.uint8)


# -- procedural texture -------------------------------------------------------------------------------
def value_noise_tile(seed: int, size: int = NOISE_TILE, octaves: Sequence[tuple[int, float]] = NOISE_OCTAVES) -> np.ndarray:
    """[size, size] float32 periodic value noise (smoothstep-interpolated random lattices summed over
    octaves), in about [-1, 1]; a pure function of `seed`."""
    rng = np.random.default_rng([seed, 0x5EED])
    out = np.zeros((size, size), dtype=np.float32)
    total = sum(w for _, w in octaves)
    for period, weight in octaves:
        n = max(1, size // period)
        lattice = rng.uniform(-1.0, 1.0, (n, n)).astype(np.float32)
        pos = np.arange(size, dtype=np.float64) * n / size
        i0 = np.floor(pos).astype(np.int64)
        w = pos - i0
        w = (w * w * (3 - 2 * w)).astype(np.float32)  # smoothstep: no visible lattice creases
        i0 %= n
        i1 = (i0 + 1) % n
        rows = lattice[i0] * (1 - w)[:, None] + lattice[i1] * w[:, None]
        out += (rows[:, i0] * (1 - w)[None, :] + rows[:, i1] * w[None, :]) * (weight / total)
    return out / max(float(np.abs(out).max()), 1e-6)


# -- map scenes -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Style:
    """How one legend class (or a plain map's free/blocked cells) is drawn."""

    class_id: int
    rgb: tuple[int, int, int]
    height_m: float | None  # None: per-region building height
    texture: float


def _styles(m: OccupancyMap, spec: SceneSpec) -> tuple[np.ndarray, dict[int, _Style]]:
    """(style per cell [H, W] int64, style id -> _Style): legend ids for semantic maps, 0 free / 1 blocked
    for plain ones. Raises `MapError` for a legend class outside the class table with no render entry."""
    legend_path = next((f["name"] for f in m.source.get("files", [])[:1]), None)
    if m.labels is not None and "classes" in m.source:
        styles = {}
        for key, rec in m.source["classes"].items():
            render = rec.get("render", {})
            cls = classes.lookup(rec["name"])
            if cls is None:
                if "rgb" not in render or "height_m" not in render:
                    raise MapError(legend_path, f"classes (id {key}, '{rec['name']}')",
                                   f"class '{rec['name']}' has no entry in the scene's class table (sim/classes.py)",
                                   "add render: {rgb: [r, g, b], height_m: h} to its legend entry (height 0: flat ground)")
                cls = classes.BY_NAME["floor" if rec.get("traversable") else "obstacle"]
            height = render.get("height_m", cls.height_m)
            styles[int(key)] = _Style(cls.id, tuple(render.get("rgb", cls.rgb)), height, cls.texture)
        return m.labels.astype(np.int64), styles
    free, blocked = classes.lookup(spec.free_as), classes.lookup(spec.unknown_as)
    assert free is not None and blocked is not None  # SceneSpec checked them
    styles = {0: _Style(free.id, free.rgb, free.height_m, free.texture),
              1: _Style(blocked.id, blocked.rgb, blocked.height_m, blocked.texture)}
    return np.where(m.traversable, 0, 1).astype(np.int64), styles


def _lut(styles: dict[int, _Style], attr: str, dtype: Any, default: Any = 0) -> tuple[np.ndarray, int]:
    """(lookup table over style ids shifted by their minimum, the shift)."""
    lo, hi = min(styles), max(styles)
    shape = (hi - lo + 1, 3) if attr == "rgb" else (hi - lo + 1,)
    lut = np.full(shape, default, dtype=dtype)
    for k, s in styles.items():
        v = getattr(s, attr)
        lut[k - lo] = default if v is None else v
    return lut, lo


def _runs(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Runs of equal non-zero values along axis 1 of a 2-D integer array: (line, start, stop, value), [R] each."""
    n, length = a.shape
    pad = np.zeros((n, length + 2), dtype=a.dtype)
    pad[:, 1:-1] = a
    lines, pos = np.nonzero(pad[:, 1:] != pad[:, :-1])  # a boundary before position `pos` of line `lines`
    same = lines[1:] == lines[:-1]
    line, start, stop = lines[:-1][same], pos[:-1][same], pos[1:][same]
    value = a[line, start]
    keep = value != 0
    return line[keep], start[keep], stop[keep], value[keep]


def _rectangles(key: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cover the non-zero cells of `key` [H, W] with rectangles of one value: row runs, merged down the rows
    while a run repeats exactly. Returns (r0, r1, c0, c1, value) with rows [r0, r1), cols [c0, c1)."""
    row, c0, c1, val = _runs(key)
    if not len(row):
        e = np.zeros(0, dtype=np.int64)
        return e, e, e, e, e
    order = np.lexsort((row, val, c1, c0))
    row, c0, c1, val = row[order], c0[order], c1[order], val[order]
    new = np.ones(len(row), dtype=bool)
    new[1:] = (c0[1:] != c0[:-1]) | (c1[1:] != c1[:-1]) | (val[1:] != val[:-1]) | (row[1:] != row[:-1] + 1)
    starts = np.flatnonzero(new)
    ends = np.r_[starts[1:], len(row)] - 1
    return row[starts], row[ends] + 1, c0[starts], c1[starts], val[starts]


def _quads_to_faces(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[Q, 4, 3] quad corners (counter-clockwise seen from outside) -> (vertices [4Q, 3], faces [2Q, 3])."""
    q = len(corners)
    base = np.arange(q, dtype=np.int64)[:, None] * 4
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(-1, 3)
    return corners.reshape(-1, 3), faces


def _box_tops(key: np.ndarray, height: np.ndarray, res: float) -> tuple[np.ndarray, np.ndarray]:
    """Merged tops of the cells with a key > 0, map-local metres: (corners [Q, 4, 3], owner key [Q]).
    `height` [K] gives each key's height (height[0] = 0: flat)."""
    h_rows = key.shape[0]
    r0, r1, c0, c1, val = _rectangles(key)
    x0, x1, y0, y1, z = c0 * res, c1 * res, (h_rows - r1) * res, (h_rows - r0) * res, height[val]
    corners = np.stack([np.stack([x0, y0, z], 1), np.stack([x1, y0, z], 1), np.stack([x1, y1, z], 1),
                        np.stack([x0, y1, z], 1)], axis=1)
    return corners.astype(np.float64).reshape(-1, 4, 3), val


def _box_walls(key: np.ndarray, height: np.ndarray, res: float) -> tuple[np.ndarray, np.ndarray]:
    """Boundary walls of the cells with a key > 0 (only towards a lower neighbour, merged along each
    cell-edge line), map-local metres: (corners [Q, 4, 3] bottom-start, bottom-end, top-end, top-start,
    outward; owner key [Q])."""
    h_rows = key.shape[0]
    quads, owners = [], []
    nk = np.int64(len(height))
    # Walls on vertical cell edges: boundary j lies at x = j * res, between columns j - 1 and j.
    kp = np.pad(key, ((0, 0), (1, 1)))
    left, right = kp[:, :-1], kp[:, 1:]
    for owner, other, face_pos in ((left, right, True), (right, left, False)):
        code = np.where(height[owner] > height[other], owner * nk + other, 0).T  # lines: boundaries j, along rows
        j, ra, rb, cv = _runs(code)
        if not len(j):
            continue
        own, oth = cv // nk, cv % nk
        x = j * res
        ya, yb = (h_rows - rb) * res, (h_rows - ra) * res
        z0, z1 = height[oth], height[own]
        if face_pos:  # the left cell's wall faces +x
            c = [np.stack([x, ya, z0], 1), np.stack([x, yb, z0], 1), np.stack([x, yb, z1], 1), np.stack([x, ya, z1], 1)]
        else:
            c = [np.stack([x, yb, z0], 1), np.stack([x, ya, z0], 1), np.stack([x, ya, z1], 1), np.stack([x, yb, z1], 1)]
        quads.append(np.stack(c, axis=1))
        owners.append(own)
    # Walls on horizontal cell edges: boundary i lies at y = (H - i) * res, between rows i - 1 (north) and i.
    kp = np.pad(key, ((1, 1), (0, 0)))
    up, down = kp[:-1, :], kp[1:, :]
    for owner, other, face_south in ((up, down, True), (down, up, False)):
        code = np.where(height[owner] > height[other], owner * nk + other, 0)  # lines: boundaries i, along cols
        i, ca, cb, cv = _runs(code)
        if not len(i):
            continue
        own, oth = cv // nk, cv % nk
        y = (h_rows - i) * res
        xa, xb = ca * res, cb * res
        z0, z1 = height[oth], height[own]
        if face_south:  # the north cell's wall faces -y
            c = [np.stack([xa, y, z0], 1), np.stack([xb, y, z0], 1), np.stack([xb, y, z1], 1), np.stack([xa, y, z1], 1)]
        else:
            c = [np.stack([xb, y, z0], 1), np.stack([xa, y, z0], 1), np.stack([xa, y, z1], 1), np.stack([xb, y, z1], 1)]
        quads.append(np.stack(c, axis=1))
        owners.append(own)
    if not quads:
        return np.zeros((0, 4, 3)), np.zeros(0, dtype=np.int64)
    return np.concatenate(quads).astype(np.float64), np.concatenate(owners)


def _tile_walls(corners: np.ndarray, tile_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Split wall quads into tiles of at most `tile_m` along and up (walls lower than `WALL_TILE_MIN_M`
    stay whole): (tile corners [T, 4, 3] with the parent's orientation, parent index [T])."""
    e1 = corners[:, 1] - corners[:, 0]
    e2 = corners[:, 3] - corners[:, 0]
    length, tall = np.linalg.norm(e1, axis=1), np.linalg.norm(e2, axis=1)
    split = tall >= WALL_TILE_MIN_M
    nl = np.where(split, np.maximum(1, np.ceil(length / tile_m - 1e-9)), 1).astype(np.int64)
    nh = np.where(split, np.maximum(1, np.ceil(tall / tile_m - 1e-9)), 1).astype(np.int64)
    counts = nl * nh
    parent = np.repeat(np.arange(len(corners)), counts)
    k = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    i, j = k % nl[parent], k // nl[parent]
    s0, s1 = i / nl[parent], (i + 1) / nl[parent]
    t0, t1 = j / nh[parent], (j + 1) / nh[parent]
    base, a, b = corners[parent, 0], e1[parent], e2[parent]
    tiles = np.stack([base + s0[:, None] * a + t0[:, None] * b, base + s1[:, None] * a + t0[:, None] * b,
                      base + s1[:, None] * a + t1[:, None] * b, base + s0[:, None] * a + t1[:, None] * b], axis=1)
    return tiles, parent


def _to_world(local: np.ndarray, m: OccupancyMap) -> np.ndarray:
    """[N, 3] map-local metres (x right, y up from the image's bottom-left corner) -> world, float64."""
    c, s = math.cos(m.origin_yaw_rad), math.sin(m.origin_yaw_rad)
    out = np.empty_like(local, dtype=np.float64)
    out[:, 0] = m.origin_xy_m[0] + c * local[:, 0] - s * local[:, 1]
    out[:, 1] = m.origin_xy_m[1] + s * local[:, 0] + c * local[:, 1]
    out[:, 2] = local[:, 2]
    return out


def _texels_per_cell(m: OccupancyMap, texel_m: float) -> int:
    h, w = m.shape
    k = max(1, round(m.resolution_m / texel_m))
    return max(1, min(k, math.isqrt(MAX_GROUND_TEXELS // max(1, h * w))))


def _ground_rgb(style: np.ndarray, styles: dict[int, _Style], tint: np.ndarray, k: int, noise: np.ndarray | None) -> np.ndarray:
    """[H*k, W*k, 3] uint8: each cell's style colour times its tint [H, W] times (1 + amplitude x noise),
    in row bands (memory)."""
    h, w = style.shape
    rgb_lut, lo = _lut(styles, "rgb", np.float32)
    amp_lut, _ = _lut(styles, "texture", np.float32)
    out = np.empty((h * k, w * k, 3), dtype=np.uint8)
    band = max(1, 2_000_000 // max(1, w * k * k))  # cells rows per band: ~2M texels at a time
    t = NOISE_TILE
    for r0 in range(0, h, band):
        s = np.repeat(np.repeat(style[r0 : r0 + band] - lo, k, axis=0), k, axis=1)
        col = rgb_lut[s] * np.repeat(np.repeat(tint[r0 : r0 + band], k, axis=0), k, axis=1)[:, :, None]
        if noise is not None:
            rows = np.arange(r0 * k, r0 * k + s.shape[0]) % t
            cols = np.arange(w * k) % t
            col *= (1.0 + amp_lut[s] * noise[rows[:, None], cols[None, :]])[:, :, None]
        out[r0 * k : r0 * k + s.shape[0]] = np.clip(np.round(col), 0, 255).astype(np.uint8)
    return out


def _crosswalk_stripes(rgb: np.ndarray, cls: np.ndarray, k: int, res: float, noise: np.ndarray | None) -> int:
    """Paint zebra bars into the texels of each 8-connected crosswalk component, in place; returns the
    number of components. Bars run parallel to the component's principal axis (see the module doc)."""
    cw = classes.BY_NAME["crosswalk"].id
    comp, n = label_regions(cls == cw, structure=np.ones((3, 3), dtype=bool))
    if not n:
        return 0
    boxes = find_objects(comp)
    texel = res / k
    stripe = np.array(classes.CROSSWALK_STRIPE_RGB, dtype=np.float32)
    amp = classes.BY_NAME["crosswalk"].texture
    h = cls.shape[0]
    for i, box in enumerate(boxes, start=1):
        rr, cc = np.nonzero(comp[box] == i)
        rr, cc = rr + box[0].start, cc + box[1].start
        # Cell centres in map-local metres (x right, y up); principal axes of the component.
        pts = np.stack([(cc + 0.5) * res, (h - rr - 0.5) * res], axis=1)
        centre = pts.mean(axis=0)
        cov = np.cov((pts - centre).T) if len(pts) > 1 else np.eye(2)
        evals, evecs = np.linalg.eigh(cov)
        minor = evecs[:, int(np.argmin(evals))]  # across the bars
        r0, r1, c0, c1 = rr.min(), rr.max() + 1, cc.min(), cc.max() + 1
        tr = np.arange(r0 * k, r1 * k)
        tc = np.arange(c0 * k, c1 * k)
        ly = (h * k - tr - 0.5) * texel  # texel centres
        lx = (tc + 0.5) * texel
        s = (lx[None, :] - centre[0]) * minor[0] + (ly[:, None] - centre[1]) * minor[1]
        bar = (np.floor(s / classes.CROSSWALK_STRIPE_M + 0.5).astype(np.int64) % 2) == 0
        inside = np.repeat(np.repeat(comp[r0:r1, c0:c1] == i, k, axis=0), k, axis=1)
        paint = bar & inside
        col = np.broadcast_to(stripe, paint.shape + (3,)).copy()
        if noise is not None:
            col *= (1.0 + amp * noise[(tr % NOISE_TILE)[:, None], (tc % NOISE_TILE)[None, :]])[:, :, None]
        sub = rgb[r0 * k : r1 * k, c0 * k : c1 * k]
        sub[paint] = np.clip(np.round(col[paint]), 0, 255).astype(np.uint8)
    return n


def _building_regions(style: np.ndarray, styles: dict[int, _Style], spec: SceneSpec) -> tuple[np.ndarray, np.ndarray]:
    """(instance per cell [H, W] int64, height per instance [K + 1] float64, index 0 unused) for the cells
    of per-region-height styles: 8-connected regions numbered 1.. in scan order, one seeded height each."""
    inst = np.zeros(style.shape, dtype=np.int64)
    count = 0
    for key in sorted(k for k, s in styles.items() if s.height_m is None):
        comp, n = label_regions(style == key, structure=np.ones((3, 3), dtype=bool))
        inst[comp > 0] = comp[comp > 0] + count
        count += n
    rng = np.random.default_rng([spec.seed, 1])
    heights = np.r_[0.0, rng.uniform(*spec.building_height_m, count)] if count else np.zeros(1)
    return inst, heights


def scene_from_map(m: OccupancyMap, spec: SceneSpec = SceneSpec()) -> Scene:
    """A render scene from an occupancy map (see the module doc for what is drawn and how).

    Raises `MapError` for a legend class with no class-table entry and no `render` entry.
    """
    style, styles = _styles(m, spec)
    h, w = style.shape
    res = m.resolution_m
    noise = value_noise_tile(spec.seed) if spec.texture else None
    cls_lut, lo = _lut(styles, "class_id", np.uint8)
    height_lut, _ = _lut(styles, "height_m", np.float64, default=-1.0)  # -1: per-region height
    cell_class = cls_lut[style - lo]
    inst, region_h = _building_regions(style, styles, spec)
    cell_h = height_lut[style - lo]
    cell_h = np.where(cell_h < 0, region_h[inst], cell_h)
    # One key per extruded (style, instance): its height, class, colour and texture amplitude.
    n_inst = int(inst.max()) + 1
    combo = np.where(cell_h > 0, (style - lo) * n_inst + inst, -1)
    uniq, first, inverse = np.unique(combo, return_index=True, return_inverse=True)
    key = inverse.reshape(h, w) + (0 if uniq[0] == -1 else 1)  # 0: flat
    if uniq[0] == -1:
        uniq, first = uniq[1:], first[1:]
    key_style, key_inst = uniq // n_inst + lo, uniq % n_inst
    key_h = np.r_[0.0, cell_h.ravel()[first]]
    tint_rng = np.random.default_rng([spec.seed, 2])  # one tint per building region
    tints = np.r_[1.0, tint_rng.uniform(*BUILDING_TINT, n_inst - 1)]
    key_cls = np.array([styles[int(s)].class_id for s in key_style], dtype=np.uint8)
    key_rgb = np.array([styles[int(s)].rgb for s in key_style], dtype=np.float64).reshape(-1, 3) * tints[key_inst][:, None]
    key_amp = np.array([styles[int(s)].texture if spec.texture else 0.0 for s in key_style], dtype=np.float64)
    # Faces: the ground quad (0, 1), the tops (coloured by the ground raster too), then the wall tiles.
    tops, top_owner = _box_tops(key, key_h, res)
    walls, wall_owner = _box_walls(key, key_h, res)
    tiles, parent = _tile_walls(walls, WALL_TILE_M)
    tile_owner = wall_owner[parent] - 1
    tile_rgb = key_rgb[tile_owner] * _tile_shade(tiles, key_amp[tile_owner], spec.seed)[:, None]
    ground_local = np.array([[[0, 0, 0], [w * res, 0, 0], [w * res, h * res, 0], [0, h * res, 0]]], dtype=np.float64)
    verts, faces = _quads_to_faces(np.concatenate([ground_local, tops, tiles]))
    owner = np.repeat(np.r_[-1, top_owner - 1, tile_owner], 2)  # key index per face; -1 the ground
    floor_cls = classes.BY_NAME["floor"]
    face_class = np.r_[key_cls, floor_cls.id][owner].astype(np.uint8)  # owner -1: the last entry, the ground's
    face_inst = np.r_[key_inst, 0][owner].astype(np.int32)
    top_rgb = key_rgb[top_owner - 1]
    face_rgb = np.repeat(np.concatenate([np.array([floor_cls.rgb], np.float64), top_rgb.reshape(-1, 3), tile_rgb]), 2, axis=0)
    k = _texels_per_cell(m, spec.texel_m)
    ground_rgb = _ground_rgb(style, styles, tints[inst].astype(np.float32), k, noise)
    n_crosswalks = _crosswalk_stripes(ground_rgb, cell_class, k, res, noise)
    ground = Ground(class_id=cell_class, rgb=ground_rgb, resolution_m=res, texels_per_cell=k,
                    origin_xy_m=(float(m.origin_xy_m[0]), float(m.origin_xy_m[1])), origin_yaw_rad=float(m.origin_yaw_rad),
                    faces=(0, 2 + 2 * len(tops)))
    source = {"kind": "map", "map_id": m.map_id, "loader": m.source.get("loader"), "files": m.source.get("files", []),
              "transform": None, "seed": spec.seed, "spec": asdict(spec), "texels_per_cell": k,
              "buildings": int(inst.max()), "crosswalks": n_crosswalks, "faces": int(len(faces)),
              "tops": int(len(tops)), "walls": int(len(walls)), "wall_tiles": int(len(tiles))}
    return Scene(scene_id=m.map_id, vertices=_to_world(verts, m).astype(np.float32), faces=faces.astype(np.uint32),
                 face_class=face_class, face_instance=face_inst, face_rgb=_u8(face_rgb), ground=ground,
                 sky_top_rgb=tuple(spec.sky_top_rgb), sky_horizon_rgb=tuple(spec.sky_horizon_rgb), floor_z_m=0.0,
                 bounds_xy_m=m.world_bounds_m(), source=source, faces_outward=True)


def _u8(x: np.ndarray) -> np.ndarray:
    return np.clip(np.round(x), 0, 255).astype(np.uint8)


def _tile_shade(tiles: np.ndarray, amp: np.ndarray, seed: int) -> np.ndarray:
    """[T] colour factor 1 + amplitude x value per wall tile: half a smooth field (value noise at the
    tile's centre, in metres along x + y and up), half independent per tile (seeded), so walls get both
    gentle variation and corners."""
    if not len(tiles):
        return np.ones(0)
    centre = tiles.mean(axis=1)
    field = value_noise_tile(seed + 1, 256, ((32, 0.6), (8, 0.4)))  # lattice 0.5 m a texel: periods 16 m, 4 m
    a = np.floor((centre[:, 0] + centre[:, 1]) / 0.5).astype(np.int64) % 256
    b = np.floor((centre[:, 2] + centre[:, 0] - centre[:, 1]) / 0.5).astype(np.int64) % 256
    jitter = np.random.default_rng([seed, 3]).uniform(-1.0, 1.0, len(tiles))
    return 1.0 + amp * (0.5 * field[b, a] + 0.5 * jitter)


# -- mesh scenes ----------------------------------------------------------------------------------------
UP_AXES = {"z": np.eye(3), "y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])}  # y-up (glTF) -> z-up: (x, y, z) -> (x, -z, y)
SIDECAR_KEYS = ("map_to_mesh", "up_axis", "floor_z_m")


def _sidecar(path: Path | None, explicit: bool) -> dict[str, Any]:
    """The sidecar YAML's checked values: map_to_mesh (4x4 float64), up_axis, floor_z_m (or None);
    every problem in one `SceneError`."""
    out: dict[str, Any] = {"map_to_mesh": np.eye(4), "up_axis": "z", "floor_z_m": None}
    if path is None or not path.is_file():
        if explicit:
            raise SceneError(path, None, "sidecar YAML missing")
        return out
    try:
        rec = yaml.safe_load(read_utf8(path, "a mesh sidecar YAML with map_to_mesh, up_axis, floor_z_m"))
    except MapError as exc:
        raise SceneError(path, None, exc.reason, exc.hint) from exc
    except yaml.YAMLError as exc:
        raise SceneError(path, None, f"invalid YAML: {str(exc).splitlines()[0]}") from exc
    if rec is None:
        return out
    if not isinstance(rec, dict):
        raise SceneError(path, None, "expected a mapping with map_to_mesh, up_axis, floor_z_m")
    problems = [f"unknown key '{k}' (known: {', '.join(SIDECAR_KEYS)})" for k in rec if k not in SIDECAR_KEYS]
    if "map_to_mesh" in rec:
        t = rec["map_to_mesh"]
        try:
            arr = np.array(t, dtype=np.float64)
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.shape != (4, 4) or not np.isfinite(arr).all():
            problems.append(f"map_to_mesh: {str(t)[:80]} is not a 4x4 list of finite numbers")
        else:
            r = arr[:3, :3]
            why = []
            if np.abs(r.T @ r - np.eye(3)).max() > 1e-6:
                why.append(f"R^T R differs from I by {np.abs(r.T @ r - np.eye(3)).max():.2g} (a scale or shear)")
            if abs(np.linalg.det(r) - 1.0) > 1e-6:
                why.append(f"det R = {np.linalg.det(r):.6g}, not +1" + (" (a reflection)" if np.linalg.det(r) < 0 else ""))
            if not np.array_equal(arr[3], [0.0, 0.0, 0.0, 1.0]):
                why.append(f"last row {arr[3].tolist()} is not [0, 0, 0, 1]")
            if why:
                problems.append("map_to_mesh is not a rigid transform: " + "; ".join(why))
            out["map_to_mesh"] = arr
    if "up_axis" in rec:
        if rec["up_axis"] not in UP_AXES:
            problems.append(f"up_axis: {str(rec['up_axis'])[:20]!r} is not one of {', '.join(UP_AXES)}")
        else:
            out["up_axis"] = rec["up_axis"]
    if "floor_z_m" in rec:
        z = rec["floor_z_m"]
        if isinstance(z, bool) or not isinstance(z, (int, float)) or not math.isfinite(z):
            problems.append(f"floor_z_m: {str(z)[:40]} is not a finite number of metres")
        else:
            out["floor_z_m"] = float(z)
    if problems:
        raise SceneError(path, None, "; ".join(problems),
                         "map_to_mesh is the 4x4 rigid transform from the map frame to the mesh frame")
    return out


def _face_normals(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit normals [F, 3], areas [F]) by the faces' winding (zero normal for degenerate faces)."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    return n / np.maximum(norm, 1e-300)[:, None], norm / 2


def find_floor_z(v: np.ndarray, f: np.ndarray, tolerance_m: float) -> float | None:
    """The floor height: the lowest horizontal area (faces within `FLOOR_MAX_TILT_DEG` of horizontal,
    either winding) holding at least `FLOOR_LARGE_SHARE` of the largest one, binned by `tolerance_m`;
    its area-weighted mean height. None when the mesh has no horizontal face."""
    n, area = _face_normals(v, f)
    flat = (np.abs(n[:, 2]) >= math.cos(math.radians(FLOOR_MAX_TILT_DEG))) & (area > 0)
    if not flat.any():
        return None
    z = v[f[flat]].mean(axis=1)[:, 2]
    a = area[flat]
    b = np.floor((z - z.min()) / tolerance_m).astype(np.int64)
    per_bin = np.bincount(b, weights=a)
    lowest = int(np.flatnonzero(per_bin >= FLOOR_LARGE_SHARE * per_bin.max())[0])
    near = np.abs(b - lowest) <= 1  # the bin and its neighbours: a floor split by a bin edge stays whole
    return float(np.average(z[near], weights=a[near]))


def _atlas(parts: list[meshes.MeshPart]) -> tuple[np.ndarray | None, list[np.ndarray | None]]:
    """(texture, per-part uv or None): one texture as is; several packed one above the other into one
    atlas, their UVs clamped to [0, 1] and remapped (repeating UVs of multi-texture meshes are clamped)."""
    textured = [p for p in parts if p.uv is not None and p.texture is not None]
    if not textured:
        return None, [None] * len(parts)
    uniq: list[np.ndarray] = []
    which: list[int] = []
    for p in textured:
        j = next((i for i, t in enumerate(uniq) if t.shape == p.texture.shape and np.array_equal(t, p.texture)), -1)
        if j < 0:
            uniq.append(p.texture)
            j = len(uniq) - 1
        which.append(j)
    if len(uniq) == 1:
        uvs = iter([p.uv for p in textured])
        return uniq[0], [next(uvs) if (p.uv is not None and p.texture is not None) else None for p in parts]
    wa = max(t.shape[1] for t in uniq)
    ha = sum(t.shape[0] for t in uniq)
    atlas = np.zeros((ha, wa, 3), dtype=np.uint8)
    y0s = np.cumsum([0] + [t.shape[0] for t in uniq])[:-1]
    for t, y0 in zip(uniq, y0s, strict=True):
        atlas[y0 : y0 + t.shape[0], : t.shape[1]] = t
    out: list[np.ndarray | None] = []
    it = iter(which)
    for p in parts:
        if p.uv is None or p.texture is None:
            out.append(None)
            continue
        j = next(it)
        t, y0 = uniq[j], y0s[j]
        u, v = np.clip(p.uv[:, 0], 0, 1), np.clip(p.uv[:, 1], 0, 1)
        row = y0 + (1 - v) * t.shape[0]  # v = 0 at the tile's bottom row
        out.append(np.stack([u * t.shape[1] / wa, 1 - row / ha], axis=1))
    return atlas, out


def load_mesh_scene(path: Path, spec: SceneSpec = SceneSpec(), sidecar: Path | None = None) -> Scene:
    """A render scene from a mesh file (`.ply .obj .glb .gltf`, trimesh; its scene graph flattened).

    Colour per part: vertex colours, face colours, or a UV texture (several textures packed into one
    atlas); a part with no colour gets its material's colour (else a default grey); a textured part whose
    image is missing gets that flat colour and the scene the flag "missing_texture_flat_colour".

    The sidecar YAML (default: the mesh path with `.yaml`, optional) may give `map_to_mesh` (4x4 rigid
    transform from the map frame to the mesh frame, after the up-axis turn; the scene's vertices are in
    the map frame: its inverse applied), `up_axis` (`z`, default, or `y` for y-up files such as most glTF
    exports) and `floor_z_m` (map frame). Without `floor_z_m` the floor is found (`find_floor_z`). Faces
    within 20 deg of horizontal and `floor_tolerance_m` of the floor are `classes.MESH_FLOOR`, the rest
    `classes.MESH`. `bounds_xy_m` is the floor faces' extent.

    Raises `SceneError` for a mesh with no faces, a non-rigid transform, a bad sidecar or an unreadable file.
    """
    path = Path(path)
    explicit = sidecar is not None
    side_path = Path(sidecar) if explicit else path.with_suffix(".yaml")
    side = _sidecar(side_path, explicit)
    parts = meshes.load_mesh(path)
    if not parts:
        raise SceneError(path, "faces", "the mesh has no faces (a point cloud or an empty file)",
                         "export the reconstruction as a triangle mesh")
    up = UP_AXES[side["up_axis"]]
    t = side["map_to_mesh"]
    r_inv, t_vec = t[:3, :3].T, t[:3, 3]
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts])
    verts = np.concatenate([p.vertices for p in parts]) @ up.T
    verts = (verts - t_vec) @ r_inv.T  # map = R^T (mesh - t)
    faces = np.concatenate([p.faces + o for p, o in zip(parts, offsets[:-1], strict=True)])
    texture, part_uv = _atlas(parts)
    nf = [len(p.faces) for p in parts]
    src = np.concatenate([np.full(n, TEXTURE if uv is not None else VERTEX if p.vertex_rgb is not None else FLAT, np.uint8)
                          for p, uv, n in zip(parts, part_uv, nf, strict=True)])
    vertex_rgb = None
    if any(p.vertex_rgb is not None for p in parts):
        vertex_rgb = np.concatenate([p.vertex_rgb if p.vertex_rgb is not None else np.zeros((len(p.vertices), 3), np.uint8)
                                     for p in parts])
    uv = None
    if texture is not None:
        uv = np.concatenate([u if u is not None else np.zeros((len(p.vertices), 2)) for p, u in zip(parts, part_uv, strict=True)])
        uv = uv.astype(np.float32)
    face_rgb = []
    for p, u in zip(parts, part_uv, strict=True):
        if p.face_rgb is not None:
            face_rgb.append(p.face_rgb)
        elif p.vertex_rgb is not None:
            face_rgb.append(np.round(p.vertex_rgb[p.faces].astype(np.float32).mean(axis=1)).astype(np.uint8))
        elif u is not None:
            face_rgb.append(np.broadcast_to(np.round(p.texture.reshape(-1, 3).mean(axis=0)).astype(np.uint8), (len(p.faces), 3)))
        else:
            face_rgb.append(np.broadcast_to(np.array(p.flat_rgb, np.uint8), (len(p.faces), 3)))
    flags = (FLAG_MISSING_TEXTURE,) if any(p.missing_texture for p in parts) else ()
    floor = side["floor_z_m"]
    if floor is None:
        floor = find_floor_z(verts, faces, spec.floor_tolerance_m)
        if floor is None:
            floor = float(verts[:, 2].min())
            flags += (FLAG_NO_FLOOR,)
    n, area = _face_normals(verts, faces)
    zc = verts[faces].mean(axis=1)[:, 2]
    is_floor = ((np.abs(n[:, 2]) >= math.cos(math.radians(FLOOR_MAX_TILT_DEG))) & (area > 0)
                & (np.abs(zc - floor) <= spec.floor_tolerance_m))
    face_class = np.where(is_floor, classes.MESH_FLOOR, classes.MESH).astype(np.uint8)
    fv = verts[faces[is_floor]].reshape(-1, 3) if is_floor.any() else verts
    lo, hi = fv[:, :2].min(axis=0), fv[:, :2].max(axis=0)
    files = [path] + ([side_path] if side_path.is_file() else [])
    source = {"kind": "mesh", "map_id": path.stem, "files": [{"name": p.name, "sha256": sha256_file(p), "bytes": p.stat().st_size}
                                                             for p in files],
              "transform": t.tolist(), "up_axis": side["up_axis"], "floor_z_m": floor, "seed": spec.seed,
              "spec": asdict(spec), "parts": len(parts), "faces": int(len(faces))}
    return Scene(scene_id=path.stem, vertices=verts.astype(np.float32), faces=faces.astype(np.uint32), face_class=face_class,
                 face_instance=np.zeros(len(faces), np.int32), face_rgb=np.concatenate(face_rgb).astype(np.uint8),
                 vertex_rgb=vertex_rgb, uv=uv, texture=texture, sky_top_rgb=tuple(spec.sky_top_rgb),
                 sky_horizon_rgb=tuple(spec.sky_horizon_rgb), floor_z_m=floor,
                 bounds_xy_m=(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])), source=source, flags=flags,
                 face_source=src)


def load_scene(path: Path, spec: SceneSpec = SceneSpec(), *, movingai_resolution_m: float = 1.0,
               limits: MapLimits = DEFAULT_LIMITS) -> Scene:
    """A scene from a file, by suffix: meshes (`.ply .obj .glb .gltf`) by `load_mesh_scene`; maps (anything
    `maps.load_map` reads) by `scene_from_map`."""
    path = Path(path)
    if path.suffix.lower() in meshes.MESH_SUFFIXES:
        return load_mesh_scene(path, spec)
    return scene_from_map(load_map(path, movingai_resolution_m=movingai_resolution_m, limits=limits), spec)


# -- pedestrians ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Person:
    """A pedestrian proxy standing at (x_m, y_m) on the floor; `instance` >= 1 names it in instance maps."""

    x_m: float
    y_m: float
    instance: int
    radius_m: float = 0.25
    height_m: float = 1.7
    shirt_rgb: tuple[int, int, int] = (200, 60, 60)
    trousers_rgb: tuple[int, int, int] = (40, 40, 60)


def _cylinder(cx: float, cy: float, r: float, z0: float, z1: float, n: int = 12) -> np.ndarray:
    """[Q, 4, 3] quads (sides, outward) plus the top as quads of a fan (degenerate 4th corner)."""
    a = np.linspace(0, 2 * np.pi, n + 1)
    x, y = cx + r * np.cos(a), cy + r * np.sin(a)
    sides = np.stack([np.stack([x[:-1], y[:-1], np.full(n, z0)], 1), np.stack([x[1:], y[1:], np.full(n, z0)], 1),
                      np.stack([x[1:], y[1:], np.full(n, z1)], 1), np.stack([x[:-1], y[:-1], np.full(n, z1)], 1)], axis=1)
    c = np.tile([cx, cy, z1], (n, 1))
    top = np.stack([c, np.stack([x[:-1], y[:-1], np.full(n, z1)], 1), np.stack([x[1:], y[1:], np.full(n, z1)], 1), c], axis=1)
    return np.concatenate([sides, top])


def _box(x0: float, y0: float, x1: float, y1: float, z0: float, z1: float) -> np.ndarray:
    """[5, 4, 3] quads of an axis-aligned box without its bottom, outward."""
    return np.array([
        [[x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]],  # top
        [[x1, y0, z0], [x1, y1, z0], [x1, y1, z1], [x1, y0, z1]],  # +x
        [[x0, y1, z0], [x0, y0, z0], [x0, y0, z1], [x0, y1, z1]],  # -x
        [[x1, y1, z0], [x0, y1, z0], [x0, y1, z1], [x1, y1, z1]],  # +y
        [[x0, y0, z0], [x1, y0, z0], [x1, y0, z1], [x0, y0, z1]],  # -y
    ])


def _sphere(cx: float, cy: float, cz: float, r: float, n_lon: int = 10, n_lat: int = 6) -> np.ndarray:
    """[Q, 4, 3] quads of a UV sphere, outward (pole quads degenerate into triangles)."""
    lon = np.linspace(0, 2 * np.pi, n_lon + 1)
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 1)
    p = np.stack([cx + r * np.cos(lat)[:, None] * np.cos(lon)[None, :], cy + r * np.cos(lat)[:, None] * np.sin(lon)[None, :],
                  np.broadcast_to(cz + r * np.sin(lat)[:, None], (n_lat + 1, n_lon + 1))], axis=-1)
    return np.stack([p[:-1, :-1], p[:-1, 1:], p[1:, 1:], p[1:, :-1]], axis=2).reshape(-1, 4, 3)


def person_quads(p: Person, floor_z_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(quads [Q, 4, 3] outward, rgb per quad [Q, 3] uint8): legs box (trousers) to 47 % of the height,
    torso cylinder (shirt) to 82 %, head sphere (skin) on top."""
    h, r = p.height_m, p.radius_m
    z = floor_z_m
    legs = _box(p.x_m - 0.6 * r, p.y_m - 0.8 * r, p.x_m + 0.6 * r, p.y_m + 0.8 * r, z, z + 0.47 * h)
    torso = _cylinder(p.x_m, p.y_m, r, z + 0.47 * h, z + 0.82 * h)
    head_r = min(0.09 * h, r)
    head = _sphere(p.x_m, p.y_m, z + h - head_r, head_r)
    quads = np.concatenate([legs, torso, head])
    rgb = np.concatenate([np.tile(p.trousers_rgb, (len(legs), 1)), np.tile(p.shirt_rgb, (len(torso), 1)),
                          np.tile(SKIN_RGB, (len(head), 1))]).astype(np.uint8)
    return quads, rgb


def add_people(scene: Scene, people: Sequence[Person]) -> Scene:
    """The scene with articulation-free pedestrian proxies (`person_quads`) standing on its floor: class
    `classes.PERSON`, `face_instance` = each person's `instance`, flat shirt/trousers/skin colours.

    Raises `SceneError` for a person with an instance < 1, a non-positive size or a bad colour.
    """
    if not people:
        return scene
    problems = []
    for i, p in enumerate(people):
        if not (isinstance(p.instance, (int, np.integer)) and p.instance >= 1):
            problems.append(f"people[{i}].instance: {p.instance} is not an integer >= 1")
        if not (p.radius_m > 0 and p.height_m > 0 and math.isfinite(p.x_m) and math.isfinite(p.y_m)):
            problems.append(f"people[{i}]: need finite x, y and positive radius_m, height_m")
        if not all(0 <= int(v) <= 255 for v in (*p.shirt_rgb, *p.trousers_rgb)):
            problems.append(f"people[{i}]: colours must be in 0..255")
    if problems:
        raise SceneError(None, "people", "; ".join(problems))
    quads, rgbs, insts = [], [], []
    for p in people:
        q, c = person_quads(p, scene.floor_z_m)
        quads.append(q)
        rgbs.append(c)
        insts.append(np.full(len(q), p.instance, dtype=np.int32))
    v, f = _quads_to_faces(np.concatenate(quads))
    nv = len(scene.vertices)
    n_new = len(f)
    face_rgb = np.concatenate([scene.flat_rgb(), np.repeat(np.concatenate(rgbs), 2, axis=0)])
    kw: dict[str, Any] = {}
    if scene.vertex_rgb is not None:
        kw["vertex_rgb"] = np.concatenate([scene.vertex_rgb, np.zeros((len(v), 3), np.uint8)])
    if scene.uv is not None:
        kw["uv"] = np.concatenate([scene.uv, np.zeros((len(v), 2), np.float32)])
    source = dict(scene.source, people=int(len(people)))
    return replace(scene, vertices=np.concatenate([scene.vertices, v.astype(np.float32)]),
                   faces=np.concatenate([scene.faces, (f + nv).astype(np.uint32)]),
                   face_class=np.concatenate([scene.face_class, np.full(n_new, classes.PERSON, np.uint8)]),
                   face_instance=np.concatenate([scene.face_instance, np.repeat(np.concatenate(insts), 2)]),
                   face_rgb=face_rgb, face_source=np.concatenate([scene.face_sources(), np.full(n_new, FLAT, np.uint8)]),
                   source=source, **kw)


# -- mesh -> occupancy ----------------------------------------------------------------------------------
HORIZONTAL_LEVEL_M = 0.25  # spacing of the horizontal ray levels through the slice band


def occupancy_from_scene(scene: Scene, resolution_m: float = 0.1, *, spec: SceneSpec | None = None,
                         limits: MapLimits = DEFAULT_LIMITS) -> OccupancyMap:
    """The occupancy map of a scene's floor: free = cells where one can stand.

    Grid: `resolution_m` cells over `scene.bounds_xy_m` from its top-left corner (the last row and column
    may pass the bounds by less than a cell; yaw 0: the map frame is the scene's).

    Per cell, 2 x 2 downward rays from the slice band's top (floor + band high): a first hit inside the
    band (floor + band low .. high) blocks (tables, boxes); a hit within `floor_tolerance_m` of the floor
    is floor; any other hit (a step, a drop) or none (no floor) blocks. Walls, being vertical sheets that
    vertical rays can miss, are caught by horizontal rays along every half-cell line in x and y at levels
    `HORIZONTAL_LEVEL_M` apart through the band: each of their hits blocks its cell. A cell is free when
    all its downward rays found floor and no horizontal ray hit it. The band and tolerance come from
    `spec`, else the spec the scene was built with, else the defaults.
    """
    if not resolution_m > 0:
        raise MapError(None, "resolution_m", f"{resolution_m} is not a positive cell size in metres")
    spec = spec or _spec_of(scene)
    x0, y0, x1, y1 = scene.bounds_xy_m
    w, h = max(1, math.ceil((x1 - x0) / resolution_m - 1e-9)), max(1, math.ceil((y1 - y0) / resolution_m - 1e-9))
    limits.check_extent(None, "resolution_m", h, w, resolution_m)
    floor = scene.floor_z_m
    lo, hi = spec.slice_band_m
    tol = spec.floor_tolerance_m
    caster = meshes.Raycaster(scene.vertices, scene.faces)
    # Downward rays: 2 x 2 per cell, at +-1/4 cell from its centre; rows from the top (north) edge.
    off = np.array([0.25, 0.75]) * resolution_m
    xs = (x0 + (np.arange(w)[:, None] * resolution_m + off[None, :])).ravel()  # [2W]
    ys = (y1 - (np.arange(h)[:, None] * resolution_m + off[None, :])).ravel()  # [2H], north to south
    gx, gy = np.meshgrid(xs, ys)
    rays = np.zeros(gx.shape + (6,), dtype=np.float32)
    rays[..., 0], rays[..., 1], rays[..., 2], rays[..., 5] = gx, gy, floor + hi, -1.0
    t = caster.cast(rays)["t_hit"].astype(np.float64)
    z = floor + hi - t
    is_floor = np.isfinite(t) & (np.abs(z - floor) <= tol)
    in_band = np.isfinite(t) & (z >= floor + lo)
    ray_free = is_floor & ~in_band
    free = ray_free.reshape(h, 2, w, 2).all(axis=(1, 3))
    band_blocked = in_band.reshape(h, 2, w, 2).any(axis=(1, 3))
    unknown = (~np.isfinite(t)).reshape(h, 2, w, 2).any(axis=(1, 3))
    # Horizontal rays through the band, along x (one per half-cell row line) and along y.
    levels = floor + np.linspace(lo, hi, max(2, math.ceil((hi - lo) / HORIZONTAL_LEVEL_M) + 1))
    wall = np.zeros((h, w), dtype=bool)
    for axis in (0, 1):
        lines = ys if axis == 0 else xs
        la, lz = np.meshgrid(lines, levels)
        r = np.zeros(la.shape + (6,), dtype=np.float32)
        start = (x0 if axis == 0 else y1 - h * resolution_m) - 1.0
        r[..., axis], r[..., 1 - axis], r[..., 2], r[..., 3 + axis] = start, la, lz, 1.0
        ray_ids, th = caster.list_intersections(r.reshape(-1, 6))
        along = start + th.astype(np.float64)
        line_idx = ray_ids % len(lines)
        cell = (along - x0) / resolution_m if axis == 0 else (y1 - along) / resolution_m
        n_cells = w if axis == 0 else h
        # A wall on the grid's edge (a room's wall on its floor's edge) belongs to the edge cell.
        cell = np.floor(np.where((cell > -0.5) & (cell < n_cells + 0.5), np.clip(cell, 0, n_cells - 1e-9), cell))
        rows, cols = (line_idx // 2, cell.astype(np.int64)) if axis == 0 else (cell.astype(np.int64), line_idx // 2)
        ok = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
        wall[rows[ok], cols[ok]] = True
    free &= ~wall
    src = {"loader": "mesh", "files": scene.source.get("files", []), "scene_kind": scene.source.get("kind"),
           "resolution_m": resolution_m, "slice_band_m": [lo, hi], "floor_tolerance_m": tol, "floor_z_m": floor,
           "cells": {"free": int(free.sum()), "blocked_in_band": int(band_blocked.sum()), "wall": int(wall.sum()),
                     "no_floor": int(unknown.sum())}}
    return OccupancyMap(map_id=scene.scene_id, traversable=free, resolution_m=resolution_m,
                        origin_xy_m=(float(x0), float(y1 - h * resolution_m)), source=src)


def _spec_of(scene: Scene) -> SceneSpec:
    rec = scene.source.get("spec")
    if not isinstance(rec, dict):
        return SceneSpec()
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in rec.items() if k in SceneSpec.__dataclass_fields__}
    return SceneSpec(**kw)
