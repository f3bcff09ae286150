"""The shard writer and readers: file sizes, row groups, checks before writing, atomic files."""

import pyarrow.parquet as pq
import pytest

from socnav_data.episode import read_episode
from socnav_data.errors import ShardError
from socnav_data.io.shards import ShardWriter, iter_row_groups, row_group_sizes, table_columns, write_rows_streaming
from socnav_data.manifest import sha256_file
from socnav_data.samples import SampleSpec, build_samples

SCHEMA = "sample.point_goal.v1"


@pytest.fixture(scope="module")
def rows(episodes_dir):
    return list(build_samples(read_episode(episodes_dir / "walk_a0"), SampleSpec(sample_rate_hz=4.0), "train"))


def test_files_and_row_groups_have_the_configured_sizes(tmp_path, rows):
    assert len(rows) > 50
    with ShardWriter(tmp_path, "sim", "train", SCHEMA, rows_per_file=25, row_group_rows=10) as w:
        for r in rows:
            w.write(r)
    files = w.files
    assert [f.path for f in files] == [f"sim/train-{i:05d}.parquet" for i in range(len(files))]
    assert [f.samples for f in files[:-1]] == [25] * (len(files) - 1) and 0 < files[-1].samples <= 25
    assert sum(f.samples for f in files) == len(rows)
    for f in files:
        path = tmp_path / f.path
        assert f.sha256 == sha256_file(path) and f.bytes == path.stat().st_size
        sizes = row_group_sizes(path)
        assert all(s <= 10 for s in sizes) and sum(sizes) == f.samples
    keys = [k for f in files for t in iter_row_groups(tmp_path / f.path, ["key"]) for k in t.column("key").to_pylist()]
    assert keys == [r["key"] for r in rows]
    assert not list(tmp_path.rglob(".*.tmp"))


def test_round_trip_values(tmp_path, rows):
    with ShardWriter(tmp_path, "sim", "train", SCHEMA) as w:
        for r in rows[:30]:
            w.write(r)
    table = pq.read_table(tmp_path / w.files[0].path)
    assert table.to_pylist() == rows[:30]
    cols = table_columns(table)
    assert cols["history_xy_m"].shape == (30, 6, 2) and cols["future_mask"].shape == (30, 5)


@pytest.mark.parametrize(
    "field, value, text",
    [("future_xy_m", [[float("nan"), 0.0]] * 5, "NaN"), ("split", "holdout", "not one of"),
     ("history_mask", [True] * 3, "history_mask"), ("goal_path_m", "far", "goal_path_m")],
)
def test_a_bad_row_is_refused_with_key_and_field_and_nothing_is_written(tmp_path, rows, field, value, text):
    bad = dict(rows[3], **{field: value})
    w = ShardWriter(tmp_path, "sim", "train", SCHEMA, rows_per_file=10)
    with pytest.raises(ShardError) as info:
        for r in rows[:3] + [bad] + rows[4:10]:
            w.write(r)
        w.close()
    msg = str(info.value)
    assert rows[3]["key"] in msg and field in msg and text in msg
    assert not list(tmp_path.rglob("*.parquet"))


def test_streaming_writer_is_atomic(tmp_path, rows):
    def gen():
        yield from rows[:15]
        raise KeyboardInterrupt  # killed mid-way

    with pytest.raises(KeyboardInterrupt):
        write_rows_streaming(tmp_path / "unit.parquet", gen(), SCHEMA, row_group_rows=10)
    assert not list(tmp_path.iterdir())
    assert write_rows_streaming(tmp_path / "unit.parquet", iter(rows[:15]), SCHEMA, row_group_rows=10) == 15
    assert row_group_sizes(tmp_path / "unit.parquet") == [10, 5]
