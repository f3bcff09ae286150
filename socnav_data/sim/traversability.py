"""Auto traversability labels: a rendered frame's class-id map -> the paper's traversability polygons.

Appendix A.2's annotation protocol, applied to exact class maps instead of a person's eye:
  1. walkable pixels: the socially traversable classes (`classes.TRAVERSABLE_IDS`: sidewalks,
     crosswalks, plazas, ...; never roads, bike lanes, lawns, flower beds);
  2. only the region directly connected to the camera's viewpoint (`viewpoint_region`): one connected
     component of the walkable pixels, found in the image's bottom band where the camera stands.
     A polygon spans every connected surface (sidewalk into plaza, across a crosswalk); isolated
     regions are dropped. A safety island is kept exactly when a crosswalk joins it to the camera's
     region, since crosswalk pixels are walkable;
  3. coarse, low-vertex polygons (`region_polygons`): the region's outer boundary as "traversable"
     polygons and its holes (an obstacle or a person standing on the sidewalk) as "non_traversable"
     ones; pieces and holes smaller than `min_area_px` dropped, vertices reduced by Douglas-Peucker.
The polygons' own raster is compared with the region (`AutoLabel.iou`) so every label says how well
its coarse polygons cover what they stand for.

Coordinates are pixels, x right, y down, integers at pixel centres (OpenCV's convention). A region
is the polygons' raster (`rasterise`): the union of the traversable polygons less the union of the
non-traversable ones (filled edges included, as `cv2.fillPoly` fills them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ConfigError, FrameError, SchemaError
from ..io.polygons import polygon_problems, simplify_ring, valid_parts
from . import classes
from .maps import NOT_TRAVERSABLE, SOCIALLY_TRAVERSABLE

TRAVERSABLE = "traversable"
NON_TRAVERSABLE = "non_traversable"
_NOT_LABELS = ("sky", "mesh", "mesh_floor")  # render-only classes: no annotator names these surfaces
# Polygon labels: the two generic ones, then the appendix's surface names (classes.py and maps.py).
TRAVERSABLE_LABELS: tuple[str, ...] = (TRAVERSABLE, *sorted(
    {c.name for c in classes.CLASSES if c.traversable and c.name not in _NOT_LABELS} | set(SOCIALLY_TRAVERSABLE)))
NON_TRAVERSABLE_LABELS: tuple[str, ...] = (NON_TRAVERSABLE, *sorted(
    {c.name for c in classes.CLASSES if not c.traversable and c.name not in _NOT_LABELS} | set(NOT_TRAVERSABLE)))
KNOWN_LABELS: tuple[str, ...] = TRAVERSABLE_LABELS + NON_TRAVERSABLE_LABELS
REFERENCE_WIDTH_PX = 640  # PolygonSpec's pixel tolerances are given at this image width
_EPSILON_GROWTH = 1.25  # the vertex cap raises the tolerance by this factor until it holds
_MAX_GROWTH = 80  # 1.25^80 ~ 6e7 x the tolerance: beyond any image; a part still over the cap is dropped
_SHIFT = 4  # fillPoly's fixed-point bits: fractional vertices are rasterised at 1/16 px


@dataclass(frozen=True)
class PolygonSpec:
    """How auto labels are made.

    `epsilon_px` and `min_area_px` are given for a 640 px wide image and scale with the image (the
    tolerance with the width, the area with its square), so a label is equally coarse, as a fraction
    of the frame, at 224 or 1280 px (`epsilon_for`, `min_area_for`).
    """

    epsilon_px: float = 2.0  # cv2.approxPolyDP tolerance at 640 px width
    min_area_px: float = 64.0  # pieces and holes with fewer pixels (at 640 px width) are dropped
    max_vertices: int = 64  # per polygon: the tolerance grows until it holds
    seed_rows: float = 0.1  # the bottom band (fraction of the height) in which the viewpoint's region is sought
    connectivity: int = 4  # pixel connectivity of walkable regions (4: a diagonal touch does not join)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.epsilon_px) and self.epsilon_px > 0):
            raise ConfigError(None, "epsilon_px", f"{self.epsilon_px} is not a positive tolerance in pixels")
        if not (math.isfinite(self.min_area_px) and self.min_area_px >= 0):
            raise ConfigError(None, "min_area_px", f"{self.min_area_px} is not a non-negative area in pixels")
        if self.max_vertices < 3:
            raise ConfigError(None, "max_vertices", f"{self.max_vertices}: a polygon needs at least 3 vertices")
        if not 0 < self.seed_rows <= 1:
            raise ConfigError(None, "seed_rows", f"{self.seed_rows} is not a fraction of the image height in (0, 1]")
        if self.connectivity not in (4, 8):
            raise ConfigError(None, "connectivity", f"{self.connectivity} is not 4 or 8")

    def epsilon_for(self, width_px: int) -> float:
        """The approxPolyDP tolerance (px) at an image width."""
        return self.epsilon_px * width_px / REFERENCE_WIDTH_PX

    def min_area_for(self, width_px: int) -> float:
        """The smallest kept piece or hole (px) at an image width."""
        return self.min_area_px * (width_px / REFERENCE_WIDTH_PX) ** 2


@dataclass(frozen=True, eq=False)  # eq=False: fields are arrays, compare them with np.array_equal
class Polygon:
    """One labelled polygon in pixel coordinates."""

    label: str  # "traversable" for an outer boundary, "non_traversable" for a hole in it (or a surface name)
    xy_px: np.ndarray  # [N, 2] float64 (x right, y down; integers are pixel centres), open (first != last)


@dataclass(frozen=True, eq=False)
class AutoLabel:
    """The auto label of one frame."""

    polygons: tuple[Polygon, ...]
    region: np.ndarray  # [H, W] bool: the kept region (connected to the viewpoint)
    polygon_mask: np.ndarray  # [H, W] bool: the polygons rasterised (outer filled, holes cleared)
    iou: float  # IoU(polygon_mask, region); 1.0 when both are empty
    reason: str  # "" or why there are no polygons: no_walkable_ground_in_view, not_connected_to_viewpoint, region_too_small


def label_traversable(label: str) -> bool:
    """Whether a polygon label marks walkable ground (True) or ground to keep off (False).

    Raises `SchemaError` for a label outside `KNOWN_LABELS`."""
    if label in TRAVERSABLE_LABELS:
        return True
    if label in NON_TRAVERSABLE_LABELS:
        return False
    raise SchemaError(None, "polygon_label", f"unknown label '{label}'", f"use one of {', '.join(KNOWN_LABELS)}")


def _class_map(class_id: np.ndarray) -> np.ndarray:
    arr = np.asarray(class_id)
    if arr.ndim != 2 or arr.size == 0 or not np.issubdtype(arr.dtype, np.integer):
        raise FrameError(None, "class_id", f"expected a non-empty [H, W] integer class-id map, got {arr.dtype} {list(arr.shape)}",
                         "pass the renderer's per-pixel class ids (sim.classes ids)")
    return arr


def traversable_mask(class_id: np.ndarray, traversable_ids: tuple[int, ...] = classes.TRAVERSABLE_IDS) -> np.ndarray:
    """[H, W] integer class ids -> [H, W] bool: pixels of a socially traversable class."""
    cid = _class_map(class_id)
    ids = np.asarray(traversable_ids, dtype=np.int64)
    lo, hi = int(cid.min()), int(cid.max())
    if lo < 0 or hi > 65535:  # ids outside any class table: the general (slower) membership test
        return np.isin(cid, ids)
    lut = np.zeros(hi + 1, dtype=bool)  # a lookup table: ~10x faster than np.isin on a frame
    lut[ids[ids <= hi]] = True
    return lut[cid]


def viewpoint_region(mask: np.ndarray, spec: PolygonSpec) -> np.ndarray:
    """The walkable region connected to the camera's viewpoint: [H, W] bool -> [H, W] bool.

    The camera stands below the image's bottom edge, so its region shows in the bottom band (the last
    ceil(seed_rows * H) rows). Rule, among the components (`spec.connectivity`) reaching into the band:
      1. the one under the image's bottom-centre: the component holding the lowest walkable pixel of
         the centre column(s) within the band (the ground just ahead of the camera; for a camera at
         the kerb, the surface it stands on rather than the one across the road);
      2. if the centre column has no walkable pixel in the band (the camera stands on the road's
         edge, or a person is right in front), the component with the most pixels in the band, ties
         to the one reaching nearest the centre column, then to the first in scan order.
    Empty when no walkable pixel lies in the band.
    """
    mask = np.asarray(mask, dtype=bool)
    h, w = mask.shape
    rows = min(h, max(1, math.ceil(spec.seed_rows * h)))
    n, lab = cv2.connectedComponents(mask.astype(np.uint8), connectivity=spec.connectivity, ltype=cv2.CV_32S)
    band = lab[h - rows :]
    centre = band[:, sorted({(w - 1) // 2, w // 2})]
    hit = np.flatnonzero((centre > 0).any(axis=1))
    if hit.size:
        row = centre[hit[-1]]
        best = int(row[row > 0][0])
    else:
        counts = np.bincount(band.ravel(), minlength=n)
        counts[0] = 0
        if counts.max() == 0:
            return np.zeros_like(mask)
        cols = np.arange(w)
        off = np.abs(cols - (w - 1) / 2)
        nearest = np.full(n, np.inf)
        np.minimum.at(nearest, band.ravel(), np.broadcast_to(off, band.shape).ravel())
        tied = np.flatnonzero(counts == counts.max())
        best = int(min(tied, key=lambda k: (nearest[k], k)))
    return lab == best


def _drop_small(mask: np.ndarray, min_area: float) -> np.ndarray:
    """The mask without its 8-connected pieces (as contours trace them) of fewer than `min_area` pixels."""
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    keep = stats[:, cv2.CC_STAT_AREA] >= min_area
    keep[0] = False
    return keep[lab]


def _holes(pieces: np.ndarray, min_area: float) -> np.ndarray:
    """The holes of a mask with at least `min_area` pixels: background pieces, 4-connected (the dual of
    the pieces' 8-connectivity), that do not reach the image's edge."""
    n, lab, stats, _ = cv2.connectedComponentsWithStats((~pieces).astype(np.uint8), connectivity=4, ltype=cv2.CV_32S)
    h, w = pieces.shape
    x0, y0 = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
    x1, y1 = x0 + stats[:, cv2.CC_STAT_WIDTH], y0 + stats[:, cv2.CC_STAT_HEIGHT]
    keep = (x0 > 0) & (y0 > 0) & (x1 < w) & (y1 < h) & (stats[:, cv2.CC_STAT_AREA] >= min_area)
    keep[0] = False  # label 0 is the pieces themselves
    return keep[lab]


def _outlines(mask: np.ndarray) -> list[np.ndarray]:
    """[N, 2] int pixel outlines (boundary pixel centres) of a mask's 8-connected pieces, biggest first."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    outs = [c.reshape(-1, 2) for c in contours]
    return sorted(outs, key=lambda c: (-cv2.contourArea(c), int(c[0, 1]), int(c[0, 0])))


def _coarse(outline: np.ndarray, spec: PolygonSpec, w: int, h: int) -> list[np.ndarray]:
    """Coarse simple polygons of one outline: approxPolyDP at the spec's tolerance, raised until the
    vertex cap holds. An outline that retraces itself (a one-pixel neck or spur) or an approximation
    that crosses itself (a narrow passage) is split into simple parts and simplified with topology
    preserved instead, so every polygon returned passes `polygon_problems`."""
    eps = spec.epsilon_for(w)
    for _ in range(_MAX_GROWTH):
        approx = cv2.approxPolyDP(outline.reshape(-1, 1, 2), eps, True).reshape(-1, 2).astype(np.float64)
        if len(approx) <= spec.max_vertices:
            break
        eps *= _EPSILON_GROWTH
    if not polygon_problems(approx, w, h, spec.max_vertices):
        return [approx]
    out = []
    for part in valid_parts(outline):
        tol = spec.epsilon_for(w)
        for _ in range(_MAX_GROWTH):
            simple = simplify_ring(part, tol)
            if len(simple) <= spec.max_vertices:
                break
            tol *= _EPSILON_GROWTH
        if 3 <= len(simple) and not polygon_problems(simple, w, h, spec.max_vertices):
            out.append(simple)
    return out


def region_polygons(region: np.ndarray, spec: PolygonSpec = PolygonSpec()) -> tuple[Polygon, ...]:
    """[H, W] bool region -> its coarse polygons: "traversable" outer boundaries (biggest first), then
    "non_traversable" holes.

    Pieces and holes of fewer than `spec.min_area_for(W)` pixels are dropped (a small obstacle is
    covered over). Outer boundaries pass through the region's boundary pixels, holes through the hole's
    own boundary pixels, so that `rasterise` gives the region back up to the simplification. A piece
    lying inside another piece's hole is dropped with the hole (it is isolated from that piece).
    Every polygon has 3 to `spec.max_vertices` vertices and is simple.
    """
    region = np.asarray(region, dtype=bool)
    h, w = region.shape
    min_area = spec.min_area_for(w)
    pieces = _drop_small(region, min_area)
    holes = _holes(pieces, min_area)
    out = []
    for mask, label in ((pieces, TRAVERSABLE), (holes, NON_TRAVERSABLE)):
        for outline in _outlines(mask):
            out.extend(Polygon(label, xy) for xy in _coarse(outline, spec, w, h))
    return tuple(out)


def rasterise(polygons: tuple[Polygon, ...] | list[Polygon], height: int, width: int) -> np.ndarray:
    """Polygons -> [height, width] bool: the union of the traversable polygons (`label_traversable`)
    less the union of the non-traversable ones; each polygon covers the pixels `cv2.fillPoly` fills,
    its edges included. Polygons with fewer than 3 vertices cover nothing. Raises `SchemaError` for an
    unknown label."""
    out = np.zeros((height, width), dtype=np.uint8)
    trav = [p for p in polygons if label_traversable(p.label)]
    rest = [p for p in polygons if not label_traversable(p.label)]
    for value, group in ((1, trav), (0, rest)):
        for p in group:
            xy = np.asarray(p.xy_px, dtype=np.float64)
            if len(xy) < 3:
                continue
            # One polygon a call: fillPoly given several fills their overlaps by the even-odd rule.
            cv2.fillPoly(out, [np.round(xy * (1 << _SHIFT)).astype(np.int32)], value, lineType=cv2.LINE_8, shift=_SHIFT)
    return out.astype(bool)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two bool masks; 1.0 when both are empty."""
    union = int(np.count_nonzero(a | b))
    return 1.0 if union == 0 else int(np.count_nonzero(a & b)) / union


def auto_label(class_id: np.ndarray, spec: PolygonSpec = PolygonSpec()) -> AutoLabel:
    """[H, W] integer class ids (sim.classes) -> the frame's auto traversability label.

    Raises `FrameError` when `class_id` is not a 2-D integer map."""
    cid = _class_map(class_id)
    h, w = cid.shape
    mask = traversable_mask(cid)
    empty = np.zeros((h, w), dtype=bool)
    if not mask.any():
        return AutoLabel((), empty, empty.copy(), 1.0, "no_walkable_ground_in_view")
    region = viewpoint_region(mask, spec)
    if not region.any():
        return AutoLabel((), region, empty, 1.0, "not_connected_to_viewpoint")
    polygons = region_polygons(region, spec)
    drawn = rasterise(polygons, h, w)
    return AutoLabel(polygons, region, drawn, mask_iou(drawn, region), "" if polygons else "region_too_small")
