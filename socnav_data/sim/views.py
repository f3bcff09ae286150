"""From a planned trajectory to what a walker on it sees: times, poses, pedestrians and per-frame tags.

    timed_path(xy_m, yaw_rad, spec)          -> PathTiming (arc length -> time by a speed profile)
    place_people(xy_m, occupancy, spec, rng) -> [Person] (the benchmark's pedestrian placement)
    frame_tags(...)                          -> crowd / proximity / crossing flags of one rendered frame
    flag_spans(stamps, flags)                -> TagSpans of runs of flagged frames

A planned trajectory (`plan_trajectories`) is a polyline every ~5 cm with a heading per point and no
time. Here it is walked with a trapezoidal speed profile: from rest, accelerating at `accel_mps2` to
`speed_mps`, cruising, and decelerating to rest at the goal (a triangle profile when the path is too short
to reach cruise speed). Poses are taken at `pose_rate_hz` and frames at `frame_rate_hz` of that clock,
both starting at `start_ns` (sim time has no source clock: a fixed epoch, so Episodes are reproducible).
Headings are the trajectory's own (a recovery trajectory starts turned 45-90 degrees away from its path,
as the paper's appendix A.1.2 builds it), interpolated along arc length on the unwrapped angle.

Pedestrians (the paper's benchmark places people 0.5-1 m inside the traversable boundary, at most 6 per
100 m of path): each trajectory gets `round(people_per_100m * length / 100)` people on map cells whose
distance inside the traversable boundary (clearance less half a cell) lies in [boundary_min_m,
boundary_max_m], between `min_path_distance_m` (nobody stands on the
path: the camera would walk through them) and `max_path_distance_m` from the path, at least
`min_separation_m` apart, drawn uniformly by a seeded generator.

Scenario tags of a frame, computed exactly from the render (`classes.PERSON` pixels and instance ids):
    crowd      at least `crowd_min_people` people visible (each with >= `min_person_px` pixels);
    proximity  the nearest visible person (largest image area) covers >= `proximity_area` of the image;
    crossing   the ground under the camera is a crosswalk.
They become Episode tag spans (runs of flagged frames), which `samples.attach_tags` copies onto every
sample whose anchor falls inside: the CityWalker categories Crowd, Proximity and Crossing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..config import NonNegativeFloat, PositiveFloat, PositiveInt
from ..episode import TagSpan
from ..errors import ConfigError
from ..geometry import NS_PER_S, true_runs, wrap_angle
from . import classes
from .maps import OccupancyMap
from .scene import Person

SIM_START_NS = 1_700_000_000 * NS_PER_S  # the sim clock's epoch (2023-11-14): realistic magnitudes, fixed


@dataclass(frozen=True)
class WalkTiming:
    """The speed profile a planned trajectory is walked with, and the sampling rates."""

    speed_mps: PositiveFloat = 1.2  # cruise (a typical walking speed; SCAND's Spot walks 1-1.5 m/s)
    accel_mps2: PositiveFloat = 0.5  # from rest to cruise in 2.4 s, as a walker starting off
    pose_rate_hz: PositiveFloat = 20.0
    frame_rate_hz: PositiveFloat = 5.0

    def __post_init__(self) -> None:
        if self.frame_rate_hz > self.pose_rate_hz:
            raise ConfigError(None, "timing.frame_rate_hz", f"{self.frame_rate_hz} Hz is above the pose rate "
                              f"{self.pose_rate_hz} Hz", "frames are taken at pose-clock times: lower it or raise pose_rate_hz")


@dataclass(frozen=True)
class PathTiming:
    """Arc length <-> time of one walked path."""

    length_m: float
    duration_s: float
    t_acc_s: float  # end of the acceleration (start of the deceleration mirrors it)
    v_peak_mps: float
    accel_mps2: float

    def arc_at(self, t_s: np.ndarray) -> np.ndarray:
        """Arc length (m) reached at times `t_s` (clipped to [0, duration])."""
        t = np.clip(np.asarray(t_s, dtype=np.float64), 0.0, self.duration_s)
        a, v, ta, T = self.accel_mps2, self.v_peak_mps, self.t_acc_s, self.duration_s
        s_acc = 0.5 * a * ta**2
        s = np.where(t <= ta, 0.5 * a * t**2, s_acc + v * (t - ta))
        dec = t > T - ta
        td = T - t
        s = np.where(dec, self.length_m - 0.5 * a * td**2, s)
        return np.clip(s, 0.0, self.length_m)


def timed_path(length_m: float, timing: WalkTiming) -> PathTiming:
    """The trapezoidal (or, for short paths, triangular) profile over a path of `length_m`."""
    a, v = timing.accel_mps2, timing.speed_mps
    t_acc = v / a
    if a * t_acc**2 >= length_m:  # never reaches cruise: accelerate half way, decelerate the rest
        t_acc = math.sqrt(length_m / a)
        v = a * t_acc
        return PathTiming(length_m, 2 * t_acc, t_acc, v, a)
    cruise_m = length_m - a * t_acc**2
    return PathTiming(length_m, 2 * t_acc + cruise_m / v, t_acc, v, a)


def poses_at(xy_m: np.ndarray, yaw_rad: np.ndarray, arc_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x_m, y_m, yaw_rad) at arc lengths `arc_m` along an [N, 2] polyline with headings [N]."""
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy_m, axis=0).T))])
    # Repeated points (zero-length steps) would make interp ambiguous: keep the first of each.
    keep = np.concatenate([[True], np.diff(cum) > 1e-12])
    cum, xy, yaw = cum[keep], xy_m[keep], np.unwrap(np.asarray(yaw_rad, dtype=np.float64)[keep])
    x = np.interp(arc_m, cum, xy[:, 0])
    y = np.interp(arc_m, cum, xy[:, 1])
    return x, y, np.asarray(wrap_angle(np.interp(arc_m, cum, yaw)))


