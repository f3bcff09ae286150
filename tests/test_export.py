"""The export stage: LeRobot v3.0 and ViNT layouts, from Episodes and from samples datasets.

LeRobot files are checked against LeRobot's published v3.0 format (what `LeRobotDataset` reads:
meta/info.json keys and features, data/ columns and types, contiguous episode index ranges, stats shapes,
tasks.parquet with its pandas index), and loaded with LeRobot's own class where the `lerobot` package
imports (it does not install beside our torch pin; the test then skips). ViNT trajectories are read
back the way visualnav-transformer's loader reads them (pickle, `{i}.jpg` through PIL and cv2) and their
poses compared with the source Episodes'.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import re
import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from PIL import Image

from pipelines import build_samples, export
from socnav_data.episode import Camera, EpisodeMeta, PoseTrack, ScaleRecord, read_episode, write_episode
from socnav_data.errors import ConfigError, NoSamplesError, NotASamplesDatasetError, SocnavError
from socnav_data.exports import folder_digest
from socnav_data.exports.lerobot import CODEBASE_VERSION, split_ranges
from socnav_data.exports.vint import traj_data_bytes
from socnav_data.geometry import NS_PER_S, align_2d, wrap_angle
from socnav_data.io.jpeg import decode_rgb
from socnav_data.io.shards import read_wide
from socnav_data.manifest import read_manifest, tree_digest
from socnav_data.splits import SplitSpec
from socnav_data.synthetic import WalkSpec, make_episode

INFO_KEYS = {"codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks", "chunks_size",
             "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits", "data_path", "video_path", "features"}
DEFAULT_FEATURES = {"timestamp": "float32", "frame_index": "int64", "episode_index": "int64", "index": "int64",
                    "task_index": "int64"}
EPISODE_COLUMNS = {"episode_index", "tasks", "length", "data/chunk_index", "data/file_index", "dataset_from_index",
                   "dataset_to_index", "meta/episodes/chunk_index", "meta/episodes/file_index"}
STAT_KEYS = {"min", "max", "mean", "std", "count"}


@pytest.fixture(scope="module")
def samples_dir(tmp_path_factory, episodes_dir) -> Path:
    out = tmp_path_factory.mktemp("samples") / "samples"
    build_samples.run(build_samples.PRESETS["small"], [episodes_dir], out, progress=False)
    return out


@pytest.fixture(scope="module")
def exports(tmp_path_factory, episodes_dir, samples_dir) -> dict[tuple[str, str], Path]:
    """Every (format, input kind) exported once."""
    root = tmp_path_factory.mktemp("exports")
    out = {}
    for fmt in ("lerobot", "vint"):
        for kind, src in (("episodes", episodes_dir), ("samples", samples_dir)):
            out[fmt, kind] = root / f"{fmt}_{kind}"
            export.run(fmt, src, out[fmt, kind], progress=False)
    return out


def _episodes(episodes_dir: Path) -> dict[str, object]:
    return {p.name: read_episode(p) for p in sorted(episodes_dir.iterdir()) if (p / "episode.json").is_file()}


def _sample_rows(samples_dir: Path) -> list[dict]:
    """Every sample row in the wide form (obs_jpeg_0..5), whatever the dataset's layout."""
    return [r for p in sorted(samples_dir.glob("*/*.parquet")) for r in read_wide(p).to_pylist()]


# -- LeRobot: the published v3.0 format ----------------------------------------------------------------

