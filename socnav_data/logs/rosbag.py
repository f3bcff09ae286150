"""ROS1 / ROS2 / MCAP bag -> Track, in one streaming pass.

Poses (a pose topic, or the TF chain) are kept as arrays; images are sampled at the preset's rate as they
stream by (the nearest image to each tick, with one image of look-behind), turned into JPEG bytes (passed
through untouched when no resize is asked) and spooled to files that the Episode writer later moves into
place. Memory therefore holds one image and the pose arrays, whatever the size of the bag.

Time: header stamps, unless the preset asks for record time or a stream used has zero header stamps (a
driver that never sets them): then record (receive) time is used for every stream, and flagged.
"""

from __future__ import annotations

import os
from array import array
from collections import Counter
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from ..episode import Camera
from ..errors import EmptyLogError, MissingTopicError, UnknownMessageTypeError
from ..geometry import NS_PER_S
from ..io.bags import LogReader, TopicInfo
from ..io.images import ImageError, resize_geometry
from ..io.jpeg import header_size
from ..timing import RateSampler
from .messages import (
    CAMERA_INFO,
    COMPRESSED,
    IMAGE_TYPES,
    POSE_TYPES,
    TF,
    ImageSpec,
    image_jpeg,
    image_stamp_ns,
    intrinsics_of,
    pose_of,
    transforms_of,
)
from .presets import LogPreset
from .tf import TfChain
from .track import FrameCheck, Track, clean_poses
from .wire import compressed_image_fields, header_stamp_ns, pose_fields

TF_TOPICS = ("/tf", "/tf_static")


def _listing(topics: dict[str, TopicInfo]) -> str:
    return "; ".join(f"{t.name} ({t.msgtype}, {t.count})" for t in topics.values()) or "no topics"


def pick_topic(log: LogReader, role: str, listed: tuple[str, ...], types: tuple[str, ...],
               discover: bool = True) -> str | None:
    """The first listed topic present with messages, else (with `discover`) the only one of the
    best-ranked type, else None.

    Raises `MissingTopicError` when discovery finds several equally good candidates (naming them), or
    when topics were listed without `discover` and none is in the log; `UnknownMessageTypeError` when a
    listed topic exists with a type the converter cannot read.
    """
    for name in listed:
        info = log.topics.get(name)
        if info is not None and info.count > 0:
            if info.msgtype not in types:
                raise UnknownMessageTypeError(log.path, name, f"{role} topic has type {info.msgtype}",
                                              f"{role} topics must be one of {', '.join(types)}")
            return name
    if listed and not discover:  # asked for by name: another topic is not what the user meant
        raise MissingTopicError(log.path, role, f"none of the requested {role} topics ({', '.join(listed)}) has "
                                f"messages; the log holds: {_listing(log.topics)}",
                                f"set {role}_topics to one of those, or --set discover_{role}_topics=true to fall back to "
                                "discovery")
    for msgtype in types:
        cands = [t.name for t in log.topics.values() if t.msgtype == msgtype and t.count > 0
                 and "depth" not in t.name.lower()]
        if len(cands) == 1:
            return cands[0]
        if len(cands) > 1:
            raise MissingTopicError(log.path, role, f"{len(cands)} candidate {role} topics of type {msgtype}: {', '.join(cands)}",
                                    f"choose one with --set {role}_topics=TOPIC")
    return None


def _camera_info_topic(log: LogReader, image_topic: str) -> str | None:
    """The CameraInfo beside an image topic (`/ns/image_raw/compressed` -> `/ns/camera_info`)."""
    infos = [t.name for t in log.topics.values() if t.msgtype == CAMERA_INFO and t.count > 0]
    ns = image_topic.removesuffix("/compressed").rsplit("/", 1)[0]
    for name in infos:
        if name == f"{ns}/camera_info":
            return name
    return infos[0] if len(infos) == 1 else None


