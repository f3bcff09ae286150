"""LeRobot v3.0 export: one LeRobot episode per source Episode, observations as `image` features.

Layout (LeRobot's `CODEBASE_VERSION = "v3.0"`, as `LeRobotDataset` reads it):

    meta/info.json                                  codebase_version, fps, totals, splits, paths, features
    meta/stats.json                                 per feature: min, max, mean, std, count, q01..q99
    meta/tasks.parquet                              task string (pandas index) -> task_index
    meta/episodes/chunk-000/file-000.parquet        one row per episode: length, tasks, data file, index
                                                    range, stats/{feature}/{stat}, source_* (our ids)
    data/chunk-{c:03d}/file-{f:03d}.parquet         one row per frame, episodes whole in one file

Images are `image` features (a Parquet struct {bytes, path}, as LeRobot stores them), holding the source
JPEG bytes unchanged. Not `video`: LeRobot decodes video frames at `timestamp` within `tolerance_s`
(1e-4 s) of a constant-rate stream, and our timestamps are the true (jittered) source times; video would
also re-encode every frame.

Mapping from a folder of **Episodes** (one LeRobot frame per Episode frame that has a pose and a whole JPEG):
    observation.images.front  the frame's JPEG                               [H, W, 3]
    observation.state         [x_m, y_m, yaw_rad] world frame at the frame's time (pose interpolation)
    action                    [dx_m, dy_m, dyaw_rad]: the next frame's pose in this frame's robot frame
                              (x forward, y left); zeros on the last frame
    next.done                 True on the last frame
    timestamp                 seconds since the episode's first exported frame, from the source stamps
From a **samples dataset** (one LeRobot frame per sample, by episode, in anchor order):
    observation.images.front  o_t
    observation.state         history_xy_m [6, 2] flattened (x, y per slot, t-5 .. t), then history_yaw_rad [6]
    observation.history_mask  history_mask as 0/1 floats                     [6]
    observation.goal          goal_xy_m                                      [2]
    action                    future_xy_m [5, 2] flattened (t+1 .. t+5)
    future_mask               future_mask as 0/1 floats (not `action*`: LeRobot would take it for an action)
    next.done                 True on the episode's last sample
    timestamp                 seconds since the episode's first anchor
Everything is in metres and radians, in the robot frame at t (samples) or the Episode's world frame
(Episodes). `fps` is an integer (LeRobot's info.fps): the median frame rate over Episodes, or the
samples' anchor rate. `task` is one string for every frame ("navigate to the point goal").
Stats follow LeRobot's `compute_episode_stats`: per episode exact over numbers, over up to ~100 evenly
spaced images (pixels / 255, shape [3, 1, 1]) for images; dataset stats aggregate them weighted by count.

Streams: frames are written in row groups of `row_group_rows`; one episode's numbers (not its images) are
held for its stats. All pyarrow.parquet writing of this format is in `_ParquetSink`.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import groupby
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from ..config import PositiveInt
from ..geometry import NS_PER_S, Pose2D, to_robot_frame
from ..io.jpeg import decode_rgb
from ..manifest import sha256_file
from . import (
    ExportResult,
    SampleRow,
    episode_frames,
    frame_poses,
    iter_samples,
    median_interval_ns,
    readable_episodes,
    scan_samples,
)

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_FILES_SIZE_IN_MB = 200  # LeRobot's default; recorded in info.json although no video is written
IMAGE_KEY = "observation.images.front"
DEFAULT_FEATURES: dict[str, dict[str, Any]] = {  # LeRobot adds these to every dataset, last
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
STATS = ("min", "max", "mean", "std", "count", *QUANTILES)
SOURCE_COLUMNS = ("source_episode_id", "source_dataset", "source_family", "source_recording_id", "source_split")
EPISODES_PER_ROW_GROUP = 64


@dataclass(frozen=True)
class LeRobotOptions:
    """LeRobot export parameters."""

    task: str = "navigate to the point goal"
    chunks_size: PositiveInt = 1000  # files per chunk folder (LeRobot's default)
    data_files_size_in_mb: PositiveInt = 100  # a data file is closed at the episode that takes it past this
    row_group_rows: PositiveInt = 256  # frames buffered before they are written: the memory bound


# -- features -----------------------------------------------------------------------------------------

def _vector(names: list[str], dtype: str = "float32") -> dict[str, Any]:
    return {"dtype": dtype, "shape": [len(names)], "names": names}


def _image(width: int, height: int) -> dict[str, Any]:
    return {"dtype": "image", "shape": [height, width, 3], "names": ["height", "width", "channels"]}


def episode_features(width: int, height: int) -> dict[str, dict[str, Any]]:
    """Features of an export from Episodes (see the module docstring)."""
    return {
        IMAGE_KEY: _image(width, height),
        "observation.state": _vector(["x_m", "y_m", "yaw_rad"]),
        "action": _vector(["dx_m", "dy_m", "dyaw_rad"]),
        "next.done": {"dtype": "bool", "shape": [1], "names": None},
        **DEFAULT_FEATURES,
    }


def _slots(prefix: str, offsets: range) -> list[str]:
    return [f"{prefix}_t{k:+d}" if k else f"{prefix}_t" for k in offsets]


def sample_features(width: int, height: int) -> dict[str, dict[str, Any]]:
    """Features of an export from a samples dataset (see the module docstring)."""
    past, future = range(-5, 1), range(1, 6)
    xy_past = [n for k in past for n in (_slots("x_m", range(k, k + 1)) + _slots("y_m", range(k, k + 1)))]
    xy_future = [n for k in future for n in (_slots("x_m", range(k, k + 1)) + _slots("y_m", range(k, k + 1)))]
    return {
        IMAGE_KEY: _image(width, height),
        "observation.state": _vector(xy_past + _slots("yaw_rad", past)),
        "observation.history_mask": _vector(_slots("valid", past)),
        "observation.goal": _vector(["x_m", "y_m"]),
        "action": _vector(xy_future),
        "future_mask": _vector(_slots("valid", future)),
        "next.done": {"dtype": "bool", "shape": [1], "names": None},
        **DEFAULT_FEATURES,
    }


def _arrow_type(ft: dict[str, Any]) -> pa.DataType:
    if ft["dtype"] == "image":
        return pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    scalar = pa.from_numpy_dtype(np.dtype(ft["dtype"]))
    return scalar if list(ft["shape"]) == [1] else pa.list_(scalar, int(np.prod(ft["shape"])))


def data_schema(features: dict[str, dict[str, Any]]) -> pa.Schema:
    """The Arrow schema of data/ files: one column per feature, as `datasets` casts LeRobot features
    (image: struct {bytes, path}; shape [1]: a scalar; shape [n]: a fixed-size list)."""
    return pa.schema([(k, _arrow_type(ft)) for k, ft in features.items()])


def _stats_type(ft: dict[str, Any], stat: str) -> pa.DataType:
    if stat == "count":
        return pa.list_(pa.int64())
    item = pa.bool_() if ft["dtype"] == "bool" and stat in ("min", "max") else pa.float64()
    if ft["dtype"] == "image":
        return pa.list_(pa.list_(pa.list_(item)))
    return pa.list_(item)


def episodes_schema(features: dict[str, dict[str, Any]]) -> pa.Schema:
    """The Arrow schema of meta/episodes/ files (LeRobot's columns, then our source ids)."""
    fields = [("episode_index", pa.int64()), ("tasks", pa.list_(pa.string())), ("length", pa.int64()),
              ("data/chunk_index", pa.int64()), ("data/file_index", pa.int64()),
              ("dataset_from_index", pa.int64()), ("dataset_to_index", pa.int64())]
    fields += [(f"stats/{k}/{s}", _stats_type(ft, s)) for k, ft in features.items() for s in STATS]
    fields += [(c, pa.string()) for c in SOURCE_COLUMNS]
    fields += [("meta/episodes/chunk_index", pa.int64()), ("meta/episodes/file_index", pa.int64())]
    return pa.schema(fields)


# -- stats --------------------------------------------------------------------------------------------

def sample_positions(length: int) -> list[int]:
    """LeRobot's `sample_indices`: the frames of an episode whose images its stats use."""
    if length <= 0:
        return []
    n = max(min(100, length), min(int(length**0.75), 10_000))
    return np.round(np.linspace(0, length - 1, n)).astype(int).tolist()


def _downsample(img: np.ndarray) -> np.ndarray:
    """LeRobot's `auto_downsample_height_width` for [H, W, 3] (sides below 300 px are kept)."""
    h, w = img.shape[:2]
    if max(w, h) < 300:
        return img
    step = int(w / 150) if w > h else int(h / 150)
    return img[::step, ::step]


def _hist_quantile(hist: np.ndarray, q: float) -> float:
    """np.quantile(..., method="linear") of uint8 values given their 256-bin histogram."""
    cum = np.cumsum(hist)
    pos = q * (cum[-1] - 1)
    lo, hi = math.floor(pos), math.ceil(pos)
    v_lo, v_hi = int(np.searchsorted(cum, lo, side="right")), int(np.searchsorted(cum, hi, side="right"))
    return v_lo + (pos - lo) * (v_hi - v_lo)


def image_stats(hist: np.ndarray, images: int) -> dict[str, np.ndarray]:
    """Per-channel stats [3, 1, 1] (pixels / 255) from per-channel histograms [3, 256] of `images` images."""
    v = np.arange(256, dtype=np.float64)
    n = hist.sum(axis=1)
    mean = (hist * v).sum(axis=1) / n
    var = (hist * (v[None, :] - mean[:, None]) ** 2).sum(axis=1) / n
    out = {
        "min": np.array([v[h > 0].min() for h in hist]), "max": np.array([v[h > 0].max() for h in hist]),
        "mean": mean, "std": np.sqrt(var),
        **{k: np.array([_hist_quantile(h, q) for h in hist]) for k, q in QUANTILES.items()},
    }
    stats = {k: (a / 255.0).reshape(3, 1, 1) for k, a in out.items()}
    stats["count"] = np.array([images], dtype=np.int64)
    return stats


def numeric_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """Stats over axis 0 of [N, d] values (d = 1 for scalar features), each of shape [d]."""
    v = values.astype(np.float64)
    out = {"min": v.min(0), "max": v.max(0), "mean": v.mean(0), "std": v.std(0),
           "count": np.array([v.shape[0]], dtype=np.int64)}
    out.update({k: np.quantile(v, q, axis=0) for k, q in QUANTILES.items()})
    return out


class RunningStats:
    """Dataset stats from episode stats, as LeRobot's `aggregate_feature_stats` (count-weighted mean,
    pooled variance, min of mins, max of maxes, count-weighted quantiles), one episode at a time."""

    def __init__(self) -> None:
        self.n = 0
        self.mean: np.ndarray | None = None
        self.m2: np.ndarray | None = None
        self.lo: np.ndarray | None = None
        self.hi: np.ndarray | None = None
        self.qsum: dict[str, np.ndarray] = {}

    def add(self, s: dict[str, np.ndarray]) -> None:
        nb = int(s["count"][0])
        if nb == 0:
            return
        if self.mean is None:
            self.n, self.mean, self.m2 = nb, s["mean"].copy(), s["std"] ** 2 * nb
            self.lo, self.hi = s["min"].copy(), s["max"].copy()
            self.qsum = {k: s[k] * nb for k in QUANTILES}
            return
        assert self.m2 is not None and self.lo is not None and self.hi is not None
        tot = self.n + nb
        delta = s["mean"] - self.mean
        self.mean = self.mean + delta * (nb / tot)
        self.m2 = self.m2 + s["std"] ** 2 * nb + delta**2 * (self.n * nb / tot)
        self.lo, self.hi = np.minimum(self.lo, s["min"]), np.maximum(self.hi, s["max"])
        for k in QUANTILES:
            self.qsum[k] = self.qsum[k] + s[k] * nb
        self.n = tot

    def result(self) -> dict[str, np.ndarray]:
        assert self.mean is not None and self.m2 is not None and self.lo is not None and self.hi is not None
        out = {"min": self.lo, "max": self.hi, "mean": self.mean, "std": np.sqrt(self.m2 / self.n),
               "count": np.array([self.n], dtype=np.int64)}
        out.update({k: v / self.n for k, v in self.qsum.items()})
        return out


def _stats_json(ft: dict[str, Any], s: dict[str, np.ndarray]) -> dict[str, Any]:
    """A feature's stats as JSON-ready lists (min/max of a bool feature as booleans)."""
    out = {k: v.tolist() for k, v in s.items()}
    if ft["dtype"] == "bool":
        out["min"], out["max"] = [bool(x) for x in s["min"]], [bool(x) for x in s["max"]]
    return out


# -- writing ------------------------------------------------------------------------------------------

class _ParquetSink:
    """A Parquet file written one table at a time (the format's one user of pyarrow.parquet)."""

    def __init__(self, path: Path, schema: pa.Schema) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.rows = 0
        self.bytes_written = 0  # Arrow bytes handed over: the deterministic size estimate for rotation
        self._writer = pq.ParquetWriter(path, schema, compression="snappy", use_dictionary=False)

    def write(self, table: pa.Table) -> None:
        self._writer.write_table(table)
        self.rows += table.num_rows
        self.bytes_written += table.nbytes

    def close(self) -> None:
        self._writer.close()


def write_tasks(path: Path, tasks: list[str]) -> None:
    """meta/tasks.parquet as pandas writes `DataFrame({"task_index": ...}, index=tasks)`: LeRobot reads
    it with `pd.read_parquet`, the task strings becoming the index (its pandas metadata says so)."""
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
                     "metadata": None},
                    {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object",
                     "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    schema = pa.schema([("task_index", pa.int64()), ("__index_level_0__", pa.string())],
                       metadata={b"pandas": json.dumps(pandas_meta).encode()})
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()),
                      "__index_level_0__": pa.array(tasks, pa.string())}, schema=schema)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path, compression="snappy")


