"""Frame selection for SfM: sample a decoded video by presentation time, drop textureless, blurred and
near-duplicate frames and split at scene cuts, then cut each segment into overlapping chunks of bounded
length whose overlaps fall on straight stretches of the walk.

Every sampled frame gets a decision with its reason; nothing is dropped silently. Near-duplicates (the
camera stands still) are dropped from SfM but listed with their times, so a later stage can keep the stop
in the trajectory.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated

import numpy as np
from annotated_types import Interval

from ..config import NonNegativeFloat, NonNegativeInt, PositiveFloat, PositiveInt
from ..errors import ConfigError
from ..geometry import NS_PER_S
from ..io.video import (
    aligned_difference,
    colour_histogram,
    colour_thumbnail,
    gray_thumbnail,
    histogram_similarity,
    image_shift_px,
    sharpness,
)
from ..timing import RateSampler

THUMB_PX = 64
SHIFT_PX = 160  # width of the grey copy the turn proxy is measured on
CUT_PX = 160  # width of the copy scene cuts are detected on, at every decoded frame


@dataclass(frozen=True)
class FrameSpec:
    """extract_frames parameters."""

    fps: PositiveFloat = 3.0  # frames sampled per second of video (the nearest frame to each tick)
    max_width: NonNegativeInt = 640  # decode at most this wide (SIFT at <= 640 px is as accurate and far cheaper)
    # Image sequences named by frame number (KITTI's 000000.png) carry no time: the rate they were taken at.
    # (Sequences named by time, as TUM's 1341847980.722988.png, keep their own clock and ignore it.)
    sequence_fps: NonNegativeFloat = 0.0
    min_sharpness: NonNegativeFloat = 1.0  # textureless (a covered lens, a blank wall): Laplacian variance below this
    blur_ratio: NonNegativeFloat = 0.35  # blurred: sharpness below this share of the median of recent frames
    blur_window: PositiveInt = 5  # ~1.7 s at 3 fps: long enough to see a sudden blur, short enough to follow the scene
    duplicate_mad: NonNegativeFloat = 1.5  # near-duplicate: mean abs grey difference to the last kept frame below this
    cut_similarity: float = 0.5  # scene cut: colour-histogram correlation with the previous frame below this ...
    cut_difference: NonNegativeFloat = 30.0  # ... and mean grey difference after the best shift above this (a turn: ~11)
    chunk_s: PositiveFloat = 60.0  # SfM chunk length ...
    overlap_s: NonNegativeFloat = 9.0  # ... and overlap between consecutive chunks
    boundary_search_s: NonNegativeFloat = 5.0  # a chunk start may move this far to put the overlap on a straight stretch
    jpeg_quality: Annotated[int, Interval(ge=1, le=100)] = 95

    def __post_init__(self) -> None:
        if not 0 < self.fps <= 120:
            raise ConfigError(None, "fps", f"{self.fps}: need 0 < fps <= 120")
        if not 0 <= self.overlap_s < self.chunk_s:
            raise ConfigError(None, "chunk_s/overlap_s", "need 0 <= overlap_s < chunk_s")
        if not 0 <= self.boundary_search_s < self.chunk_s - self.overlap_s:
            raise ConfigError(None, "boundary_search_s", "need 0 <= boundary_search_s < chunk_s - overlap_s")
        if self.max_width < 0 or not 1 <= self.jpeg_quality <= 100 or self.blur_window < 1:
            raise ConfigError(None, "max_width/jpeg_quality/blur_window", "need max_width >= 0, 1 <= jpeg_quality <= 100")


@dataclass(frozen=True)
class Decision:
    """What happened to one sampled frame."""

    index: int  # decode index in the video
    pts_ns: int  # its presentation time
    keep: bool
    reason: str  # "" when kept; textureless | blurred | near_duplicate
    segment: int  # scene segment (a cut starts a new one)
    rgb: np.ndarray | None  # the frame, when kept
    sharpness: float
    scene_cut: bool = False
    shift_px: float = 0.0  # horizontal image shift from the previous kept frame, full-size pixels (turn proxy)


def _shots(decoded: Iterator[tuple[int, int, np.ndarray]], spec: FrameSpec) -> Iterator[tuple[int, int, np.ndarray, int]]:
    """(index, pts_ns, rgb, shot) per decoded frame: the shot number grows at each scene cut, detected
    between consecutive *decoded* frames (at the sampled rate a fast turn would look like a cut). A cut
    needs both a colour-histogram drop and a large grey difference after the best shift (a turn bringing
    a differently coloured wall into view shifts the image; a cut does not). Blank frames are not compared."""
    last_hist: np.ndarray | None = None
    last_gray: np.ndarray | None = None
    shot = 0
    for index, pts, rgb in decoded:
        small = colour_thumbnail(rgb, CUT_PX)
        if float(small.std()) > 1.0:
            hist = colour_histogram(small)
            gray = gray_thumbnail(small, CUT_PX)
            if (last_hist is not None and last_gray is not None and histogram_similarity(hist, last_hist) < spec.cut_similarity
                    and aligned_difference(last_gray, gray) > spec.cut_difference):
                shot += 1
            last_hist, last_gray = hist, gray
        yield index, pts, rgb, shot


def select(decoded: Iterator[tuple[int, int, np.ndarray]], spec: FrameSpec) -> Iterator[Decision]:
    """Decisions for the frames sampled at `spec.fps` from (index, pts_ns, rgb) frames."""
    sampler = RateSampler(spec.fps)
    recent: deque[float] = deque(maxlen=spec.blur_window)
    last_kept: np.ndarray | None = None
    last_small: np.ndarray | None = None
    last_shot = 0
    segment = 0
    for index, pts, rgb, shot in _shots(decoded, spec):
        for pts_ns, (i, frame, frame_shot) in sampler.offer(pts, (index, rgb, shot)):
            gray = gray_thumbnail(frame, 320)
            sharp = sharpness(gray)
            cut = frame_shot != last_shot
            last_shot = frame_shot
            if cut:  # a new shot: compare nothing with the old one
                segment += 1
                recent.clear()
                last_kept = None
                last_small = None
            if sharp < spec.min_sharpness:  # nothing SfM could match; not a stop
                yield Decision(i, pts_ns, False, "textureless", segment, None, sharp, cut)
                continue
            median = float(np.median(recent)) if len(recent) >= 3 else 0.0
            recent.append(sharp)
            if median > 0 and sharp < spec.blur_ratio * median:
                yield Decision(i, pts_ns, False, "blurred", segment, None, sharp, cut)
                continue
            thumb = gray_thumbnail(frame, THUMB_PX)
            if last_kept is not None and float(np.abs(thumb - last_kept).mean()) < spec.duplicate_mad:
                yield Decision(i, pts_ns, False, "near_duplicate", segment, None, sharp, cut)
                continue
            last_kept = thumb
            small = gray_thumbnail(frame, SHIFT_PX)
            shift = 0.0 if last_small is None else image_shift_px(last_small, small) * frame.shape[1] / SHIFT_PX
            last_small = small
            yield Decision(i, pts_ns, True, "", segment, frame, sharp, cut, shift)


def chunks(pts_ns: np.ndarray, segments: np.ndarray, spec: FrameSpec,
           shift_px: np.ndarray | None = None) -> list[dict[str, object]]:
    """Chunks of kept frames: per segment, windows of `chunk_s` every `chunk_s - overlap_s` seconds.

    Each chunk after the first starts within `boundary_search_s` of its nominal start, where the overlap
    with the previous chunk turns least (the sum of |`shift_px`| of its frames, the image-shift turn proxy;
    SfM chunks are later joined on their shared frames, best done where the walk is straight). Returns
    [{chunk, segment, start_ns, end_ns, frames: [kept-frame numbers]}]; the last window of a segment is
    extended to its end rather than left as a short stub.
    """
    out: list[dict[str, object]] = []
    turn = np.zeros(len(pts_ns)) if shift_px is None else np.abs(np.asarray(shift_px, dtype=float))
    stride = int((spec.chunk_s - spec.overlap_s) * NS_PER_S)
    length = int(spec.chunk_s * NS_PER_S)
    overlap = int(spec.overlap_s * NS_PER_S)
    search = int(spec.boundary_search_s * NS_PER_S)
    for seg in np.unique(segments):
        idx = np.flatnonzero(segments == seg)
        t = pts_ns[idx]
        t0, t1 = int(t[0]), int(t[-1])
        start = t0
        while True:
            nominal = start + stride
            last = start + length >= t1 or (t1 - nominal) < length / 2  # the rest is short: take it in this one
            if last:
                nxt, end = None, t1
            else:
                nxt = _straightest_start(t, turn[idx], nominal, search, overlap)
                end = nxt + overlap
            sel = idx[(t >= start) & (t <= end)]
            out.append({"chunk": len(out), "segment": int(seg), "start_ns": int(start), "end_ns": int(end),
                        "frames": sel.tolist()})
            if nxt is None:
                break
            start = nxt
    return out


def _straightest_start(t: np.ndarray, turn: np.ndarray, nominal: int, search: int, overlap: int) -> int:
    """The start in [nominal - search, nominal + search] (at a kept frame, or `nominal`) whose overlap
    window [start, start + overlap] turns least; ties go to the one nearest `nominal`."""
    cands = t[(t >= nominal - search) & (t <= nominal + search)]
    if search == 0 or cands.size == 0:
        return int(nominal)
    csum = np.concatenate([[0.0], np.cumsum(turn)])
    lo = np.searchsorted(t, cands, "left")
    hi = np.searchsorted(t, cands + overlap, "right")
    cost = csum[hi] - csum[lo]
    best = np.lexsort((np.abs(cands - nominal), np.round(cost, 6)))[0]
    return int(cands[best])
