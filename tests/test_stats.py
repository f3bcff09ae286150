"""Dataset statistics (`socnav_data.stats`, stage `dataset_stats`): values against numpy, masks, merging,
determinism, tags and categories, images, errors."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipelines import build_samples, dataset_stats
from socnav_data.categories import CATEGORIES
from socnav_data.errors import ConfigError, ShardError, SocnavError
from socnav_data.io.jpeg import decode_rgb
from socnav_data.io.shards import iter_row_groups, row_jpegs, table_columns
from socnav_data.manifest import MANIFEST_NAME, read_manifest
from socnav_data.stats import (
    ALPHA,
    FEATURES,
    QUANTILES,
    STATS_NAME,
    ZERO_EPS,
    Sketch,
    compute_stats,
    merge_stats,
    normaliser,
    read_stats,
    write_stats,
)
from socnav_data.synthetic import make_episode

from .conftest import SHORT_WALK

# Small files and row groups: several shards per family and several row groups per shard.
CFG = replace(build_samples.PRESETS["small"], rows_per_file=12, row_group_rows=5)
FAMILIES = {"walk_s0": "sim", "walk_v0": "video", "walk_r0": "real", "walk_s1": "sim"}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """A samples folder with all three families (synthetic Episodes relabelled), ~80 rows in ~8 shards."""
    root = tmp_path_factory.mktemp("stats")
    for seed, (eid, family) in enumerate(FAMILIES.items(), start=1):
        ep = make_episode(root / "episodes", eid, seed=seed, spec=SHORT_WALK, recording_id=f"rec_{eid}")
        meta = json.loads((ep / "episode.json").read_text())
        meta["family"] = family
        (ep / "episode.json").write_text(json.dumps(meta))
    build_samples.run(CFG, [root / "episodes"], root / "samples", progress=False)
    return root / "samples"


@pytest.fixture(scope="module")
def stats(dataset) -> dict:
    return compute_stats(dataset)


def _rows(folder: Path) -> dict[str, dict[str, np.ndarray]]:
    """Every row's columns, per family, read plainly (the reference the stats are checked against)."""
    cols: dict[str, list[dict]] = {}
    for f in read_manifest(folder)["files"]:
        for table in iter_row_groups(folder / f["path"]):
            c = table_columns(table)
            for r in range(table.num_rows):
                row = {k: v[r] for k, v in c.items() if k != "frames"}  # frames: the row group's pool
                row["o_t"] = row_jpegs(c, r)[5]
                cols.setdefault(row["family"], []).append(row)
    return cols


def _wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _expected(rows: list[dict]) -> dict[str, np.ndarray]:
    """Feature values by a per-row loop (independent of the vectorised code under test)."""
    out: dict[str, list] = {name: [] for name in FEATURES}
    for r in rows:
        hm, fm = r["history_mask"].astype(bool), r["future_mask"].astype(bool)
        out["history_xy_m"] += [r["history_xy_m"][k] for k in range(6) if hm[k]]
        out["future_xy_m"] += [r["future_xy_m"][k] for k in range(5) if fm[k]]
        valid_h = [k for k in range(6) if hm[k]]
        out["history_step_m"] += [np.hypot(*(r["history_xy_m"][b] - r["history_xy_m"][a]))
                                  for a, b in zip(valid_h, valid_h[1:], strict=False)]
        prev_xy, prev_yaw, prev_t = np.zeros(2), 0.0, int(r["anchor_stamp_ns"])
        for k in range(5):
            if not fm[k]:
                continue
            xy, yaw, t = r["future_xy_m"][k], float(r["future_yaw_rad"][k]), int(r["future_stamp_ns"][k])
            step, dyaw, dt = float(np.hypot(*(xy - prev_xy))), _wrap(yaw - prev_yaw), (t - prev_t) / 1e9
            out["future_step_m"].append(step)
            out["future_yaw_change_rad"].append(dyaw)
            if dt > 0:
                out["speed_mps"].append(step / dt)
                out["yaw_rate_radps"].append(dyaw / dt)
            prev_xy, prev_yaw, prev_t = xy, yaw, t
        g = r["goal_xy_m"]
        out["goal_xy_m"].append(g)
        out["goal_distance_m"].append(float(np.hypot(g[0], g[1])))
        out["goal_path_m"].append(float(r["goal_path_m"]))
        if np.hypot(g[0], g[1]) >= ZERO_EPS:
            out["goal_bearing_rad"].append(float(np.arctan2(g[1], g[0])))
    return {k: np.asarray(v, dtype=np.float64).reshape(len(v), -1) for k, v in out.items()}


