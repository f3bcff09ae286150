"""Joining the metric trajectories of overlapping SfM chunks into segments.

    segments, events = stitch(pieces, spec)

A piece is one accepted sub-model of one chunk: its registered frames with presentation times and 2-D
metric poses in its own ground-plane frame. Consecutive pieces that share frames are aligned on those
frames (a 2-D rotation and translation; the scale of each is already metric, and the relative scale of a
similarity fit is kept as a check), ignoring the first and last `edge_s` seconds of each (where a model
is least constrained). The join is made at the straightest shared frame (least yaw rate). Pieces that
share too few frames, align worse than `max_rmse_m`, or disagree in scale by more than
`max_relative_scale` start a new segment instead (from the frames after the previous segment's end: a
frame is in one segment only): a gap in the video is never bridged.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..config import NonNegativeFloat, PositiveFloat, PositiveInt
from ..geometry import align_2d, wrap_angle


@dataclass
class Piece:
    names: list[str]
    t_ns: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class StitchSpec:
    edge_s: NonNegativeFloat = 1.0
    min_shared: PositiveInt = 6
    max_rmse_m: PositiveFloat = 0.25
    max_relative_scale: PositiveFloat = 0.10


@dataclass
class Segment:
    names: list[str]
    t_ns: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    pieces: list[dict[str, Any]]
    joins: list[dict[str, Any]]


def _shared(a: Piece, b: Piece, edge_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices into a and b of the frames both hold, away from the ends of either."""
    ia = {n: i for i, n in enumerate(a.names)}
    pairs = [(ia[n], j) for j, n in enumerate(b.names) if n in ia]

    def inner(p: Piece, i: int) -> bool:
        return bool(p.t_ns[0] + edge_ns <= p.t_ns[i] <= p.t_ns[-1] - edge_ns)

    keep = [(i, j) for i, j in pairs if inner(a, i) and inner(b, j)]
    if not keep:
        return np.zeros(0, int), np.zeros(0, int)
    i, j = np.array(keep).T
    return i, j


def stitch(pieces: list[Piece], spec: StitchSpec = StitchSpec()) -> tuple[list[Segment], list[dict[str, Any]]]:
    """Segments (time order) from `pieces`, and one event per consecutive pair: joined or why not."""
    order = sorted(pieces, key=lambda p: (int(p.t_ns[0]), -len(p.names)))
    segments: list[Segment] = []
    events: list[dict[str, Any]] = []
    cur: Segment | None = None
    last: Piece | None = None  # the piece `cur` ends with, in cur's frame
    for p in order:
        if cur is None or last is None:
            cur, last = _start(p), p
            continue
        ev: dict[str, Any] = {"from": last.info.get("label"), "to": p.info.get("label")}
        if p.t_ns[-1] <= cur.t_ns[-1]:
            events.append({**ev, "result": "contained"})  # adds nothing beyond what the segment holds
            continue
        ia, ib = _shared(last, p, int(spec.edge_s * 1e9))
        if p.t_ns[0] > cur.t_ns[-1]:
            why = "gap"
        elif len(ia) < spec.min_shared:
            why = "too_few_shared"
        else:
            src = np.stack([p.x_m[ib], p.y_m[ib]], 1)
            dst = np.stack([last.x_m[ia], last.y_m[ia]], 1)
            R, t, _, rmse = align_2d(src, dst)
            rel = align_2d(src, dst, with_scale=True)[2]
            ev.update(shared=int(len(ia)), rmse_m=round(rmse, 4), relative_scale=round(rel, 4))
            # A scale jump also misaligns: named first, it says which.
            why = "scale_jump" if abs(rel - 1) > spec.max_relative_scale else "misaligned" if rmse > spec.max_rmse_m else ""
        if why:
            events.append({**ev, "result": "split", "reason": why})
            segments.append(cur)
            p = _after(p, int(cur.t_ns[-1]))  # a frame goes to one segment only
            cur, last = _start(p), p
            continue
        theta = float(np.arctan2(R[1, 0], R[0, 0]))
        xy = (R @ np.stack([p.x_m, p.y_m])).T + t
        moved = Piece(p.names, p.t_ns, xy[:, 0], xy[:, 1], np.asarray(wrap_angle(p.yaw_rad + theta)), p.info)
        # Join where the walk is straightest: the shared frame with the least yaw change to its neighbours.
        rate = np.abs(np.gradient(np.unwrap(last.yaw_rad)))[ia]
        k = int(np.argmin(rate))
        t_join = int(last.t_ns[ia[k]])
        cur = _join(cur, moved, t_join, {**ev, "at_ns": t_join, "rotation_rad": round(theta, 5)})
        events.append({**ev, "result": "joined", "at_ns": t_join})
        last = moved
    if cur is not None:
        segments.append(cur)
    return segments, events


def _after(p: Piece, t_ns: int) -> Piece:
    """`p` without its frames at or before `t_ns`."""
    k = p.t_ns > t_ns
    return Piece([n for n, keep in zip(p.names, k, strict=True) if keep], p.t_ns[k], p.x_m[k], p.y_m[k], p.yaw_rad[k], p.info)


def _start(p: Piece) -> Segment:
    return Segment(list(p.names), p.t_ns.copy(), p.x_m.copy(), p.y_m.copy(), p.yaw_rad.copy(), [p.info], [])


def _join(cur: Segment, moved: Piece, t_join: int, join: dict[str, Any]) -> Segment:
    """`cur` up to `t_join`, then `moved` (already in cur's frame) after it."""
    keep, after = cur.t_ns <= t_join, moved.t_ns > t_join

    def cat(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.concatenate([a[keep], b[after]])

    names = cur.names[: int(keep.sum())] + [n for n, a in zip(moved.names, after, strict=True) if a]
    return Segment(names, cat(cur.t_ns, moved.t_ns), cat(cur.x_m, moved.x_m), cat(cur.y_m, moved.y_m),
                   cat(cur.yaw_rad, moved.yaw_rad), cur.pieces + [moved.info], cur.joins + [join])
