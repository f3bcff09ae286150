"""PyTorch `IterableDataset` over point-goal shards.

Order of one epoch is a pure function of (seed, epoch, worker layout, shard footers):
  1. the (file, row group) units of the wanted split are shuffled with a generator seeded by
     (seed, epoch) and dealt round-robin to `world_size * num_workers` readers;
  2. each reader streams its units through a shuffle buffer of row references (seeded likewise);
  3. row data are read one row group at a time and JPEGs decoded in the worker.
Because the order needs no data, `load_state_dict(state_dict(position))` resumes exactly: each worker
recomputes its order and skips the rows the DataLoader had already yielded, without reading them, and
the workers take the turns they had, so the rest of the epoch comes in the same order.
"""

from __future__ import annotations

import copy
import ctypes
import json
import os
import weakref
from collections.abc import Iterator, Sequence
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from ..errors import ConfigError
from ..io.images import resize_geometry, resize_rgb_into, set_threads
from ..io.jpeg import decode_rgb
from ..io.shards import OBS_SLOTS, read_row_group, row_group_sizes, row_jpegs, table_columns
from ..manifest import MANIFEST_NAME
from ..splits import SPLITS

_ARRAYS = {
    "history_xy_m": torch.float32,
    "history_yaw_rad": torch.float32,
    "history_mask": torch.bool,
    "history_stamp_ns": torch.int64,
    "future_xy_m": torch.float32,
    "future_yaw_rad": torch.float32,
    "future_mask": torch.bool,
    "future_stamp_ns": torch.int64,
    "goal_xy_m": torch.float32,
    "goal_arrived": torch.bool,
}
FAMILIES = ("video", "real", "sim")  # the families the pipelines write (a manifest may name others)
# Slots of the shared state tensor; then one slot per worker: the resume generation it last finished.
_EPOCH, _START, _SEED, _SEEN_WORKERS, _SAVED_WORKERS, _GENERATION, _RESUMED_WORKERS, _LAST_START, _SLOTS = range(9)
_MAX_WORKERS = 256


def _map_columns(cols: dict[str, Any], rows: list[int]) -> tuple[list[str], torch.Tensor]:
    """(map ids, "" without a map; anchor map poses [n, 3] float64 (x_m, y_m, yaw_rad), NaN without a
    map) of `rows` (strings, not None: torch's default collate takes them). Shards written before the map
    columns have none."""
    if "map_id" not in cols:
        return [""] * len(rows), torch.full((len(rows), 3), float("nan"), dtype=torch.float64)
    xy, yaw = cols["map_xy_m"], cols["map_yaw_rad"]
    pose = np.stack([np.array([xy[r][0], xy[r][1], yaw[r]], dtype=np.float64) for r in rows])
    return [cols["map_id"][r] or "" for r in rows], torch.from_numpy(pose)


