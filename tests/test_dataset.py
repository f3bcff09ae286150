"""ShardDataset: one epoch is every key once, order is a pure function of (seed, epoch, layout), resume
is exact, ranks are disjoint, and items hold what the shards hold.

The fixture is a real dataset built by `build_samples` (preset `small`: 40 rows per file, 10 per row
group) from five synthetic episodes, one of them short, so that the last row group is partial and the
two DataLoader workers get streams of unequal length (one worker runs dry before the other).
"""

from __future__ import annotations

import itertools
import json
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from torch.utils.data import DataLoader, get_worker_info

from pipelines import build_samples
from socnav_data.errors import ConfigError
from socnav_data.io.images import decode_jpeg, resize_rgb
from socnav_data.io.shards import expand_frames, read_wide
from socnav_data.manifest import MANIFEST_NAME
from socnav_data.splits import SplitSpec
from socnav_data.synthetic import WalkSpec, make_episode
from socnav_data.training.dataset import ShardDataset

# The library turns read-only Arrow buffers into tensors (see the report on `_item`); not under test here.
pytestmark = pytest.mark.filterwarnings("ignore:The given NumPy array is not writable:UserWarning")

WALK = WalkSpec(duration_s=20.0, stop_at_s=6.0, turn_at_s=11.0)
SHORT = WalkSpec(duration_s=10.0, stop_at_s=3.0, turn_at_s=5.0)
BATCH = 4
WORKERS = 2
HISTORY, FUTURE = 6, 5


@dataclass(frozen=True)
class Stored:
    """The train split as written, read with pyarrow directly (not through the code under test)."""

    order: list[str]  # keys in file order (files sorted by path, rows in order)
    rows: dict[str, dict]  # key -> row
    unit_of: dict[str, tuple[str, int]]  # key -> (file, row group)


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("shard_dataset")
    episodes = base / "episodes"
    for i in range(4):
        make_episode(episodes, f"walk{i}", seed=10 + i, spec=WALK, recording_id=f"rec{i}")
    make_episode(episodes, "walk4", seed=14, spec=SHORT, recording_id="rec4")
    cfg = replace(build_samples.PRESETS["small"], splits=SplitSpec(1.0, 0.0, 0.0))
    out = base / "samples"
    build_samples.run(cfg, [episodes], out, progress=False)
    return out


@pytest.fixture(scope="module")
def stored(root) -> Stored:
    manifest = json.loads((root / MANIFEST_NAME).read_text())
    files = sorted(f["path"] for f in manifest["files"])
    assert {f["split"] for f in manifest["files"]} == {"train"}
    order: list[str] = []
    rows: dict[str, dict] = {}
    unit_of: dict[str, tuple[str, int]] = {}
    for path in files:
        pf = pq.ParquetFile(root / path)
        for g in range(pf.num_row_groups):
            for row in expand_frames(pf.read_row_group(g)).to_pylist():
                order.append(row["key"])
                rows[row["key"]] = row
                unit_of[row["key"]] = (path, g)
    # The fixture must exercise what the tests rely on: several files, several row groups per file,
    # a partial last row group, masked history slots.
    assert len(files) >= 3
    sizes = Counter(unit_of.values())
    assert len(sizes) >= 8 and len(set(sizes.values())) >= 2
    assert len(order) == len(set(order)) == manifest["counts"]["total"]
    assert any(not all(r["history_mask"]) for r in rows.values())
    return Stored(order, rows, unit_of)


def _keys(ds) -> list[str]:
    return [item["key"] for item in ds]


def _collate_keys(batch):
    """(worker id, keys): keys stay a list; the worker id shows the DataLoader's interleaving."""
    info = get_worker_info()
    wid = info.id if info is not None else -1
    if isinstance(batch, dict):  # batch_size=None: one sample
        return wid, [batch["key"]]
    return wid, [item["key"] for item in batch]


def _loader_batches(ds, num_workers: int, batch_size: int | None = BATCH) -> list[tuple[int, list[str]]]:
    return list(DataLoader(ds, batch_size=batch_size, num_workers=num_workers, collate_fn=_collate_keys))


def _flat(batches) -> list[str]:
    return [k for _, keys in batches for k in keys]


