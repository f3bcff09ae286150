"""PyTorch `IterableDataset` over the Cognitive Activation Dataset's shards (families `cog_*`), for a
VLM trainer that mixes them with each other (and, downstream, with point-goal samples).

    ds = CogDataset(["data/vqa", "data/traversability"], "train", seed=0)
    loader = DataLoader(ds, batch_size=8, num_workers=4, collate_fn=collate_cog)

A root is a dataset folder (its `_manifest.json` of kind `sample.vqa.v1`, `sample.traversability.v1`
or `sample.cot.v1`); several roots are read as one dataset. The loader is generic: each row becomes a
dict of its columns as Python values (strings, numbers, booleans, nested lists), every binary JPEG
column `X_jpeg` decoded to `X`, a uint8 tensor [3, H, W] (RGB; a channels-last view, as decoded) or,
with `decode=False`, kept as `X_jpeg` bytes (None where a nullable column is empty). Besides:

- every item has `key`, `family`, `dataset`, `split` (all cog schemas have them);
- conversation columns `turn_roles` / `turn_texts` become `turns`, a list of {"role", "text"}.

Columns by family (schemas/*.json are the contract; a new column comes through as it is):

- `cog_vqa` (sample.vqa.v1): `turns` (roles system/user/assistant: an optional system turn, then user
  and assistant alternating, the image before the first user turn, `<image>` placeholders removed),
  `image`, `image_width`, `image_height` (pixels), `image_sha256`, `recording_id` (= image_sha256: the
  split unit), `source_dataset`, `source_id` (str or None), `source_image`, `license`, `reencoded`.
- `cog_traversability` (sample.traversability.v1): `polygon_label` [P] (str), `polygon_xy_px` [P][V][2]
  (float pixels, x right, y down, OpenCV pixel centres), `label_source`, `mask_iou` (float or None),
  `image`, `image_width`, `image_height`, `recording_id`, `source_id`, `source_frame_index`,
  `source_stamp_ns`.
- `cog_cot` (sample.cot.v1): `cot` (the reasoning text), `decision` and `implied_action` (one of the
  seven actions), `agrees` (bool), `model`, `scene_xy` [6][2] (metres, the prompt's frame),
  `prompt_version`, `prompt_sha256`, `images_sha256`, `episode_id`, `recording_id`, `anchor_stamp_ns`,
  `image` (o_t), `image_width`, `image_height`. The prompt text is not stored (its sha256 is).

Order of one epoch is a pure function of (seed, epoch, rank layout, worker count, shard footers): the
(file, row group) units of the split are shuffled with a generator seeded by (seed, epoch), dealt
round-robin to ranks, then to DataLoader workers (`get_worker_info`); each worker streams its units
through a seeded shuffle buffer of `buffer_size` rows (their JPEG bytes are held, decoding happens on
yield). Without `shuffle`, file order. Every row of the split is yielded exactly once per epoch
across all ranks and workers. `set_epoch` changes the order of later passes (workers see it).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from ..errors import ConfigError, SocnavError
from ..io.images import set_threads
from ..io.jpeg import decode_rgb
from ..io.shards import read_row_group, row_group_sizes
from ..manifest import MANIFEST_NAME, read_manifest
from ..schemas import binary_fields
from .dataset import check_selection

COG_KINDS = {"sample.vqa.v1": "cog_vqa", "sample.traversability.v1": "cog_traversability", "sample.cot.v1": "cog_cot"}
FAMILIES = tuple(COG_KINDS.values())
_TURN_COLUMNS = ("turn_roles", "turn_texts")


class NotACogDatasetError(SocnavError):
    """A folder given to `CogDataset` is not a dataset of a cog family (no manifest, or another kind)."""

    code = "not_a_cog_dataset"


def cog_manifest(root: Path) -> dict[str, Any]:
    """The checked manifest of a cog dataset folder; `NotACogDatasetError` naming what it is instead."""
    root = Path(root)
    hint = f"point it at the output of import-vqa, traversability or cot (a folder with {MANIFEST_NAME})"
    if not (root / MANIFEST_NAME).is_file():
        raise NotACogDatasetError(root, None, f"no {MANIFEST_NAME}: not a dataset folder", hint)
    manifest = read_manifest(root)
    kind = manifest.get("kind")
    if kind not in COG_KINDS:
        raise NotACogDatasetError(root, "kind", f"kind {kind} (stage {manifest.get('stage')}), not one of "
                                  f"{', '.join(COG_KINDS)}", hint)
    return manifest


class CogDataset(IterableDataset):
    """Rows of one split of one or more cog datasets, as dicts (see the module docstring for columns).

    Args:
        root: a dataset folder, or several (read as one: their units are shuffled together).
        split: "train", "val" or "test" (another name raises `ConfigError`); a split a dataset lacks
            yields nothing from it.
        shuffle: shuffle units and rows (seeded); off: file order.
        seed: base seed; the epoch (`set_epoch`) is mixed in.
        decode: decode JPEG columns to uint8 tensors [3, H, W]; else keep their bytes.
        families: keep only these families (None: all). A name that is neither in the datasets nor a
            cog family (`FAMILIES`) raises `ConfigError`.
        buffer_size: rows held by each worker's shuffle buffer (with their JPEG bytes).
        rank, world_size: for distributed training, each rank reads a disjoint set of row groups.
    """

    def __init__(
        self,
        root: Path | str | Sequence[Path | str],
        split: str = "train",
        *,
        shuffle: bool = True,
        seed: int = 0,
        decode: bool = True,
        families: Sequence[str] | str | None = None,
        buffer_size: int = 256,
        rank: int = 0,
        world_size: int = 1,
    ) -> None:
        super().__init__()
        self.roots = [Path(root)] if isinstance(root, (str, Path)) else [Path(r) for r in root]
        if not self.roots:
            raise ConfigError(None, "root", "no dataset folder given")
        if isinstance(families, str):
            families = (families,)
        manifests = [cog_manifest(r) for r in self.roots]
        self.kinds = [m["kind"] for m in manifests]
        present = {f.get("family", COG_KINDS[m["kind"]]) for m in manifests for f in m["files"]}
        check_selection(self.roots[0], split, families, present, known=FAMILIES)
        if not 0 <= rank < world_size:
            raise ConfigError(None, "rank", f"rank {rank} not in [0, {world_size})")
        self.split, self.shuffle, self.decode = split, shuffle, decode
        self.families = tuple(families) if families is not None else None
        self.buffer_size, self.rank, self.world_size = max(1, int(buffer_size)), rank, world_size
        self.units: list[tuple[int, str, int, int]] = []  # (root index, file, row group, rows)
        for i, m in enumerate(manifests):
            for f in sorted(m["files"], key=lambda f: f["path"]):
                family = f.get("family", COG_KINDS[m["kind"]])
                if f.get("split") != split or (self.families is not None and family not in self.families):
                    continue
                for g, n in enumerate(row_group_sizes(self.roots[i] / f["path"])):
                    self.units.append((i, f["path"], g, n))
        # The epoch lives in shared memory: DataLoader workers (persistent ones too) see set_epoch.
        self._state = torch.tensor([seed, 0], dtype=torch.int64).share_memory_()

    @property
    def seed(self) -> int:
        return int(self._state[0])

    @property
    def epoch(self) -> int:
        return int(self._state[1])

    def set_epoch(self, epoch: int) -> None:
        """Use epoch `epoch`'s order from the next pass on."""
        self._state[1] = epoch

    def __len__(self) -> int:
        """Rows this rank yields in one epoch."""
        return sum(self.units[u][3] for u in self._rank_units())

    def _rank_units(self) -> list[int]:
        units = np.arange(len(self.units))
        if self.shuffle:
            np.random.default_rng([self.seed, self.epoch]).shuffle(units)
        return [int(u) for u in units[self.rank :: self.world_size]]

    def __iter__(self) -> Iterator[dict[str, Any]]:
        info = get_worker_info()
        wid, nworkers = (info.id, info.num_workers) if info else (0, 1)
        if info is not None:
            set_threads(0)  # the workers are the parallelism
            torch.set_num_threads(1)
        units = self._rank_units()[wid::nworkers]
        rows = (row for u in units for row in self._unit_rows(u))
        if self.shuffle and self.buffer_size > 1:
            rows = _shuffled(rows, self.buffer_size, np.random.default_rng([self.seed, self.epoch, self.rank, wid, 1]))
        for row in rows:
            yield self._finish(row)

    def _unit_rows(self, u: int) -> Iterator[dict[str, Any]]:
        i, path, g, _ = self.units[u]
        table = read_row_group(self.roots[i] / path, g)
        kind = self.kinds[i]
        binary = set(binary_fields(kind))
        cols = {name: table.column(name).to_pylist() for name in table.column_names}
        turns = all(c in cols for c in _TURN_COLUMNS)
        family = COG_KINDS[kind]
        for r in range(table.num_rows):
            row: dict[str, Any] = {"family": family}
            for name, values in cols.items():
                if turns and name in _TURN_COLUMNS:
                    continue
                row[name] = values[r]
            if turns:
                row["turns"] = [{"role": a, "text": b}
                                for a, b in zip(cols["turn_roles"][r] or [], cols["turn_texts"][r] or [], strict=True)]
            row["_binary"] = [n for n in cols if n in binary]
            yield row

    def _finish(self, row: dict[str, Any]) -> dict[str, Any]:
        """Decode a row's JPEG columns (in the worker, when it is handed out)."""
        binary = row.pop("_binary")
        if not self.decode:
            return row
        for name in binary:
            data = row.pop(name)
            out = name[: -len("_jpeg")] if name.endswith("_jpeg") else name
            if not data:
                row[out] = None
                continue
            rgb = decode_rgb(data, where=f"{row.get('key')} {name}")
            row[out] = torch.from_numpy(rgb).permute(2, 0, 1)
        return row


