"""Unit tests of the video stage's pieces on hand-built inputs (no pycolmap, no video): the 2-D Umeyama fit,
ground-plane and depth-map scale of a synthetic SfM model, windowed scale, quality checks, chunk stitching,
chunk boundaries and the depth-map reader."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from pipelines.reconstruct_sfm import DepthMaps, depth_files
from socnav_data.geometry import NS_PER_S, align_2d, wrap_angle
from socnav_data.io.colmap import Model
from socnav_data.video.frames import FrameSpec, _straightest_start, chunks
from socnav_data.video.quality import QualitySpec, check_model
from socnav_data.video.scale import (
    GroundFit,
    ScaleSpec,
    depth_scale,
    fit_ground,
    metric_centres,
    seen_by,
    to_ground_plane,
    windowed_scale,
)
from socnav_data.video.stitch import Piece, StitchSpec, stitch

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 180.0], [0.0, 0.0, 1.0]])
W, H = 640, 360
CAM_H = 1.5
WALL_Y = 9.0
SFM_SCALE = 2.2  # metres per model unit of the synthetic model
SPEC = ScaleSpec(ransac_iters=50)  # exact planes: fewer RANSAC draws keep the tests fast


def _rot2(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


# ---------------------------------------------------------------- align_2d


def test_align_2d_recovers_rigid_and_similarity_maps():
    rng = np.random.default_rng(0)
    src = rng.uniform(-5, 5, (30, 2))
    R0, t0 = _rot2(0.9), np.array([3.0, -1.5])
    R, t, s, rmse = align_2d(src, src @ R0.T + t0)
    np.testing.assert_allclose(R, R0, atol=1e-12)
    np.testing.assert_allclose(t, t0, atol=1e-12)
    assert s == 1.0 and rmse < 1e-12
    dst = 1.7 * src @ R0.T + t0
    R, t, s, rmse = align_2d(src, dst, with_scale=True)
    np.testing.assert_allclose(R, R0, atol=1e-12)
    np.testing.assert_allclose(t, t0, atol=1e-12)
    assert s == pytest.approx(1.7, rel=1e-12) and rmse < 1e-12
    # rigid fit of a scaled copy: scale stays 1 and the RMSE is that of the map returned
    R, t, s, rmse = align_2d(src, dst)
    assert s == 1.0
    np.testing.assert_allclose(R, R0, atol=1e-12)
    assert rmse == pytest.approx(np.sqrt((((src @ R.T) + t - dst) ** 2).sum(1).mean()), rel=1e-12)
    assert rmse > 1.0


def test_align_2d_noise_rmse_and_no_reflection():
    rng = np.random.default_rng(1)
    src = rng.uniform(-10, 10, (2000, 2))
    dst = src @ _rot2(-2.0).T + [1.0, 2.0] + rng.normal(0, 0.1, src.shape)
    _, _, _, rmse = align_2d(src, dst)
    assert rmse == pytest.approx(0.1 * np.sqrt(2), rel=0.05)
    mirrored = src * [1.0, -1.0]  # a reflection is not a rotation: the fit stays proper
    R, _, _, rmse = align_2d(src, mirrored, with_scale=True)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert rmse > 1.0


# ---------------------------------------------------------------- synthetic SfM model


@lru_cache(maxsize=4)
def _street(n: int = 24, step: float = 0.5, turn: float = 0.01, seed: int = 0):
    """A walk 1.5 m above the ground z=0 turning slowly left, ground points and a wall at y=9 m, every point
    listed as seen by the frames it projects into. Returns (model in an arbitrary rotated frame at
    1/SFM_SCALE, metric world: dict of rotations [N,3,3], centres [N,3], points [P,3], yaw [N], Q)."""
    rng = np.random.default_rng(seed)
    yaw = turn * np.arange(n)
    xy = np.vstack([[0.0, 0.0], np.cumsum(step * np.stack([np.cos(yaw[:-1]), np.sin(yaw[:-1])], 1), 0)])
    centres = np.column_stack([xy, np.full(n, CAM_H)])
    up = np.array([0.0, 0.0, 1.0])
    rots = []
    for a in yaw:
        fwd = np.array([np.cos(a), np.sin(a), 0.0])
        left = np.cross(up, fwd)
        rots.append(np.stack([-left, -up, fwd]))  # camera x right, y down, z forward
    rots = np.array(rots)
    ground = np.column_stack([rng.uniform(-2, 60, 700), rng.uniform(-12, WALL_Y, 700), np.zeros(700)])
    wall = np.column_stack([rng.uniform(-2, 60, 200), np.full(200, WALL_Y), rng.uniform(0.5, 4.0, 200)])
    pts = np.vstack([ground, wall])
    cam = np.einsum("kij,kpj->kpi", rots, pts[None] - centres[:, None])  # [N, P, 3]
    z = cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = 500.0 * cam[..., 0] / z + 320.0
        v = 500.0 * cam[..., 1] / z + 180.0
    vis = (z > 0.5) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    keep = vis.any(0)
    pts, vis = pts[keep], vis[:, keep]
    # an arbitrary SfM frame: rotated (gravity unknown) and at an arbitrary scale
    Q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    Q *= np.sign(np.linalg.det(Q))
    model = Model(
        names=[f"{k:06d}.jpg" for k in range(n)],
        rotations=rots @ Q.T,
        centres=centres @ Q.T / SFM_SCALE,
        points_xyz=pts @ Q.T / SFM_SCALE,
        point_images=[np.flatnonzero(vis[:, p]).tolist() for p in range(pts.shape[0])],
        intrinsics=(500.0, 500.0, 320.0, 180.0),
        camera_model="PINHOLE",
    )
    return model, {"rotations": rots, "centres": centres, "points": pts, "yaw": yaw, "Q": Q, "xy": xy}


def _point_depth(world: dict, k: int, ids: list[int], shape: tuple[int, int]) -> np.ndarray:
    """z-depth map (metres) of frame k with each seen point's metric depth written at its pixel (nearest wins)."""
    cam = (world["points"][ids] - world["centres"][k]) @ world["rotations"][k].T
    z = cam[:, 2]
    u = (500.0 * cam[:, 0] / z + 320.0) * shape[1] / W
    v = (500.0 * cam[:, 1] / z + 180.0) * shape[0] / H
    d = np.zeros(shape)
    for i in np.argsort(-z):
        d[int(v[i]), int(u[i])] = z[i]
    return d


