"""Planar (SE(2)) geometry in the conventions used everywhere in socnav_data.

Frames: x forward, y left, yaw counter-clockwise from +x, in radians, wrapped to [-pi, pi).
Times are integer nanoseconds (`stamp_ns`), positions metres (`_m`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class Pose2D:
    """A planar pose in a world frame."""

    x_m: float
    y_m: float
    yaw_rad: float


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles (rad) to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def interpolate_se2(
    stamp_ns: np.ndarray,
    x_m: np.ndarray,
    y_m: np.ndarray,
    yaw_rad: np.ndarray,
    query_ns: np.ndarray,
    max_gap_ns: int,
    edge_tolerance_ns: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Interpolate a pose track at query times: linear in position, shortest arc in yaw.

    Args:
        stamp_ns: [T] strictly increasing pose times.
        x_m, y_m, yaw_rad: [T] pose components.
        query_ns: [Q] times to answer.
        max_gap_ns: a query between two poses further apart than this is refused (no interpolation
            across a hole in the track).
        edge_tolerance_ns: a query outside the track by at most this much gets the end pose; further
            out it is refused (no extrapolation).

    Returns:
        (x_m, y_m, yaw_rad, ok): [Q] arrays; where `ok` is False the pose values are NaN.
    """
    q = np.asarray(query_ns, dtype=np.int64)
    t = np.asarray(stamp_ns, dtype=np.int64)
    n = t.shape[0]
    out_x = np.full(q.shape, np.nan)
    out_y = np.full(q.shape, np.nan)
    out_yaw = np.full(q.shape, np.nan)
    ok = np.zeros(q.shape, dtype=bool)
    if n == 0:
        return out_x, out_y, out_yaw, ok
    # Index of the first pose strictly after each query; queries equal to a pose time land on it.
    hi = np.searchsorted(t, q, side="right")
    lo = hi - 1
    inside = (lo >= 0) & (hi < n)
    exact = (lo >= 0) & (t[np.clip(lo, 0, n - 1)] == q)
    li = np.clip(lo, 0, n - 1)
    hi_c = np.clip(hi, 0, n - 1)
    gap = t[hi_c] - t[li]
    interp = inside & ~exact & (gap <= max_gap_ns)
    # Fractions computed in float64 on offsets from the lower stamp: exact for spans of years in ns.
    frac = np.where(interp, (q - t[li]) / np.where(gap == 0, 1, gap), 0.0)
    dyaw = wrap_angle(yaw_rad[hi_c] - yaw_rad[li])
    ix = x_m[li] + frac * (x_m[hi_c] - x_m[li])
    iy = y_m[li] + frac * (y_m[hi_c] - y_m[li])
    iyaw = wrap_angle(yaw_rad[li] + frac * dyaw)
    before = q < t[0]
    after = q > t[-1]
    edge_first = before & (t[0] - q <= edge_tolerance_ns)
    edge_last = after & (q - t[-1] <= edge_tolerance_ns)
    for mask, src in ((interp, None), (exact, li)):
        if src is None:
            out_x[mask], out_y[mask], out_yaw[mask] = ix[mask], iy[mask], iyaw[mask]
        else:
            out_x[mask], out_y[mask], out_yaw[mask] = x_m[src[mask]], y_m[src[mask]], yaw_rad[src[mask]]
    for mask, idx in ((edge_first, 0), (edge_last, n - 1)):
        out_x[mask], out_y[mask], out_yaw[mask] = x_m[idx], y_m[idx], yaw_rad[idx]
    ok = interp | exact | edge_first | edge_last
    return out_x, out_y, out_yaw, ok


