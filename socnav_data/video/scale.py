"""Gravity and metric scale of an SfM model, and its projection to a 2-D metric trajectory.

Ground plane (primary): the sparse points seen in the lower band of the images (the ground in a walking
video) near each camera are fitted with RANSAC planes, one per frame over the points of frames k +- 3
(local planes follow a street that bends or slopes). Each plane gives the up direction and the camera's
height above the ground in model units; metres per unit = `camera_height_m` / median height. The
quality flag is the spread (std / median) of the heights' running median over +- `window_frames`: on
real ground (camber, kerbs, parked cars in the lower band) single frames' planes scatter by 10-15 %
(KITTI: raw spread 0.11-0.14 on sound models), which says nothing about the model; a stretch registered
at another height or scale shifts the running median and keeps its spread.
Windowed: the same heights in sliding windows of `window_s` (about 5 s) give a scale per frame, which
follows SfM's scale drift along a long model; positions are integrated step by step with it.
Metric depth (where depth maps are supplied): the median ratio of metric to model depth at the sparse
points. Walking speed (cross-check): the median speed while moving, in metres, must be plausible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import NonNegativeFloat, PositiveFloat, PositiveInt, Seed, Share, raise_problems
from ..io.colmap import Model


@dataclass(frozen=True)
class ScaleSpec:
    camera_height_m: PositiveFloat = 1.5  # prior: handheld or head-mounted walking video
    lower_band: Share = 0.55  # ground points: seen below this fraction of the image height
    window_frames: PositiveInt = 3  # local planes from the points of frames k - w .. k + w
    min_points: PositiveInt = 20
    ransac_iters: PositiveInt = 200
    ransac_threshold: PositiveFloat = 0.03  # of the local camera height
    min_frames_with_plane: PositiveInt = 10
    walking_speed_mps: tuple[PositiveFloat, PositiveFloat] = (0.5, 2.5)  # (slowest, fastest) plausible
    window_s: PositiveFloat = 5.0  # windowed scale: heights of the frames within +- window_s / 2
    min_window_frames: PositiveInt = 5
    windowed: bool = True  # integrate positions with the windowed scale where it drifts (else one scale per model)
    drift_min_range: NonNegativeFloat = 0.04  # ... i.e. where it varies by more than this (max / min - 1; below: local bias)
    min_depth_points: PositiveInt = 30
    seed: Seed = 0

    def __post_init__(self) -> None:
        lo, hi = self.walking_speed_mps
        raise_problems([("scale.walking_speed_mps", f"({lo}, {hi}): need slowest < fastest")] if not lo < hi else [])


@dataclass(frozen=True)
class GroundFit:
    up: np.ndarray  # [3] unit, model frame
    heights: np.ndarray  # [N] camera height above its local plane, model units (nan where none)
    metres_per_unit: float
    height_spread: float  # std / median of the finite heights (frame-to-frame noise included)
    # std / median of the heights' running median over +- window_frames: what is left when the frame-to-frame
    # noise of real ground (camber, kerbs, cars in the lower band) is taken out; a stretch registered at
    # another height keeps it (quality.max_height_spread judges this one)
    height_drift: float = float("nan")


def _project(m: Model, k: int, xyz: np.ndarray, K: np.ndarray) -> np.ndarray:
    cam = (xyz - m.centres[k]) @ m.rotations[k].T
    uvw = cam @ K.T
    return uvw[:, 1] / np.maximum(uvw[:, 2], 1e-9), cam[:, 2]


def _plane_ransac(p: np.ndarray, thr: float, rng: np.random.Generator, iters: int) -> tuple[np.ndarray, float] | None:
    """(unit normal, offset d) with n.x + d = 0 best supported by points `p` (least squares on the inliers)."""
    best, best_n = None, 0
    for _ in range(iters):
        a, b, c = p[rng.choice(len(p), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-12:
            continue
        n /= np.linalg.norm(n)
        inl = np.abs((p - a) @ n) < thr
        if inl.sum() > best_n:
            best, best_n = inl, int(inl.sum())
    if best is None or best_n < 3:
        return None
    q = p[best]
    centre = q.mean(0)
    n = np.linalg.svd(q - centre, full_matrices=False)[2][-1]
    return n, -float(n @ centre)


def seen_by(m: Model) -> list[list[int]]:
    """Per frame of `m`, the ids of the sparse points it sees."""
    seen: list[list[int]] = [[] for _ in range(len(m.names))]
    for pid, imgs in enumerate(m.point_images):
        for k in imgs:
            seen[k].append(pid)
    return seen


def fit_ground(m: Model, K: np.ndarray, image_height: int, spec: ScaleSpec) -> GroundFit | None:
    """Per-frame local ground planes -> up, heights, metres per unit; None when too few frames have one."""
    rng = np.random.default_rng(spec.seed)
    n = len(m.names)
    seen = seen_by(m)
    down_guess = np.mean([R.T @ np.array([0.0, 1.0, 0.0]) for R in m.rotations], axis=0)
    down_guess /= np.linalg.norm(down_guess)
    heights = np.full(n, np.nan)
    normals = []
    for k in range(n):
        ids = sorted({p for j in range(max(0, k - spec.window_frames), min(n, k + spec.window_frames + 1)) for p in seen[j]})
        if len(ids) < spec.min_points:
            continue
        xyz = m.points_xyz[ids]
        v, depth = _project(m, k, xyz, K)
        below = (xyz - m.centres[k]) @ down_guess > 0
        ground = xyz[(v > spec.lower_band * image_height) & (depth > 0) & below]
        if len(ground) < spec.min_points:
            continue
        scale_guess = float(np.median((ground - m.centres[k]) @ down_guess))
        fit = _plane_ransac(ground, spec.ransac_threshold * scale_guess, rng, spec.ransac_iters)
        if fit is None:
            continue
        nrm, d = fit
        h = float(nrm @ m.centres[k] + d)
        if h < 0:
            nrm, d, h = -nrm, -d, -h
        heights[k] = h
        normals.append(nrm)  # pointing from the ground towards the camera: up
    ok = np.isfinite(heights)
    if ok.sum() < spec.min_frames_with_plane:
        return None
    up = np.mean(normals, axis=0)
    up /= np.linalg.norm(up)
    med = float(np.median(heights[ok]))
    return GroundFit(up, heights, spec.camera_height_m / med, float(np.std(heights[ok]) / med),
                     running_spread(heights, spec.window_frames) / med)


def running_spread(heights: np.ndarray, w: int) -> float:
    """std of the running median (+- w frames, finite values only) of a height series, in its units."""
    h = np.asarray(heights, dtype=float)
    ok = np.isfinite(h)
    idx = np.flatnonzero(ok)
    vals = h[ok]
    smooth = np.array([np.median(vals[np.abs(idx - k) <= w]) for k in idx])
    return float(np.std(smooth)) if smooth.size else float("nan")


def windowed_scale(fit: GroundFit, t_s: np.ndarray, spec: ScaleSpec) -> tuple[np.ndarray, float]:
    """(metres per unit at each frame from the heights within +- window_s / 2, the spread std / median
    of those window estimates).

    A window's departure from the model's scale is kept only beyond twice its own noise (the scatter of
    the heights inside the window, 1.4826 x MAD / median, over sqrt(frames in it)): drift is followed,
    noise is not integrated into the path. (The model-wide spread would include the drift itself.)
    Frames whose window holds fewer than `min_window_frames` heights take the nearest window's scale (the
    model's when none has enough)."""
    t_s = np.asarray(t_s, dtype=float)
    ok = np.isfinite(fit.heights)
    raw = np.full(len(t_s), np.nan)
    noise = np.zeros(len(t_s))
    for k in range(len(t_s)):
        sel = ok & (np.abs(t_s - t_s[k]) <= spec.window_s / 2)
        if sel.sum() >= spec.min_window_frames:
            h = fit.heights[sel]
            med = float(np.median(h))
            raw[k] = spec.camera_height_m / med
            noise[k] = 2.0 * 1.4826 * float(np.median(np.abs(h - med))) / med / np.sqrt(sel.sum())
    have = np.isfinite(raw)
    if not have.any():
        return np.full(len(t_s), fit.metres_per_unit), 0.0
    spread = float(np.std(raw[have]) / np.median(raw[have]))
    dev = raw[have] / fit.metres_per_unit - 1.0
    kept = np.sign(dev) * np.maximum(np.abs(dev) - noise[have], 0.0)
    out = np.empty(len(t_s))
    out[have] = fit.metres_per_unit * (1.0 + kept)
    out[~have] = np.interp(t_s[~have], t_s[have], out[have])
    return out, spread