def _plane_depth(world: dict, k: int, shape: tuple[int, int]) -> np.ndarray:
    """Analytic z-depth map (metres) of frame k at each map pixel's centre: the ground and the wall; 0 on the sky."""
    hh, ww = shape
    uu, vv = np.meshgrid((np.arange(ww) + 0.5) * W / ww, (np.arange(hh) + 0.5) * H / hh)
    ray_c = np.stack([(uu - 320.0) / 500.0, (vv - 180.0) / 500.0, np.ones_like(uu)], -1)  # z = 1: t is z-depth
    ray_w = ray_c @ world["rotations"][k]  # R.T @ r per pixel
    c = world["centres"][k]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(ray_w[..., 2] < 0, -c[2] / ray_w[..., 2], np.inf)
        t_wall = np.where(ray_w[..., 1] > 0, (WALL_Y - c[1]) / ray_w[..., 1], np.inf)
    t = np.minimum(t_ground, t_wall)
    return np.where(np.isfinite(t), t, 0.0)


def test_synthetic_model_is_consistent():
    model, world = _street()
    seen = seen_by(model)
    assert len(seen) == len(model.names)
    assert all(len(s) > 200 for s in seen)
    assert sum(len(s) for s in seen) == sum(len(p) for p in model.point_images)
    assert all(k in model.point_images[p] for k, s in enumerate(seen) for p in s[:5])
    # the camera convention: the optical axis of frame 0 is world +x, image y is world down
    np.testing.assert_allclose(world["rotations"][0], [[0, -1, 0], [0, 0, -1], [1, 0, 0]], atol=1e-12)


def test_fit_ground_recovers_up_height_and_metric_scale():
    model, world = _street()
    fit = fit_ground(model, K, H, SPEC)
    assert fit is not None
    assert np.isfinite(fit.heights).all()
    np.testing.assert_allclose(fit.heights, CAM_H / SFM_SCALE, rtol=1e-6)
    assert fit.metres_per_unit == pytest.approx(SFM_SCALE, rel=1e-6)
    assert fit.height_spread < 1e-6
    np.testing.assert_allclose(fit.up, world["Q"] @ [0.0, 0.0, 1.0], atol=1e-6)
    # a different camera-height prior scales the answer with it
    fit2 = fit_ground(model, K, H, ScaleSpec(camera_height_m=1.7, ransac_iters=50))
    assert fit2.metres_per_unit == pytest.approx(SFM_SCALE * 1.7 / 1.5, rel=1e-6)


