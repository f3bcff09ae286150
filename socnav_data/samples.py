"""Point-goal samples from Episodes (the paper's problem statement, n = 5 history, m = 5 future).

A sample at anchor frame o_t holds observations O_{t-n..t} (frames nearest to t - k*step, each with its
own source time), positions P_{t-n..t} at those frames' times, a goal g and waypoints A_{t+1..t+m}
(poses at t + k*step), all in the robot frame at t: x forward, y left, metres. Slots that fall before
the episode's start or after its end are masked, never filled by repeating a pose.

The builder is a chain of small iterator steps (STYLE.md 5):
    anchors -> windows -> goals -> tags -> records
Randomness (goal distance, arrived share) is drawn from a generator seeded by (seed, episode id,
anchor index), so a sample does not depend on which worker built it or in what order.

Frames are checked as they enter (`FrameGate`): each frame a sample would use is read and checked once
(a file inside the Episode folder, JPEG markers, header size against the Episode camera, a strict decode
at 1/8 scale), and a refused frame is as if it were not there: a slot takes the nearest usable frame
within the tolerance, else it is masked (o_t: the anchor is dropped). Each refused frame is counted once
in `BuildStats.dropped` by its reason (`bad_frame`, `frame_size_mismatch`, `frame_outside_episode`),
each anchor lost to it as `anchor_frame_refused`; an Episode none of whose frames is usable fails.
"""

from __future__ import annotations

import hashlib
from collections import Counter, OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Annotated, Literal

import numpy as np
from annotated_types import Interval

from .categories import geometric_categories
from .config import NonNegativeFloat, NonNegativeInt, PositiveFloat, PositiveInt, Seed, Share
from .episode import MAX_GAP_S, Episode
from .errors import ConfigError, EpisodeError, FrameError, FrameSizeError
from .geometry import NS_PER_S, Pose2D, stationary_spans, to_robot_frame, wrap_angle
from .io.images import encode_jpeg, resize_geometry, resize_rgb
from .io.jpeg import decode_rgb
from .schemas import POINT_GOAL_V1, POINT_GOAL_V2

SAMPLE_SCHEMA = POINT_GOAL_V2  # what build_samples writes by default (rows are built in v1's wide form)
LAYOUTS = {"frames_once": POINT_GOAL_V2, "per_sample": POINT_GOAL_V1}
GOAL_POLICIES = ("path_distance", "time_ahead")
FRAME_CHECKS = ("decode", "header")


@dataclass(frozen=True)
class SampleSpec:
    """How samples are cut from an episode. Defaults follow the paper and CityWalker."""

    sample_rate_hz: PositiveFloat = 1.0  # anchors per second of episode time
    history: NonNegativeInt = 5  # n: past observations besides o_t
    future: PositiveInt = 5  # m: future waypoints
    step_s: PositiveFloat = 1.0  # spacing of history observations and future waypoints
    frame_tolerance_s: Annotated[float, Interval(ge=0, le=MAX_GAP_S)] = 0.25  # a history frame this close to its time
    max_pose_gap_s: Annotated[float, Interval(gt=0, le=MAX_GAP_S)] | None = None  # None: the episode's own max_gap_s
    min_future: PositiveInt = 1  # anchors with fewer valid future waypoints are dropped (counted)
    # Goal policy: "path_distance" draws the goal's path distance from [goal_min_m, goal_max_m];
    # "time_ahead" draws its time from [t + goal_min_s, t + goal_max_s] (CityWalker: the next 50 poses
    # at 1 Hz).
    goal_policy: Literal["path_distance", "time_ahead"] = "path_distance"
    goal_min_m: NonNegativeFloat = 5.0
    goal_max_m: NonNegativeFloat = 50.0
    goal_min_s: NonNegativeFloat = 5.0
    goal_max_s: NonNegativeFloat = 50.0
    arrived_share: Share = 0.1  # share of goals placed within the future horizon
    turn_threshold_rad: NonNegativeFloat = 0.5  # heading change over the horizon that tags a sample `turning`
    # Episodes whose converter tagged no stationary spans get them detected from the poses:
    stationary_max_speed_mps: NonNegativeFloat = 0.1
    stationary_min_s: NonNegativeFloat = 1.0
    seed: Seed = 0
    # How each frame a sample uses is checked (`FrameGate`): "decode" also decodes it strictly (at 1/8
    # scale), as the validator does, so that damage inside the JPEG data never reaches a shard; "header"
    # checks markers and header size only. Measured (build-samples stage, 2 cores): "decode" +4 % for
    # 224x160 frames, +34 % for noisy 1280x720 ones (135 KB); "header" no measurable cost.
    frame_check: Literal["decode", "header"] = "decode"
    # One observation size for the whole dataset (0 x 0: the Episodes' own). A frame of another size is
    # centre-cropped to this aspect and resized with area interpolation (`io.images.resize_rgb`), then
    # JPEG-encoded at `jpeg_quality`; `resized_intrinsics` gives the camera that goes with it.
    image_width: NonNegativeInt = 0
    image_height: NonNegativeInt = 0
    jpeg_quality: Annotated[int, Interval(ge=1, le=100)] = 90

    def __post_init__(self) -> None:
        if self.frame_check not in FRAME_CHECKS:
            raise ConfigError(None, "samples.frame_check", f"'{self.frame_check}' is not one of {FRAME_CHECKS}")
        if (self.image_width == 0) != (self.image_height == 0):
            raise ConfigError(None, "samples.image_width/image_height", "set both (or neither: 0 x 0 keeps each Episode's size)")

    @property
    def image_size(self) -> tuple[int, int] | None:
        """(width, height) every observation is brought to, or None."""
        return (self.image_width, self.image_height) if self.image_width else None