def _next_file(chunk: int, file: int, chunks_size: int) -> tuple[int, int]:
    """LeRobot's `update_chunk_file_indices`."""
    return (chunk + 1, 0) if file == chunks_size - 1 else (chunk, file + 1)


@dataclass
class _Episode:
    index: int
    length_hint: int
    source: dict[str, str]
    start_ns: int | None = None
    frames: int = 0


class LeRobotWriter:
    """Writes a LeRobot v3.0 dataset under `root`, one episode at a time.

        w = LeRobotWriter(root, features, opts)
        w.begin_episode(source_ids, length_hint); w.add(values, stamp_ns) ...; w.end_episode()
        files = w.finish(fps, robot_type, splits)

    `values` maps every non-default feature to its value (the image as JPEG bytes). Frames are buffered
    `row_group_rows` at a time; an episode's numbers are kept for its stats until `end_episode`.
    """

    def __init__(self, root: Path, features: dict[str, dict[str, Any]], opts: LeRobotOptions) -> None:
        self.root, self.features, self.opts = Path(root), features, opts
        self.schema = data_schema(features)
        self.meta_schema = episodes_schema(features)
        self.total_frames = 0
        self.episodes = 0
        self._data: _ParquetSink | None = None
        self._data_at = (0, 0)
        self._meta: _ParquetSink | None = None
        self._meta_at = (0, 0)
        self._meta_rows: list[dict[str, Any]] = []
        self._rows: list[dict[str, Any]] = []
        self._ep: _Episode | None = None
        self._numbers: dict[str, list[Any]] = {}
        self._hist = np.zeros((3, 256), np.int64)
        self._sampled = 0
        self._sample_at: set[int] = set()
        self._running = {k: RunningStats() for k in features}
        self._files: list[dict[str, Any]] = []

    # episodes
    def begin_episode(self, source: dict[str, str], length_hint: int) -> None:
        """Open an episode whose frames follow; `length_hint` (its expected frame count) picks the images
        its stats decode and whether it still fits the current data file."""
        assert self._ep is None, "end_episode first"
        self._rotate_data(length_hint)
        self._ep = _Episode(self.episodes, length_hint, source)
        self._numbers = {k: [] for k, ft in self.features.items() if ft["dtype"] != "image"}
        self._hist[:] = 0
        self._sampled = 0
        self._sample_at = set(sample_positions(length_hint))

    def add(self, values: dict[str, Any], stamp_ns: int) -> None:
        """One frame of the open episode (`stamp_ns`: its source time)."""
        ep = self._ep
        assert ep is not None, "begin_episode first"
        if ep.start_ns is None:
            ep.start_ns = stamp_ns
        row = dict(values)
        row.update(timestamp=np.float32((stamp_ns - ep.start_ns) / NS_PER_S), frame_index=ep.frames,
                   episode_index=ep.index, index=self.total_frames, task_index=0)
        for k in self._numbers:
            self._numbers[k].append(row[k])
        if ep.frames in self._sample_at:
            img = _downsample(decode_rgb(row[IMAGE_KEY]))
            for c in range(3):
                self._hist[c] += np.bincount(img[..., c].ravel(), minlength=256)
            self._sampled += 1
        row[IMAGE_KEY] = {"bytes": row[IMAGE_KEY], "path": f"frame-{ep.frames:06d}.jpg"}
        self._rows.append(row)
        ep.frames += 1
        self.total_frames += 1
        if len(self._rows) >= self.opts.row_group_rows:
            self._flush_rows()

    def end_episode(self) -> int:
        """Close the open episode; returns its frame count (an episode without frames leaves no trace)."""
        ep = self._ep
        assert ep is not None, "begin_episode first"
        self._flush_rows()
        self._ep = None
        if ep.frames == 0:
            return 0
        stats: dict[str, dict[str, np.ndarray]] = {}
        for k, ft in self.features.items():
            if ft["dtype"] == "image":
                stats[k] = image_stats(self._hist, self._sampled) if self._sampled else _empty_image_stats()
            else:
                stats[k] = numeric_stats(np.asarray(self._numbers[k], dtype=np.float64).reshape(ep.frames, -1))
            self._running[k].add(stats[k])
        chunk, file = self._data_at
        row: dict[str, Any] = {
            "episode_index": ep.index, "tasks": [self.opts.task], "length": ep.frames,
            "data/chunk_index": chunk, "data/file_index": file,
            "dataset_from_index": self.total_frames - ep.frames, "dataset_to_index": self.total_frames,
        }
        for k, ft in self.features.items():
            js = _stats_json(ft, stats[k])
            row.update({f"stats/{k}/{s}": js[s] for s in STATS})
        row.update({c: ep.source.get(c, "") for c in SOURCE_COLUMNS})
        self._meta_rows.append(row)
        if len(self._meta_rows) >= EPISODES_PER_ROW_GROUP:
            self._flush_meta()
        self.episodes += 1
        return ep.frames

    def finish(self, fps: int, robot_type: str, splits: dict[str, str]) -> list[dict[str, Any]]:
        """Write the remaining files and meta/; returns the manifest records of every file written."""
        assert self._ep is None, "end_episode first"
        self._close_data()
        self._flush_meta()
        self._close_meta()
        write_tasks(self.root / "meta" / "tasks.parquet", [self.opts.task])
        self._record("meta/tasks.parquet", 1)
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": robot_type,
            "total_episodes": self.episodes,
            "total_frames": self.total_frames,
            "total_tasks": 1,
            "chunks_size": self.opts.chunks_size,
            "data_files_size_in_mb": self.opts.data_files_size_in_mb,
            "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
            "fps": int(fps),
            "splits": splits,
            "data_path": DATA_PATH,
            "video_path": None,
            "features": self.features,
        }
        _write_json(self.root / "meta" / "info.json", info)
        self._record("meta/info.json", 0)
        stats = {k: _stats_json(ft, self._running[k].result()) for k, ft in self.features.items()
                 if self._running[k].n > 0}
        _write_json(self.root / "meta" / "stats.json", stats)
        self._record("meta/stats.json", 0)
        return sorted(self._files, key=lambda f: f["path"])

    def abort(self) -> None:
        """Close open files after a failure (the staging folder is then removed by the caller)."""
        for sink in (self._data, self._meta):
            if sink is not None:
                sink.close()
        self._data = self._meta = None

    # files
    def _rotate_data(self, length_hint: int) -> None:
        sink = self._data
        if sink is not None and sink.rows:
            per_frame = sink.bytes_written / sink.rows
            if sink.bytes_written + per_frame * length_hint >= self.opts.data_files_size_in_mb * 2**20:
                self._close_data()
                self._data_at = _next_file(*self._data_at, self.opts.chunks_size)
        if self._data is None:
            rel = DATA_PATH.format(chunk_index=self._data_at[0], file_index=self._data_at[1])
            self._data = _ParquetSink(self.root / rel, self.schema)

    def _close_data(self) -> None:
        if self._data is not None:
            self._data.close()
            if self._data.rows:
                self._record(self._data.path.relative_to(self.root).as_posix(), self._data.rows)
            else:
                self._data.path.unlink()
            self._data = None

    def _flush_rows(self) -> None:
        if not self._rows:
            return
        assert self._data is not None
        cols = {k: [r[k] for r in self._rows] for k in self.features}
        arrays = [_column(cols[k], self.features[k], self.schema.field(k).type) for k in self.features]
        self._data.write(pa.Table.from_arrays(arrays, schema=self.schema))
        self._rows = []

    def _flush_meta(self) -> None:
        if not self._meta_rows:
            return
        if self._meta is None:
            rel = EPISODES_PATH.format(chunk_index=self._meta_at[0], file_index=self._meta_at[1])
            self._meta = _ParquetSink(self.root / rel, self.meta_schema)
        chunk, file = self._meta_at
        for r in self._meta_rows:
            r["meta/episodes/chunk_index"], r["meta/episodes/file_index"] = chunk, file
        self._meta.write(pa.Table.from_pylist(self._meta_rows, schema=self.meta_schema))
        self._meta_rows = []
        if self._meta.bytes_written >= self.opts.data_files_size_in_mb * 2**20:
            self._close_meta()
            self._meta_at = _next_file(chunk, file, self.opts.chunks_size)

    def _close_meta(self) -> None:
        if self._meta is not None:
            self._meta.close()
            self._record(self._meta.path.relative_to(self.root).as_posix(), self._meta.rows)
            self._meta = None

    def _record(self, rel: str, samples: int) -> None:
        path = self.root / rel
        self._files.append({"path": rel, "sha256": sha256_file(path), "bytes": path.stat().st_size, "samples": samples})