def check_lerobot_layout(root: Path) -> tuple[dict, list[dict], dict[str, list]]:
    """Everything LeRobotDataset v3.0 relies on; returns (info, episodes rows, data columns)."""
    info = json.loads((root / "meta/info.json").read_text())
    assert set(info) == INFO_KEYS
    assert info["codebase_version"] == CODEBASE_VERSION == "v3.0"
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] is None and isinstance(info["fps"], int) and info["fps"] >= 1
    assert info["total_tasks"] == 1
    feats = info["features"]
    for name, ft in feats.items():
        assert set(ft) == {"dtype", "shape", "names"}, name
        assert all(isinstance(d, int) and d > 0 for d in ft["shape"]), name
        assert "/" not in name
    for name, dtype in DEFAULT_FEATURES.items():
        assert feats[name] == {"dtype": dtype, "shape": [1], "names": None}
    images = [k for k, ft in feats.items() if ft["dtype"] == "image"]
    assert images == ["observation.images.front"]
    for k in images:
        assert feats[k]["names"] == ["height", "width", "channels"] and feats[k]["shape"][2] == 3

    # data/: one column per feature, in the Arrow types `datasets` casts the features to
    paths = sorted(root.glob("data/*/*.parquet"))
    assert paths and all(re.fullmatch(r"data/chunk-\d{3}/file-\d{3}\.parquet", p.relative_to(root).as_posix()) for p in paths)
    cols: dict[str, list] = {k: [] for k in feats}
    file_of_row: list[tuple[int, int]] = []
    for p in paths:
        table = pq.read_table(p)
        assert table.column_names == list(feats)
        for k, ft in feats.items():
            typ = table.schema.field(k).type
            if ft["dtype"] == "image":
                assert str(typ) == "struct<bytes: binary, path: string>"
            elif ft["shape"] == [1]:
                assert str(typ) == {"float32": "float", "int64": "int64", "bool": "bool"}[ft["dtype"]]
            else:
                assert typ.list_size == ft["shape"][0] and str(typ.value_type) == {"float32": "float"}[ft["dtype"]]
            cols[k] += table.column(k).to_pylist()
        chunk, file = (int(x) for x in re.findall(r"\d{3}", p.relative_to(root).as_posix()))
        file_of_row += [(chunk, file)] * table.num_rows
    n = info["total_frames"]
    assert cols["index"] == list(range(n))
    assert cols["task_index"] == [0] * n

    # meta/episodes: contiguous index ranges that point at the data file holding them
    ep_paths = sorted(root.glob("meta/episodes/*/*.parquet"))
    episodes = [r for p in ep_paths for r in pq.read_table(p).to_pylist()]
    assert EPISODE_COLUMNS <= set(episodes[0])
    assert [e["episode_index"] for e in episodes] == list(range(info["total_episodes"]))
    assert episodes[0]["dataset_from_index"] == 0 and episodes[-1]["dataset_to_index"] == n
    for a, b in zip(episodes, episodes[1:], strict=False):
        assert b["dataset_from_index"] == a["dataset_to_index"]
    ep_index = np.array(cols["episode_index"])
    for e in episodes:
        lo, hi = e["dataset_from_index"], e["dataset_to_index"]
        assert e["length"] == hi - lo > 0 and e["tasks"] == ["navigate to the point goal"]
        assert np.all(ep_index[lo:hi] == e["episode_index"])
        assert cols["frame_index"][lo:hi] == list(range(hi - lo))
        ts = np.array(cols["timestamp"][lo:hi])
        assert ts[0] == 0 and np.all(np.diff(ts) > 0)
        assert set(file_of_row[lo:hi]) == {(e["data/chunk_index"], e["data/file_index"])}  # an episode in one file
        for k in feats:
            assert STAT_KEYS <= {s for s in ("min", "max", "mean", "std", "count") if f"stats/{k}/{s}" in e}
    # splits: "start:end" episode ranges covering all episodes
    ranges = sorted(tuple(int(x) for x in v.split(":")) for v in info["splits"].values())
    assert ranges[0][0] == 0 and ranges[-1][1] == info["total_episodes"]

    # stats.json: every feature, LeRobot's shapes ([3, 1, 1] per image channel, in [0, 1]; count [1])
    stats = json.loads((root / "meta/stats.json").read_text())
    assert set(stats) == set(feats)
    for k, ft in feats.items():
        assert STAT_KEYS <= set(stats[k]) and {"q01", "q50", "q99"} <= set(stats[k])
        shape = (3, 1, 1) if ft["dtype"] == "image" else tuple(ft["shape"])
        for s in ("min", "max", "mean", "std", "q50"):
            assert np.asarray(stats[k][s]).shape == shape, (k, s)
        assert np.asarray(stats[k]["count"]).shape == (1,)
        if ft["dtype"] == "image":
            assert 0 <= np.min(stats[k]["min"]) and np.max(stats[k]["max"]) <= 1
    assert stats["index"]["count"] == [n]

    # tasks.parquet: the task string as pandas' index (LeRobot reads it with pd.read_parquet)
    tasks = pq.read_table(root / "meta/tasks.parquet")
    pandas_meta = json.loads(tasks.schema.metadata[b"pandas"])
    assert pandas_meta["index_columns"] == ["__index_level_0__"]
    assert tasks.column("__index_level_0__").to_pylist() == ["navigate to the point goal"]
    assert tasks.column("task_index").to_pylist() == [0]

    # images decode to the feature's shape
    h, w, _ = feats["observation.images.front"]["shape"]
    for img in cols["observation.images.front"][:: max(1, n // 20)]:
        assert decode_rgb(img["bytes"]).shape == (h, w, 3)
        assert np.asarray(Image.open(io.BytesIO(img["bytes"]))).shape == (h, w, 3)
    return info, episodes, cols


def test_lerobot_from_episodes_holds_every_frame_with_its_pose(exports, episodes_dir):
    root = exports["lerobot", "episodes"]
    info, episodes, cols = check_lerobot_layout(root)
    eps = _episodes(episodes_dir)
    assert info["fps"] == 5 and info["total_episodes"] == 3 and info["robot_type"] == "socnav_sim"
    assert info["features"]["observation.state"]["names"] == ["x_m", "y_m", "yaw_rad"]
    assert info["total_frames"] == sum(len(ep.frame_stamp_ns) for ep in eps.values())
    for e in episodes:
        ep = eps[e["source_episode_id"]]
        lo, hi = e["dataset_from_index"], e["dataset_to_index"]
        x, y, yaw, ok = ep.poses.interpolate(ep.frame_stamp_ns, ep.meta.max_gap_s)
        assert ok.all()
        state = np.array(cols["observation.state"][lo:hi])
        np.testing.assert_allclose(state, np.column_stack([x, y, yaw]).astype(np.float32), rtol=0, atol=0)
        ts = (ep.frame_stamp_ns - ep.frame_stamp_ns[0]) / NS_PER_S  # true source times, not nominal ones
        np.testing.assert_allclose(cols["timestamp"][lo:hi], ts.astype(np.float32), rtol=0, atol=0)
        for k in (0, 37, hi - lo - 1):
            assert cols["observation.images.front"][lo + k]["bytes"] == ep.frame_bytes(k)
        # action: the next frame's pose in this frame's robot frame; done (and zeros) on the last
        act = np.array(cols["action"][lo:hi])
        c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
        dx, dy = np.diff(x), np.diff(y)
        want = np.column_stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(np.diff(yaw))])
        np.testing.assert_allclose(act[:-1], want, atol=1e-6)
        assert act[-1].tolist() == [0, 0, 0] and cols["next.done"][lo:hi] == [False] * (hi - lo - 1) + [True]
        assert e["source_split"] in ("train", "val", "test") and e["source_recording_id"] == ep.meta.recording_id


