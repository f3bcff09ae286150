"""The frame-once sample layout (sample.point_goal.v2): each frame stored once per row group.

One dataset is built in both layouts from the same Episodes; the v2 one must hold the same samples as
v1 (pixel for pixel, through the loader), fewer bytes, self-contained row groups, and the validator
must catch each way its frame pool can break.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipelines import build_samples
from socnav_data.io.shards import expand_frames, pool_frames, read_rows, read_wide, row_jpegs, table_columns
from socnav_data.manifest import MANIFEST_NAME, sha256_file
from socnav_data.splits import SplitSpec
from socnav_data.synthetic import WalkSpec, make_episode
from socnav_data.training.dataset import ShardDataset
from socnav_data.validate import validate

WALK = WalkSpec(duration_s=20.0, stop_at_s=6.0, turn_at_s=11.0)
SHARD = "sim/train-00000.parquet"


@pytest.fixture(scope="module")
def layouts(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("frames_once")
    for i in range(3):
        make_episode(base / "episodes", f"walk{i}", seed=20 + i, spec=WALK, recording_id=f"rec{i}")
    cfg = replace(build_samples.PRESETS["small"], splits=SplitSpec(1.0, 0.0, 0.0))
    out = {}
    for layout in ("per_sample", "frames_once"):
        out[layout] = base / layout
        build_samples.run(replace(cfg, layout=layout), [base / "episodes"], out[layout], progress=False)
    return out


def _wide_rows(root: Path) -> dict[str, dict]:
    return {r["key"]: r for f in sorted(root.rglob("*.parquet")) for r in read_wide(f).to_pylist()}


def test_the_default_layout_is_v2_and_holds_the_same_samples_as_v1(layouts):
    v1, v2 = layouts["per_sample"], layouts["frames_once"]
    assert json.loads((v2 / MANIFEST_NAME).read_text())["kind"] == "sample.point_goal.v2"
    assert json.loads((v1 / MANIFEST_NAME).read_text())["kind"] == "sample.point_goal.v1"
    assert build_samples.Config().layout == "frames_once"
    assert _wide_rows(v1) == _wide_rows(v2)  # every column of every sample, JPEG bytes included


def test_v2_stores_each_frame_once_per_row_group(layouts):
    size = {k: sum(f.stat().st_size for f in root.rglob("*.parquet")) for k, root in layouts.items()}
    assert size["per_sample"] > 3 * size["frames_once"], size
    pf = pq.ParquetFile(layouts["frames_once"] / SHARD)
    for g in range(pf.num_row_groups):
        table = pf.read_row_group(g)
        pool = table.column("frames").combine_chunks().flatten().to_pylist()
        assert len(set(pool)) == len(pool)  # no JPEG twice in one row group
        index = np.array(table.column("obs_frame").to_pylist())
        assert set(np.unique(index[index >= 0])) == set(range(len(pool)))  # each frame used, none missing
        assert len(pool) < 2 * table.num_rows  # about one new frame per sample, not six


def test_each_row_group_is_self_contained(layouts):
    """Any row group alone gives its samples' frames, equal to v1's (what shuffling and resume need)."""
    v1 = _wide_rows(layouts["per_sample"])
    pf = pq.ParquetFile(layouts["frames_once"] / SHARD)
    for g in reversed(range(pf.num_row_groups)):
        cols = table_columns(pf.read_row_group(g))
        for r, key in enumerate(cols["key"]):
            assert row_jpegs(cols, r) == [v1[key][f"obs_jpeg_{k}"] for k in range(6)]


def test_pool_and_expand_round_trip_and_empty_bytes_read_as_masked(layouts):
    wide = read_wide(layouts["per_sample"] / SHARD).slice(0, 30)
    assert expand_frames(pool_frames(wide)).equals(wide)
    # A shard written before masked slots became null holds b"": pooled alike, read back as null.
    old = wide.set_column(0 + wide.schema.get_field_index("obs_jpeg_0"), wide.schema.field("obs_jpeg_0"),
                          pa.array([v or b"" for v in wide.column("obs_jpeg_0").to_pylist()], pa.binary()))
    assert expand_frames(pool_frames(old)).equals(wide)


def test_the_loader_gives_the_same_pixels_for_both_layouts(layouts):
    items = {}
    for layout, root in layouts.items():
        items[layout] = {b["key"][i]: b["obs"][i].clone() for b in ShardDataset(root, shuffle=True, seed=3, batch_size=8,
                                                                                   batched=True) for i in range(len(b["key"]))}
    assert items["per_sample"].keys() == items["frames_once"].keys()
    for key, obs in items["per_sample"].items():
        assert np.array_equal(obs.numpy(), items["frames_once"][key].numpy()), key


def test_read_rows_gives_wide_rows_from_v2(layouts):
    rows = read_rows(layouts["frames_once"] / SHARD, [0, 17, 39])
    assert [r["key"] for r in rows] == [read_wide(layouts["frames_once"] / SHARD).column("key")[i].as_py() for i in (0, 17, 39)]
    assert all(r["obs_jpeg_5"] for r in rows)


# -- the validator on a broken pool -----------------------------------------------------------------
@pytest.fixture
def ds(layouts, tmp_path) -> Path:
    dst = tmp_path / "v2"
    shutil.copytree(layouts["frames_once"], dst)
    return dst


def _rewrite(ds: Path, edit) -> None:
    """Rewrite the shard's first row group through `edit(table) -> table` (others as they are), and
    reseal the manifest so only the edit is reported."""
    pf = pq.ParquetFile(ds / SHARD)
    groups = [pf.read_row_group(g) for g in range(pf.num_row_groups)]
    groups[0] = edit(groups[0])
    with pq.ParquetWriter(ds / SHARD, groups[1].schema) as w:
        for t in groups:
            w.write_table(t.cast(groups[1].schema))
    manifest = json.loads((ds / MANIFEST_NAME).read_text())
    entry = next(f for f in manifest["files"] if f["path"] == SHARD)
    entry["sha256"], entry["bytes"] = sha256_file(ds / SHARD), (ds / SHARD).stat().st_size
    (ds / MANIFEST_NAME).write_text(json.dumps(manifest))


def _set_index(table: pa.Table, row: int, slot: int, value: int) -> pa.Table:
    index = np.array(table.column("obs_frame").to_pylist(), dtype=np.int32)
    index[row, slot] = value
    arr = pa.FixedSizeListArray.from_arrays(pa.array(index.ravel(), pa.int32()), 6)
    return table.set_column(table.schema.get_field_index("obs_frame"), table.schema.field("obs_frame"), arr)


def _messages(ds: Path) -> list[str]:
    return [f"{p.key} {p.field}: {p.message}" for p in validate(ds, progress=False).problems]


def test_a_clean_v2_dataset_validates(ds):
    assert _messages(ds) == []


def test_an_index_outside_the_pool(ds):
    _rewrite(ds, lambda t: _set_index(t, 3, 5, 10_000))
    assert any("obs_frame[5]" in m and "outside the row group's frame pool" in m for m in _messages(ds))


def test_an_unmasked_slot_without_a_frame_and_an_orphaned_frame(ds):
    # Unlink every use of the pool's last frame: those slots lose their image, the frame is orphaned.
    index = np.array(pq.ParquetFile(ds / SHARD).read_row_group(0).column("obs_frame").to_pylist())
    uses = np.argwhere(index == index.max())
    slot = int(uses[0][1])

    def edit(t):
        for row, k in uses:
            t = _set_index(t, int(row), int(k), -1)
        return t

    _rewrite(ds, edit)
    msgs = _messages(ds)
    assert any(f"obs_frame[{slot}]" in m and "image missing for an unmasked slot" in m for m in msgs), msgs
    assert any("used by no slot" in m for m in msgs), msgs


def test_a_masked_slot_that_refers_to_a_frame(ds):
    table = pq.ParquetFile(ds / SHARD).read_row_group(0)
    mask = np.array(table.column("history_mask").to_pylist())
    row, slot = map(int, np.argwhere(~mask)[0])
    _rewrite(ds, lambda t: _set_index(t, row, slot, 0))
    assert any(f"obs_frame[{slot}]" in m and "masked slot refers to a frame" in m for m in _messages(ds))


def test_a_pool_out_of_first_use_order(ds):
    # Point row 0's o_t at the frame the row group's last row adds: first used before it is stored.
    def edit(t):
        n_pool = sum(len(v) for v in t.column("frames").to_pylist())
        return _set_index(t, 0, 5, n_pool - 1)

    _rewrite(ds, edit)
    assert any("first used here but stored in row" in m for m in _messages(ds))


def test_a_damaged_pooled_frame_is_reported_once(ds):
    def edit(t):
        frames = t.column("frames").to_pylist()
        frames[2] = [b"\xff\xd8garbage\xff\xd9" for _ in frames[2]]
        return t.set_column(t.schema.get_field_index("frames"), t.schema.field("frames"),
                            pa.array(frames, t.schema.field("frames").type))

    _rewrite(ds, edit)
    bad = [m for m in _messages(ds) if "does not decode" in m]
    assert len(bad) == 1, bad  # one frame, used by up to six samples: one problem


@pytest.mark.parametrize("image_size", [None, (48, 64)])
@pytest.mark.parametrize("cache_mb", [0.0, 0.05, 256.0])
def test_the_decoded_frame_cache_changes_no_pixel(layouts, image_size, cache_mb):
    """Each pooled frame decoded once (and resized once) gives the pixels of decoding every slot, with
    the cache off, with a budget too small for a row group's frames, and with room for all."""
    root = layouts["frames_once"]

    def pixels(mb):
        ds = ShardDataset(root, shuffle=True, seed=4, batch_size=8, batched=True, image_size=image_size, frame_cache_mb=mb)
        return {b["key"][i]: b["obs"][i].clone().numpy() for b in ds for i in range(len(b["key"]))}

    want, got = pixels(0.0), pixels(cache_mb)
    assert want.keys() == got.keys()
    assert all(np.array_equal(want[k], got[k]) for k in want)


def test_the_frame_cache_gives_its_bytes_back():
    from socnav_data.training.dataset import _Budget, _FramePool

    budget = _Budget(10_000)
    pool = _FramePool(budget)
    frame = np.ones((20, 30, 3), np.uint8)
    pool.keep(0, frame)
    pool.keep(1, frame)
    assert budget.used == 2 * frame.nbytes
    pool.keep(2, np.ones((60, 60, 3), np.uint8))  # over the budget: not kept
    assert budget.used == 2 * frame.nbytes
    out = np.zeros_like(frame)
    assert pool.copy_to(1, out) and out.all() and not pool.copy_to(2, out)
    del pool
    assert budget.used == 0