def _shuffled(rows: Iterator[dict[str, Any]], size: int, rng: np.random.Generator) -> Iterator[dict[str, Any]]:
    """A shuffle buffer: fill `size` rows, then each new row replaces a random one, which is yielded."""
    buf: list[dict[str, Any]] = []
    for row in rows:
        if len(buf) < size:
            buf.append(row)
            continue
        i = int(rng.integers(len(buf)))
        buf[i], row = row, buf[i]
        yield row
    order = rng.permutation(len(buf))
    for i in order:
        yield buf[int(i)]


def collate_cog(batch: list[dict[str, Any]]) -> dict[str, Any]:
    """A list of items -> one dict: tensors of one shape (images of equal size) stacked [B, ...], every
    other value (text, turns, polygons, numbers, images of mixed sizes) a list of B entries. Items of
    different families are welcome: a field an item lacks is None in its slot."""
    names: list[str] = []
    for item in batch:
        names.extend(n for n in item if n not in names)
    out: dict[str, Any] = {}
    for name in names:
        values = [item.get(name) for item in batch]
        tensors = [v for v in values if isinstance(v, torch.Tensor)]
        if len(tensors) == len(values) and values and len({t.shape for t in tensors}) == 1:
            out[name] = torch.stack(tensors)
        else:
            out[name] = values
    return out


