"""Cut a recording's pose track into segments: split only where the data says the trajectory breaks.

Kept: stops and waiting (tagged `stationary` later, never cut). Split at: a hole longer than
`max_gap_s`, a pose jump (a step faster than `max_speed_mps` and longer than `jump_min_m`), and around
sustained reversing or any span a caller masks out (RECON collision windows); those poses are dropped.
Every drop and split is counted by reason.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from ..geometry import NS_PER_S, pose_jumps
from .presets import LogPreset

FORWARD_WINDOW_S = 0.5  # displacement window for the forward speed (robust to pose jitter at high rates)


@dataclass
class Segmentation:
    ranges: list[tuple[int, int]]  # inclusive pose index ranges
    dropped: Counter[str] = field(default_factory=Counter)  # reason -> poses dropped
    splits: Counter[str] = field(default_factory=Counter)  # reason -> cuts made


def forward_speed(t_ns: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray,
                  window_s: float = FORWARD_WINDOW_S) -> np.ndarray:
    """[T] speed along the heading (m/s; negative = backing up), over about `window_s` ahead of each pose."""
    n = t_ns.shape[0]
    j = np.clip(np.searchsorted(t_ns, t_ns + int(window_s * NS_PER_S)), 0, n - 1)
    i = np.arange(n)
    j = np.where(j == i, np.minimum(i + 1, n - 1), j)
    dt = (t_ns[j] - t_ns[i]) / NS_PER_S
    along = (x[j] - x[i]) * np.cos(yaw) + (y[j] - y[i]) * np.sin(yaw)
    return np.where(dt > 0, along / np.where(dt > 0, dt, 1.0), 0.0)


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive (start, end) index runs where `mask` is True."""
    if mask.size == 0:
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def reversing_mask(t_ns: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, cfg: LogPreset) -> np.ndarray:
    """True on poses inside sustained reversing (backing up for at least `reverse_min_s`)."""
    back = forward_speed(t_ns, x, y, yaw) < -cfg.reverse_speed_mps
    out = np.zeros_like(back)
    for a, b in runs(back):
        if (t_ns[b] - t_ns[a]) / NS_PER_S >= cfg.reverse_min_s:
            out[a : b + 1] = True
    return out


def split_poses(t_ns: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, cfg: LogPreset,
                drop: dict[str, np.ndarray] | None = None) -> Segmentation:
    """Segments of a time-sorted pose track; `drop` masks extra spans out by reason (e.g. collision)."""
    n = t_ns.shape[0]
    seg = Segmentation(ranges=[])
    if n < 2:
        return seg
    masks = dict(drop or {})
    masks["reversing"] = reversing_mask(t_ns, x, y, yaw, cfg)
    keep = np.ones(n, dtype=bool)
    for reason, m in masks.items():
        newly = m & keep
        if newly.any():
            seg.dropped[reason] += int(newly.sum())
            seg.splits[reason] += len(runs(newly))
        keep &= ~m
    dt_s = np.diff(t_ns) / NS_PER_S
    gap = dt_s > cfg.max_gap_s
    jump = pose_jumps(t_ns, x, y, cfg.max_speed_mps, cfg.jump_min_m)  # the rule build-samples applies too
    seg.splits["gap"] += int((gap & keep[:-1] & keep[1:]).sum())
    seg.splits["pose_jump"] += int((jump & ~gap & keep[:-1] & keep[1:]).sum())
    cut = gap | jump | ~keep[:-1] | ~keep[1:]
    start = None
    for i in range(n):
        if not keep[i]:
            start = None
            continue
        if start is None:
            start = i
        if i == n - 1 or cut[i]:
            if i > start:
                seg.ranges.append((start, i))
            else:
                seg.dropped["isolated_pose"] += 1
            start = None
    seg.splits = +seg.splits
    return seg
