"""A recording read into memory-light form, and its cut into Episodes.

    Track: the recording's pose stream (arrays), its kept frames (stamps + where their bytes are), camera,
           streams used and per-reason counts. Frame bytes are not held: a bag's frames are spooled to
           files, an HDF5's stay in the file, a teleop folder's are its JPEG files.
    write_track_episodes(track, cfg, out_dir) -> [episode info]: pair frames with poses, cut segments,
           tag stationary spans, write one Episode per segment.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..episode import Camera, EpisodeMeta, PoseTrack, ScaleRecord, TagSpan, write_episode
from ..errors import EmptyLogError, ZeroMotionError
from ..geometry import NS_PER_S, cumulative_path_m, stationary_spans, wrap_angle
from ..io.images import ImageError
from ..io.jpeg import check_jpeg
from .presets import LogPreset
from .segment import runs, split_poses


@dataclass
class Track:
    """One recording, ready to be cut into Episodes (see module docstring)."""

    path: Path  # the log, for error messages
    recording_id: str
    pose_ns: np.ndarray  # int64 [T], sorted, strictly increasing
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    frame_ns: np.ndarray  # int64 [F], strictly increasing
    frame_source: Callable[[int], bytes | Path]  # frame j -> JPEG bytes, or a spooled file to move
    camera: Camera | None
    streams: dict[str, str]
    time_source: str
    source_files: list[dict[str, Any]]
    counts: Counter[str] = field(default_factory=Counter)  # reason -> items dropped while reading
    drop_masks: dict[str, np.ndarray] = field(default_factory=dict)  # reason -> [T] poses to drop (collisions)
    scale_method: str = "odometry"
    extra: dict[str, Any] = field(default_factory=dict)


class FrameCheck:
    """Admit a recording's frames one at a time: complete JPEGs of one size; the rest counted by reason.

    `size` is the (height, width) of the first admitted frame; `admitted` how many passed. The check is
    structural (markers and header, `io.jpeg.check_jpeg` without decoding), about 2 us a frame: a
    strict decode of a 1280x720 frame costs ~2 ms, several times a whole pass-through conversion's time
    per frame. Damage inside the entropy-coded data is therefore caught where frames enter samples
    (`samples.build_samples` decodes each frame it uses, as the validator does), or here wherever a
    frame is decoded anyway (resize: `messages.image_jpeg` decodes strictly).
    """

    def __init__(self, counts: Counter[str]) -> None:
        self.counts = counts
        self.size: tuple[int, int] | None = None
        self.admitted = 0

    def admit(self, data: bytes) -> bool:
        """True when `data` is a complete JPEG of the recording's frame size."""
        try:
            shape = check_jpeg(data, decode=False)
        except ImageError:
            self.counts["bad_image"] += 1
            return False
        if self.size is None:
            self.size = shape
        elif shape != self.size:
            self.counts["image_size_changed"] += 1
            return False
        self.admitted += 1
        return True

    def camera(self) -> Camera | None:
        """The frames' size as a camera of unknown intrinsics (None before any frame was admitted)."""
        return Camera(width=self.size[1], height=self.size[0], model="unknown") if self.size else None