def _interleave(lengths: list[int], batch_size: int) -> list[int]:
    """Brute force of the DataLoader over an IterableDataset: worker id of every sample it returns.

    Each worker's stream is cut into batches (the last one short); the DataLoader asks the workers in
    a fixed cycle and drops a worker from the cycle when asking it gives nothing (StopIteration).
    """
    streams = [iter([list(range(n))[i : i + batch_size] for i in range(0, n, batch_size)]) for n in lengths]
    live = list(range(len(lengths)))
    out: list[int] = []
    for w in itertools.cycle(range(len(lengths))):
        if not live:
            break
        if w not in live:
            continue
        batch = next(streams[w], None)
        if batch is None:
            live.remove(w)
            continue
        out.extend([w] * len(batch))
    return out


# -- 1. one epoch, item layout -----------------------------------------------------------------------


def test_unshuffled_epoch_is_every_key_once_in_file_order_with_documented_layout(root, stored):
    ds = ShardDataset(root, shuffle=False)
    assert len(ds) == len(stored.order)
    items = list(ds)
    keys = [it["key"] for it in items]
    assert keys == stored.order  # every key exactly once, in file order
    masked_slots = 0
    for it in items:
        row = stored.rows[it["key"]]
        h, w = row["image_height"], row["image_width"]
        assert isinstance(it["key"], str)
        assert it["obs"].dtype == torch.uint8 and tuple(it["obs"].shape) == (HISTORY, 3, h, w)
        for name, shape, dtype in [
            ("history_xy_m", (HISTORY, 2), torch.float32),
            ("history_yaw_rad", (HISTORY,), torch.float32),
            ("history_mask", (HISTORY,), torch.bool),
            ("history_stamp_ns", (HISTORY,), torch.int64),
            ("future_xy_m", (FUTURE, 2), torch.float32),
            ("future_yaw_rad", (FUTURE,), torch.float32),
            ("future_mask", (FUTURE,), torch.bool),
            ("future_stamp_ns", (FUTURE,), torch.int64),
            ("goal_xy_m", (2,), torch.float32),
            ("goal_arrived", (), torch.bool),
        ]:
            assert it[name].dtype == dtype, name
            assert tuple(it[name].shape) == shape, name
            expected = np.asarray(row[name])
            if dtype == torch.float32:
                np.testing.assert_allclose(it[name].numpy(), expected.astype(np.float32), rtol=0, atol=0)
            else:
                np.testing.assert_array_equal(it[name].numpy(), expected, err_msg=name)
        for s in range(HISTORY):
            img = it["obs"][s]
            if it["history_mask"][s]:
                assert img.any(), (it["key"], s)
                expected = decode_jpeg(row[f"obs_jpeg_{s}"]).transpose(2, 0, 1)
                np.testing.assert_array_equal(img.numpy(), expected)
            else:
                assert not img.any(), (it["key"], s)
                masked_slots += 1
    assert masked_slots > 0


# -- 2. shuffle ------------------------------------------------------------------------------------


def test_shuffled_epoch_is_a_permutation_fixed_by_seed_and_epoch(root, stored):
    kw = dict(shuffle=True, seed=7, buffer_size=16, decode=False)
    ds = ShardDataset(root, **kw)
    first = _keys(ds)
    assert sorted(first) == sorted(stored.order) and len(first) == len(set(first))
    assert first != stored.order
    # Rows are mixed across row groups, not only whole row groups reordered.
    units = [stored.unit_of[k] for k in first]
    runs = 1 + sum(a != b for a, b in itertools.pairwise(units))
    assert runs > len(set(units))

    assert _keys(ds) == first  # iterating again, same epoch
    assert _keys(ShardDataset(root, **kw)) == first  # a fresh dataset, same seed and epoch

    ds.set_epoch(1)
    second = _keys(ds)
    assert sorted(second) == sorted(stored.order) and len(second) == len(set(second))
    assert second != first
    fresh = ShardDataset(root, **kw)
    fresh.set_epoch(1)
    assert _keys(fresh) == second

    assert _keys(ShardDataset(root, **{**kw, "seed": 8})) != first


def test_state_dict_restores_seed_and_epoch_and_set_epoch_clears_position(root, stored):
    ds = ShardDataset(root, shuffle=True, seed=5, buffer_size=16, decode=False)
    ds.set_epoch(2)
    order = _keys(ds)
    other = ShardDataset(root, shuffle=True, seed=0, buffer_size=16, decode=False)
    other.load_state_dict(json.loads(json.dumps(ds.state_dict(0))))  # as through a checkpoint
    assert _keys(other) == order
    other.load_state_dict(ds.state_dict(10))
    other.set_epoch(2)  # the usual loop calls set_epoch(epoch) after loading: the resume point holds
    assert _keys(other) == order[10:]
    other.set_epoch(3)  # another epoch starts from its beginning
    assert _keys(other) != order and sorted(_keys(other)) == sorted(order)
    other.set_epoch(2)
    assert _keys(other) == order


