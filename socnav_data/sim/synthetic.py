"""Synthetic city maps for the demo and tests: blocks of buildings between sidewalks and streets.

`write_city`: a ROS map_server map (YAML + PGM) with its street-centreline network as GeoJSON.
`write_semantic_city`: the same lattice as a semantic label map (class ids of `sim.classes`: sidewalk
rings, roads, crosswalks, plazas, verges) with its legend and the sidewalk/crosswalk network, the scene
the renderer and the auto traversability labels work on.

Everything is a pure function of the arguments and seed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class CitySpec:
    blocks_x: int = 4
    blocks_y: int = 3
    block_m: float = 40.0  # building footprint side
    street_m: float = 12.0  # gap between buildings: a street with a sidewalk on each side
    resolution_m: float = 0.25
    seed: int = 0


def _lattice(spec: CitySpec | SemanticCitySpec) -> tuple[float, float, float]:
    """(block pitch, map width, map height) in metres of a city of blocks between streets."""
    pitch = spec.block_m + spec.street_m
    return pitch, spec.blocks_x * pitch + spec.street_m, spec.blocks_y * pitch + spec.street_m


def write_city(folder: Path, name: str = "city", spec: CitySpec = CitySpec()) -> tuple[Path, Path]:
    """Write `{name}.yaml`, `{name}.pgm` and `{name}_network.geojson`; returns (yaml, network) paths.

    Free space is the street grid between buildings (a few buildings get a courtyard notch, so the free
    space is not a perfect lattice); the network runs along the street centrelines, in world metres
    (origin at the map's bottom-left corner).
    """
    rng = np.random.default_rng(spec.seed)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    pitch, w_m, h_m = _lattice(spec)
    res = spec.resolution_m
    w, h = round(w_m / res), round(h_m / res)
    free = np.ones((h, w), dtype=bool)
    for bx in range(spec.blocks_x):
        for by in range(spec.blocks_y):
            x0, y0 = spec.street_m + bx * pitch, spec.street_m + by * pitch
            c0, c1 = round(x0 / res), round((x0 + spec.block_m) / res)
            r0, r1 = h - round((y0 + spec.block_m) / res), h - round(y0 / res)
            free[r0:r1, c0:c1] = False
            if rng.random() < 0.3:  # a plaza cut into the block
                d = round(rng.uniform(5, 12) / res)
                free[r0 : r0 + d, c0 : c0 + d] = True
    free[[0, -1], :] = False
    free[:, [0, -1]] = False
    img = np.where(free, 254, 0).astype(np.uint8)
    pgm = folder / f"{name}.pgm"
    pgm.write_bytes(f"P5\n# socnav synthetic city seed={spec.seed}\n{w} {h}\n255\n".encode() + img.tobytes())
    yml = folder / f"{name}.yaml"
    yml.write_text(f"image: {pgm.name}\nresolution: {res}\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
                   "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    half = spec.street_m / 2
    xs = [half + i * pitch for i in range(spec.blocks_x + 1)]
    ys = [half + j * pitch for j in range(spec.blocks_y + 1)]
    lines = []
    for x in xs:  # vertical streets, split at every crossing so that they join there
        lines += [[[x, ys[j]], [x, ys[j + 1]]] for j in range(len(ys) - 1)]
    for y in ys:
        lines += [[[xs[i], y], [xs[i + 1], y]] for i in range(len(xs) - 1)]
    net = folder / f"{name}_network.geojson"
    net.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {}, "geometry": {"type": "LineString", "coordinates": c}} for c in lines]}) + "\n")
    return yml, net


# -- the semantic city --------------------------------------------------------------------------------
@dataclass(frozen=True)
class SemanticCitySpec:
    """The demo city as a semantic label map (class ids of `sim.classes`).

    The lattice is `CitySpec`'s: `blocks_x` x `blocks_y` building blocks of `block_m` a side, `street_m`
    apart (and from the map's edge). Each street holds, from a block's face outwards: the block's
    sidewalk ring (`sidewalk_m`), sometimes a verge strip (`strip_m` of lawn or green belt, maybe with
    a flower bed), the road, then the next block's verge and ring. Along the map's edge a band of
    buildings `sidewalk_m` wide closes the city. Crosswalks `crosswalk_m` wide, centred on the rings'
    centrelines, cross every road arm that has a ring on both sides; plazas are notches cut into a
    block at one of its corners, some with a flower bed in their inner corner.
    """

    blocks_x: int = 4
    blocks_y: int = 3
    block_m: float = 40.0
    street_m: float = 12.0
    resolution_m: float = 0.25
    seed: int = 0
    sidewalk_m: float = 3.0
    crosswalk_m: float = 3.0
    strip_m: float = 1.0  # verge between a sidewalk ring and the road
    strip_probability: float = 0.5  # per block side
    flower_bed_probability: float = 0.3  # per verge strip: a 2 m flower bed in it
    plaza_probability: float = 0.3  # per block
    plaza_m: tuple[float, float] = (5.0, 12.0)  # side range of a plaza notch

    def __post_init__(self) -> None:
        from ..errors import ConfigError

        road_m = self.street_m - 2 * (self.sidewalk_m + self.strip_m)
        if self.blocks_x < 1 or self.blocks_y < 1 or self.resolution_m <= 0 or self.block_m <= 0:
            raise ConfigError(None, "blocks_x/blocks_y/block_m/resolution_m", "need >= 1 block and positive sizes")
        if self.sidewalk_m < 1.0 or self.crosswalk_m < 1.0 or self.strip_m < 0 or road_m < 2.0:
            raise ConfigError(None, "street_m/sidewalk_m/crosswalk_m/strip_m",
                              f"need sidewalk_m, crosswalk_m >= 1 m and a road of >= 2 m between the verges "
                              f"(street_m - 2 (sidewalk_m + strip_m) = {road_m:g} m)")
        lo, hi = self.plaza_m
        if not 0 < lo <= hi < self.block_m / 2:
            raise ConfigError(None, "plaza_m", f"need 0 < min <= max < block_m / 2, got {self.plaza_m}")


# Classes the semantic city paints, listed in its legend (ids and names of `sim.classes`).
SEMANTIC_CITY_CLASSES = ("sidewalk", "crosswalk", "road", "plaza", "lawn", "green_belt", "flower_bed", "building")


class _Painter:
    """Paints world-metre rectangles into a label image (row 0 at the top, origin at the bottom left)."""

    def __init__(self, w_m: float, h_m: float, res: float, fill: int) -> None:
        self.res = res
        self.h, self.w = round(h_m / res), round(w_m / res)
        self.labels = np.full((self.h, self.w), fill, dtype=np.uint8)

    def rect(self, x0: float, y0: float, x1: float, y1: float, cls: int) -> None:
        c0, c1 = round(min(x0, x1) / self.res), round(max(x0, x1) / self.res)
        r0, r1 = self.h - round(max(y0, y1) / self.res), self.h - round(min(y0, y1) / self.res)
        self.labels[max(r0, 0) : max(r1, 0), max(c0, 0) : max(c1, 0)] = cls


def _block_box(spec: SemanticCitySpec, bx: int, by: int) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) world metres of a block's building footprint."""
    pitch = spec.block_m + spec.street_m
    x0, y0 = spec.street_m + bx * pitch, spec.street_m + by * pitch
    return x0, y0, x0 + spec.block_m, y0 + spec.block_m


def _paint_verges(p: _Painter, spec: SemanticCitySpec, box: tuple[float, float, float, float],
                  rng: np.random.Generator, ids: dict[str, int]) -> None:
    """Verge strips between a block's ring and the road, side by side (south, east, north, west).

    Strips stop `margin` short of the block's corners so that crosswalks (at the corners) stay clear."""
    x0, y0, x1, y1 = box
    s, t = spec.sidewalk_m, spec.strip_m
    margin = 2.0
    sides = ((x0 + margin, y0 - s - t, x1 - margin, y0 - s), (x1 + s, y0 + margin, x1 + s + t, y1 - margin),
             (x0 + margin, y1 + s, x1 - margin, y1 + s + t), (x0 - s - t, y0 + margin, x0 - s, y1 - margin))
    for k, (a0, b0, a1, b1) in enumerate(sides):
        if t <= 0 or rng.random() >= spec.strip_probability:
            continue
        p.rect(a0, b0, a1, b1, ids["lawn"] if rng.random() < 0.5 else ids["green_belt"])
        if rng.random() < spec.flower_bed_probability:  # a 2 m flower bed somewhere along the strip
            along = (a1 - a0) if k % 2 == 0 else (b1 - b0)
            at = float(rng.uniform(0.0, along - 2.0))
            if k % 2 == 0:
                p.rect(a0 + at, b0, a0 + at + 2.0, b1, ids["flower_bed"])
            else:
                p.rect(a0, b0 + at, a1, b0 + at + 2.0, ids["flower_bed"])


def _paint_plaza(p: _Painter, spec: SemanticCitySpec, box: tuple[float, float, float, float],
                 rng: np.random.Generator, ids: dict[str, int]) -> None:
    """A plaza notch at one corner of a block (drawn always, so every block takes the same draws)."""
    x0, y0, x1, y1 = box
    want = rng.random() < spec.plaza_probability
    corner = int(rng.integers(4))
    d = round(float(rng.uniform(*spec.plaza_m)) / spec.resolution_m) * spec.resolution_m
    if not want:
        return
    cx, sx = (x0, 1.0) if corner in (0, 3) else (x1, -1.0)  # the corner and the direction into the block
    cy, sy = (y0, 1.0) if corner in (0, 1) else (y1, -1.0)
    p.rect(cx, cy, cx + sx * d, cy + sy * d, ids["plaza"])
    if d >= 8.0:  # a flower bed in the inner corner, 3 m from the walking ring
        p.rect(cx + sx * 3.0, cy + sy * 3.0, cx + sx * d, cy + sy * d, ids["flower_bed"])


def write_semantic_city(folder: Path, name: str = "city", spec: SemanticCitySpec = SemanticCitySpec()) -> tuple[Path, Path]:
    """Write `{name}.png` (single-channel class ids of `sim.classes`), `{name}.yaml` (its legend, as
    `maps.load_semantic` reads it) and `{name}_network.geojson`; returns (legend yaml, network) paths.

    The network (LineStrings in world metres, origin at the map's bottom-left corner) is the centreline
    of every sidewalk ring (`sidewalk_m / 2` from the building face, 4 edges a ring, meeting at its
    corners) and of every crosswalk, each joining two ring corners; so edges meet only at shared
    endpoints, and every edge keeps `sidewalk_m / 2` (or `crosswalk_m / 2`) from non-walkable cells.
    Same spec -> byte-identical files.
    """
    import cv2

    from .classes import BY_NAME

    ids = {n: BY_NAME[n].id for n in SEMANTIC_CITY_CLASSES}
    rng = np.random.default_rng(spec.seed)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    pitch, w_m, h_m = _lattice(spec)
    s, half, cw = spec.sidewalk_m, spec.sidewalk_m / 2, spec.crosswalk_m / 2
    p = _Painter(w_m, h_m, spec.resolution_m, ids["road"])
    # The edge band: buildings (the city goes on beyond the map, and nothing walks off it).
    p.rect(0, 0, w_m, s, ids["building"])
    p.rect(0, h_m - s, w_m, h_m, ids["building"])
    p.rect(0, 0, s, h_m, ids["building"])
    p.rect(w_m - s, 0, w_m, h_m, ids["building"])
    boxes = {(bx, by): _block_box(spec, bx, by) for bx in range(spec.blocks_x) for by in range(spec.blocks_y)}
    for key in sorted(boxes):
        x0, y0, x1, y1 = boxes[key]
        p.rect(x0 - s, y0 - s, x1 + s, y1 + s, ids["sidewalk"])
        p.rect(x0, y0, x1, y1, ids["building"])
    for key in sorted(boxes):  # random draws in block order: the layout is a function of the seed
        _paint_plaza(p, spec, boxes[key], rng, ids)
        _paint_verges(p, spec, boxes[key], rng, ids)
    lines: list[list[list[float]]] = []
    for key in sorted(boxes):
        x0, y0, x1, y1 = boxes[key]
        a, b, c, d = (x0 - half, y0 - half), (x1 + half, y0 - half), (x1 + half, y1 + half), (x0 - half, y1 + half)
        lines += [[list(a), list(b)], [list(b), list(c)], [list(c), list(d)], [list(d), list(a)]]
    for (bx, by), (x0, y0, x1, y1) in sorted(boxes.items()):
        if (bx + 1, by) in boxes:  # across the road east of the block, at its two corners
            for yc in (y0 - half, y1 + half):
                p.rect(x1 + s, yc - cw, x1 + spec.street_m - s, yc + cw, ids["crosswalk"])
                lines.append([[x1 + half, yc], [x1 + spec.street_m - half, yc]])
        if (bx, by + 1) in boxes:  # across the road north of the block
            for xc in (x0 - half, x1 + half):
                p.rect(xc - cw, y1 + s, xc + cw, y1 + spec.street_m - s, ids["crosswalk"])
                lines.append([[xc, y1 + half], [xc, y1 + spec.street_m - half]])
    png = folder / f"{name}.png"
    if not cv2.imwrite(str(png), p.labels, [cv2.IMWRITE_PNG_COMPRESSION, 6]):
        raise OSError(f"{png}: cannot write the label image")
    legend = "\n".join(f"  - {{id: {ids[n]}, name: {n}}}" for n in sorted(ids, key=ids.__getitem__))
    yml = folder / f"{name}.yaml"
    yml.write_text(f"# socnav synthetic semantic city seed={spec.seed}\nimage: {png.name}\nresolution: {spec.resolution_m}\n"
                   f"origin: [0.0, 0.0, 0.0]\nclasses:\n{legend}\n")
    net = folder / f"{name}_network.geojson"
    features = [{"type": "Feature", "properties": {},
                 "geometry": {"type": "LineString", "coordinates": [[round(v, 6) for v in pt] for pt in c]}} for c in lines]
    net.write_text(json.dumps({"type": "FeatureCollection", "features": features}) + "\n")
    return yml, net