def clean_poses(t_ns: np.ndarray, arrays: list[np.ndarray], counts: Counter[str]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Sort poses by time and drop repeated stamps and non-finite values (counted)."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    # Messages that arrived after a later-stamped one: put back in time order (counted, not dropped).
    counts["pose_reordered"] += int(np.sum(t_ns[1:] < np.maximum.accumulate(t_ns)[:-1])) if t_ns.size > 1 else 0
    order = np.argsort(t_ns, kind="stable")
    t_ns = t_ns[order]
    arrays = [np.asarray(a, dtype=np.float64)[order] for a in arrays]
    keep = np.concatenate([[True], np.diff(t_ns) > 0]) if t_ns.size else np.zeros(0, bool)
    finite = np.all([np.isfinite(a) for a in arrays], axis=0) if arrays and t_ns.size else keep
    counts["pose_repeated_stamp"] += int((~keep).sum())
    counts["pose_non_finite"] += int((keep & ~finite).sum())
    keep &= finite
    return t_ns[keep], [a[keep] for a in arrays]


def _nearest_gap_ns(pose_ns: np.ndarray, q: np.ndarray) -> np.ndarray:
    hi = np.clip(np.searchsorted(pose_ns, q), 0, pose_ns.shape[0] - 1)
    lo = np.clip(hi - 1, 0, pose_ns.shape[0] - 1)
    return np.minimum(np.abs(q - pose_ns[lo]), np.abs(pose_ns[hi] - q))


# Counts that are not drops: they go to the Episode's `extra.seen`, not to its `filters`.
INFO_COUNTS = ("images_seen", "collision_events", "image_gap_split", "truncated_log", "pose_reordered", "image_reordered")


def is_info(name: str) -> bool:
    return name in INFO_COUNTS or name.startswith("split_")


def drops(counts: Counter[str]) -> dict[str, int]:
    """The drop counts among `counts` (non-zero, sorted)."""
    return {k: int(v) for k, v in sorted(counts.items()) if v and not is_info(k)}


def _filters(counts: Counter[str], cfg: LogPreset) -> list[dict[str, Any]]:
    """The recording's drop counts as Episode `filters` entries (zeros included: what was checked)."""
    params = {
        "rate": {"rate_hz": cfg.rate_hz}, "no_pose_near": {"pair_max_s": cfg.pair_max_s},
        "reversing": {"reverse_speed_mps": cfg.reverse_speed_mps, "reverse_min_s": cfg.reverse_min_s},
        "short_segment": {"min_segment_s": cfg.min_segment_s},
        "static_segment": {"min_segment_m": cfg.min_segment_m},
        "collision": {"before_s": cfg.collision_before_s, "after_s": cfg.collision_after_s},
    }
    names = sorted({n for n in counts if not is_info(n)} | {"rate", "no_pose_near", "bad_image", "reversing", "short_segment"})
    return [{"name": n, "dropped": int(counts.get(n, 0)), **({"params": params[n]} if n in params else {})} for n in names]


def write_track_episodes(track: Track, cfg: LogPreset, out_dir: Path, with_frames: bool = True) -> list[dict[str, Any]]:
    """Cut `track` into Episodes under `out_dir`; returns one info dict per Episode written.

    Raises `EmptyLogError` (no poses / no usable frames) or `ZeroMotionError` for the whole recording;
    everything smaller (a frame without a pose nearby, a short segment) is counted in `track.counts`.
    """
    t, x, y, yaw = track.pose_ns, track.x_m, track.y_m, wrap_angle(track.yaw_rad + cfg.yaw_offset_rad)
    if t.shape[0] < 2:
        raise EmptyLogError(track.path, track.streams.get("pose"), f"{t.shape[0]} usable pose(s): need at least 2")
    path_m = float(cumulative_path_m(x, y)[-1])
    if path_m < cfg.zero_motion_m:
        span_s = (t[-1] - t[0]) / NS_PER_S
        raise ZeroMotionError(track.path, track.streams.get("pose"),
                              f"the poses move {path_m:.2f} m in {span_s:.0f} s (< zero_motion_m={cfg.zero_motion_m})",
                              "a robot that never moves teaches nothing; check the pose topic")
    if with_frames and track.frame_ns.shape[0] == 0:
        raise EmptyLogError(track.path, track.streams.get("image"), "no usable image",
                            f"dropped: {dict(+track.counts)}" if +track.counts else None)
    seg = split_poses(t, x, y, yaw, cfg, track.drop_masks)
    counts = track.counts
    counts.update(seg.dropped)
    counts.update({f"split_{k}": v for k, v in seg.splits.items()})
    f_ns = track.frame_ns if with_frames else np.zeros(0, np.int64)
    # Pair every frame with the pose stream at its own stamp.
    near = _nearest_gap_ns(t, f_ns) <= int(cfg.pair_max_s * NS_PER_S) if f_ns.size else np.zeros(0, bool)
    outside = (f_ns < t[0]) | (f_ns > t[-1])
    counts["outside_pose_range"] += int(outside.sum())
    counts["no_pose_near"] += int((~near & ~outside).sum())
    usable = near & ~outside
    in_segment = np.zeros(f_ns.shape[0], dtype=bool)
    pieces: list[tuple[int, int, np.ndarray]] = []  # (pose i0, pose i1, frame indices)
    for i0, i1 in seg.ranges:
        if not with_frames:
            pieces.append((i0, i1, np.zeros(0, np.int64)))
            continue
        idx = np.flatnonzero(usable & (f_ns >= t[i0]) & (f_ns <= t[i1]))
        in_segment[idx] = True
        if idx.size == 0:
            continue
        # A hole between kept frames also ends a segment.
        cuts = np.flatnonzero(np.diff(f_ns[idx]) > int(cfg.image_gap_s * NS_PER_S))
        counts["image_gap_split"] += int(cuts.size)
        for part in np.split(idx, cuts + 1):
            a = int(np.searchsorted(t, f_ns[part[0]], side="right")) - 1  # the last pose at or before the first frame
            b = int(np.searchsorted(t, f_ns[part[-1]], side="left"))  # the first pose at or after the last frame
            pieces.append((a, b, part))
    counts["in_dropped_span"] += int((usable & ~in_segment).sum()) if with_frames else 0
    infos = []
    k = 0
    for a, b, part in pieces:
        dur_s = (t[b] - t[a]) / NS_PER_S
        moved = float(cumulative_path_m(x[a : b + 1], y[a : b + 1])[-1]) if b > a else 0.0
        if dur_s < cfg.min_segment_s or (with_frames and part.size < 2):
            counts["short_segment"] += 1
            counts["short_segment_frames"] += int(part.size)
            continue
        if moved < cfg.min_segment_m:  # standing or waiting only: no trajectory to learn from
            counts["static_segment"] += 1
            counts["static_segment_frames"] += int(part.size)
            continue
        infos.append((a, b, part, k))
        k += 1
    written = []
    for a, b, part, k in infos:
        written.append(_write_one(track, cfg, out_dir, a, b, part, k, len(infos), with_frames))
    return written


def _write_one(track: Track, cfg: LogPreset, out_dir: Path, a: int, b: int, part: np.ndarray, k: int, total: int,
               with_frames: bool) -> dict[str, Any]:
    t = track.pose_ns[a : b + 1]
    x, y = track.x_m[a : b + 1], track.y_m[a : b + 1]
    yaw = np.asarray(wrap_angle(track.yaw_rad[a : b + 1] + cfg.yaw_offset_rad))
    poses = PoseTrack(stamp_ns=t, x_m=x, y_m=y, yaw_rad=yaw)
    spans = stationary_spans(t, x, y, cfg.stationary_speed_mps, cfg.stationary_min_s)
    cam = track.camera if with_frames and track.camera is not None else Camera(width=0, height=0, model="none")
    ep_id = f"{track.recording_id}_s{k:03d}"
    meta = EpisodeMeta(
        id=ep_id, family="real", dataset=cfg.dataset, recording_id=track.recording_id, camera=cam,
        scale=ScaleRecord(method=track.scale_method, metres_per_unit=1.0, confidence=1.0),
        source={"files": track.source_files, "streams": dict(track.streams), "time_source": track.time_source,
                "time_range_ns": [int(t[0]), int(t[-1])], **({"license": cfg.license} if cfg.license else {})},
        filters=tuple(_filters(track.counts, cfg)),
        tags=tuple(TagSpan("stationary", s, e) for s, e in spans),
        max_gap_s=cfg.max_gap_s,
        extra={**track.extra, "segment": k, "segments_in_recording": total,
               "seen": {n: int(v) for n, v in sorted(track.counts.items()) if v and is_info(n)}},
    )
    frames = ((int(track.frame_ns[j]), track.frame_source(int(j))) for j in part)
    write_episode(out_dir / ep_id, meta, poses, frames)
    return {"id": ep_id, "poses": int(t.shape[0]), "frames": int(part.size), "duration_s": round((t[-1] - t[0]) / NS_PER_S, 3),
            "path_m": round(float(cumulative_path_m(x, y)[-1]), 3), "stationary_spans": len(spans)}


__all__ = ["Track", "clean_poses", "runs", "write_track_episodes"]