def test_fit_ground_with_noise_and_too_few_frames():
    model, _ = _street()
    rng = np.random.default_rng(3)
    noisy = Model(model.names, model.rotations, model.centres,
                  model.points_xyz + rng.normal(0, 0.01 / SFM_SCALE, model.points_xyz.shape), model.point_images)
    fit = fit_ground(noisy, K, H, SPEC)
    assert fit.metres_per_unit == pytest.approx(SFM_SCALE, rel=0.02)
    assert 0 < fit.height_spread < 0.04
    assert fit_ground(model, K, H, ScaleSpec(min_frames_with_plane=len(model.names) + 1, ransac_iters=50)) is None
    assert fit_ground(model, K, H, ScaleSpec(min_points=100_000, ransac_iters=50)) is None


def test_to_ground_plane_recovers_the_walk():
    model, world = _street()
    fit = fit_ground(model, K, H, SPEC)
    x, y, yaw = to_ground_plane(model, fit, fit.metres_per_unit)
    np.testing.assert_allclose(x, world["xy"][:, 0], atol=1e-5)
    np.testing.assert_allclose(y, world["xy"][:, 1], atol=1e-5)
    assert y[-1] > 1.0  # the walk turns left: +y
    np.testing.assert_allclose(yaw, world["yaw"], atol=1e-6)  # counter-clockwise positive


def test_metric_centres_per_frame_scale():
    model, world = _street(n=10, turn=0.0)
    one = metric_centres(model, SFM_SCALE)
    np.testing.assert_allclose(one, (model.centres - model.centres[0]) * SFM_SCALE, atol=1e-12)
    scale = np.full(10, SFM_SCALE)
    scale[5:] *= 2.0  # from frame 5 on, a unit is twice as long
    rel = metric_centres(model, scale)
    steps = np.linalg.norm(np.diff(rel, axis=0), axis=1)
    np.testing.assert_allclose(steps[:4], 0.5, rtol=1e-9)
    assert steps[4] == pytest.approx(0.5 * 1.5, rel=1e-9)  # the mean of its ends
    np.testing.assert_allclose(steps[5:], 1.0, rtol=1e-9)


def test_depth_scale_from_exact_depth_maps():
    model, world = _street()
    seen = seen_by(model)
    maps = {n: _point_depth(world, k, seen[k], (H, W)) for k, n in enumerate(model.names)}
    ds = depth_scale(model, K, (W, H), maps, SPEC)
    assert ds is not None
    assert ds.metres_per_unit == pytest.approx(SFM_SCALE, rel=1e-9)
    assert ds.frames == len(model.names)
    assert ds.points > 0.95 * sum(len(s) for s in seen)  # a few points share a pixel with a nearer one
    assert ds.spread < 1e-9
    far = depth_scale(model, K, (W, H), {n: 1.3 * d for n, d in maps.items()}, SPEC)
    assert far.metres_per_unit == pytest.approx(SFM_SCALE * 1.3, rel=1e-9)


