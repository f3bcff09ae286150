"""OpenCV adapter: JPEG encode/decode. Every cv2 call of the package lives here (simplejpeg's, for the
decoding hot paths and the entry check of frames, are in `io/jpeg.py`)."""

from __future__ import annotations

import cv2
import numpy as np

from ..errors import SocnavError

JPEG_SOI = b"\xff\xd8"
JPEG_EOI = b"\xff\xd9"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class ImageError(SocnavError):
    """An image cannot be encoded or decoded."""

    code = "bad_image"


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    """[H, W, 3] uint8 RGB -> JPEG bytes (deterministic for the same pixels and OpenCV build)."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ImageError(None, None, f"JPEG encoding failed for an image of shape {rgb.shape}")
    return buf.tobytes()


def encode_png(rgb: np.ndarray) -> bytes:
    """[H, W, 3] uint8 RGB -> PNG bytes."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ImageError(None, None, f"PNG encoding failed for an image of shape {rgb.shape}")
    return buf.tobytes()


def encode_png_ids(ids: np.ndarray) -> bytes:
    """[H, W] uint8 ids (class-id maps) -> a lossless single-channel PNG."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(ids, dtype=np.uint8))
    if not ok:
        raise ImageError(None, None, f"PNG encoding failed for an id map of shape {ids.shape}")
    return buf.tobytes()


def decode_png_ids(data: bytes, where: str | None = None) -> np.ndarray:
    """A single-channel PNG (`encode_png_ids`) -> [H, W] uint8; raises `ImageError` naming `where`."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if img is None or img.ndim != 2 or img.dtype != np.uint8:
        what = "not a PNG OpenCV can read" if img is None else f"a {img.dtype} image of shape {img.shape}"
        raise ImageError(where, None, f"{what}, expected a single-channel 8-bit id map")
    return img


def decode_jpeg(data: bytes, where: str | None = None) -> np.ndarray:
    """Image bytes (JPEG, PNG, ... anything OpenCV reads) -> [H, W, 3] uint8 RGB; raises `ImageError`.

    The shard hot path (loader, validator) decodes with `io.jpeg.decode_rgb`; this one also serves the
    tests as an independent reference decoder.
    """
    arr = np.frombuffer(data, dtype=np.uint8)
    img = cv2.imdecode(arr, cv2.IMREAD_COLOR) if arr.size else None
    if img is None:
        raise ImageError(where, None, f"{len(data)} bytes do not decode as an image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def looks_like_jpeg(data: bytes) -> bool:
    """Cheap structural check: SOI marker at the start and EOI marker at the end."""
    # Only the tail is stripped of padding: copying a whole frame to check two bytes costs more than the rest.
    return len(data) > 4 and data[:2] == JPEG_SOI and bytes(data[-64:]).rstrip(b"\x00")[-2:] == JPEG_EOI


def set_threads(n: int) -> None:
    """Limit OpenCV's own thread pool (0 in loader workers, which are already parallel)."""
    cv2.setNumThreads(n)


def resize_geometry(w: int, h: int, width: int, height: int, crop_to_aspect: bool = True) -> tuple[int, int, int, int, int, int]:
    """(x0, y0, crop_w, crop_h, out_w, out_h) of a centre crop to the output aspect and a resize.

    A zero `width` or `height` keeps the source aspect from the other one. Intrinsics follow as
    fx' = fx * out_w / crop_w, cx' = (cx - x0) * out_w / crop_w (and likewise for y).
    """
    if width <= 0:
        width = max(1, round(w * height / h))
    if height <= 0:
        height = max(1, round(h * width / w))
    x0, y0, cw, ch = 0, 0, w, h
    if crop_to_aspect:
        target = width / height
        if w / h > target:
            cw = max(1, round(h * target))
            x0 = (w - cw) // 2
        elif w / h < target:
            ch = max(1, round(w / target))
            y0 = (h - ch) // 2
    return x0, y0, cw, ch, width, height


def resize_rgb(rgb: np.ndarray, width: int, height: int, crop_to_aspect: bool = True) -> np.ndarray:
    """Centre-crop [H, W, 3] to the output aspect (optional) and resize with area interpolation."""
    x0, y0, cw, ch, ow, oh = resize_geometry(rgb.shape[1], rgb.shape[0], width, height, crop_to_aspect)
    return cv2.resize(np.ascontiguousarray(rgb[y0 : y0 + ch, x0 : x0 + cw]), (ow, oh), interpolation=cv2.INTER_AREA)


def resize_rgb_into(rgb: np.ndarray, out: np.ndarray, crop_to_aspect: bool = True) -> tuple[int, int, int, int]:
    """Centre-crop [H, W, 3] to the aspect of `out` [h, w, 3] (optional) and resize into `out`.

    Area interpolation when shrinking (both sides of the crop at least those of `out`: the same
    pixels as `resize_rgb`), linear when enlarging (area would replicate pixels there). `out` must be
    C-contiguous uint8; nothing else is allocated but the resize's own scratch.

    Returns:
        (x0, y0, crop_w, crop_h) of the crop, in source pixels.
    """
    oh, ow = out.shape[:2]
    x0, y0, cw, ch, _, _ = resize_geometry(rgb.shape[1], rgb.shape[0], ow, oh, crop_to_aspect)
    interpolation = cv2.INTER_AREA if ow <= cw and oh <= ch else cv2.INTER_LINEAR
    got = cv2.resize(rgb[y0 : y0 + ch, x0 : x0 + cw], (ow, oh), dst=out, interpolation=interpolation)
    if got is not out:  # OpenCV allocated instead (an `out` it cannot write into): copy, never drop it
        out[...] = got
    return x0, y0, cw, ch
