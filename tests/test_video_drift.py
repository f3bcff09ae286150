"""SfM scale drift: a model whose scale drifts 12 % along a 56 m walk (built by hand: no pycolmap) is
measured by the windowed ground-plane scale, and integrating the positions with it cuts the ATE, through
the stage's own model evaluation (`pipelines.reconstruct_sfm._evaluate`)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from pipelines import reconstruct_sfm as rs
from socnav_data.geometry import align_2d
from socnav_data.io.colmap import Model

W, H, F = 640, 360, 500.0
CAM_H = 1.5


def _drifting_model(n: int = 120, fps: float = 3.0, drift: float = 0.12, seed: int = 0):
    """(Model, true xy [N, 2], times s): a walk at 1.4 m/s with a gentle left bend 1.5 m above the ground,
    reconstructed at a scale (metres per unit) drifting from 2.0 to 2.0 * (1 + drift): each camera step and
    each point (relative to the camera nearest to it: a smooth deformation of space, as drift is) is
    divided by the local scale."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    yaw = 0.4 * np.clip((t - 15.0) / 10.0, 0, 1)
    step = 1.4 / fps
    xy = np.vstack([[0.0, 0.0], np.cumsum(step * np.stack([np.cos(yaw[:-1]), np.sin(yaw[:-1])], 1), 0)])
    centres = np.column_stack([xy, np.full(n, CAM_H)])
    up = np.array([0.0, 0.0, 1.0])
    rots = np.array([np.stack([-np.cross(up, f), -up, f]) for f in np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros(n)])])
    ground = np.column_stack([rng.uniform(-2, 70, 6000), rng.uniform(-8, 30, 6000), np.zeros(6000)])
    cam = np.einsum("kij,kpj->kpi", rots, ground[None] - centres[:, None])
    z = cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = F * cam[..., 0] / z + W / 2, F * cam[..., 1] / z + H / 2
    vis = (z > 0.5) & (z < 25.0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    keep = vis.any(0)
    ground, vis = ground[keep], vis[:, keep]
    scale = 2.0 * (1.0 + drift * t / t[-1])
    model_c = np.vstack([np.zeros(3), np.cumsum(np.diff(centres, axis=0) / (0.5 * (scale[1:] + scale[:-1]))[:, None], 0)])
    near = np.argmin(((ground[:, None, :2] - xy[None]) ** 2).sum(-1), axis=1)
    pts = model_c[near] + (ground - centres[near]) / scale[near][:, None]
    tracks = [np.flatnonzero(vis[:, p]).tolist() for p in range(len(pts))]
    model = Model([f"{k:06d}.jpg" for k in range(n)], rots, model_c, pts, tracks, (F, F, W / 2, H / 2), "PINHOLE", 0.5)
    return model, xy, t


def _video(cfg: rs.Config, t: np.ndarray) -> rs._Video:
    rec = {"video": {"frame_width": W, "frame_height": H}}
    t_of = {f"{k:06d}.jpg": int(round(ts * 1e9)) for k, ts in enumerate(t)}
    return rs._Video(rec, None, cfg, None, rs.DepthMaps({}), t_of, None)


def _cfg(windowed: bool) -> rs.Config:
    cfg = rs.PRESETS["default"]
    return replace(cfg, sfm=replace(cfg.sfm, camera=(F, F, W / 2, H / 2)), scale=replace(cfg.scale, windowed=windowed))


def test_the_windowed_scale_follows_sfm_drift_and_cuts_the_ate():
    model, xy, t = _drifting_model()
    results = {}
    for windowed in (False, True):
        piece, failures = rs._evaluate(_video(_cfg(windowed), t), model, "c00m0")
        assert piece is not None and not failures
        results[windowed] = (align_2d(np.stack([piece.x_m, piece.y_m], 1), xy)[3], piece.info["window_scale"])
    (ate_model, win_model), (ate_win, win_win) = results[False], results[True]
    assert win_win["applied"] and not win_model["applied"]
    assert 1.08 < win_win["max"] / win_win["min"] < 1.14  # the 12 % drift, less the half windows at the ends
    assert win_win["spread"] > 0.03
    assert ate_model > 0.15  # one scale for the whole 56 m model: 0.24 m measured
    assert ate_win < ate_model / 3  # 0.07 m measured


def test_without_drift_one_scale_is_used():
    model, xy, t = _drifting_model(drift=0.0)
    piece, failures = rs._evaluate(_video(_cfg(True), t), model, "c00m0")
    assert piece is not None and not failures
    assert not piece.info["window_scale"]["applied"] and piece.info["window_scale"]["spread"] < 0.01
    assert abs(piece.info["metres_per_unit"] / 2.0 - 1) < 0.01
    assert align_2d(np.stack([piece.x_m, piece.y_m], 1), xy)[3] < 0.05
