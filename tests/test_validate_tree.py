"""`socnav validate` on a folder of datasets: each found and checked by its kind, one line each, totals."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from socnav_data.validate_tree import find_datasets, validate_dataset

ROOT = Path(__file__).resolve().parents[1]
SOCNAV = str(Path(sys.executable).parent / "socnav")


@pytest.fixture(scope="module")
def demo_tree(tmp_path_factory) -> Path:
    from pipelines import demo

    out = tmp_path_factory.mktemp("tree") / "demo"
    demo.run(demo.PRESETS["tiny"], out, progress=False)
    return out


def _validate(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([SOCNAV, "validate", str(path), "--images", "header", "-q"], capture_output=True, text=True,
                          cwd=ROOT)


def test_every_dataset_of_the_demo_tree_is_found_and_passes(demo_tree):
    kinds = {d.relative_to(demo_tree).as_posix(): validate_dataset(d, progress=False)[0] for d in find_datasets(demo_tree)}
    assert kinds == {"real_episodes": "episode.v1", "samples": "sample.point_goal.v2", "sim/trajectories": "trajectory.v1",
                     "eval": "evaluation.v1", "exports/lerobot": "lerobot.v3.0", "exports/vint": "vint.traj_data"}
    res = _validate(demo_tree)
    assert res.returncode == 0, res.stdout + res.stderr
    lines = res.stdout.strip().splitlines()
    assert lines[-1].startswith("validate: ok datasets=6 failed=0 problems=0")
    assert any(line.startswith("validate: ok real_episodes [episode.v1] files=2") for line in lines)


def test_a_broken_episode_or_frame_folder_fails_its_own_dataset_only(demo_tree, tmp_path):
    tree = tmp_path / "demo"
    shutil.copytree(demo_tree, tree)
    ep = next(p for p in sorted((tree / "real_episodes").iterdir()) if (p / "episode.json").is_file())
    (ep / "frames" / "000003.jpg").write_bytes(b"not a jpeg")  # same folder, changed bytes and size
    (tree / "real_episodes" / "notes.txt").write_text("mine")
    pkl = sorted((tree / "exports" / "vint").glob("*/traj_data.pkl"))[0]
    pkl.write_bytes(pkl.read_bytes()[:-8])  # an export truncated
    res = _validate(tree)
    assert res.returncode == 4
    out = res.stdout
    assert "validate: FAILED real_episodes [episode.v1]" in out and "validate: ok samples [sample.point_goal.v2]" in out
    assert f"{ep.name}/frames/000003.jpg" in out  # the frame itself, named
    assert "notes.txt: on disk but not in the manifest" in out
    assert "validate: FAILED exports/vint [vint.traj_data]" in out and f"{pkl.parent.name}: " in out  # its folder, named
    assert "validate: ok exports/lerobot [lerobot.v3.0]" in out
    assert out.strip().splitlines()[-1].startswith("validate: FAILED datasets=6 failed=2")


def test_a_frames_dataset_checks_its_video_json_and_kept_frames(tmp_path):
    from pipelines import extract_frames
    from socnav_data.video.synthetic import StreetSpec, write_street_video

    write_street_video(tmp_path / "v.mp4", StreetSpec(duration_s=3.0, width=160, height=96, focal_px=120.0))
    out = tmp_path / "frames"
    extract_frames.run(extract_frames.PRESETS["default"], [tmp_path / "v.mp4"], out, progress=False)
    kind, report = validate_dataset(out, progress=False)
    assert kind == "video_frames.v1" and report.ok and report.samples > 3
    vjson = next(out.glob("*/video.json"))
    rec = json.loads(vjson.read_text())
    (vjson.parent / rec["kept"][1]["file"]).unlink()
    _, report = validate_dataset(out, progress=False)
    assert any("kept in video.json but missing" in p.message for p in report.problems)


def test_a_folder_without_any_dataset_is_an_error(tmp_path):
    (tmp_path / "empty").mkdir()
    res = _validate(tmp_path / "empty")
    assert res.returncode == 1 and "holds no dataset" in res.stderr
