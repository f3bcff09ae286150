"""Cheap geometric checks of a metric SfM trajectory, each failure a reason code with its figure.

    failures = check_model(x_m, y_m, yaw_rad, t_s, height_spread, window_spread, spec)

Incremental mapping sometimes mis-registers a stretch of frames and returns a bent or jumping trajectory
whose reprojection error looks as good as a correct one. These tests caught every broken model in the
probe described in issue 5:
- `height_spread`: std / median of the running median (+- 3 frames) of the per-frame camera heights above
  the local ground planes (a sound synthetic model stays near 0.04, a broken one reaches 0.09 and more; on
  real roads single frames scatter by 10-15 %, which the running median takes out);
- `height_noise`: the same of the raw heights, only beyond `max_height_noise` (planes that fit nothing);
- `speed_outlier`: a step between consecutive registered frames faster than a walker moves (a jump);
- `collapsed_positions`: a run of kept frames (the images changed) whose positions barely move while the
  camera does not turn either (a stretch registered onto one spot);
- `scale_window_spread`: std / median of the windowed (~5 s) scale (a stretch at a different scale).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import NonNegativeFloat, PositiveFloat, PositiveInt


@dataclass(frozen=True)
class QualitySpec:
    max_height_spread: PositiveFloat = 0.09
    max_height_noise: PositiveFloat = 0.35
    max_step_speed_mps: PositiveFloat = 3.5  # faster than a brisk walker between two frames: a jump
    collapse_frames: PositiveInt = 5  # this many consecutive kept frames ...
    collapse_m: NonNegativeFloat = 0.05  # ... moving less than this in all ...
    collapse_rad: NonNegativeFloat = 0.09  # ... and turning less than this (5 degrees): collapsed
    max_window_scale_spread: PositiveFloat = 0.10


@dataclass(frozen=True)
class Failure:
    code: str
    value: float
    limit: float

    def as_dict(self) -> dict[str, object]:
        return {"code": self.code, "value": round(float(self.value), 4), "limit": self.limit}


def check_model(x: np.ndarray, y: np.ndarray, yaw: np.ndarray, t_s: np.ndarray, height_spread: float,
                window_spread: float, spec: QualitySpec, height_noise: float = 0.0) -> list[Failure]:
    """Every check the trajectory (metres, radians, seconds; one entry per registered frame) fails."""
    out = []
    if height_spread > spec.max_height_spread:
        out.append(Failure("height_spread", height_spread, spec.max_height_spread))
    if height_noise > spec.max_height_noise:
        out.append(Failure("height_noise", height_noise, spec.max_height_noise))
    step = np.hypot(np.diff(x), np.diff(y))
    speed = step / np.maximum(np.diff(t_s), 1e-9)
    if speed.size and speed.max() > spec.max_step_speed_mps:
        out.append(Failure("speed_outlier", float(speed.max()), spec.max_step_speed_mps))
    worst = _longest_collapse(x, y, yaw, spec)
    if worst >= spec.collapse_frames:
        out.append(Failure("collapsed_positions", worst, spec.collapse_frames))
    if window_spread > spec.max_window_scale_spread:
        out.append(Failure("scale_window_spread", window_spread, spec.max_window_scale_spread))
    return out


def _longest_collapse(x: np.ndarray, y: np.ndarray, yaw: np.ndarray, spec: QualitySpec) -> int:
    """The most consecutive frames within `collapse_m` of each other and `collapse_rad` of each other's yaw."""
    n = len(x)
    k = spec.collapse_frames
    if n < k:
        return 0
    best, run = 0, 0
    for i in range(n - k + 1):
        sl = slice(i, i + k)
        span = max(np.ptp(x[sl]), np.ptp(y[sl]))
        turn = np.ptp(np.unwrap(yaw[sl]))
        run = run + 1 if span < spec.collapse_m and turn < spec.collapse_rad else 0
        best = max(best, run + k - 1 if run else 0)
    return best