def test_depth_scale_from_analytic_plane_maps_at_lower_resolution():
    model, world = _street()
    for shape in ((H, W), (H // 2, W // 2)):
        maps = {n: _plane_depth(world, k, shape) for k, n in enumerate(model.names)}
        ds = depth_scale(model, K, (W, H), maps, SPEC)
        assert ds.metres_per_unit == pytest.approx(SFM_SCALE, rel=0.01), shape
        ds = depth_scale(model, K, (W, H), {n: 1.3 * d for n, d in maps.items()}, SPEC)
        assert ds.metres_per_unit == pytest.approx(SFM_SCALE * 1.3, rel=0.01), shape


def test_depth_scale_ignores_invalid_depth_and_needs_enough_points():
    model, world = _street()
    seen = seen_by(model)
    good = _point_depth(world, 0, seen[0], (H, W))
    bad = good.copy()
    bad[:, : W // 2] = np.nan  # half the map unknown, a quarter marked invalid
    bad[: H // 2, W // 2:] = -1.0
    ds = depth_scale(model, K, (W, H), {model.names[0]: bad}, SPEC)
    assert ds.metres_per_unit == pytest.approx(SFM_SCALE, rel=1e-9)
    assert ds.frames == 1 and ds.points < len(seen[0])
    assert depth_scale(model, K, (W, H), {}, SPEC) is None
    assert depth_scale(model, K, (W, H), {model.names[0]: np.zeros((H, W))}, SPEC) is None
    assert depth_scale(model, K, (W, H), {model.names[0]: good}, ScaleSpec(min_depth_points=len(seen[0]) + 1)) is None


# ---------------------------------------------------------------- windowed scale


def _fit_from_heights(h: np.ndarray) -> GroundFit:
    """A GroundFit as fit_ground would return it for these heights."""
    ok = np.isfinite(h)
    med = float(np.median(h[ok]))
    return GroundFit(np.array([0.0, 0.0, 1.0]), h, CAM_H / med, float(np.std(h[ok]) / med))


T40 = np.arange(120) / 3.0  # 40 s at 3 fps
DRIFT = 2.0 * (1.0 + 0.12 * T40 / T40[-1])  # metres per unit drifting by 12 % over the model


def test_windowed_scale_follows_a_noise_free_drift():
    fit = _fit_from_heights(CAM_H / DRIFT)
    fit = GroundFit(fit.up, fit.heights, fit.metres_per_unit, 0.0)  # the heights carry no noise
    out, spread = windowed_scale(fit, T40, SPEC)
    # the end windows are half windows (centred 1.25 s inside): ~11 % of the 12 % is seen
    assert out[-1] / out[0] == pytest.approx(1.112, abs=0.005)
    assert out[0] == pytest.approx(DRIFT[0], rel=0.01) and out[-1] == pytest.approx(DRIFT[-1], rel=0.01)
    assert np.all(np.diff(out) >= -1e-12)
    assert spread == pytest.approx(np.std(out) / np.median(out), rel=0.1)  # out: less the in-window scatter
    assert spread > 0.02


def test_windowed_scale_follows_a_drift_with_the_fits_own_spread():
    fit = _fit_from_heights(CAM_H / DRIFT)  # height_spread = 0.033, all of it drift
    out, _ = windowed_scale(fit, T40, SPEC)
    assert out[-1] / out[0] > 1.09  # ~12 % less the half-window ends


def test_windowed_scale_ignores_noise():
    rng = np.random.default_rng(7)
    h = 0.7 * (1.0 + 0.01 * rng.standard_normal(len(T40)))
    fit = _fit_from_heights(h)
    out, spread = windowed_scale(fit, T40, SPEC)
    raw = np.array([CAM_H / np.median(h[np.abs(T40 - t) <= 2.5]) for t in T40])
    assert np.ptp(raw) / np.median(raw) > 0.01  # the window medians alone do wander
    assert np.ptp(out) / fit.metres_per_unit < 0.006
    assert np.mean(out == fit.metres_per_unit) > 0.5  # most frames keep the model's scale exactly
    assert spread < 0.01


def test_windowed_scale_sparse_heights():
    h = np.full(len(T40), np.nan)
    h[::40] = 0.7  # 3 heights: no window holds 5
    fit = GroundFit(np.array([0.0, 0.0, 1.0]), h, CAM_H / 0.7, 0.0)
    out, spread = windowed_scale(fit, T40, SPEC)
    np.testing.assert_array_equal(out, CAM_H / 0.7)
    assert spread == 0.0
    # heights only in the first half: the second half takes the nearest window's scale
    h = np.where(T40 < 20, CAM_H / DRIFT, np.nan)
    fit = GroundFit(np.array([0.0, 0.0, 1.0]), h, CAM_H / np.nanmedian(h), 0.0)
    out, _ = windowed_scale(fit, T40, SPEC)
    assert np.isfinite(out).all()
    last_have = np.flatnonzero(T40 < 20 + 2.5 - 1e-9)[-1]
    np.testing.assert_array_equal(out[last_have + 1:], out[last_have])


# ---------------------------------------------------------------- quality checks


def _walk(n: int = 60, dt: float = 1 / 3, speed: float = 1.4):
    t = np.arange(n) * dt
    return speed * t, np.zeros(n), np.zeros(n), t


def test_check_model_clean_walk_passes():
    x, y, yaw, t = _walk()
    assert check_model(x, y, yaw, t, 0.03, 0.02, QualitySpec()) == []


def test_check_model_speed_outlier():
    x, y, yaw, t = _walk()
    x = x.copy()
    x[30:] += 3.0  # one 3 m jump between frames 0.33 s apart
    codes = [f.code for f in check_model(x, y, yaw, t, 0.03, 0.02, QualitySpec())]
    assert codes == ["speed_outlier"]
    f = check_model(x, y, yaw, t, 0.03, 0.02, QualitySpec())[0]
    assert f.value == pytest.approx((3.0 + 1.4 / 3) * 3, rel=1e-9) and f.limit == 3.5


def test_check_model_collapsed_positions_but_not_turning_in_place():
    x, y, yaw, t = _walk()
    x = x.copy()
    x[20:26] = x[20]  # 6 frames on one spot ...
    x[26:] -= x[26] - x[20] - 1.4 / 3  # ... then the walk goes on (no jump)
    fails = check_model(x, y, yaw, t, 0.03, 0.02, QualitySpec())
    assert [f.code for f in fails] == ["collapsed_positions"]
    assert fails[0].value == 6
    turning = yaw.copy()
    turning[20:26] = 0.3 * np.arange(6)  # the same frames turning in place
    turning[26:] = turning[25]
    assert check_model(x, y, turning, t, 0.03, 0.02, QualitySpec()) == []
    # fewer than collapse_frames on one spot is a pause, not a collapse
    x2 = _walk()[0].copy()
    x2[20:24] = x2[20]
    x2[24:] -= x2[24] - x2[20] - 1.4 / 3
    assert check_model(x2, y, yaw, t, 0.03, 0.02, QualitySpec()) == []


def test_check_model_spread_thresholds():
    x, y, yaw, t = _walk()
    fails = check_model(x, y, yaw, t, 0.12, 0.15, QualitySpec())
    assert [(f.code, f.value, f.limit) for f in fails] == [("height_spread", 0.12, 0.09), ("scale_window_spread", 0.15, 0.10)]
    assert fails[0].as_dict() == {"code": "height_spread", "value": 0.12, "limit": 0.09}
    assert check_model(x, y, yaw, t, 0.09, 0.10, QualitySpec()) == []  # at the limit: passes


# ---------------------------------------------------------------- stitching


FPS = 3
N_GT = 60 * FPS


def _ground_truth():
    """60 s at 3 fps, 1.4 m/s: straight, a left turn of 1.2 rad from 25 to 31 s, straight on."""
    t_ns = np.round(np.arange(N_GT) * NS_PER_S / FPS).astype(np.int64)
    t = t_ns / NS_PER_S
    rate = np.where((t >= 25) & (t < 31), 0.2, 0.0)
    yaw = np.concatenate([[0.0], np.cumsum(rate[:-1] / FPS)])
    step = 1.4 / FPS
    x = np.concatenate([[0.0], np.cumsum(step * np.cos(yaw[:-1]))])
    y = np.concatenate([[0.0], np.cumsum(step * np.sin(yaw[:-1]))])
    return t_ns, x, y, yaw


def _piece(gt, t0_s: float, t1_s: float, label: str, theta: float = 0.0, shift=(0.0, 0.0), scale: float = 1.0,
           noise: float = 0.0, seed: int = 0) -> Piece:
    t_ns, x, y, yaw = gt
    sel = np.flatnonzero((t_ns >= t0_s * NS_PER_S) & (t_ns <= t1_s * NS_PER_S))
    xy = scale * np.stack([x[sel], y[sel]], 1) @ _rot2(theta).T + shift
    xy = xy + np.random.default_rng(seed).normal(0, noise, xy.shape) if noise else xy
    return Piece([f"{k:06d}.jpg" for k in sel], t_ns[sel], xy[:, 0], xy[:, 1],
                 np.asarray(wrap_angle(yaw[sel] + theta)), {"label": label})


def test_stitch_joins_two_overlapping_pieces():
    gt = _ground_truth()
    a = _piece(gt, 0, 35, "a")
    b = _piece(gt, 27, 60, "b", theta=0.7, shift=(12.0, -5.0))
    segs, events = stitch([b, a], StitchSpec())  # order of the input does not matter
    assert len(segs) == 1 and len(events) == 1
    ev = events[0]
    assert ev["result"] == "joined" and ev["from"] == "a" and ev["to"] == "b"
    seg = segs[0]
    assert seg.names == [f"{k:06d}.jpg" for k in range(N_GT)]
    np.testing.assert_array_equal(seg.t_ns, gt[0])
    np.testing.assert_allclose(seg.x_m, gt[1], atol=1e-6)
    np.testing.assert_allclose(seg.y_m, gt[2], atol=1e-6)
    np.testing.assert_allclose(wrap_angle(seg.yaw_rad - gt[3]), 0.0, atol=1e-9)
    # shared frames away from either piece's first and last second: 28 .. 34 s
    assert ev["shared"] == 19
    assert ev["rmse_m"] < 1e-6 and ev["relative_scale"] == pytest.approx(1.0)
    at_s = ev["at_ns"] / NS_PER_S
    assert 28 <= at_s <= 34
    assert at_s >= 31  # on the straight stretch after the turn, not inside it
    assert ev["at_ns"] in set(a.t_ns.tolist()) & set(b.t_ns.tolist())
    assert [p["label"] for p in seg.pieces] == ["a", "b"]
    assert seg.joins[0]["rotation_rad"] == pytest.approx(-0.7, abs=1e-5)


def test_stitch_splits_a_misaligned_piece():
    gt = _ground_truth()
    a = _piece(gt, 0, 35, "a")
    b = _piece(gt, 27, 60, "b", theta=0.7, shift=(12.0, -5.0), noise=0.5, seed=4)
    segs, events = stitch([a, b], StitchSpec())
    assert len(segs) == 2
    assert events[0]["result"] == "split" and events[0]["reason"] == "misaligned"
    assert events[0]["rmse_m"] > 0.25
    after = b.t_ns > a.t_ns[-1]  # a frame is in one segment only: the second starts after the first ends
    assert segs[0].names == a.names and segs[1].names == [n for n, k in zip(b.names, after, strict=True) if k]
    np.testing.assert_array_equal(segs[1].x_m, b.x_m[after])  # left in its own frame


def test_stitch_never_bridges_a_gap():
    gt = _ground_truth()
    a = _piece(gt, 0, 35, "a")
    b = _piece(gt, 36, 60, "b")
    segs, events = stitch([a, b], StitchSpec())
    assert len(segs) == 2
    assert events == [{"from": "a", "to": "b", "result": "split", "reason": "gap"}]


def test_stitch_too_few_shared_frames():
    gt = _ground_truth()
    a = _piece(gt, 0, 35, "a")
    b = _piece(gt, 34, 60, "b")  # shares 4 frames, all within a second of an end
    segs, events = stitch([a, b], StitchSpec())
    assert len(segs) == 2 and events[0]["reason"] == "too_few_shared"


def test_stitch_scale_jump():
    gt = _ground_truth()
    a = _piece(gt, 0, 35, "a")
    # a short shared stretch (32 .. 34 s): a 20 % scale error stays under the RMSE limit there
    b = _piece(gt, 31, 60, "b", theta=0.7, shift=(12.0, -5.0), scale=1.2)
    segs, events = stitch([a, b], StitchSpec())
    ev = events[0]
    assert len(segs) == 2
    assert ev["result"] == "split" and ev["reason"] == "scale_jump", ev
    assert ev["rmse_m"] <= 0.25
    assert ev["relative_scale"] == pytest.approx(1 / 1.2, abs=1e-3)


def test_stitch_contained_piece_adds_nothing():
    gt = _ground_truth()
    a = _piece(gt, 0, 35, "a")
    c = _piece(gt, 5, 30, "c", theta=2.0, shift=(-3.0, 8.0))
    b = _piece(gt, 27, 60, "b", theta=0.7, shift=(12.0, -5.0))
    segs, events = stitch([a, c, b], StitchSpec())
    assert [e["result"] for e in events] == ["contained", "joined"]
    assert events[0]["from"] == "a" and events[0]["to"] == "c"
    assert events[1]["from"] == "a" and events[1]["to"] == "b"
    assert len(segs) == 1 and [p["label"] for p in segs[0].pieces] == ["a", "b"]
    np.testing.assert_allclose(segs[0].x_m, gt[1], atol=1e-6)


# ---------------------------------------------------------------- chunk boundaries


T50_NS = np.round(np.arange(50 * 3) * NS_PER_S / 3).astype(np.int64)
CHUNK_SPEC = FrameSpec(chunk_s=20, overlap_s=4, boundary_search_s=3)


def _check_chunks(out, t_ns: np.ndarray, spec: FrameSpec) -> None:
    overlap = int(spec.overlap_s * NS_PER_S)
    for a, b in zip(out[:-1], out[1:], strict=True):
        assert a["end_ns"] == b["start_ns"] + overlap
    assert out[-1]["end_ns"] == t_ns[-1] and out[0]["start_ns"] == t_ns[0]
    assert sorted(set().union(*(c["frames"] for c in out))) == list(range(len(t_ns)))
    for c in out:
        expect = np.flatnonzero((t_ns >= c["start_ns"]) & (t_ns <= c["end_ns"])).tolist()
        assert c["frames"] == expect
    assert [c["chunk"] for c in out] == list(range(len(out)))


def test_chunks_nominal_stride_without_shift():
    out = chunks(T50_NS, np.zeros(len(T50_NS), int), CHUNK_SPEC, None)
    assert [c["start_ns"] for c in out] == [0, 16 * NS_PER_S, 32 * NS_PER_S]
    _check_chunks(out, T50_NS, CHUNK_SPEC)


def test_chunks_move_the_boundary_onto_a_calm_stretch():
    t = T50_NS / NS_PER_S
    shift = np.where((t >= 10) & (t <= 25), 40.0, 0.0)
    calm = np.arange(52, 67)  # 17.33 .. 22 s: a 4 s overlap starting at frames 52 .. 54 turns not at all
    shift[calm] = 0.0
    out = chunks(T50_NS, np.zeros(len(T50_NS), int), CHUNK_SPEC, shift)
    assert out[1]["start_ns"] == T50_NS[52]  # the calm start nearest the nominal 16 s
    assert out[1]["start_ns"] != 16 * NS_PER_S
    assert out[2]["start_ns"] == T50_NS[52] + 16 * NS_PER_S  # the next nominal start, already calm
    _check_chunks(out, T50_NS, CHUNK_SPEC)
    ov = [f for f in out[0]["frames"] if f in set(out[1]["frames"])]
    assert np.abs(shift[ov]).sum() == 0.0


def test_chunks_per_segment():
    seg = (T50_NS >= 25 * NS_PER_S).astype(int)
    out = chunks(T50_NS, seg, CHUNK_SPEC, None)
    assert [c["segment"] for c in out] == [0, 1]  # each half is short enough for one chunk
    assert out[1]["start_ns"] == T50_NS[seg == 1][0] and out[0]["end_ns"] == T50_NS[seg == 0][-1]
    assert set(out[0]["frames"]).isdisjoint(out[1]["frames"])


def test_straightest_start_rules():
    t = T50_NS
    turn = np.zeros(len(t))
    nominal = 16 * NS_PER_S + 1  # not a frame time
    assert _straightest_start(t, turn, nominal, 0, 4 * NS_PER_S) == nominal  # no search
    assert _straightest_start(t, turn, 100 * NS_PER_S, NS_PER_S, 4 * NS_PER_S) == 100 * NS_PER_S  # no candidates
    assert _straightest_start(t, turn, nominal, 3 * NS_PER_S, 4 * NS_PER_S) == t[48]  # tie: the nearest frame
    turn[40:70] = 5.0
    turn[60] = 0.0
    turn[[43, 44]] = 0.0  # the window from frame 40 costs least: 11 frames of 5 instead of 12 or 13
    best = _straightest_start(t, turn, 16 * NS_PER_S, 3 * NS_PER_S, 4 * NS_PER_S)
    lo = np.searchsorted(t, t[(t >= 13 * NS_PER_S) & (t <= 19 * NS_PER_S)], "left")
    hi = np.searchsorted(t, t[(t >= 13 * NS_PER_S) & (t <= 19 * NS_PER_S)] + 4 * NS_PER_S, "right")
    costs = [turn[a:b].sum() for a, b in zip(lo, hi, strict=True)]
    assert turn[np.searchsorted(t, best):np.searchsorted(t, best + 4 * NS_PER_S, "right")].sum() == min(costs)


# ---------------------------------------------------------------- depth maps on disk


def test_depth_maps_load_and_skip(tmp_path):
    d = np.arange(12, dtype=np.float32).reshape(3, 4)
    np.save(tmp_path / "a.npy", d)
    np.save(tmp_path / "b.npy", d[..., None])  # [H, W, 1]
    np.savez(tmp_path / "c.npz", depth=d, confidence=np.ones(3))
    np.savez(tmp_path / "d.npz", pred=d)
    np.savez(tmp_path / "e.npz", pred=d, confidence=d)
    np.save(tmp_path / "f.npy", np.ones(5))
    (tmp_path / "g.npy").write_bytes(b"not a numpy file at all" * 4)
    np.save(tmp_path / "h.npy", d > 3)  # not metres
    files = {f"{s}.jpg": tmp_path / f"{s}.{'npz' if s in 'cde' else 'npy'}" for s in "abcdefgh"}
    maps = DepthMaps(dict(files))
    assert len(maps) == 8 and set(maps) == set(files)
    for name in ("a.jpg", "b.jpg", "c.jpg", "d.jpg"):
        np.testing.assert_array_equal(maps.get(name), d)
        assert maps[name].shape == (3, 4)
    for name in ("e.jpg", "f.jpg", "g.jpg", "h.jpg"):
        assert maps.get(name) is None
        assert maps.get(name, "x") == "x"  # dropped after the first failure, not listed twice
    assert [s["file"] for s in maps.skipped] == ["e.npz", "f.npy", "g.npy", "h.npy"]
    assert "depth" in maps.skipped[0]["reason"] and "pred" in maps.skipped[0]["reason"]
    assert "2-D" in maps.skipped[1]["reason"]
    assert all(s["reason"] for s in maps.skipped)
    assert len(maps) == 4 and "e.jpg" not in maps
    assert maps.get("missing.jpg") is None and len(maps.skipped) == 4
    with pytest.raises(KeyError):
        maps["missing.jpg"]


@pytest.mark.parametrize("fname,data", [("bad.npz", b"PK\x03\x04" + b"truncated" * 8), ("empty.npy", b"")],
                         ids=["corrupt_npz", "empty"])
def test_depth_maps_skip_corrupt_and_empty_files(tmp_path, fname, data):
    (tmp_path / fname).write_bytes(data)
    maps = DepthMaps({"000000.jpg": tmp_path / fname})
    assert maps.get("000000.jpg") is None
    assert [s["file"] for s in maps.skipped] == [fname]


def _rec(n: int = 3) -> dict:
    return {"id": "vid01", "source": {"name": "walk_street.mp4"},
            "kept": [{"file": f"frames/{k:06d}.jpg", "pts_ns": k} for k in range(n)]}


def test_depth_files_layouts(tmp_path):
    assert depth_files(None, _rec()) == {}
    assert depth_files(tmp_path, _rec()) == {}
    flat = tmp_path / "flat"
    flat.mkdir()
    for s in ("000000", "000002", "999999"):
        np.save(flat / f"{s}.npy", np.ones((2, 2)))
    (flat / "000001.png").write_bytes(b"")
    assert depth_files(flat, _rec()) == {"000000.jpg": flat / "000000.npy", "000002.jpg": flat / "000002.npy"}
    by_stem = tmp_path / "by_stem"
    (by_stem / "walk_street").mkdir(parents=True)
    np.savez(by_stem / "walk_street" / "000001.npz", depth=np.ones((2, 2)))
    np.save(by_stem / "000000.npy", np.ones((2, 2)))  # flat files lose to the video's folder
    assert depth_files(by_stem, _rec()) == {"000001.jpg": by_stem / "walk_street" / "000001.npz"}
    by_id = tmp_path / "by_id"
    for sub in ("vid01", "walk_street"):
        (by_id / sub).mkdir(parents=True)
    np.save(by_id / "vid01" / "000002.npy", np.ones((2, 2)))
    np.save(by_id / "walk_street" / "000001.npy", np.ones((2, 2)))
    assert depth_files(by_id, _rec()) == {"000002.jpg": by_id / "vid01" / "000002.npy"}
    # a video folder holding nothing for these frames is passed over
    empty_id = tmp_path / "empty_id"
    (empty_id / "vid01").mkdir(parents=True)
    np.save(empty_id / "vid01" / "123456.npy", np.ones((2, 2)))
    np.save(empty_id / "000000.npy", np.ones((2, 2)))
    assert depth_files(empty_id, _rec()) == {"000000.jpg": empty_id / "000000.npy"}
    found = depth_files(flat, _rec())
    maps = DepthMaps(found)
    assert maps.get("000000.jpg").shape == (2, 2)