def _write_json(path: Path, obj: Any) -> None:
    """JSON in the dict's own order (features as LeRobot lists them: the defaults last), as LeRobot's
    `write_json` indents it; the staging folder makes it atomic."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=4, ensure_ascii=False) + "\n")


def _empty_image_stats() -> dict[str, np.ndarray]:
    zeros = np.zeros((3, 1, 1))
    return {**{k: zeros for k in STATS if k != "count"}, "count": np.array([0], dtype=np.int64)}


def _column(values: list[Any], ft: dict[str, Any], typ: pa.DataType) -> pa.Array:
    """One data column from the rows' values."""
    if ft["dtype"] == "image":
        return pa.StructArray.from_arrays([pa.array([v["bytes"] for v in values], pa.binary()),
                                           pa.array([v["path"] for v in values], pa.string())], names=["bytes", "path"])
    dtype = np.dtype(ft["dtype"])
    flat = np.asarray(values, dtype=dtype).reshape(-1)
    if pa.types.is_fixed_size_list(typ):
        return pa.FixedSizeListArray.from_arrays(pa.array(flat, typ.value_type), typ.list_size)
    return pa.array(flat, typ)


def split_ranges(splits: list[str]) -> dict[str, str]:
    """info.json `splits` ("start:end" episode ranges) from each episode's split, episodes in split order."""
    out: dict[str, str] = {}
    for name, group in groupby(enumerate(splits), key=lambda t: t[1]):
        idx = [i for i, _ in group]
        if name in out:  # not contiguous: LeRobot's ranges cannot say it
            return {}
        out[name] = f"{idx[0]}:{idx[-1] + 1}"
    return out