def test_lerobot_stats_are_those_of_the_frames(exports):
    root = exports["lerobot", "episodes"]
    stats = json.loads((root / "meta/stats.json").read_text())
    table = pq.read_table(sorted(root.glob("data/*/*.parquet"))[0])
    state = np.array(table.column("observation.state").to_pylist(), dtype=np.float64)
    np.testing.assert_allclose(stats["observation.state"]["mean"], state.mean(0), atol=1e-9)
    np.testing.assert_allclose(stats["observation.state"]["std"], state.std(0), atol=1e-9)  # pooled over episodes
    np.testing.assert_allclose(stats["observation.state"]["min"], state.min(0))
    assert stats["next.done"]["max"] == [True] and stats["next.done"]["count"] == [len(state)]
    img = stats["observation.images.front"]
    assert img["count"] == [300]  # episodes of 100 frames: every image sampled (LeRobot samples >= 100)
    pixels = np.stack([decode_rgb(d["bytes"]) for d in table.column("observation.images.front").to_pylist()])
    np.testing.assert_allclose(np.ravel(img["mean"]), pixels.reshape(-1, 3).mean(0) / 255, atol=1e-9)
    medians = [np.quantile(pixels[k:k + 100].reshape(-1, 3), 0.5, axis=0) / 255 for k in (0, 100, 200)]
    np.testing.assert_allclose(np.ravel(img["q50"]), np.mean(medians, axis=0), atol=1e-12)  # as LeRobot aggregates


