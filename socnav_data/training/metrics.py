"""Open-loop metrics of the CityWalker benchmark (the paper's Table 1), as pure functions: arrays in, numbers out.

The definitions are CityWalker's test step (github.com/ai4ce/CityWalker; read here in the fork
harsh-sutariya/CityWalker, `pl_modules/citywalker_module.py`, branch `urbannav`):
    angle  theta_ik = arccos(cos_sim(pred_ik, true_ik)) in degrees, per sample i and waypoint k, on the
           waypoint vectors from the origin of the robot frame (not on steps between waypoints);
    MAOE   mean over samples of max_k theta_ik, over the samples whose TRUE last waypoint is more than
           1 m from the origin (shorter ones are not scored: their directions are noise);
    AOE(k) mean over the same samples of theta_ik;
    L2 max mean over samples of max_k ||pred_ik - true_ik|| (metres), over all samples;
    arrived accuracy: share of samples whose predicted arrived flag (probability >= 0.5) equals the label.
Each category is scored on its own samples (a sample may be in several); "mean" is the mean of the
category means, "all" the mean over all scored samples.

Where our samples differ from CityWalker's: a sample near an episode end has masked (padded) waypoints,
which CityWalker never has. A masked waypoint is no target, so only samples with all their waypoints
present are scored for MAOE, AOE and L2 max; arrived accuracy counts every sample.

Nothing here imports torch: pass `tensor.numpy()` (float32 is fine; everything is computed in float64).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..categories import CATEGORIES, categories_of

MIN_LAST_M = 1.0  # CityWalker: `gt_wp_last_norm > 1`
EPS = 1e-8  # torch.nn.functional.cosine_similarity's default eps
FALLBACK_SPEED_MPS = 1.0  # baselines' speed where the history shows none (a typical walking speed)
NS_PER_S = 1e9


def _f64(a: Any) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)


def angle_errors_deg(pred_xy: np.ndarray, true_xy: np.ndarray) -> np.ndarray:
    """Per waypoint, the angle in degrees (0..180) between predicted and true waypoint vectors.

    Args:
        pred_xy, true_xy: [N, 5, 2] (any [..., 2]) waypoints in the robot frame at t, metres.

    Returns:
        [N, 5] degrees. As CityWalker's `F.cosine_similarity` (eps 1e-8) computes it: cos = p.t /
        (max(|p|, eps) max(|t|, eps)), so a zero vector on either side (a prediction of standing still, or
        a true waypoint at the origin) gives cos 0, that is 90 degrees. The cosine is clipped to [-1, 1]
        before arccos (rounding can push it past 1, where CityWalker's torch.acos gives NaN).
    """
    p, t = _f64(pred_xy), _f64(true_xy)
    if p.shape != t.shape or p.shape[-1:] != (2,):
        raise ValueError(f"pred {p.shape} and true {t.shape}: expected equal shapes [..., 2]")
    norms = np.maximum(np.linalg.norm(p, axis=-1), EPS) * np.maximum(np.linalg.norm(t, axis=-1), EPS)
    cos = np.sum(p * t, axis=-1) / norms
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def scored_mask(true_xy: np.ndarray, future_mask: np.ndarray | None = None, min_last_m: float = MIN_LAST_M) -> np.ndarray:
    """[N] bool: samples MAOE scores, those with all waypoints present (`future_mask` [N, 5]; None: all
    present) whose true last waypoint is more than `min_last_m` from the origin."""
    t = _f64(true_xy)
    ok = np.linalg.norm(t[:, -1, :], axis=-1) > min_last_m
    if future_mask is not None:
        ok &= np.asarray(future_mask, dtype=bool).all(axis=1)
    return ok


def sample_maoe_deg(pred_xy: np.ndarray, true_xy: np.ndarray) -> np.ndarray:
    """[N] each sample's worst angle over its waypoints, degrees (whether scored or not)."""
    return angle_errors_deg(pred_xy, true_xy).max(axis=-1)


def maoe_deg(
    pred_xy: np.ndarray, true_xy: np.ndarray, future_mask: np.ndarray | None = None, min_last_m: float = MIN_LAST_M
) -> float | None:
    """MAOE in degrees: the mean over scored samples (`scored_mask`) of each one's max angle over its
    waypoints; None when no sample is scored."""
    ok = scored_mask(true_xy, future_mask, min_last_m)
    return float(sample_maoe_deg(pred_xy, true_xy)[ok].mean()) if ok.any() else None


def _mean(values: np.ndarray) -> float | None:
    return float(values.mean()) if values.size else None


def _arrived_flags(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a).reshape(-1)
    return a if a.dtype == bool else a.astype(np.float64) >= 0.5


def evaluate_predictions(
    pred_xy: np.ndarray,
    true_xy: np.ndarray,
    future_mask: np.ndarray,
    goal_xy: np.ndarray,
    tags: Sequence[Sequence[str]] | None,
    arrived_pred: np.ndarray | None = None,
    arrived_true: np.ndarray | None = None,
) -> dict[str, Any]:
    """The benchmark's numbers for N predictions.

    Args:
        pred_xy: [N, 5, 2] predicted waypoints; true_xy: [N, 5, 2] the samples' `future_xy_m`;
        future_mask: [N, 5]; goal_xy: [N, 2] (`goal_xy_m`); tags: the samples' tag lists (None: none);
            categories from `categories.categories_of` (turn/detour from the geometry or tags,
            crossing/proximity/crowd from tags, other: none of them).
        arrived_pred: [N] bool, or probabilities (>= 0.5 is "arrived"; pass sigmoid(logits), not logits);
        arrived_true: [N] the samples' `goal_arrived`. Either None: `arrived_accuracy` is None.

    Returns:
        {"maoe_deg": {"all", "mean", "turn", "crossing", "detour", "proximity", "crowd", "other"},
         "aoe_deg_per_step": [5], "l2_max_m", "arrived_accuracy", "samples", "samples_by_category"}:
        "all" over all MAOE-scored samples (`scored_mask`), each category over its scored samples (None
        when it has none), "mean" the mean of the category values that are not None (None if all are);
        AOE per step over the scored samples; L2 max over samples with all waypoints present (the 1 m
        rule does not apply, as in CityWalker); arrived accuracy over all N; "samples" and
        "samples_by_category" count MAOE-scored samples.
    """
    pred, true = _f64(pred_xy), _f64(true_xy)
    mask = np.asarray(future_mask, dtype=bool)
    n = true.shape[0]
    if pred.shape != true.shape or true.ndim != 3 or mask.shape != true.shape[:2]:
        raise ValueError(f"pred {pred.shape}, true {true.shape}, mask {mask.shape}: expected [N, M, 2], [N, M, 2], [N, M]")
    cats = categories_of(tags, true, mask, goal_xy)
    scored = scored_mask(true, mask)
    angles = angle_errors_deg(pred, true)
    worst = angles.max(axis=1)
    members = {c: np.array([c in cs for cs in cats], dtype=bool).reshape(n) for c in CATEGORIES}
    by_cat = {c: _mean(worst[scored & members[c]]) for c in CATEGORIES}
    present = [v for v in by_cat.values() if v is not None]
    complete = mask.all(axis=1)
    l2 = np.linalg.norm(pred - true, axis=-1).max(axis=1)
    accuracy = None
    if arrived_pred is not None and arrived_true is not None:
        guess, truth = _arrived_flags(arrived_pred), _arrived_flags(arrived_true)
        if guess.shape != (n,) or truth.shape != (n,):
            raise ValueError(f"arrived_pred {guess.shape} and arrived_true {truth.shape}: expected [{n}]")
        accuracy = float((guess == truth).mean()) if n else None
    return {
        "maoe_deg": {"all": _mean(worst[scored]), "mean": float(np.mean(present)) if present else None, **by_cat},
        "aoe_deg_per_step": [_mean(angles[scored, k]) for k in range(true.shape[1])],
        "l2_max_m": _mean(l2[complete]),
        "arrived_accuracy": accuracy,
        "samples": int(scored.sum()),
        "samples_by_category": {c: int((scored & members[c]).sum()) for c in CATEGORIES},
    }


def _history_arrays(history_mask: np.ndarray, history_stamp_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mask = np.asarray(history_mask, dtype=bool)
    stamps = np.asarray(history_stamp_ns, dtype=np.int64)
    if mask.shape != stamps.shape or mask.ndim != 2:
        raise ValueError(f"history_mask {mask.shape} and history_stamp_ns {stamps.shape}: expected equal [N, n+1]")
    return mask, stamps


def constant_velocity(
    history_xy: np.ndarray,
    history_mask: np.ndarray,
    history_stamp_ns: np.ndarray,
    future_stamp_ns: np.ndarray,
    fallback_speed_mps: float = FALLBACK_SPEED_MPS,
) -> np.ndarray:
    """Constant-velocity waypoints: the velocity between the last two present history slots, extrapolated
    from the last present slot (o_t, at the origin) to each waypoint's time.

    Args:
        history_xy: [N, 6, 2] positions P_{t-5..t} in the robot frame (metres); history_mask: [N, 6];
        history_stamp_ns, future_stamp_ns: [N, 6] and [N, 5] times (int ns).
        fallback_speed_mps: a sample with fewer than two present history slots (or no time between them)
            has no velocity: it walks straight ahead (+x, the heading at t) at this speed. A robot that
            stood still in its history predicts standing still (all waypoints at the origin: 90 degrees
            each under the benchmark's angle).

    Returns:
        [N, 5, 2] predicted waypoints, metres.
    """
    xy = _f64(history_xy)
    mask, stamps = _history_arrays(history_mask, history_stamp_ns)
    fut_ns = np.asarray(future_stamp_ns, dtype=np.int64)
    out = np.zeros(fut_ns.shape + (2,))
    for i in range(xy.shape[0]):
        idx = np.flatnonzero(mask[i])
        last = idx[-1] if idx.size else xy.shape[1] - 1
        dt_f = (fut_ns[i] - stamps[i, last]) / NS_PER_S
        base = xy[i, last] if idx.size else np.zeros(2)
        dt_h = (stamps[i, idx[-1]] - stamps[i, idx[-2]]) / NS_PER_S if idx.size >= 2 else 0.0
        vel = (xy[i, idx[-1]] - xy[i, idx[-2]]) / dt_h if dt_h > 0 else np.array([fallback_speed_mps, 0.0])
        out[i] = base + dt_f[:, None] * vel
    return out


def mean_speed_mps(history_xy: np.ndarray, history_mask: np.ndarray, history_stamp_ns: np.ndarray) -> np.ndarray:
    """[N] path length along the present history slots (in order, skipping masked ones) over the time
    from the first to the last present slot; NaN where fewer than two slots are present or no time passes."""
    xy = _f64(history_xy)
    mask, stamps = _history_arrays(history_mask, history_stamp_ns)
    out = np.full(xy.shape[0], np.nan)
    for i in range(xy.shape[0]):
        idx = np.flatnonzero(mask[i])
        if idx.size < 2:
            continue
        dt = (stamps[i, idx[-1]] - stamps[i, idx[0]]) / NS_PER_S
        if dt > 0:
            out[i] = np.linalg.norm(np.diff(xy[i, idx], axis=0), axis=-1).sum() / dt
    return out


def straight_to_goal(
    goal_xy: np.ndarray,
    history_xy: np.ndarray,
    history_mask: np.ndarray,
    history_stamp_ns: np.ndarray,
    future_stamp_ns: np.ndarray,
    fallback_speed_mps: float = FALLBACK_SPEED_MPS,
) -> np.ndarray:
    """Waypoints on the straight line from the origin to the goal, at the history's mean speed
    (`mean_speed_mps`; `fallback_speed_mps` where it has none), never past the goal.

    Waypoint k lies at distance min(speed * (t_k - t), |g|) along g, t being o_t's time (the last history
    slot, always present in our samples). A goal at the origin predicts the origin for every waypoint.

    Returns:
        [N, 5, 2] predicted waypoints, metres.
    """
    goal = _f64(goal_xy)
    _, stamps = _history_arrays(history_mask, history_stamp_ns)
    speed = mean_speed_mps(history_xy, history_mask, history_stamp_ns)
    speed = np.where(np.isfinite(speed), speed, fallback_speed_mps)
    dt = (np.asarray(future_stamp_ns, dtype=np.int64) - stamps[:, -1:]) / NS_PER_S  # [N, 5]
    dist = np.linalg.norm(goal, axis=-1)
    along = np.minimum(speed[:, None] * np.maximum(dt, 0.0), dist[:, None])
    unit = goal / np.where(dist > 0, dist, 1.0)[:, None]
    return along[..., None] * unit[:, None, :]


_COLUMNS = ("mean", "turn", "crossing", "detour", "proximity", "crowd", "other", "all")
_DASH = "–"


def _fmt(v: float | None, spec: str, suffix: str = "") -> str:
    return _DASH if v is None else f"{v:{spec}}{suffix}"


def markdown_table(results: Mapping[str, Mapping[str, Any]]) -> str:
    """Two Markdown tables of `evaluate_predictions` results, one row per method (in the given order):
    MAOE in degrees by category as in the paper's Table 1 (Mean, Turn, Crossing, Detour, Proximity,
    Crowd, Other, All; 1 decimal, "–" where None), its first row the scored samples per category, then
    per-step AOE, L2 max (metres, 2 decimals) and arrived accuracy (percent)."""
    head = "| Method | " + " | ".join(c.capitalize() for c in _COLUMNS) + " |"
    lines = [head, "|---|" + "---:|" * len(_COLUMNS)]
    if results:  # like the paper's row of shares: how many samples each column scores (the first method's)
        first = next(iter(results.values()))
        counts = first["samples_by_category"]
        lines.append("| *samples* | | " + " | ".join(str(counts[c]) for c in _COLUMNS[1:-1]) + f" | {first['samples']} |")
    for name, res in results.items():
        m = res["maoe_deg"]
        lines.append(f"| {name} | " + " | ".join(_fmt(m[c], ".1f") for c in _COLUMNS) + " |")
    steps = max((len(r["aoe_deg_per_step"]) for r in results.values()), default=5)
    lines += ["", "| Method | " + " | ".join(f"AOE@{k + 1}" for k in range(steps)) + " | L2 max (m) | Arrived acc. |",
              "|---|" + "---:|" * (steps + 2)]
    for name, res in results.items():
        aoe = list(res["aoe_deg_per_step"]) + [None] * (steps - len(res["aoe_deg_per_step"]))
        acc = res["arrived_accuracy"]
        lines.append(f"| {name} | " + " | ".join(_fmt(v, ".1f") for v in aoe)
                     + f" | {_fmt(res['l2_max_m'], '.2f')} | {_fmt(None if acc is None else 100 * acc, '.1f', '%')} |")
    return "\n".join(lines) + "\n"