def _robot_type(families: set[str]) -> str:
    return f"socnav_{next(iter(families))}" if len(families) == 1 else "socnav_mixed"


# -- the two inputs -----------------------------------------------------------------------------------

def export_episodes(entries: list[dict[str, Any]], out: Path, opts: LeRobotOptions, *, decode: bool = True,
                    progress: bool = True) -> ExportResult:
    """Episodes -> a LeRobot dataset in `out` (an empty staging folder).

    `entries`: {dir, id, split} per Episode, in export order (split, then id). An Episode that cannot be
    read, has no frames, no usable frame or another image size than the first is a counted skip.
    """
    res = ExportResult()
    writer: LeRobotWriter | None = None
    size: tuple[int, int] | None = None
    rates: list[float] = []
    splits: list[str] = []
    families: set[str] = set()
    try:
        for e, ep in readable_episodes(entries, res, progress):
            m = ep.meta
            cam = (m.camera.width, m.camera.height)
            if size is not None and cam != size:
                res.skip(m.id, "image_size_mismatch", f"frames are {cam[0]}x{cam[1]}, the dataset's {size[0]}x{size[1]} "
                         "(a LeRobot image feature has one shape)")
                continue
            if writer is None:
                size = cam
                writer = LeRobotWriter(out, episode_features(*cam), opts)
            source = {"source_episode_id": m.id, "source_dataset": m.dataset, "source_family": m.family,
                      "source_recording_id": m.recording_id, "source_split": e["split"]}
            writer.begin_episode(source, int(frame_poses(ep)[3].sum()))
            dropped: Counter[str] = Counter()
            n = _write_episode_frames(writer, episode_frames(ep, dropped, decode))
            writer.end_episode()
            res.dropped.update(dropped)
            if n == 0:
                res.skip(m.id, "no_usable_frame", "no frame has both a pose and a whole JPEG ("
                         + ", ".join(f"{k}={v}" for k, v in sorted(dropped.items())) + ")")
                continue
            interval = median_interval_ns(ep.frame_stamp_ns)
            if interval:
                rates.append(NS_PER_S / interval)
            splits.append(e["split"])
            families.add(m.family)
            res.count(e["split"], m.dataset, m.family, n)
            res.units += 1
            res.episodes += 1
        if writer is not None and res.units:
            fps = max(1, round(float(np.median(rates)))) if rates else 1
            res.files = writer.finish(fps, _robot_type(families), split_ranges(splits))
            res.stats = {"fps": fps, "fps_median_hz": round(float(np.median(rates)), 4) if rates else None,
                         "image_size": list(size) if size else None}
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    return res