def choose_streams(log: LogReader, cfg: LogPreset) -> dict[str, Any]:
    """Which topics play which role: {'pose': topic | None, 'tf': bool, 'image': topic | None, 'camera_info': ...}."""
    roles: dict[str, Any] = {"pose": None, "tf": False, "image": None, "camera_info": None}
    if cfg.pose_source in ("auto", "topic"):
        roles["pose"] = pick_topic(log, "pose", cfg.pose_topics, POSE_TYPES, cfg.discover_pose_topics)
    if roles["pose"] is None and cfg.pose_source in ("auto", "tf"):
        if log.topics.get("/tf") is not None and log.topics["/tf"].msgtype == TF and log.topics["/tf"].count > 0:
            roles["tf"] = True
    if roles["pose"] is None and not roles["tf"]:
        listed = f" (listed: {', '.join(cfg.pose_topics)})" if cfg.pose_topics else ""
        raise MissingTopicError(log.path, "pose", f"no pose topic{listed} and no /tf; the log holds: {_listing(log.topics)}",
                                "set pose_topics to one of them, or convert a log with odometry")
    roles["image"] = pick_topic(log, "image", cfg.image_topics, IMAGE_TYPES, cfg.discover_image_topics)
    # Roles filled by discovery although the preset listed topics: recorded, so nobody is surprised later.
    roles["discovered"] = sorted(r for r, listed in (("pose", cfg.pose_topics), ("image", cfg.image_topics))
                                 if listed and roles[r] is not None and roles[r] not in listed)
    if roles["image"] is None and cfg.require_images:
        listed = f" (listed: {', '.join(cfg.image_topics)})" if cfg.image_topics else ""
        raise MissingTopicError(log.path, "image", f"no image topic{listed}; the log holds: {_listing(log.topics)}",
                                "for an odometry-only trajectory pass --set require_images=false")
    if roles["image"] is not None:
        roles["camera_info"] = _camera_info_topic(log, roles["image"])
    return roles