def test_lerobot_from_samples_one_frame_per_sample(exports, samples_dir):
    root = exports["lerobot", "samples"]
    info, episodes, cols = check_lerobot_layout(root)
    feats = info["features"]
    assert feats["observation.state"]["shape"] == [18] and feats["action"]["shape"] == [10]
    assert feats["observation.state"]["names"][:2] == ["x_m_t-5", "y_m_t-5"] and feats["action"]["names"][-1] == "y_m_t+5"
    assert info["fps"] == 1 and info["total_frames"] == read_manifest(samples_dir)["counts"]["total"]
    rows = _sample_rows(samples_dir)
    by_ep: dict[str, list] = {}
    for r in sorted(rows, key=lambda r: (r["episode_id"], r["anchor_stamp_ns"])):
        by_ep.setdefault(r["episode_id"], []).append(r)
    for e in episodes:
        want = by_ep[e["source_episode_id"]]
        lo, hi = e["dataset_from_index"], e["dataset_to_index"]
        assert hi - lo == len(want)
        state = np.array(cols["observation.state"][lo:hi])
        xy = np.array([r["history_xy_m"] for r in want]).reshape(len(want), 12)
        np.testing.assert_array_equal(state, np.hstack([xy, [r["history_yaw_rad"] for r in want]]).astype(np.float32))
        np.testing.assert_array_equal(np.array(cols["action"][lo:hi]),
                                      np.array([r["future_xy_m"] for r in want]).reshape(-1, 10).astype(np.float32))
        np.testing.assert_array_equal(cols["future_mask"][lo:hi], np.array([r["future_mask"] for r in want], float))
        np.testing.assert_array_equal(cols["observation.goal"][lo:hi], np.array([r["goal_xy_m"] for r in want], np.float32))
        t0 = want[0]["anchor_stamp_ns"]
        np.testing.assert_allclose(cols["timestamp"][lo:hi], [(r["anchor_stamp_ns"] - t0) / NS_PER_S for r in want],
                                   atol=1e-6)
        assert cols["next.done"][hi - 1] and not any(cols["next.done"][lo:hi - 1])


def test_lerobot_files_rotate_by_size_and_chunk(tmp_path, episodes_dir):
    out = tmp_path / "lr"
    res = export.run("lerobot", episodes_dir, out, progress=False, data_files_size_in_mb=1, chunks_size=1,
                     row_group_rows=32)
    _, episodes, _ = check_lerobot_layout(out)
    files = sorted(p.relative_to(out).as_posix() for p in out.glob("data/*/*.parquet"))
    # episodes of ~0.5 MB: a file is closed at the episode that would take it past 1 MB; one file a chunk
    assert len(files) >= 2 and files == [f"data/chunk-{i:03d}/file-000.parquet" for i in range(len(files))]
    at = [(e["data/chunk_index"], e["data/file_index"]) for e in episodes]
    assert at == sorted(at) and at[0] == (0, 0)  # check_lerobot_layout: each episode's rows in that file
    for f in files:  # bounded memory: no row group holds more than row_group_rows frames
        md = pq.ParquetFile(out / f).metadata
        assert max(md.row_group(i).num_rows for i in range(md.num_row_groups)) <= 32
    assert {f["path"] for f in res.manifest["files"]} >= set(files)


