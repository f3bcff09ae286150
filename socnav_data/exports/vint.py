"""ViNT/GNM export: visualnav-transformer's training layout, so its `train.py` trains on our data.

    {traj}/0.jpg, 1.jpg, ...        frames renumbered from 0, the source JPEG bytes unchanged
    {traj}/traj_data.pkl            {"position": float64 [N, 2], "yaw": float64 [N], "stamp_ns": int64 [N]}
    _splits/{train,val,test}/traj_names.txt   one trajectory name a line (their data_split layout)
    _data_config.yaml               {dataset_name: {metric_waypoint_spacing: mean metres between frames}}

Their loader (vint_train/data/vint_dataset.py) opens `{data_folder}/{traj}/{i}.jpg` for i < len(position)
and reads `traj_data["position"]` and `traj_data["yaw"]` (metres, radians; `to_local_coords` turns them
into waypoints in the frame at t); `stamp_ns` is ours (their loader ignores it). `_splits` and the other
underscore names cannot clash with a trajectory (Episode ids start with a letter or digit). The pickle is
protocol 4 of a plain dict of numpy arrays, written so that NumPy 1.x loads it too (their environment is
Python 3.8; see `_PortablePickler`): the same trajectory gives the same bytes.

ViNT counts time in frames (`waypoint_spacing`), so a trajectory is a run of evenly spaced frames: a
hole longer than `max_gap_factor` times the nominal spacing (an Episode's median frame interval, the
samples' anchor period), or a frame without a pose or a whole JPEG, ends it and the next run starts
another. An Episode (or a samples episode) with one run gives the trajectory `{episode_id}`; with more,
`{episode_id}_{k}` (k = 0, 1, ...; a number another episode's trajectory holds is passed over). Runs
shorter than `min_frames` are dropped (counted).

From **Episodes**: position and yaw are the Episode's world-frame pose at each frame's own time.
From a **samples dataset**: one frame per sample (its o_t). Poses are chained: sample k+1 holds sample k's
anchor pose in its own robot frame (the history slot whose stamp is sample k's anchor stamp), so
T_{k+1} = T_k * inverse(that relative pose), starting from the identity: positions equal the Episode's
poses at the anchor times up to one rigid transform per trajectory. A sample with no such slot starts a
new trajectory. Splits: the samples' own; from Episodes, by recording (`SplitSpec`, as build-samples).
"""

from __future__ import annotations

import hashlib
import io
import math
import pickle
import shutil
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import groupby
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import yaml
from annotated_types import Gt
from tqdm import tqdm

from ..config import PositiveInt
from ..geometry import wrap_angle
from ..splits import SPLITS
from . import ExportResult, Frame, SampleRow, episode_frames, folder_digest, iter_samples, median_interval_ns, readable_episodes

SPLITS_DIR = "_splits"
DATA_CONFIG = "_data_config.yaml"
PICKLE_PROTOCOL = 4


@dataclass(frozen=True)
class VintOptions:
    """ViNT export parameters."""

    dataset_name: Annotated[str, Gt("")] = "socnav"  # the key of `_data_config.yaml` (their data_config.yaml)
    min_frames: PositiveInt = 2  # shorter runs are dropped (short_trajectory)
    max_gap_factor: Annotated[float, Gt(1.0)] = 1.5  # a hole longer than this x the nominal spacing splits a run


class _PortablePickler(pickle.Pickler):
    """Pickles arrays as `numpy.array(nested list, dtype)`, which NumPy 1.x loads as well as 2.x: NumPy 2's
    own array pickles name `numpy._core.multiarray`, which NumPy 1.x lacks (numpy/numpy#28340), and
    visualnav-transformer's environment is Python 3.8, so NumPy <= 1.24. Values round-trip exactly
    (floats are pickled as 8-byte doubles)."""

    def reducer_override(self, obj: Any) -> Any:
        if isinstance(obj, np.ndarray):
            return np.array, (obj.tolist(), obj.dtype.str)
        return NotImplemented


def traj_data_bytes(position: np.ndarray, yaw: np.ndarray, stamp_ns: np.ndarray) -> bytes:
    """The bytes of a traj_data.pkl (deterministic: protocol 4, fixed key order, portable arrays)."""
    data = {"position": np.asarray(position, dtype=np.float64).reshape(-1, 2),
            "yaw": np.asarray(yaw, dtype=np.float64).reshape(-1),
            "stamp_ns": np.asarray(stamp_ns, dtype=np.int64).reshape(-1)}
    buf = io.BytesIO()
    _PortablePickler(buf, protocol=PICKLE_PROTOCOL).dump(data)
    return buf.getvalue()


