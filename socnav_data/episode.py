"""Episode: the common format between converters and the sample builder (see ARCHITECTURE.md).

On disk an Episode is a folder:
    episode.json   metadata, schema `episode.v1`
    poses.npz      stamp_ns int64 [T], x_m, y_m, yaw_rad float64 [T] (gravity-aligned world frame),
                   optional frame_index int64 [T]
    frames.npz     stamp_ns int64 [F], each frame's own source time
    frames/        {index:06d}.jpg
Writers stream frames to disk and rename the finished folder into place, so a killed converter leaves
no folder that looks complete.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import stat
import zipfile
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from .config import non_finite
from .errors import ConfigError, EpisodeError, FrameError, FrameOutsideError, FrameSizeError, InterpolationError
from .geometry import NS_PER_S, Pose2D, cumulative_path_m, interpolate_se2
from .io.images import ImageError
from .io.jpeg import check_jpeg
from .manifest import read_json_record
from .schemas import check_record

EPISODE_SCHEMA = "episode.v1"
POSE_ARRAYS = ("stamp_ns", "x_m", "y_m", "yaw_rad")
# Bounds episode.v1 does not state (yet): checked at write and at read, so that a bad episode.json is an
# input error naming its field, not an overflow deep inside the sample builder.
MAX_GAP_S = 3600.0  # the longest pose hole an Episode may declare interpolable (an hour: already no trajectory)
MAX_IMAGE_SIDE = 65535  # JPEG's own limit on a side
INT64_MAX = 2**63 - 1
RESERVED_NAMES = ("frames", "episode", "poses")  # names a per-frame sidecar folder may not take


@dataclass(frozen=True)
class Camera:
    """Image size and pinhole intrinsics (pixels); intrinsics may be unknown (None)."""

    width: int
    height: int
    model: str = "pinhole"
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    distortion: tuple[float, ...] = ()
    mount_height_m: float | None = None  # camera centre above the ground, where known (rendered sim views)


@dataclass(frozen=True)
class ScaleCheck:
    """One cross-check of the metric scale by another method."""

    method: str
    metres_per_unit: float
    agrees: bool


@dataclass(frozen=True)
class ScaleRecord:
    """How the metric scale was obtained and how sure it is (1.0 for metric sensors)."""

    method: str
    metres_per_unit: float = 1.0
    confidence: float = 1.0
    checks: tuple[ScaleCheck, ...] = ()
    uncertainty_rel: float | None = None  # relative 1-sigma of metres_per_unit, where estimated
    details: dict[str, Any] | None = None  # how it was estimated (windows, intrinsics, per-piece figures)


@dataclass(frozen=True)
class TagSpan:
    """A named time span of an episode, e.g. `stationary` (inclusive source times)."""

    name: str
    start_ns: int
    end_ns: int


@dataclass(frozen=True)
class EpisodeMeta:
    """Everything in episode.json except the counts, which the writer fills in."""

    id: str
    family: str
    dataset: str
    recording_id: str
    camera: Camera
    scale: ScaleRecord
    source: dict[str, Any] = field(default_factory=dict)
    filters: tuple[dict[str, Any], ...] = ()
    tags: tuple[TagSpan, ...] = ()
    max_gap_s: float = 0.5
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self, pose_count: int, frame_count: int) -> dict[str, Any]:
        """The episode.json record."""
        cam = {k: v for k, v in asdict(self.camera).items() if v is not None}
        cam["distortion"] = list(self.camera.distortion)
        scale = {k: v for k, v in asdict(self.scale).items() if v is not None}
        scale["checks"] = [asdict(c) for c in self.scale.checks]
        rec: dict[str, Any] = {
            "schema": EPISODE_SCHEMA,
            "id": self.id,
            "family": self.family,
            "dataset": self.dataset,
            "recording_id": self.recording_id,
            "source": {"files": [], **self.source},
            "camera": cam,
            "scale": scale,
            "poses": {"count": pose_count, "frame": "world_gravity_aligned", "max_gap_s": self.max_gap_s},
            "frames": {"count": frame_count, "format": "jpeg"},
            "filters": [dict(f) for f in self.filters],
            "tags": [asdict(t) for t in self.tags],
        }
        if self.extra:
            rec["extra"] = self.extra
        return rec

    @staticmethod
    def from_json(rec: dict[str, Any], path: str | Path | None = None) -> EpisodeMeta:
        """Inverse of `to_json`. The record must already be schema-valid; what the schema does not say
        (known camera/tag/check fields, finite numbers, bounds) is checked here: `EpisodeError` naming
        `path` and every offending field."""
        raise_record_problems(path, rec)
        cam = dict(rec["camera"])
        cam["distortion"] = tuple(cam.get("distortion", ()))
        sc = rec["scale"]
        scale = ScaleRecord(
            method=sc["method"],
            metres_per_unit=float(sc["metres_per_unit"]),
            confidence=float(sc["confidence"]),
            checks=tuple(ScaleCheck(**c) for c in sc.get("checks", [])),
            uncertainty_rel=sc.get("uncertainty_rel"),
            details=sc.get("details"),
        )
        # to_json always writes `files`; drop it again when empty so that meta round-trips exactly.
        source = {k: v for k, v in rec["source"].items() if not (k == "files" and not v)}
        return EpisodeMeta(
            id=rec["id"],
            family=rec["family"],
            dataset=rec["dataset"],
            recording_id=rec["recording_id"],
            camera=Camera(**cam),
            scale=scale,
            source=source,
            filters=tuple(rec["filters"]),
            tags=tuple(TagSpan(**t) for t in rec["tags"]),
            max_gap_s=float(rec["poses"].get("max_gap_s", 0.5)),
            extra=rec.get("extra", {}),
        )


def _field_names(cls: type) -> set[str]:
    return {f.name for f in fields(cls)}


def record_problems(rec: dict[str, Any]) -> list[tuple[str, str]]:
    """(field, reason) of everything wrong in a schema-valid episode.json record that the schema misses.

    Fields read into dataclasses must be known ones (an extra `camera` key would be a TypeError later),
    the numbers computed with finite (camera, poses, tags, scale), `poses.max_gap_s` within
    (0, MAX_GAP_S], image sides within JPEG's limit (and set when there are frames), nanosecond times
    within int64.
    """
    out: list[tuple[str, str]] = []
    # The numbers the library computes with (free-form `extra`, `filters`, `source`, `scale.details` aside).
    for name in ("camera", "poses", "tags"):
        out += non_finite(rec[name], name)
    out += non_finite({k: v for k, v in rec["scale"].items() if k != "details"}, "scale")
    for name, value, cls in [("camera", rec["camera"], Camera)] + [
        (f"scale.checks[{i}]", c, ScaleCheck) for i, c in enumerate(rec["scale"].get("checks", []))
    ] + [(f"tags[{i}]", t, TagSpan) for i, t in enumerate(rec["tags"])]:
        unknown = sorted(set(value) - _field_names(cls))
        if unknown:
            out.append((name, f"unknown field(s) {', '.join(unknown)}; known: {', '.join(sorted(_field_names(cls)))}"))
    cam = rec["camera"]
    for side in ("width", "height"):
        if cam[side] > MAX_IMAGE_SIDE:
            out.append((f"camera.{side}", f"{cam[side]} px is beyond JPEG's limit of {MAX_IMAGE_SIDE}"))
    if rec["frames"]["count"] > 0 and (cam["width"] < 1 or cam["height"] < 1):
        out.append(("camera", f"{rec['frames']['count']} frames but image size {cam['width']}x{cam['height']}"))
    gap = rec["poses"].get("max_gap_s", 0.5)
    if isinstance(gap, int | float) and math.isfinite(gap) and not 0 < gap <= MAX_GAP_S:
        out.append(("poses.max_gap_s", f"{gap} s is outside (0, {MAX_GAP_S:g}] s"))
    stamps = [(f"tags[{i}].{k}", t[k]) for i, t in enumerate(rec["tags"]) for k in ("start_ns", "end_ns")]
    stamps += [(f"source.time_range_ns[{i}]", v) for i, v in enumerate(rec["source"].get("time_range_ns", []))]
    for name, v in stamps:
        if isinstance(v, int) and abs(v) > INT64_MAX:
            out.append((name, f"{v} does not fit int64 nanoseconds"))
    for i, t in enumerate(rec["tags"]):
        if isinstance(t.get("start_ns"), int) and isinstance(t.get("end_ns"), int) and t["start_ns"] > t["end_ns"]:
            out.append((f"tags[{i}]", f"start_ns {t['start_ns']} after end_ns {t['end_ns']}"))
    return out


def raise_record_problems(path: str | Path | None, rec: dict[str, Any]) -> None:
    """`EpisodeError` naming every problem of `record_problems` at once (none: returns)."""
    problems = record_problems(rec)
    if problems:
        raise EpisodeError(path, ", ".join(f for f, _ in problems), "; ".join(f"{f}: {m}" for f, m in problems),
                           "fix episode.json (or rewrite the Episode with its converter)")


def _gap_ns(max_gap_s: float, name: str = "max_gap_s") -> int:
    """Seconds -> int nanoseconds for a pose-gap bound; a typed error instead of an overflow."""
    try:
        value = float(max_gap_s)
    except (TypeError, ValueError):
        value = math.nan
    if not (math.isfinite(value) and 0 <= value <= MAX_GAP_S):
        raise ConfigError(None, name, f"{max_gap_s!r} is not a number of seconds in [0, {MAX_GAP_S:g}]")
    return int(value * NS_PER_S)


@dataclass(frozen=True)
class PoseTrack:
    """A time-stamped planar trajectory: [T] arrays in a gravity-aligned world frame."""

    stamp_ns: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    frame_index: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.stamp_ns.shape[0])

    def interpolate(
        self, query_ns: np.ndarray, max_gap_s: float, edge_tolerance_s: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Poses at `query_ns` ([Q] int64): (x_m, y_m, yaw_rad, ok); see `geometry.interpolate_se2`."""
        return interpolate_se2(
            self.stamp_ns,
            self.x_m,
            self.y_m,
            self.yaw_rad,
            query_ns,
            max_gap_ns=_gap_ns(max_gap_s),
            edge_tolerance_ns=_gap_ns(edge_tolerance_s, "edge_tolerance_s"),
        )

    def pose_at(self, stamp_ns: int, max_gap_s: float, edge_tolerance_s: float = 0.0) -> Pose2D:
        """The pose at one time; raises `InterpolationError` in a gap or outside the track."""
        x, y, yaw, ok = self.interpolate(np.array([stamp_ns]), max_gap_s, edge_tolerance_s)
        if not ok[0]:
            lo, hi = int(self.stamp_ns[0]), int(self.stamp_ns[-1])
            where = "outside the track" if not lo <= stamp_ns <= hi else f"in a gap longer than {max_gap_s} s"
            raise InterpolationError(
                None, "stamp_ns", f"no pose at {stamp_ns} ns: {where} [{lo}, {hi}]"
            )
        return Pose2D(float(x[0]), float(y[0]), float(yaw[0]))

    def path_m(self) -> np.ndarray:
        """[T] cumulative path length, metres."""
        return cumulative_path_m(self.x_m, self.y_m)


