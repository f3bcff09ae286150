"""`socnav validate` on cog_traversability folders (schema sample.traversability.v1): a folder written as
the stages write one validates; each bad polygon, label or image size is reported with its file, key
and polygon index, all at once; point-goal folders keep their own checks."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipelines import build_samples
from socnav_data.errors import ShardError
from socnav_data.io.images import encode_jpeg
from socnav_data.io.shards import ShardWriter
from socnav_data.manifest import MANIFEST_NAME, canonical_json, inputs_digest, sha256_file, sha256_text, write_manifest
from socnav_data.schemas import arrow_schema
from socnav_data.sim.classes import BY_NAME, CLASSES
from socnav_data.sim.traversability import auto_label
from socnav_data.synthetic import WalkSpec, make_episode
from socnav_data.validate import Problem, validate

SCHEMA = "sample.traversability.v1"
FAMILY = "cog_traversability"
W, H = 160, 96
SPLIT_OF = {"scene_a": "train", "scene_b": "val"}
LUT = np.array([c.rgb for c in CLASSES], dtype=np.uint8)


def class_map(k: int) -> np.ndarray:
    """A small street frame: the camera's sidewalk, a crosswalk, a far sidewalk, a person (a hole)."""
    s, r, c, b, p = (BY_NAME[n].id for n in ("sidewalk", "road", "crosswalk", "building", "person"))
    m = np.full((H, W), r, dtype=np.uint8)
    m[:30] = b
    m[30:40] = s
    m[70:] = s
    m[40:70, 60 + 4 * k : 90 + 4 * k] = c
    cv2.ellipse(m, (40 + 10 * k, 82), (5, 9), 0, 0, 360, p, -1)
    return m


def make_rows() -> list[dict]:
    """Four auto-labelled frames from two scenes, and one LabelMe-style human row (no IoU)."""
    rows = []
    for k, (scene, frame) in enumerate([("scene_a", 0), ("scene_a", 5), ("scene_b", 0), ("scene_b", 5)]):
        ids = class_map(k)
        lab = auto_label(ids)
        assert lab.reason == "" and len(lab.polygons) == 2
        src = f"{scene}_ep0"
        rows.append({
            "key": f"{src}/{frame:06d}", "family": FAMILY, "dataset": "sim_city", "split": SPLIT_OF[scene],
            "recording_id": scene, "source_id": src, "source_frame_index": frame, "source_stamp_ns": frame * 200_000_000,
            "label_source": "auto_render", "image_width": W, "image_height": H,
            "polygon_label": [p.label for p in lab.polygons],
            "polygon_xy_px": [np.round(p.xy_px, 2).tolist() for p in lab.polygons],
            "mask_iou": round(lab.iou, 5), "image_jpeg": encode_jpeg(LUT[ids]),
        })
    rows.append({**rows[0], "key": "scene_a_ep0/000010", "source_frame_index": 10, "label_source": "labelme",
                 "mask_iou": None, "polygon_label": ["sidewalk", "road"],
                 "polygon_xy_px": [[[0.0, 70.0], [159.0, 70.0], [159.0, 95.0], [0.0, 95.0]],
                                   [[0.0, 41.0], [159.0, 41.0], [159.0, 68.5], [0.0, 68.5]]]})
    return rows


def write_folder(root: Path, rows: list[dict], check_rows: bool = True) -> Path:
    """Rows through the shard writer (per split, in key order) and a manifest as the stages write it."""
    files, by_split, by_dataset = [], {}, {}
    for split in ("train", "val", "test"):
        members = sorted((r for r in rows if r["split"] == split), key=lambda r: r["key"])
        if not members:
            continue
        with ShardWriter(root, FAMILY, split, SCHEMA, rows_per_file=2, row_group_rows=1, validate=check_rows) as w:
            for r in members:
                w.write(r)
        files += [{"path": f.path, "family": f.family, "split": f.split, "samples": f.samples, "sha256": f.sha256,
                   "bytes": f.bytes} for f in w.files]
        by_split[split] = len(members)
    for r in rows:
        by_dataset[r["dataset"]] = by_dataset.get(r["dataset"], 0) + 1
    config = {"polygons": {"epsilon_px": 2.0}, "frame_stride": 5}
    write_manifest(root, {
        "stage": "label_traversability", "kind": SCHEMA, "config": config, "config_hash": sha256_text(canonical_json(config)),
        "inputs": [], "inputs_digest": inputs_digest([]), "files": files, "skipped": [], "splits": dict(SPLIT_OF),
        "counts": {"total": len(rows), "by_family": {FAMILY: len(rows)}, "by_dataset": by_dataset, "by_split": by_split},
    })
    return root


def problems(root: Path) -> list[Problem]:
    return validate(root, progress=False).problems


def find(found: list[Problem], key: str, field: str, text: str) -> list[Problem]:
    return [p for p in found if p.key == key and p.field == field and text in p.message]


@pytest.fixture(scope="module")
def rows() -> list[dict]:
    return make_rows()


def test_a_folder_as_the_stages_write_it_validates(rows, tmp_path):
    root = write_folder(tmp_path / "ds", rows)
    rep = validate(root, progress=False)
    assert rep.ok, [str(p) for p in rep.problems]
    assert rep.samples == 5 and rep.files == 3  # train: 2 + 1 rows (2 a file), val: 2
    assert sorted(p.name for p in (root / FAMILY).iterdir()) == ["train-00000.parquet", "train-00001.parquet",
                                                                  "val-00000.parquet"]
    assert pq.read_schema(root / FAMILY / "train-00000.parquet").equals(arrow_schema(SCHEMA), check_metadata=False)
    assert json.loads((root / MANIFEST_NAME).read_text())["kind"] == SCHEMA