def test_empty_selection_yields_nothing(root):
    for ds in (ShardDataset(root, "val"), ShardDataset(root, families=("video",))):
        assert len(ds) == 0
        assert list(ds) == []
        assert _loader_batches(ds, WORKERS) == []


# -- 3. DataLoader workers ---------------------------------------------------------------------------


@pytest.mark.parametrize("shuffle", [False, True])
@pytest.mark.parametrize("batch_size", [None, BATCH])
def test_dataloader_workers_yield_every_key_once(root, stored, shuffle, batch_size):
    ds = ShardDataset(root, shuffle=shuffle, seed=3, buffer_size=16, decode=False, batch_size=batch_size or 1)
    batches = _loader_batches(ds, WORKERS, batch_size)
    keys = _flat(batches)
    assert len(keys) == len(set(keys)) == len(stored.order)
    assert set(keys) == set(stored.order)
    per_worker = Counter(w for w, ks in batches for _ in ks)
    assert set(per_worker) == set(range(WORKERS))
    # The DataLoader interleaves the workers as the resume model (`_skip_counts`) assumes.
    lengths = ds._worker_lengths(WORKERS)
    assert [per_worker[w] for w in range(WORKERS)] == lengths
    assert [w for w, ks in batches for _ in ks] == _interleave(lengths, batch_size or 1)
    assert all(len(ks) <= (batch_size or 1) for _, ks in batches)


def test_dataloader_default_collate_batches_decoded_items(root, stored):
    ds = ShardDataset(root, shuffle=True, seed=3, buffer_size=16, batch_size=BATCH)
    keys: list[str] = []
    for batch in DataLoader(ds, batch_size=BATCH, num_workers=WORKERS):
        n = len(batch["key"])
        assert 1 <= n <= BATCH and all(isinstance(k, str) for k in batch["key"])
        row = stored.rows[batch["key"][0]]
        assert batch["obs"].dtype == torch.uint8
        assert tuple(batch["obs"].shape) == (n, HISTORY, 3, row["image_height"], row["image_width"])
        assert tuple(batch["history_xy_m"].shape) == (n, HISTORY, 2)
        assert tuple(batch["future_xy_m"].shape) == (n, FUTURE, 2)
        assert tuple(batch["goal_xy_m"].shape) == (n, 2)
        assert batch["history_mask"].dtype == torch.bool and batch["future_mask"].dtype == torch.bool
        # masked observation slots are zero images, the others are not
        mask = batch["history_mask"]
        filled = batch["obs"].flatten(2).amax(dim=2) > 0
        assert torch.equal(filled, mask)
        keys.extend(batch["key"])
    assert sorted(keys) == sorted(stored.order) and len(keys) == len(set(keys))


# -- 4. resume ---------------------------------------------------------------------------------------


def _resume_cases(root, num_workers: int, shuffle: bool):
    """For every k: (k, the uninterrupted run's batches, its rest after k batches, the resumed rest, aligned).

    `aligned`: the worker that serves the uninterrupted run's next batch is the lowest-numbered worker
    that still has rows, i.e. the one a fresh DataLoader asks first.
    """
    # seed 0 deals the partial row group to worker 1 (50 / 37 rows): its short last batch comes while
    # worker 0 still has batches. Unshuffled, worker 0 gets it (47 / 40 rows).
    kw = dict(shuffle=shuffle, seed=0, buffer_size=16, decode=False, batch_size=BATCH)
    ds = ShardDataset(root, **kw)
    full = _loader_batches(ds, num_workers)
    for k in range(len(full) + 1):
        position = sum(len(keys) for _, keys in full[:k])
        state = json.loads(json.dumps(ds.state_dict(position)))
        fresh = ShardDataset(root, **kw)
        fresh.load_state_dict(state)
        rest = _flat(_loader_batches(fresh, num_workers))
        aligned = k == len(full) or full[k][0] == min(w for w, _ in full[k:])
        yield k, full, _flat(full[k:]), rest, aligned


