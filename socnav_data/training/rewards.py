"""SAFE-GRPO's four rewards (paper appendix "SAFE-GRPO Reward Design"), as pure functions of arrays.

Every function takes predicted and expert waypoints `[..., T, 2]` in metres (any leading batch shape;
T = 5 here) and returns `[...]`. The start x_0 of both is the robot at t, the origin of the robot frame:
pass robot-frame waypoints, or world ones with `origin`. Constants are the paper's:

    R_social = beta * sigmoid((d_pred - d_gt) / alpha)            alpha = 0.5 m, beta = 2.0
        d = mean over t = 1..T of D(x_t), D the map's distance transform (clearance, metres) at the
        waypoint in the map frame (`clearance` gives it; 0 off the map and on blocked cells);
    R_expert = w_d * exp(-mean_t ||p_t - g_t|| / tau_d) + w_theta * (cos(dtheta_avg) + 1) / 2
        w_d = 0.7, w_theta = 0.3, tau_d = 1 m; dtheta_avg the mean over t of the angle between the
        displacement vectors p_t - p_{t-1} and g_t - g_{t-1} (p_0 = g_0 = x_0: "the average angular
        difference between consecutive displacement vectors", read as step t of the prediction against
        step t of the expert; a step shorter than 1 mm on either side has no direction and is left out,
        dtheta_avg = 0 when no step has one);
    R_smooth = exp(-std({||x_t - x_{t-1}||}_{t=2..T}) / alpha_s)   alpha_s = 0.8 m (population std);
    R_eff = beta_l * sigmoid((||x_T - x_0|| - ||x^gt_T - x^gt_0||) / alpha_l)   alpha_l = 5 m, beta_l = 2.
    R = R_social + lambda_expert R_expert + lambda_smooth R_smooth + lambda_eff R_eff   (`total`)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..config import NonNegativeFloat, PositiveFloat

MIN_STEP_M = 1e-3


def sigmoid(x: np.ndarray) -> np.ndarray:
    """The logistic function, stable for large |x|."""
    x = np.asarray(x, dtype=np.float64)
    return np.where(x >= 0, 1.0 / (1.0 + np.exp(-np.abs(x))), np.exp(-np.abs(x)) / (1.0 + np.exp(-np.abs(x))))


def with_origin(xy: np.ndarray, origin: np.ndarray | None = None) -> np.ndarray:
    """[..., T, 2] waypoints with x_0 prepended: `origin` [..., 2] (default the robot-frame origin 0, 0)."""
    xy = np.asarray(xy, dtype=np.float64)
    o = np.zeros(xy.shape[:-2] + (1, 2)) if origin is None else np.asarray(origin, dtype=np.float64)[..., None, :]
    return np.concatenate([np.broadcast_to(o, xy.shape[:-2] + (1, 2)), xy], axis=-2)


def r_social(d_pred_m: np.ndarray, d_gt_m: np.ndarray, alpha: float = 0.5, beta: float = 2.0) -> np.ndarray:
    """R_social from clearances already looked up: `d_*_m` [..., T] -> beta * sigmoid((mean_pred - mean_gt) / alpha)."""
    gap = np.mean(d_pred_m, axis=-1) - np.mean(d_gt_m, axis=-1)
    return beta * sigmoid(gap / alpha)


def r_expert(pred: np.ndarray, gt: np.ndarray, w_d: float = 0.7, w_theta: float = 0.3, tau_d: float = 1.0,
             origin: np.ndarray | None = None) -> np.ndarray:
    """R_expert of [..., T, 2] waypoints (see the module docstring)."""
    pred, gt = np.asarray(pred, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    r_dist = np.exp(-np.mean(np.linalg.norm(pred - gt, axis=-1), axis=-1) / tau_d)
    dp, dg = np.diff(with_origin(pred, origin), axis=-2), np.diff(with_origin(gt, origin), axis=-2)
    ok = (np.linalg.norm(dp, axis=-1) >= MIN_STEP_M) & (np.linalg.norm(dg, axis=-1) >= MIN_STEP_M)
    cross = dp[..., 0] * dg[..., 1] - dp[..., 1] * dg[..., 0]
    dot = np.sum(dp * dg, axis=-1)
    angle = np.abs(np.arctan2(cross, dot))  # 0..pi between step t of each
    n = ok.sum(axis=-1)
    mean_angle = np.where(n > 0, np.sum(np.where(ok, angle, 0.0), axis=-1) / np.maximum(n, 1), 0.0)
    r_dir = 0.5 * (np.cos(mean_angle) + 1.0)
    return w_d * r_dist + w_theta * r_dir


def r_smooth(pred: np.ndarray, alpha_s: float = 0.8) -> np.ndarray:
    """R_smooth = exp(-std of the step lengths ||x_t - x_{t-1}||, t = 2..T / alpha_s) of [..., T, 2] waypoints."""
    steps = np.linalg.norm(np.diff(np.asarray(pred, dtype=np.float64), axis=-2), axis=-1)
    return np.exp(-np.std(steps, axis=-1) / alpha_s)


def r_eff(pred: np.ndarray, gt: np.ndarray, alpha_l: float = 5.0, beta_l: float = 2.0,
          origin: np.ndarray | None = None) -> np.ndarray:
    """R_eff = beta_l * sigmoid((||x_T - x_0|| - ||x^gt_T - x^gt_0||) / alpha_l) of [..., T, 2] waypoints."""
    o = np.zeros(2) if origin is None else np.asarray(origin, dtype=np.float64)
    adv = np.linalg.norm(np.asarray(pred)[..., -1, :] - o, axis=-1) - np.linalg.norm(np.asarray(gt)[..., -1, :] - o, axis=-1)
    return beta_l * sigmoid(adv / alpha_l)


@dataclass(frozen=True)
class RewardSpec:
    """Weights and constants of SAFE-GRPO's reward (the paper's constants; the lambdas are not given there)."""

    lambda_expert: NonNegativeFloat = 1.0
    lambda_smooth: NonNegativeFloat = 0.5
    lambda_eff: NonNegativeFloat = 0.5
    social_alpha_m: PositiveFloat = 0.5
    social_beta: NonNegativeFloat = 2.0
    expert_w_d: NonNegativeFloat = 0.7
    expert_w_theta: NonNegativeFloat = 0.3
    expert_tau_d_m: PositiveFloat = 1.0
    smooth_alpha_m: PositiveFloat = 0.8
    eff_alpha_m: PositiveFloat = 5.0
    eff_beta: NonNegativeFloat = 2.0


def to_map(xy_robot: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """[..., T, 2] robot-frame points (x forward, y left) -> the map frame of `pose` [..., 3] (x, y, yaw)."""
    pose = np.asarray(pose, dtype=np.float64)
    c, s = np.cos(pose[..., 2])[..., None], np.sin(pose[..., 2])[..., None]
    x, y = xy_robot[..., 0], xy_robot[..., 1]
    return np.stack([pose[..., 0, None] + c * x - s * y, pose[..., 1, None] + s * x + c * y], axis=-1)


def total(pred: np.ndarray, gt: np.ndarray, pose: np.ndarray, clearance: Callable[[np.ndarray], np.ndarray],
          spec: RewardSpec = RewardSpec()) -> dict[str, np.ndarray]:
    """Every reward of robot-frame waypoints `pred` [..., T, 2] against the expert's `gt` [..., T, 2] (broadcast),
    the anchor's map pose `pose` [..., 3] and the map's `clearance(xy_map [N, 2]) -> [N]` metres.

    Returns {"social", "expert", "smooth", "eff", "total"}, each [...]."""
    pred, gt = np.asarray(pred, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    gt = np.broadcast_to(gt, pred.shape)
    pose = np.broadcast_to(np.asarray(pose, dtype=np.float64), pred.shape[:-2] + (3,))
    pm, gm = to_map(pred, pose), to_map(gt, pose)
    d_pred = clearance(pm.reshape(-1, 2)).reshape(pm.shape[:-1])
    d_gt = clearance(gm.reshape(-1, 2)).reshape(gm.shape[:-1])
    out = {"social": r_social(d_pred, d_gt, spec.social_alpha_m, spec.social_beta),
           "expert": r_expert(pred, gt, spec.expert_w_d, spec.expert_w_theta, spec.expert_tau_d_m),
           "smooth": r_smooth(pred, spec.smooth_alpha_m),
           "eff": r_eff(pred, gt, spec.eff_alpha_m, spec.eff_beta)}
    out["total"] = out["social"] + spec.lambda_expert * out["expert"] + spec.lambda_smooth * out["smooth"] \
        + spec.lambda_eff * out["eff"]
    return out