def to_robot_frame(
    origin: Pose2D, x_m: np.ndarray, y_m: np.ndarray, yaw_rad: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Express world points (and headings) in the robot frame at `origin` (x forward, y left)."""
    dx = np.asarray(x_m) - origin.x_m
    dy = np.asarray(y_m) - origin.y_m
    c, s = np.cos(origin.yaw_rad), np.sin(origin.yaw_rad)
    rx = c * dx + s * dy
    ry = -s * dx + c * dy
    ryaw = None if yaw_rad is None else wrap_angle(np.asarray(yaw_rad) - origin.yaw_rad)
    return rx, ry, ryaw


def cumulative_path_m(x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
    """[T] arc length from the first pose, metres (0 at index 0)."""
    step = np.hypot(np.diff(x_m), np.diff(y_m))
    return np.concatenate([[0.0], np.cumsum(step)])


def polyline_length(poly: np.ndarray) -> float:
    """Length of an [M, 2] polyline (its planar units; 0 for fewer than two points)."""
    poly = np.asarray(poly, dtype=np.float64)
    return float(cumulative_path_m(poly[:, 0], poly[:, 1])[-1]) if len(poly) > 1 else 0.0


def pose_jumps(t_ns: np.ndarray, x_m: np.ndarray, y_m: np.ndarray, max_speed_mps: float, jump_min_m: float) -> np.ndarray:
    """[..., T-1] True where the step from pose k to k+1 (along the last axis) is a jump: longer than
    `jump_min_m` and faster than `max_speed_mps` (the length floor ignores jitter at high pose rates).
    A non-finite step counts as a jump."""
    dt_s = np.diff(t_ns, axis=-1) / NS_PER_S
    with np.errstate(over="ignore", invalid="ignore"):  # 1e300-sized coordinates: an infinite step is a jump
        step = np.hypot(np.diff(x_m, axis=-1), np.diff(y_m, axis=-1))
    return ~(step <= jump_min_m) & ~(step <= max_speed_mps * dt_s)


def stationary_spans(
    stamp_ns: np.ndarray,
    x_m: np.ndarray,
    y_m: np.ndarray,
    max_speed_mps: float = 0.1,
    min_duration_s: float = 1.0,
) -> list[tuple[int, int]]:
    """Find spans where the agent stands still (speed below `max_speed_mps` for `min_duration_s`).

    Returns:
        Sorted, disjoint (start_ns, end_ns) pairs, inclusive of the poses that bound them.
    """
    t = np.asarray(stamp_ns, dtype=np.int64)
    if t.shape[0] < 2:
        return []
    dt_s = np.diff(t) / NS_PER_S
    speed = np.hypot(np.diff(x_m), np.diff(y_m)) / np.where(dt_s > 0, dt_s, np.inf)
    spans: list[tuple[int, int]] = []
    for i, j in true_runs(speed < max_speed_mps):  # slow steps i..j span poses i..j+1
        start, end = int(t[i]), int(t[j + 1])
        if (end - start) / NS_PER_S >= min_duration_s:
            spans.append((start, end))
    return spans


def true_runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) indices, inclusive, of each run of consecutive True values of a 1-D array."""
    f = np.concatenate([[False], np.asarray(flags, dtype=bool), [False]])
    edges = np.flatnonzero(f[1:] != f[:-1])  # starts at even positions, ends (exclusive) at odd ones
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def align_2d(src: np.ndarray, dst: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Least-squares (Umeyama) map of 2-D points `src` [N, 2] onto `dst` [N, 2]: (R [2, 2], t [2], scale,
    RMSE in dst units). Rigid (scale 1) unless `with_scale`; the RMSE is of the map returned."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    u, sv, vt = np.linalg.svd(b.T @ a / len(src))
    d = np.diag([1.0, np.sign(np.linalg.det(u @ vt))])
    R = u @ d @ vt
    scale = float(np.trace(np.diag(sv) @ d) / max((a**2).sum() / len(src), 1e-18)) if with_scale else 1.0
    t = mu_d - scale * (R @ mu_s)
    rmse = float(np.sqrt((((scale * (R @ src.T)).T + t - dst) ** 2).sum(1).mean()))
    return R, t, scale, rmse
