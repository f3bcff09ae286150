"""The CityWalker benchmark's scenario categories (the columns of the paper's Table 1), as pure functions.

CityWalker (github.com/ai4ce/CityWalker; read here in the fork harsh-sutariya/CityWalker,
`data/urbannav_dataset.py` and `pl_modules/citywalker_module.py`) does not compute its categories: each
record of its teleop pose files carries six human-labelled 0/1 flags, `crowd, person_close_by, turn,
action_target_mismatch, crossing, other`, and a test sample takes the flags of its current frame o_t. A
sample may be in several categories and is scored in each. The paper's names for them are Crowd,
Proximity, Turn, Detour, Crossing and Other (`CITYWALKER_FLAGS` maps them).

Our samples come from sources without such labels, so two categories are computed from the geometry of the
sample itself (robot frame at t: x forward, y left, metres):
    turn:   the angle between straight ahead (+x) and the last true waypoint A_{t+m} exceeds 20 degrees;
    detour: the angle between the last true waypoint and the goal g exceeds 45 degrees (the walk does not
            head for the goal: CityWalker's "action/target mismatch").
Both need the last waypoint present, and both vectors (waypoint, goal) at least `MIN_DIST_M` = 1 m from
the origin: the direction of a shorter displacement is pose noise (a robot standing still would get a
random turn), and the benchmark does not score such samples anyway (metrics.py: the true last waypoint
must be more than 1 m away).
    crossing, proximity, crowd: only from the sample's tags (tag names as here), where its source has them.
    other: none of the five.

What each data family can provide:
    sim (planned trajectories) and synthetic Episodes, robot logs (SCAND, SACSoN, RECON, generic bags),
    walking videos: turn and detour only, from the geometry (build-samples tags them, `samples.attach_tags`);
    their crossing/proximity/crowd are never known, so "other" there means "neither turn nor detour".
    CityWalker teleop (`logs/citywalker.py`): the converter parses the six flags of every record but keeps
    only their totals (`extra.category_counts` of the Episode); no per-frame flag reaches a sample's tags.
    Keeping them would take Episode tag spans named by `CITYWALKER_FLAGS` (a span per run of frames with
    the flag set, which `attach_tags` already copies onto every sample whose anchor it contains).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

CATEGORIES = ("turn", "crossing", "detour", "proximity", "crowd", "other")  # Table 1's column order
GEOMETRIC = ("turn", "detour")
TAGGED = ("crossing", "proximity", "crowd")
TURN_DEG = 20.0
DETOUR_DEG = 45.0
MIN_DIST_M = 1.0
# CityWalker's label flag (its pose files' category line, in this order) -> our category/tag name.
CITYWALKER_FLAGS = {
    "crowd": "crowd",
    "person_close_by": "proximity",
    "turn": "turn",
    "action_target_mismatch": "detour",
    "crossing": "crossing",
    "other": "other",
}


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Unsigned angle in degrees between [..., 2] vectors a and b (0..180; nonzero vectors assumed)."""
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    dot = np.sum(a * b, axis=-1)
    return np.degrees(np.abs(np.arctan2(cross, dot)))


def geometric_categories(
    future_xy_m: np.ndarray,
    future_mask: np.ndarray,
    goal_xy_m: np.ndarray,
    turn_deg: float = TURN_DEG,
    detour_deg: float = DETOUR_DEG,
    min_dist_m: float = MIN_DIST_M,
) -> dict[str, np.ndarray]:
    """Turn and detour flags of N samples.

    Args:
        future_xy_m: [N, M, 2] true waypoints in the robot frame at t (metres); M = 5 in our samples.
        future_mask: [N, M] bool, True where the waypoint is present.
        goal_xy_m: [N, 2] the goal in the same frame.
        turn_deg, detour_deg: thresholds (strictly greater than counts).
        min_dist_m: the last waypoint (turn, detour) and the goal (detour) must be at least this far from
            the origin for their direction to count.

    Returns:
        {"turn": bool [N], "detour": bool [N]}; both False where the last waypoint (slot M-1) is masked.
    """
    fut = np.asarray(future_xy_m, dtype=np.float64)
    mask = np.asarray(future_mask, dtype=bool)
    goal = np.asarray(goal_xy_m, dtype=np.float64)
    if (fut.ndim != 3 or fut.shape[1] < 1 or fut.shape[-1] != 2 or mask.shape != fut.shape[:2]
            or goal.shape != (fut.shape[0], 2)):
        raise ValueError(f"shapes {fut.shape}, {mask.shape}, {goal.shape}: expected [N, M>=1, 2], [N, M], [N, 2]")
    last = fut[:, -1, :]
    far = mask[:, -1] & (np.hypot(last[:, 0], last[:, 1]) >= min_dist_m)
    ahead = np.broadcast_to(np.array([1.0, 0.0]), last.shape)
    turn = far & (_angle_deg(ahead, last) > turn_deg)
    goal_far = np.hypot(goal[:, 0], goal[:, 1]) >= min_dist_m
    detour = far & goal_far & (_angle_deg(last, goal) > detour_deg)
    return {"turn": turn, "detour": detour}


def categories_of(
    tags: Sequence[Sequence[str]] | None,
    future_xy_m: np.ndarray,
    future_mask: np.ndarray,
    goal_xy_m: np.ndarray,
) -> list[list[str]]:
    """The categories of N samples, each a list of names in `CATEGORIES` order.

    A sample is in `turn`/`detour` when the geometry says so (`geometric_categories`) or its tags say so
    (a source's own label, e.g. CityWalker's flags); in `crossing`/`proximity`/`crowd` when tagged so; in
    `other` when in none of the five (an `other` tag alone never puts a sample with another category in
    `other`). `tags`: one list per sample (None: no sample has tags).
    """
    geo = geometric_categories(future_xy_m, future_mask, goal_xy_m)
    n = geo["turn"].shape[0]
    if tags is not None and len(tags) != n:
        raise ValueError(f"{len(tags)} tag lists for {n} samples")
    out: list[list[str]] = []
    for i in range(n):
        have = set(tags[i]) if tags is not None else set()
        cats = [c for c in CATEGORIES[:-1] if c in have or (c in geo and bool(geo[c][i]))]
        out.append(cats or ["other"])
    return out