def resized_intrinsics(fx: float, fy: float, cx: float, cy: float, width: int, height: int,
                       out_width: int, out_height: int) -> tuple[float, float, float, float]:
    """Pinhole intrinsics (pixels) of a frame width x height after the build-time resize to
    out_width x out_height (centre crop to the output aspect, then scale; pixel corners at integers)."""
    x0, y0, cw, ch, ow, oh = resize_geometry(width, height, out_width, out_height)
    sx, sy = ow / cw, oh / ch
    return fx * sx, fy * sy, (cx - x0) * sx, (cy - y0) * sy


@dataclass
class BuildStats:
    """Counts of what the builder kept and dropped, by reason."""

    anchors: int = 0
    samples: int = 0
    dropped: Counter = field(default_factory=Counter)


@dataclass
class Window:
    """An anchor with its history and future slots, still in world coordinates."""

    index: int
    origin: Pose2D
    anchor_ns: int
    frame_idx: np.ndarray  # [n+1] frame index per history slot, -1 where masked
    hist_ns: np.ndarray  # [n+1]
    hist_ok: np.ndarray
    hist_x: np.ndarray
    hist_y: np.ndarray
    hist_yaw: np.ndarray
    fut_ns: np.ndarray  # [m]
    fut_ok: np.ndarray
    fut_x: np.ndarray
    fut_y: np.ndarray
    fut_yaw: np.ndarray
    goal: Pose2D | None = None
    goal_ns: int = 0
    goal_path_m: float = 0.0
    goal_arrived: bool = False
    tags: list[str] = field(default_factory=list)


