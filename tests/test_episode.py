import json
import shutil

import numpy as np
import pytest

from socnav_data.episode import (
    Camera,
    EpisodeMeta,
    PoseTrack,
    ScaleRecord,
    find_episodes,
    read_episode,
    write_episode,
)
from socnav_data.errors import EpisodeError, InterpolationError, SchemaError
from socnav_data.io.images import encode_jpeg

S = 1_000_000_000


def _meta(**kw):
    base = dict(id="ep1", family="real", dataset="scand", recording_id="bag1",
                camera=Camera(64, 48, fx=50.0, fy=50.0, cx=32.0, cy=24.0),
                scale=ScaleRecord("ground_truth"), max_gap_s=0.5)
    base.update(kw)
    return EpisodeMeta(**base)


def _track(n=20):
    t = np.arange(n, dtype=np.int64) * (S // 10) + 5 * S
    return PoseTrack(t, np.linspace(0, 2, n), np.zeros(n), np.zeros(n))


def _frames(n=5):
    img = np.full((48, 64, 3), 128, np.uint8)
    return [(5 * S + i * (S // 5), encode_jpeg(img)) for i in range(n)]


def test_roundtrip(tmp_path):
    frames = _frames()
    write_episode(tmp_path / "ep1", _meta(), _track(), frames)
    ep = read_episode(tmp_path / "ep1")
    assert ep.meta == _meta()
    assert np.array_equal(ep.frame_stamp_ns, [f[0] for f in frames])
    assert ep.frame_bytes(3) == frames[3][1]
    assert ep.poses.stamp_ns.dtype == np.int64 and len(ep.poses) == 20
    with np.load(tmp_path / "ep1" / "poses.npz") as npz:  # other tools read these names
        assert set(npz.files) == {"stamp_ns", "x_m", "y_m", "yaw_rad"}
    assert not (tmp_path / ".ep1.tmp").exists()


def test_write_is_deterministic(tmp_path):
    for name in ("a", "b"):
        write_episode(tmp_path / name, _meta(), _track(), _frames())
    for f in ("episode.json", "poses.npz", "frames.npz", "frames/000004.jpg"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()


def test_refuses_to_overwrite(tmp_path):
    write_episode(tmp_path / "ep1", _meta(), _track(), _frames())
    with pytest.raises(EpisodeError, match="exists already"):
        write_episode(tmp_path / "ep1", _meta(), _track(), _frames())


def test_pose_lookup_and_gap(tmp_path):
    tr = _track()
    p = tr.pose_at(5 * S + S // 20, max_gap_s=0.5)
    assert p.x_m == pytest.approx(2 / 19 / 2)
    with pytest.raises(InterpolationError, match="outside the track"):
        tr.pose_at(S, max_gap_s=0.5)
    with pytest.raises(InterpolationError, match="gap"):
        tr.pose_at(5 * S + S // 20, max_gap_s=0.01)


@pytest.mark.parametrize(
    "change, field",
    [
        (lambda a: a.pop("yaw_rad"), "yaw_rad"),
        (lambda a: a.update(stamp_ns=a["stamp_ns"][::-1].copy()), "stamp_ns"),
        (lambda a: a.update(x_m=np.where(np.arange(20) == 7, np.nan, a["x_m"])), "x_m"),
        (lambda a: a.update(y_m=a["y_m"][:-1]), "y_m"),
        (lambda a: a.update(stamp_ns=a["stamp_ns"].astype(np.float64)), "stamp_ns"),
    ],
)
def test_bad_poses_name_the_array(tmp_path, change, field):
    write_episode(tmp_path / "ep1", _meta(), _track(), _frames())
    path = tmp_path / "ep1" / "poses.npz"
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    change(arrays)
    np.savez(path, **arrays)
    with pytest.raises(EpisodeError) as info:
        read_episode(tmp_path / "ep1")
    assert info.value.field == field and "poses.npz" in str(info.value)


def test_bad_json_names_the_field(tmp_path):
    write_episode(tmp_path / "ep1", _meta(), _track(), _frames())
    path = tmp_path / "ep1" / "episode.json"
    rec = json.loads(path.read_text())
    rec["family"] = "cartoon"
    rec["scale"]["confidence"] = 2
    path.write_text(json.dumps(rec))
    with pytest.raises(SchemaError) as info:
        read_episode(tmp_path / "ep1")
    assert "family" in info.value.field and "scale.confidence" in info.value.field
    path.write_text("{not json")
    with pytest.raises(EpisodeError, match="invalid JSON"):
        read_episode(tmp_path / "ep1")


def test_missing_frame_file_is_reported(tmp_path):
    write_episode(tmp_path / "ep1", _meta(), _track(), _frames())
    (tmp_path / "ep1" / "frames" / "000002.jpg").unlink()
    with pytest.raises(EpisodeError, match="4 JPEG files, frames.npz has 5"):
        read_episode(tmp_path / "ep1")


def test_frames_must_be_time_ordered(tmp_path):
    frames = _frames()
    frames[2], frames[3] = frames[3], frames[2]
    with pytest.raises(EpisodeError, match=r"frames\[3\]"):
        write_episode(tmp_path / "ep1", _meta(), _track(), frames)
    assert not (tmp_path / "ep1").exists()


def test_find_episodes(tmp_path, episodes_dir):
    shutil.copytree(episodes_dir, tmp_path / "eps")
    found = find_episodes([tmp_path / "eps"])
    assert [p.name for p in found] == ["walk_a0", "walk_a1", "walk_b0"]
    assert find_episodes([tmp_path / "eps" / "walk_a1", tmp_path / "eps"]) == found
    with pytest.raises(EpisodeError, match="not an Episode folder"):
        find_episodes([tmp_path / "nothing"])


def test_one_folder_named_two_ways_counts_once(tmp_path, episodes_dir, monkeypatch):
    shutil.copytree(episodes_dir, tmp_path / "eps")
    monkeypatch.chdir(tmp_path)
    found = find_episodes([tmp_path / "eps" / "walk_a1", __import__("pathlib").Path("eps")])
    assert sorted(p.name for p in found) == ["walk_a0", "walk_a1", "walk_b0"]
