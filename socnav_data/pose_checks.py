"""Pose sanity for the sample builder: the rules convert-logs applies to logs, applied to any Episode.

An Episode may come from anywhere (a converter of ours, someone else's tool, a hand edit), so the builder
does not trust its poses: coordinates must be plausible for a local metric frame, the stamps must look
like nanoseconds, the agent must move, and no sample may span a pose jump (a step faster than
`max_speed_mps` and longer than `jump_min_m`, the convert-logs rule). Samples whose time span (first
history slot to the later of the last waypoint and the goal) crosses a jump between raw poses, or
whose own chain of present slots (history then waypoints, `slot_jumps`: what `validate` checks)
holds one, are dropped and counted as `pose_jump`; the rest of the Episode still gives samples.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from .config import NonNegativeFloat, PositiveFloat
from .episode import Episode
from .errors import EpisodeError, ZeroMotionError
from .geometry import NS_PER_S, pose_jumps

MIN_MEDIAN_STEP_NS = 10_000  # poses 10 us apart (100 kHz) or closer: the stamps are not nanoseconds


@dataclass(frozen=True)
class PoseChecks:
    """Limits on an Episode's poses (defaults as convert-logs' presets)."""

    max_speed_mps: PositiveFloat = 5.0  # a faster step between consecutive poses is a jump ...
    jump_min_m: NonNegativeFloat = 0.3  # ... if it is also at least this long
    zero_motion_m: NonNegativeFloat = 0.5  # an Episode whose whole path is shorter gives no samples
    max_abs_m: PositiveFloat = 1.0e6  # |x|, |y| beyond 1000 km: not a local metric frame


def pose_jump_spans(ep: Episode, checks: PoseChecks) -> np.ndarray:
    """[J, 2] (start_ns, end_ns) of every jump step of the Episode's poses.

    Raises `EpisodeError` for coordinates beyond `max_abs_m` or stamps that are not nanoseconds, and
    `ZeroMotionError` for an Episode that never moves.
    """
    p = ep.poses
    where = ep.root / "poses.npz"
    for name, arr in (("x_m", p.x_m), ("y_m", p.y_m)):
        far = np.flatnonzero(~(np.abs(arr) <= checks.max_abs_m))
        if far.size:
            raise EpisodeError(where, name, f"{far.size} pose(s) beyond {checks.max_abs_m:g} m (first: index {far[0]}, "
                               f"{arr[far[0]]:g} m): not a local metric frame",
                               "fix the converter, or raise poses.max_abs_m if the frame really is that large")
    median_step = float(np.median(np.diff(p.stamp_ns)))
    if median_step < MIN_MEDIAN_STEP_NS:
        raise EpisodeError(where, "stamp_ns", f"poses are a median {median_step:g} ns apart "
                           f"({(p.stamp_ns[-1] - p.stamp_ns[0]) / NS_PER_S:g} s for {len(p)} poses): these stamps "
                           "are not nanoseconds", "write stamp_ns in nanoseconds (ms x 1e6, us x 1e3)")
    path_m = float(p.path_m()[-1])  # coordinates are bounded above, so the sum cannot overflow
    if path_m < checks.zero_motion_m:
        raise ZeroMotionError(where, "x_m/y_m", f"the poses move {path_m:.2f} m in "
                              f"{(p.stamp_ns[-1] - p.stamp_ns[0]) / NS_PER_S:.0f} s (< poses.zero_motion_m="
                              f"{checks.zero_motion_m}): nothing to learn navigation from")
    jumps = np.flatnonzero(pose_jumps(p.stamp_ns, p.x_m, p.y_m, checks.max_speed_mps, checks.jump_min_m))
    return np.stack([p.stamp_ns[jumps], p.stamp_ns[jumps + 1]], axis=1) if jumps.size else np.zeros((0, 2), np.int64)


def slot_jumps(xy_m: np.ndarray, t_ns: np.ndarray, mask: np.ndarray, checks: PoseChecks) -> np.ndarray:
    """[..., K-1] True where two consecutive present slots of a sample ([..., K, 2] positions, [..., K]
    stamps and mask: history then waypoints) are a pose jump apart. Non-finite steps are not counted
    here (the schema checks report them)."""
    jump = pose_jumps(t_ns, xy_m[..., 0], xy_m[..., 1], checks.max_speed_mps, checks.jump_min_m)
    with np.errstate(over="ignore", invalid="ignore"):
        finite = np.isfinite(np.diff(xy_m, axis=-2)).all(axis=-1)
    return jump & finite & mask[..., 1:] & mask[..., :-1]


def drop_across_jumps(records: Iterator[dict[str, Any]], jumps: np.ndarray, checks: PoseChecks,
                      dropped: Counter[str]) -> Iterator[dict[str, Any]]:
    """Pass the sample rows that span no jump; count the others as `pose_jump`."""
    ends = jumps[:, 1]
    for rec in records:
        lo = min(rec["history_stamp_ns"])
        hi = max(rec["goal_stamp_ns"], *rec["future_stamp_ns"])
        k = int(np.searchsorted(ends, lo, side="right"))  # first jump ending after the span starts
        chain = slot_jumps(np.array(rec["history_xy_m"] + rec["future_xy_m"], dtype=np.float64),
                           np.array(rec["history_stamp_ns"] + rec["future_stamp_ns"], dtype=np.int64),
                           np.array(rec["history_mask"] + rec["future_mask"], dtype=bool), checks)
        if (k < jumps.shape[0] and jumps[k, 0] < hi) or chain.any():
            dropped["pose_jump"] += 1
            continue
        yield rec