class _Run:
    """One trajectory folder being written: frames as they come, traj_data.pkl at `close`."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        folder.mkdir(parents=True)
        self.files: list[tuple[str, str]] = []  # (name, sha256) for the folder digest
        self.bytes = 0
        self.xy: list[tuple[float, float]] = []
        self.yaw: list[float] = []
        self.stamps: list[int] = []

    def __len__(self) -> int:
        return len(self.stamps)

    def add(self, jpeg: bytes, x: float, y: float, yaw: float, stamp_ns: int) -> None:
        self._write(f"{len(self.stamps)}.jpg", jpeg)
        self.xy.append((x, y))
        self.yaw.append(yaw)
        self.stamps.append(stamp_ns)

    def close(self) -> float:
        """Write traj_data.pkl; returns the run's path length (metres)."""
        pos = np.array(self.xy, dtype=np.float64).reshape(-1, 2)
        self._write("traj_data.pkl", traj_data_bytes(pos, np.array(self.yaw), np.array(self.stamps)))
        return float(np.hypot(*np.diff(pos, axis=0).T).sum()) if len(pos) > 1 else 0.0

    def _write(self, name: str, data: bytes) -> None:
        (self.folder / name).write_bytes(data)
        self.files.append((name, hashlib.sha256(data).hexdigest()))
        self.bytes += len(data)


class _Trajectories:
    """The ViNT trajectories of one source episode: runs `{id}_{k}`, renamed `{id}` when there is one."""

    def __init__(self, root: Path, episode_id: str, split: str, opts: VintOptions, res: ExportResult,
                 names: dict[str, list[str]], totals: list[float]) -> None:
        self.root, self.id, self.split, self.opts, self.res = root, episode_id, split, opts, res
        self.names, self.totals = names, totals  # shared across episodes: names per split, [path m, steps]
        self.kept: list[tuple[str, _Run]] = []
        self.run: _Run | None = None
        self.k = 0  # the next run's number

    def add(self, jpeg: bytes, x: float, y: float, yaw: float, stamp_ns: int) -> None:
        if self.run is None:
            while (self.root / f"{self.id}_{self.k}").exists():  # another episode's trajectory (id "x_0")
                self.k += 1
            self.run = _Run(self.root / f"{self.id}_{self.k}")
        self.run.add(jpeg, x, y, yaw, stamp_ns)

    def cut(self) -> None:
        """End the current run (the next frame starts another)."""
        run, self.run = self.run, None
        if run is None:
            return
        if len(run) < self.opts.min_frames:
            self.res.dropped["short_trajectory"] += len(run)
            shutil.rmtree(run.folder)
            return
        length = run.close()
        self.totals[0] += length
        self.totals[1] += len(run) - 1
        self.kept.append((run.folder.name, run))
        self.k += 1

    def finish(self, dataset: str, family: str) -> list[dict[str, Any]]:
        """Close the last run, name the runs, count them; returns their manifest records."""
        self.cut()
        if len(self.kept) == 1 and not (self.root / self.id).exists():
            run = self.kept[0][1]
            run.folder = run.folder.rename(self.root / self.id)
            self.kept = [(self.id, run)]
        out = []
        for name, run in self.kept:
            self.names[self.split].append(name)
            out.append({"path": name, "sha256": folder_digest(run.files), "bytes": run.bytes, "samples": len(run)})
            self.res.count(self.split, dataset, family, len(run))
            self.res.units += 1
        return out


def _finish_dataset(root: Path, res: ExportResult, names: dict[str, list[str]], totals: list[float],
                    opts: VintOptions, traj_files: list[dict[str, Any]]) -> None:
    """Write the split lists and the data config; fill `res.files` and `res.stats`."""
    files = list(traj_files)
    for split in SPLITS:
        rel = f"{SPLITS_DIR}/{split}/traj_names.txt"
        text = "".join(f"{n}\n" for n in names[split])
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
        files.append({"path": rel, "sha256": hashlib.sha256(text.encode()).hexdigest(), "bytes": len(text.encode()),
                      "samples": len(names[split])})
    spacing = round(totals[0] / totals[1], 4) if totals[1] else 0.0
    text = yaml.safe_dump({opts.dataset_name: {"metric_waypoint_spacing": spacing}}, sort_keys=True)
    (root / DATA_CONFIG).write_text(text)
    files.append({"path": DATA_CONFIG, "sha256": hashlib.sha256(text.encode()).hexdigest(),
                  "bytes": len(text.encode()), "samples": 0})
    res.files = sorted(files, key=lambda f: f["path"])
    res.stats = {"trajectories": res.units, "metric_waypoint_spacing": spacing,
                 "trajectories_by_split": {s: len(names[s]) for s in SPLITS}}


def _gap_limit(nominal_ns: int | None, opts: VintOptions) -> float:
    return math.inf if not nominal_ns else opts.max_gap_factor * nominal_ns


