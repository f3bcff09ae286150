"""Road networks: load (GeoJSON LineStrings or a node/edge JSON, in map world metres), check against the
map, extract from free space when a map has none, and plan on them.

A network is a `networkx.Graph`: nodes carry `xy` (world metres), edges `length_m`, `polyline_xy` ([M, 2])
and `start` (the node the polyline starts at). Shortest paths are networkx A* with the Euclidean
heuristic (networks have thousands of edges, not millions: a Python search is fine here).

Files must be UTF-8 JSON. Every coordinate must be finite and, when the loader is given the map's
`Extent`, lie within the map's box grown by its margin: a coordinate in another frame (UTM, degrees)
or a typo such as 1e300 is refused with a `MapError` naming the feature and position, instead of
becoming an edge whose check would densify it into billions of points. Coordinates a little off the
map stay allowed: `check_network` reports their edges as `off_map`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

from ..errors import MapError
from ..geometry import polyline_length
from .maps import OccupancyMap, read_utf8, show

SNAP_M = 1e-3  # vertices closer than this are one node (lines meet where they share a vertex)
MAX_LISTED = 5  # bad coordinates named in one error (the count says how many more)


@dataclass(frozen=True)
class Extent:
    """The world box (metres) network coordinates must lie in: the map's box grown by `margin_m`."""

    x_min_m: float
    y_min_m: float
    x_max_m: float
    y_max_m: float
    margin_m: float

    @staticmethod
    def around(m: OccupancyMap, margin_m: float) -> Extent:
        x0, y0, x1, y1 = m.world_bounds_m()
        return Extent(x0, y0, x1, y1, margin_m)

    def outside_m(self, pts: np.ndarray) -> np.ndarray:
        """[N] how far each [N, 2] point lies outside the map's box (0 inside; inf for non-finite points)."""
        with np.errstate(invalid="ignore", over="ignore"):
            dx = np.maximum.reduce([self.x_min_m - pts[:, 0], pts[:, 0] - self.x_max_m, np.zeros(len(pts))])
            dy = np.maximum.reduce([self.y_min_m - pts[:, 1], pts[:, 1] - self.y_max_m, np.zeros(len(pts))])
            d = np.hypot(dx, dy)
        return np.where(np.isfinite(pts).all(axis=1), d, np.inf)

    def describe(self) -> str:
        return (f"the map spans x {self.x_min_m:.1f}..{self.x_max_m:.1f} m, y {self.y_min_m:.1f}..{self.y_max_m:.1f} m; "
                f"coordinates may lie at most {self.margin_m:g} m outside it")


class _Positions:
    """Collects unusable coordinates while a file is read, to report them all in one error."""

    def __init__(self, path: Path, extent: Extent | None) -> None:
        self.path, self.extent = path, extent
        self.bad: list[tuple[str, str]] = []
        self.count = 0

    def ok(self, pts: np.ndarray, where: Callable[[int], str]) -> bool:
        """Whether every [N, 2] point is finite (and within the extent); records the others."""
        if self.extent is not None:
            dist = self.extent.outside_m(pts)
            bad = np.flatnonzero(dist > self.extent.margin_m)
        else:
            dist = np.zeros(len(pts))
            bad = np.flatnonzero(~np.isfinite(pts).all(axis=1))
        self.count += bad.size
        for j in bad[: max(0, MAX_LISTED - len(self.bad))]:
            x, y = pts[j]
            what = ("is not finite" if not (math.isfinite(x) and math.isfinite(y))
                    else f"lies {_metres(dist[j])} outside the map")
            self.bad.append((where(int(j)), f"({x:g}, {y:g}) {what}"))
        return bad.size == 0

    def raise_if_any(self) -> None:
        if not self.bad:
            return
        listed = "; ".join(f"{w} {m}" for w, m in self.bad)
        more = f" (and {self.count - len(self.bad)} more)" if self.count > len(self.bad) else ""
        hint = "give coordinates in the map's world frame, metres from the same origin as the map"
        if self.extent is not None:
            hint = f"{self.extent.describe()}; {hint}, or raise --set network_max_outside_m=..."
        raise MapError(self.path, self.bad[0][0], f"{self.count} unusable coordinate(s): {listed}{more}", hint)


def _metres(d: float) -> str:
    return f"{d:,.0f} m" if d < 1e7 else f"{d:.3g} m"


def _points(path: Path, value: Any, where: str) -> np.ndarray:
    """[N, >= 2] float64 positions of a JSON list, or `MapError`."""
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:  # strings, ragged lists, 400-digit integers
        raise MapError(path, where, f"not a list of [x, y] numbers: {show(value)}") from exc


