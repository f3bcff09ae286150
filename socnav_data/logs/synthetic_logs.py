"""Real bags written at run time (rosbags writers) for the demo, the tests and the benchmarks.

`write_bag(path, BagSpec(...))` writes a SCAND-, SACSoN- or generic-layout bag (ROS1 `.bag`, ROS2 sqlite3
or ROS2 MCAP folder): odometry from the synthetic walk (`socnav_data.synthetic.walk`) and camera frames
rendered along it, with options for the faults converters meet in the wild (raw images, PNG payloads,
zero header stamps, a reversing stretch, a hole in the odometry, a pose jump, a corrupt frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..episode import Camera
from ..geometry import NS_PER_S
from ..io.bags import BagWriter
from ..io.images import encode_jpeg, encode_png
from ..synthetic import WalkSpec, _pillars, render, walk
from .messages import COMPRESSED, ODOMETRY, RAW_IMAGE

LAYOUTS = {
    "scand_spot": ("/odom", "/image_raw/compressed"),
    "scand_jackal": ("/jackal_velocity_controller/odom", "/camera/rgb/image_raw/compressed"),
    "sacson": ("/odometry", "/fisheye_image/compressed"),
    "generic": ("/robot/odom", "/robot/camera/image_raw"),
}


@dataclass(frozen=True)
class BagSpec:
    """What to write (defaults: a SCAND Spot ROS1 bag, 50 Hz odometry, 10 Hz JPEG frames)."""

    kind: str = "ros1"  # ros1 | ros2 | mcap
    layout: str = "scand_spot"
    walk: WalkSpec = field(default_factory=lambda: WalkSpec(duration_s=30.0, pose_rate_hz=50.0, frame_rate_hz=10.0,
                                                           stop_at_s=8.0, turn_at_s=16.0))
    seed: int = 0
    image: str = "jpeg"  # jpeg | png (CompressedImage) | rgb8 | bgr8 | mono8 | bgra8 | rgba8 (raw Image)
    jpeg_format: str = "jpeg"  # the CompressedImage.format string written
    camera_info: bool = True
    zero_image_stamps: bool = False  # a driver that never fills header.stamp
    zero_stamp_images: int = 0  # only the first N frames unstamped (a simulator before its first /clock)
    header_offset_s: float = 0.0  # header clock = record clock + offset (negative: a sim clock near zero)
    reverse_at_s: float | None = None  # back up for `reverse_for_s` from here
    reverse_for_s: float = 3.0
    odom_hole: tuple[float, float] | None = None  # (start_s, end_s) with no odometry
    jump_at_s: float | None = None  # odometry jumps 5 m sideways from here on
    corrupt_frame: int | None = None  # index of a frame whose JPEG is damaged as `corrupt_kind` says
    corrupt_kind: str = "truncate"  # see `damage_jpeg`
    frame_pool: int = 0  # > 0: render only this many distinct frames and cycle them (fast, large bags)
    extra_image_topic: str | None = None  # a second camera (makes discovery ambiguous)
    lidar_points: int = 0  # > 0: a /velodyne_points PointCloud2 at 10 Hz with this many points (16 B each)
    pose_type: str = "odometry"  # odometry | pose_stamped | pose_cov (on /robot_pose) | tf (/tf + /tf_static)
    camera: bool = True  # False: odometry only (no image topic at all)


TF_BASE_LINK = (0.25, 0.0, 0.1)  # base_footprint -> base_link translation in the `tf` pose layout


def _quat(yaw: float):
    return 0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2))


def _transform(T, header, child: str, t: tuple[float, float, float], yaw: float):
    qx, qy, qz, qw = _quat(yaw)
    return T["geometry_msgs/msg/TransformStamped"](
        header=header, child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=t[0], y=t[1], z=t[2]),
                                                   rotation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)))


def write_bag(path: Path, spec: BagSpec = BagSpec()) -> Path:
    """Write the bag described by `spec` to `path` (a `.bag` file or a ROS2 bag folder); returns `path`."""
    rng = np.random.default_rng(spec.seed)
    track = walk(spec.walk, rng)
    pillars = _pillars(track, rng)
    w = spec.walk
    x, y, yaw = track.x_m.copy(), track.y_m.copy(), np.asarray(track.yaw_rad).copy()
    t_s = (track.stamp_ns - track.stamp_ns[0]) / NS_PER_S
    if spec.reverse_at_s is not None:
        # Back up along the path just walked (still facing forward), then walk it forward again.
        a, d = spec.reverse_at_s, spec.reverse_for_s
        src_t = np.where(t_s <= a, t_s, np.where(t_s <= a + d, a - (t_s - a), t_s - 2 * d))
        src_t = np.clip(src_t, 0.0, None)
        uw = np.unwrap(track.yaw_rad)
        x, y = np.interp(src_t, t_s, track.x_m), np.interp(src_t, t_s, track.y_m)
        yaw = np.where((t_s > a) & (t_s <= a + d), np.interp(a, t_s, uw), np.interp(src_t, t_s, uw))
    if spec.jump_at_s is not None:
        jump = t_s >= spec.jump_at_s
        y[jump] += 5.0
    fx = 0.8 * w.width
    cam = Camera(width=w.width, height=w.height, fx=fx, fy=fx, cx=w.width / 2, cy=w.height / 2)
    odom_topic, image_topic = LAYOUTS[spec.layout]
    raw = spec.image not in ("jpeg", "png")
    if raw and image_topic.endswith("/compressed"):
        image_topic = image_topic.removesuffix("/compressed")
    offset_ns = int(spec.header_offset_s * NS_PER_S)
    n_frames = int(w.duration_s * w.frame_rate_hz)
    frame_ns = track.stamp_ns[0] + np.round(np.arange(n_frames) / w.frame_rate_hz * NS_PER_S).astype(np.int64) + 7_000_000
    frame_ns = frame_ns[frame_ns <= track.stamp_ns[-1]]
    fxs, fys, fyaws, _ = track.interpolate(frame_ns, max_gap_s=1.0)
    pool: dict[int, np.ndarray] = {}
    jpeg_pool: dict[int, bytes] = {}
    with BagWriter(Path(path), spec.kind) as bw:
        T = bw.types.types
        pose_msgtype = {"odometry": ODOMETRY, "pose_stamped": "geometry_msgs/msg/PoseStamped",
                        "pose_cov": "geometry_msgs/msg/PoseWithCovarianceStamped", "tf": "tf2_msgs/msg/TFMessage"}[spec.pose_type]
        pose_topic = {"odometry": odom_topic, "tf": "/tf"}.get(spec.pose_type, "/robot_pose")
        c_odom = bw.add_topic(pose_topic, pose_msgtype)
        if spec.pose_type == "tf":  # base_footprint -> base_link and a camera branch, published once, latched
            c_static = bw.add_topic("/tf_static", pose_msgtype)
            statics = [_transform(T, bw.header(0, "base_footprint"), "base_link", TF_BASE_LINK, 0.0),
                       _transform(T, bw.header(0, "base_link"), "camera_link", (0.3, 0.0, 0.5), 0.4)]
            bw.write(c_static, int(track.stamp_ns[0]) - 1, T["tf2_msgs/msg/TFMessage"](transforms=statics))
        c_img = bw.add_topic(image_topic, RAW_IMAGE if raw else COMPRESSED) if spec.camera else None
        c_extra = bw.add_topic(spec.extra_image_topic, COMPRESSED) if spec.extra_image_topic else None
        info_topic = image_topic.removesuffix("/compressed").rsplit("/", 1)[0] + "/camera_info"
        c_info = bw.add_topic(info_topic, "sensor_msgs/msg/CameraInfo") if spec.camera_info and spec.camera else None
        events: list[tuple[int, int, int]] = [(int(t), 0, i) for i, t in enumerate(track.stamp_ns)]
        events += [(int(t), 1, j) for j, t in enumerate(frame_ns)] if spec.camera else []
        if spec.lidar_points:  # the bulk of a real SCAND bag, which a converter reads past
            c_lidar = bw.add_topic("/velodyne_points", "sensor_msgs/msg/PointCloud2")
            fields = [T["sensor_msgs/msg/PointField"](name=n, offset=4 * k, datatype=7, count=1)
                      for k, n in enumerate(("x", "y", "z", "intensity"))]
            cloud = rng.integers(0, 256, spec.lidar_points * 16, dtype=np.uint8)
            events += [(int(t) + 3_000_000, 2, j) for j, t in enumerate(track.stamp_ns[:: max(1, int(w.pose_rate_hz / 10))])]
        events.sort()
        zero3 = np.zeros(36)
        for rec_ns, what, i in events:
            hdr_ns = rec_ns + offset_ns - 2_000_000  # header stamps a little before receipt, as drivers do
            if what == 2:
                msg = T["sensor_msgs/msg/PointCloud2"](header=bw.header(hdr_ns, "velodyne", i), height=1, width=spec.lidar_points,
                                                       fields=fields, is_bigendian=False, point_step=16,
                                                       row_step=16 * spec.lidar_points, data=cloud, is_dense=True)
                bw.write(c_lidar, rec_ns, msg)
                continue
            if what == 0:
                ts = t_s[i]
                if spec.odom_hole and spec.odom_hole[0] <= ts < spec.odom_hole[1]:
                    continue
                qx, qy, qz, qw = _quat(yaw[i])
                pose = T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=float(x[i]), y=float(y[i]), z=0.0),
                                                     orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)),
                    covariance=zero3)
                twist = T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                                       angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
                    covariance=zero3)
                h = bw.header(hdr_ns, "odom", i)
                if spec.pose_type == "odometry":
                    msg = T[ODOMETRY](header=h, child_frame_id="base_link", pose=pose, twist=twist)
                elif spec.pose_type == "pose_stamped":
                    msg = T[pose_msgtype](header=h, pose=pose.pose)
                elif spec.pose_type == "pose_cov":
                    msg = T[pose_msgtype](header=h, pose=pose)
                else:  # odom -> base_footprint; the robot's base_link sits TF_BASE_LINK ahead of it
                    bx, by = float(x[i]) - TF_BASE_LINK[0] * np.cos(yaw[i]), float(y[i]) - TF_BASE_LINK[0] * np.sin(yaw[i])
                    msg = T[pose_msgtype](transforms=[_transform(T, h, "base_footprint", (bx, by, 0.0), yaw[i])])
                bw.write(c_odom, rec_ns, msg)
                continue
            key = i % spec.frame_pool if spec.frame_pool else i
            if key not in pool:
                rgb = render(fxs[i], fys[i], fyaws[i], pillars, w, cam)
                if spec.frame_pool:
                    pool[key] = rgb
            else:
                rgb = pool[key]
            stamp = 0 if spec.zero_image_stamps or i < spec.zero_stamp_images else hdr_ns
            h = bw.header(stamp, "camera", i)
            if raw:
                msg = _raw_image(T, h, rgb, spec.image)
            else:
                if spec.image == "png":
                    data = encode_png(rgb)
                elif spec.frame_pool:  # pooled frames are encoded once per bag (the cache dies with the call)
                    data = jpeg_pool.get(key) or jpeg_pool.setdefault(key, encode_jpeg(rgb, quality=85))
                else:
                    data = encode_jpeg(rgb, quality=85)
                if spec.corrupt_frame == i:
                    data = damage_jpeg(data, spec.corrupt_kind)
                msg = T[COMPRESSED](header=h, format=("png" if spec.image == "png" else spec.jpeg_format),
                                    data=np.frombuffer(data, np.uint8))
            bw.write(c_img, rec_ns, msg)
            if c_extra is not None and not raw:
                bw.write(c_extra, rec_ns, msg)
            if c_info is not None and i % 10 == 0:
                k = [cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0]
                info = _camera_info(T, h, w.width, w.height, k, bw.kind == "ros1")
                bw.write(c_info, rec_ns, info)
    return Path(path)


DAMAGE_KINDS = ("truncate", "truncate_keep_eoi", "garble", "bad_header", "random", "empty")


def damage_jpeg(data: bytes, kind: str = "truncate") -> bytes:
    """A JPEG damaged the ways frames arrive damaged (deterministic):

    truncate: cut in half (no end marker); truncate_keep_eoi: cut in half but the end marker put back
    (markers and header intact); garble: 64 bytes of the entropy-coded data overwritten with stray
    marker bytes (markers and header intact); bad_header: the frame-size segment (SOF) destroyed; random: start/end markers around
    random bytes; empty: no bytes.
    """
    n = len(data)
    if kind == "truncate":
        return data[: n // 2]
    if kind == "truncate_keep_eoi":
        return data[: n // 2] + b"\xff\xd9"
    if kind == "garble":  # stray marker bytes: detectable by decoding (random bytes may decode, to wrong pixels)
        i = (n * 2) // 3
        return data[:i] + b"\xff\xd0" * 32 + data[i + 64 :]
    if kind == "bad_header":
        k = data.find(b"\xff\xc0")
        k = k if k >= 0 else data.find(b"\xff\xc2")
        return data[:k] + b"\xff\xfe" + data[k + 2 : k + 4] + b"\x00" * 6 + data[k + 10 :]  # SOF -> a comment
    if kind == "random":
        return b"\xff\xd8" + np.random.default_rng(n).integers(0, 256, n, dtype=np.uint8).tobytes() + b"\xff\xd9"
    if kind == "empty":
        return b""
    raise ValueError(f"unknown damage kind '{kind}'; known: {', '.join(DAMAGE_KINDS)}")


def _raw_image(T, header, rgb: np.ndarray, enc: str):
    if enc == "rgb8":
        px = rgb
    elif enc == "bgr8":
        px = rgb[:, :, ::-1]
    elif enc == "mono8":
        px = rgb.mean(axis=2, keepdims=True).astype(np.uint8)
    elif enc == "bgra8":
        px = np.concatenate([rgb[:, :, ::-1], np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2)
    elif enc == "rgba8":
        px = np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2)
    else:
        px = np.zeros(rgb.shape[:2] + (2,), np.uint8)  # an encoding the converter must refuse (e.g. 16UC1)
    h, w, c = px.shape
    return T[RAW_IMAGE](header=header, height=h, width=w, encoding=enc, is_bigendian=0, step=w * c,
                        data=np.ascontiguousarray(px).reshape(-1))


def _camera_info(T, header, width: int, height: int, k: list[float], ros1: bool):
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    args = dict(header=header, height=height, width=width, distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi)
    eye = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
    proj = [k[0], 0.0, k[2], 0.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0]
    if ros1:
        args.update(D=np.zeros(5), K=np.array(k), R=np.array(eye), P=np.array(proj))
    else:
        args.update(d=np.zeros(5), k=np.array(k), r=np.array(eye), p=np.array(proj))
    return T["sensor_msgs/msg/CameraInfo"](**args)


def _frames_along(spec: WalkSpec, seed: int, rate_hz: float):
    """(stamps_s [N], x, y, yaw, jpeg list) of a synthetic walk sampled at `rate_hz`."""
    rng = np.random.default_rng(seed)
    track = walk(spec, rng)
    pillars = _pillars(track, rng)
    fx = 0.8 * spec.width
    cam = Camera(width=spec.width, height=spec.height, fx=fx, fy=fx, cx=spec.width / 2, cy=spec.height / 2)
    n = int(spec.duration_s * rate_hz)
    q = track.stamp_ns[0] + np.round(np.arange(n) / rate_hz * NS_PER_S).astype(np.int64)
    x, y, yaw, _ = track.interpolate(q, max_gap_s=1.0)
    jpegs = [encode_jpeg(render(x[i], y[i], yaw[i], pillars, spec, cam), quality=85) for i in range(n)]
    return (q - q[0]) / NS_PER_S, x, y, yaw, jpegs


def write_recon(path: Path, seed: int = 0, duration_s: float = 30.0, rate_hz: float = 3.0,
                collision_at: tuple[int, ...] = (), corrupt_frame: int | None = None) -> Path:
    """A RECON-layout HDF5: jackal/position [T, 3], jackal/yaw [T], images/rgb_left [T] JPEG, collision/any [T]."""
    from ..io.hdf5 import write_datasets

    spec = WalkSpec(duration_s=duration_s, pose_rate_hz=20.0, frame_rate_hz=rate_hz, stop_at_s=duration_s * 0.3,
                    turn_at_s=duration_s * 0.6, turn_for_s=3.0)
    _, x, y, yaw, jpegs = _frames_along(spec, seed, rate_hz)
    if corrupt_frame is not None:
        jpegs[corrupt_frame] = jpegs[corrupt_frame][: len(jpegs[corrupt_frame]) // 2]
    hits = np.zeros(len(jpegs), dtype=bool)
    hits[list(collision_at)] = True
    write_datasets(Path(path), {
        "jackal/position": np.column_stack([x, y, np.zeros_like(x)]),
        "jackal/yaw": np.asarray(yaw),
        "images/rgb_left": jpegs,
        "collision/any": hits,
        "collision/physical": hits,
    })
    return Path(path)


def write_citywalker(root: Path, index: int = 0, seed: int = 0, duration_s: float = 30.0, rate_hz: float = 5.0,
                     with_clock: bool = True, lat0: float = 40.6935, lon0: float = -73.9866) -> Path:
    """A CityWalker teleop trajectory: `root/pose_label_{index}.txt` + `root/dog_nav_undistort_{index}/forward_%04d.jpg`.

    Poses are written in CityWalker's lidar frame (the inverse of its (x, y) -> (y, -x) extrinsic), GPS
    fixes on a local tangent plane around (lat0, lon0).
    """
    spec = WalkSpec(duration_s=duration_s, pose_rate_hz=20.0, frame_rate_hz=rate_hz, stop_at_s=duration_s * 0.3,
                    turn_at_s=duration_s * 0.6, turn_for_s=3.0)
    t, x, y, yaw, jpegs = _frames_along(spec, seed, rate_hz)
    root = Path(root)
    folder = root / f"dog_nav_undistort_{index}"
    folder.mkdir(parents=True, exist_ok=True)
    lines = []
    for i, data in enumerate(jpegs):
        (folder / f"forward_{i:04d}.jpg").write_bytes(data)
        stamp = f"{1_700_000_000 + t[i]:.3f}" if with_clock else "0"
        lat = lat0 + np.degrees(y[i] / 6378137.0)
        lon = lon0 + np.degrees(x[i] / (6378137.0 * np.cos(np.radians(lat0))))
        lines.append(f"{stamp},{lat:.9f},{lon:.9f},3.0,12.0")
        # lidar frame: x_l = -y, y_l = x; heading turned by +90 degrees.
        lines.append(f"{stamp},{-y[i]:.6f},{x[i]:.6f},0.0,0.0,0.0,{yaw[i] + np.pi / 2:.6f},{i}")
        lines.append(",".join(["1" if (i // 10) % 6 == k else "0" for k in range(6)]))
    (root / f"pose_label_{index}.txt").write_text("\n".join(lines) + "\n")
    return root / f"pose_label_{index}.txt"