class _Spool:
    """Frames written to numbered files while the bag streams by (plain os.write: no buffering layer).

    A writer thread was tried and measured slower here: the reading thread holds the GIL nearly all the
    time, so the writer waited for it at every file.
    """

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)
        self.header_ns: list[int] = []
        self.record_ns: list[int] = []

    def add(self, header_ns: int, record_ns: int, data: bytes | memoryview) -> None:
        fd = os.open(self.path(len(self.header_ns)), os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
        finally:
            os.close(fd)
        self.header_ns.append(header_ns)
        self.record_ns.append(record_ns)

    def path(self, j: int) -> Path:
        return self.folder / f"{j:08d}.jpg"


def read_bag(log: LogReader, cfg: LogPreset, spool_dir: Path, recording_id: str, source_files: list[dict[str, Any]],
             progress=None) -> Track:
    """Stream an open log into a Track (see module docstring); `progress(n)` is called per message read."""
    roles = choose_streams(log, cfg)
    counts: Counter[str] = Counter()
    topics = [t for t in (roles["pose"], roles["image"], roles["camera_info"]) if t]
    chain = None
    if roles["tf"]:
        chain = TfChain(cfg.tf_parent, cfg.tf_children, int(cfg.max_gap_s * NS_PER_S))
        topics += [t for t in TF_TOPICS if t in log.topics]
    spec = ImageSpec(cfg.image_width, cfg.image_height, cfg.crop_to_aspect, cfg.jpeg_quality)
    sampler = RateSampler(cfg.rate_hz)
    spool = _Spool(spool_dir)
    # Pose history in typed arrays (8 bytes a value, not a Python object each): bounded by duration.
    pose_h, pose_r = array("q"), array("q")
    px, py, pyaw = array("d"), array("d"), array("d")
    intr: dict[str, Any] | None = None
    check = FrameCheck(counts)
    src_size: tuple[int, int] | None = None
    cdr = log.cdr
    for raw in log.raw_messages(topics):
        topic = raw.topic
        if topic == roles["pose"]:
            # The pose straight from the wire (a header stamp and 7 doubles); deserialise only if unsure.
            fields = pose_fields(raw.data, raw.msgtype, cdr) or pose_of(log.decode(raw), raw.msgtype)
            h, x, y, yaw = fields
            pose_h.append(h)
            pose_r.append(raw.record_ns)
            px.append(x)
            py.append(y)
            pyaw.append(yaw)
        elif topic == roles["image"]:
            counts["images_seen"] += 1
            h = header_stamp_ns(raw.data, cdr)
            if h is None:
                h = image_stamp_ns(log.decode(raw))
            # Sampled on the recorder's clock, which every stream shares and which only moves forward;
            # each kept frame carries its header stamp too, and the clock used is settled at the end.
            for _, (kept, hdr) in sampler.offer(raw.record_ns, (raw, h)):
                fast = compressed_image_fields(kept.data, cdr) if kept.msgtype == COMPRESSED and spec.passthrough else None
                msg = SimpleNamespace(format=fast[0], data=fast[1]) if fast else log.decode(kept)
                try:
                    data, _ = image_jpeg(msg, kept.msgtype, spec, where=f"{log.path.name}:{topic}")
                except ImageError:
                    counts["bad_image"] += 1
                    continue
                if not check.admit(data):
                    continue
                if src_size is None:
                    src_size = _source_size(msg, kept.msgtype, check.size, spec)
                spool.add(hdr, kept.record_ns, data)
        elif chain is not None and topic in TF_TOPICS:
            chain.add(transforms_of(log.decode(raw)), static=topic == "/tf_static", record_ns=raw.record_ns)
        elif topic == roles["camera_info"]:
            if intr is None:
                intr = intrinsics_of(log.decode(raw))
        if progress is not None:
            progress(1)
    counts["rate"] += counts["images_seen"] - len(spool.header_ns) - counts["bad_image"] - counts["image_size_changed"]
    if log.truncated:
        counts["truncated_log"] += 1
    # The clock: header stamps, unless asked otherwise or a stream used never sets them (then every
    # stream takes receive time, so that poses and frames stay on one clock). In a stamped stream the
    # odd zero stamp (a simulator before its first /clock) is dropped, not used.
    pose_h_arr, pose_r_arr = np.frombuffer(pose_h, np.int64), np.frombuffer(pose_r, np.int64)
    img_h, img_r = np.asarray(spool.header_ns, np.int64), np.asarray(spool.record_ns, np.int64)
    used = [("pose", pose_h_arr)] if roles["pose"] else []
    used += [("image", img_h)] if roles["image"] else []
    unstamped = [name for name, hs in used if hs.size and not hs.any()]
    use_record = cfg.time_source == "record" or bool(unstamped)
    streams: dict[str, str] = {}
    if roles["pose"]:
        streams["pose"] = roles["pose"]
        if not pose_h_arr.size:
            raise EmptyLogError(log.path, roles["pose"], "pose topic has no messages")
        pose_t = pose_r_arr if use_record else pose_h_arr
        ok = np.ones(pose_t.size, bool) if use_record else pose_t != 0
        counts["zero_stamp_pose"] += int((~ok).sum())
        arrays = [np.frombuffer(a, np.float64)[ok] for a in (px, py, pyaw)]
        pose_t, (x_m, y_m, yaw_rad) = clean_poses(pose_t[ok], arrays, counts)
        extra: dict[str, Any] = {"pose_source": "topic"}
    else:
        chain_t, cx, cy, cyaw, info = chain.poses(record_time=use_record)
        ok = chain_t != 0
        counts["zero_stamp_pose"] += int((~ok).sum())
        pose_t, (x_m, y_m, yaw_rad) = clean_poses(chain_t[ok], [cx[ok], cy[ok], cyaw[ok]], counts)
        streams["pose"] = "tf:" + "->".join(info["tf_chain"])
        extra = {"pose_source": "tf", **info}
    if roles["image"]:
        streams["image"] = roles["image"]
    if roles["camera_info"]:
        streams["camera_info"] = roles["camera_info"]
    f_all = img_r if use_record else img_h
    idx = np.flatnonzero(np.ones(f_all.size, bool) if use_record else f_all != 0)
    counts["zero_stamp_image"] += int(f_all.size - idx.size)
    # Frames in time order; a stamp that repeats (or runs backwards) keeps only its first frame.
    idx = idx[np.argsort(f_all[idx], kind="stable")]
    counts["image_reordered"] += int(np.sum(np.diff(idx) < 0)) if idx.size > 1 else 0
    fresh = np.concatenate([[True], np.diff(f_all[idx]) > 0]) if idx.size else np.zeros(0, bool)
    counts["image_repeated_stamp"] += int((~fresh).sum())
    idx = idx[fresh]
    f_ns = f_all[idx]
    camera = _camera(check.size, src_size, intr, cfg, spec) if check.size else None
    if camera is not None and intr is not None and camera.fx is None:
        extra["camera_info_ignored"] = (f"{roles['camera_info']} is {intr['width']}x{intr['height']}, "
                                        f"the images {src_size[1]}x{src_size[0]}: another camera's")
    if use_record:
        extra["time_fallback"] = ("preset asks for record time" if cfg.time_source == "record"
                                  else f"zero header stamps on {', '.join(unstamped)}: receive time used")
    if roles["discovered"]:
        extra["discovered"] = {r: streams[r] for r in roles["discovered"]}
    extra.update({"backend": log.backend, "log_kind": log.kind, "images_reencoded": not spec.passthrough and bool(check.size)})
    if log.truncated:
        extra["truncated"] = log.truncated
    return Track(path=log.path, recording_id=recording_id, pose_ns=pose_t, x_m=x_m, y_m=y_m, yaw_rad=yaw_rad,
                 frame_ns=f_ns, frame_source=lambda j: spool.path(int(idx[j])), camera=camera, streams=streams,
                 time_source="record" if use_record else "header", source_files=source_files, counts=counts, extra=extra)


def _source_size(msg: Any, msgtype: str, out_shape: tuple[int, int], spec: ImageSpec) -> tuple[int, int]:
    """(height, width) of the source image (before any resize)."""
    if msgtype == IMAGE_TYPES[1]:
        return int(msg.height), int(msg.width)
    if spec.passthrough:
        return out_shape
    data = msg.data.tobytes() if isinstance(msg.data, np.ndarray) else bytes(msg.data)
    try:
        return header_size(data)
    except ImageError:
        from ..io.images import decode_jpeg

        return decode_jpeg(data).shape[:2]


def _camera(size: tuple[int, int], src: tuple[int, int] | None, intr: dict[str, Any] | None, cfg: LogPreset,
            spec: ImageSpec) -> Camera:
    """The Episode camera: output size, intrinsics from CameraInfo carried through crop and resize."""
    h, w = size
    if intr is None or not intr["fx"]:
        return Camera(width=w, height=h, model="unknown" if cfg.camera_model == "pinhole" else cfg.camera_model)
    sh, sw = src or size
    if (intr["width"], intr["height"]) not in ((sw, sh), (0, 0)):  # another camera's: no intrinsics rather than wrong ones
        return Camera(width=w, height=h, model="unknown")
    fx, fy, cx, cy = intr["fx"], intr["fy"], intr["cx"], intr["cy"]
    if not spec.passthrough:
        x0, y0, cw, ch, ow, oh = resize_geometry(sw, sh, spec.width, spec.height, spec.crop_to_aspect)
        # Pixel centres at integer coordinates (OpenCV's convention): c' = (c - offset + 0.5) * s - 0.5.
        fx, cx = fx * ow / cw, (cx - x0 + 0.5) * ow / cw - 0.5
        fy, cy = fy * oh / ch, (cy - y0 + 0.5) * oh / ch - 0.5
    model = cfg.camera_model
    if intr["distortion_model"] in ("equidistant", "fisheye"):
        model = "fisheye"
    elif model == "pinhole" and any(abs(d) > 0 for d in intr["distortion"]):
        model = "opencv"
    return Camera(width=w, height=h, model=model, fx=fx, fy=fy, cx=cx, cy=cy, distortion=tuple(intr["distortion"]))