def export_episodes(entries: list[dict[str, Any]], out: Path, opts: VintOptions, *, decode: bool = True,
                    progress: bool = True) -> ExportResult:
    """Episodes -> ViNT trajectories in `out` (an empty staging folder).

    `entries`: {dir, id, split} per Episode in export order. An Episode that cannot be read or has no
    frames is a counted skip; frames without a pose or a whole JPEG are dropped and cut the run.
    """
    res = ExportResult()
    names: dict[str, list[str]] = {s: [] for s in SPLITS}
    totals = [0.0, 0.0]
    traj_files: list[dict[str, Any]] = []
    breaks = 0
    for e, ep in readable_episodes(entries, res, progress):
        m = ep.meta
        limit = _gap_limit(median_interval_ns(ep.frame_stamp_ns), opts)
        trajs = _Trajectories(out, m.id, e["split"], opts, res, names, totals)
        dropped: Counter[str] = Counter()
        prev: Frame | None = None
        for f in episode_frames(ep, dropped, decode):
            if prev is not None and (f.index != prev.index + 1 or f.stamp_ns - prev.stamp_ns > limit):
                breaks += 1
                trajs.cut()
            trajs.add(f.jpeg, f.x_m, f.y_m, f.yaw_rad, f.stamp_ns)
            prev = f
        res.dropped.update(dropped)
        files = trajs.finish(m.dataset, m.family)
        if not files:
            why = ", ".join(f"{k}={v}" for k, v in sorted(dropped.items())) or f"runs shorter than {opts.min_frames} frames"
            res.skip(m.id, "no_trajectory", f"no run of usable frames ({why})")
            continue
        traj_files += files
        res.episodes += 1
    _finish_dataset(out, res, names, totals, opts, traj_files)
    res.stats["runs_cut"] = breaks
    return res


@dataclass
class _Chain:
    """The last sample of a chain: its anchor time and pose in the chain's frame."""

    anchor_ns: int
    x: float
    y: float
    yaw: float


def link_slot(row: SampleRow, prev_anchor_ns: int) -> int | None:
    """The history slot (0..4) of `row` that holds the pose at `prev_anchor_ns`, None where none does."""
    for s in range(4, -1, -1):
        if row.history_mask[s] and int(row.history_stamp_ns[s]) == prev_anchor_ns:
            return s
    return None


def chain_pose(prev: _Chain, row: SampleRow, slot: int) -> tuple[float, float, float]:
    """`row`'s anchor pose in the chain frame, from `prev`'s pose there and `prev` seen from `row` (slot).

    The slot gives prev's pose in row's robot frame: p_prev = p_row + R(yaw_row) r, yaw_prev = yaw_row + r_yaw.
    """
    rx, ry = float(row.history_xy_m[slot][0]), float(row.history_xy_m[slot][1])
    yaw = float(wrap_angle(prev.yaw - float(row.history_yaw_rad[slot])))
    c, s = math.cos(yaw), math.sin(yaw)
    return prev.x - (c * rx - s * ry), prev.y - (s * rx + c * ry), yaw


def export_samples(root: Path, files: list[str], out: Path, opts: VintOptions, *, period_ns: int | None,
                   progress: bool = True) -> ExportResult:
    """A samples dataset -> ViNT trajectories in `out` (an empty staging folder), poses chained sample to
    sample (module docstring); `period_ns`: build_samples' anchor period (None: no hole check)."""
    res = ExportResult()
    names: dict[str, list[str]] = {s: [] for s in SPLITS}
    totals = [0.0, 0.0]
    traj_files: list[dict[str, Any]] = []
    limit = _gap_limit(period_ns, opts)
    breaks = 0
    bar = tqdm(desc="samples", unit="sample", disable=None if progress else True, leave=False)
    try:
        for ep_id, rows in groupby(iter_samples(root, files), key=lambda r: r.episode_id):
            trajs: _Trajectories | None = None
            prev: _Chain | None = None
            first: SampleRow | None = None
            for row in rows:
                bar.update(1)
                if trajs is None:
                    first = row
                    trajs = _Trajectories(out, ep_id, row.split, opts, res, names, totals)
                slot = link_slot(row, prev.anchor_ns) if prev is not None else None
                if prev is not None and slot is not None and row.anchor_stamp_ns - prev.anchor_ns <= limit:
                    x, y, yaw = chain_pose(prev, row, slot)
                else:
                    if prev is not None:
                        breaks += 1
                        trajs.cut()
                    x, y, yaw = 0.0, 0.0, 0.0
                trajs.add(row.jpeg, x, y, yaw, row.anchor_stamp_ns)
                prev = _Chain(row.anchor_stamp_ns, x, y, yaw)
            assert trajs is not None and first is not None
            made = trajs.finish(first.dataset, first.family)
            if not made:
                res.skip(ep_id, "no_trajectory", f"no chain of at least {opts.min_frames} linked samples "
                         "(each sample must hold the previous one's anchor in its history: build the samples "
                         "at sample_rate_hz = 1 / step_s, or export the Episodes)")
                continue
            traj_files += made
            res.episodes += 1
    finally:
        bar.close()
    _finish_dataset(out, res, names, totals, opts, traj_files)
    res.stats["runs_cut"] = breaks
    return res


def iter_trajectories(root: Path) -> Iterator[tuple[str, dict[str, np.ndarray]]]:
    """(name, traj_data) of every trajectory listed in the split files, as their loader reads them."""
    for split in SPLITS:
        path = Path(root) / SPLITS_DIR / split / "traj_names.txt"
        for name in path.read_text().split("\n"):
            if name:
                with open(Path(root) / name / "traj_data.pkl", "rb") as fh:
                    yield name, pickle.load(fh)