@dataclass(frozen=True)
class Episode:
    """An Episode read from disk; frames are read lazily by index."""

    root: Path
    meta: EpisodeMeta
    poses: PoseTrack
    frame_stamp_ns: np.ndarray

    def frame_path(self, index: int) -> Path:
        return self.root / "frames" / f"{index:06d}.jpg"

    def frame_bytes(self, index: int) -> bytes:
        """The bytes of frame `index`, exactly as stored; raises `FrameError` when it cannot be read and
        `FrameOutsideError` for a symlink that leads out of the Episode folder (nothing outside is read)."""
        path = self.frame_path(index)
        try:
            if stat.S_ISLNK(os.lstat(path).st_mode):  # an lstat per frame; a realpath only for links
                real, root = os.path.realpath(path), os.path.realpath(self.root)
                if os.path.commonpath([real, root]) != root:
                    raise FrameOutsideError(path, None, f"is a symlink to {real}, outside the Episode folder",
                                            "frames must be files inside the Episode; copy them in")
            return path.read_bytes()
        except OSError as exc:
            raise FrameError(path, None, f"cannot read: {exc.strerror or exc}") from exc

    def checked_frame(self, index: int, decode: bool = True) -> bytes:
        """The bytes of frame `index` once they are known to be a whole JPEG of the camera's size.

        Raises `FrameError` (unreadable, empty, not a JPEG, truncated, header or, with `decode`, data
        corrupt), `FrameSizeError` (another size than episode.json's camera) or `FrameOutsideError`.
        """
        data = self.frame_bytes(index)
        try:
            h, w = check_jpeg(data, decode=decode)
        except ImageError as exc:
            raise FrameError(self.frame_path(index), None, exc.reason, exc.hint) from exc
        cam = self.meta.camera
        if (w, h) != (cam.width, cam.height):
            err = FrameSizeError(self.frame_path(index), None, f"is {w}x{h}, episode.json's camera says {cam.width}x{cam.height}")
            err.size = (w, h)
            raise err
        return data


