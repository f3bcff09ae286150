"""`socnav validate` catches each kind of corruption, names shard, key and field, and reports all at once.

One real dataset (synthetic Episodes -> build_samples, preset "small") is built once per module and
copied into each test's tmp_path before that test corrupts it, so the tests are independent.
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from cli.main import main
from pipelines import build_samples
from socnav_data.errors import ValidationFailed
from socnav_data.manifest import MANIFEST_NAME, sha256_file
from socnav_data.schemas import arrow_schema
from socnav_data.splits import SplitSpec, split_of
from socnav_data.synthetic import WalkSpec, make_episode
from socnav_data.validate import Problem, validate

SCHEMA_NAME = "sample.point_goal.v1"
SCHEMA = arrow_schema(SCHEMA_NAME)
WALK = WalkSpec(duration_s=20.0, stop_at_s=6.0, turn_at_s=11.0)
# Recording ids picked so that the default SplitSpec gives three train recordings (two train files of
# the "small" preset's 40 rows), one val and one test recording.
RECORDINGS = {"rec_00": "train", "rec_01": "train", "rec_02": "train", "rec_04": "val", "rec_05": "test"}
TEST = "sim/test-00000.parquet"
TRAIN0 = "sim/train-00000.parquet"
TRAIN1 = "sim/train-00001.parquet"
VAL = "sim/val-00000.parquet"
SHARDS = [TEST, TRAIN0, TRAIN1, VAL]
FAILED = ValidationFailed.exit_code
GARBAGE_JPEG = b"\xff\xd8garbage\xff\xd9"
_ANY = object()


# ----------------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("validate_src")
    episodes = root / "episodes"
    for seed, rec in enumerate(RECORDINGS):
        make_episode(episodes, f"ep_{rec}", seed=seed, spec=WALK, recording_id=rec)
    out = root / "samples"
    # The v1 layout (six JPEG columns): its cells are corrupted one by one below; the frame-once layout
    # (v2, the default) has its own tests in test_validate_frames_once.py.
    build_samples.run(replace(build_samples.PRESETS["small"], layout="per_sample"), [episodes], out, progress=False)
    return out


@pytest.fixture
def ds(built: Path, tmp_path: Path) -> Path:
    """A private copy of the dataset, free to corrupt."""
    dst = tmp_path / "samples"
    shutil.copytree(built, dst)
    return dst


# ------------------------------------------------------------------------------------------ helpers


def read_shard(ds: Path, rel: str) -> pa.Table:
    table = pq.read_table(ds / rel)
    assert table.schema.equals(SCHEMA), f"{rel} was not written with the sample schema"
    return table


def write_shard(ds: Path, rel: str, table: pa.Table) -> None:
    pq.write_table(table, ds / rel)


def set_cell(table: pa.Table, column: str, row: int, value) -> pa.Table:
    """The table with one cell replaced, the column keeping its Arrow type."""
    idx = table.schema.get_field_index(column)
    fld = table.schema.field(idx)
    values = table.column(column).to_pylist()
    values[row] = value
    return table.set_column(idx, fld, pa.array(values, type=fld.type))


def cell(table: pa.Table, column: str, row: int):
    return table.column(column)[row].as_py()


def load_manifest(ds: Path) -> dict:
    return json.loads((ds / MANIFEST_NAME).read_text())


def save_manifest(ds: Path, manifest: dict) -> None:
    (ds / MANIFEST_NAME).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")


def reseal(ds: Path, rel: str) -> None:
    """Update the manifest's sha256 and bytes of `rel`, isolating the corruption inside the file."""
    manifest = load_manifest(ds)
    entries = [f for f in manifest["files"] if f["path"] == rel]
    assert len(entries) == 1, rel
    entries[0]["sha256"] = sha256_file(ds / rel)
    entries[0]["bytes"] = (ds / rel).stat().st_size
    save_manifest(ds, manifest)


def check(ds: Path, **kw) -> list[Problem]:
    return validate(ds, progress=False, **kw).problems


