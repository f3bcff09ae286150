"""Frames worth annotating, and the annotation task they are handed out as (appendix A.2's pipeline: the
automatic filtering before people draw traversability polygons).

    stats = frame_stats(rgb, spec, depth_m)          cheap image statistics of one frame
    kept, rejected = select(candidates, spec)         filters + spread over recordings and time, seeded
    task = labelme_record(frame) / coco_record(frames) / frames_index(frames)   what tools open

The appendix filters frames "too close to walls, heavily occluded, or dominated by sky/ground" and "low
quality" with a VLM; here with image statistics (and depth where an Episode has it), each rejection
counted by its reason (`REASONS`, in the order they are tested):
  unreadable        the JPEG does not decode;
  textureless       Laplacian variance below `min_sharpness`, or more than `max_low_texture_share` of the
                    frame in flat blocks (a covered lens, a blank wall filling the view);
  uniform_top       the near-uniform rows from the top cover more than `max_sky_share` of the height:
                    dominated by sky, or by a plain wall or building face filling the view;
  uniform_bottom    the same from the bottom, `max_ground_share`: dominated by the ground at the feet;
  near_wall         more than `max_near_share` of the depth map nearer than `near_m` (Episodes with depth/);
  blurred           Laplacian variance below `blur_ratio` x the median of its recording's frames (the
                    scene sets the level: relative, as extract_frames does); measured between the uniform
                    top and bottom runs, so a frame with much sky is not taken for a blurred one;
  too_close         less than `min_gap_s` after the last kept frame of its Episode;
  near_duplicate    mean absolute grey difference to the last kept frame of its Episode below
                    `duplicate_mad` (the camera stood still);
  recording_cap     more than `max_per_recording` left in its recording: the recording's frames, in
                    (Episode, time) order, are cut into that many equal strata and one frame is drawn from
                    each (seeded by `seed` and the recording id), so the kept ones spread over its time.
A near-uniform row has a grey standard deviation below `uniform_row_std` (0..255); the top (bottom) run
is the longest run from that edge in which at least 90 % of the rows are near-uniform.

Frame ids are `{episode_id}_{index:06d}`: path-safe (Episode ids match `[A-Za-z0-9][A-Za-z0-9_.-]*`) and
stable. `index` is the frame's index in its Episode; for frames taken from a samples dataset (the o_t
of each point-goal sample) it is the sample's anchor index (its key's number), and `index_kind` says so.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import NonNegativeFloat, PositiveFloat, PositiveInt, Seed, Share
from ..errors import SocnavError
from ..geometry import NS_PER_S
from ..io.video import gray_thumbnail, sharpness
from ..sim.traversability import NON_TRAVERSABLE_LABELS, TRAVERSABLE_LABELS

REASONS = ("unreadable", "textureless", "uniform_top", "uniform_bottom", "near_wall", "blurred", "too_close",
           "near_duplicate", "recording_cap")
FRAMES_INDEX = "frames.json"
FRAMES_INDEX_VERSION = 1
LABELME_VERSION = "5.5.0"  # LabelMe warns only when the major version differs from its own
ANALYSIS_PX = 320  # statistics on a grey copy at most this wide (as extract_frames measures sharpness)
THUMB_PX = 64  # near-duplicate comparison on a grey copy this wide
RUN_SHARE = 0.9  # a sky/ground run: at least this share of its rows near-uniform


class TaskError(SocnavError):
    """An annotation task folder (select-frames' output) is missing its frames.json or it is malformed."""

    code = "bad_task"


@dataclass(frozen=True)
class SelectSpec:
    """Frame filters and spread (see the module docstring for what each rejects)."""

    frame_stride: PositiveInt = 1  # look at every k-th frame of an Episode (samples: every sample)
    max_per_recording: PositiveInt = 20
    min_gap_s: NonNegativeFloat = 2.0
    min_sharpness: NonNegativeFloat = 2.0
    blur_ratio: Share = 0.35
    uniform_row_std: NonNegativeFloat = 3.0
    max_sky_share: Share = 0.6
    max_ground_share: Share = 0.6
    texture_block_px: PositiveInt = 8
    texture_block_std: NonNegativeFloat = 2.0
    max_low_texture_share: Share = 0.95
    near_m: PositiveFloat = 1.0
    max_near_share: Share = 0.5
    duplicate_mad: NonNegativeFloat = 2.0
    seed: Seed = 0


@dataclass(frozen=True)
class FrameStats:
    """Cheap statistics of one frame (shares are of the image height or area, 0..1)."""

    sharpness: float  # variance of the Laplacian of the grey copy, between the uniform top and bottom runs
    sky_share: float
    ground_share: float
    low_texture_share: float
    near_share: float | None  # share of the depth map nearer than near_m; None without depth
    thumb: np.ndarray  # [h, THUMB_PX] float32 grey, for near-duplicates


@dataclass(frozen=True)
class Candidate:
    """One frame that may be handed out: where it comes from, and its statistics (None: unreadable)."""

    frame_id: str
    episode_id: str
    recording_id: str
    dataset: str
    index: int
    index_kind: str  # "frame" (index in its Episode) | "sample_anchor" (a samples dataset's anchor index)
    stamp_ns: int
    width: int
    height: int
    source: tuple[Any, ...]  # how to read its bytes again: ("episode", dir, i) | ("samples", file, row group, row, key)
    stats: FrameStats | None


def frame_id(episode_id: str, index: int) -> str:
    return f"{episode_id}_{index:06d}"


def frame_stats(rgb: np.ndarray, spec: SelectSpec, depth_m: np.ndarray | None = None) -> FrameStats:
    """Statistics of one [H, W, 3] uint8 RGB frame; `depth_m` [H', W'] metres (non-finite or <= 0: no hit)."""
    gray = gray_thumbnail(rgb, min(ANALYSIS_PX, rgb.shape[1]))
    uniform = gray.std(axis=1) < spec.uniform_row_std
    b = spec.texture_block_px
    hb, wb = gray.shape[0] // b, gray.shape[1] // b
    if hb and wb:
        blocks = gray[: hb * b, : wb * b].reshape(hb, b, wb, b).std(axis=(1, 3))
        low = float((blocks < spec.texture_block_std).mean())
    else:
        low = float(gray.std() < spec.texture_block_std)
    near = None
    if depth_m is not None:
        d = np.asarray(depth_m, dtype=np.float64)
        near = float((np.isfinite(d) & (d > 0) & (d < spec.near_m)).mean()) if d.size else 0.0
    sky, ground = _run_share(uniform), _run_share(uniform[::-1])
    top, bottom = round(sky * gray.shape[0]), gray.shape[0] - round(ground * gray.shape[0])
    band = gray[top:bottom] if bottom - top >= 3 else gray  # sharpness of what is there, not of the sky
    return FrameStats(sharpness(band), sky, ground, low, near, gray_thumbnail(rgb, THUMB_PX))


def _run_share(flags: np.ndarray) -> float:
    """The longest prefix (as a share of all rows) in which at least RUN_SHARE of the rows are flagged."""
    if not flags.size:
        return 0.0
    k = np.arange(1, flags.size + 1)
    ok = np.flatnonzero(np.cumsum(flags) >= RUN_SHARE * k)
    return float(ok[-1] + 1) / flags.size if ok.size else 0.0


def _quality_reason(st: FrameStats | None, spec: SelectSpec, median_sharpness: float) -> str | None:
    if st is None:
        return "unreadable"
    if st.sharpness < spec.min_sharpness or st.low_texture_share > spec.max_low_texture_share:
        return "textureless"
    if st.sky_share > spec.max_sky_share:
        return "uniform_top"
    if st.ground_share > spec.max_ground_share:
        return "uniform_bottom"
    if st.near_share is not None and st.near_share > spec.max_near_share:
        return "near_wall"
    if median_sharpness > 0 and st.sharpness < spec.blur_ratio * median_sharpness:
        return "blurred"
    return None


def select(candidates: Iterable[Candidate], spec: SelectSpec) -> tuple[list[Candidate], dict[str, str]]:
    """The frames to annotate (sorted by frame id) and the reason each other one was rejected.

    Per recording: quality filters (blur against the recording's median sharpness), then per Episode in
    time order spacing (`min_gap_s`) and near-duplicates against the last kept frame, then the cap of
    `max_per_recording` by seeded stratified draws over (Episode, time). Deterministic for the same
    candidates and spec.
    """
    by_rec: dict[str, list[Candidate]] = {}
    for c in candidates:
        by_rec.setdefault(c.recording_id, []).append(c)
    kept: list[Candidate] = []
    rejected: dict[str, str] = {}
    for rec in sorted(by_rec):
        cands = sorted(by_rec[rec], key=lambda c: (c.episode_id, c.stamp_ns, c.index))
        readable = [c.stats.sharpness for c in cands if c.stats is not None]
        median = float(np.median(readable)) if readable else 0.0
        spaced: list[Candidate] = []
        last: dict[str, Candidate] = {}
        for c in cands:
            reason = _quality_reason(c.stats, spec, median)
            prev = last.get(c.episode_id)
            if reason is None and prev is not None:
                assert c.stats is not None and prev.stats is not None
                if (c.stamp_ns - prev.stamp_ns) < spec.min_gap_s * NS_PER_S:
                    reason = "too_close"
                elif c.stats.thumb.shape == prev.stats.thumb.shape and \
                        float(np.abs(c.stats.thumb - prev.stats.thumb).mean()) < spec.duplicate_mad:
                    reason = "near_duplicate"
            if reason is not None:
                rejected[c.frame_id] = reason
                continue
            last[c.episode_id] = c
            spaced.append(c)
        if len(spaced) > spec.max_per_recording:
            rng = np.random.default_rng([spec.seed, int.from_bytes(hashlib.sha256(rec.encode()).digest()[:8], "big")])
            picks = {int(s[rng.integers(len(s))]) for s in np.array_split(np.arange(len(spaced)), spec.max_per_recording)}
            for k, c in enumerate(spaced):
                if k not in picks:
                    rejected[c.frame_id] = "recording_cap"
            spaced = [c for k, c in enumerate(spaced) if k in picks]
        kept += spaced
    return sorted(kept, key=lambda c: c.frame_id), rejected


def rejection_counts(rejected: dict[str, str]) -> dict[str, int]:
    """Rejections by reason, in `REASONS` order (reasons with none left out)."""
    n = Counter(rejected.values())
    return {r: n[r] for r in REASONS if n[r]}


# ---------------------------------------------------------------------------------------------- the task

def categories() -> list[dict[str, Any]]:
    """COCO categories: the schema's labels, traversable ones first (ids 1.., stable: append only)."""
    out = [{"id": i + 1, "name": n, "supercategory": "traversable"} for i, n in enumerate(TRAVERSABLE_LABELS)]
    return out + [{"id": len(out) + i + 1, "name": n, "supercategory": "non_traversable"}
                  for i, n in enumerate(NON_TRAVERSABLE_LABELS)]


def labelme_record(c: Candidate) -> dict[str, Any]:
    """An empty LabelMe 5 file for `labelme/{frame_id}.json`, its image at `../images/{frame_id}.jpg`
    (LabelMe resolves imagePath against the JSON's folder; `labelme images --output labelme` finds it)."""
    return {"version": LABELME_VERSION, "flags": {}, "shapes": [], "imagePath": f"../images/{c.frame_id}.jpg",
            "imageData": None, "imageHeight": c.height, "imageWidth": c.width}


def coco_record(frames: list[Candidate]) -> dict[str, Any]:
    """A COCO file with every frame as an image (ids 1.., `file_name` the bare JPEG name, as CVAT and
    pycocotools expect beside an image folder), no annotations, and the schema's labels as categories."""
    return {
        "info": {"description": "socnav select-frames: social traversability annotation task (appendix A.2)",
                 "version": "1.0"},
        "licenses": [],
        "images": [{"id": k + 1, "file_name": f"{c.frame_id}.jpg", "width": c.width, "height": c.height}
                   for k, c in enumerate(frames)],
        "annotations": [],
        "categories": categories(),
    }


def frames_index(frames: list[Candidate]) -> dict[str, Any]:
    """frames.json: frame id -> where the frame comes from (what import-polygons writes into each row)."""
    return {"version": FRAMES_INDEX_VERSION, "frames": {c.frame_id: {
        "episode_id": c.episode_id, "recording_id": c.recording_id, "dataset": c.dataset, "index": c.index,
        "index_kind": c.index_kind, "stamp_ns": c.stamp_ns, "width": c.width, "height": c.height,
    } for c in frames}}


_INDEX_FIELDS = {"episode_id": str, "recording_id": str, "dataset": str, "index": int, "index_kind": str,
                 "stamp_ns": int, "width": int, "height": int}


def read_frames_index(task_dir: Path) -> dict[str, dict[str, Any]]:
    """frames.json of a task folder: frame id -> record; raises `TaskError` naming every bad field at once."""
    path = Path(task_dir) / FRAMES_INDEX
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise TaskError(path, None, "missing", "--frames must be a folder written by socnav select-frames") from exc
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise TaskError(path, None, f"cannot read it as JSON: {exc}") from exc
    if not isinstance(rec, dict) or rec.get("version") != FRAMES_INDEX_VERSION or not isinstance(rec.get("frames"), dict):
        raise TaskError(path, "version", f"not a frames index of version {FRAMES_INDEX_VERSION}")
    bad = []
    for fid, f in rec["frames"].items():
        if not isinstance(f, dict):
            bad.append(f"{fid}: not an object")
            continue
        bad += [f"{fid}.{k}" for k, t in _INDEX_FIELDS.items()
                if not isinstance(f.get(k), t) or isinstance(f.get(k), bool) or (t is str and not f.get(k))]
        bad += [f"{fid}.{k}" for k, lo in (("index", 0), ("width", 1), ("height", 1)) if isinstance(f.get(k), int) and f[k] < lo]
    if bad:
        raise TaskError(path, ", ".join(bad[:10]), f"{len(bad)} missing or mistyped field(s)"
                        + (" (the first 10 named)" if len(bad) > 10 else ""), "write it again with socnav select-frames")
    return rec["frames"]
