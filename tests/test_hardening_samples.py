"""Issue 10, findings 3 and 5: bad poses never become samples that validate, and a run that gives no
sample fails naming the real cause. Inputs are real Episode folders edited the way users break them."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from cli.main import main
from pipelines import build_samples
from socnav_data.episode import POSE_ARRAYS, _load_npz, _save_npz, read_episode
from socnav_data.errors import NoSamplesError
from socnav_data.io.shards import SHARD_SUFFIX
from socnav_data.manifest import sha256_file
from socnav_data.validate import validate

SMALL = build_samples.PRESETS["small"]


def _copy(episodes_dir: Path, tmp_path: Path, name: str = "walk_a0") -> Path:
    dest = tmp_path / "eps" / name
    shutil.copytree(episodes_dir / name, dest)
    return dest


def _edit_poses(ep: Path, **arrays: np.ndarray) -> None:
    data = _load_npz(ep / "poses.npz")
    data.update(arrays)
    _save_npz(ep / "poses.npz", data)


def _rows(ds: Path) -> list[dict]:
    return [r for f in sorted(ds.rglob(f"*{SHARD_SUFFIX}")) for r in pq.read_table(f).to_pylist()]


def _max_reach(rows: list[dict]) -> float:
    return max((float(np.abs(np.array(r["future_xy_m"] + r["history_xy_m"] + [r["goal_xy_m"]])).max()) for r in rows),
               default=0.0)


def test_a_pose_10_km_off_drops_only_the_samples_across_it(tmp_path, episodes_dir):
    ep = _copy(episodes_dir, tmp_path)
    clean = build_samples.run(SMALL, [ep], tmp_path / "clean", progress=False)
    x = read_episode(ep).poses.x_m.copy()
    x[len(x) // 2] += 10_000.0
    _edit_poses(ep, x_m=x)
    res = build_samples.run(SMALL, [ep], tmp_path / "ds", progress=False)
    rows = _rows(tmp_path / "ds")
    assert 0 < len(rows) < clean.counts["total"]
    assert res.manifest["stats"]["dropped"]["pose_jump"] == clean.counts["total"] - len(rows)
    assert _max_reach(rows) < 100.0  # before the fix: waypoints ~9.5 km away
    assert validate(tmp_path / "ds", progress=False).ok


@pytest.mark.parametrize(("edit", "code", "text"), [
    ("huge", "bad_episode", "not a local metric frame"),
    ("still", "zero_motion", "nothing to learn navigation from"),
    ("millis", "bad_episode", "not nanoseconds"),
])
def test_implausible_episodes_are_refused_with_their_reason(tmp_path, episodes_dir, edit, code, text):
    ep = _copy(episodes_dir, tmp_path, "walk_a0")
    good = _copy(episodes_dir, tmp_path, "walk_b0")
    poses = read_episode(ep).poses
    if edit == "huge":  # the reported x = 1e300: every sample was "arrived" at |xy| ~ 1e299, and validated
        x = poses.x_m.copy()
        x[3] = 1e300
        _edit_poses(ep, x_m=x)
    elif edit == "still":  # never moves: 39 samples with the goal at the origin
        _edit_poses(ep, x_m=np.full(len(poses), 2.0), y_m=np.full(len(poses), -1.0))
    else:  # stamps written in milliseconds
        ms = (poses.stamp_ns - poses.stamp_ns[0]) // 1_000_000 + 1
        _edit_poses(ep, stamp_ns=ms.astype(np.int64))
    res = build_samples.run(SMALL, [ep.parent], tmp_path / "ds", progress=False)
    skip = {s["item"]: s for s in res.manifest["skipped"]}["walk_a0"]
    assert skip["code"] == code and text in skip["reason"], skip
    assert res.manifest["counts"]["by_dataset"] and validate(tmp_path / "ds", progress=False).ok
    assert {r["episode_id"] for r in _rows(tmp_path / "ds")} == {good.name}


def test_validator_rejects_jumps_far_goals_and_out_of_reach_values(tmp_path, episodes_dir):
    ds = tmp_path / "ds"
    build_samples.run(SMALL, [episodes_dir], ds, progress=False)
    shard = sorted(ds.rglob(f"*{SHARD_SUFFIX}"))[0]
    table = pq.read_table(shard)
    rows = table.to_pylist()
    r = next(i for i, row in enumerate(rows) if all(row["future_mask"]) and not row["goal_arrived"])
    rows[r]["future_xy_m"][3] = [9_500.0, 0.0]  # a waypoint behind a pose jump
    rows[r]["future_xy_m"][4] = [9_501.0, 0.0]
    g = next(i for i, row in enumerate(rows) if i != r and not row["goal_arrived"])
    rows[g]["goal_xy_m"] = [1e299, 0.0]
    rows[g]["goal_path_m"] = 1e299
    pq.write_table(type(table).from_pylist(rows, schema=table.schema), shard)
    manifest_path = ds / "_manifest.json"
    manifest = json.loads(manifest_path.read_text())
    for f in manifest["files"]:
        if ds / f["path"] == shard:
            f["sha256"], f["bytes"] = sha256_file(shard), shard.stat().st_size
    manifest_path.write_text(json.dumps(manifest))
    problems = validate(ds, progress=False).problems
    text = "\n".join(map(str, problems))
    assert f"key={rows[r]['key']} field=future_xy_m: step 8->9" in text and "a pose jump" in text
    assert f"key={rows[g]['key']} field=goal_path_m" in text and "beyond samples.goal_max_m=50.0" in text
    assert "beyond 100000 m" in text


def _without_frames(src: Path, dest: Path) -> None:
    shutil.copytree(src, dest)
    shutil.rmtree(dest / "frames")
    (dest / "frames").mkdir()
    _save_npz(dest / "frames.npz", {"stamp_ns": np.zeros(0, np.int64)})
    meta = json.loads((dest / "episode.json").read_text())
    meta["frames"]["count"] = 0
    (dest / "episode.json").write_text(json.dumps(meta))


def test_zero_sample_runs_fail_naming_the_real_cause(tmp_path, episodes_dir, capsys):
    eps = tmp_path / "odometry_only"
    for name in ("walk_a0", "walk_b0"):
        _without_frames(episodes_dir / name, eps / name)
    out = tmp_path / "ds"
    with pytest.raises(NoSamplesError, match="episode_without_frames=2") as info:
        build_samples.run(SMALL, [eps], out, progress=False)
    assert "split" not in str(info.value).split("(")[0]  # not blamed on the split shares
    assert "convert the logs with an image topic" in str(info.value)
    assert not out.exists() and not (tmp_path / ".ds.partial").exists()  # nothing the validator would reject
    assert main(["build-samples", str(eps), "--out", str(out), "-q"]) == NoSamplesError.exit_code
    assert "no samples from 2 Episode(s)" in capsys.readouterr().err


def test_zero_samples_from_short_and_millisecond_episodes(tmp_path, episodes_dir):
    eps = tmp_path / "eps"
    ep = _copy(episodes_dir, tmp_path, "walk_a0")
    poses = read_episode(ep).poses
    ms = (poses.stamp_ns - poses.stamp_ns[0]) // 1_000_000 + 1
    _edit_poses(ep, stamp_ns=ms.astype(np.int64))
    with pytest.raises(NoSamplesError, match="bad_episode=1") as info:
        build_samples.run(SMALL, [eps], tmp_path / "ds", progress=False)
    assert "not nanoseconds" in str(info.value)
    # Two poses half a second apart: no room for a waypoint 1 s ahead.
    short = _copy(episodes_dir, tmp_path / "s", "walk_b0")
    p = read_episode(short).poses
    keep = {name: getattr(p, name)[:2] for name in POSE_ARRAYS}
    keep["stamp_ns"] = np.array([p.stamp_ns[0], p.stamp_ns[0] + 500_000_000], np.int64)
    keep["x_m"] = np.array([0.0, 1.0])
    _edit_poses(short, **keep)
    rec = json.loads((short / "episode.json").read_text())
    rec["poses"]["count"] = 2
    (short / "episode.json").write_text(json.dumps(rec))
    with pytest.raises(NoSamplesError) as info:
        build_samples.run(SMALL, [short], tmp_path / "ds2", progress=False)
    assert "short_future" in str(info.value) and "shorter than the future horizon" in str(info.value)


def test_tree_digest_names_symlinks_and_never_reads_through_them(tmp_path):
    from socnav_data.manifest import tree_digest

    outside = tmp_path / "outside.jpg"
    outside.write_bytes(b"secret one")
    tree = tmp_path / "tree"
    (tree / "frames").mkdir(parents=True)
    (tree / "a.txt").write_text("a")
    (tree / "frames" / "000000.jpg").symlink_to(outside)
    (tree / "linked_dir").symlink_to(tmp_path)  # a folder link is not entered (no loop, nothing outside read)
    first = tree_digest(tree)
    outside.write_bytes(b"secret two")
    assert tree_digest(tree) == first
    (tree / "frames" / "000000.jpg").unlink()
    (tree / "frames" / "000000.jpg").symlink_to(tmp_path / "elsewhere.jpg")
    assert tree_digest(tree) != first


def test_builder_and_validator_agree_on_fast_motion(tmp_path, episodes_dir):
    """6x walking speed: no step between raw poses is a jump, but every 1 s slot step is faster than
    poses.max_speed_mps. The builder drops what the validator would reject; with a higher limit both pass."""
    ep = _copy(episodes_dir, tmp_path)
    p = read_episode(ep).poses
    _edit_poses(ep, x_m=p.x_m * 6, y_m=p.y_m * 6)
    with pytest.raises(NoSamplesError, match="pose_jump="):
        build_samples.run(SMALL, [ep], tmp_path / "ds", progress=False)
    fast = dataclasses.replace(SMALL, poses=dataclasses.replace(SMALL.poses, max_speed_mps=20.0),
                               samples=dataclasses.replace(SMALL.samples, goal_max_m=300.0))
    res = build_samples.run(fast, [ep], tmp_path / "ds", progress=False)
    assert res.counts["total"] > 0 and "pose_jump" not in res.manifest["stats"]["dropped"]
    report = validate(tmp_path / "ds", progress=False)
    assert report.ok, report.problems[:3]