@pytest.mark.parametrize("shuffle", [True, False])
@pytest.mark.parametrize("num_workers", [0, WORKERS])
def test_resume_continues_the_uninterrupted_run(root, stored, num_workers, shuffle):
    wrong_order, wrong_rows, crossed = [], [], False
    for k, full, expected, rest, aligned in _resume_cases(root, num_workers, shuffle):
        if k == 0:
            assert sorted(expected) == sorted(stored.order)
            if num_workers:
                # unequal streams: one worker runs dry while the other still has batches
                counts = Counter(w for w, _ in full)
                assert len(set(counts.values())) > 1
                if shuffle:  # a worker's short last batch is followed by another worker's batches
                    assert any(len(keys) < BATCH for _, keys in full[:-1])
        if sorted(rest) != sorted(expected):
            wrong_rows.append(k)
        if rest != expected:  # exact order for every k, whoever's turn was next
            wrong_order.append(k)
        if aligned and num_workers and 0 < k < len(full) and len({w for w, _ in full[k:]}) == 1:
            crossed = True  # resumed after a worker's stream had ended
    assert not wrong_rows, f"resuming after these k batches gives other rows than the rest of the epoch: {wrong_rows}"
    assert not wrong_order, f"resuming after these k batches gives another order: {wrong_order}"
    assert crossed or not num_workers


def test_resume_order_when_the_next_batch_is_not_from_worker_0(root):
    misaligned = [(k, rest == expected) for k, _, expected, rest, aligned in _resume_cases(root, WORKERS, True) if not aligned]
    assert misaligned  # the case exists in this fixture
    assert all(ok for _, ok in misaligned), f"wrong order after k = {[k for k, ok in misaligned if not ok]}"


# -- 5. distributed ranks ----------------------------------------------------------------------------


@pytest.mark.parametrize("num_workers", [0, WORKERS])
def test_ranks_are_disjoint_and_cover_the_split(root, stored, num_workers):
    per_rank = []
    for rank in range(2):
        ds = ShardDataset(root, shuffle=True, seed=4, buffer_size=16, decode=False, rank=rank, world_size=2)
        keys = _flat(_loader_batches(ds, num_workers)) if num_workers else _keys(ds)
        assert keys and len(keys) == len(set(keys))
        per_rank.append(set(keys))
    assert not per_rank[0] & per_rank[1]
    assert per_rank[0] | per_rank[1] == set(stored.order)


# -- 6. skip counts ----------------------------------------------------------------------------------


def _brute_skips(lengths: list[int], position: int, batch_size: int) -> list[int]:
    seen = Counter(_interleave(lengths, batch_size)[:position])
    return [seen[w] for w in range(len(lengths))]


def test_skip_counts_match_a_simulated_interleaving():
    cases = [
        ([47, 40], 4),
        ([40, 40], 4),
        ([10, 0, 7], 3),
        ([0, 0], 2),
        ([5], 1),
        ([1, 9, 1, 9], 2),
        ([3, 3, 3], 5),
        ([12, 5, 0, 8], 4),
    ]
    rng = np.random.default_rng(0)
    for _ in range(200):
        workers = int(rng.integers(1, 6))
        cases.append(([int(n) for n in rng.integers(0, 30, workers)], int(rng.integers(1, 7))))
    for lengths, b in cases:
        total = sum(lengths)
        for position in range(total + 3):
            got = ShardDataset._skip_counts(lengths, position, b)
            want = _brute_skips(lengths, position, b)
            assert got == want, (lengths, b, position)
        assert ShardDataset._skip_counts(lengths, total + 5, b) == lengths


def test_interleave_model_sanity():
    # The brute force itself: two workers, batches of 2, the second runs dry first.
    assert _interleave([5, 2], 2) == [0, 0, 1, 1, 0, 0, 0]
    assert _interleave([0, 3], 4) == [1, 1, 1]
    assert _interleave([7, 0, 9], 3) == [0, 0, 0, 2, 2, 2, 0, 0, 0, 2, 2, 2, 0, 2, 2, 2]


# -- 7. raw bytes ------------------------------------------------------------------------------------


def test_decode_false_returns_the_stored_jpeg_bytes(root, stored):
    items = list(ShardDataset(root, shuffle=True, seed=2, decode=False))
    assert sorted(it["key"] for it in items) == sorted(stored.order)
    empty = 0
    for it in items:
        row = stored.rows[it["key"]]
        assert "obs" not in it
        assert len(it["obs_jpeg"]) == HISTORY
        for s, data in enumerate(it["obs_jpeg"]):
            assert isinstance(data, bytes)
            assert data == (row[f"obs_jpeg_{s}"] or b"")
            assert bool(data) == bool(it["history_mask"][s])
            empty += not data
    assert empty > 0