class ShardDataset(IterableDataset):
    """Samples of one split as dicts of tensors.

    Args:
        root: dataset folder holding `_manifest.json` and the shards.
        split: "train", "val" or "test"; another name raises `ConfigError`. A known split with no
            files in this dataset (or none of `families`) is valid and yields 0 samples.
        shuffle: shuffle units and rows (train); off gives file order.
        buffer_size: rows held in the shuffle buffer (references only; data are read per row group).
        seed: base seed; the epoch is mixed in, so each epoch has its own order.
        decode: decode JPEGs to uint8 tensors [6, 3, H, W] (masked slots are zeros); else raw bytes.
        rank, world_size: for distributed training, each rank reads a disjoint set of row groups.
        families: keep only these families (None: all). A name that is neither a family of the
            manifest nor one of `FAMILIES` (video, real, sim) raises `ConfigError`; a known family
            that this dataset lacks is valid and yields 0 samples.
        batch_size, drop_last: the DataLoader's (workers yield whole batches in turn; resuming replays
            that interleaving, so it needs them).
        batched: yield whole batches of `batch_size` built in the worker (use `DataLoader(ds,
            batch_size=None)`): JPEGs are decoded straight into one shared-memory batch tensor, with
            no per-sample tensors and no collate copy. Without `image_size` all images of a batch
            must share one size (`ConfigError` otherwise).
        image_size: (height, width) in pixels of every `obs` yielded (None: each sample's stored
            size). A frame of another size is centre-cropped to the target aspect ratio, then resized
            with area interpolation when shrinking and linear when enlarging (`io.images.
            resize_rgb_into`). Frames already at that size are decoded straight into the output, as
            without it. Needs `decode`.
        frame_cache_mb: decoded frames a reader process keeps, in MiB, for frame-once (v2) shards:
            each frame of a row group is then decoded once, not once per sample that shows it (about
            six); 0 turns it off. A row group's frames are freed when its last sample is handed out.

    Reads both sample layouts (v1's six JPEG columns, v2's frame pool per row group).

    Each item: `obs` uint8 [6, 3, H, W] (or `obs_jpeg`, a list of 6 bytes, b"" where masked), the arrays of `_ARRAYS`
    (float32 positions in metres, bool masks, int64 stamps), and `key`. Batched: the same with a
    leading batch dimension and `key` a list. `obs` is a channels-last view (memory [..., H, W, 3],
    as decoded): `obs.float()` or a conv layer takes it as it is. With `decode`, also what was done to
    the frames, for adjusting intrinsics (the 6 frames of a sample share one source size):
    `obs_crop` float32 [4], (x0, y0, crop_w, crop_h) in source pixels, and `obs_scale` float32 [2],
    (sx, sy) = (W / crop_w, H / crop_h); (0, 0, w, h) and (1, 1) for a frame left as it is. Then
    fx' = fx * sx, cx' = (cx - x0) * sx (likewise fy, cy), with pixel corners at integer coordinates
    (a centred principal point is cx = w / 2).
    """

    def __init__(
        self,
        root: Path,
        split: str = "train",
        *,
        shuffle: bool = True,
        buffer_size: int = 1000,
        seed: int = 0,
        decode: bool = True,
        rank: int = 0,
        world_size: int = 1,
        families: tuple[str, ...] | None = None,
        batch_size: int = 1,
        drop_last: bool = False,
        batched: bool = False,
        image_size: tuple[int, int] | None = None,
        frame_cache_mb: float = 256.0,
    ) -> None:
        super().__init__()
        self.root = Path(root)
        manifest = json.loads((self.root / MANIFEST_NAME).read_text())
        if isinstance(families, str):  # families="sim" means ("sim",), not the letters s, i, m
            families = (families,)
        check_selection(self.root, split, families, {f["family"] for f in manifest["files"]})
        self.image_size = _check_image_size(image_size, decode)
        self.frame_cache_mb = frame_cache_mb
        self._budget: _Budget | None = None
        files = [f for f in manifest["files"] if f["split"] == split and (families is None or f["family"] in families)]
        self.units: list[tuple[str, int, int]] = []  # (file, row group, rows)
        for f in sorted(files, key=lambda f: f["path"]):
            for g, n in enumerate(row_group_sizes(self.root / f["path"])):
                self.units.append((f["path"], g, n))
        if not 0 <= rank < world_size:
            raise ConfigError(None, "rank", f"rank {rank} not in [0, {world_size})")
        self.split, self.shuffle, self.buffer_size = split, shuffle, buffer_size
        self.decode = decode
        self.rank, self.world_size = rank, world_size
        self.batch_size, self.drop_last, self.batched = batch_size, drop_last, batched
        # Epoch, seed, resume position and worker counts live in shared memory: DataLoader workers,
        # persistent ones and spawned ones included, see set_epoch/load_state_dict made in the main
        # process after they started, and record how many of them ran and which finished a pass.
        self._shared = torch.zeros(_SLOTS + _MAX_WORKERS, dtype=torch.int64).share_memory_()
        self._shared[_SEED] = seed
        self._shared[_SEEN_WORKERS] = self._shared[_SAVED_WORKERS] = self._shared[_RESUMED_WORKERS] = -1

    def __deepcopy__(self, memo: dict) -> ShardDataset:
        """A copy with its own shared state (a plain deep copy would leave it unshared)."""
        new = copy.copy(self)
        new._shared = self._shared.clone().share_memory_()
        return new

    @property
    def epoch(self) -> int:
        return int(self._shared[_EPOCH])

    @property
    def seed(self) -> int:
        return int(self._shared[_SEED])

    def __len__(self) -> int:
        """Samples this rank yields in one epoch (ranks may differ by a few row groups); batched: the
        number of batches (exact once a pass has recorded the worker count, else ceil(samples/batch))."""
        order = (self.epoch, self.seed)
        if not self.batched:
            return sum(self.units[u][2] for u in self._rank_units(order))
        nworkers = max(int(self._shared[_SEEN_WORKERS]), 1)
        lengths = self._worker_lengths(nworkers, order)
        per = (n // self.batch_size if self.drop_last else -(-n // self.batch_size) for n in lengths)
        return sum(per) if int(self._shared[_SEEN_WORKERS]) >= 0 else -(-sum(lengths) // self.batch_size)

    # -- resumable state -------------------------------------------------------------------------
    def set_epoch(self, epoch: int) -> None:
        """Use epoch `epoch`'s order from the next pass on (call it before each epoch, between passes,
        as with DistributedSampler). Another epoch starts from its beginning; the epoch of a loaded
        state keeps its resume point, so `load_state_dict` then `set_epoch(state["epoch"])` resumes."""
        if epoch != self.epoch:
            self._shared[_EPOCH], self._shared[_START], self._shared[_LAST_START] = epoch, 0, 0

    def state_dict(self, seen: int, num_workers: int | None = None) -> dict[str, Any]:
        """State to save: epoch, position in it, seed and layout.

        Args:
            seen: samples the DataLoader has yielded in the current pass (count from 0 in a resumed
                pass too: the resume point is added here).
            num_workers: defaults to the worker count of the last pass (recorded by the workers).
        """
        if num_workers is None and int(self._shared[_SEEN_WORKERS]) >= 0:
            num_workers = int(self._shared[_SEEN_WORKERS])
        state: dict[str, Any] = {"epoch": self.epoch, "position": int(self._shared[_LAST_START]) + seen, "seed": self.seed,
                                 "batch_size": self.batch_size, "drop_last": self.drop_last,
                                 "rank": self.rank, "world_size": self.world_size}
        if num_workers is not None:
            state["num_workers"] = num_workers
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Resume from `state_dict(...)` in the next pass (only that one); the layout (batch size,
        ranks, workers) must be the same."""
        for name in ("batch_size", "drop_last", "rank", "world_size"):
            if name in state and state[name] != getattr(self, name):
                raise ConfigError(None, name, f"state was saved with {name}={state[name]}, this dataset has "
                                  f"{getattr(self, name)}", "resume with the same layout")
        sh = self._shared
        sh[_EPOCH], sh[_START], sh[_SEED] = state["epoch"], state["position"], state.get("seed", self.seed)
        sh[_LAST_START] = state["position"]
        sh[_SAVED_WORKERS] = state.get("num_workers", -1)
        sh[_GENERATION] += 1  # a new resume point: no worker has finished a pass from it yet
        sh[_RESUMED_WORKERS] = -1

    def _pass_start(self) -> int:
        """Where the next (or current) pass starts: the resume point until a pass from it has ended."""
        sh = self._shared
        start, gen, nw = int(sh[_START]), int(sh[_GENERATION]), int(sh[_RESUMED_WORKERS])
        if start and nw > 0 and all(int(v) == gen for v in sh[_SLOTS : _SLOTS + nw]):
            return 0  # every worker of the resumed pass finished it: the resume point is spent
        return start

    # -- order ------------------------------------------------------------------------------------
    def _rank_units(self, order: tuple[int, int] | None = None) -> list[int]:
        """This rank's units in epoch order: all units shuffled by (seed, epoch), dealt to ranks."""
        epoch, seed = order if order is not None else (self.epoch, self.seed)
        units = np.arange(len(self.units))
        if self.shuffle:
            np.random.default_rng([seed, epoch]).shuffle(units)
        return [int(u) for u in units[self.rank :: self.world_size]]

    def _worker_units(self, role: int, nworkers: int, order: tuple[int, int] | None = None) -> list[int]:
        return self._rank_units(order)[role::nworkers]

    def _worker_lengths(self, nworkers: int, order: tuple[int, int] | None = None) -> list[int]:
        return [sum(self.units[u][2] for u in self._worker_units(w, nworkers, order)) for w in range(nworkers)]

    def _row_order(self, units: list[int], role: int, order: tuple[int, int]) -> Iterator[tuple[int, int]]:
        """(unit, row) references in a worker's order: its units in turn through a shuffle buffer."""
        refs = ((u, r) for u in units for r in range(self.units[u][2]))
        if not self.shuffle or self.buffer_size <= 1:
            yield from refs
            return
        epoch, seed = order
        rng = np.random.default_rng([seed, epoch, self.rank, role, 1])
        buf: list[tuple[int, int]] = []
        for ref in refs:
            if len(buf) < self.buffer_size:
                buf.append(ref)
                continue
            i = int(rng.integers(len(buf)))
            buf[i], ref = ref, buf[i]
            yield ref
        rng.shuffle(buf)
        yield from buf

    @staticmethod
    def _replay(lengths: list[int], position: int, batch_size: int = 1) -> tuple[list[int], int]:
        """Replay the DataLoader's interleaving up to `position` samples.

        The DataLoader takes one batch (`batch_size` rows, fewer at a worker's end) from each worker in
        turn; a worker that has run out is passed over.

        Returns:
            (rows each worker had yielded, the worker whose turn is next).
        """
        skips = [0] * len(lengths)
        remaining = position
        turn = 0
        while remaining > 0 and any(skips[i] < lengths[i] for i in range(len(lengths))):
            i = turn
            turn = (turn + 1) % len(lengths)
            take = min(batch_size, lengths[i] - skips[i], remaining)
            if take <= 0:
                continue
            skips[i] += take
            remaining -= take
        return skips, turn

    @staticmethod
    def _skip_counts(lengths: list[int], position: int, batch_size: int = 1) -> list[int]:
        """Rows each worker had yielded when the DataLoader had returned `position` samples."""
        return ShardDataset._replay(lengths, position, batch_size)[0]

    # -- iteration --------------------------------------------------------------------------------
    def __iter__(self) -> Iterator[dict[str, Any]]:
        info = get_worker_info()
        wid, nworkers = (info.id, info.num_workers) if info else (0, 1)
        if nworkers > _MAX_WORKERS:
            raise ConfigError(None, "num_workers", f"{nworkers} workers, at most {_MAX_WORKERS} supported")
        if info is not None:
            set_threads(0)  # workers are the parallelism; keep OpenCV single-threaded inside them
            torch.set_num_threads(1)
        # One snapshot of the shared state for the whole pass (change it only between passes).
        sh = self._shared
        order, gen, start = (self.epoch, self.seed), int(sh[_GENERATION]), self._pass_start()
        saved = int(sh[_SAVED_WORKERS])
        if start and saved >= 0 and max(saved, 1) != nworkers:
            raise ConfigError(None, "num_workers", f"state was saved with {saved} workers, "
                              f"this loader has {nworkers}", "resume with the same num_workers")
        sh[_SEEN_WORKERS] = info.num_workers if info else 0
        sh[_LAST_START] = start  # what state_dict adds to the samples seen in this pass
        if start:
            sh[_RESUMED_WORKERS] = nworkers
        return self._pass(wid, nworkers, order, start, gen)

    def _pass(self, wid: int, nworkers: int, order: tuple[int, int], start: int, gen: int) -> Iterator[dict[str, Any]]:
        lengths = self._worker_lengths(nworkers, order)
        if self.drop_last:  # a worker's short last batch never reaches the loop
            lengths = [n - n % self.batch_size for n in lengths]
        skips, first = self._replay(lengths, start, self.batch_size)
        # A fresh DataLoader asks worker 0 first; let worker 0 play the role whose turn was next.
        role = (wid + first) % nworkers
        units = self._worker_units(role, nworkers, order)
        rows = self._rows(units, role, skips[role], order)
        if not self.batched:
            for cols, r in rows:
                yield self._item(cols, r)
        else:
            batch: list[tuple[dict[str, Any], int]] = []
            for ref in rows:
                batch.append(ref)
                if len(batch) == self.batch_size:
                    yield self._batch(batch)
                    batch = []
            if batch and not self.drop_last:
                yield self._batch(batch)
        self._shared[_SLOTS + wid] = gen  # this worker finished a whole pass from this resume point

    def _rows(self, units: list[int], role: int, skip: int, order: tuple[int, int]) -> Iterator[tuple[dict[str, Any], int]]:
        """(row-group columns, row) in this worker's order after `skip` rows; one row group read at a time."""
        cache: dict[int, tuple[dict[str, Any], int]] = {}  # unit -> (columns, rows still to yield)
        pending = {u: self.units[u][2] for u in units}
        for n, (u, r) in enumerate(self._row_order(units, role, order)):
            if n < skip:
                pending[u] -= 1
                continue
            if u not in cache:
                path, g, _ = self.units[u]
                cache[u] = (table_columns(read_row_group(self.root / path, g)), pending[u])
            cols, left = cache[u]
            if left <= 1:
                del cache[u]  # every row of this row group has been handed out: free it
            else:
                cache[u] = (cols, left - 1)
            yield cols, r

    def _item(self, cols: dict[str, Any], r: int) -> dict[str, Any]:
        out: dict[str, Any] = {"key": cols["key"][r]}
        for name, dtype in _ARRAYS.items():
            out[name] = torch.tensor(cols[name][r], dtype=dtype)  # a copy: row-group arrays are read-only
        ids, pose = _map_columns(cols, [r])
        out["map_id"], out["map_pose"] = ids[0], pose[0]
        jpegs = row_jpegs(cols, r)
        if not self.decode:
            out["obs_jpeg"] = [j or b"" for j in jpegs]
            return out
        src = int(cols["image_height"][r]), int(cols["image_width"][r])
        h, w = self.image_size or src
        obs = np.empty((len(jpegs), h, w, 3), dtype=np.uint8)
        crop, scale = self._fill(obs, cols, r, out["key"], src, {})
        out["obs"] = torch.from_numpy(obs).permute(0, 3, 1, 2)
        out["obs_crop"] = torch.tensor(crop, dtype=torch.float32)
        out["obs_scale"] = torch.tensor(scale, dtype=torch.float32)
        return out

    def _batch(self, refs: list[tuple[dict[str, Any], int]]) -> dict[str, Any]:
        n = len(refs)
        out: dict[str, Any] = {"key": [cols["key"][r] for cols, r in refs]}
        for name, dtype in _ARRAYS.items():
            out[name] = torch.from_numpy(np.stack([cols[name][r] for cols, r in refs])).to(dtype)
        maps = [_map_columns(cols, [r]) for cols, r in refs]
        out["map_id"] = [ids[0] for ids, _ in maps]
        out["map_pose"] = torch.stack([pose[0] for _, pose in maps])
        if not self.decode:
            out["obs_jpeg"] = [[j or b"" for j in row_jpegs(cols, r)] for cols, r in refs]
            return out
        srcs = [(int(cols["image_height"][r]), int(cols["image_width"][r])) for cols, r in refs]
        if self.image_size is None and len(set(srcs)) > 1:
            sizes = sorted(set(srcs))
            raise ConfigError(self.root, "image_height/image_width", f"batch mixes image sizes {sizes} (height, width)",
                              f"pass image_size=(H, W), e.g. image_size={sizes[0]}, to bring every frame to one size")
        h, w = self.image_size or srcs[0]
        obs = _shared_uint8((n, OBS_SLOTS, h, w, 3))
        view = obs.numpy()
        crops, scales = np.empty((n, 4), dtype=np.float32), np.empty((n, 2), dtype=np.float32)
        scratch: dict[tuple[int, int], np.ndarray] = {}
        for i, (cols, r) in enumerate(refs):
            crops[i], scales[i] = self._fill(view[i], cols, r, out["key"][i], srcs[i], scratch)
        out["obs"] = obs.permute(0, 1, 4, 2, 3)
        out["obs_crop"], out["obs_scale"] = torch.from_numpy(crops), torch.from_numpy(scales)
        return out

    def _fill(self, obs: np.ndarray, cols: dict[str, Any], r: int, key: str, src: tuple[int, int],
              scratch: dict[tuple[int, int], np.ndarray]) -> tuple[tuple[float, ...], tuple[float, float]]:
        """Decode row `r`'s frames of source size `src` (height, width) into obs [6, H, W, 3].

        At that size straight in; else each through a decode buffer (`scratch`, one per source size,
        reused) and a crop and resize into its slot. Frame-once rows (v2) keep each decoded frame of
        their row group (`_FramePool`, within `frame_cache_mb`): a sample's five earlier frames are
        then copies of what neighbouring samples already decoded.

        Returns:
            (x0, y0, crop_w, crop_h), (sx, sy): the crop in source pixels and the scale applied.
        """
        (h, w), (oh, ow) = src, obs.shape[1:3]
        pool = self._pool_of(cols)
        index = cols["obs_frame"][r] if pool is not None else None
        same = (h, w) == (oh, ow)
        if same:
            crop, scale = (0.0, 0.0, float(w), float(h)), (1.0, 1.0)
        else:
            x0, y0, cw, ch, _, _ = resize_geometry(w, h, ow, oh)
            crop, scale = (float(x0), float(y0), float(cw), float(ch)), (ow / cw, oh / ch)
        for k, data in enumerate(row_jpegs(cols, r)):
            if not data:
                obs[k] = 0
                continue
            i = int(index[k]) if index is not None else -1
            if i >= 0 and pool.copy_to(i, obs[k]):
                continue
            if same:
                decode_rgb(data, out=obs[k], where=f"{key} obs_jpeg_{k}")
            else:
                buf = scratch.get(src)
                if buf is None:
                    buf = scratch[src] = np.empty((h, w, 3), dtype=np.uint8)
                decode_rgb(data, out=buf, where=f"{key} obs_jpeg_{k}")
                resize_rgb_into(buf, obs[k])
            if i >= 0:
                pool.keep(i, obs[k])
        return crop, scale

    def _pool_of(self, cols: dict[str, Any]) -> _FramePool | None:
        """The decoded-frame pool of a frame-once row group (made on first use), None for v1 rows or
        with the cache off."""
        if "obs_frame" not in cols or self.frame_cache_mb <= 0:
            return None
        pool = cols.get("_decoded")
        if pool is None:
            if self._budget is None or self._budget.pid != os.getpid():  # each DataLoader worker has its own
                self._budget = _Budget(int(self.frame_cache_mb * 2**20))
            pool = cols["_decoded"] = _FramePool(self._budget)
        return pool


class _Budget:
    """Bytes of decoded frames a process may keep (shared by its row groups' pools)."""

    def __init__(self, limit: int) -> None:
        self.limit, self.used, self.pid = limit, 0, os.getpid()


class _FramePool:
    """Decoded frames of one frame-once row group, by pool index (at the size they were yielded).

    Frames are kept while the process's budget allows; the pool gives its bytes back when its row
    group's columns are dropped (every sample of it handed out), so memory stays bounded."""

    def __init__(self, budget: _Budget) -> None:
        self._frames: dict[int, np.ndarray] = {}
        self._budget = budget
        self._bytes = [0]
        weakref.finalize(self, _give_back, budget, self._bytes)

    def copy_to(self, i: int, out: np.ndarray) -> bool:
        frame = self._frames.get(i)
        if frame is None or frame.shape != out.shape:
            return False
        out[...] = frame
        return True

    def keep(self, i: int, frame: np.ndarray) -> None:
        if i in self._frames or self._budget.used + frame.nbytes > self._budget.limit:
            return
        self._frames[i] = frame.copy()
        self._bytes[0] += frame.nbytes
        self._budget.used += frame.nbytes


def _give_back(budget: _Budget, held: list[int]) -> None:
    budget.used -= held[0]


def check_selection(root: Path, split: str, families: Sequence[str] | None, present: set[str],
                    known: Sequence[str] = FAMILIES) -> None:
    """Refuse an unknown split or family name (a typo would otherwise select nothing), all at once;
    `present`: the families the dataset(s) hold, `known`: those the reader knows."""
    problems, fields = [], []
    if split not in SPLITS:
        problems.append(f"unknown split {split!r}; known splits: {', '.join(SPLITS)}")
        fields.append("split")
    unknown = [f for f in families or () if f not in present and f not in known]
    if unknown:
        problems.append(f"unknown families {unknown}; this dataset has {sorted(present)}, "
                        f"known families: {', '.join(known)}")
        fields.append("families")
    if problems:
        raise ConfigError(root / MANIFEST_NAME, "/".join(fields), "; ".join(problems))


def _positive_int(v: object) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v > 0


def _check_image_size(size: tuple[int, int] | None, decode: bool) -> tuple[int, int] | None:
    """`image_size` as (height, width) ints; refuse anything else, and a size without decoding."""
    if size is None:
        return None
    if not isinstance(size, (tuple, list)) or len(size) != 2 or not all(_positive_int(v) for v in size):
        raise ConfigError(None, "image_size", f"{size!r} is not (height, width) in positive pixels",
                          "e.g. image_size=(160, 224)")
    if not decode:
        raise ConfigError(None, "image_size", "image_size resizes decoded frames, but decode=False",
                          "drop image_size or decode the frames")
    return int(size[0]), int(size[1])


def _shared_uint8(shape: tuple[int, ...]) -> torch.Tensor:
    """A uint8 tensor in shared memory when in a DataLoader worker (what default_collate does), so
    handing the batch to the main process copies nothing."""
    numel = int(np.prod(shape))
    if get_worker_info() is None:
        return torch.empty(shape, dtype=torch.uint8)
    base = torch.empty(0, dtype=torch.uint8)
    storage = base._typed_storage()._new_shared(numel, device=base.device)
    out = base.new(storage).view(shape)
    _populate(out.data_ptr(), numel)
    return out


_PAGE = 4096
_MADV_POPULATE_WRITE = 23  # Linux >= 5.14


@cache
def _libc() -> ctypes.CDLL | None:
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
    except OSError:
        return None
    libc.madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    return libc


def _populate(ptr: int, nbytes: int) -> None:
    """Pre-fault a fresh shared-memory buffer in one call.

    Faulting tmpfs pages one by one while decoding into them costs about 0.2 ms per sample of 6
    224x160 images here (a third of the decode itself); MADV_POPULATE_WRITE does it in one call.
    Only a speed-up: where the kernel lacks it, the pages fault in as usual.
    """
    libc = _libc()
    if libc is not None:
        start = ptr & ~(_PAGE - 1)
        libc.madvise(start, nbytes + (ptr - start), _MADV_POPULATE_WRITE)