def clock(duration_s: float, rate_hz: float, start_ns: int = SIM_START_NS) -> tuple[np.ndarray, np.ndarray]:
    """(stamp_ns int64, t_s float) at `rate_hz` from 0 to `duration_s` inclusive of the end (the last
    sample lands exactly on the end, so the goal pose is in the track)."""
    n = int(math.floor(duration_s * rate_hz + 1e-9)) + 1
    t = np.arange(n) / rate_hz
    if duration_s - t[-1] > 1e-6:
        t = np.append(t, duration_s)
    stamps = start_ns + np.round(t * NS_PER_S).astype(np.int64)
    return stamps, t


@dataclass(frozen=True)
class PeopleSpec:
    """Pedestrian proxies along a trajectory (the benchmark's placement; 0 per 100 m: none)."""

    people_per_100m: NonNegativeFloat = 4.0  # the benchmark's cap is 6
    boundary_min_m: NonNegativeFloat = 0.5  # inside the traversable boundary by this much ...
    boundary_max_m: NonNegativeFloat = 1.0  # ... at most
    min_path_distance_m: NonNegativeFloat = 1.0  # the camera never walks through anyone
    max_path_distance_m: PositiveFloat = 8.0
    min_separation_m: NonNegativeFloat = 1.0
    height_m: tuple[float, float] = (1.55, 1.9)

    def __post_init__(self) -> None:
        if self.people_per_100m > 6.0:
            raise ConfigError(None, "people.people_per_100m", f"{self.people_per_100m} is above the benchmark's 6 per 100 m")
        if not self.boundary_min_m <= self.boundary_max_m:
            raise ConfigError(None, "people.boundary_min_m/boundary_max_m", "need min <= max")
        if not self.min_path_distance_m < self.max_path_distance_m:
            raise ConfigError(None, "people.min_path_distance_m/max_path_distance_m", "need min < max")
        if not 0 < self.height_m[0] <= self.height_m[1]:
            raise ConfigError(None, "people.height_m", f"{self.height_m} is not a range of positive heights")


SHIRTS = ((200, 60, 60), (60, 90, 180), (230, 200, 70), (60, 150, 90), (240, 240, 240), (30, 30, 30), (150, 80, 160),
          (230, 130, 60))
TROUSERS = ((40, 40, 60), (70, 60, 50), (20, 20, 20), (90, 100, 120), (120, 110, 90))