# -- review follow-ups: drop_last, layout checks, per-rank length -------------------------------------


def test_resume_with_drop_last(root):
    kw = dict(shuffle=True, seed=0, buffer_size=16, decode=False, batch_size=BATCH, drop_last=True)

    def batches(ds):
        return [list(b["key"]) for b in DataLoader(ds, batch_size=BATCH, num_workers=WORKERS, drop_last=True,
                                                   collate_fn=_collate_keys_only)]

    full = batches(ShardDataset(root, **kw))
    assert all(len(b) == BATCH for b in full)
    for k in range(len(full) + 1):
        fresh = ShardDataset(root, **kw)
        fresh.load_state_dict(ShardDataset(root, **kw).state_dict(sum(map(len, full[:k]))))
        assert batches(fresh) == full[k:], k


def _collate_keys_only(items):
    return {"key": [it["key"] for it in items]}


def test_state_with_another_layout_is_refused(root):
    state = ShardDataset(root, batch_size=4).state_dict(8, num_workers=2)
    with pytest.raises(ConfigError, match="batch_size"):
        ShardDataset(root, batch_size=8).load_state_dict(state)
    with pytest.raises(ConfigError, match="world_size"):
        ShardDataset(root, batch_size=4, world_size=2).load_state_dict(state)
    ds = ShardDataset(root, batch_size=4, decode=False)
    ds.load_state_dict(state)
    with pytest.raises(ConfigError, match="num_workers"):
        list(ds)  # iterated in-process: 1 reader, state says 2 workers


def test_len_is_per_rank(root, stored):
    lens = [len(ShardDataset(root, rank=r, world_size=2, decode=False)) for r in range(2)]
    keys = [len(_keys(ShardDataset(root, rank=r, world_size=2, decode=False))) for r in range(2)]
    assert lens == keys and sum(lens) == len(stored.order)


# -- batched mode (batches built in the workers) ------------------------------------------------------


def _batched_keys(ds, num_workers):
    return [list(b["key"]) for b in DataLoader(ds, batch_size=None, num_workers=num_workers)]


@pytest.mark.parametrize("num_workers", [0, WORKERS])
def test_batched_mode_matches_per_sample_mode(root, stored, num_workers):
    kw = dict(shuffle=True, seed=5, buffer_size=16, batch_size=BATCH)
    per_sample = [keys for _, keys in _loader_batches(ShardDataset(root, decode=False, **kw), num_workers)]
    batched = _batched_keys(ShardDataset(root, decode=False, batched=True, **kw), num_workers)
    assert batched == per_sample  # same batches, same order
    seen = 0
    for batch in DataLoader(ShardDataset(root, batched=True, **kw), batch_size=None, num_workers=num_workers):
        n = len(batch["key"])
        assert batch["obs"].dtype == torch.uint8 and batch["obs"].shape[:3] == (n, HISTORY, 3)
        assert tuple(batch["future_xy_m"].shape) == (n, FUTURE, 2) and batch["future_xy_m"].dtype == torch.float32
        for i, key in enumerate(batch["key"]):
            row = stored.rows[key]
            assert np.allclose(batch["future_xy_m"][i].numpy(), row["future_xy_m"], atol=1e-6)
            assert batch["history_mask"][i].tolist() == row["history_mask"]
            for k in range(HISTORY):
                img = batch["obs"][i, k].permute(1, 2, 0).numpy()
                if row["history_mask"][k]:
                    assert np.array_equal(img, decode_jpeg(row[f"obs_jpeg_{k}"]))
                else:
                    assert not img.any()
        seen += n
    assert seen == len(stored.order)


def test_batched_mode_resumes_exactly(root):
    kw = dict(shuffle=True, seed=0, buffer_size=16, decode=False, batch_size=BATCH, batched=True)
    full = _batched_keys(ShardDataset(root, **kw), WORKERS)
    for k in range(len(full) + 1):
        fresh = ShardDataset(root, **kw)
        fresh.load_state_dict(ShardDataset(root, **kw).state_dict(sum(map(len, full[:k])), num_workers=WORKERS))
        assert _batched_keys(fresh, WORKERS) == full[k:], k


