"""Synthetic walking videos with ground truth, for SfM tests and benchmarks.

A pinhole camera `camera_height_m` above a textured ground plane walks down a street between two
textured facades, with a turn and a stop; optionally U-turns (the long clip), whip pans of the head
(motion-blurred) and textureless stretches (the lens covered), for the checks that must split or reject
what SfM gets wrong. `depth_maps` renders the true z-depth of chosen frames.

Frames are rendered exactly by plane homographies (each
plane's texture warped into the image, clipped at the camera's near plane), so the true camera pose of
every frame is known. Textures are procedural (multi-scale noise and blobs) and tiled every `tile_m`
metres so that detail stays at about a centimetre per texture pixel.

World frame: x forward at the start, y left, z up (metres); yaw counter-clockwise about z.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..io.video import write_video


@dataclass(frozen=True)
class StreetSpec:
    duration_s: float = 24.0
    fps: float = 10.0  # video frame rate
    speed_mps: float = 1.4
    stop_at_s: float = 8.0
    stop_for_s: float = 3.0
    turn_at_s: float = 14.0  # a gentle S-bend of the walk
    turn_rad: float = 0.35
    u_turns: tuple[float, ...] = ()  # start times of left U-turns (pi rad in `u_turn_s`), the long clip's
    u_turn_s: float = 5.0
    pans: tuple[tuple[float, float, float], ...] = ()  # whip pans (start_s, duration_s, peak_rad): out and back
    blank: tuple[tuple[float, float], ...] = ()  # textureless stretches (start_s, duration_s)
    start_y_m: float = 0.0
    camera_height_m: float = 1.5
    street_half_width_m: float = 5.0
    facade_height_m: float = 8.0
    tile_m: float = 8.0
    width: int = 640
    height: int = 360
    focal_px: float = 500.0
    seed: int = 0
    # The shape of the ground (real streets are not one plane), for the checks that must accept real ground:
    # flat; slope (a constant `grade` uphill along x); camber (the road crowned, falling by `camber` either
    # side of y = 0); kerb (raised `kerb_m` sidewalks beyond |y| = `kerb_y_m`); ramp (flat, then `grade`
    # uphill from x = 6 m to 30 m, then flat again: two kinks).
    ground: str = "flat"
    grade: float = 0.06
    camber: float = 0.03
    kerb_m: float = 0.15
    kerb_y_m: float = 3.0

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.focal_px, 0, self.width / 2], [0, self.focal_px, self.height / 2], [0, 0, 1.0]])


def _texture(rng: np.random.Generator, size: int = 768) -> np.ndarray:
    img = np.zeros((size, size), np.float32)
    for s in (3, 12, 48, 192):
        small = rng.random((size // s + 2, size // s + 2)).astype(np.float32)
        img += cv2.resize(small, (size, size), interpolation=cv2.INTER_CUBIC) * s**0.5
    img = (img - img.min()) / (img.max() - img.min() + 1e-9)
    out = (np.stack([img, np.roll(img, 101, 0), np.roll(img, 211, 1)], axis=2) * 255).astype(np.uint8)
    for _ in range(120):
        colour = tuple(int(v) for v in rng.integers(0, 256, 3))
        centre = tuple(int(v) for v in rng.integers(0, size, 2))
        cv2.circle(out, centre, int(rng.integers(4, 30)), colour, -1)
    return out


GROUNDS = ("flat", "slope", "camber", "kerb", "ramp")
RAMP_M = (6.0, 30.0)  # on the 8 m tile boundaries of a walk starting at x = 0 (tiles from x = -10 m)


def ground_z(spec: StreetSpec, x: float, y: float) -> float:
    """Height of the ground (metres) at world (x, y)."""
    if spec.ground == "slope":
        return spec.grade * x
    if spec.ground == "camber":
        return -spec.camber * abs(y)
    if spec.ground == "kerb":
        return spec.kerb_m if abs(y) > spec.kerb_y_m else 0.0
    if spec.ground == "ramp":
        return spec.grade * (min(max(x, RAMP_M[0]), RAMP_M[1]) - RAMP_M[0])
    if spec.ground != "flat":
        raise ValueError(f"ground {spec.ground!r}: one of {GROUNDS}")
    return 0.0


def walk_poses(spec: StreetSpec) -> np.ndarray:
    """[N, 4] (t_s, x_m, y_m, yaw_rad) of the camera at each video frame."""
    n = int(spec.duration_s * spec.fps)
    t = np.arange(n) / spec.fps
    a, b = spec.stop_at_s, spec.stop_at_s + spec.stop_for_s
    # Cosine ramps of 1 s into and out of the stop.
    down = np.clip((t - (a - 1.0)) / 1.0, 0, 1)
    up = np.clip((t - b) / 1.0, 0, 1)
    v = spec.speed_mps * np.where(t < b, 0.5 * (1 + np.cos(np.pi * down)), 0.5 * (1 - np.cos(np.pi * up)))
    omega = np.where((t >= spec.turn_at_s) & (t < spec.turn_at_s + 4.0),
                     spec.turn_rad * math.pi / 4.0 * np.sin(math.pi * (t - spec.turn_at_s) / 2.0) / 2.0, 0.0)
    for t0 in spec.u_turns:  # sine-shaped yaw rate integrating to pi
        inside = (t >= t0) & (t < t0 + spec.u_turn_s)
        omega = omega + np.where(inside, math.pi / spec.u_turn_s * (1 - np.cos(2 * math.pi * (t - t0) / spec.u_turn_s)), 0.0)
    yaw = np.concatenate([[0.0], np.cumsum(omega[:-1] / spec.fps)])
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * np.cos(yaw[:-1]) / spec.fps)])
    y = spec.start_y_m + np.concatenate([[0.0], np.cumsum(v[:-1] * np.sin(yaw[:-1]) / spec.fps)])
    return np.stack([t, x, y, yaw], axis=1)


def pan_offset(spec: StreetSpec, t: np.ndarray) -> np.ndarray:
    """Head yaw relative to the walking direction (rad): each whip pan swings out to its peak and back."""
    out = np.zeros_like(np.asarray(t, dtype=float))
    for t0, dur, peak in spec.pans:
        inside = (t >= t0) & (t < t0 + dur)
        out = out + np.where(inside, peak * np.sin(math.pi * (t - t0) / dur), 0.0)
    return out


def is_blank(spec: StreetSpec, t: float) -> bool:
    return any(t0 <= t < t0 + dur for t0, dur in spec.blank)


def _planes(spec: StreetSpec, x_min: float, x_max: float, rng: np.random.Generator | None):
    """(origin, u edge, v edge, texture) of every tile: ground, left and right facades (texture None
    without `rng`: the geometry alone, for depth)."""
    tiles = []
    w, hgt, tile = spec.street_half_width_m, spec.facade_height_m, spec.tile_m
    x0 = x_min - 10.0
    # Ground tiles are planar pieces: split across y where the ground folds (the crown, the kerbs).
    ys = [-w + j * tile for j in range(int(math.ceil(2 * w / tile)))] + [w]
    if spec.ground == "camber":
        ys.append(0.0)
    if spec.ground == "kerb":
        ys += [-spec.kerb_y_m, spec.kerb_y_m]
    ys = sorted(set(ys))
    z = lambda px, py: ground_z(spec, px, py)  # noqa: E731
    for k in range(int(math.ceil((x_max - x_min + 20.0) / tile))):
        x = x0 + k * tile
        for ya, yb in zip(ys[:-1], ys[1:], strict=True):
            ym = 0.5 * (ya + yb)  # the piece's own level (kerbs: a step at its edge)
            za = z(x, ym) + (z(x, ya + 1e-9) - z(x, ym) if spec.ground == "camber" else 0.0)
            o = np.array([x, ya, za])
            A = np.array([tile, 0, z(x + tile, ym) - z(x, ym)])
            B = np.array([0, yb - ya, (z(x, yb - 1e-9) - za) if spec.ground == "camber" else 0.0])
            tiles.append((o, A, B, _tex(rng)))
        if spec.ground == "kerb":  # the kerbs' vertical faces
            for side in (spec.kerb_y_m, -spec.kerb_y_m):
                tiles.append((np.array([x, side, 0.0]), np.array([tile, 0, 0.0]), np.array([0, 0, spec.kerb_m]), _tex(rng)))
        for side in (w, -w):
            base, rise = z(x, side), z(x + tile, side) - z(x, side)
            for j in range(int(math.ceil(hgt / tile))):
                up = np.array([0, 0, min(tile, hgt - j * tile)])
                tiles.append((np.array([x, side, base + j * tile]), np.array([tile, 0, rise]), up, _tex(rng)))
    return tiles


def _tex(rng: np.random.Generator | None) -> np.ndarray | None:
    return None if rng is None else _texture(rng)


def _clip_near(poly: np.ndarray, near: float = 0.1) -> np.ndarray:
    out = []
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        if a[2] >= near:
            out.append(a)
        if (a[2] >= near) != (b[2] >= near):
            out.append(a + (near - a[2]) / (b[2] - a[2]) * (b - a))
    return np.array(out)


def camera_pose(x: float, y: float, yaw: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """(R world->camera, centre) of an upright camera (x right, y down, z forward) looking along yaw."""
    c, s = math.cos(yaw), math.sin(yaw)
    fwd, left, up = np.array([c, s, 0.0]), np.array([-s, c, 0.0]), np.array([0.0, 0.0, 1.0])
    return np.stack([-left, -up, fwd]), np.array([x, y, height])


def render_frame(spec: StreetSpec, tiles, x: float, y: float, yaw: float) -> np.ndarray:
    R, C = camera_pose(x, y, yaw, ground_z(spec, x, y) + spec.camera_height_m)
    K = spec.K
    img = np.full((spec.height, spec.width, 3), (200, 215, 235), np.uint8)  # sky
    for o, A, B, tex in tiles:
        quad = np.array([o, o + A, o + A + B, o + B])
        cam = (quad - C) @ R.T
        if cam[:, 2].max() < 0.1:
            continue
        poly = _clip_near(cam)
        pts = poly @ K.T
        pts = pts[:, :2] / pts[:, 2:3]
        if pts[:, 0].max() < 0 or pts[:, 0].min() >= spec.width or pts[:, 1].max() < 0 or pts[:, 1].min() >= spec.height:
            continue
        n = tex.shape[0]
        M = K @ np.column_stack([R @ (A / n), R @ (B / n), R @ (o - C)])  # texture pixel -> image pixel
        warped = cv2.warpPerspective(tex, M, (spec.width, spec.height), flags=cv2.INTER_AREA)
        mask = np.zeros((spec.height, spec.width), np.uint8)
        cv2.fillPoly(mask, [np.round(pts).astype(np.int32)], 255)
        img[mask > 0] = warped[mask > 0]
    return img


def _motion_blur(img: np.ndarray, length_px: float) -> np.ndarray:
    """Horizontal box blur of `length_px` (a camera panning during the exposure)."""
    n = int(round(length_px))
    if n < 2:
        return img
    return cv2.blur(img, (n, 1))


def _frames(spec: StreetSpec, gt: np.ndarray, tiles):
    pans = pan_offset(spec, gt[:, 0])
    rate = np.gradient(pans, 1.0 / spec.fps) if len(gt) > 1 else np.zeros(len(gt))
    for (t, x, y, yaw), pan, w in zip(gt, pans, rate, strict=True):
        if is_blank(spec, t):
            yield np.full((spec.height, spec.width, 3), 128, np.uint8)
            continue
        img = render_frame(spec, tiles, x, y, yaw + pan)
        # Half the frame period as exposure: the blur a panning camera smears across the image.
        yield _motion_blur(img, abs(w) * spec.focal_px * 0.5 / spec.fps)


def write_street_video(path: Path, spec: StreetSpec = StreetSpec(), fourcc: str = "mp4v") -> np.ndarray:
    """Render and encode the walk; returns its ground truth [N, 4] (t_s, x_m, y_m, yaw_rad of the walk;
    the head's pan offset is `pan_offset`)."""
    rng = np.random.default_rng(spec.seed)
    gt = walk_poses(spec)
    tiles = _planes(spec, float(gt[:, 1].min()), float(gt[:, 1].max()), rng)
    write_video(Path(path), _frames(spec, gt, tiles), spec.fps, fourcc)
    return gt


def depth_maps(spec: StreetSpec, times_s: list[float], scale: float = 1.0) -> list[np.ndarray]:
    """True z-depth (metres along the optical axis, float32 [H, W]; 0 for sky) at video times `times_s`,
    each multiplied by `scale` (a wrong depth model, for the disagreement check)."""
    gt = walk_poses(spec)
    tiles = _planes(spec, float(gt[:, 1].min()), float(gt[:, 1].max()), None)  # the same tiles, no textures
    u, v = np.meshgrid(np.arange(spec.width) + 0.5, np.arange(spec.height) + 0.5)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(spec.K).T  # z = 1 in the camera
    out = []
    for ts in times_s:
        k = int(round(ts * spec.fps))
        _, x, y, yaw = gt[k]
        R, C = camera_pose(x, y, yaw + float(pan_offset(spec, np.array([ts]))[0]), ground_z(spec, x, y) + spec.camera_height_m)
        d_world = rays @ R  # R.T @ ray, per pixel
        depth = np.zeros((spec.height, spec.width), np.float32)
        for o, A, B, _tex in tiles:
            nrm = np.cross(A, B)
            denom = d_world @ nrm
            with np.errstate(divide="ignore", invalid="ignore"):
                z = ((o - C) @ nrm) / denom
            hit = (z > 0.1) & np.isfinite(z)
            p = C + z[..., None] * d_world
            a = (p - o) @ A / (A @ A)
            b = (p - o) @ B / (B @ B)
            hit &= (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
            closer = hit & ((depth == 0) | (z < depth))
            depth[closer] = z[closer]
        out.append(depth * scale)
    return out


def write_depth_for_frames(spec: StreetSpec, video_json: Path, out_dir: Path, every: int = 3, scale: float = 1.0) -> int:
    """True depth maps (`depth_maps`) of every `every`-th kept frame of an extract_frames `video.json`,
    as `out_dir/<frame stem>.npy` (float32 metres), each times `scale`; returns how many were written."""
    kept = json.loads(Path(video_json).read_text())["kept"][::every]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    maps = depth_maps(spec, [k["pts_ns"] / 1e9 for k in kept], scale)
    for k, d in zip(kept, maps, strict=True):
        np.save(out_dir / f"{Path(k['file']).stem}.npy", d.astype(np.float32))
    return len(kept)