def test_each_bad_polygon_label_and_size_is_named_all_at_once(rows, tmp_path):
    bad = copy.deepcopy(rows)
    k0, k1, k2, k3 = (r["key"] for r in bad[:4])
    bad[0]["polygon_xy_px"][1] = [[10.0, 10.0], [30.0, 30.0], [30.0, 10.0], [10.0, 30.0]]  # a bow-tie
    bad[1]["polygon_xy_px"][0] = [[0.0, 70.0], [400.0, 70.0], [0.0, 95.0]]  # beyond the 160 px width
    bad[2]["polygon_xy_px"][1] = [[10.0, 80.0], [20.0, 85.0]]  # two vertices
    bad[3]["polygon_label"][0] = "grass"
    bad[4]["image_width"] = W + 2  # the JPEG is 160 px wide
    root = write_folder(tmp_path / "ds", bad, check_rows=False)
    found = problems(root)
    train0, val0 = f"{FAMILY}/train-00000.parquet", f"{FAMILY}/val-00000.parquet"
    assert [p.shard for p in find(found, k0, "polygon_xy_px[1]", "not simple: Self-intersection")] == [train0]
    assert find(found, k1, "polygon_xy_px[0]", "outside the 160x96 image")
    assert [p.shard for p in find(found, k2, "polygon_xy_px[1]", "2 distinct vertices")] == [val0]
    assert find(found, k3, "polygon_label[0]", "unknown label 'grass'")
    assert find(found, "scene_a_ep0/000010", "image_jpeg", f"image is {W}x{H}, row says {W + 2}x{H}")
    # The polygon problems say which polygon and its label; nothing else is reported.
    assert "polygon 1 (non_traversable)" in find(found, k0, "polygon_xy_px[1]", "")[0].message
    assert len(found) == 5, [str(p) for p in found]


def test_a_lone_shard_is_checked_as_its_own_schema(rows, tmp_path):
    bad = copy.deepcopy(rows)
    bad[3]["polygon_xy_px"][0] = [[5.0, 5.0], [5.0, 5.0], [9.0, 9.0]]  # 3 vertices, 2 distinct
    root = write_folder(tmp_path / "ds", bad, check_rows=False)
    assert validate(root / FAMILY / "train-00000.parquet", progress=False).ok  # named by its Arrow metadata
    (lone,) = validate(root / FAMILY / "val-00000.parquet", progress=False).problems
    assert lone.key == bad[3]["key"] and lone.field == "polygon_xy_px[0]" and "2 distinct vertices" in lone.message


def test_list_lengths_keys_and_closed_polygons(rows, tmp_path):
    bad = copy.deepcopy(rows)
    bad[0]["polygon_label"] = bad[0]["polygon_label"][:1]  # one label for two polygons
    ring = bad[1]["polygon_xy_px"][0]
    bad[1]["polygon_xy_px"][0] = ring + [ring[0]]  # closed twice
    bad[2]["source_id"] = "scene_b_ep9"  # its key lies under scene_b_ep0
    root = write_folder(tmp_path / "ds", bad, check_rows=False)
    found = problems(root)
    assert find(found, bad[0]["key"], "polygon_label", "1 labels for 2 polygons")
    assert find(found, bad[1]["key"], "polygon_xy_px[0]", "closed twice")
    assert find(found, bad[2]["key"], "key", "does not start with its source_id 'scene_b_ep9/'")
    assert len(found) == 3, [str(p) for p in found]


def test_schema_rules_still_apply(rows, tmp_path):
    bad = copy.deepcopy(rows)
    bad[0]["mask_iou"] = 1.5
    bad[1]["label_source"] = "paint"
    bad[2]["family"] = "cog_cot"
    root = write_folder(tmp_path / "ds", bad, check_rows=False)
    found = problems(root)
    assert find(found, bad[0]["key"], "mask_iou", "above maximum 1")
    assert find(found, bad[1]["key"], "label_source", "not one of")
    assert find(found, bad[2]["key"], "family", "must be 'cog_traversability'")
    with pytest.raises(ShardError, match="mask_iou"):  # the writer refuses what the validator reports
        write_folder(tmp_path / "again", bad)


def test_point_goal_folders_keep_their_checks(tmp_path):
    make_episode(tmp_path / "eps", "ep_rec_00", seed=0, spec=WalkSpec(duration_s=20.0, stop_at_s=6.0, turn_at_s=11.0),
                 recording_id="rec_00")
    out = tmp_path / "samples"
    build_samples.run(build_samples.PRESETS["small"], [tmp_path / "eps"], out, progress=False)
    assert validate(out, progress=False).ok
    manifest = json.loads((out / MANIFEST_NAME).read_text())
    rel = manifest["files"][0]["path"]
    table = pq.read_table(out / rel)
    masks = table.column("history_mask").to_pylist()
    masks[0] = masks[0][:-1] + [False]  # o_t masked: a point-goal rule, not a schema one
    idx = table.schema.get_field_index("history_mask")
    table = table.set_column(idx, table.schema.field(idx), pa.array(masks, type=table.schema.field(idx).type))
    pq.write_table(table, out / rel)
    entry = manifest["files"][0]
    entry["sha256"], entry["bytes"] = sha256_file(out / rel), (out / rel).stat().st_size
    (out / MANIFEST_NAME).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    found = problems(out)
    assert any(p.field == "history_mask" and "o_t" in p.message for p in found), [str(p) for p in found]