@pytest.mark.parametrize("kind", ["episodes", "samples"])
def test_lerobot_loads_with_lerobots_own_dataset_class(exports, kind):
    """Runs where the lerobot package imports: it does not install beside torch==2.13.0 (lerobot 0.4.x,
    the v3.0 releases, pin torch < 2.11; 0.5+ need Python >= 3.12; torchvision does not load here)."""
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except Exception as exc:  # ImportError, or torchvision's operator registration failing at import
        pytest.skip(f"lerobot not importable here: {type(exc).__name__}: {exc}")
    ds = LeRobotDataset("socnav/export", root=exports["lerobot", kind], delta_timestamps={"action": [0.0, 1.0]})
    item = ds[len(ds) - 1]
    assert item["task"] == "navigate to the point goal" and item["action_is_pad"].tolist() == [False, True]
    assert tuple(item["observation.images.front"].shape) == (3, 160, 224)


def test_split_ranges():
    assert split_ranges(["train", "train", "val", "test"]) == {"train": "0:2", "val": "2:3", "test": "3:4"}
    assert split_ranges(["train", "val", "train"]) == {}  # LeRobot's ranges cannot say it


# -- ViNT ----------------------------------------------------------------------------------------------

def _vint_read(root: Path, name: str) -> tuple[dict, list[np.ndarray]]:
    """As visualnav-transformer's ViNT_Dataset: traj_data.pkl by pickle, frames {i}.jpg for i < len(position)."""
    with open(os.path.join(root, name, "traj_data.pkl"), "rb") as f:
        traj_data = pickle.load(f)
    n = len(traj_data["position"])
    images = []
    for i in range(n):
        path = os.path.join(root, name, f"{i}.jpg")
        images.append(np.asarray(Image.open(path)))
        assert cv2.imread(path) is not None
    return traj_data, images


def _traj_names(root: Path) -> dict[str, list[str]]:
    return {s: [n for n in (root / "_splits" / s / "traj_names.txt").read_text().split("\n") if n]
            for s in ("train", "val", "test")}


def _to_local_coords(positions: np.ndarray, curr_pos: np.ndarray, curr_yaw: float) -> np.ndarray:
    """vint_train.data.data_utils.to_local_coords."""
    rotmat = np.array([[np.cos(curr_yaw), -np.sin(curr_yaw)], [np.sin(curr_yaw), np.cos(curr_yaw)]])
    return (positions - curr_pos).dot(rotmat)


def test_vint_from_episodes_positions_are_the_poses_at_frame_times(exports, episodes_dir):
    root = exports["vint", "episodes"]
    eps = _episodes(episodes_dir)
    names = _traj_names(root)
    assert sorted(sum(names.values(), [])) == sorted(eps)  # one trajectory per Episode, named by its id
    for name, ep in eps.items():
        traj, images = _vint_read(root, name)
        assert traj["position"].dtype == np.float64 and traj["position"].shape == (len(ep.frame_stamp_ns), 2)
        assert traj["yaw"].dtype == np.float64 and traj["yaw"].shape == (len(ep.frame_stamp_ns),)
        x, y, yaw, ok = ep.poses.interpolate(ep.frame_stamp_ns, ep.meta.max_gap_s)
        np.testing.assert_array_equal(traj["position"], np.column_stack([x, y]))  # exact
        np.testing.assert_array_equal(traj["yaw"], yaw)
        np.testing.assert_array_equal(traj["stamp_ns"], ep.frame_stamp_ns)
        for i in (0, 50, len(images) - 1):
            assert (root / name / f"{i}.jpg").read_bytes() == ep.frame_bytes(i)  # copied, not re-encoded
        assert images[0].shape == (160, 224, 3)
    steps = [np.hypot(*np.diff(_vint_read(root, n)[0]["position"], axis=0).T) for n in eps]
    spacing = round(float(np.concatenate(steps).mean()), 4)  # metres between frames, stops included
    assert (root / "_data_config.yaml").read_text() == f"socnav:\n  metric_waypoint_spacing: {spacing}\n"


