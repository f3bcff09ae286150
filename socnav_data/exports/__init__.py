"""Exports: our datasets in other projects' training layouts (`lerobot`: LeRobot v3.0; `vint`: ViNT/GNM).

An export reads one of two inputs and streams it, one Episode (or one episode's samples) at a time:
  - a folder of **Episodes** (`episode.json` + frames + poses): every frame with a pose becomes one
    exported frame, its pose interpolated at the frame's own time (`PoseTrack.interpolate`);
  - a **samples dataset** (build_samples' output, `_manifest.json` of kind `sample.point_goal.v1`): every
    sample becomes one exported frame (its o_t), samples grouped by episode and in anchor order.

This module holds what both formats share: telling the inputs apart (`detect_input`), the frames of an
Episode (`episode_frames`), the rows of a samples dataset in export order (`sample_files`,
`scan_samples`, `iter_samples`), and the record of what an export wrote (`ExportResult`). The formats
live in `lerobot.py` and `vint.py`; the stage is `pipelines/export.py`.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from tqdm import tqdm

from ..episode import Episode, find_episodes, read_episode
from ..errors import EpisodeError, FrameError, NotASamplesDatasetError, ShardError
from ..io.shards import iter_row_groups, row_jpegs, table_columns
from ..manifest import MANIFEST_NAME, samples_manifest
from ..splits import SPLITS

FORMATS = ("lerobot", "vint")
InputKind = Literal["episodes", "samples"]


@dataclass
class ExportResult:
    """What an export wrote into its folder: the manifest's file records and counts.

    `frames` counts exported frames (LeRobot frames, ViNT images); `units` the LeRobot episodes or ViNT
    trajectories; `dropped` frames or samples left out, by reason; `skipped` whole source episodes, each
    {item, code, reason}; `stats` format-specific figures for the manifest.
    """

    files: list[dict[str, Any]] = field(default_factory=list)
    frames: int = 0
    units: int = 0
    episodes: int = 0
    by_split: Counter[str] = field(default_factory=Counter)
    by_dataset: Counter[str] = field(default_factory=Counter)
    by_family: Counter[str] = field(default_factory=Counter)
    dropped: Counter[str] = field(default_factory=Counter)
    skipped: list[dict[str, str]] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)

    def count(self, split: str, dataset: str, family: str, frames: int) -> None:
        self.frames += frames
        self.by_split[split] += frames
        self.by_dataset[dataset] += frames
        self.by_family[family] += frames

    def skip(self, item: str, code: str, reason: str) -> None:
        self.skipped.append({"item": item, "code": code, "reason": reason})


def readable_episodes(entries: list[dict[str, Any]], res: ExportResult, progress: bool
                      ) -> Iterator[tuple[dict[str, Any], Episode]]:
    """(entry, Episode) of each entry that reads and has frames; the others are counted skips in `res`
    (the Episode's own error code, or `episode_without_frames`)."""
    for e in tqdm(entries, desc="episodes", unit="episode", disable=None if progress else True, leave=False):
        try:
            ep = read_episode(Path(e["dir"]))
        except EpisodeError as exc:
            res.skip(e["id"], exc.code, exc.reason)
            continue
        if ep.frame_stamp_ns.shape[0] == 0:
            res.skip(ep.meta.id, "episode_without_frames", "no frames (odometry only): nothing to observe")
            continue
        yield e, ep


def detect_input(path: Path) -> InputKind:
    """Whether `path` is a samples dataset or Episodes (an Episode folder or a folder of them).

    Raises `NotASamplesDatasetError` naming the path, what it holds instead and what to point at when it
    is neither.
    """
    path = Path(path)
    hint = ("point socnav export at the --out of socnav build-samples, or at Episode folders "
            "(the --out of convert-logs, reconstruct or render)")
    if not path.is_dir():
        raise NotASamplesDatasetError(path, None, "does not exist or is not a folder", hint)
    try:
        samples_manifest(path)
        return "samples"
    except NotASamplesDatasetError as exc:
        why = exc.reason
    if find_episodes([path]):
        return "episodes"
    raise NotASamplesDatasetError(path, None, f"is neither a samples dataset ({why}) nor a folder of Episodes "
                                  "(no episode.json under it)", hint)


# -- Episodes -----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Frame:
    """One usable frame of an Episode: its index and time, its pose there (world frame), its JPEG bytes as stored."""

    index: int
    stamp_ns: int
    x_m: float
    y_m: float
    yaw_rad: float
    jpeg: bytes


def frame_poses(ep: Episode) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x_m, y_m, yaw_rad, ok) [F] at every frame's own time (the Episode's max_gap_s, no extrapolation)."""
    return ep.poses.interpolate(ep.frame_stamp_ns, ep.meta.max_gap_s)


def episode_frames(ep: Episode, dropped: Counter[str], decode: bool = True) -> Iterator[Frame]:
    """The frames of `ep` that have a pose and a whole JPEG of the camera's size, in time order.

    A frame without a pose (in a pose gap or outside the track) counts as `no_pose_at_frame` in `dropped`,
    a refused JPEG by its error code (`bad_frame`, `frame_size_mismatch`, `frame_outside_episode`);
    `decode` also decodes each JPEG strictly (as build-samples does). Reads one frame at a time.
    """
    x, y, yaw, ok = frame_poses(ep)
    for i in range(ep.frame_stamp_ns.shape[0]):
        if not ok[i]:
            dropped["no_pose_at_frame"] += 1
            continue
        try:
            data = ep.checked_frame(i, decode=decode)
        except FrameError as exc:
            dropped[exc.code] += 1
            continue
        yield Frame(i, int(ep.frame_stamp_ns[i]), float(x[i]), float(y[i]), float(yaw[i]), data)


def median_interval_ns(stamps: np.ndarray) -> int | None:
    """Median spacing of sorted stamps (ns), None for fewer than two."""
    return int(np.median(np.diff(stamps))) if stamps.shape[0] > 1 else None


# -- Samples ------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SampleEpisode:
    """One episode of a samples dataset as the first pass saw it: its id, split and number of rows."""

    episode_id: str
    split: str
    rows: int


@dataclass(frozen=True)
class SampleRow:
    """The fields of one sample row that exports use (robot frame at t: x forward, y left, metres)."""

    key: str
    episode_id: str
    family: str
    dataset: str
    split: str
    recording_id: str
    anchor_stamp_ns: int
    history_stamp_ns: np.ndarray  # [6] int64, slot 5 = t
    history_mask: np.ndarray  # [6] bool
    history_xy_m: np.ndarray  # [6, 2]
    history_yaw_rad: np.ndarray  # [6]
    future_mask: np.ndarray  # [5] bool
    future_xy_m: np.ndarray  # [5, 2]
    goal_xy_m: np.ndarray  # [2]
    image_width: int
    image_height: int
    jpeg: bytes  # o_t as stored in the shard


def sample_files(root: Path, manifest: dict[str, Any]) -> list[str]:
    """The shard files of a samples manifest in export order: by split (train, val, test), then family,
    then file name; build_samples writes each episode's rows contiguously within that order."""
    rank = {s: i for i, s in enumerate(SPLITS)}
    files = [f for f in manifest["files"] if f["path"].endswith(".parquet")]
    missing = [f["path"] for f in files if not (Path(root) / f["path"]).is_file()]
    if missing:
        raise ShardError(Path(root) / missing[0], None, f"listed in {MANIFEST_NAME} but missing"
                         + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""),
                         "rebuild the dataset with socnav build-samples, or check it with socnav validate")
    files.sort(key=lambda f: (rank.get(f.get("split", ""), len(rank)), f.get("family", ""), f["path"]))
    return [f["path"] for f in files]