def _write_episode_frames(writer: LeRobotWriter, frames: Iterator[Any]) -> int:
    """Write an Episode's frames; each frame's action needs the next one (a one-frame look-ahead)."""
    n = 0
    prev = next(frames, None)
    while prev is not None:
        nxt = next(frames, None)
        if nxt is None:
            action, done = np.zeros(3, np.float32), True
        else:
            dx, dy, dyaw = to_robot_frame(Pose2D(prev.x_m, prev.y_m, prev.yaw_rad), np.array([nxt.x_m]),
                                          np.array([nxt.y_m]), np.array([nxt.yaw_rad]))
            assert dyaw is not None
            action, done = np.array([dx[0], dy[0], dyaw[0]], np.float32), False
        writer.add({IMAGE_KEY: prev.jpeg, "observation.state": np.array([prev.x_m, prev.y_m, prev.yaw_rad], np.float32),
                    "action": action, "next.done": done}, prev.stamp_ns)
        n += 1
        prev = nxt
    return n


def sample_values(row: SampleRow, last: bool) -> dict[str, Any]:
    """One LeRobot frame's values from one sample row (see the module docstring)."""
    return {
        IMAGE_KEY: row.jpeg,
        "observation.state": np.concatenate([row.history_xy_m.reshape(-1), row.history_yaw_rad]).astype(np.float32),
        "observation.history_mask": row.history_mask.astype(np.float32),
        "observation.goal": row.goal_xy_m.astype(np.float32),
        "action": row.future_xy_m.reshape(-1).astype(np.float32),
        "future_mask": row.future_mask.astype(np.float32),
        "next.done": last,
    }