def place_people(xy_m: np.ndarray, occupancy: OccupancyMap, spec: PeopleSpec, rng: np.random.Generator) -> list[Person]:
    """Pedestrians near an [N, 2] path (see the module docstring); fewer when the map has too few spots."""
    length = float(np.hypot(*np.diff(xy_m, axis=0).T).sum()) if len(xy_m) > 1 else 0.0
    want = int(round(spec.people_per_100m * length / 100.0))
    if want == 0:
        return []
    m = occupancy
    x0, y0, x1, y1 = xy_m[:, 0].min(), xy_m[:, 1].min(), xy_m[:, 0].max(), xy_m[:, 1].max()
    pad = spec.max_path_distance_m + m.resolution_m
    box = np.array([[x0 - pad, y0 - pad], [x1 + pad, y0 - pad], [x0 - pad, y1 + pad], [x1 + pad, y1 + pad]])
    rc = m.world_to_cell(box)
    h, w = m.shape
    r0, r1 = int(max(0, np.floor(rc[:, 0].min()))), int(min(h, np.ceil(rc[:, 0].max()) + 1))
    c0, c1 = int(max(0, np.floor(rc[:, 1].min()))), int(min(w, np.ceil(rc[:, 1].max()) + 1))
    # clearance_m runs from cell centre to the nearest blocked cell's centre; the boundary (that cell's edge)
    # is half a cell nearer. On coarse maps (MovingAI streets at 2 m a cell) this is what lets any cell qualify.
    inside = m.clearance_m[r0:r1, c0:c1] - m.resolution_m / 2
    ok = m.traversable[r0:r1, c0:c1] & (inside >= spec.boundary_min_m - 1e-9) & (inside <= spec.boundary_max_m + 1e-9)
    cells = np.argwhere(ok) + np.array([r0, c0])
    if cells.size == 0:
        return []
    spots = m.cell_to_world(cells)
    dist, _ = cKDTree(xy_m).query(spots)
    spots = spots[(dist >= spec.min_path_distance_m) & (dist <= spec.max_path_distance_m)]
    people: list[Person] = []
    taken = np.empty((0, 2))
    for k in rng.permutation(len(spots)):
        if len(people) == want:
            break
        p = spots[k]
        if taken.size and np.min(np.hypot(*(taken - p).T)) < spec.min_separation_m:
            continue
        taken = np.vstack([taken, p])
        people.append(Person(x_m=float(p[0]), y_m=float(p[1]), instance=len(people) + 1,
                             height_m=float(rng.uniform(*spec.height_m)),
                             shirt_rgb=SHIRTS[int(rng.integers(len(SHIRTS)))],
                             trousers_rgb=TROUSERS[int(rng.integers(len(TROUSERS)))]))
    return people


@dataclass(frozen=True)
class TagSpec:
    """Thresholds of the scenario tags computed from each rendered frame."""

    crowd_min_people: PositiveInt = 3
    min_person_px: PositiveInt = 20  # pixels a person must cover to count as seen
    proximity_area: PositiveFloat = 0.03  # share of the image the nearest person covers (~2 m away at 90 deg HFOV)


def frame_tags(class_id: np.ndarray, instance: np.ndarray, ground_class: int, spec: TagSpec) -> dict[str, object]:
    """Scenario flags and figures of one frame: {"crowd", "proximity", "crossing": bool, "people": int,
    "nearest_area": float share of the image}."""
    person = class_id == classes.PERSON
    ids, counts = np.unique(instance[person], return_counts=True) if person.any() else (np.array([]), np.array([]))
    seen = counts[counts >= spec.min_person_px]
    area = float(seen.max()) / class_id.size if seen.size else 0.0
    return {"crowd": bool(seen.size >= spec.crowd_min_people), "proximity": bool(area >= spec.proximity_area),
            "crossing": ground_class == classes.BY_NAME["crosswalk"].id, "people": int(seen.size),
            "nearest_area": round(area, 5)}


def flag_spans(name: str, stamps_ns: np.ndarray, flags: np.ndarray) -> list[TagSpan]:
    """TagSpans `name` over each run of consecutive flagged frames (from its first to its last frame)."""
    return [TagSpan(name, int(stamps_ns[i]), int(stamps_ns[j])) for i, j in true_runs(flags)]