def _add_edge(g: nx.Graph, a: int, b: int, poly: np.ndarray) -> None:
    """Add an edge (a < b orientation for its polyline); parallel edges keep the shortest."""
    if a == b:
        return
    if a > b:
        a, b, poly = b, a, poly[::-1]
    length = polyline_length(poly)
    if g.has_edge(a, b) and g.edges[a, b]["length_m"] <= length:
        return
    g.add_edge(a, b, length_m=length, polyline_xy=np.ascontiguousarray(poly, dtype=np.float64), start=a)


def _read_json(path: Path) -> Any:
    text = read_utf8(path, "a GeoJSON or node/edge JSON road network")
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise MapError(path, None, f"invalid JSON: {exc}") from exc
    except RecursionError as exc:
        raise MapError(path, None, "invalid JSON: nested too deeply") from exc
    except ValueError as exc:  # an integer longer than Python converts
        raise MapError(path, None, f"invalid JSON: {exc}") from exc


def load_geojson(path: Path, rec: Any = None, extent: Extent | None = None) -> nx.Graph:
    """GeoJSON FeatureCollection of LineString/MultiLineString features in map coordinates (metres).

    Every position must be finite (and within `extent` when given); all unusable ones are listed in
    one `MapError`, the first naming its feature and position."""
    path = Path(path)
    rec = _read_json(path) if rec is None else rec
    positions = _Positions(path, extent)
    if not isinstance(rec, dict) or rec.get("type") != "FeatureCollection" or not isinstance(rec.get("features"), list):
        raise MapError(path, "type", "expected a GeoJSON FeatureCollection with a features list")
    g = nx.Graph()
    ids: dict[tuple[int, int], int] = {}

    def node(xy: tuple[float, float]) -> int:
        key = (round(xy[0] / SNAP_M), round(xy[1] / SNAP_M))
        if key not in ids:
            ids[key] = len(ids)
            g.add_node(ids[key], xy=np.array(xy, dtype=np.float64))
        return ids[key]

    for k, feat in enumerate(rec["features"]):
        where = f"features[{k}].geometry"
        geom = feat.get("geometry") if isinstance(feat, dict) else None
        if not isinstance(geom, dict) or geom.get("type") not in ("LineString", "MultiLineString"):
            got = geom.get("type") if isinstance(geom, dict) else type(geom).__name__
            raise MapError(path, where, f"type {got}: only LineString and MultiLineString are road network edges")
        multi = geom["type"] == "MultiLineString"
        lines = geom.get("coordinates") if multi else [geom.get("coordinates")]
        if not isinstance(lines, list):
            raise MapError(path, f"{where}.coordinates", "missing or not a list")
        for li, line in enumerate(lines):
            pts = _points(path, line, f"{where}.coordinates")
            if pts.ndim != 2 or pts.shape[0] < 2 or pts.shape[1] < 2:
                raise MapError(path, f"{where}.coordinates",
                               f"a LineString needs >= 2 finite [x, y] positions, got shape {pts.shape}")
            pts = pts[:, :2]
            prefix = f"{where}.coordinates" + (f"[{li}]" if multi else "")
            if not positions.ok(pts, lambda j, prefix=prefix: f"{prefix}[{j}]"):
                continue
            for a, b in zip(pts[:-1], pts[1:], strict=True):  # every vertex is a node: lines join at shared vertices
                _add_edge(g, node(tuple(a)), node(tuple(b)), np.stack([a, b]))
    positions.raise_if_any()
    if g.number_of_edges() == 0:
        raise MapError(path, "features", "no LineString edges")
    return g