def test_persistent_workers_follow_set_epoch_and_resume(root):
    kw = dict(shuffle=True, seed=1, buffer_size=16, decode=False, batch_size=BATCH)
    expected = {}
    for epoch in range(3):
        ref = ShardDataset(root, **kw)
        ref.set_epoch(epoch)
        expected[epoch] = _flat(_loader_batches(ref, WORKERS))
    ds = ShardDataset(root, **kw)
    loader = DataLoader(ds, batch_size=BATCH, num_workers=WORKERS, persistent_workers=True, collate_fn=_collate_keys)
    for epoch in range(3):
        ds.set_epoch(epoch)
        assert [k for _, keys in loader for k in keys] == expected[epoch], epoch
    # Resuming with persistent workers: the resumed epoch continues, the next one is whole.
    state = ds.state_dict(12)
    assert state["num_workers"] == WORKERS  # recorded by the workers themselves
    ds2 = ShardDataset(root, **kw)
    loader2 = DataLoader(ds2, batch_size=BATCH, num_workers=WORKERS, persistent_workers=True, collate_fn=_collate_keys)
    ds2.load_state_dict(state)
    ds2.set_epoch(state["epoch"])
    assert [k for _, keys in loader2 for k in keys] == expected[2][12:]
    ds2.set_epoch(0)
    assert [k for _, keys in loader2 for k in keys] == expected[0]


# -- second review: one-shot resume, repeated interruptions, copies, batched len -----------------------


@pytest.mark.parametrize("num_workers, persistent", [(0, False), (WORKERS, False), (WORKERS, True)])
def test_a_resume_point_serves_one_pass(root, num_workers, persistent):
    kw = dict(shuffle=True, seed=2, buffer_size=16, decode=False, batch_size=BATCH)
    full = _flat(_loader_batches(ShardDataset(root, **kw), num_workers))
    ds = ShardDataset(root, **kw)
    ds.load_state_dict(ShardDataset(root, **kw).state_dict(12, num_workers=num_workers))
    loader = DataLoader(ds, batch_size=BATCH, num_workers=num_workers, collate_fn=_collate_keys,
                        persistent_workers=persistent)
    assert [k for _, keys in loader for k in keys] == full[12:]
    assert [k for _, keys in loader for k in keys] == full  # the same epoch again: whole


def test_positions_add_up_over_repeated_interruptions(root):
    kw = dict(shuffle=True, seed=3, buffer_size=16, decode=False, batch_size=BATCH)
    full = _flat(_loader_batches(ShardDataset(root, **kw), WORKERS))
    state = None
    got: list[str] = []
    while len(got) < len(full):
        ds = ShardDataset(root, **kw)
        if state:
            ds.load_state_dict(state)
        seen = 0
        for _, keys in DataLoader(ds, batch_size=BATCH, num_workers=WORKERS, collate_fn=_collate_keys):
            got.extend(keys)
            seen += len(keys)
            if seen >= 3 * BATCH:  # interrupted every three batches, counting from 0 each run
                break
        state = ds.state_dict(seen)
        assert state["position"] == len(got)
    assert got == full


def test_deepcopy_keeps_state_shared_for_workers(root):
    import copy

    ds = ShardDataset(root, shuffle=True, seed=4, decode=False)
    clone = copy.deepcopy(ds)
    assert clone._shared.is_shared() and clone._shared.data_ptr() != ds._shared.data_ptr()
    clone.set_epoch(5)
    assert clone.epoch == 5 and ds.epoch == 0