def test_vint_from_samples_chains_poses_up_to_a_rigid_transform(exports, episodes_dir, samples_dir):
    root = exports["vint", "samples"]
    eps = _episodes(episodes_dir)
    names = _traj_names(root)
    manifest = read_manifest(root)
    assert sum(len(v) for v in names.values()) == manifest["stats"]["trajectories"] >= 3
    rows = {(r["episode_id"], r["anchor_stamp_ns"]): r for r in _sample_rows(samples_dir)}
    for split, listed in names.items():
        for name in listed:
            traj, _ = _vint_read(root, name)
            ep = eps[name.rsplit("_", 1)[0] if name not in eps else name]
            x, y, yaw, ok = ep.poses.interpolate(traj["stamp_ns"], ep.meta.max_gap_s)
            assert ok.all()
            truth, chained = np.column_stack([x, y]), traj["position"]
            # what ViNT trains on: waypoints in the frame at t, for every t (rigid-transform invariant)
            for t in range(len(chained) - 1):
                win = slice(t, min(t + 6, len(chained)))
                np.testing.assert_allclose(_to_local_coords(chained[win], chained[t], traj["yaw"][t]),
                                           _to_local_coords(truth[win], truth[t], yaw[t]), atol=1e-6)
            np.testing.assert_allclose(wrap_angle(np.diff(traj["yaw"]) - np.diff(yaw)), 0, atol=1e-9)
            _, _, _, rms = align_2d(chained, truth)
            assert rms < 1e-6
            for i, stamp in enumerate(traj["stamp_ns"]):  # the images are the samples' o_t
                row = rows[ep.meta.id, int(stamp)]
                assert (root / name / f"{i}.jpg").read_bytes() == row["obs_jpeg_5"] and row["split"] == split


def test_vint_from_per_sample_layout(tmp_path, episodes_dir, exports):
    """A v1 (per-sample JPEG columns) dataset exports the same trajectories as the frame-once one."""
    v1 = tmp_path / "v1"
    build_samples.run(replace(build_samples.PRESETS["small"], layout="per_sample"), [episodes_dir], v1, progress=False)
    export.run("vint", v1, tmp_path / "vint", progress=False)
    a, b = exports["vint", "samples"], tmp_path / "vint"
    assert _traj_names(a) == _traj_names(b)
    for name in sum(_traj_names(a).values(), []):
        assert tree_digest(a / name) == tree_digest(b / name)


def test_vint_trajectory_records_match_their_folders(exports):
    root = exports["vint", "episodes"]
    for f in read_manifest(root)["files"]:
        if (root / f["path"]).is_dir():
            assert f["sha256"] == tree_digest(root / f["path"])
    entries = [("b.jpg", "1" * 64), ("10.jpg", "2" * 64), ("2.jpg", "3" * 64)]
    assert folder_digest(entries) == folder_digest(entries[::-1])


def test_traj_data_pickle_is_deterministic():
    pos, yaw, ns = np.arange(10.0).reshape(5, 2), np.linspace(-1, 1, 5), np.arange(5, dtype=np.int64)
    a = traj_data_bytes(pos, yaw, ns)
    assert a == traj_data_bytes(pos.copy(order="F"), yaw[::-1][::-1], ns)
    data = pickle.loads(a)
    assert list(data) == ["position", "yaw", "stamp_ns"] and data["position"].dtype == np.float64
    np.testing.assert_array_equal(data["position"], pos)
    assert data["yaw"].flags.writeable  # their loader may change what it reads
    # NumPy 2's own array pickles name numpy._core, which NumPy <= 1.25 (ViNT's Python 3.8) cannot import
    assert b"_core" not in a and b"multiarray" not in a