def scan_samples(root: Path, files: list[str]) -> list[SampleEpisode]:
    """First, light pass (episode ids and anchor stamps only): every episode with its row count, in order.

    Raises `ShardError` when an episode's rows are not contiguous or not in increasing anchor order:
    exports stream the rows in the order build_samples writes them and never sort a whole dataset.
    """
    out: list[SampleEpisode] = []
    where: dict[str, str] = {}
    current, last_ns, rows, split = None, 0, 0, ""
    for rel in files:
        path = Path(root) / rel
        for table in iter_row_groups(path, columns=["episode_id", "anchor_stamp_ns", "split"]):
            ids = table.column("episode_id").to_pylist()
            stamps = table.column("anchor_stamp_ns").to_numpy()
            splits = table.column("split").to_pylist()
            for ep_id, stamp, sp in zip(ids, stamps, splits, strict=True):
                if ep_id != current:
                    if current is not None:
                        out.append(SampleEpisode(current, split, rows))
                    if ep_id in where:
                        raise ShardError(path, "episode_id", f"rows of episode '{ep_id}' are not contiguous (also in "
                                         f"{where[ep_id]})", "export reads rows in build-samples' order; rebuild the "
                                         "dataset with socnav build-samples")
                    where[ep_id] = rel
                    current, rows, split = ep_id, 0, sp
                elif int(stamp) <= last_ns:
                    raise ShardError(path, "anchor_stamp_ns", f"rows of episode '{ep_id}' are not in increasing "
                                     f"anchor order ({int(stamp)} after {last_ns})",
                                     "rebuild the dataset with socnav build-samples")
                last_ns = int(stamp)
                rows += 1
    if current is not None:
        out.append(SampleEpisode(current, split, rows))
    return out


