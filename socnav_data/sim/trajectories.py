"""Standard and recovery trajectories, as appendix A.1 of the SocialNav paper builds them.

Standard (A.1.1): a start and a goal drawn on the road network (uniformly by length) whose geodesic
distance along the network is at least `min_geodesic_m` (ell_min = 50 m); the A* shortest path between
them, densified every `step_m`, yaw along the path.

Recovery (A.1.2), for a standard trajectory tau* from s:
  1. convergence point p_conv on tau*, `convergence_m` (5 m) ahead of s along the path;
  2. recovery start s_rec = s moved sideways by an offset drawn from [lateral_offset_min_m, _max_m],
     left or right with equal odds; its heading is turned away from the path by an angle drawn from
     [heading_min_deg, heading_max_deg] = [45, 90] degrees.
     Angle convention: yaw is counter-clockwise from +x (x forward, y left). A left offset turns the
     heading further left (+45..+90 degrees), a right offset further right (-90..-45), so the start
     always faces away from the path. The paper's "[-90, -45] for a left offset" reads the same once
     its angles are taken clockwise-positive; read counter-clockwise it would face the path, which
     contradicts its own "facing away from the correct path";
  3. points from s_rec to p_conv by linear interpolation every ~`step_m` (5 cm), each interior point
     moved by N(0, noise_std_m^2 I) noise (sigma = 0.01 m); the end points stay exact so the joint is
     continuous;
  4. concatenated with tau* from p_conv to the goal, and kept only if every point lies on a traversable
     cell with at least `min_clearance_m` clearance. Rejections are counted by reason.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import networkx as nx
import numpy as np

from ..config import NonNegativeFloat, PositiveFloat, PositiveInt
from ..errors import ConfigError
from ..geometry import polyline_length, wrap_angle
from .maps import OccupancyMap
from .network import NetworkPath, point_on_edge, shortest_path

LEFT, RIGHT = "left", "right"


@dataclass(frozen=True)
class StandardSpec:
    """Standard trajectories (paper defaults)."""

    min_geodesic_m: NonNegativeFloat = 50.0  # ell_min
    step_m: PositiveFloat = 0.05  # point spacing, as the recovery segments
    max_attempts: PositiveInt = 200  # start/goal draws per trajectory before giving up (counted)

    def __post_init__(self) -> None:
        if self.step_m <= 0 or self.min_geodesic_m < 0 or self.max_attempts < 1:
            raise ConfigError(None, "standard.step_m/min_geodesic_m/max_attempts",
                              "need step_m > 0, min_geodesic_m >= 0, max_attempts >= 1")


@dataclass(frozen=True)
class RecoverySpec:
    """Recovery trajectories (paper defaults; the offset range and clearance are not given there)."""

    convergence_m: PositiveFloat = 5.0
    lateral_offset_min_m: NonNegativeFloat = 0.3  # indoor corridors are ~2 m wide: larger offsets start in the wall
    lateral_offset_max_m: NonNegativeFloat = 1.0
    heading_min_deg: PositiveFloat = 45.0
    heading_max_deg: PositiveFloat = 90.0
    step_m: PositiveFloat = 0.05
    noise_std_m: NonNegativeFloat = 0.01
    min_clearance_m: NonNegativeFloat = 0.3

    def __post_init__(self) -> None:
        if not 0 <= self.lateral_offset_min_m <= self.lateral_offset_max_m:
            raise ConfigError(None, "recovery.lateral_offset_min_m/max_m", "need 0 <= min <= max")
        if not 0 < self.heading_min_deg <= self.heading_max_deg < 180:  # 0 and 180 do not face away
            raise ConfigError(None, "recovery.heading_min_deg/max_deg", "need 0 < min <= max < 180")
        if self.step_m <= 0 or self.convergence_m <= 0 or self.noise_std_m < 0:
            raise ConfigError(None, "recovery.step_m/convergence_m/noise_std_m", "need step_m, convergence_m > 0, noise >= 0")


@dataclass(frozen=True)
class Trajectory:
    """A planned 2-D trajectory in world metres."""

    xy_m: np.ndarray  # [N, 2]
    yaw_rad: np.ndarray  # [N]
    geodesic_m: float = 0.0
    side: str = ""
    lateral_offset_m: float = 0.0
    heading_offset_rad: float = 0.0
    prefix_points: int = 0  # recovery points before the convergence point

    @property
    def length_m(self) -> float:
        return polyline_length(self.xy_m)


def path_yaw(xy: np.ndarray) -> np.ndarray:
    """[N] heading of a polyline at each point: towards the next point (the last repeats the previous)."""
    d = np.diff(xy, axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    return np.concatenate([yaw, yaw[-1:]]) if yaw.size else np.zeros(len(xy))


def resample(xy: np.ndarray, step_m: float) -> np.ndarray:
    """A polyline at (nearly) uniform spacing `step_m`, ends kept exactly."""
    seg = np.hypot(*np.diff(xy, axis=0).T)
    keep = np.concatenate([[True], seg > 1e-9])
    xy = xy[keep]
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    if cum[-1] == 0:
        return xy[:1]
    n = max(1, math.ceil(cum[-1] / step_m))
    s = np.linspace(0.0, cum[-1], n + 1)
    return np.stack([np.interp(s, cum, xy[:, 0]), np.interp(s, cum, xy[:, 1])], axis=1)


@dataclass(frozen=True)
class EdgeTable:
    """What drawing points on a network needs, computed once per network (not once per trajectory)."""

    edges: list[tuple[int, int]]  # in node order, not the graph's iteration order: draws depend on (seed, i) only
    lengths: np.ndarray
    longest_piece_m: float  # total length of the largest connected piece

    @staticmethod
    def of(g: nx.Graph) -> EdgeTable:
        edges = sorted((min(a, b), max(a, b)) for a, b in g.edges if isinstance(a, int) and isinstance(b, int))
        lengths = np.array([g.edges[e]["length_m"] for e in edges], dtype=np.float64)
        pieces = [sum(g.edges[e]["length_m"] for e in g.subgraph(c).edges) for c in nx.connected_components(g)]
        return EdgeTable(edges, lengths, max(pieces, default=0.0))


def sample_standard(g: nx.Graph, spec: StandardSpec, rng: np.random.Generator, counts: Counter[str],
                    table: EdgeTable | None = None) -> Trajectory | None:
    """One standard trajectory on network `g`, or None after `max_attempts` draws (reasons counted).

    `table` is `EdgeTable.of(g)`, passed in when many trajectories are drawn on one network.
    """
    table = table or EdgeTable.of(g)
    edges, lengths = table.edges, table.lengths
    if not edges or lengths.sum() <= 0:
        counts["empty_network"] += 1
        return None
    if table.longest_piece_m < spec.min_geodesic_m:  # no two points of any piece are that far apart along it
        counts["network_too_small"] += 1
        return None
    p = lengths / lengths.sum()
    for _ in range(spec.max_attempts):
        ia, ib = rng.choice(len(edges), size=2, p=p)
        s = point_on_edge(g, *edges[ia], rng.uniform(0, lengths[ia]))
        t = point_on_edge(g, *edges[ib], rng.uniform(0, lengths[ib]))
        path: NetworkPath = shortest_path(g, s, t)
        if path.status != "ok":
            counts["standard_no_path"] += 1
            continue
        if path.length_m < spec.min_geodesic_m:
            counts["standard_too_short"] += 1
            continue
        xy = resample(path.xy_m, spec.step_m)
        return Trajectory(xy, path_yaw(xy), geodesic_m=path.length_m)
    counts["standard_gave_up"] += 1
    return None


def make_recovery(std: Trajectory, m: OccupancyMap, spec: RecoverySpec, rng: np.random.Generator,
                  counts: Counter[str]) -> Trajectory | None:
    """One recovery trajectory for `std` (see module docstring), or None with the reason counted."""
    xy = std.xy_m
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    if cum[-1] <= spec.convergence_m:
        counts["recovery_path_too_short"] += 1
        return None
    # 1. p_conv, convergence_m along the path from the start.
    j = int(np.searchsorted(cum, spec.convergence_m, side="left"))
    t = (spec.convergence_m - cum[j - 1]) / (cum[j] - cum[j - 1])
    p_conv = xy[j - 1] + t * (xy[j] - xy[j - 1])
    # 2. s_rec sideways of s, heading turned away from the path.
    theta0 = float(std.yaw_rad[0])
    side = LEFT if rng.random() < 0.5 else RIGHT
    sign = 1.0 if side == LEFT else -1.0
    offset = float(rng.uniform(spec.lateral_offset_min_m, spec.lateral_offset_max_m))
    left_normal = np.array([-math.sin(theta0), math.cos(theta0)])
    s_rec = xy[0] + sign * offset * left_normal
    turn = sign * math.radians(float(rng.uniform(spec.heading_min_deg, spec.heading_max_deg)))
    # 3. s_rec -> p_conv every ~step_m, interior points perturbed.
    n = max(1, math.ceil(float(np.hypot(*(p_conv - s_rec))) / spec.step_m))
    seg = s_rec + (np.arange(n + 1)[:, None] / n) * (p_conv - s_rec)
    if n > 1:
        seg[1:-1] += rng.normal(0.0, spec.noise_std_m, size=(n - 1, 2))
    # 4. + tau* from p_conv to the goal; every point checked against the map.
    rest = xy[j + 1 :] if cum[j] - spec.convergence_m < 1e-9 else xy[j:]  # tau* beyond p_conv
    out = np.vstack([seg, rest])
    reason, _, _ = m.check_points(out, spec.min_clearance_m)
    if reason:
        counts[f"recovery_{reason}"] += 1
        return None
    yaw = path_yaw(out)
    yaw[0] = wrap_angle(theta0 + turn)
    return Trajectory(out, np.asarray(yaw), geodesic_m=std.geodesic_m, side=side, lateral_offset_m=offset,
                      heading_offset_rad=float(wrap_angle(turn)), prefix_points=n)


def sample_standard_grid(m: OccupancyMap, planner, spec: StandardSpec, ok_cells: np.ndarray, rng: np.random.Generator,
                         counts: Counter[str]) -> Trajectory | None:
    """One standard trajectory planned by grid A* between two of `ok_cells` ([K, 2] (row, col): free cells
    with enough clearance), for maps without a network when extraction is not wanted; None after
    `max_attempts` draws."""
    if len(ok_cells) < 2:
        counts["standard_no_free_cells"] += 1
        return None
    for _ in range(spec.max_attempts):
        a, b = ok_cells[rng.choice(len(ok_cells), size=2, replace=False)]
        if float(np.hypot(*(a - b))) * m.resolution_m < spec.min_geodesic_m:  # a path is never shorter
            counts["standard_too_short"] += 1
            continue
        path = planner.plan(tuple(a), tuple(b))
        if not path.ok:
            counts["standard_no_path"] += 1
            continue
        xy = m.cell_to_world(path.cells)
        length = float(np.hypot(*np.diff(xy, axis=0).T).sum())
        if length < spec.min_geodesic_m:
            counts["standard_too_short"] += 1
            continue
        xy = resample(xy, spec.step_m)
        return Trajectory(xy, path_yaw(xy), geodesic_m=length)
    counts["standard_gave_up"] += 1
    return None