def _check_pose_arrays(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Raise `EpisodeError` naming the array that breaks the poses contract."""
    for name in POSE_ARRAYS:
        if name not in arrays:
            raise EpisodeError(path, name, "array missing", f"poses.npz needs {', '.join(POSE_ARRAYS)}")
    n = arrays["stamp_ns"].shape
    for name, arr in arrays.items():
        if arr.ndim != 1 or arr.shape != n:
            raise EpisodeError(path, name, f"shape {arr.shape}, expected {n} like stamp_ns")
    if arrays["stamp_ns"].dtype != np.int64:
        raise EpisodeError(path, "stamp_ns", f"dtype {arrays['stamp_ns'].dtype}, expected int64 nanoseconds")
    for name, kinds in (("x_m", "fi"), ("y_m", "fi"), ("yaw_rad", "fi"), ("frame_index", "i")):
        if name in arrays and arrays[name].dtype.kind not in kinds:
            raise EpisodeError(path, name, f"dtype {arrays[name].dtype}, expected {'integers' if kinds == 'i' else 'floats'}")
    if n[0] < 2:
        raise EpisodeError(path, "stamp_ns", f"{n[0]} pose(s): an episode needs at least 2")
    if not np.all(np.diff(arrays["stamp_ns"]) > 0):
        bad = int(np.argmax(np.diff(arrays["stamp_ns"]) <= 0))
        raise EpisodeError(path, "stamp_ns", f"not strictly increasing at index {bad + 1}")
    for name in ("x_m", "y_m", "yaw_rad"):
        if not np.all(np.isfinite(arrays[name])):
            bad = int(np.argmin(np.isfinite(arrays[name])))
            raise EpisodeError(path, name, f"non-finite value at index {bad}")


def write_episode(
    out_dir: Path,
    meta: EpisodeMeta,
    poses: PoseTrack,
    frames: Iterable[tuple[int, bytes | Path] | tuple[int, bytes | Path, dict[str, tuple[str, bytes]]]],
    *,
    overwrite: bool = False,
    finish: Callable[[EpisodeMeta], EpisodeMeta] | None = None,
) -> Path:
    """Write an Episode folder atomically.

    Args:
        out_dir: the Episode folder to create (its parent must exist).
        meta: metadata; counts and schema tag are filled in here.
        poses: the pose track ([T] arrays).
        frames: (stamp_ns, jpeg) in time order, streamed to disk one at a time; `jpeg` is the bytes, or
            the Path of a JPEG file on the same filesystem, which is moved into place (converters spool
            frames to files while reading a log, so nothing is copied twice). An item may carry a third
            element, per-frame sidecars `{folder: (suffix, bytes)}` written as `folder/{index:06d}{suffix}`
            beside `frames/` (the renderer's `depth/000000.npy` and `classes/000000.png`).
        overwrite: replace an existing folder.
        finish: called once every frame is written, returns the metadata to record (what only the frames
            tell, such as tags found while rendering them); the folder is still hidden then.

    Returns:
        `out_dir`.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise EpisodeError(out_dir, None, "exists already, not overwriting", "pass overwrite=True")
    arrays = {n: np.asarray(getattr(poses, n)) for n in POSE_ARRAYS}
    if poses.frame_index is not None:
        arrays["frame_index"] = np.asarray(poses.frame_index, dtype=np.int64)
    _check_pose_arrays(out_dir / "poses.npz", arrays)
    _check_meta(out_dir, meta, len(poses), 0)  # before any frame is moved: a bad record costs nothing
    tmp = out_dir.with_name(f".{out_dir.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "frames").mkdir(parents=True)
    try:
        stamps: list[int] = []
        for i, item in enumerate(frames):
            stamp, data = item[0], item[1]
            if stamps and stamp <= stamps[-1]:
                raise EpisodeError(out_dir, f"frames[{i}].stamp_ns", f"{stamp} not after previous {stamps[-1]}")
            dest = tmp / "frames" / f"{i:06d}.jpg"
            if isinstance(data, Path):
                os.replace(data, dest)
            else:
                dest.write_bytes(data)
            for folder, (suffix, blob) in (item[2] if len(item) > 2 else {}).items():
                if folder in RESERVED_NAMES or not folder.isidentifier():
                    raise EpisodeError(out_dir, f"frames[{i}]", f"sidecar folder '{folder}' is not allowed",
                                       f"use a plain name other than {', '.join(RESERVED_NAMES)}")
                (tmp / folder).mkdir(exist_ok=True)
                (tmp / folder / f"{i:06d}{suffix}").write_bytes(blob)
            stamps.append(int(stamp))
        if finish is not None:
            meta = finish(meta)
        rec = _check_meta(out_dir, meta, len(poses), len(stamps))
        _save_npz(tmp / "poses.npz", arrays)
        _save_npz(tmp / "frames.npz", {"stamp_ns": np.asarray(stamps, dtype=np.int64)})
        (tmp / "episode.json").write_text(json.dumps(rec, indent=1, sort_keys=True) + "\n")
    except BaseException:  # a refused record or a kill: no half-written folder stays behind
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out_dir.exists():
        shutil.rmtree(out_dir)
    tmp.rename(out_dir)
    return out_dir


def _check_meta(out_dir: Path, meta: EpisodeMeta, pose_count: int, frame_count: int) -> dict[str, Any]:
    """The episode.json record of `meta`, checked (schema and `record_problems`)."""
    if frame_count and (meta.camera.width < 1 or meta.camera.height < 1):
        raise EpisodeError(out_dir / "episode.json", "camera", "an Episode with frames needs the image width and height")
    rec = meta.to_json(pose_count=pose_count, frame_count=frame_count)
    check_record(EPISODE_SCHEMA, rec, out_dir / "episode.json")
    raise_record_problems(out_dir / "episode.json", rec)
    return rec


def _save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """np.savez with fixed zip timestamps, so the same arrays give the same bytes."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            with zf.open(info, "w") as fh:
                np.lib.format.write_array(fh, np.ascontiguousarray(arrays[name]), allow_pickle=False)


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except FileNotFoundError as exc:
        raise EpisodeError(path, None, "file missing") from exc
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise EpisodeError(path, None, f"cannot read: {exc}") from exc


def read_episode(root: Path) -> Episode:
    """Read and check an Episode folder; raises `EpisodeError`/`SchemaError` naming file and field."""
    root = Path(root)
    rec = read_json_record(root / "episode.json", EPISODE_SCHEMA, EpisodeError, "is this an Episode folder?")
    meta = EpisodeMeta.from_json(rec, root / "episode.json")  # checks what the schema does not say
    arrays = _load_npz(root / "poses.npz")
    _check_pose_arrays(root / "poses.npz", arrays)
    if arrays["stamp_ns"].shape[0] != rec["poses"]["count"]:
        raise EpisodeError(
            root / "poses.npz", "stamp_ns", f"{arrays['stamp_ns'].shape[0]} poses, episode.json says {rec['poses']['count']}"
        )
    fstamps = _load_npz(root / "frames.npz").get("stamp_ns")
    if fstamps is None:
        raise EpisodeError(root / "frames.npz", "stamp_ns", "array missing")
    if fstamps.ndim != 1 or fstamps.dtype != np.int64:
        raise EpisodeError(root / "frames.npz", "stamp_ns", f"{fstamps.dtype} of shape {fstamps.shape}, expected int64 [F]")
    if fstamps.shape[0] != rec["frames"]["count"]:
        raise EpisodeError(
            root / "frames.npz", "stamp_ns", f"{fstamps.shape[0]} frame stamps, episode.json says {rec['frames']['count']}"
        )
    if fstamps.shape[0] > 1 and not np.all(np.diff(fstamps) > 0):
        raise EpisodeError(root / "frames.npz", "stamp_ns", "frame stamps not strictly increasing")
    frames_dir = root / "frames"
    if frames_dir.is_symlink():
        real, top = os.path.realpath(frames_dir), os.path.realpath(root)
        if os.path.commonpath([real, top]) != top:
            raise FrameOutsideError(frames_dir, None, f"is a symlink to {real}, outside the Episode folder",
                                    "frames must be files inside the Episode; copy them in")
    n_files = sum(1 for _ in frames_dir.glob("*.jpg")) if frames_dir.is_dir() else 0
    if n_files != fstamps.shape[0]:
        raise EpisodeError(root / "frames", None, f"{n_files} JPEG files, frames.npz has {fstamps.shape[0]} stamps")
    poses = PoseTrack(
        stamp_ns=arrays["stamp_ns"],
        x_m=arrays["x_m"].astype(np.float64),
        y_m=arrays["y_m"].astype(np.float64),
        yaw_rad=arrays["yaw_rad"].astype(np.float64),
        frame_index=arrays.get("frame_index"),
    )
    return Episode(root=root, meta=meta, poses=poses, frame_stamp_ns=fstamps)


def find_episodes(paths: Iterable[Path]) -> list[Path]:
    """Episode folders under `paths` (each an Episode or a folder of them), sorted, deduplicated."""
    found: dict[Path, Path] = {}  # resolved -> as given (one folder named two ways counts once)
    for p in paths:
        p = Path(p)
        if (p / "episode.json").is_file():
            found.setdefault(p.resolve(), p)
        elif p.is_dir():
            for q in p.rglob("episode.json"):
                if not q.parent.name.startswith("."):
                    found.setdefault(q.parent.resolve(), q.parent)
        else:
            raise EpisodeError(p, None, "not an Episode folder or a folder of them")
    return sorted(found.values())