def metric_centres(m: Model, scale: float | np.ndarray) -> np.ndarray:
    """Camera centres relative to the first, in metres: each step scaled by the mean scale of its ends."""
    scale = np.broadcast_to(np.asarray(scale, dtype=float), (len(m.names),))
    steps = np.diff(m.centres, axis=0) * (0.5 * (scale[1:] + scale[:-1]))[:, None]
    return np.vstack([np.zeros((1, 3)), np.cumsum(steps, axis=0)])


def to_ground_plane(m: Model, fit: GroundFit, metres_per_unit: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x_m, y_m, yaw_rad) of the cameras on the ground plane: origin at the first camera, x along its
    forward direction, y left, yaw counter-clockwise (from the camera's forward axis). `metres_per_unit`
    is one scale or one per frame (the windowed scale)."""
    up = fit.up
    fwd = np.array([R.T @ np.array([0.0, 0.0, 1.0]) for R in m.rotations])
    f0 = fwd[0] - (fwd[0] @ up) * up
    ex = f0 / np.linalg.norm(f0)
    ey = np.cross(up, ex)
    rel = metric_centres(m, metres_per_unit)
    x, y = rel @ ex, rel @ ey
    yaw = np.arctan2(fwd @ ey, fwd @ ex)
    return x, y, yaw


@dataclass(frozen=True)
class DepthScale:
    metres_per_unit: float  # median of metric / model depth over every sparse point seen with a depth
    frames: int
    points: int
    spread: float  # median absolute deviation of the per-frame ratios / the estimate


def depth_scale(m: Model, K: np.ndarray, image_size: tuple[int, int], depth: dict[str, np.ndarray],
                spec: ScaleSpec) -> DepthScale | None:
    """Metres per unit from metric z-depth maps (by frame name, metres along the optical axis, any
    resolution: sampled at the point's pixel scaled to the map). None when fewer than `min_depth_points`
    points fall on valid depth (> 0, finite)."""
    w, h = image_size
    seen = seen_by(m)
    ratios, per_frame = [], []
    for k, name in enumerate(m.names):
        d = depth.get(name)
        if d is None or not seen[k]:
            continue
        xyz = m.points_xyz[seen[k]]
        cam = (xyz - m.centres[k]) @ m.rotations[k].T
        uvw = cam @ K.T
        z = cam[:, 2]
        front = z > 1e-9
        u = uvw[front, 0] / z[front] * d.shape[1] / w
        v = uvw[front, 1] / z[front] * d.shape[0] / h
        inside = (u >= 0) & (u < d.shape[1]) & (v >= 0) & (v < d.shape[0])
        metric = d[v[inside].astype(int), u[inside].astype(int)].astype(float)
        good = np.isfinite(metric) & (metric > 0)
        r = metric[good] / z[front][inside][good]
        if r.size:
            ratios.append(r)
            per_frame.append(float(np.median(r)))
    if not ratios or sum(len(r) for r in ratios) < spec.min_depth_points:
        return None
    allr = np.concatenate(ratios)
    est = float(np.median(allr))
    return DepthScale(est, len(per_frame), int(allr.size), float(np.median(np.abs(np.array(per_frame) - est)) / est))


def walking_speed_mps(x: np.ndarray, y: np.ndarray, t_s: np.ndarray, moving_min_mps: float = 0.3) -> float:
    """Median speed while moving (steps slower than `moving_min_mps` are standing)."""
    v = np.hypot(np.diff(x), np.diff(y)) / np.maximum(np.diff(t_s), 1e-9)
    moving = v[v > moving_min_mps]
    return float(np.median(moving)) if moving.size else 0.0
