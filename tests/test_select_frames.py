"""select_frames: each filter rejects what it should (blurred, uniform, sky/ground, near wall, near-duplicate,
spacing, per-recording cap), and the stage writes an annotation task LabelMe, COCO and CVAT open."""

from __future__ import annotations

import io
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from pipelines import select_frames
from socnav_data.cog.selection import (
    REASONS,
    Candidate,
    SelectSpec,
    TaskError,
    categories,
    frame_stats,
    read_frames_index,
    select,
)
from socnav_data.episode import Camera, EpisodeMeta, PoseTrack, ScaleRecord, write_episode
from socnav_data.errors import NoSamplesError
from socnav_data.geometry import NS_PER_S
from socnav_data.io.images import encode_jpeg
from socnav_data.io.jpeg import decode_rgb
from socnav_data.io.shards import iter_row_groups, row_jpegs, table_columns
from socnav_data.sim.traversability import KNOWN_LABELS
from socnav_data.validate_tree import validate_dataset

W, H = 96, 64
T0 = 1_700_000_000 * NS_PER_S


def scene(seed: int, w: int = W, h: int = H) -> np.ndarray:
    """A textured RGB frame: coloured blocks of several sizes plus fine noise (sharp, no uniform rows)."""
    rng = np.random.default_rng(seed)
    img = np.kron(rng.integers(0, 256, (h // 8, w // 8, 3)), np.ones((8, 8, 1))).astype(np.float64)
    img += rng.normal(0, 12, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def blurred(rgb: np.ndarray, sigma: float = 3.0) -> np.ndarray:
    return np.clip(gaussian_filter(rgb.astype(np.float64), (sigma, sigma, 0)), 0, 255).astype(np.uint8)


def with_sky(rgb: np.ndarray, share: float) -> np.ndarray:
    out = rgb.copy()
    out[: int(share * rgb.shape[0])] = (150, 190, 235)
    return out


def with_ground(rgb: np.ndarray, share: float) -> np.ndarray:
    out = rgb.copy()
    out[rgb.shape[0] - int(share * rgb.shape[0]):] = (110, 105, 100)
    return out


def npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


def write_frames_episode(root: Path, ep_id: str, recording_id: str, frames: list[np.ndarray], *, step_s: float = 1.0,
                         depth: list[np.ndarray | None] | None = None, dataset: str = "synthetic") -> Path:
    """An Episode whose frames are exactly `frames`, `step_s` apart, optional depth/ sidecars."""
    n = len(frames)
    stamps = T0 + np.round(np.arange(n) * step_s * NS_PER_S).astype(np.int64)
    poses = PoseTrack(stamp_ns=np.array([stamps[0], stamps[-1] + 1], dtype=np.int64), x_m=np.array([0.0, 1.0]),
                      y_m=np.zeros(2), yaw_rad=np.zeros(2))
    h, w = frames[0].shape[:2]
    meta = EpisodeMeta(id=ep_id, family="sim", dataset=dataset, recording_id=recording_id, camera=Camera(w, h),
                       scale=ScaleRecord(method="synthetic"), source={"generator": "tests"})

    def items():
        for i, rgb in enumerate(frames):
            jpeg = encode_jpeg(rgb, quality=92)
            d = None if depth is None else depth[i]
            yield (int(stamps[i]), jpeg, {"depth": (".npy", npy(d))}) if d is not None else (int(stamps[i]), jpeg)

    return write_episode(Path(root) / ep_id, meta, poses, items())


SPEC = SelectSpec()


def candidate(fid: str, rgb: np.ndarray, *, t_s: float, rec: str = "rec", ep: str = "ep",
              depth: np.ndarray | None = None) -> Candidate:
    return Candidate(fid, ep, rec, "synthetic", int(fid.rsplit("_", 1)[1]), "frame", T0 + int(t_s * NS_PER_S), W, H,
                     ("episode", "", 0), frame_stats(rgb, SPEC, depth))


# ------------------------------------------------------------------------------------------- filters


def test_each_quality_filter_rejects_its_frame():
    spec = SelectSpec(max_per_recording=100, min_gap_s=0.0)
    sharp = [candidate(f"ep_{i:06d}", scene(i), t_s=i) for i in range(6)]
    bad = {
        "textureless": np.full((H, W, 3), 128, np.uint8),
        "uniform_top": with_sky(scene(51), 0.75),
        "uniform_bottom": with_ground(scene(52), 0.75),
        "blurred": blurred(scene(50)),
    }
    odd = [candidate(f"ep_{10 + k:06d}", rgb, t_s=10 + k) for k, rgb in enumerate(bad.values())]
    near = candidate("ep_000020", scene(53), t_s=20, depth=np.full((H, W), 0.6))
    far = candidate("ep_000021", scene(54), t_s=21, depth=np.full((H, W), 8.0))
    kept, rejected = select([*sharp, *odd, near, far], spec)
    assert {c.frame_id for c in kept} == {c.frame_id for c in sharp} | {"ep_000021"}
    assert {rejected[c.frame_id] for c in odd} == set(bad) and [rejected[c.frame_id] for c in odd] == list(bad)
    assert rejected["ep_000020"] == "near_wall"
    assert set(rejected.values()) <= set(REASONS)


def test_sky_and_ground_below_the_limit_are_kept():
    spec = SelectSpec(max_per_recording=100, min_gap_s=0.0)
    st = frame_stats(with_ground(with_sky(scene(1), 0.3), 0.3), spec)
    assert 0.25 <= st.sky_share <= 0.4 and 0.25 <= st.ground_share <= 0.4
    kept, _ = select([candidate("ep_000000", with_ground(with_sky(scene(1), 0.3), 0.3), t_s=0),
                      candidate("ep_000001", scene(2), t_s=1)], spec)
    assert len(kept) == 2


def test_blur_is_relative_to_the_recordings_median():
    """A frame as blurred as every other frame of its recording is kept: the scene sets the level."""
    spec = SelectSpec(max_per_recording=100, min_gap_s=0.0)
    soft = [candidate(f"ep_{i:06d}", blurred(scene(i), 2.0), t_s=i) for i in range(5)]
    kept, rejected = select(soft, spec)
    assert len(kept) == 5 and not rejected


def test_near_duplicate_and_spacing():
    spec = SelectSpec(max_per_recording=100, min_gap_s=2.0)
    a = scene(7)
    cands = [candidate("ep_000000", a, t_s=0), candidate("ep_000001", scene(8), t_s=1),  # too soon after 0
             candidate("ep_000002", a, t_s=3),  # the camera stood still: same picture as the last kept one
             candidate("ep_000003", scene(9), t_s=6)]
    kept, rejected = select(cands, spec)
    assert [c.frame_id for c in kept] == ["ep_000000", "ep_000003"]
    assert rejected == {"ep_000001": "too_close", "ep_000002": "near_duplicate"}


def test_per_recording_cap_spreads_over_time_and_is_seeded():
    spec = SelectSpec(max_per_recording=4, min_gap_s=0.0, duplicate_mad=0.0)
    cands = [candidate(f"ep_{i:06d}", scene(i), t_s=i, rec="r1") for i in range(40)]
    cands += [candidate(f"other_{i:06d}", scene(100 + i), t_s=i, rec="r2", ep="other") for i in range(3)]
    kept, rejected = select(cands, spec)
    r1 = sorted(c.index for c in kept if c.recording_id == "r1")
    assert len(r1) == 4 and sum(c.recording_id == "r2" for c in kept) == 3
    assert [i // 10 for i in r1] == [0, 1, 2, 3]  # one in each quarter of the recording's time
    assert sum(v == "recording_cap" for v in rejected.values()) == 36
    again, _ = select(list(reversed(cands)), spec)
    assert [c.frame_id for c in again] == [c.frame_id for c in kept]  # input order does not matter
    other, _ = select(cands, replace(spec, seed=1))
    assert [c.frame_id for c in other] != [c.frame_id for c in kept]


# ------------------------------------------------------------------------------------------- the stage


@pytest.fixture(scope="module")
def task_inputs(tmp_path_factory) -> Path:
    """Two recordings: r_a (two Episodes with a blurred, a uniform and a duplicated frame) and r_b."""
    root = tmp_path_factory.mktemp("select_inputs")
    a = [scene(i) for i in range(8)]
    a[2] = blurred(a[2])
    a[4] = np.full((H, W, 3), 90, np.uint8)
    a[6] = a[5].copy()
    write_frames_episode(root, "walk_a0", "r_a", a, step_s=1.5)
    write_frames_episode(root, "walk_a1", "r_a", [scene(20 + i) for i in range(6)], step_s=1.5,
                         depth=[np.full((H, W), 0.5)] + [np.full((H, W), 5.0)] * 5)
    write_frames_episode(root, "walk_b0", "r_b", [scene(40 + i) for i in range(6)], step_s=1.5, dataset="other_set")
    return root


def test_stage_writes_a_task_the_tools_open(task_inputs, tmp_path):
    cfg = replace(select_frames.PRESETS["default"], select=SelectSpec(min_gap_s=1.0, max_per_recording=50))
    res = select_frames.run(cfg, [task_inputs], tmp_path / "task", progress=False)
    out = tmp_path / "task"
    st = res.manifest["stats"]
    assert st["rejected"] == {"textureless": 1, "blurred": 1, "near_wall": 1, "near_duplicate": 1}
    assert st["candidates"] == 20 and st["selected"] == res.counts["total"] == 16
    assert res.counts["by_dataset"] == {"other_set": 6, "synthetic": 10}
    frames = read_frames_index(out)
    assert "walk_a0_000002" not in frames and "walk_a1_000000" not in frames
    f = frames["walk_a0_000003"]
    assert f == {"episode_id": "walk_a0", "recording_id": "r_a", "dataset": "synthetic", "index": 3, "index_kind": "frame",
                 "stamp_ns": T0 + int(4.5 * NS_PER_S), "width": W, "height": H}
    # images: the stored bytes, unchanged
    source = task_inputs / "walk_a0" / "frames" / "000003.jpg"
    assert (out / "images" / "walk_a0_000003.jpg").read_bytes() == source.read_bytes()
    lm = json.loads((out / "labelme" / "walk_a0_000003.json").read_text())
    assert lm == {"version": "5.5.0", "flags": {}, "shapes": [], "imagePath": "../images/walk_a0_000003.jpg",
                  "imageData": None, "imageHeight": H, "imageWidth": W}
    coco = json.loads((out / "coco.json").read_text())
    assert [i["file_name"] for i in coco["images"]] == [f"{fid}.jpg" for fid in sorted(frames)]
    assert [i["id"] for i in coco["images"]] == list(range(1, 17)) and coco["annotations"] == []
    assert [c["name"] for c in coco["categories"]] == list(KNOWN_LABELS) == [c["name"] for c in categories()]
    assert {c["supercategory"] for c in coco["categories"] if c["name"] in ("sidewalk", "crosswalk")} == {"traversable"}
    assert {c["supercategory"] for c in coco["categories"] if c["name"] in ("road", "lawn", "bike_lane")} == {"non_traversable"}
    assert (out / "labels.txt").read_text().splitlines() == list(KNOWN_LABELS)
    kind, report = validate_dataset(out)
    assert kind == "annotation_task.v1" and report.ok, report.problems
    # a rerun is skipped; overwrite gives the same bytes
    assert select_frames.run(cfg, [task_inputs], out, progress=False).skipped
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    select_frames.run(cfg, [task_inputs], out, overwrite=True, progress=False)
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_stage_cap_and_nothing_kept(task_inputs, tmp_path):
    cfg = replace(select_frames.PRESETS["default"], select=SelectSpec(min_gap_s=1.0, max_per_recording=2))
    res = select_frames.run(cfg, [task_inputs], tmp_path / "capped", progress=False)
    assert res.manifest["stats"]["recordings"] == {"r_a": {"candidates": 14, "selected": 2},
                                                   "r_b": {"candidates": 6, "selected": 2}}
    assert res.manifest["stats"]["rejected"]["recording_cap"] == (14 - 4 - 2) + (6 - 2)
    strict = replace(cfg, select=SelectSpec(min_sharpness=1e12))
    with pytest.raises(NoSamplesError, match="textureless=20"):
        select_frames.run(strict, [task_inputs], tmp_path / "none", progress=False)


def test_samples_dataset_frames_are_the_o_t_jpegs(episodes_dir, tmp_path):
    from pipelines import build_samples

    samples = tmp_path / "samples"
    build_samples.run(build_samples.PRESETS["small"], [episodes_dir], samples, progress=False)
    cfg = replace(select_frames.PRESETS["default"], select=SelectSpec(max_per_recording=3, min_gap_s=2.0))
    res = select_frames.run(cfg, [samples], tmp_path / "task", progress=False)
    frames = read_frames_index(tmp_path / "task")
    assert res.counts["total"] == len(frames) > 0 and all(f["index_kind"] == "sample_anchor" for f in frames.values())
    want = {}
    for shard in sorted(samples.rglob("*.parquet")):
        for table in iter_row_groups(shard):
            cols = table_columns(table)
            for r, key in enumerate(cols["key"]):
                ep, idx = key.split("/")
                want[f"{ep}_{idx}"] = (row_jpegs(cols, r)[-1], int(cols["history_stamp_ns"][r][-1]), ep)
    for fid, f in frames.items():
        data, stamp, ep = want[fid]
        assert (tmp_path / "task" / "images" / f"{fid}.jpg").read_bytes() == data
        assert f["stamp_ns"] == stamp and f["episode_id"] == ep
        assert decode_rgb(data).shape[:2] == (f["height"], f["width"])


def test_frames_index_errors_name_the_fields(tmp_path):
    with pytest.raises(TaskError, match="missing"):
        read_frames_index(tmp_path)
    (tmp_path / "frames.json").write_text(json.dumps({"version": 1, "frames": {"a_000001": {"episode_id": "a", "index": -1}}}))
    with pytest.raises(TaskError, match=r"a_000001.recording_id.*a_000001.index"):
        read_frames_index(tmp_path)


def test_annotations_in_the_task_are_never_rebuilt_over(task_inputs, tmp_path):
    from socnav_data.errors import UnsafeOutputError

    cfg = replace(select_frames.PRESETS["default"], select=SelectSpec(min_gap_s=1.0, max_per_recording=3))
    out = tmp_path / "task"
    select_frames.run(cfg, [task_inputs], out, progress=False)
    manifest = json.loads((out / "_manifest.json").read_text())
    assert [f.get("editable", False) for f in manifest["files"] if f["path"] == "labelme"] == [True]
    drawn = next((out / "labelme").glob("*.json"))
    rec = json.loads(drawn.read_text())
    rec["shapes"] = [{"label": "sidewalk", "points": [[0, 64], [96, 64], [48, 30]], "shape_type": "polygon"}]
    drawn.write_text(json.dumps(rec))
    res = select_frames.run(cfg, [task_inputs], out, progress=False)
    assert res.skipped and "labelme/ holds annotations" in res.summary
    for other in (dict(overwrite=False), dict(overwrite=True)):
        with pytest.raises(UnsafeOutputError, match="holds annotations"):
            select_frames.run(replace(cfg, select=SelectSpec(max_per_recording=5)), [task_inputs], out, progress=False, **other)
    with pytest.raises(UnsafeOutputError, match="holds annotations"):
        select_frames.run(cfg, [task_inputs / "walk_b0"], out, overwrite=True, progress=False)  # other inputs
    assert json.loads(drawn.read_text())["shapes"]  # still there
