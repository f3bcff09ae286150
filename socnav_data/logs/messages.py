"""ROS messages -> plain values: planar poses, transforms, images as JPEG bytes, camera intrinsics.

Frames: a pose is (x forward, y left, yaw counter-clockwise) of the robot in its odometry frame;
yaw comes from the quaternion's rotation about z (the frame is gravity-aligned for ground robots).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import UnknownMessageTypeError
from ..io.bags import stamp_ns
from ..io.images import ImageError, decode_jpeg, encode_jpeg, looks_like_jpeg, resize_rgb
from ..io.jpeg import decode_rgb

ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
TF = "tf2_msgs/msg/TFMessage"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
RAW_IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POSE_TYPES = (ODOMETRY, POSE_STAMPED, POSE_COV)  # in order of preference when discovering
IMAGE_TYPES = (COMPRESSED, RAW_IMAGE)
RAW_ENCODINGS = ("rgb8", "bgr8", "mono8", "bgra8", "rgba8")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def yaw_of_quaternion(qx: float, qy: float, qz: float, qw: float) -> float:
    """Rotation about z (rad, counter-clockwise) of a unit quaternion."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def pose_of(msg: Any, msgtype: str) -> tuple[int, float, float, float]:
    """(header stamp ns, x_m, y_m, yaw_rad) of an Odometry, PoseStamped or PoseWithCovarianceStamped."""
    if msgtype == ODOMETRY or msgtype == POSE_COV:
        p = msg.pose.pose
    elif msgtype == POSE_STAMPED:
        p = msg.pose
    else:
        raise UnknownMessageTypeError(None, msgtype, "not a pose message type",
                                      f"pose topics must be one of {', '.join(POSE_TYPES)}")
    q = p.orientation
    return stamp_ns(msg.header), float(p.position.x), float(p.position.y), yaw_of_quaternion(q.x, q.y, q.z, q.w)


@dataclass(frozen=True)
class Transform:
    """One TF edge at one time: parent -> child, translation (m) and quaternion (x, y, z, w)."""

    parent: str
    child: str
    stamp_ns: int
    t: tuple[float, float, float]
    q: tuple[float, float, float, float]


def transforms_of(msg: Any) -> list[Transform]:
    """The transforms of a TFMessage (frame ids without a leading '/', as tf2 spells them)."""
    out = []
    for ts in msg.transforms:
        tr, rot = ts.transform.translation, ts.transform.rotation
        out.append(Transform(ts.header.frame_id.lstrip("/"), ts.child_frame_id.lstrip("/"), stamp_ns(ts.header),
                             (float(tr.x), float(tr.y), float(tr.z)), (float(rot.x), float(rot.y), float(rot.z), float(rot.w))))
    return out


@dataclass(frozen=True)
class ImageSpec:
    """What the converter should make of images: pass-through (0, 0) or resized to width x height."""

    width: int = 0
    height: int = 0
    crop_to_aspect: bool = True  # centre-crop to width:height before resizing (no stretching)
    jpeg_quality: int = 90

    @property
    def passthrough(self) -> bool:
        return self.width == 0 and self.height == 0


def image_stamp_ns(msg: Any) -> int:
    return stamp_ns(msg.header)


def image_jpeg(msg: Any, msgtype: str, spec: ImageSpec, where: str | None = None) -> tuple[bytes | memoryview, bool]:
    """An image message as JPEG bytes (a memoryview when passed through from one) and whether it was re-encoded.

    A CompressedImage holding a JPEG is passed through byte for byte unless `spec` asks for a resize;
    PNG payloads and raw `Image` messages are decoded and encoded as JPEG. The payload's magic bytes
    decide, not the `format` string (drivers write `jpeg`, `jpg`, `rgb8; jpeg compressed bgr8`, ...).
    A JPEG that is decoded (resize) is decoded strictly: damaged data is an `ImageError`, not an image
    that libjpeg "recovered" with grey blocks and that would then be re-encoded as a valid JPEG.
    Raises `ImageError` for an undecodable payload, `UnknownMessageTypeError` for an unsupported encoding.
    """
    if msgtype == COMPRESSED:
        # A memoryview (the wire reader's slice of the raw message) is kept as is: no copy of the frame.
        data = msg.data if isinstance(msg.data, memoryview) else (
            msg.data.tobytes() if isinstance(msg.data, np.ndarray) else bytes(msg.data))
        fmt = str(msg.format).lower()
        if "compresseddepth" in fmt.replace(" ", ""):
            raise UnknownMessageTypeError(where, "format", f"'{msg.format}' is a depth image", "pick a colour image topic")
        if data[:2] == b"\xff\xd8":
            if not looks_like_jpeg(data):
                raise ImageError(where, "data", f"JPEG of {len(data)} bytes is truncated (no end marker)")
            if spec.passthrough:
                return data, False
            rgb = decode_rgb(data, where=where)
        elif data[:8] == PNG_MAGIC:
            rgb = decode_jpeg(data, where)  # OpenCV decodes PNG as well
        else:
            raise ImageError(where, "data", f"format '{msg.format}' but the {len(data)} bytes are neither JPEG nor PNG")
    elif msgtype == RAW_IMAGE:
        rgb = raw_to_rgb(msg, where)
    else:
        raise UnknownMessageTypeError(where, msgtype, "not an image message type",
                                      f"image topics must be one of {', '.join(IMAGE_TYPES)}")
    if not spec.passthrough:
        rgb = resize_rgb(rgb, spec.width, spec.height, spec.crop_to_aspect)
    return encode_jpeg(rgb, spec.jpeg_quality), True


def raw_to_rgb(msg: Any, where: str | None = None) -> np.ndarray:
    """A sensor_msgs/Image in rgb8, bgr8, mono8, bgra8 or rgba8 -> [H, W, 3] uint8 RGB (row padding honoured)."""
    enc = str(msg.encoding).lower()
    channels = {"rgb8": 3, "bgr8": 3, "mono8": 1, "bgra8": 4, "rgba8": 4}.get(enc)
    if channels is None:
        raise UnknownMessageTypeError(where, "encoding", f"image encoding '{msg.encoding}' is not supported",
                                      f"supported: {', '.join(RAW_ENCODINGS)}")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < w * channels or data.size < step * h:
        raise ImageError(where, "data", f"{data.size} bytes cannot hold {h} rows of step {step} for {w}x{h} {enc}")
    img = data[: step * h].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
    if enc == "mono8":
        return np.repeat(img, 3, axis=2)
    if enc in ("bgr8", "bgra8"):
        return np.ascontiguousarray(img[:, :, 2::-1])
    return np.ascontiguousarray(img[:, :, :3])


def intrinsics_of(msg: Any) -> dict[str, Any]:
    """fx, fy, cx, cy, distortion, model and size from a CameraInfo (ROS1 `K`/`D` or ROS2 `k`/`d`)."""
    k = list(getattr(msg, "k", None) if getattr(msg, "k", None) is not None else msg.K)
    d = getattr(msg, "d", None)
    d = list(d if d is not None else getattr(msg, "D", []))
    model = str(getattr(msg, "distortion_model", "") or "")
    return {"fx": float(k[0]), "fy": float(k[4]), "cx": float(k[2]), "cy": float(k[5]),
            "distortion": [float(v) for v in d], "distortion_model": model,
            "width": int(msg.width), "height": int(msg.height)}


__all__ = ["ImageError", "ImageSpec", "Transform", "image_jpeg", "pose_of", "transforms_of", "intrinsics_of"]