def test_len_counts_batches_in_batched_mode(root, stored):
    ds = ShardDataset(root, decode=False, batched=True, batch_size=BATCH)
    assert len(ds) == -(-len(stored.order) // BATCH)  # before any pass: ceil(samples / batch)
    batches = list(DataLoader(ds, batch_size=None, num_workers=WORKERS))
    assert len(ds) == len(batches)  # after a pass the worker layout is known: exact


# -- image_size: mixed frame sizes brought to one; unknown split and family names -------------------

SMALL_HW, BIG_HW = (160, 224), (360, 640)
# (x0, y0, crop_w, crop_h), (sx, sy) worked out by hand: 640x360 -> 224x160 crops the width to
# 360 * 224 / 160 = 504 (x0 = 68); 224x160 -> 640x360 crops the height to 224 * 360 / 640 = 126 (y0 = 17).
GEOMETRY = {
    (BIG_HW, SMALL_HW): ((68, 0, 504, 360), (224 / 504, 160 / 360)),
    (SMALL_HW, BIG_HW): ((0, 17, 224, 126), (640 / 224, 360 / 126)),
    (SMALL_HW, SMALL_HW): ((0, 0, 224, 160), (1.0, 1.0)),
    (BIG_HW, BIG_HW): ((0, 0, 640, 360), (1.0, 1.0)),
}


@pytest.fixture(scope="module")
def mixed_root(tmp_path_factory) -> Path:
    """One shard file whose row groups mix 224x160 and 640x360 episodes (as the demo's train split does)."""
    base = tmp_path_factory.mktemp("mixed_sizes")
    big = replace(SHORT, width=BIG_HW[1], height=BIG_HW[0])
    for i in range(2):
        make_episode(base / "episodes", f"big{i}", seed=30 + i, spec=big, recording_id=f"big{i}")
        make_episode(base / "episodes", f"small{i}", seed=20 + i, spec=SHORT, recording_id=f"small{i}")
    cfg = replace(build_samples.PRESETS["small"], splits=SplitSpec(1.0, 0.0, 0.0))
    build_samples.run(cfg, [base / "episodes"], base / "samples", progress=False)
    return base / "samples"


@pytest.fixture(scope="module")
def mixed_rows(mixed_root) -> dict[str, dict]:
    rows = {}
    for path in sorted(mixed_root.rglob("*.parquet")):
        rows.update({r["key"]: r for r in read_wide(path).to_pylist()})
    assert {(r["image_height"], r["image_width"]) for r in rows.values()} == {SMALL_HW, BIG_HW}
    return rows


def _expected_frame(jpeg: bytes, size: tuple[int, int]) -> np.ndarray:
    """The reference: OpenCV's decode, then area resize (resize_rgb) to shrink, linear to enlarge."""
    rgb = decode_jpeg(jpeg)
    src = rgb.shape[:2]
    if src == size:
        return rgb
    (x0, y0, cw, ch), _ = GEOMETRY[(src, size)]
    if size[0] <= ch and size[1] <= cw:
        return resize_rgb(rgb, size[1], size[0])
    crop = np.ascontiguousarray(rgb[y0 : y0 + ch, x0 : x0 + cw])
    return cv2.resize(crop, (size[1], size[0]), interpolation=cv2.INTER_LINEAR)


def _samples(batches, batched: bool):
    """(key, obs [6, 3, H, W], crop, scale, mask) of every sample, and the sizes of each batch."""
    out, mixes = [], []
    for b in batches:
        for i, key in enumerate(b["key"]):
            out.append((key, b["obs"][i], b["obs_crop"][i], b["obs_scale"][i], b["history_mask"][i]))
        mixes.append({tuple(c[2:].tolist()) for c in b["obs_crop"]})
    return out, mixes


@pytest.mark.parametrize("size", [SMALL_HW, BIG_HW])
@pytest.mark.parametrize("batched", [True, False])
def test_image_size_brings_mixed_frames_to_one_size(mixed_root, mixed_rows, batched, size):
    ds = ShardDataset(mixed_root, shuffle=True, seed=1, buffer_size=16, batch_size=BATCH, batched=batched,
                      image_size=size)
    # Per sample: the DataLoader's default collate, which fails on mixed sizes without image_size.
    loader = DataLoader(ds, batch_size=None if batched else BATCH, num_workers=WORKERS)
    batches = list(loader)
    samples, mixes = _samples(batches, batched)
    assert sorted(k for k, *_ in samples) == sorted(mixed_rows)
    assert any(len(m) > 1 for m in mixes)  # some batches do mix source sizes
    for b in batches:
        assert b["obs"].dtype == torch.uint8 and tuple(b["obs"].shape[1:]) == (HISTORY, 3, *size)
        assert b["obs_crop"].dtype == b["obs_scale"].dtype == torch.float32
        assert b["obs"].is_shared()  # built in shared memory by the worker (batched) or the collate
    for key, obs, crop, scale, mask in samples:
        row = mixed_rows[key]
        src = (row["image_height"], row["image_width"])
        want_crop, want_scale = GEOMETRY[(src, size)]
        assert crop.tolist() == list(want_crop), key
        np.testing.assert_allclose(scale.numpy(), want_scale, rtol=1e-6)
        for s in range(HISTORY):
            img = obs[s].permute(1, 2, 0).numpy()
            if mask[s]:
                # bit-identical: the plain decode at its own size, resize_rgb (or linear) of it otherwise
                np.testing.assert_array_equal(img, _expected_frame(row[f"obs_jpeg_{s}"], size), err_msg=f"{key} {s}")
            else:
                assert not img.any()


def test_image_size_at_the_stored_size_changes_nothing(root, stored):
    kw = dict(shuffle=True, seed=6, buffer_size=16, batch_size=BATCH, batched=True)
    plain = list(DataLoader(ShardDataset(root, **kw), batch_size=None, num_workers=WORKERS))
    sized = list(DataLoader(ShardDataset(root, image_size=SMALL_HW, **kw), batch_size=None, num_workers=WORKERS))
    assert [b["key"] for b in sized] == [b["key"] for b in plain]
    for a, b in zip(plain, sized, strict=True):
        assert torch.equal(a["obs"], b["obs"])
        assert (b["obs_crop"] == torch.tensor([0, 0, 224, 160.0])).all() and (b["obs_scale"] == 1).all()
        assert torch.equal(a["obs_crop"], b["obs_crop"]) and torch.equal(a["obs_scale"], b["obs_scale"])
    item = next(iter(ShardDataset(root, shuffle=False)))  # per sample, no image_size: the identity too
    assert item["obs_crop"].tolist() == [0, 0, 224, 160] and item["obs_scale"].tolist() == [1, 1]


def test_mixed_batch_without_image_size_names_it(mixed_root):
    ds = ShardDataset(mixed_root, shuffle=False, batch_size=64, batched=True)  # one batch of every row
    with pytest.raises(ConfigError, match=r"mixes image sizes \[\(160, 224\), \(360, 640\)\].*image_size=\(H, W\)"):
        list(ds)


def test_resume_is_exact_with_image_size(mixed_root):
    kw = dict(shuffle=True, seed=0, buffer_size=16, batch_size=BATCH, batched=True, image_size=SMALL_HW)

    def run(ds):
        return [(list(b["key"]), b["obs"], b["obs_crop"]) for b in DataLoader(ds, batch_size=None, num_workers=WORKERS)]

    full = run(ShardDataset(mixed_root, **kw))
    # the same order as without image_size (the order needs no pixels)
    unsized = ShardDataset(mixed_root, **{**kw, "image_size": None, "decode": False})
    assert [k for k, _, _ in full] == _batched_keys(unsized, WORKERS)
    for k in sorted({0, 1, len(full) // 2, len(full) - 1, len(full)}):
        fresh = ShardDataset(mixed_root, **kw)
        fresh.load_state_dict(ShardDataset(mixed_root, **kw).state_dict(sum(len(b[0]) for b in full[:k]), num_workers=WORKERS))
        rest = run(fresh)
        assert [b[0] for b in rest] == [b[0] for b in full[k:]], k
        for (_, obs, crop), (_, want_obs, want_crop) in zip(rest, full[k:], strict=True):
            assert torch.equal(obs, want_obs) and torch.equal(crop, want_crop), k


def test_unknown_split_or_family_is_refused_naming_the_known_ones(root):
    with pytest.raises(ConfigError, match=r"\[split\]: unknown split 'validation'; known splits: train, val, test"):
        ShardDataset(root, "validation")
    with pytest.raises(ConfigError, match=r"\[families\]: unknown families \['vidoe'\]; this dataset has \['sim'\], "
                       r"known families: video, real, sim"):
        ShardDataset(root, families=("sim", "vidoe"))
    with pytest.raises(ConfigError, match=r"\[split/families\]: unknown split 'valid'.*unknown families \['Sim'\]"):
        ShardDataset(root, "valid", families=("Sim",))  # every problem at once
    # known names this dataset has no files for stay valid: 0 samples (test_empty_selection_yields_nothing)
    assert len(ShardDataset(root, "test", families=("real",))) == 0
    assert len(ShardDataset(root, families="sim")) == len(ShardDataset(root))  # one name, not its letters


@pytest.mark.parametrize("bad, decode, match", [
    ((160,), True, "not \\(height, width\\)"),
    ((0, 224), True, "not \\(height, width\\)"),
    ((160.0, 224), True, "not \\(height, width\\)"),
    (160, True, "not \\(height, width\\)"),
    ((160, 224), False, "decode=False"),
])
def test_bad_image_size_is_refused(root, bad, decode, match):
    with pytest.raises(ConfigError, match=match):
        ShardDataset(root, image_size=bad, decode=decode)
