"""OpenCV video adapter: open a video, read its properties, decode frames with their presentation times.

Timestamps are the container's presentation times of each decoded frame (`CAP_PROP_POS_MSEC` after the
read), never renumbered from the frame index: a variable-rate or dropped-frame video keeps its real
clock. Frames can be decoded at a reduced size (`max_width`): the resize happens right after decoding,
which is what the rest of the pipeline costs anyway.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import VideoError

NS_PER_MS = 1_000_000


@dataclass(frozen=True)
class VideoInfo:
    """What the container says about a video."""

    width: int
    height: int
    fps: float
    declared_frames: int  # the container's frame count (may be absent: -1, or wrong for damaged files)
    codec: str  # fourcc, e.g. 'mp4v', 'MJPG', 'VP90', 'avc1'

    @property
    def declared_duration_s(self) -> float:
        return self.declared_frames / self.fps if self.fps > 0 and self.declared_frames > 0 else float("nan")


def _capture(path: Path) -> cv2.VideoCapture:
    path = Path(path)
    if not path.is_file():
        raise VideoError(path, None, "file missing")
    if path.stat().st_size == 0:
        raise VideoError(path, None, "file is empty (0 bytes)")
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        raise VideoError(path, None, "OpenCV cannot open it as a video", "is it a video file OpenCV/FFmpeg can read?")
    return cap


def probe(path: Path) -> VideoInfo:
    """The container's size, frame rate, frame count and codec; raises `VideoError` if unreadable."""
    cap = _capture(path)
    try:
        fourcc = int(cap.get(cv2.CAP_PROP_FOURCC))
        codec = "".join(chr((fourcc >> (8 * k)) & 0xFF) for k in range(4)).strip("\x00") or "unknown"
        info = VideoInfo(int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
                         float(cap.get(cv2.CAP_PROP_FPS)), int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), codec)
    finally:
        cap.release()
    if info.width <= 0 or info.height <= 0:
        raise VideoError(path, "size", f"{info.width}x{info.height}: no video stream")
    return info


def frames(path: Path, max_width: int = 0) -> Iterator[tuple[int, int, np.ndarray]]:
    """(decode index, presentation time ns, [H, W, 3] uint8 RGB) for every frame, streamed.

    `max_width` > 0 shrinks wider frames to that width (area interpolation, aspect kept).
    """
    cap = _capture(path)
    try:
        i = 0
        while True:
            ok, bgr = cap.read()
            if not ok:
                return
            pts_ns = round(cap.get(cv2.CAP_PROP_POS_MSEC) * NS_PER_MS)
            if max_width and bgr.shape[1] > max_width:
                h = round(bgr.shape[0] * max_width / bgr.shape[1])
                bgr = cv2.resize(bgr, (max_width, h), interpolation=cv2.INTER_AREA)
            yield i, pts_ns, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            i += 1
    finally:
        cap.release()


def write_video(path: Path, frames_rgb: Iterator[np.ndarray], fps: float, fourcc: str = "mp4v") -> Path:
    """Encode RGB frames with OpenCV (fixtures, the demo, benchmarks); raises `VideoError` if it cannot."""
    path = Path(path)
    writer = None
    try:
        for rgb in frames_rgb:
            if writer is None:
                h, w = rgb.shape[:2]
                writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
                if not writer.isOpened():
                    raise VideoError(path, "fourcc", f"OpenCV cannot encode '{fourcc}' here")
            writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    finally:
        if writer is not None:
            writer.release()
    return path


def colour_thumbnail(rgb: np.ndarray, width: int) -> np.ndarray:
    """A small colour copy `width` pixels wide (uint8)."""
    h = max(1, round(rgb.shape[0] * width / rgb.shape[1]))
    return cv2.resize(rgb, (width, h), interpolation=cv2.INTER_AREA)


def gray_thumbnail(rgb: np.ndarray, width: int) -> np.ndarray:
    """A small grey copy for cheap frame comparisons (float32)."""
    h = max(1, round(rgb.shape[0] * width / rgb.shape[1]))
    return cv2.resize(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), (width, h), interpolation=cv2.INTER_AREA).astype(np.float32)


def sharpness(gray: np.ndarray) -> float:
    """Variance of the Laplacian: low for blurred frames."""
    return float(cv2.Laplacian(gray, cv2.CV_32F).var())


def _phase_shift(prev: np.ndarray, cur: np.ndarray) -> tuple[float, float]:
    window = cv2.createHanningWindow(prev.shape[::-1], cv2.CV_32F)
    (dx, dy), _response = cv2.phaseCorrelate(prev, cur, window)
    return float(dx), float(dy)


def image_shift_px(prev: np.ndarray, cur: np.ndarray) -> float:
    """Horizontal image shift from `prev` to `cur` (grey float32, same size) by phase correlation, in their
    pixels: about focal x yaw change while the camera turns, near 0 while it walks straight ahead."""
    return _phase_shift(prev, cur)[0]


def aligned_difference(prev: np.ndarray, cur: np.ndarray) -> float:
    """Mean absolute grey difference of `cur` shifted onto `prev` (phase correlation), over their overlap:
    small for a pan or a turn of the same scene, large for another scene."""
    dx, dy = _phase_shift(prev, cur)
    moved = cv2.warpAffine(cur, np.float32([[1, 0, -dx], [0, 1, -dy]]), prev.shape[::-1])
    x0, y0 = int(abs(dx)) + 1, int(abs(dy)) + 1
    if 2 * x0 >= prev.shape[1] or 2 * y0 >= prev.shape[0]:
        return float(np.abs(prev - cur).mean())
    return float(np.abs(prev[y0:-y0, x0:-x0] - moved[y0:-y0, x0:-x0]).mean())


def colour_histogram(rgb: np.ndarray) -> np.ndarray:
    """A normalised 2-D hue/saturation histogram, for scene-cut detection."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    hist = cv2.calcHist([hsv], [0, 1], None, [30, 32], [0, 180, 0, 256])
    return cv2.normalize(hist, hist).flatten()


def histogram_similarity(a: np.ndarray, b: np.ndarray) -> float:
    """Correlation of two histograms: 1 identical, near 0 or below for unrelated shots."""
    return float(cv2.compareHist(a, b, cv2.HISTCMP_CORREL))