def export_samples(root: Path, files: list[str], out: Path, opts: LeRobotOptions, *, period_ns: int | None,
                   progress: bool = True) -> ExportResult:
    """A samples dataset -> a LeRobot dataset in `out` (an empty staging folder).

    `files`: the shards in export order (`sample_files`); `period_ns`: the anchor period build_samples
    used (fps), else the median anchor spacing. An episode of another image size than the first is a
    counted skip.
    """
    res = ExportResult()
    plan = scan_samples(root, files)
    writer: LeRobotWriter | None = None
    size: tuple[int, int] | None = None
    gaps: list[int] = []
    splits: list[str] = []
    families: set[str] = set()
    bar = tqdm(total=sum(p.rows for p in plan), desc="samples", unit="sample", disable=None if progress else True,
               leave=False)
    try:
        episodes = iter(plan)
        for ep_id, rows in groupby(iter_samples(root, files), key=lambda r: r.episode_id):
            info = next(episodes)
            assert info.episode_id == ep_id
            first = next(rows)
            if size is not None and (first.image_width, first.image_height) != size:
                res.skip(ep_id, "image_size_mismatch", f"images are {first.image_width}x{first.image_height}, the "
                         f"dataset's {size[0]}x{size[1]} (a LeRobot image feature has one shape)")
                res.dropped["image_size_mismatch"] += info.rows
                bar.update(info.rows)
                for _ in rows:
                    pass
                continue
            if writer is None:
                size = (first.image_width, first.image_height)
                writer = LeRobotWriter(out, sample_features(*size), opts)
            writer.begin_episode({"source_episode_id": ep_id, "source_dataset": first.dataset,
                                  "source_family": first.family, "source_recording_id": first.recording_id,
                                  "source_split": first.split}, info.rows)
            row, prev_ns, n = first, None, 0
            for nxt in _with_end(rows):
                writer.add(sample_values(row, nxt is None), row.anchor_stamp_ns)
                if prev_ns is not None:
                    gaps.append(row.anchor_stamp_ns - prev_ns)
                prev_ns, n = row.anchor_stamp_ns, n + 1
                if nxt is None:
                    break
                row = nxt
            writer.end_episode()
            bar.update(n)
            splits.append(first.split)
            families.add(first.family)
            res.count(first.split, first.dataset, first.family, n)
            res.units += 1
            res.episodes += 1
        if writer is not None and res.units:
            period = period_ns or (int(np.median(gaps)) if gaps else NS_PER_S)
            fps = max(1, round(NS_PER_S / period))
            res.files = writer.finish(fps, _robot_type(families), split_ranges(splits))
            res.stats = {"fps": fps, "image_size": list(size) if size else None}
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    finally:
        bar.close()
    return res


def _with_end(rows: Iterator[SampleRow]) -> Iterator[SampleRow | None]:
    """The rows after the first, then None (the loop above needs to know which row is the last)."""
    yield from rows
    yield None
