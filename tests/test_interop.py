"""Third-party readers read our sample shards as they are: DuckDB, Polars, pyarrow datasets, Hugging
Face `datasets` and Ray Data.

One small dataset in each point-goal layout (`sample.point_goal.v2`, frame-once, the default; and
`sample.point_goal.v1`, per-sample), with two families (`sim`, `real`) and three splits, and the card
(`README.md`), `_manifest.json` and `stats.json` beside the shards, as build-samples writes them. Each
reader reads the whole folder by glob: the folder names are families, not Hive partitions (`sim/`, not
`family=sim/`), so no column may be made up from them; the rows are the manifest's and the keys ours
(`read_wide` per file). A reader that is not installed skips its tests.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq
import pytest
import yaml
from PIL import UnidentifiedImageError

from pipelines import build_samples
from socnav_data.card import CARD_NAME
from socnav_data.io.shards import column_numpy, read_wide, row_group_sizes, row_jpegs, table_columns
from socnav_data.manifest import MANIFEST_NAME
from socnav_data.schemas import arrow_schema
from socnav_data.splits import SplitSpec
from socnav_data.synthetic import WalkSpec, make_episode

pytestmark = pytest.mark.slow

WALK = WalkSpec(duration_s=20.0, stop_at_s=6.0, turn_at_s=11.0)
LAYOUTS = {"v1": "per_sample", "v2": "frames_once"}
# Seed 36 puts rec0/rec4 (sim) in train, rec2 (sim) in val, rec1 (real) in train, rec3 (real) in test.
SPLITS = SplitSpec(0.5, 0.25, 0.25, seed=36)
REAL = (1, 3)


@pytest.fixture(scope="module")
def roots(tmp_path_factory) -> dict[str, Path]:
    """layout ("v1", "v2") -> a samples dataset folder built from the same five Episodes."""
    base = tmp_path_factory.mktemp("interop")
    for i in range(5):
        ep = make_episode(base / "episodes", f"walk{i}", seed=30 + i, spec=WALK, recording_id=f"rec{i}")
        if i in REAL:  # a second family, so that the folder names matter
            meta = json.loads((ep / "episode.json").read_text())
            (ep / "episode.json").write_text(json.dumps({**meta, "family": "real"}))
    out = {}
    for name, layout in LAYOUTS.items():
        cfg = replace(build_samples.PRESETS["small"], layout=layout, splits=SPLITS)
        out[name] = base / name
        build_samples.run(cfg, [base / "episodes"], out[name], progress=False)
        counts = _manifest(out[name])["counts"]
        assert set(counts["by_family"]) == {"sim", "real"} and set(counts["by_split"]) == {"train", "val", "test"}
        assert (out[name] / CARD_NAME).is_file() and (out[name] / "stats.json").is_file()
    return out


def _manifest(root: Path) -> dict:
    return json.loads((root / MANIFEST_NAME).read_text())


def _files(root: Path, pattern: str = "**/*.parquet") -> list[str]:
    return sorted(str(p) for p in root.glob(pattern))


def _columns(root: Path) -> list[str]:
    """The shards' real columns, in order (the schema of the dataset's kind)."""
    return arrow_schema(_manifest(root)["kind"]).names


@pytest.fixture(scope="module")
def ours(roots) -> dict[str, dict[str, dict]]:
    """layout -> key -> the row as our reader gives it (wide form: obs_jpeg_0..5, None where masked)."""
    return {name: {r["key"]: r for f in _files(root) for r in read_wide(Path(f)).to_pylist()}
            for name, root in roots.items()}


def _by_family_split(root: Path) -> Counter[tuple[str, str]]:
    return Counter({(f["family"], f["split"]): f["samples"] for f in _manifest(root)["files"]})


# -- DuckDB ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("layout", LAYOUTS)
def test_duckdb_reads_the_folder_by_glob(roots, ours, layout):
    duckdb = pytest.importorskip("duckdb", reason="duckdb is not installed")
    root, con = roots[layout], duckdb.connect()
    glob = f"read_parquet('{root}/**/*.parquet', hive_partitioning = false)"
    # DuckDB detects Hive partitions only from `key=value` folder names: the default adds nothing either.
    for source in (glob, f"read_parquet('{root}/**/*.parquet')"):
        assert con.sql(f"SELECT * FROM {source}").columns == _columns(root)
    rows = con.execute(f"SELECT key, history_xy_m[6][1], future_xy_m[5][2], len(tags) FROM {glob}").fetchall()
    assert len(rows) == _manifest(root)["counts"]["total"]
    # Nested fixed-size lists come out as LIST (DOUBLE[][]), indexed from 1.
    assert {k: (x, y, n) for k, x, y, n in rows} == {
        k: (r["history_xy_m"][5][0], r["future_xy_m"][4][1], len(r["tags"])) for k, r in ours[layout].items()}
    groups = con.execute(f"SELECT family, split, count(*) FROM {glob} GROUP BY ALL").fetchall()
    assert Counter({(f, s): n for f, s, n in groups}) == _by_family_split(root)
    if layout == "v2":
        # Each row's `frames` adds the JPEGs no earlier row of its row group uses: their total is the pools'.
        pooled = sum(len(table_columns(g)["frames"]) for f in _files(root) for g in _row_groups(f))
        assert con.execute(f"SELECT sum(len(frames)), min(obs_frame[6]) FROM {glob}").fetchone() == (pooled, 0)
    else:
        # Masked slots are NULL, never empty bytes; slot 0 is masked where history_mask[1] is false.
        nulls, empty, masked = con.execute(
            f"SELECT count(*) FILTER (WHERE obs_jpeg_0 IS NULL), count(*) FILTER (WHERE octet_length(obs_jpeg_0) = 0), "
            f"count(*) FILTER (WHERE NOT history_mask[1]) FROM {glob}").fetchone()
        assert nulls == masked > 0 and empty == 0


def _row_groups(path: str) -> list[pa.Table]:
    pf = pq.ParquetFile(path)
    return [pf.read_row_group(g) for g in range(pf.num_row_groups)]


# -- Polars ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("layout", LAYOUTS)
def test_polars_scans_the_folder_by_glob(roots, ours, layout):
    pl = pytest.importorskip("polars", reason="polars is not installed")
    root, counts = roots[layout], _manifest(roots[layout])["counts"]
    lf = pl.scan_parquet(f"{root}/**/*.parquet")
    df = lf.collect()
    assert df.columns == _columns(root) and df.height == counts["total"]
    assert set(df["key"]) == set(ours[layout])
    assert lf.filter(pl.col("family") == "sim").select(pl.len()).collect().item() == counts["by_family"]["sim"]
    # Fixed-size lists are Arrays with their shape (nested ones too), not variable lists.
    assert df.schema["history_xy_m"] == pl.Array(pl.Float64, (6, 2))
    assert df.schema["future_xy_m"] == pl.Array(pl.Float64, (5, 2))
    assert df.schema["history_mask"] == pl.Array(pl.Boolean, 6)
    xy = df.select("key", pl.col("history_xy_m").arr.get(4).arr.get(0).alias("x")).rows()
    assert dict(xy) == {k: r["history_xy_m"][4][0] for k, r in ours[layout].items()}
    if layout == "v2":
        assert df.schema["obs_frame"] == pl.Array(pl.Int32, 6) and df.schema["frames"] == pl.List(pl.Binary)
    else:
        masked = df.select(pl.col("history_mask").arr.get(0).not_().sum()).item()
        assert df["obs_jpeg_0"].null_count() == masked > 0 and df["obs_jpeg_5"].null_count() == 0


# -- pyarrow datasets ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("partitioning", [{"partitioning": None}, {}], ids=["partitioning=None", "default"])
def test_pyarrow_dataset_reads_the_shard_files(roots, ours, layout, partitioning):
    root = roots[layout]
    ds = pads.dataset(_files(root), format="parquet", **partitioning)
    table = ds.to_table()
    assert table.column_names == _columns(root) and table.num_rows == _manifest(root)["counts"]["total"]
    assert set(table.column("key").to_pylist()) == set(ours[layout])
    sim = ds.to_table(columns=["key"], filter=pads.field("family") == "sim")
    assert sim.num_rows == _manifest(root)["counts"]["by_family"]["sim"]


def test_pyarrow_dataset_of_the_folder_itself_needs_the_file_list(roots):
    """`pads.dataset(root)` takes every file but `.`/`_`-prefixed ones, so the card (README.md, which the
    Hub wants by that name) and stats.json stop it: pass the shard files (as the card shows)."""
    with pytest.raises(pa.ArrowInvalid, match=CARD_NAME):
        pads.dataset(roots["v2"], format="parquet", partitioning=None)


# -- Hugging Face datasets ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def hf(tmp_path_factory):
    """The `datasets` module, offline (nothing tries the network), its caches in a temporary folder."""
    home = tmp_path_factory.mktemp("hf")
    with pytest.MonkeyPatch.context() as mp:
        for var in ("HF_DATASETS_OFFLINE", "HF_HUB_OFFLINE"):
            mp.setenv(var, "1")
        mp.setenv("HF_HOME", str(home))
        datasets = pytest.importorskip("datasets", reason="Hugging Face datasets is not installed")
        import huggingface_hub.constants
        # Read at import: set them too in case `datasets` was imported before this fixture.
        mp.setattr(datasets.config, "HF_DATASETS_OFFLINE", True)
        mp.setattr(datasets.config, "HF_HUB_OFFLINE", True, raising=False)
        mp.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
        datasets.disable_progress_bars()
        yield datasets, str(home / "cache")


def _hf_train(hf, root: Path):
    datasets, cache = hf
    return datasets.load_dataset("parquet", data_files={"train": f"{root}/**/train-*.parquet"}, cache_dir=cache)["train"]


@pytest.mark.parametrize("layout", LAYOUTS)
def test_hf_datasets_loads_the_train_split(hf, roots, ours, layout):
    datasets, _ = hf
    root = roots[layout]
    train = _hf_train(hf, root)
    assert train.column_names == _columns(root) and train.num_rows == _manifest(root)["counts"]["by_split"]["train"]
    # The split's files in sorted order, each file's rows in order (the v2 frame recipe below relies on it).
    assert train["key"] == [k for k, r in ours[layout].items() if r["split"] == "train"]
    f = train.features
    assert f["history_xy_m"] == datasets.List(datasets.List(datasets.Value("float64"), length=2), length=6)
    assert f["history_mask"] == datasets.List(datasets.Value("bool"), length=6)
    assert f["tags"] == datasets.List(datasets.Value("string"))
    assert f["map_xy_m"] == datasets.List(datasets.Value("float64"), length=2)
    if layout == "v2":
        assert f["obs_frame"] == datasets.List(datasets.Value("int32"), length=6)
        assert f["frames"] == datasets.List(datasets.Value("binary"))
    else:
        assert all(f[f"obs_jpeg_{k}"] == datasets.Value("binary") for k in range(6))


def test_hf_image_decodes_v1_slots_and_a_masked_slot_is_none(hf, roots):
    datasets, _ = hf
    train = _hf_train(hf, roots["v1"])
    images = train.cast_column("obs_jpeg_5", datasets.Image()).cast_column("obs_jpeg_0", datasets.Image())
    masked = [r for r, m in enumerate(train["history_mask"]) if not m[0]]
    assert masked  # the episodes' first samples pad their history
    row = images[masked[0]]
    assert row["obs_jpeg_0"] is None  # a null slot; b"" would raise (below)
    assert row["obs_jpeg_5"].size == (row["image_width"], row["image_height"])
    assert np.asarray(row["obs_jpeg_5"]).shape == (row["image_height"], row["image_width"], 3)
    empty = datasets.Dataset.from_dict({"img": [b""]}).cast_column("img", datasets.Image())
    with pytest.raises(UnidentifiedImageError):
        empty[0]


def _hf_v2_o_t(split, files: list[str]) -> list[bytes]:
    """o_t (slot 5) of every row of a v2 split loaded by `datasets`, from its `frames` and `obs_frame`.

    `obs_frame` indexes the row group's frame pool: the `frames` lists of that row group's rows
    concatenated, in first-use order, so the rows from the row group's first row to row r hold every
    frame row r uses. `datasets` keeps the files' order and each file's row order but not the row-group
    boundaries: those come from each file's Parquet footer (`files` in the order the split was loaded).
    """
    starts: list[int] = []  # per row: the split's row number of its row group's first row
    for f in files:
        for n in row_group_sizes(Path(f)):
            starts += [len(starts)] * n
    frames, index = split["frames"], split["obs_frame"]
    out = []
    for r, start in enumerate(starts):
        pool = [jpeg for row in frames[start : r + 1] for jpeg in row]
        out.append(pool[index[r][5]])
    return out


def test_hf_v2_rows_get_their_frames_from_the_row_group_pool(hf, roots):
    files = _files(roots["v2"], "**/train-*.parquet")
    train = _hf_train(hf, roots["v2"])
    expected = [row_jpegs(cols, r)[5] for f in files for cols in map(table_columns, _row_groups(f))
                for r in range(len(cols["key"]))]
    assert _hf_v2_o_t(train, files) == expected


def _front_matter(root: Path) -> dict:
    text = (root / CARD_NAME).read_text(encoding="utf-8")
    assert text.startswith("---\n")
    return yaml.safe_load(text.split("---\n", 2)[1])


@pytest.mark.parametrize("layout", LAYOUTS)
def test_hf_loads_the_folder_through_the_cards_configs(hf, roots, layout):
    datasets, cache = hf
    root = roots[layout]
    samples = {f["path"]: f["samples"] for f in _manifest(root)["files"]}
    configs = _front_matter(root)["configs"]
    assert [c["config_name"] for c in configs] == ["default", "real", "sim"]
    assert sorted(datasets.get_dataset_config_names(str(root))) == ["default", "real", "sim"]
    # No config named: the default one (every family), each split its manifest count.
    loaded = datasets.load_dataset(str(root), cache_dir=cache)
    assert {s: d.num_rows for s, d in loaded.items()} == _manifest(root)["counts"]["by_split"]
    for config in configs:
        loaded = datasets.load_dataset(str(root), config["config_name"], cache_dir=cache)
        for entry in config["data_files"]:
            paths = [str(p.relative_to(root)) for p in root.glob(entry["path"])]
            assert paths, entry  # each glob names files that are there
            split = loaded[entry["split"]]
            assert split.num_rows == sum(samples[p] for p in paths)
            assert set(split["split"]) == {entry["split"]}
        assert set(loaded) == {e["split"] for e in config["data_files"]}


# -- Ray Data ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ray_data():
    ray = pytest.importorskip("ray", reason="ray is not installed (the `ray` extra)")
    pytest.importorskip("ray.data", reason="ray is installed without Ray Data")
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, configure_logging=False)
    ray.data.DataContext.get_current().enable_progress_bars = False
    yield ray.data
    ray.shutdown()


@pytest.mark.parametrize("layout", LAYOUTS)
def test_ray_data_reads_the_folder(ray_data, roots, ours, layout):
    root = roots[layout]
    for kwargs in ({"file_extensions": ["parquet"], "partitioning": None}, {}):
        ds = ray_data.read_parquet(str(root), **kwargs)
        assert ds.schema().names == _columns(root)
        assert sorted(r["key"] for r in ds.select_columns(["key"]).take_all()) == sorted(ours[layout])


def _numeric(layout: str) -> list[str]:
    return ["history_xy_m", "future_xy_m", "history_mask", "map_xy_m"] + (["obs_frame"] if layout == "v2" else [])


@pytest.mark.parametrize("layout", LAYOUTS)
def test_ray_iter_torch_batches_gives_the_fixed_size_lists_as_tensors(ray_data, roots, ours, layout):
    """Ray's default collation stacks one-level fixed-size lists (history_mask, obs_frame) but gives
    nested ones (history_xy_m [6, 2]) and nullable ones (map_xy_m) as object arrays, which torch refuses
    (Ray 2.60). Collating the Arrow batch with our `column_numpy` gives every one as a dense tensor
    (map_xy_m NaN where null). Writing them as `arrow.fixed_shape_tensor` instead would please Ray but
    `datasets` 5.2 cannot read that type and DuckDB/Polars flatten it, so the shards keep fixed-size lists.
    """
    import torch
    from ray.data.collate_fn import ArrowBatchCollateFn

    class Dense(ArrowBatchCollateFn):
        def __call__(self, batch: pa.Table) -> dict[str, torch.Tensor]:
            return {c: torch.tensor(column_numpy(batch.column(c))) for c in batch.column_names}

    cols = _numeric(layout)
    ds = ray_data.read_parquet(str(roots[layout]), file_extensions=["parquet"], partitioning=None).select_columns(cols)
    batches = list(ds.iter_torch_batches(batch_size=8, collate_fn=Dense()))
    shapes = {"history_xy_m": (6, 2), "future_xy_m": (5, 2), "history_mask": (6,), "map_xy_m": (2,), "obs_frame": (6,)}
    for b in batches:
        assert set(b) == set(cols) and all(tuple(b[c].shape[1:]) == shapes[c] for c in cols)
    assert sum(len(b["history_mask"]) for b in batches) == len(ours[layout])

    def rows(arrays: dict[str, np.ndarray]) -> Counter[bytes]:
        return Counter(b"".join(arrays[c][i].tobytes() for c in cols) for i in range(len(arrays[cols[0]])))

    got = sum((rows({c: b[c].numpy() for c in cols}) for b in batches), Counter())
    table = pads.dataset(_files(roots[layout]), format="parquet").to_table(columns=cols)
    want = rows({c: column_numpy(table.column(c)) for c in cols})
    assert got == want

    default = ds.select_columns(["history_mask"] + (["obs_frame"] if layout == "v2" else []))
    first = next(iter(default.iter_torch_batches(batch_size=8)))
    assert first["history_mask"].shape == (8, 6) and first["history_mask"].dtype == torch.bool