class FrameGate:
    """The frames of one Episode, each checked once, the first time a sample needs it.

    `usable(i)` reads and checks frame i (`Episode.checked_frame`: inside the folder, JPEG markers,
    header size against the camera, strict decode at 1/8 scale; ~40 us for 224x160) and counts a refused
    frame in `stats.dropped` by its code. `data(i)` gives a usable frame's bytes: the last few MiB of them
    are kept, as consecutive samples share frames (at 1 Hz each frame serves up to 6 samples).
    """

    def __init__(self, ep: Episode, stats: BuildStats, decode: bool = True, keep_bytes: int = 32 << 20) -> None:
        self.ep = ep
        self.stats = stats
        self.decode = decode
        self.keep_bytes = keep_bytes
        self.verdict: dict[int, bool] = {}
        self.refused: Counter[str] = Counter()
        self.sizes: Counter[tuple[int, int]] = Counter()  # (width, height) of frames refused for their size
        self._cache: OrderedDict[int, bytes] = OrderedDict()
        self._cached = 0
        self._sized: OrderedDict[int, bytes] = OrderedDict()  # resized frames (a sample shares them with 5 others)

    @property
    def admitted(self) -> int:
        return sum(self.verdict.values())

    def usable(self, i: int) -> bool:
        ok = self.verdict.get(i)
        if ok is not None:
            return ok
        try:
            data = self.ep.checked_frame(i, decode=self.decode)
        except FrameError as exc:
            self.verdict[i] = False
            self.refused[exc.code] += 1
            self.stats.dropped[exc.code] += 1
            if isinstance(exc, FrameSizeError) and exc.size:
                self.sizes[exc.size] += 1
            return False
        self.verdict[i] = True
        self._keep(i, data)
        return True

    def data(self, i: int) -> bytes:
        """The bytes of a frame `usable` admitted."""
        data = self._cache.get(i)
        if data is None:
            data = self.ep.frame_bytes(i)
            self._keep(i, data)
        else:
            self._cache.move_to_end(i)
        return data

    def sized(self, i: int, size: tuple[int, int] | None, quality: int) -> bytes:
        """A usable frame's bytes at (width, height) `size` (as stored when it has that size, or None)."""
        cam = self.ep.meta.camera
        if size is None or size == (cam.width, cam.height):
            return self.data(i)
        out = self._sized.get(i)
        if out is None:
            out = encode_jpeg(resize_rgb(decode_rgb(self.data(i)), *size), quality)
            self._sized[i] = out
            if len(self._sized) > 64:
                self._sized.popitem(last=False)
        return out

    def nearest(self, stamps: np.ndarray, t_ns: int, tol_ns: int) -> int:
        """The usable frame nearest to `t_ns` within `tol_ns` (ties: the earlier), -1 where none."""
        lo = int(np.searchsorted(stamps, t_ns - tol_ns, side="left"))
        hi = int(np.searchsorted(stamps, t_ns + tol_ns, side="right"))
        for i in sorted(range(lo, hi), key=lambda k: (abs(int(stamps[k]) - t_ns), k)):
            if self.usable(i):
                return i
        return -1

    def _keep(self, i: int, data: bytes) -> None:
        self._cache[i] = data
        self._cached += len(data)
        while self._cached > self.keep_bytes and len(self._cache) > 1:
            self._cached -= len(self._cache.popitem(last=False)[1])

    def check_any_usable(self) -> None:
        """Raise `EpisodeError` when frames were checked and none was usable (the Episode, not a frame, is
        wrong: most often episode.json's camera size)."""
        if not self.verdict or self.admitted:
            return
        n = len(self.verdict)
        cam = self.ep.meta.camera
        if self.refused.get(FrameSizeError.code) == n:
            sizes = ", ".join(f"{w}x{h} ({c})" for (w, h), c in self.sizes.most_common(3))
            raise EpisodeError(self.ep.root / "episode.json", "camera",
                               f"says {cam.width}x{cam.height} but all {n} frames checked are {sizes}",
                               "set camera.width/height to the frames' size, or convert the source again")
        counts = ", ".join(f"{k}={v}" for k, v in sorted(self.refused.items()))
        raise EpisodeError(self.ep.root / "frames", None, f"none of the {n} frames checked is usable ({counts})",
                           "the frames are damaged or not JPEG files of the camera's size; convert the source again")