def load_graph_json(path: Path, rec: Any = None, extent: Extent | None = None) -> nx.Graph:
    """{"nodes": [{"id", "xy": [x, y]}], "edges": [{"from", "to"[, "polyline": [[x, y], ...]]}]} in metres.

    Coordinates are checked as `load_geojson` checks them."""
    path = Path(path)
    rec = _read_json(path) if rec is None else rec
    if not isinstance(rec, dict) or not isinstance(rec.get("nodes"), list) or not isinstance(rec.get("edges"), list):
        raise MapError(path, None, "expected {\"nodes\": [...], \"edges\": [...]}")
    positions = _Positions(path, extent)
    g = nx.Graph()
    index: dict[Any, int] = {}
    for k, n in enumerate(rec["nodes"]):
        xy = n.get("xy") if isinstance(n, dict) else None
        if not isinstance(xy, list) or len(xy) != 2 or not all(isinstance(v, (int, float)) for v in xy) or "id" not in n:
            raise MapError(path, f"nodes[{k}]", f"{show(n)} needs an id and xy [x, y]")
        if isinstance(n["id"], (list, dict)):
            raise MapError(path, f"nodes[{k}].id", f"{show(n['id'])} is not a string or a number")
        if n["id"] in index:
            raise MapError(path, f"nodes[{k}].id", f"id {show(n['id'])} listed twice")
        pt = _points(path, [xy], f"nodes[{k}].xy")
        positions.ok(pt, lambda _j, k=k: f"nodes[{k}].xy")
        index[n["id"]] = len(index)
        g.add_node(index[n["id"]], xy=pt[0])
    positions.raise_if_any()  # before the edges, which measure from their nodes
    for k, e in enumerate(rec["edges"]):
        if not isinstance(e, dict) or not _listed(e.get("from"), index) or not _listed(e.get("to"), index):
            raise MapError(path, f"edges[{k}]", f"{show(e)}: from/to must name listed node ids")
        a, b = index[e["from"]], index[e["to"]]
        pa, pb = g.nodes[a]["xy"], g.nodes[b]["xy"]
        poly = _points(path, e.get("polyline") or [pa, pb], f"edges[{k}].polyline")
        if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 2:
            raise MapError(path, f"edges[{k}].polyline", "needs >= 2 [x, y] points")
        if not positions.ok(poly, lambda j, k=k: f"edges[{k}].polyline[{j}]"):
            continue
        if np.hypot(*(poly[0] - pb)) <= SNAP_M and np.hypot(*(poly[-1] - pa)) <= SNAP_M:
            poly = poly[::-1]  # given from `to` to `from`
        if np.hypot(*(poly[0] - pa)) > SNAP_M or np.hypot(*(poly[-1] - pb)) > SNAP_M:
            raise MapError(path, f"edges[{k}].polyline", f"runs {poly[0].tolist()} -> {poly[-1].tolist()}, not between its "
                           f"nodes {pa.tolist()} and {pb.tolist()}", "start and end the polyline at its nodes")
        _add_edge(g, a, b, poly)
    positions.raise_if_any()
    if g.number_of_edges() == 0:
        raise MapError(path, "edges", "no edges")
    return g


def _listed(node_id: Any, index: dict[Any, int]) -> bool:
    """Whether a from/to value names a node (an unhashable value, a list say, names none)."""
    return not isinstance(node_id, (list, dict)) and node_id in index


def load_network(path: Path, extent: Extent | None = None) -> nx.Graph:
    """A road network file: GeoJSON (`"type": "FeatureCollection"`) or the node/edge JSON; coordinates
    outside `extent` (when given) or not finite are refused."""
    rec = _read_json(path)
    geo = isinstance(rec, dict) and rec.get("type") == "FeatureCollection"
    return load_geojson(path, rec, extent) if geo else load_graph_json(path, rec, extent)


@dataclass(frozen=True)
class EdgeProblem:
    """An edge that leaves traversable space or passes closer to obstacles than allowed."""

    edge: tuple[int, int]
    reason: str  # off_map | not_traversable | low_clearance
    worst_clearance_m: float
    where_xy_m: tuple[float, float]


def densify(poly: np.ndarray, step_m: float) -> np.ndarray:
    """Points along a polyline at about `step_m` (every vertex kept)."""
    out = [poly[:1]]
    for a, b in zip(poly[:-1], poly[1:], strict=True):
        n = max(1, math.ceil(float(np.hypot(*(b - a))) / step_m))
        t = np.arange(1, n + 1)[:, None] / n
        out.append(a + t * (b - a))
    return np.concatenate(out)


def check_network(g: nx.Graph, m: OccupancyMap, min_clearance_m: float) -> list[EdgeProblem]:
    """Every edge whose densified polyline leaves the map's traversable cells or its clearance."""
    problems = []
    for a, b, data in g.edges(data=True):
        pts = densify(data["polyline_xy"], m.resolution_m / 2)
        reason, worst, clear = m.check_points(pts, min_clearance_m)
        if reason:
            problems.append(EdgeProblem((a, b), reason, clear, (float(pts[worst, 0]), float(pts[worst, 1]))))
    return problems


def network_from_map(m: OccupancyMap, min_clearance_m: float, prune_spur_m: float) -> nx.Graph:
    """A network along the free space's skeleton (centrelines), for maps without an annotated one."""
    from .skeleton import extract_network, to_networkx

    net = extract_network(m.traversable, m.clearance_m / m.resolution_m, min_clearance_cells=min_clearance_m / m.resolution_m,
                          prune_spur_cells=prune_spur_m / m.resolution_m, simplify_tol_cells=0.5)
    return split_loops(to_networkx(net, m.resolution_m, m.cell_to_world))


@dataclass(frozen=True)
class NetworkPath:
    """A shortest path on the network between two points on its edges."""

    status: str  # ok | no_path
    xy_m: np.ndarray  # [N, 2] polyline
    length_m: float


@dataclass(frozen=True)
class EdgePoint:
    """A point on an edge: the edge from `a` (where its polyline starts) to `b`, the arc position from
    `a`, and the world position."""

    a: int
    b: int
    along_m: float
    xy: np.ndarray