def find(problems: list[Problem], shard: str, key=_ANY, field=_ANY, text: str = "") -> list[Problem]:
    """Problems at `shard` with this key and field (None means "none applies") whose message holds `text`."""
    return [
        p
        for p in problems
        if p.shard == shard and (key is _ANY or p.key == key) and (field is _ANY or p.field == field) and text in p.message
    ]


def assert_found(problems: list[Problem], shard: str, key=_ANY, field=_ANY, text: str = "") -> Problem:
    hits = find(problems, shard, key, field, text)
    listing = "\n".join(map(str, problems)) or "<no problems>"
    assert hits, f"no problem at {shard} key={key} field={field} ~{text!r}; got:\n{listing}"
    return hits[0]


def where(problems: list[Problem]) -> set[tuple[str, str | None, str | None]]:
    return {(p.shard, p.key, p.field) for p in problems}


def run_cli(ds: Path, capsys, *extra: str) -> tuple[int, list[str]]:
    capsys.readouterr()  # drop anything printed before
    rc = main(["validate", str(ds), "-q", *extra])
    return rc, capsys.readouterr().out.splitlines()


def assert_cli_line(lines: list[str], shard: str, key: str | None = None, field: str | None = None, text: str = "") -> None:
    """One printed line names the shard, the key and the field (and holds `text`)."""

    def names(line: str) -> bool:
        return (
            line.startswith(shard)
            and (key is None or f"key={key}" in line)
            and (field is None or f"field={field}" in line)
            and text in line
        )

    assert any(names(line) for line in lines), (
        f"no printed line names {shard} key={key} field={field} ~{text!r}; printed:\n" + "\n".join(lines)
    )


def assert_cli_fails(ds: Path, capsys, expected_problems: int | None = None, *extra: str) -> list[str]:
    rc, lines = run_cli(ds, capsys, *extra)
    assert rc == FAILED != 0, f"exit code {rc}; printed:\n" + "\n".join(lines)
    assert lines and lines[-1].startswith("validate: FAILED"), lines[-1:]
    if expected_problems is not None:
        assert f"problems={expected_problems} " in lines[-1], lines[-1]
    return lines


# -------------------------------------------------------------------------------------------- tests


def test_fixture_has_the_expected_layout(built: Path) -> None:
    """Guard for the other tests: the files and splits they corrupt really exist."""
    assert {rec: split_of(rec, SplitSpec()) for rec in RECORDINGS} == RECORDINGS
    manifest = load_manifest(built)
    assert sorted(f["path"] for f in manifest["files"]) == SHARDS
    assert manifest["splits"] == RECORDINGS
    for rel in SHARDS:
        table = read_shard(built, rel)
        assert table.num_rows >= 10
        assert set(table.column("split").to_pylist()) == {rel.split("/")[1].split("-")[0]}


def test_clean_dataset_validates(ds: Path, capsys) -> None:
    manifest = load_manifest(ds)
    for images in ("decode", "header", "none"):
        report = validate(ds, images=images, progress=False)
        assert report.problems == [], images
        assert report.ok
        assert report.files == len(SHARDS)
        assert report.samples == manifest["counts"]["total"]
    # A lone shard (no manifest checks) validates too.
    single = validate(ds / TRAIN0, progress=False)
    assert single.ok and single.files == 1 and single.samples == read_shard(ds, TRAIN0).num_rows

    for extra in ((), ("--images", "header")):
        rc, lines = run_cli(ds, capsys, *extra)
        assert rc == 0, lines
        assert lines == [lines[-1]], "a clean dataset prints only the summary"
        assert lines[-1].startswith("validate: ok")
        assert f"files={len(SHARDS)} samples={manifest['counts']['total']} problems=0" in lines[-1]


@pytest.mark.parametrize("cut", [1, 5000])
def test_truncated_shard(ds: Path, capsys, cut: int) -> None:
    path = ds / TEST
    data = path.read_bytes()
    path.write_bytes(data[:-cut])

    problems = check(ds)
    assert_found(problems, TEST, None, None, "size")
    assert_found(problems, TEST, None, None, "sha256")
    assert_found(problems, TEST, None, None, "not a readable Parquet file")
    # The other shards are still checked and clean.
    assert {p.shard for p in problems} <= {TEST, MANIFEST_NAME}

    lines = assert_cli_fails(ds, capsys, len(problems))
    assert_cli_line(lines, TEST, text="not a readable Parquet file")
    assert_cli_line(lines, TEST, text="size")