def _stable_u64(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little")


def _nearest(sorted_ns: np.ndarray, query_ns: np.ndarray, tol_ns: int) -> np.ndarray:
    """Index of the nearest element of `sorted_ns` to each query, -1 where none lies within `tol_ns`."""
    if sorted_ns.shape[0] == 0:
        return np.full(query_ns.shape, -1, dtype=np.int64)
    hi = np.clip(np.searchsorted(sorted_ns, query_ns), 0, sorted_ns.shape[0] - 1)
    lo = np.clip(hi - 1, 0, sorted_ns.shape[0] - 1)
    pick = np.where(np.abs(sorted_ns[lo] - query_ns) <= np.abs(sorted_ns[hi] - query_ns), lo, hi)
    return np.where(np.abs(sorted_ns[pick] - query_ns) <= tol_ns, pick, -1)


def windows(ep: Episode, spec: SampleSpec, stats: BuildStats, gate: FrameGate | None = None) -> Iterator[Window]:
    """Anchors at `spec.sample_rate_hz` with their history and future slots, on usable frames only
    (`gate`: a refused frame gives way to the nearest usable one within the tolerance, else no frame)."""
    frames = ep.frame_stamp_ns
    if frames.shape[0] == 0:
        return
    gate = gate if gate is not None else FrameGate(ep, stats, decode=spec.frame_check == "decode")
    gap_s = spec.max_pose_gap_s if spec.max_pose_gap_s is not None else ep.meta.max_gap_s
    tol_ns = int(spec.frame_tolerance_s * NS_PER_S)
    step_ns = int(round(spec.step_s * NS_PER_S))
    period_ns = int(round(NS_PER_S / spec.sample_rate_hz))
    grid = np.arange(int(frames[0]), int(frames[-1]) + 1, period_ns, dtype=np.int64)
    anchor_tol_ns = min(tol_ns, period_ns // 2)
    anchor_frames = _nearest(frames, grid, anchor_tol_ns)
    seen: set[int] = set()
    lost: set[int] = set()  # refused frames that cost an anchor (counted once each)
    hist_off = np.arange(-spec.history, 1, dtype=np.int64) * step_ns
    fut_off = np.arange(1, spec.future + 1, dtype=np.int64) * step_ns
    for j, fi in enumerate(anchor_frames):
        if fi < 0 or int(fi) in seen:
            continue
        if not gate.usable(int(fi)):
            alt = gate.nearest(frames, int(grid[j]), anchor_tol_ns)
            if alt < 0:
                if int(fi) not in lost:
                    lost.add(int(fi))
                    stats.dropped["anchor_frame_refused"] += 1
                continue
            fi = np.int64(alt)
            if alt in seen:
                continue
        seen.add(int(fi))
        stats.anchors += 1
        t0 = int(frames[fi])
        nominal = t0 + hist_off
        fidx = _nearest(frames, nominal, tol_ns)
        fidx[-1] = fi
        for k in range(fidx.shape[0] - 1):
            if fidx[k] >= 0 and not gate.usable(int(fidx[k])):
                fidx[k] = gate.nearest(frames, int(nominal[k]), tol_ns)
        hist_ns = np.where(fidx >= 0, frames[np.clip(fidx, 0, None)], nominal)
        hx, hy, hyaw, hok = ep.poses.interpolate(hist_ns, gap_s)
        hok &= fidx >= 0
        if not hok[-1]:
            stats.dropped["no_pose_at_anchor"] += 1
            continue
        fut_ns = t0 + fut_off
        fx, fy, fyaw, fok = ep.poses.interpolate(fut_ns, gap_s)
        if int(fok.sum()) < spec.min_future:
            stats.dropped["short_future"] += 1
            continue
        yield Window(
            index=j,
            origin=Pose2D(float(hx[-1]), float(hy[-1]), float(hyaw[-1])),
            anchor_ns=t0,
            frame_idx=np.where(hok, fidx, -1),
            hist_ns=hist_ns,
            hist_ok=hok,
            hist_x=hx,
            hist_y=hy,
            hist_yaw=hyaw,
            fut_ns=fut_ns,
            fut_ok=fok,
            fut_x=fx,
            fut_y=fy,
            fut_yaw=fyaw,
        )


def _time_at_path(stamps: np.ndarray, path: np.ndarray, target: float) -> int:
    """First time at which the cumulative path reaches `target` metres (flat where the agent stands)."""
    k = int(np.searchsorted(path, target - 1e-9, side="left"))
    if k <= 0:
        return int(stamps[0])
    if k >= path.shape[0]:
        return int(stamps[-1])
    seg = path[k] - path[k - 1]
    frac = 0.0 if seg <= 0 else (target - path[k - 1]) / seg
    return int(stamps[k - 1] + round(frac * (stamps[k] - stamps[k - 1])))


def attach_goals(ep: Episode, spec: SampleSpec, items: Iterator[Window]) -> Iterator[Window]:
    """Draw each window's goal: a future pose of the same episode at a path distance from a range.

    With probability `arrived_share` the goal lies within the future horizon (an "arrived" sample).
    Otherwise, by `goal_policy`: its path distance is drawn from [goal_min_m, goal_max_m], or its time
    from [t + goal_min_s, t + goal_max_s], clipped to what remains of the episode; an episode end
    closer than the minimum becomes the goal itself.
    """
    stamps = ep.poses.stamp_ns
    path = ep.poses.path_m()
    gap_s = spec.max_pose_gap_s if spec.max_pose_gap_s is not None else ep.meta.max_gap_s
    ep_hash = _stable_u64(ep.meta.id)
    rel = (stamps - stamps[0]).astype(np.float64)
    for w in items:
        rng = np.random.default_rng([spec.seed, ep_hash, w.index])
        s0 = float(np.interp(w.anchor_ns - stamps[0], rel, path))
        remaining = float(path[-1]) - s0
        last_ok = int(w.fut_ns[np.flatnonzero(w.fut_ok)[-1]])
        horizon = float(np.interp(last_ok - stamps[0], rel, path)) - s0
        if rng.random() < spec.arrived_share:
            goal_ns = _time_at_path(stamps, path, s0 + float(rng.uniform(0.0, max(horizon, 0.0))))
        elif spec.goal_policy == "time_ahead":
            left_s = (int(stamps[-1]) - w.anchor_ns) / NS_PER_S
            hi = min(spec.goal_max_s, left_s)
            ahead_s = float(rng.uniform(spec.goal_min_s, hi)) if hi >= spec.goal_min_s else left_s
            goal_ns = w.anchor_ns + int(round(ahead_s * NS_PER_S))
        else:
            hi = min(spec.goal_max_m, remaining)
            d = float(rng.uniform(spec.goal_min_m, hi)) if hi >= spec.goal_min_m else remaining
            goal_ns = _time_at_path(stamps, path, s0 + d)
        goal_ns = min(max(goal_ns, w.anchor_ns), int(stamps[-1]))
        gx, gy, gyaw, ok = ep.poses.interpolate(np.array([goal_ns]), gap_s, edge_tolerance_s=0.0)
        if not ok[0]:  # the goal fell in a hole of the track: take the nearest pose after it
            k = min(int(np.searchsorted(stamps, goal_ns)), stamps.shape[0] - 1)
            goal_ns = int(stamps[k])
            gx, gy, gyaw = ep.poses.x_m[k : k + 1], ep.poses.y_m[k : k + 1], ep.poses.yaw_rad[k : k + 1]
        w.goal = Pose2D(float(gx[0]), float(gy[0]), float(gyaw[0]))
        w.goal_ns = goal_ns
        # The path distance actually reached at the goal's time (equals d unless the goal was moved).
        w.goal_path_m = max(float(np.interp(goal_ns - stamps[0], rel, path)) - s0, 0.0)
        w.goal_arrived = goal_ns <= last_ok
        yield w


def _scenario_tags(w: Window) -> set[str]:
    """The CityWalker benchmark's geometric categories of a window (`categories.geometric_categories`):
    `turn` (last waypoint > 20 deg off straight ahead) and `detour` (last waypoint > 45 deg off the goal),
    in the robot frame at t as the record stores them; none when the last waypoint is masked."""
    if not w.fut_ok[-1] or w.goal is None:
        return set()
    lx, ly, _ = to_robot_frame(w.origin, w.fut_x[-1:], w.fut_y[-1:])
    gx, gy, _ = to_robot_frame(w.origin, np.array([w.goal.x_m]), np.array([w.goal.y_m]))
    geo = geometric_categories(np.stack([lx, ly], axis=-1)[None], np.ones((1, 1), bool), np.stack([gx, gy], axis=-1))
    return {name for name, flag in geo.items() if flag[0]}


def attach_tags(ep: Episode, spec: SampleSpec, items: Iterator[Window]) -> Iterator[Window]:
    """Tag windows: episode spans containing the anchor (e.g. `stationary`, detected from the poses
    when the episode has none), turning, padding, arrived, and the benchmark's geometric scenario
    categories `turn` and `detour` (`socnav_data.categories`)."""
    spans = [(t.name, t.start_ns, t.end_ns) for t in ep.meta.tags]
    if not any(name == "stationary" for name, _, _ in spans):
        p = ep.poses
        spans += [("stationary", a, b) for a, b in stationary_spans(
            p.stamp_ns, p.x_m, p.y_m, spec.stationary_max_speed_mps, spec.stationary_min_s)]
    for w in items:
        tags = {name for name, a, b in spans if a <= w.anchor_ns <= b}
        ok_yaw = w.fut_yaw[w.fut_ok]
        if ok_yaw.size and np.max(np.abs(wrap_angle(ok_yaw - w.origin.yaw_rad))) > spec.turn_threshold_rad:
            tags.add("turning")
        if not w.hist_ok.all():
            tags.add("history_padded")
        if not w.fut_ok.all():
            tags.add("future_padded")
        if w.goal_arrived:
            tags.add("arrived")
        tags |= _scenario_tags(w)
        w.tags = sorted(tags)
        yield w


def _xy(origin: Pose2D, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, ok: np.ndarray):
    rx, ry, ryaw = to_robot_frame(origin, x, y, yaw)
    rx, ry = np.where(ok, rx, 0.0), np.where(ok, ry, 0.0)
    ryaw = np.where(ok, ryaw, 0.0)
    return [[float(a), float(b)] for a, b in zip(rx, ry, strict=True)], [float(v) for v in ryaw]


def episode_map_id(ep: Episode) -> str | None:
    """The map an Episode's poses are expressed in (`extra.map.map_id`, with `extra.map.frame` "poses":
    written by render_views), or None."""
    rec = ep.meta.extra.get("map") if isinstance(ep.meta.extra, dict) else None
    if isinstance(rec, dict) and rec.get("frame") == "poses" and isinstance(rec.get("map_id"), str):
        return rec["map_id"]
    return None


def to_records(ep: Episode, split: str, items: Iterator[Window], gate: FrameGate | None = None,
               spec: SampleSpec | None = None) -> Iterator[dict]:
    """Shard rows in the wide form (schema `sample.point_goal.v1`; the shard writer pools them into
    v2's frame-once layout), observations as the stored JPEG bytes (of frames `gate` admitted: the
    windows step checked them) or resized to `spec.image_size`; None where a slot is masked."""
    m = ep.meta
    gate = gate if gate is not None else FrameGate(ep, BuildStats())
    size = spec.image_size if spec is not None else None
    quality = spec.jpeg_quality if spec is not None else 90
    width, height = size if size is not None else (m.camera.width, m.camera.height)
    map_id = episode_map_id(ep)
    for w in items:
        hxy, hyaw = _xy(w.origin, w.hist_x, w.hist_y, w.hist_yaw, w.hist_ok)
        fxy, fyaw = _xy(w.origin, w.fut_x, w.fut_y, w.fut_yaw, w.fut_ok)
        assert w.goal is not None
        gx, gy, _ = to_robot_frame(w.origin, np.array([w.goal.x_m]), np.array([w.goal.y_m]))
        rec = {
            "key": f"{m.id}/{w.index:06d}",
            "family": m.family,
            "dataset": m.dataset,
            "split": split,
            "episode_id": m.id,
            "recording_id": m.recording_id,
            "anchor_stamp_ns": w.anchor_ns,
            "history_stamp_ns": [int(v) for v in w.hist_ns],
            "history_mask": [bool(v) for v in w.hist_ok],
            "history_xy_m": hxy,
            "history_yaw_rad": hyaw,
            "future_stamp_ns": [int(v) for v in w.fut_ns],
            "future_mask": [bool(v) for v in w.fut_ok],
            "future_xy_m": fxy,
            "future_yaw_rad": fyaw,
            "goal_xy_m": [float(gx[0]), float(gy[0])],
            "goal_stamp_ns": int(w.goal_ns),
            "goal_path_m": float(w.goal_path_m),
            "goal_arrived": bool(w.goal_arrived),
            "scale_method": m.scale.method,
            "scale_m_per_unit": float(m.scale.metres_per_unit),
            "scale_confidence": float(m.scale.confidence),
            "tags": w.tags,
            "image_width": width,
            "image_height": height,
            # Episodes whose poses are in a map's frame (rendered sim views): the anchor pose there.
            "map_id": map_id,
            "map_xy_m": [float(w.origin.x_m), float(w.origin.y_m)] if map_id else None,
            "map_yaw_rad": float(wrap_angle(w.origin.yaw_rad)) if map_id else None,
        }
        for k, fi in enumerate(w.frame_idx):
            rec[f"obs_jpeg_{k}"] = gate.sized(int(fi), size, quality) if fi >= 0 and gate.usable(int(fi)) else None
        yield rec


def build_samples(ep: Episode, spec: SampleSpec, split: str, stats: BuildStats | None = None) -> Iterator[dict]:
    """All point-goal sample rows of one episode, in anchor order.

    Raises `EpisodeError` (after yielding nothing) when none of the frames checked is usable.
    """
    stats = stats if stats is not None else BuildStats()
    if ep.frame_stamp_ns.shape[0] == 0:  # a trajectory without frames (odometry only): nothing to observe
        stats.dropped["episode_without_frames"] += 1
        return
    gate = FrameGate(ep, stats, decode=spec.frame_check == "decode")
    chain = attach_tags(ep, spec, attach_goals(ep, spec, windows(ep, spec, stats, gate)))
    for rec in to_records(ep, split, chain, gate, spec):
        stats.samples += 1
        yield rec
    gate.check_any_usable()
