"""shapely adapter: geometry checks and repairs of image polygons. Every shapely call lives here.

A polygon is an [N, 2] float64 array of (x, y) pixel coordinates (x right, y down; integers are pixel
centres, OpenCV's convention), stored open: the closing edge from the last vertex back to the first is
implied, so the first vertex is not repeated at the end.

A polygon must lie in the image: every vertex within [-0.5, W - 0.5] x [-0.5, H - 0.5] (the outer edges
of the border pixels) grown by `BOUNDS_TOLERANCE_PX`. The tolerance is half a pixel because annotation
tools that count coordinates from pixel corners (LabelMe, CVAT: 0..W) put a vertex clicked on the
image's right or bottom edge at W or H, half a pixel beyond the last pixel's outer edge; a vertex
farther out than that is in another image's frame or a unit error.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon as _ShapelyPolygon

BOUNDS_TOLERANCE_PX = 0.5
MIN_AREA_PX2 = 1e-9  # below this a polygon has no area (all vertices on one line, or repeated)


# Reason codes of `polygon_issues`, stable (import manifests count problems by them).
ISSUE_CODES = ("bad_points", "not_finite", "closed_twice", "too_few_vertices", "too_many_vertices", "outside_image",
               "zero_area", "self_intersection")


def polygon_problems(xy: np.ndarray, width: int, height: int, max_vertices: int) -> list[str]:
    """Every problem of one image polygon, in words; empty when it is usable (`polygon_issues`' messages)."""
    return [msg for _, msg in polygon_issues(xy, width, height, max_vertices)]


def polygon_issues(xy: np.ndarray, width: int, height: int, max_vertices: int) -> list[tuple[str, str]]:
    """Every problem of one image polygon as (code, message) pairs (codes: `ISSUE_CODES`); empty when usable.

    Args:
        xy: [N, 2] (x, y) pixel coordinates, open (see the module docstring).
        width, height: the image size in pixels.
        max_vertices: the most vertices a polygon may have.

    Checks: the shape [N, 2]; finite values; not closed twice (the first vertex repeated at the end);
    at least 3 distinct vertices; at most `max_vertices`; inside the image (with the tolerance);
    non-zero area; simple (no self-intersection or self-touching: shapely's validity, with its reason
    and location). Checks that need finite coordinates are skipped when some are not.
    """
    try:
        pts = np.asarray(xy, dtype=np.float64)
    except (TypeError, ValueError):
        return [("bad_points", "not an array of (x, y) numbers")]
    if pts.ndim != 2 or pts.shape[1] != 2:
        return [("bad_points", f"shape {list(pts.shape)}: expected [N, 2] (x, y) vertices")]
    if not np.isfinite(pts).all():
        bad = int(np.flatnonzero(~np.isfinite(pts).all(axis=1))[0])
        return [("not_finite", f"vertex {bad} is not finite ({pts[bad, 0]}, {pts[bad, 1]})")]
    out: list[tuple[str, str]] = []
    if len(pts) >= 2 and np.array_equal(pts[0], pts[-1]):
        out.append(("closed_twice", "closed twice: the last vertex repeats the first (store polygons open)"))
        pts = pts[:-1]
    distinct = len(np.unique(pts, axis=0))
    if distinct < 3:
        out.append(("too_few_vertices", f"{distinct} distinct vertices: a polygon needs at least 3"))
        return out
    if len(pts) > max_vertices:
        out.append(("too_many_vertices", f"{len(pts)} vertices: more than the {max_vertices} allowed"))
    lo, x_hi, y_hi = -0.5 - BOUNDS_TOLERANCE_PX, width - 0.5 + BOUNDS_TOLERANCE_PX, height - 0.5 + BOUNDS_TOLERANCE_PX
    outside = np.flatnonzero((pts[:, 0] < lo) | (pts[:, 0] > x_hi) | (pts[:, 1] < lo) | (pts[:, 1] > y_hi))
    if outside.size:
        k = int(outside[0])
        more = f" (and {outside.size - 1} more)" if outside.size > 1 else ""
        out.append(("outside_image", f"vertex {k} at ({pts[k, 0]:g}, {pts[k, 1]:g}) lies outside the {width}x{height} "
                    f"image{more}: vertices must lie within [-0.5, {width - 0.5:g}] x [-0.5, {height - 0.5:g}] "
                    f"(+-{BOUNDS_TOLERANCE_PX:g} px)"))
    poly = _ShapelyPolygon(pts)
    spread = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    if spread[1] <= 1e-9 * max(1.0, spread[0]):
        out.append(("zero_area", "zero area: the vertices lie on one line"))
    elif not poly.is_valid:  # a bow-tie too: its signed areas cancel, but it crosses itself
        out.append(("self_intersection", f"not simple: {shapely.is_valid_reason(poly)}"))
    elif not poly.area > MIN_AREA_PX2:
        out.append(("zero_area", "zero area"))
    return out


def open_ring(xy: np.ndarray) -> np.ndarray:
    """A polygon as stored: [N, 2] float64 without consecutive repeated vertices and without the closing
    repeat of the first vertex (annotation tools may write rings closed, or a vertex twice on a double
    click). Rows that are not finite are kept, for `polygon_issues` to name."""
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if len(pts) > 1:
        moved = (pts[1:] != pts[:-1]).any(axis=1)
        if not moved.all():
            pts = pts[np.concatenate(([True], moved))]
    while len(pts) > 1 and (pts[0] == pts[-1]).all():
        pts = pts[:-1]
    return pts


def shapely_validity(rings: list[np.ndarray], vectorised: bool = True) -> np.ndarray:
    """[P] bool: shapely's own validity check alone (`is_valid`), nothing else: the baseline the polygon
    import benchmark (bench/polygons.py) compares its parse + convert + full check against. `vectorised`
    builds all polygons in one call (shapely 2's array API); else one `Polygon(...).is_valid` each."""
    if not vectorised:
        return np.array([_ShapelyPolygon(r).is_valid for r in rings], dtype=bool)
    if not rings:
        return np.zeros(0, dtype=bool)
    n = np.array([len(r) for r in rings])
    xy = np.concatenate(rings).reshape(-1, 2)
    return shapely.is_valid(shapely.polygons(shapely.linearrings(xy, indices=np.repeat(np.arange(len(rings)), n))))


def _exteriors(geom: shapely.Geometry) -> list[np.ndarray]:
    """The open exterior rings of every polygon with area in a geometry (collections included)."""
    parts = [geom] if isinstance(geom, _ShapelyPolygon) else list(getattr(geom, "geoms", []))
    out = []
    for part in parts:
        if isinstance(part, _ShapelyPolygon):
            if part.area > MIN_AREA_PX2:
                out.append(np.asarray(part.exterior.coords, dtype=np.float64)[:-1])
        elif hasattr(part, "geoms"):
            out.extend(_exteriors(part))
    return out


def valid_parts(xy: np.ndarray) -> list[np.ndarray]:
    """Simple polygons (open [M, 2] exteriors) covering a possibly self-touching or self-crossing
    polygon: shapely's `make_valid` split at the crossings, parts without area and the parts' own
    holes dropped. In order of decreasing area (ties by first vertex), so the result is deterministic."""
    pts = np.asarray(xy, dtype=np.float64)
    if len(pts) < 3:
        return []
    rings = _exteriors(shapely.make_valid(_ShapelyPolygon(pts)))
    return sorted(rings, key=lambda r: (-_ShapelyPolygon(r).area, tuple(r[0])))


def simplify_ring(xy: np.ndarray, tolerance_px: float) -> np.ndarray:
    """A simple polygon simplified within `tolerance_px` (Douglas-Peucker that preserves topology, so
    a simple polygon stays simple); open [M, 2], or [0, 2] when nothing with area is left."""
    rings = _exteriors(_ShapelyPolygon(np.asarray(xy, dtype=np.float64)).simplify(tolerance_px, preserve_topology=True))
    return rings[0] if rings else np.zeros((0, 2))


def polygons_ok(xy: np.ndarray, offsets: np.ndarray, width: np.ndarray, height: np.ndarray, max_vertices: int) -> np.ndarray:
    """A vectorised screen of many polygons: [P] bool, True where `polygon_problems` finds nothing.

    Args:
        xy: [V, 2] the vertices of every polygon, one after the other.
        offsets: [P + 1] polygon p is xy[offsets[p]:offsets[p + 1]].
        width, height: [P] the image size of each polygon.
    One pass of shapely's vectorised validity and area over all polygons: the validator runs the
    per-polygon `polygon_problems` (which says what is wrong) only where this says False.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    offsets = np.asarray(offsets, dtype=np.int64)
    n = np.diff(offsets)
    ok = (n >= 3) & (n <= max_vertices)
    if not len(n):
        return ok
    poly_of = np.repeat(np.arange(len(n)), n)
    w = np.asarray(width, dtype=np.float64)[poly_of]
    h = np.asarray(height, dtype=np.float64)[poly_of]
    lo = -0.5 - BOUNDS_TOLERANCE_PX
    # NaN compares False: a non-finite vertex fails this test too.
    fine = (xy[:, 0] >= lo) & (xy[:, 1] >= lo) & (xy[:, 0] <= w - 0.5 + BOUNDS_TOLERANCE_PX) \
        & (xy[:, 1] <= h - 0.5 + BOUNDS_TOLERANCE_PX)
    some = n > 0
    ok[some] &= np.logical_and.reduceat(fine, offsets[:-1][some]) if fine.size else True
    first, last = offsets[:-1], offsets[1:] - 1
    closed = np.zeros(len(n), dtype=bool)
    has = n >= 2
    closed[has] = (xy[first[has]] == xy[last[has]]).all(axis=1)
    ok &= ~closed
    idx = np.flatnonzero(ok)
    if idx.size:
        if idx.size == len(n):
            rings = shapely.linearrings(xy, indices=poly_of)
        else:  # ring k is polygon idx[k]: renumber the kept vertices' polygon indices densely
            keep = ok[poly_of]
            rings = shapely.linearrings(xy[keep], indices=np.searchsorted(idx, poly_of[keep]))
        polys = shapely.polygons(rings)
        ok[idx] = (shapely.area(polys) > MIN_AREA_PX2) & shapely.is_valid(polys)
    return ok
