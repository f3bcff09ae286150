"""CogDataset (socnav_data.training.cog_dataset): cog_vqa, cog_traversability and cog_cot shards as dicts
of text and decoded images; seeded, worker-sharded, deterministic.

Datasets are built at test time: VQA through pipelines.import_vqa, traversability and CoT rows written
through their schemas with ShardWriter (the data/demo traversability output is read too where it exists).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from pipelines import import_vqa
from socnav_data.errors import ConfigError
from socnav_data.io.images import decode_jpeg, encode_jpeg
from socnav_data.io.shards import ShardWriter
from socnav_data.manifest import canonical_json, sha256_text, write_manifest
from socnav_data.schemas import load_schema
from socnav_data.training.cog_dataset import CogDataset, NotACogDatasetError, collate_cog

DEMO_TRAVERSABILITY = Path(__file__).resolve().parents[1] / "data" / "demo" / "sim" / "traversability"


def _noise(h: int, w: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def vqa_root(tmp_path_factory) -> Path:
    """40 rows (20 images of two sizes, two questions each; one multi-turn), splits 60/20/20, row groups of 3."""
    base = tmp_path_factory.mktemp("vqa")
    images = base / "images"
    images.mkdir()
    lines = []
    for i in range(20):
        h, w = (12, 16) if i % 2 else (10, 10)
        (images / f"{i}.jpg").write_bytes(encode_jpeg(_noise(h, w, i)))
        lines.append(json.dumps({"id": f"{i}a", "image": f"{i}.jpg", "question": f"What is {i}?", "answer": f"Number {i}."}))
        lines.append(json.dumps({"id": f"{i}b", "image": f"{i}.jpg", "conversations": [
            {"from": "human", "value": "<image>\nAnd again?"}, {"from": "gpt", "value": "Yes."},
            {"from": "human", "value": "Sure?"}, {"from": "gpt", "value": "Sure."}]}))
    (base / "qa.jsonl").write_text("\n".join(lines) + "\n")
    cfg = replace(import_vqa.PRESETS["default"], rows_per_file=7, row_group_rows=3,
                  splits=replace(import_vqa.PRESETS["default"].splits, train=0.6, val=0.2, test=0.2))
    out = base / "out"
    import_vqa.run(cfg, base / "qa.jsonl", images, out, progress=False)
    return out


def _write_dataset(root: Path, kind: str, family: str, rows: list[dict], rows_per_file: int = 4) -> Path:
    """Rows of `kind` (all split train) -> `{family}/train-*.parquet` and a manifest, as a stage would."""
    with ShardWriter(root, family, "train", kind, rows_per_file, 2) as writer:
        for r in rows:
            writer.write(r)
    files = [{"path": f.path, "family": f.family, "split": f.split, "samples": f.samples, "sha256": f.sha256,
              "bytes": f.bytes} for f in writer.files]
    config = {"test": kind}
    write_manifest(root, {"stage": f"test_{family}", "kind": kind, "config": config,
                          "config_hash": sha256_text(canonical_json(config)), "inputs": [],
                          "inputs_digest": sha256_text("[]"), "files": files,
                          "counts": {"total": len(rows), "by_family": {family: len(rows)}, "by_split": {"train": len(rows)}},
                          "skipped": []})
    return root


@pytest.fixture(scope="module")
def trav_root(tmp_path_factory) -> Path:
    rows = []
    for i in range(10):
        rows.append({
            "key": f"ep_{i // 5}/{i:06d}", "family": "cog_traversability", "dataset": "sim_scene", "split": "train",
            "recording_id": f"scene_{i // 5}", "source_id": f"ep_{i // 5}", "source_frame_index": i,
            "source_stamp_ns": i * 10**9, "label_source": "auto_render", "image_width": 16, "image_height": 12,
            "polygon_label": ["sidewalk", "person"][: 1 + i % 2],
            "polygon_xy_px": [[[0.0, 11.0], [15.0, 11.0], [8.0, 4.0]], [[6.0, 10.0], [9.0, 10.0], [7.5, 7.0]]][: 1 + i % 2],
            "mask_iou": 0.9, "image_jpeg": encode_jpeg(_noise(12, 16, 100 + i)),
        })
    return _write_dataset(tmp_path_factory.mktemp("trav"), "sample.traversability.v1", "cog_traversability", rows)


@pytest.fixture(scope="module")
def cot_root(tmp_path_factory) -> Path:
    try:
        load_schema("sample.cot.v1")
    except ConfigError:
        pytest.skip("schemas/sample.cot.v1.json not written yet")
    h = hashlib.sha256(b"x").hexdigest()
    rows = [{
        "key": f"walk/{i:06d}", "family": "cog_cot", "dataset": "scand", "split": "train", "episode_id": "walk",
        "recording_id": "bag", "anchor_stamp_ns": i, "model": "qwen", "prompt_version": h, "prompt_sha256": h,
        "images_sha256": h, "scene_xy": [[0.0, float(k)] for k in range(6)], "cot": f"The path is clear ({i}).",
        "decision": "Go Straight", "implied_action": "Go Straight", "agrees": True, "image_width": 10,
        "image_height": 8, "image_jpeg": encode_jpeg(_noise(8, 10, 200 + i)),
    } for i in range(5)]
    return _write_dataset(tmp_path_factory.mktemp("cot"), "sample.cot.v1", "cog_cot", rows)


def _keys(ds) -> list[str]:
    return [item["key"] for item in ds]


def _split_keys(root: Path, split: str) -> list[str]:
    return sorted(_keys(CogDataset(root, split, shuffle=False, decode=False)))


def test_vqa_items_have_turns_and_decoded_images(vqa_root):
    items = {it["key"]: it for it in CogDataset(vqa_root, "train", shuffle=False)}
    raw = {it["key"]: it for it in CogDataset(vqa_root, "train", shuffle=False, decode=False)}
    assert items and items.keys() == raw.keys()
    some = next(k for k in items if k.endswith("b"))
    it = items[some]
    assert it["family"] == "cog_vqa" and it["split"] == "train" and it["dataset"] == "qa"
    assert it["turns"] == [{"role": "user", "text": "And again?"}, {"role": "assistant", "text": "Yes."},
                           {"role": "user", "text": "Sure?"}, {"role": "assistant", "text": "Sure."}]
    assert "turn_roles" not in it and "image_jpeg" not in it and "_binary" not in it
    img = it["image"]
    assert img.dtype == torch.uint8 and img.shape == (3, it["image_height"], it["image_width"])
    assert np.array_equal(img.permute(1, 2, 0).numpy(), decode_jpeg(raw[some]["image_jpeg"]))
    assert isinstance(raw[some]["image_jpeg"], bytes) and "image" not in raw[some]
    assert hashlib.sha256(raw[some]["image_jpeg"]).hexdigest() == it["image_sha256"]


def test_splits_partition_the_rows(vqa_root):
    keys = [_split_keys(vqa_root, s) for s in ("train", "val", "test")]
    assert sum(map(len, keys)) == 40 and len(set().union(*keys)) == 40
    assert all(keys)


def test_traversability_items_have_polygons_as_lists(trav_root):
    items = list(CogDataset(trav_root, "train", shuffle=False))
    assert [it["key"] for it in items] == [f"ep_{i // 5}/{i:06d}" for i in range(10)]
    it = items[1]
    assert it["family"] == "cog_traversability" and it["polygon_label"] == ["sidewalk", "person"]
    assert it["polygon_xy_px"][1] == [[6.0, 10.0], [9.0, 10.0], [7.5, 7.0]]
    assert it["image"].shape == (3, 12, 16) and it["mask_iou"] == 0.9


@pytest.mark.skipif(not (DEMO_TRAVERSABILITY / "_manifest.json").is_file(), reason="no data/demo traversability output")
def test_reads_the_demo_traversability_output():
    ds = CogDataset(DEMO_TRAVERSABILITY, "train", seed=1)
    item = next(iter(ds))
    assert item["family"] == "cog_traversability" and item["image"].shape == (3, item["image_height"], item["image_width"])
    assert len(item["polygon_label"]) == len(item["polygon_xy_px"])


def test_cot_items(cot_root):
    items = list(CogDataset(cot_root, "train", shuffle=False))
    assert [it["cot"] for it in items][:2] == ["The path is clear (0).", "The path is clear (1)."]
    assert items[0]["decision"] == "Go Straight" and items[0]["agrees"] is True
    assert items[0]["scene_xy"][5] == [0.0, 5.0] and items[0]["image"].shape == (3, 8, 10)


def test_shuffle_is_seeded_and_changes_with_the_epoch(vqa_root, trav_root):
    roots = [vqa_root, trav_root]
    a = _keys(CogDataset(roots, "train", seed=3, buffer_size=8))
    b = _keys(CogDataset(roots, "train", seed=3, buffer_size=8))
    c = _keys(CogDataset(roots, "train", seed=4, buffer_size=8))
    plain = _keys(CogDataset(roots, "train", shuffle=False))
    assert a == b and a != c and a != plain and sorted(a) == sorted(plain)
    ds = CogDataset(roots, "train", seed=3, buffer_size=8)
    ds.set_epoch(1)
    assert _keys(ds) != a and sorted(_keys(ds)) == sorted(a)
    families = {it["family"] for it in CogDataset(roots, "train", seed=3)}
    assert families == {"cog_vqa", "cog_traversability"}
    assert len(CogDataset(roots, "train")) == len(plain) == len(_split_keys(vqa_root, "train")) + 10


def test_dataloader_workers_cover_every_row_once(vqa_root, trav_root):
    roots = [vqa_root, trav_root]
    want = sorted(_keys(CogDataset(roots, "train", shuffle=False)))
    ds = CogDataset(roots, "train", seed=0, buffer_size=4)
    loader = DataLoader(ds, batch_size=4, num_workers=2, collate_fn=collate_cog)
    first = [k for batch in loader for k in batch["key"]]
    assert sorted(first) == want
    again = [k for batch in DataLoader(ds, batch_size=4, num_workers=2, collate_fn=collate_cog) for k in batch["key"]]
    assert again == first  # same seed, epoch and workers: the same order
    ranks = [_keys(CogDataset(roots, "train", seed=0, rank=r, world_size=2)) for r in range(2)]
    assert sorted(ranks[0] + ranks[1]) == want and not set(ranks[0]) & set(ranks[1])


def test_collate_stacks_equal_images_and_lists_the_rest(vqa_root, trav_root):
    trav = list(CogDataset(trav_root, "train", shuffle=False))[:3]
    batch = collate_cog(trav)
    assert batch["image"].shape == (3, 3, 12, 16) and batch["key"] == [t["key"] for t in trav]
    assert batch["polygon_label"] == [t["polygon_label"] for t in trav]
    vqa = list(CogDataset(vqa_root, "train", shuffle=False))
    sizes = {tuple(v["image"].shape) for v in vqa}
    assert len(sizes) == 2
    mixed = collate_cog(vqa[:6] + trav[:1])
    assert isinstance(mixed["image"], list) and len(mixed["image"]) == 7
    assert mixed["turns"][-1] is None and mixed["polygon_label"][:6] == [None] * 6
    assert isinstance(mixed["turns"][0], list) and mixed["turns"][0][0]["role"] == "user"


def test_selection_and_folder_errors(vqa_root, trav_root, tmp_path):
    assert _keys(CogDataset([vqa_root, trav_root], "train", families="cog_traversability")) != []
    assert {it["family"] for it in CogDataset([vqa_root, trav_root], "train", families=["cog_vqa"])} == {"cog_vqa"}
    assert list(CogDataset(trav_root, "test")) == []  # a known split this dataset lacks
    assert list(CogDataset(trav_root, "train", families=["cog_cot"])) == []  # a cog family it lacks
    with pytest.raises(ConfigError, match="unknown split 'holdout'.*unknown families"):
        CogDataset(vqa_root, "holdout", families=["cog_vqq"])
    with pytest.raises(NotACogDatasetError, match="no _manifest.json"):
        CogDataset(tmp_path, "train")
    other = tmp_path / "points"
    other.mkdir()
    config = {}
    write_manifest(other, {"stage": "build_samples", "kind": "sample.point_goal.v2", "config": config,
                           "config_hash": sha256_text(canonical_json(config)), "inputs": [],
                           "inputs_digest": sha256_text("[]"), "files": [], "counts": {"total": 0}, "skipped": []})
    with pytest.raises(NotACogDatasetError, match="sample.point_goal.v2"):
        CogDataset(other, "train")