def test_changed_byte_in_a_jpeg(ds: Path, capsys) -> None:
    path = ds / TRAIN1
    jpeg = cell(read_shard(ds, TRAIN1), "obs_jpeg_5", 3)
    data = bytearray(path.read_bytes())
    start = bytes(data).find(jpeg)
    assert start > 0, "JPEG columns are stored uncompressed, so the bytes are in the file"
    # A byte in the middle of the entropy-coded data that cannot form or break a 0xFF marker.
    offset = next(
        i for i in range(start + len(jpeg) // 2, start + len(jpeg)) if data[i] not in (0xFE, 0xFF) and data[i - 1] != 0xFF
    )
    data[offset] ^= 0x01
    path.write_bytes(bytes(data))
    assert pq.read_table(path).num_rows > 0, "the file still opens and reads"

    problems = check(ds)
    assert_found(problems, TRAIN1, None, None, "sha256")
    assert not find(problems, TRAIN1, text="size"), "same size: only the digest and page checksums can tell"
    # The page checksum locates the change: its column, and the keys of its row group.
    located = [p for p in problems if p.field and p.field.startswith("obs_jpeg_") and "CRC" in p.message]
    assert len(located) == 1 and located[0].key is not None
    assert {p.shard for p in problems} == {TRAIN1}

    lines = assert_cli_fails(ds, capsys, len(problems))
    assert_cli_line(lines, TRAIN1, text="sha256")
    assert_cli_line(lines, TRAIN1, key=located[0].key, field=located[0].field, text="CRC")


def test_missing_and_extra_column(ds: Path, capsys) -> None:
    table = read_shard(ds, VAL).drop_columns(["goal_path_m"])
    table = table.append_column("foo", pa.array(range(table.num_rows), pa.int64()))
    write_shard(ds, VAL, table)

    problems = check(ds)
    assert_found(problems, VAL, None, "goal_path_m", "missing")
    assert_found(problems, VAL, None, "foo", "unexpected column")
    assert_found(problems, VAL, None, None, "sha256")

    lines = assert_cli_fails(ds, capsys, len(problems))
    assert_cli_line(lines, VAL, field="goal_path_m", text="missing")
    assert_cli_line(lines, VAL, field="foo", text="unexpected column")


def test_retyped_column(ds: Path, capsys) -> None:
    table = read_shard(ds, TEST)
    idx = table.schema.get_field_index("image_width")
    table = table.set_column(
        idx, pa.field("image_width", pa.int64(), nullable=False), table.column("image_width").cast(pa.int64())
    )
    write_shard(ds, TEST, table)
    reseal(ds, TEST)

    problems = check(ds)
    p = assert_found(problems, TEST, None, "image_width", "int64")
    assert "int32" in p.message
    lines = assert_cli_fails(ds, capsys, len(problems))
    assert_cli_line(lines, TEST, field="image_width", text="int32")


def test_jpeg_that_does_not_decode(ds: Path, capsys) -> None:
    table = read_shard(ds, TRAIN0)
    key = cell(table, "key", 4)
    assert cell(table, "history_mask", 4)[5], "slot 5 (o_t) is always present"
    write_shard(ds, TRAIN0, set_cell(table, "obs_jpeg_5", 4, GARBAGE_JPEG))
    reseal(ds, TRAIN0)

    problems = check(ds)
    assert where(problems) == {(TRAIN0, key, "obs_jpeg_5")}, "\n".join(map(str, problems))
    assert len(problems) == 1
    assert "does not decode" in problems[0].message

    lines = assert_cli_fails(ds, capsys, 1)
    assert_cli_line(lines, TRAIN0, key=key, field="obs_jpeg_5", text="does not decode")


def test_truncated_jpeg_is_caught_by_decode_and_header_modes(ds: Path, capsys) -> None:
    table = read_shard(ds, TRAIN1)
    key = cell(table, "key", 2)
    jpeg = cell(table, "obs_jpeg_5", 2)
    write_shard(ds, TRAIN1, set_cell(table, "obs_jpeg_5", 2, jpeg[: len(jpeg) // 2]))
    reseal(ds, TRAIN1)

    for images in ("decode", "header"):
        problems = check(ds, images=images)
        assert where(problems) == {(TRAIN1, key, "obs_jpeg_5")}, (images, problems)
    assert check(ds, images="none") == []

    lines = assert_cli_fails(ds, capsys, 1, "--images", "header")
    assert_cli_line(lines, TRAIN1, key=key, field="obs_jpeg_5", text="JPEG")


def test_masked_and_unmasked_image_slots(ds: Path, capsys) -> None:
    table = read_shard(ds, TRAIN0)
    masks = table.column("history_mask").to_pylist()
    padded = next(i for i, m in enumerate(masks) if not m[0])  # a row whose slot 0 is masked
    other = next(i for i in range(table.num_rows) if i != padded)
    k_padded, k_other = cell(table, "key", padded), cell(table, "key", other)
    table = set_cell(table, "obs_jpeg_0", padded, cell(table, "obs_jpeg_5", padded))
    table = set_cell(table, "obs_jpeg_5", other, b"")
    write_shard(ds, TRAIN0, table)
    reseal(ds, TRAIN0)

    problems = check(ds)
    assert where(problems) == {(TRAIN0, k_padded, "obs_jpeg_0"), (TRAIN0, k_other, "obs_jpeg_5")}
    assert_found(problems, TRAIN0, k_padded, "obs_jpeg_0", "masked slot")
    assert_found(problems, TRAIN0, k_other, "obs_jpeg_5", "missing")

    lines = assert_cli_fails(ds, capsys, 2)
    assert_cli_line(lines, TRAIN0, key=k_padded, field="obs_jpeg_0")
    assert_cli_line(lines, TRAIN0, key=k_other, field="obs_jpeg_5")


def test_schema_violation_out_of_range(ds: Path, capsys) -> None:
    table = read_shard(ds, TEST)
    key = cell(table, "key", 2)
    write_shard(ds, TEST, set_cell(table, "scale_confidence", 2, 1.5))
    reseal(ds, TEST)

    problems = check(ds)
    assert where(problems) == {(TEST, key, "scale_confidence")}, "\n".join(map(str, problems))
    assert "1.5" in problems[0].message

    lines = assert_cli_fails(ds, capsys, len(problems))
    assert_cli_line(lines, TEST, key=key, field="scale_confidence", text="1.5")


def test_schema_violation_split_not_in_enum(ds: Path, capsys) -> None:
    table = read_shard(ds, VAL)
    key = cell(table, "key", 0)
    write_shard(ds, VAL, set_cell(table, "split", 0, "bogus"))

    problems = check(ds)
    at_split = find(problems, VAL, key, "split")
    enum = [p for p in at_split if "not one of" in p.message]  # the JSON Schema's enum
    assert len(enum) == 1 and "bogus" in enum[0].message, "\n".join(map(str, problems))
    assert_found(problems, VAL, key, "split", "in a file of split 'val'")  # and the file it sits in
    assert_found(problems, MANIFEST_NAME, None, "counts.by_split")

    lines = assert_cli_fails(ds, capsys, len(problems))
    assert_cli_line(lines, VAL, key=key, field="split", text="bogus")


def test_nan_and_infinite_values(ds: Path, capsys) -> None:
    table = read_shard(ds, TRAIN1)
    k_nan, k_inf = cell(table, "key", 1), cell(table, "key", 5)
    future = cell(table, "future_xy_m", 1)
    future[2][1] = math.nan
    table = set_cell(table, "future_xy_m", 1, future)
    table = set_cell(table, "goal_path_m", 5, math.inf)
    write_shard(ds, TRAIN1, table)
    reseal(ds, TRAIN1)

    problems = check(ds)
    assert where(problems) == {(TRAIN1, k_nan, "future_xy_m"), (TRAIN1, k_inf, "goal_path_m")}, "\n".join(map(str, problems))
    assert len(problems) == 2
    assert all("NaN or infinite" in p.message for p in problems)

    lines = assert_cli_fails(ds, capsys, 2)
    assert_cli_line(lines, TRAIN1, key=k_nan, field="future_xy_m")
    assert_cli_line(lines, TRAIN1, key=k_inf, field="goal_path_m")


def test_duplicate_keys_within_and_across_files(ds: Path, capsys) -> None:
    val = read_shard(ds, VAL)
    k_val = cell(val, "key", 0)
    write_shard(ds, VAL, set_cell(val, "key", 1, k_val))
    k_train = cell(read_shard(ds, TRAIN0), "key", 7)
    write_shard(ds, TRAIN1, set_cell(read_shard(ds, TRAIN1), "key", 0, k_train))
    reseal(ds, VAL)
    reseal(ds, TRAIN1)

    problems = check(ds)
    assert where(problems) == {(VAL, k_val, "key"), (TRAIN1, k_train, "key")}, "\n".join(map(str, problems))
    assert_found(problems, VAL, k_val, "key", f"also in {VAL}")
    assert_found(problems, TRAIN1, k_train, "key", f"also in {TRAIN0}")
    # The borrowed key names another episode than its row's episode_id: that is reported too.
    assert_found(problems, TRAIN1, k_train, "key", "does not start with its episode_id")

    lines = assert_cli_fails(ds, capsys, 3)
    assert_cli_line(lines, VAL, key=k_val, field="key", text="duplicate")
    assert_cli_line(lines, TRAIN1, key=k_train, field="key", text="duplicate")


def test_recording_in_two_splits(ds: Path, capsys) -> None:
    table = read_shard(ds, VAL)
    idx = table.schema.get_field_index("recording_id")
    table = table.set_column(idx, table.schema.field(idx), pa.array(["rec_00"] * table.num_rows, pa.string()))
    write_shard(ds, VAL, table)
    reseal(ds, VAL)

    problems = check(ds)
    overlap = [p for p in problems if p.field == "recording_id"]
    assert len(overlap) == 1, "\n".join(map(str, problems))
    assert "'rec_00'" in overlap[0].message and "train" in overlap[0].message and "val" in overlap[0].message
    listed = assert_found(problems, MANIFEST_NAME, None, "splits", "'rec_00'")
    assert "train" in listed.message and "val" in listed.message
    assert len(problems) == 2, "\n".join(map(str, problems))

    lines = assert_cli_fails(ds, capsys, 2)
    assert any("field=recording_id" in line and "rec_00" in line for line in lines), lines
    assert_cli_line(lines, MANIFEST_NAME, field="splits", text="rec_00")


def test_manifest_counts_do_not_match(ds: Path, capsys) -> None:
    manifest = load_manifest(ds)
    manifest["counts"]["total"] += 1
    manifest["counts"]["by_split"]["train"] += 1
    entry = next(f for f in manifest["files"] if f["path"] == VAL)
    entry["samples"] += 1
    save_manifest(ds, manifest)
    rows = read_shard(ds, VAL).num_rows

    problems = check(ds)
    assert where(problems) == {
        (MANIFEST_NAME, None, "counts.total"),
        (MANIFEST_NAME, None, "counts.by_split"),
        (VAL, None, None),
    }, "\n".join(map(str, problems))
    assert_found(problems, MANIFEST_NAME, None, "counts.total", f"manifest says {manifest['counts']['total']}")
    assert_found(problems, VAL, None, None, f"{rows} rows, manifest says {rows + 1}")

    lines = assert_cli_fails(ds, capsys, 3)
    assert_cli_line(lines, MANIFEST_NAME, field="counts.total")
    assert_cli_line(lines, MANIFEST_NAME, field="counts.by_split")
    assert_cli_line(lines, VAL, text="rows, manifest says")


def test_files_missing_or_not_in_the_manifest(ds: Path, capsys) -> None:
    (ds / TEST).unlink()
    extra = "sim/train-00002.parquet"
    shutil.copyfile(ds / TRAIN1, ds / extra)

    problems = check(ds)
    assert_found(problems, TEST, None, None, "missing on disk")
    assert_found(problems, extra, None, None, "not in the manifest")
    # The unlisted copy is still read: every one of its keys is a duplicate of train-00001's.
    dup = find(problems, extra, field="key", text=f"also in {TRAIN1}")
    assert len(dup) == read_shard(ds, TRAIN1).num_rows

    lines = assert_cli_fails(ds, capsys, len(problems), "--max-problems", "1000")
    assert_cli_line(lines, TEST, text="missing on disk")
    assert_cli_line(lines, extra, text="not in the manifest")


def test_missing_manifest_is_a_problem_and_shards_are_still_checked(ds: Path, capsys) -> None:
    (ds / MANIFEST_NAME).unlink()
    table = read_shard(ds, TRAIN0)
    key = cell(table, "key", 0)
    write_shard(ds, TRAIN0, set_cell(table, "goal_path_m", 0, math.nan))

    problems = check(ds)
    assert_found(problems, MANIFEST_NAME, None, None, "manifest missing")
    assert_found(problems, TRAIN0, key, "goal_path_m", "NaN")
    lines = assert_cli_fails(ds, capsys, len(problems))
    assert_cli_line(lines, MANIFEST_NAME, text="manifest missing")


def test_every_problem_is_reported_in_one_run(ds: Path, capsys) -> None:
    # 1. truncated file
    (ds / TEST).write_bytes((ds / TEST).read_bytes()[:-200])
    # 2. a JPEG that does not decode
    t0 = read_shard(ds, TRAIN0)
    k_jpeg = cell(t0, "key", 3)
    write_shard(ds, TRAIN0, set_cell(t0, "obs_jpeg_5", 3, GARBAGE_JPEG))
    # 3. NaN, schema violation and a duplicate key (of a train-00000 row) in one file
    t1 = read_shard(ds, TRAIN1)
    k_nan, k_schema = cell(t1, "key", 2), cell(t1, "key", 4)
    k_dup = cell(t0, "key", 9)
    t1 = set_cell(t1, "goal_path_m", 2, math.nan)
    t1 = set_cell(t1, "scale_confidence", 4, -0.5)
    t1 = set_cell(t1, "key", 6, k_dup)
    write_shard(ds, TRAIN1, t1)
    # 4. missing and extra column
    val = read_shard(ds, VAL).drop_columns(["goal_path_m"])
    write_shard(ds, VAL, val.append_column("foo", pa.array([0] * val.num_rows, pa.int64())))
    # 5. a manifest count
    manifest = load_manifest(ds)
    manifest["counts"]["by_tag"]["turning"] += 7
    save_manifest(ds, manifest)

    report = validate(ds, progress=False)
    problems = report.problems
    assert not report.ok
    assert_found(problems, TEST, None, None, "not a readable Parquet file")
    assert_found(problems, TRAIN0, k_jpeg, "obs_jpeg_5", "does not decode")
    assert_found(problems, TRAIN0, None, None, "sha256")
    assert_found(problems, TRAIN1, k_nan, "goal_path_m", "NaN")
    assert_found(problems, TRAIN1, k_schema, "scale_confidence")
    assert_found(problems, TRAIN1, k_dup, "key", f"also in {TRAIN0}")
    assert_found(problems, TRAIN1, None, None, "sha256")
    assert_found(problems, VAL, None, "goal_path_m", "missing")
    assert_found(problems, VAL, None, "foo", "unexpected column")
    assert_found(problems, MANIFEST_NAME, None, "counts.by_tag")
    assert not [p for p in problems if "could not be checked" in p.message]

    # Files checked in parallel give the same report, in the same order.
    assert validate(ds, workers=2, progress=False).problems == problems

    lines = assert_cli_fails(ds, capsys, len(problems))
    assert len(lines) == len(problems) + 1, "every problem printed, then the summary"
    assert lines[:-1] == [str(p) for p in problems]
    assert_cli_line(lines, TEST, text="not a readable Parquet file")
    assert_cli_line(lines, TRAIN0, key=k_jpeg, field="obs_jpeg_5")
    assert_cli_line(lines, TRAIN1, key=k_nan, field="goal_path_m")
    assert_cli_line(lines, TRAIN1, key=k_schema, field="scale_confidence")
    assert_cli_line(lines, TRAIN1, key=k_dup, field="key")
    assert_cli_line(lines, VAL, field="goal_path_m")
    assert_cli_line(lines, VAL, field="foo")
    assert_cli_line(lines, MANIFEST_NAME, field="counts.by_tag")

    # --max-problems limits what is printed, not what is counted.
    rc, lines = run_cli(ds, capsys, "--max-problems", "2")
    assert rc == FAILED
    assert lines[:2] == [str(p) for p in problems[:2]]
    assert lines[2] == f"... and {len(problems) - 2} more problem(s)"
    assert f"problems={len(problems)} " in lines[-1]


# ------------------------------------------------------------------ regressions found in review


def test_nan_after_a_null_row_names_the_right_key(ds):
    """flatten() skips null rows; the row a bad value belongs to must still be the right one."""
    t = read_shard(ds, VAL)
    fields = [f.with_nullable(True) if f.name == "future_xy_m" else f for f in SCHEMA]
    values = t.column("future_xy_m").to_pylist()
    values[1] = None
    values[3][2][0] = math.nan
    t = t.set_column(t.schema.get_field_index("future_xy_m"), fields[t.schema.get_field_index("future_xy_m")],
                     pa.array(values, type=SCHEMA.field("future_xy_m").type))
    write_shard(ds, VAL, t)
    problems = check(ds)
    key1, key3 = cell(t, "key", 1), cell(t, "key", 3)
    assert find(problems, VAL, key1, "future_xy_m", "null")
    assert find(problems, VAL, key3, "future_xy_m", "NaN")
    assert not find(problems, VAL, cell(t, "key", 2), "future_xy_m")
    assert find(problems, VAL, None, "future_xy_m", "nullable")


def test_a_file_with_a_missing_column_still_takes_part_in_duplicate_checks(ds):
    t0 = read_shard(ds, TRAIN0)
    t1 = read_shard(ds, TRAIN1)
    dup = cell(t0, "key", 0)
    t1 = set_cell(t1, "key", 0, dup).drop_columns(["goal_path_m"])
    write_shard(ds, TRAIN1, t1)
    problems = check(ds)
    assert find(problems, TRAIN1, None, "goal_path_m", "column missing")
    assert find(problems, TRAIN1, dup, "key", "duplicate key")


def test_decoded_size_must_match_the_row(ds):
    import numpy as np

    from socnav_data.io.images import encode_jpeg

    t = read_shard(ds, TEST)
    small = encode_jpeg(np.zeros((10, 12, 3), np.uint8))
    t = set_cell(t, "obs_jpeg_5", 2, small)
    write_shard(ds, TEST, t)
    reseal(ds, TEST)
    problems = check(ds)
    assert [(p.key, p.field) for p in problems] == [(cell(t, "key", 2), "obs_jpeg_5")]
    assert "image is 12x10, row says 224x160" in problems[0].message


def test_split_overlap_names_the_offending_file_and_a_key(ds):
    t = read_shard(ds, VAL)
    t = set_cell(t, "recording_id", 0, "rec_00")  # a train recording, now also in val
    write_shard(ds, VAL, t)
    problems = check(ds)
    found = find(problems, VAL, cell(t, "key", 0), "recording_id", "this file holds it as val")
    assert found and "['train', 'val']" in found[0].message
    assert not find(problems, TRAIN0, _ANY, "recording_id")  # the manifest says rec_00 is train


def test_masks_and_the_origin_must_be_consistent(ds):
    t = read_shard(ds, VAL)
    masks = t.column("history_mask").to_pylist()
    masked_row = next(i for i, m in enumerate(masks) if not m[0])
    hist = t.column("history_xy_m").to_pylist()
    hist[masked_row][0] = [5.0, 5.0]  # a masked slot holding a position
    hist[masked_row + 1][5] = [1.0, 0.0]  # o_t not at the origin of its own frame
    t = t.set_column(t.schema.get_field_index("history_xy_m"), SCHEMA.field("history_xy_m"),
                     pa.array(hist, type=SCHEMA.field("history_xy_m").type))
    t = set_cell(t, "goal_stamp_ns", masked_row + 2, cell(t, "anchor_stamp_ns", masked_row + 2) - 1)
    write_shard(ds, VAL, t)
    reseal(ds, VAL)
    problems = check(ds, images="none")
    got = {(p.key, p.field) for p in problems}
    assert got == {
        (cell(t, "key", masked_row), "history_xy_m"),
        (cell(t, "key", masked_row + 1), "history_xy_m"),
        (cell(t, "key", masked_row + 2), "goal_stamp_ns"),
        (cell(t, "key", masked_row + 2), "goal_arrived"),  # a goal before o_t cannot be "not arrived"
    }, "\n".join(map(str, problems))


def test_manifest_config_and_kind_are_checked(ds):
    manifest = load_manifest(ds)
    manifest["config"]["samples"]["sample_rate_hz"] = 5.0  # edited after the run
    manifest["kind"] = "sample.mystery.v9"
    save_manifest(ds, manifest)
    problems = check(ds, images="none")
    assert_found(problems, MANIFEST_NAME, None, "config_hash", "does not match")
    assert_found(problems, MANIFEST_NAME, None, "kind", "sample.mystery.v9")
    assert len(problems) == 2


def test_more_rules_schema_cannot_state(ds):
    t = read_shard(ds, TRAIN0)
    stamps = t.column("future_stamp_ns").to_pylist()
    stamps[1][2], stamps[1][3] = stamps[1][3], stamps[1][2]  # waypoints out of time order
    t = t.set_column(t.schema.get_field_index("future_stamp_ns"), SCHEMA.field("future_stamp_ns"),
                     pa.array(stamps, type=SCHEMA.field("future_stamp_ns").type))
    t = set_cell(t, "goal_arrived", 2, not cell(t, "goal_arrived", 2))
    t = set_cell(t, "goal_path_m", 3, 0.0)
    tags = cell(t, "tags", 4)
    flipped = [x for x in tags if x != "history_padded"] if "history_padded" in tags else tags + ["history_padded"]
    t = set_cell(t, "tags", 4, flipped)
    write_shard(ds, TRAIN0, t)
    reseal(ds, TRAIN0)
    manifest = load_manifest(ds)
    manifest["files"].append(dict(manifest["files"][0]))  # listed twice
    manifest["files"][1]["split"] = "val"  # a train file listed as val: the loader would serve it as val
    save_manifest(ds, manifest)
    problems = check(ds, images="none")
    got = {(p.shard, p.key, p.field) for p in problems}
    key = lambda i: cell(t, "key", i)  # noqa: E731
    assert (TRAIN0, key(1), "future_stamp_ns") in got
    assert (TRAIN0, key(2), "goal_arrived") in got and (TRAIN0, key(2), "tags") in got  # arrived tag too
    assert (TRAIN0, key(3), "goal_path_m") in got or cell(t, "goal_xy_m", 3) == [0.0, 0.0]
    assert (TRAIN0, key(4), "tags") in got
    assert (MANIFEST_NAME, None, "files") in got and (MANIFEST_NAME, None, "files.split") in got


def test_masked_slot_bytes_are_checked_without_decoding(ds):
    t = read_shard(ds, VAL)
    row = next(i for i, m in enumerate(t.column("history_mask").to_pylist()) if not m[0])
    t = set_cell(t, "obs_jpeg_0", row, cell(t, "obs_jpeg_5", row))
    write_shard(ds, VAL, t)
    reseal(ds, VAL)
    problems = check(ds, images="none")
    assert [(p.key, p.field) for p in problems] == [(cell(t, "key", row), "obs_jpeg_0")]