def iter_samples(root: Path, files: list[str]) -> Iterator[SampleRow]:
    """Every row of the dataset in export order, one row group in memory at a time (o_t via `row_jpegs`)."""
    for rel in files:
        path = Path(root) / rel
        for table in iter_row_groups(path):
            cols = table_columns(table)
            for r in range(table.num_rows):
                jpeg = row_jpegs(cols, r)[5]
                if not jpeg:
                    raise ShardError(path, "o_t", f"row {cols['key'][r]} has no image at t (history slot 5)",
                                     "check the dataset with socnav validate")
                yield SampleRow(
                    key=cols["key"][r], episode_id=cols["episode_id"][r], family=cols["family"][r],
                    dataset=cols["dataset"][r], split=cols["split"][r], recording_id=cols["recording_id"][r],
                    anchor_stamp_ns=int(cols["anchor_stamp_ns"][r]), history_stamp_ns=cols["history_stamp_ns"][r],
                    history_mask=cols["history_mask"][r], history_xy_m=cols["history_xy_m"][r],
                    history_yaw_rad=cols["history_yaw_rad"][r], future_mask=cols["future_mask"][r],
                    future_xy_m=cols["future_xy_m"][r], goal_xy_m=cols["goal_xy_m"][r],
                    image_width=int(cols["image_width"][r]), image_height=int(cols["image_height"][r]), jpeg=bytes(jpeg))


def source_sample_period_ns(manifest: dict[str, Any]) -> int | None:
    """The anchor period build_samples used (its config's samples.sample_rate_hz), where recorded."""
    rate = manifest.get("config", {}).get("samples", {}).get("sample_rate_hz")
    return int(round(1e9 / rate)) if isinstance(rate, int | float) and rate > 0 else None


# -- Digests ------------------------------------------------------------------------------------------

def folder_digest(entries: list[tuple[str, str]]) -> str:
    """`manifest.tree_digest` of a flat folder from (file name, sha256) pairs, without reading it back."""
    h = hashlib.sha256()
    for name, sha in sorted(entries):
        h.update(name.encode() + b"\x00")
        h.update(sha.encode())
    return h.hexdigest()