# -- the stage -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("fmt", ["lerobot", "vint"])
@pytest.mark.parametrize("kind", ["episodes", "samples"])
def test_exports_are_deterministic_and_reruns_skipped(tmp_path, exports, episodes_dir, samples_dir, fmt, kind):
    src = episodes_dir if kind == "episodes" else samples_dir
    again = export.run(fmt, src, tmp_path / "again", progress=False)
    assert tree_digest(tmp_path / "again") == tree_digest(exports[fmt, kind])  # byte-identical, manifest too
    assert export.run(fmt, src, tmp_path / "again", progress=False).skipped
    over = export.run(fmt, src, tmp_path / "again", progress=False, overwrite=True)
    assert not over.skipped and tree_digest(tmp_path / "again") == tree_digest(exports[fmt, kind])
    m = again.manifest
    assert m["stats"]["source"]["kind"] == kind and m["counts"]["total"] == again.counts["total"] > 0
    assert m["inputs"] and all(len(i["sha256"]) == 64 for i in m["inputs"])
    assert again.summary.startswith(f"export {fmt}: frames=")


def _odometry_only(root: Path, name: str) -> None:
    t = 1_700_000_000 * NS_PER_S + np.arange(0, 5 * NS_PER_S, NS_PER_S // 10, dtype=np.int64)
    track = PoseTrack(t, np.linspace(0, 5, len(t)), np.zeros(len(t)), np.zeros(len(t)))
    meta = EpisodeMeta(id=name, family="real", dataset="husky", recording_id=name, camera=Camera(0, 0, "none"),
                       scale=ScaleRecord("ground_truth"))
    write_episode(root / name, meta, track, [])


def _with_pose_hole(src: Path, root: Path, name: str, hole_s: tuple[float, float]) -> None:
    """A copy of Episode `src` (as `name`) without poses in [hole_s) seconds after its start."""
    ep = read_episode(src)
    t = ep.poses.stamp_ns
    rel = (t - t[0]) / NS_PER_S
    keep = (rel < hole_s[0]) | (rel >= hole_s[1])
    track = PoseTrack(t[keep], ep.poses.x_m[keep], ep.poses.y_m[keep], ep.poses.yaw_rad[keep])
    meta = replace(ep.meta, id=name, recording_id=name)
    write_episode(root / name, meta, track, ((int(s), ep.frame_bytes(i)) for i, s in enumerate(ep.frame_stamp_ns)))


@pytest.fixture(scope="module")
def odd_episodes(tmp_path_factory, episodes_dir) -> Path:
    """One Episode without frames (odometry only) and one with a 2 s hole in its poses."""
    root = tmp_path_factory.mktemp("odd")
    _odometry_only(root, "odom_only")
    _with_pose_hole(episodes_dir / "walk_a0", root, "holey", (8.0, 10.0))
    return root


@pytest.mark.parametrize("fmt", ["lerobot", "vint"])
def test_episode_without_frames_is_a_counted_skip(tmp_path, odd_episodes, fmt):
    res = export.run(fmt, odd_episodes, tmp_path / "out", progress=False)
    skipped = res.manifest["skipped"]
    assert [(s["item"], s["code"]) for s in skipped] == [("odom_only", "episode_without_frames")]
    assert res.manifest["stats"]["dropped"]["no_pose_at_frame"] > 0  # the frames in the pose hole
    assert "skipped=1" in res.summary


def test_vint_splits_a_trajectory_at_a_pose_hole(tmp_path, odd_episodes):
    out = tmp_path / "vint"
    res = export.run("vint", odd_episodes, out, progress=False)
    names = sum(_traj_names(out).values(), [])
    assert names == ["holey_0", "holey_1"]
    ep = read_episode(odd_episodes / "holey")
    t = ep.poses.stamp_ns
    gap = int(np.argmax(np.diff(t)))
    lo, hi = t[gap], t[gap + 1]  # the poses either side of the hole
    before, after = _vint_read(out, "holey_0")[0], _vint_read(out, "holey_1")[0]
    assert before["stamp_ns"][-1] <= lo < hi <= after["stamp_ns"][0]
    lost = int(((ep.frame_stamp_ns > lo) & (ep.frame_stamp_ns < hi)).sum())
    assert lost > 5 and res.manifest["stats"]["dropped"] == {"no_pose_at_frame": lost}
    assert len(before["position"]) + len(after["position"]) + lost == len(ep.frame_stamp_ns) == res.counts["total"] + lost


def test_lerobot_keeps_one_episode_across_a_pose_hole(tmp_path, odd_episodes):
    out = tmp_path / "lr"
    export.run("lerobot", odd_episodes, out, progress=False)
    info, episodes, cols = check_lerobot_layout(out)
    assert info["total_episodes"] == 1 and episodes[0]["source_episode_id"] == "holey"
    assert max(np.diff(cols["timestamp"])) > 1.5  # true times show the hole


def test_input_that_is_neither_samples_nor_episodes(tmp_path, exports):
    (tmp_path / "empty").mkdir()
    with pytest.raises(NotASamplesDatasetError, match="neither a samples dataset .* nor a folder of Episodes.*build-samples"):
        export.run("vint", tmp_path / "empty", tmp_path / "out", progress=False)
    with pytest.raises(NotASamplesDatasetError, match="stage export .kind vint.traj_data"):  # no export of an export
        export.run("lerobot", exports["vint", "samples"], tmp_path / "out", progress=False)
    with pytest.raises(SocnavError, match="does not exist"):
        export.run("lerobot", tmp_path / "nowhere", tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_nothing_exported_is_an_error(tmp_path):
    (tmp_path / "in").mkdir()
    _odometry_only(tmp_path / "in", "odom_only")
    with pytest.raises(NoSamplesError, match="episode_without_frames=1"):
        export.run("lerobot", tmp_path / "in", tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists() and not (tmp_path / ".out.partial").exists()


def test_options_are_checked(tmp_path, episodes_dir):
    with pytest.raises(ConfigError, match="format"):
        export.run("rlds", episodes_dir, tmp_path / "out")
    with pytest.raises(ConfigError, match="dataset_name.*unknown option.*known: .*task"):
        export.run("lerobot", episodes_dir, tmp_path / "out", dataset_name="x")
    with pytest.raises(ConfigError, match="max_gap_factor"):
        export.run("vint", episodes_dir, tmp_path / "out", max_gap_factor=0.5)
    cfg = export.make_config("vint", {"dataset_name": "mine", "frame_check": "header"})
    assert cfg.vint.dataset_name == "mine" and cfg.frame_check == "header" and cfg.format == "vint"


def test_lerobot_refuses_a_second_image_size(tmp_path, episodes_dir):
    shutil.copytree(episodes_dir / "walk_a0", tmp_path / "in" / "walk_a0")
    make_episode(tmp_path / "in", "walk_z9", seed=9, spec=WalkSpec(duration_s=6.0, width=112, height=80))
    res = export.run("lerobot", tmp_path / "in", tmp_path / "lr", progress=False)
    assert [(s["item"], s["code"]) for s in res.manifest["skipped"]] == [("walk_z9", "image_size_mismatch")]
    res = export.run("vint", tmp_path / "in", tmp_path / "vint", progress=False)  # ViNT takes any size
    assert res.manifest["stats"]["trajectories"] == 2


def test_vint_trajectory_names_never_collide(tmp_path, odd_episodes, episodes_dir):
    """An Episode named like another's numbered run ("holey_0") keeps both, in either order."""
    shutil.copytree(odd_episodes / "holey", tmp_path / "in" / "holey")
    _with_pose_hole(episodes_dir / "walk_b0", tmp_path / "in", "holey_0", (30.0, 31.0))  # no hole: one run
    export.run("vint", tmp_path / "in", tmp_path / "vint", progress=False, splits=SplitSpec(1.0, 0.0, 0.0))
    names = _traj_names(tmp_path / "vint")["train"]
    assert names == ["holey_0", "holey_1", "holey_0_0"]
    assert len(_vint_read(tmp_path / "vint", "holey_0_0")[0]["position"]) == 100
