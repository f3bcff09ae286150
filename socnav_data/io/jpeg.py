"""simplejpeg adapter (libjpeg-turbo): fast, strict JPEG decoding, optionally into a given buffer.

Decoding is the loader's and validator's hot path: simplejpeg decodes the demo's 224x160 frames in
about 80 us against OpenCV's 140 us, writes straight into a caller's array (no copy), and in strict
mode rejects corrupt data that libjpeg would otherwise "recover" with grey blocks. `check_jpeg` is the
entry check of a frame (build-samples, convert-logs).
"""

from __future__ import annotations

import numpy as np
import simplejpeg

from .images import JPEG_SOI, PNG_MAGIC, ImageError, looks_like_jpeg


def decode_rgb(data: bytes, out: np.ndarray | None = None, where: str | None = None) -> np.ndarray:
    """JPEG bytes -> [H, W, 3] uint8 RGB, written into `out` when given (it must have that shape).

    Raises `ImageError` when the bytes do not decode, or decode to another size than `out`.
    """
    try:
        if out is None:
            return simplejpeg.decode_jpeg(data, colorspace="RGB", strict=True)
        img = simplejpeg.decode_jpeg(data, colorspace="RGB", strict=True, buffer=out)
    except ValueError as exc:
        if out is not None and "buffer" in str(exc):
            h, w = header_size(data, where)
            raise ImageError(where, None, f"image is {w}x{h}, expected {out.shape[1]}x{out.shape[0]}") from exc
        raise ImageError(where, None, f"{len(data)} bytes do not decode as JPEG: {exc}") from exc
    # A smaller image fills only part of the buffer: that is a size mismatch too.
    if img.shape != out.shape:
        raise ImageError(where, None, f"image is {img.shape[1]}x{img.shape[0]}, expected {out.shape[1]}x{out.shape[0]}")
    return out


def header_size(data: bytes, where: str | None = None) -> tuple[int, int]:
    """(height, width) from the JPEG header alone."""
    try:
        h, w, _, _ = simplejpeg.decode_jpeg_header(data)
    except ValueError as exc:
        raise ImageError(where, None, f"{len(data)} bytes have no valid JPEG header: {exc}") from exc
    return int(h), int(w)


def check_jpeg(data: bytes | memoryview, decode: bool = True, where: str | None = None) -> tuple[int, int]:
    """(height, width) of a well-formed JPEG; raises `ImageError` saying what is wrong with it.

    Checks, cheapest first: not empty, the start marker (SOI; a PNG or other format is named), the end
    marker (EOI: a truncated frame), the header up to the frame size (SOF). With `decode`, the entropy-
    coded data too, by a strict libjpeg-turbo decode at 1/8 scale in grey: it catches what the header
    cannot (overwritten or cut data with the end marker put back) exactly as a full strict decode does,
    at about a quarter of its cost (37 us against 138 us for 224x160; 2 ms for a noisy 1280x720).
    """
    n = len(data)
    if n == 0:
        raise ImageError(where, None, "empty file (0 bytes)")
    head = bytes(data[:8])
    if head[:2] != JPEG_SOI:
        what = "a PNG" if head == PNG_MAGIC else "not an image this pipeline reads"
        raise ImageError(where, None, f"{n} bytes without a JPEG start marker: {what}", "frames must be JPEG files")
    if not looks_like_jpeg(data):
        raise ImageError(where, None, f"JPEG of {n} bytes is truncated (no end marker)")
    try:
        h, w, _, _ = simplejpeg.decode_jpeg_header(data)
    except ValueError as exc:
        raise ImageError(where, None, f"JPEG header of {n} bytes does not decode: {exc}") from exc
    if decode:
        try:
            simplejpeg.decode_jpeg(data, colorspace="GRAY", fastdct=True, fastupsample=True, min_height=1, min_width=1,
                                   strict=True)
        except ValueError as exc:
            raise ImageError(where, None, f"JPEG data of {n} bytes is corrupt: {exc}") from exc
    return int(h), int(w)