def _check_block(block: dict, values: np.ndarray, vector: bool) -> None:
    assert block["count"] == len(values)

    def arr(x):
        return np.atleast_1d(np.asarray(x, dtype=np.float64))

    np.testing.assert_allclose(arr(block["mean"]), values.mean(axis=0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(arr(block["std"]), values.std(axis=0), rtol=1e-10, atol=1e-12)
    assert np.array_equal(arr(block["min"]), values.min(axis=0)) and np.array_equal(arr(block["max"]), values.max(axis=0))
    for p in QUANTILES:
        got = arr(block["quantiles"][f"{p:g}"])
        true = np.quantile(values, p, axis=0, method="lower")
        assert np.all(np.abs(got - true) <= ALPHA * np.abs(true) * (1 + 1e-9) + ZERO_EPS), (p, got, true)
        assert isinstance(block["quantiles"][f"{p:g}"], list) == vector


def test_values_match_numpy_per_family_and_overall(dataset, stats):
    rows = _rows(dataset)
    assert set(stats["rows"]["by_family"]) == set(stats["features"]["speed_mps"]["by_family"]) == {"sim", "video", "real"}
    assert stats["rows"]["all"] == sum(len(v) for v in rows.values()) == read_manifest(dataset)["counts"]["total"]
    everything = _expected([r for fam in sorted(rows) for r in rows[fam]])
    for name, spec in FEATURES.items():
        vector = spec.components is not None
        assert stats["features"][name]["components"] == (["x", "y"] if vector else None)
        _check_block(stats["features"][name]["all"], everything[name], vector)
        for fam, fam_rows in rows.items():
            _check_block(stats["features"][name]["by_family"][fam], _expected(fam_rows)[name], vector)
    assert stats["method"]["quantiles"]["alpha"] == ALPHA and stats["method"]["quantiles"]["sketch"] == "ddsketch"


def test_masked_entries_are_excluded(dataset, tmp_path):
    """Masked slots filled with huge values (and more slots masked) leave no trace in the stats."""
    copy = tmp_path / "masked"
    shutil.copytree(dataset, copy)
    path = copy / read_manifest(copy)["files"][0]["path"]
    table = pq.read_table(path)
    hm = np.array(table.column("history_mask").to_pylist())
    fm = np.array(table.column("future_mask").to_pylist())
    fm[::2, 3:] = False  # mask more: the last two waypoints of every other row
    assert (~hm).any() and (~fm).any()
    hxy = np.array(table.column("history_xy_m").to_pylist())
    fxy = np.array(table.column("future_xy_m").to_pylist())
    hxy[~hm], fxy[~fm] = 1e6, -1e6
    fyaw = np.array(table.column("future_yaw_rad").to_pylist())
    fyaw[~fm] = 3.0
    for name, value in [("history_mask", hm), ("future_mask", fm), ("history_xy_m", hxy), ("future_xy_m", fxy),
                        ("future_yaw_rad", fyaw)]:
        i = table.schema.get_field_index(name)
        table = table.set_column(i, table.schema.field(i), pa.array(value.tolist(), table.schema.field(i).type))
    pq.write_table(table, path, row_group_size=5)
    got = compute_stats(copy)
    expected = _expected([r for fam in sorted(_rows(copy).values(), key=len) for r in fam])
    for name, spec in FEATURES.items():
        _check_block(got["features"][name]["all"], expected[name], spec.components is not None)
    for name in ("history_xy_m", "future_xy_m", "future_step_m", "speed_mps", "future_yaw_change_rad"):
        block = got["features"][name]["all"]
        assert np.all(np.abs(block["max"]) < 100) and np.all(np.abs(block["min"]) < 100)
    before = compute_stats(dataset)["features"]["future_xy_m"]["all"]["count"]
    assert got["features"]["future_xy_m"]["all"]["count"] == before - int(fm.size - fm.sum()) + int(
        (~np.array(pq.read_table(dataset / path.relative_to(copy)).column("future_mask").to_pylist())).sum())


def _close(a, b) -> None:
    """Moments of a merge against the whole: equal to float rounding."""
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _close(a[k], b[k])
    elif isinstance(a, list) and a and isinstance(a[0], (int, float)) or isinstance(a, float):
        x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12 * max(1.0, float(np.max(np.abs(y)))))
    else:
        assert a == b


def _assert_same(merged: dict, whole: dict) -> None:
    assert merged["files"] == whole["files"]
    for fam, rec in whole["state"]["by_family"].items():  # sketch buckets identical
        for name, feat in rec["features"].items():
            assert merged["state"]["by_family"][fam]["features"][name]["sketch"] == feat["sketch"]
    for name in FEATURES:  # quantiles from identical sketches and exact min/max: identical
        groups = [(whole["features"][name]["all"], merged["features"][name]["all"])]
        groups += [(w, merged["features"][name]["by_family"][f]) for f, w in whole["features"][name]["by_family"].items()]
        for want, got in groups:
            assert got["quantiles"] == want["quantiles"] and got["count"] == want["count"]
            assert got["min"] == want["min"] and got["max"] == want["max"]
    _close({k: v for k, v in merged.items() if k != "state"}, {k: v for k, v in whole.items() if k != "state"})
    for what in ("images", "tags", "categories", "rows"):
        assert merged[what] == whole[what]


def test_merge_of_subsets_equals_whole(dataset, stats):
    files = [f["path"] for f in read_manifest(dataset)["files"]]
    assert len(files) >= 6
    halves = [compute_stats(dataset, files=files[0::2]), compute_stats(dataset, files=files[1::2])]
    singles = [compute_stats(dataset, files=[f]) for f in files]
    _assert_same(merge_stats(json.loads(json.dumps(halves))), stats)  # from the files' contents alone
    _assert_same(merge_stats(singles[::-1]), stats)
    _assert_same(merge_stats([merge_stats(singles[:3]), merge_stats(singles[3:])]), stats)
    with pytest.raises(SocnavError, match="more than one part"):
        merge_stats([halves[0], halves[0]])
    with pytest.raises(SocnavError, match="different methods"):
        merge_stats([halves[0], compute_stats(dataset, files=files[1::2], seed=7)])


def test_same_dataset_gives_identical_bytes_and_rerun_is_skipped(dataset, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(dataset, copy)
    built = (copy / STATS_NAME).read_bytes()  # build-samples wrote it
    (copy / STATS_NAME).unlink()
    first = dataset_stats.run(copy, progress=False)
    assert (copy / STATS_NAME).read_bytes() == built
    assert not first.skipped and "rows=" in first.summary and first.counts["rows"] == read_manifest(copy)["counts"]["total"]
    data = (copy / STATS_NAME).read_bytes()
    json.loads(data, parse_constant=lambda c: pytest.fail(f"{c} in stats.json"))  # strict JSON: no NaN/Infinity
    again = dataset_stats.run(copy, progress=False)
    assert again.skipped and "up to date" in again.summary
    redo = dataset_stats.run(copy, overwrite=True, progress=False)
    assert not redo.skipped and (copy / STATS_NAME).read_bytes() == data
    write_stats(copy, compute_stats(copy))
    assert (copy / STATS_NAME).read_bytes() == data
    assert read_stats(copy) == json.loads(data)
    other = dataset_stats.run(copy, seed=3, progress=False)  # other settings: recomputed
    assert not other.skipped


def test_tag_and_category_counts_and_shares(dataset, stats):
    rows = _rows(dataset)
    manifest = read_manifest(dataset)
    assert stats["tags"]["all"]["counts"] == manifest["counts"]["by_tag"]
    for what in ("tags", "categories"):
        block = stats[what]
        for group in [block["all"], *block["by_family"].values()]:
            assert sum(group["shares"].values()) == pytest.approx(sum(group["counts"].values()) / group["rows"])
            assert all(group["shares"][k] == group["counts"][k] / group["rows"] for k in group["counts"])
        for name, n in block["all"]["counts"].items():
            assert n == sum(fam["counts"].get(name, 0) for fam in block["by_family"].values())
        assert {fam: g["rows"] for fam, g in block["by_family"].items()} == {f: len(r) for f, r in rows.items()}
    cats = stats["categories"]["all"]
    assert list(cats["counts"]) == sorted(CATEGORIES)  # every category listed, zero or not
    assert cats["counts"]["turn"] == manifest["counts"]["by_tag"].get("turn", 0)
    assert sum(cats["counts"].values()) >= cats["rows"]  # every sample is in one category at least


def test_image_stats_in_unit_range_deterministic_and_seeded(dataset, stats):
    img = stats["images"]
    assert img["slot"] == "o_t" and img["channels"] == ["r", "g", "b"]
    for group in [img["all"], *img["by_family"].values()]:
        assert all(0.0 <= v <= 1.0 for v in group["mean"] + group["std"])
    assert sum(img["all"]["sizes"].values()) == stats["rows"]["all"]
    # Against numpy on the picked frames (all rows here: fewer than 256).
    rows = [r for fam in _rows(dataset).values() for r in fam]
    picked = {d["key"] for fam in stats["state"]["by_family"].values() for d in fam["images"]}
    assert picked == {str(r["key"]) for r in rows} and img["all"]["frames"] == len(rows)
    pixels = np.concatenate([decode_rgb(r["o_t"]).reshape(-1, 3) for r in rows]).astype(np.int64)
    np.testing.assert_allclose(img["all"]["mean"], pixels.sum(axis=0) / len(pixels) / 255, rtol=1e-14)
    np.testing.assert_allclose(img["all"]["std"], (pixels / 255.0).std(axis=0), rtol=1e-9)
    # A subsample: the same seed picks the same rows, another seed others; merge still exact.
    a, b = compute_stats(dataset, image_samples=5), compute_stats(dataset, image_samples=5)
    c = compute_stats(dataset, image_samples=5, seed=1)
    assert a == b and a["images"]["all"]["frames"] == 5
    assert all(g["frames"] == 5 for g in a["images"]["by_family"].values())
    assert a["images"]["all"]["mean"] != c["images"]["all"]["mean"]
    files = [f["path"] for f in read_manifest(dataset)["files"]]
    parts = [compute_stats(dataset, files=files[:3], image_samples=5), compute_stats(dataset, files=files[3:], image_samples=5)]
    assert merge_stats(parts)["images"] == a["images"]
    assert compute_stats(dataset, image_samples=0)["images"]["all"]["mean"] is None


def test_normaliser(stats):
    mean, std = normaliser(stats, "future_xy_m")
    assert mean.shape == std.shape == (2,) and np.all(std > 0)
    np.testing.assert_array_equal(mean, stats["features"]["future_xy_m"]["all"]["mean"])
    mean, std = normaliser(stats, "speed_mps", family="video")
    assert mean.shape == () and float(mean) == stats["features"]["speed_mps"]["by_family"]["video"]["mean"]
    mean, std = normaliser(stats, "image_rgb")
    assert mean.shape == (3,)
    with pytest.raises(ConfigError, match="has no stats"):
        normaliser(stats, "nope")
    with pytest.raises(ConfigError, match="no 'cog_cot' samples"):
        normaliser(stats, "speed_mps", family="cog_cot")


def test_sketch_bound_and_exact_merge():
    rng = np.random.default_rng(0)
    v = np.concatenate([rng.lognormal(0, 3, 5000), -rng.lognormal(-2, 1, 3000), np.zeros(200), rng.normal(0, 1e-10, 50)])
    rng.shuffle(v)
    whole, a, b = Sketch(), Sketch(), Sketch()
    whole.add(v)
    a.add(v[:3000])
    b.add(v[3000:])
    a.merge(b)
    assert a.to_state() == whole.to_state() and Sketch.from_state(whole.to_state()).to_state() == whole.to_state()
    ps = [0.0, 0.001, 0.01, 0.2, 0.3, 0.37, 0.5, 0.9, 0.99, 1.0]
    got = np.array(whole.quantiles(ps, float(v.min()), float(v.max())))
    true = np.quantile(v, ps, method="lower")
    assert np.all(np.abs(got - true) <= ALPHA * np.abs(true) * (1 + 1e-9) + ZERO_EPS)
    assert got[0] == v.min() and got[-1] == v.max()


def test_file_subset_errors(dataset):
    with pytest.raises(ConfigError, match="not listed in the manifest: nope.parquet"):
        compute_stats(dataset, files=["nope.parquet"])
    empty = compute_stats(dataset, files=[])
    assert empty["rows"]["all"] == 0 and empty["features"]["goal_path_m"]["all"]["mean"] is None


def test_shard_without_needed_columns_is_refused(dataset, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(dataset, copy)
    rels = [f["path"] for f in read_manifest(copy)["files"]][:2]
    for rel in rels:
        pq.write_table(pq.read_table(copy / rel).drop_columns(["goal_path_m", "future_mask"]), copy / rel)
    with pytest.raises(ShardError, match=rf"{rels[0]}: future_mask, goal_path_m; {rels[1]}: future_mask, goal_path_m"):
        compute_stats(copy)


def test_missing_and_corrupt_stats_are_typed_errors(dataset, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(dataset, copy)
    (copy / STATS_NAME).unlink(missing_ok=True)
    with pytest.raises(SocnavError, match=rf"{STATS_NAME}: stats missing \(run `socnav stats {copy}`\)"):
        read_stats(copy)
    (copy / STATS_NAME).write_text('{"kind": "stats.point')
    with pytest.raises(SocnavError, match=rf"{STATS_NAME}: invalid JSON .*socnav stats"):
        read_stats(copy)
    (copy / STATS_NAME).write_text('{"kind": "manifest.v1"}')
    with pytest.raises(SocnavError, match="'manifest.v1' is not stats.point_goal.v1"):
        read_stats(copy)


def test_wrong_kind_folder_is_refused(dataset, tmp_path, episodes_dir):
    with pytest.raises(SocnavError, match="no _manifest.json: not a dataset folder .*build-samples"):
        dataset_stats.run(episodes_dir, progress=False)
    other = tmp_path / "other"
    other.mkdir()
    manifest = json.loads((dataset / MANIFEST_NAME).read_text())
    manifest["kind"] = "sample.traversability.v1"
    (other / MANIFEST_NAME).write_text(json.dumps(manifest))
    with pytest.raises(SocnavError, match=r"\[kind\]: written by stage build_samples \(kind sample.traversability.v1\)"):
        dataset_stats.run(other, progress=False)
    assert not (other / STATS_NAME).exists()