def point_on_edge(g: nx.Graph, a: int, b: int, along_m: float) -> EdgePoint:
    poly = g.edges[a, b]["polyline_xy"]
    along_m = float(np.clip(along_m, 0.0, polyline_length(poly)))
    start = g.edges[a, b]["start"]
    return EdgePoint(start, b if start == a else a, along_m, _split_polyline(poly, along_m)[0][-1])


def _split_polyline(poly: np.ndarray, along_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The polyline up to and from arc position `along_m` (both include the split point)."""
    seg = np.hypot(*np.diff(poly, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    i = int(np.clip(np.searchsorted(cum, along_m, side="right") - 1, 0, len(seg) - 1))
    t = (along_m - cum[i]) / seg[i] if seg[i] > 0 else 0.0
    p = poly[i] + t * (poly[i + 1] - poly[i])
    return np.vstack([poly[: i + 1], p]), np.vstack([p, poly[i + 1 :]])


def _piece(poly: np.ndarray, lo_m: float, hi_m: float) -> np.ndarray:
    """The part of a polyline between arc positions lo_m <= hi_m (end points interpolated)."""
    _, rest = _split_polyline(poly, lo_m)
    piece, _ = _split_polyline(rest, hi_m - lo_m)
    return piece


def shortest_path(g: nx.Graph, s: EdgePoint, t: EdgePoint) -> NetworkPath:
    """A* on the network from one edge point to another.

    The two points join `g` as temporary nodes linked to the ends of their edges, whose own length is
    hidden from the search; the nodes are removed afterwards. Nothing of `g` is removed or re-added, so
    its adjacency order, which breaks ties between equally long routes, is the same for every query.
    """
    S, T = ("start",), ("goal",)
    try:
        return _search(g, s, t, S, T)
    finally:
        g.remove_nodes_from([S, T])


def _search(h: nx.Graph, s: EdgePoint, t: EdgePoint, S, T) -> NetworkPath:
    if s.a == s.b or t.a == t.b:
        raise MapError(None, "network", "a loop edge (a node joined to itself) cannot hold a point: split loops first")

    def link(u, v, poly: np.ndarray) -> None:
        h.add_edge(u, v, length_m=polyline_length(poly), polyline_xy=poly, start=u)

    for pid, p in ((S, s), (T, t)):
        h.add_node(pid, xy=p.xy)
    hidden = {frozenset((s.a, s.b)), frozenset((t.a, t.b))}
    if (s.a, s.b) == (t.a, t.b):  # one edge holds both: a - lo - hi - b along its polyline
        poly = h.edges[s.a, s.b]["polyline_xy"]  # starts at s.a (EdgePoint orientation)
        (lo_id, lo), (hi_id, hi) = sorted(((S, s.along_m), (T, t.along_m)), key=lambda x: x[1])
        total = polyline_length(poly)
        link(s.a, lo_id, _piece(poly, 0.0, lo))
        link(lo_id, hi_id, _piece(poly, lo, hi))
        link(hi_id, s.b, _piece(poly, hi, total))
    else:
        for pid, p in ((S, s), (T, t)):
            poly = h.edges[p.a, p.b]["polyline_xy"]
            total = polyline_length(poly)
            link(p.a, pid, _piece(poly, 0.0, p.along_m))
            link(pid, p.b, _piece(poly, p.along_m, total))
    goal_xy = t.xy

    def heuristic(u, _v) -> float:
        return float(np.hypot(*(h.nodes[u]["xy"] - goal_xy)))

    def weight(u, v, d) -> float | None:  # None hides an edge: the ones the points split
        return None if frozenset((u, v)) in hidden else d["length_m"]

    try:
        nodes = nx.astar_path(h, S, T, heuristic=heuristic, weight=weight)
    except nx.NetworkXNoPath:
        return NetworkPath("no_path", np.zeros((0, 2)), math.inf)
    parts = []
    for u, v in zip(nodes[:-1], nodes[1:], strict=True):
        d = h.edges[u, v]
        parts.append(d["polyline_xy"] if d["start"] == u else d["polyline_xy"][::-1])
    xy = np.vstack([parts[0]] + [p[1:] for p in parts[1:]])
    return NetworkPath("ok", xy, polyline_length(xy))


def split_loops(g: nx.Graph) -> nx.Graph:
    """Replace every loop edge (a node joined to itself) by two edges through a node at its middle,
    so that a point on the loop can be reached both ways round."""
    for a, _, d in [e for e in g.edges(data=True) if e[0] == e[1]]:
        poly = d["polyline_xy"]
        first, second = _split_polyline(poly, polyline_length(poly) / 2)
        mid = max(n for n in g.nodes if isinstance(n, int)) + 1
        g.remove_edge(a, a)
        g.add_node(mid, xy=first[-1].copy())
        _add_edge(g, a, mid, first)
        _add_edge(g, mid, a, second)
    return g
