"""OpenCV video adapter: open a video, read its properties, decode frames with their presentation times.

Timestamps are the container's presentation times of each decoded frame (`CAP_PROP_POS_MSEC` after the
read), never renumbered from the frame index: a variable-rate or dropped-frame video keeps its real
clock. Frames can be decoded at a reduced size (`max_width`): the resize happens right after decoding,
which is what the rest of the pipeline costs anyway.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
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


# -- image sequences: a folder of frames instead of a container ----------------------------------------
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def sequence_files(folder: Path) -> list[Path]:
    """The image files directly in `folder` (an image sequence), sorted by their numeric names."""
    files = [p for p in Path(folder).iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    return sorted(files, key=lambda p: (_number(p.stem) if _number(p.stem) is not None else Decimal("Infinity"), p.name))


def _number(stem: str) -> Decimal | None:
    try:
        value = Decimal(stem)
    except InvalidOperation:
        return None
    return value if value.is_finite() and value >= 0 else None


def sequence_times_ns(files: list[Path], fps: float) -> tuple[np.ndarray, str]:
    """Each frame's time (ns) from its file name, and where it came from:
    - "file_name_seconds": names are times in seconds (a decimal point, or a value above 1e6: TUM's
      1341847980.722988.png) - the camera's own clock, kept exactly (decimal parsing, no float rounding);
    - "index_at_fps": names are frame numbers (KITTI's 000000.png): number / `fps` (which must be given).
    Raises `VideoError` for a name that is not a number, repeated times, or numbered frames without `fps`."""
    numbers = [_number(p.stem) for p in files]
    bad = [p.name for p, n in zip(files, numbers, strict=True) if n is None]
    if bad:
        raise VideoError(files[0].parent, bad[0], "image names must be numbers (frame numbers or times in seconds) "
                         f"to order and time the sequence; {len(bad)} are not", "rename the files, e.g. 000000.png ...")
    is_time = any("." in p.stem for p in files) or max(numbers) > 1_000_000
    if is_time:
        t = np.array([int(n * 1_000_000_000) for n in numbers], dtype=np.int64)
        source = "file_name_seconds"
    else:
        if not fps > 0:
            raise VideoError(files[0].parent, "sequence_fps", f"{len(files)} numbered frames ({files[0].name} ...) carry no "
                             "time", "give the rate they were taken at: socnav extract-frames DIR --sequence-fps HZ")
        t = np.array([round(float(n) * 1e9 / fps) for n in numbers], dtype=np.int64)
        source = "index_at_fps"
    if np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0))
        raise VideoError(files[k + 1], None, f"time {t[k + 1]} ns not after {files[k].name}'s {t[k]} ns",
                         "each frame needs its own time")
    return t, source


def probe_sequence(folder: Path, fps: float) -> tuple[VideoInfo, list[Path], np.ndarray, str]:
    """(info as for a video, the files, their times ns, the time source) of an image-sequence folder.
    The size is the first image's; the rate is the median of the file times'."""
    files = sequence_files(folder)
    if len(files) < 2:
        raise VideoError(folder, None, f"{len(files)} image(s): an image sequence needs at least 2",
                         f"a folder of {', '.join(IMAGE_SUFFIXES)} files named by frame number or time")
    t, source = sequence_times_ns(files, fps)
    first = cv2.imread(str(files[0]), cv2.IMREAD_COLOR)
    if first is None:
        raise VideoError(files[0], None, "OpenCV cannot read this image")
    rate = float(1e9 / np.median(np.diff(t)))
    return VideoInfo(first.shape[1], first.shape[0], round(rate, 6), len(files), f"images:{files[0].suffix.lower()[1:]}"), \
        files, t, source


def sequence_frames(files: list[Path], times_ns: np.ndarray, max_width: int = 0) -> Iterator[tuple[int, int, np.ndarray]]:
    """(index, time ns, [H, W, 3] uint8 RGB) of each image of a sequence, as `frames` gives a video's; an
    image that does not decode raises `VideoError` naming it (grey images come out as RGB)."""
    for i, (path, t) in enumerate(zip(files, times_ns, strict=True)):
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise VideoError(path, None, "OpenCV cannot read this image", "replace or remove the damaged frame")
        if max_width and bgr.shape[1] > max_width:
            h = round(bgr.shape[0] * max_width / bgr.shape[1])
            bgr = cv2.resize(bgr, (max_width, h), interpolation=cv2.INTER_AREA)
        yield i, int(t), cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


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
