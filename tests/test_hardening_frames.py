"""Hardening issue, findings 4, 6 and 11: bad frames never reach a shard (each refused frame counted by its
reason), episode.json problems are typed input errors (bugs keep their traceback), and a process pool
leaves no process behind. Inputs are real Episode folders and bags, built here and broken as users do."""

from __future__ import annotations

import gc
import json
import logging
import os
import shutil
import subprocess
import sys
import textwrap
from dataclasses import replace
from multiprocessing import resource_tracker
from multiprocessing import util as mp_util
from multiprocessing.synchronize import SemLock
from pathlib import Path

import numpy as np
import psutil
import pytest

from pipelines import build_samples, convert_logs
from socnav_data.engine import run_items
from socnav_data.episode import read_episode
from socnav_data.errors import EpisodeError, FrameOutsideError
from socnav_data.io.images import ImageError, decode_jpeg, encode_jpeg, encode_png
from socnav_data.io.jpeg import check_jpeg
from socnav_data.io.shards import read_wide
from socnav_data.logs.presets import presets
from socnav_data.logs.synthetic_logs import BagSpec, damage_jpeg, write_bag
from socnav_data.samples import BuildStats, SampleSpec
from socnav_data.samples import build_samples as samples_of
from socnav_data.synthetic import WalkSpec
from socnav_data.validate import validate

SMALL = build_samples.PRESETS["small"]
ROOT = Path(__file__).resolve().parents[1]
OBS = [f"obs_jpeg_{k}" for k in range(6)]


def _copy(episodes_dir: Path, tmp_path: Path, name: str = "walk_a0") -> Path:
    dest = tmp_path / "eps" / name
    shutil.copytree(episodes_dir / name, dest)
    return dest


def _rows(ds: Path) -> list[dict]:
    return [r for f in sorted(ds.rglob("*.parquet")) for r in read_wide(f).to_pylist()]


def _anchor_frame(ep_dir: Path) -> tuple[int, int]:
    """(frame index, stamp) of the o_t of a sample in the middle of the clean episode."""
    ep = read_episode(ep_dir)
    recs = list(samples_of(ep, SampleSpec(), "train"))
    stamp = recs[len(recs) // 2]["anchor_stamp_ns"]
    return int(np.searchsorted(ep.frame_stamp_ns, stamp)), int(stamp)


def _edit_json(ep_dir: Path, edit) -> None:
    path = ep_dir / "episode.json"
    rec = json.loads(path.read_text())
    edit(rec)
    path.write_text(json.dumps(rec))


def _damaged(good: bytes, kind: str) -> bytes:
    if kind == "png":  # a PNG saved as .jpg
        return encode_png(decode_jpeg(good))
    if kind == "wrong_size":  # a whole, valid JPEG of another size than the camera's
        return encode_jpeg(np.full((80, 112, 3), 90, np.uint8))
    return damage_jpeg(good, kind)


# -- finding 4: frames are checked when they enter samples ---------------------------------------------
FRAME_DAMAGE = [("truncate", "bad_frame"), ("random", "bad_frame"), ("empty", "bad_frame"), ("png", "bad_frame"),
                ("garble", "bad_frame"), ("truncate_keep_eoi", "bad_frame"), ("bad_header", "bad_frame"),
                ("wrong_size", "frame_size_mismatch")]


@pytest.mark.parametrize(("kind", "code"), FRAME_DAMAGE)
def test_a_damaged_frame_is_refused_counted_and_never_reaches_a_shard(tmp_path, episodes_dir, kind, code):
    ep = _copy(episodes_dir, tmp_path)
    idx, stamp = _anchor_frame(ep)
    frame = ep / "frames" / f"{idx:06d}.jpg"
    bad = _damaged(frame.read_bytes(), kind)
    frame.write_bytes(bad)
    res = build_samples.run(SMALL, [ep], tmp_path / "ds", progress=False)
    assert res.manifest["stats"]["dropped"].get(code) == 1, res.manifest["stats"]["dropped"]
    rows = _rows(tmp_path / "ds")
    assert rows and all(r[k] != bad for r in rows for k in OBS if bad)
    # The frame is as if it were not there: no present slot carries its time; its anchor moved to the
    # nearest usable frame (within the tolerance) instead of losing the sample.
    assert all(not (m and t == stamp) for r in rows for t, m in zip(r["history_stamp_ns"], r["history_mask"], strict=True))
    assert validate(tmp_path / "ds", progress=False).ok  # decodes every JPEG at the row's size


def test_frame_checks_catch_what_the_header_cannot():
    good = encode_jpeg(np.random.default_rng(0).integers(0, 255, (160, 224, 3), dtype=np.uint8))
    assert check_jpeg(good) == (160, 224)
    for kind in ("garble", "truncate_keep_eoi"):  # markers and header intact: only the decode sees it
        assert check_jpeg(damage_jpeg(good, kind), decode=False) == (160, 224)
        with pytest.raises(ImageError, match="corrupt"):
            check_jpeg(damage_jpeg(good, kind))
    for kind, text in (("empty", "empty"), ("truncate", "truncated"), ("bad_header", "header"),
                       ("png", "a PNG"), ("random", "header")):
        with pytest.raises(ImageError, match=text):
            check_jpeg(_damaged(good, kind), decode=False)


def test_a_frame_symlinked_out_of_the_episode_is_never_read(tmp_path, episodes_dir):
    ep = _copy(episodes_dir, tmp_path)
    secret = tmp_path / "secret.jpg"  # a valid frame of the right size: only its location is wrong
    secret.write_bytes(read_episode(episodes_dir / "walk_b0").frame_bytes(7))
    idx, _ = _anchor_frame(ep)
    (ep / "frames" / f"{idx:06d}.jpg").unlink()
    (ep / "frames" / f"{idx:06d}.jpg").symlink_to(secret)
    inside = idx + 10  # a link to another frame of the same Episode is fine
    (ep / "frames" / f"{inside:06d}.jpg").unlink()
    (ep / "frames" / f"{inside:06d}.jpg").symlink_to(ep / "frames" / f"{inside + 1:06d}.jpg")
    with pytest.raises(FrameOutsideError, match="outside the Episode folder"):
        read_episode(ep).frame_bytes(idx)
    res = build_samples.run(SMALL, [ep], tmp_path / "ds", progress=False)
    assert res.manifest["stats"]["dropped"]["frame_outside_episode"] == 1
    assert "bad_frame" not in res.manifest["stats"]["dropped"]
    assert all(r[k] != secret.read_bytes() for r in _rows(tmp_path / "ds") for k in OBS)
    assert validate(tmp_path / "ds", progress=False).ok


def test_a_frames_folder_symlinked_out_of_the_episode_fails_the_episode(tmp_path, episodes_dir):
    ep = _copy(episodes_dir, tmp_path)
    good = _copy(episodes_dir, tmp_path, "walk_b0")
    shutil.move(ep / "frames", tmp_path / "elsewhere")
    (ep / "frames").symlink_to(tmp_path / "elsewhere")
    res = build_samples.run(SMALL, [ep.parent], tmp_path / "ds", progress=False)
    skip = {s["item"]: s for s in res.manifest["skipped"]}["walk_a0"]
    assert skip["code"] == "frame_outside_episode" and "outside the Episode folder" in skip["reason"]
    assert {r["episode_id"] for r in _rows(tmp_path / "ds")} == {good.name}


def test_a_camera_size_that_does_not_match_the_frames_fails_the_episode_naming_the_field(tmp_path, episodes_dir):
    ep = _copy(episodes_dir, tmp_path)
    good = _copy(episodes_dir, tmp_path, "walk_b0")
    _edit_json(ep, lambda r: r["camera"].update(width=640, height=480))
    with pytest.raises(EpisodeError, match=r"camera.*says 640x480 but all \d+ frames checked are 224x160"):
        list(samples_of(read_episode(ep), SampleSpec(), "train"))
    res = build_samples.run(SMALL, [ep.parent], tmp_path / "ds", progress=False)
    skip = {s["item"]: s for s in res.manifest["skipped"]}["walk_a0"]
    assert skip["code"] == "bad_episode" and "episode.json [camera]" in skip["reason"]
    assert {r["episode_id"] for r in _rows(tmp_path / "ds")} == {good.name}
    assert validate(tmp_path / "ds", progress=False).ok


def test_an_episode_with_no_usable_frame_fails_listing_the_reasons(tmp_path, episodes_dir):
    ep = _copy(episodes_dir, tmp_path)
    for f in (ep / "frames").glob("*.jpg"):
        f.write_bytes(os.urandom(500))
    stats = BuildStats()
    with pytest.raises(EpisodeError, match=r"none of the \d+ frames checked is usable \(bad_frame=\d+\)"):
        list(samples_of(read_episode(ep), SampleSpec(), "train", stats))
    assert stats.samples == 0 and stats.dropped["bad_frame"] > 0


WALK = WalkSpec(duration_s=16.0, pose_rate_hz=50.0, frame_rate_hz=10.0, stop_at_s=5.0, turn_at_s=9.0)


def test_a_damaged_jpeg_in_a_bag_is_a_bad_image_where_it_is_decoded(tmp_path):
    """Resizing decodes every frame: strictly now, so a damaged one is dropped as `bad_image`, not
    "recovered" by libjpeg with grey blocks and re-encoded into a valid-looking JPEG."""
    bag = write_bag(tmp_path / "b.bag", BagSpec(walk=WALK, corrupt_frame=40, corrupt_kind="garble"))
    cfg = replace(presets()["scand_spot"], rate_hz=0.0, image_width=112, image_height=80)
    res = convert_logs.run(cfg, [bag], tmp_path / "out", progress=False)
    assert res.manifest["stats"]["dropped"]["bad_image"] == 1
    ep = read_episode(next((tmp_path / "out").rglob("episode.json")).parent)
    assert {f["name"]: f["dropped"] for f in ep.meta.filters}["bad_image"] == 1  # recorded in the Episode too


@pytest.mark.parametrize("kind", ["truncate", "bad_header", "random", "empty"])
def test_a_damaged_jpeg_in_a_bag_is_a_bad_image_in_pass_through(tmp_path, kind):
    bag = write_bag(tmp_path / "b.bag", BagSpec(walk=WALK, corrupt_frame=40, corrupt_kind=kind))
    res = convert_logs.run(replace(presets()["scand_spot"], rate_hz=0.0), [bag], tmp_path / "out", progress=False)
    assert res.manifest["stats"]["dropped"]["bad_image"] == 1


def test_damage_the_pass_through_header_check_cannot_see_is_refused_by_the_sample_builder(tmp_path):
    """Pass-through conversion checks markers and header only (a strict decode would cost ~2 ms a
    1280x720 frame); a JPEG damaged inside its data is then refused where frames enter samples."""
    bag = write_bag(tmp_path / "b.bag", BagSpec(walk=WALK, corrupt_frame=40, corrupt_kind="garble"))
    convert_logs.run(replace(presets()["scand_spot"], rate_hz=0.0), [bag], tmp_path / "eps", progress=False)
    res = build_samples.run(SMALL, [tmp_path / "eps"], tmp_path / "ds", progress=False)
    assert res.manifest["stats"]["dropped"]["bad_frame"] == 1
    assert validate(tmp_path / "ds", progress=False).ok


# -- finding 6: input problems are input errors; bugs keep their traceback -----------------------------
@pytest.mark.parametrize(("edit", "field"), [
    (lambda r: r["camera"].update(k1=0.1), "camera"),
    (lambda r: r["tags"].append({"name": "stationary", "start_ns": 1, "end_ns": 2, "why": "x"}), "tags[0]"),
    (lambda r: r["poses"].update(max_gap_s=1e300), "poses.max_gap_s"),
    (lambda r: r["poses"].update(max_gap_s=float("inf")), "poses.max_gap_s"),  # json writes Infinity
    (lambda r: r["poses"].update(max_gap_s=1e5), "poses.max_gap_s"),
    (lambda r: r["camera"].update(width=70000), "camera.width"),
])
def test_episode_json_problems_are_typed_input_errors(tmp_path, episodes_dir, edit, field):
    ep = _copy(episodes_dir, tmp_path)
    good = _copy(episodes_dir, tmp_path, "walk_b0")
    _edit_json(ep, lambda r: (r.update(tags=[]), edit(r)))
    with pytest.raises(EpisodeError) as info:
        read_episode(ep)
    assert info.value.path.endswith("episode.json") and field in info.value.field
    res = build_samples.run(SMALL, [ep.parent], tmp_path / "ds", progress=False)
    skip = {s["item"]: s for s in res.manifest["skipped"]}["walk_a0"]
    assert skip["code"] == "bad_episode" and field in skip["reason"], skip
    assert {r["episode_id"] for r in _rows(tmp_path / "ds")} == {good.name}


def _buggy(x: int) -> int:
    if x == 1:
        return {}["missing"]  # a bug: KeyError
    return x


@pytest.mark.parametrize("workers", [1, 2])
def test_a_bug_keeps_its_traceback_and_logs_it(caplog, workers):
    with caplog.at_level(logging.ERROR, logger="socnav_data.engine"):
        res = list(run_items(_buggy, [(f"i{x}", x) for x in range(3)], workers=workers, progress=False))
    bad = res[1]
    assert bad.code == "unexpected_error" and bad.message == "i1: KeyError: 'missing'"  # one line in the manifest
    assert "Traceback" in bad.traceback and "in _buggy" in bad.traceback and "KeyError" in bad.traceback
    assert not res[0].traceback and not res[2].traceback
    logged = [r for r in caplog.records if r.levelno == logging.ERROR and "i1" in r.getMessage()]
    assert logged and "in _buggy" in logged[0].getMessage()


# -- finding 11: a process pool leaves no process behind -----------------------------------------------
def _crash_on_2(x: int) -> int:
    if x == 2:
        os._exit(1)  # the worker dies: the items in flight are rerun, each in a pool of its own
    return x


def _leftovers(before: set[int]) -> list[tuple[int, str, str]]:
    out = []
    for c in psutil.Process().children(recursive=True):
        if c.pid not in before:
            try:
                out.append((c.pid, c.status(), " ".join(c.cmdline()[:4])))
            except psutil.Error:
                pass
    return out


def _stop_idle_tracker() -> None:
    """Start as a CLI run does, without a resource tracker (an earlier test's pool may have left one)."""
    gc.collect()
    if not any(getattr(f, "_callback", None) is SemLock._cleanup for f in list(mp_util._finalizer_registry.values())):
        try:
            resource_tracker._resource_tracker._stop()
        except (AttributeError, OSError):
            pass


@pytest.mark.parametrize("fn", [abs, _crash_on_2])
def test_a_pool_run_leaves_no_process_behind(fn):
    _stop_idle_tracker()
    before = {c.pid for c in psutil.Process().children(recursive=True)}
    res = list(run_items(fn, [(f"i{x}", x) for x in range(6)], workers=2, progress=False))
    assert len(res) == 6
    # Before the fix: multiprocessing's resource tracker stayed behind (and every such run's CLI left it
    # orphaned, to turn <defunct> under a parent that does not reap).
    assert _leftovers(before) == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_CHILD_SUBREAPER is Linux's")
def test_no_defunct_process_under_a_parent_that_does_not_reap(tmp_path):
    """The reported symptom, reproduced: a parent that adopts orphans but never reaps them (a container's
    shell as PID 1, a CI runner) runs a `--workers 2` stage; nothing of it may stay behind as <defunct>."""
    child = textwrap.dedent("""
        from socnav_data.engine import run_items
        if __name__ == "__main__":
            assert [r.value for r in run_items(abs, [(str(i), -i) for i in range(4)], workers=2, progress=False)] == [0, 1, 2, 3]
    """)
    harness = textwrap.dedent(f"""
        import ctypes, subprocess, sys, time, psutil
        assert ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0) == 0  # PR_SET_CHILD_SUBREAPER
        subprocess.run([sys.executable, "-c", {child!r}], check=True, cwd={str(ROOT)!r})
        for _ in range(40):  # an orphan exits a moment after its parent: wait for it to show up
            time.sleep(0.05)
            left = [c.status() for c in psutil.Process().children()]
            if left and all(s == psutil.STATUS_ZOMBIE for s in left):
                break
        print(len([s for s in left if s == psutil.STATUS_ZOMBIE]))
    """)
    out = subprocess.run([sys.executable, "-c", harness], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "0", out.stdout + out.stderr


def test_an_out_of_range_max_gap_s_is_refused_in_the_converter_config():
    """The bound an Episode may declare is checked where the value is set (--set max_gap_s=...)."""
    from socnav_data.errors import ConfigError

    for bad in (1e300, float("nan"), 0.0):
        with pytest.raises(ConfigError, match="max_gap_s"):
            replace(presets()["scand_spot"], max_gap_s=bad)


def test_header_only_frame_checks_still_refuse_what_the_header_shows(tmp_path, episodes_dir):
    from socnav_data.errors import ConfigError

    ep = _copy(episodes_dir, tmp_path)
    idx, _ = _anchor_frame(ep)
    (ep / "frames" / f"{idx:06d}.jpg").write_bytes(b"")
    stats = BuildStats()
    recs = list(samples_of(read_episode(ep), SampleSpec(frame_check="header"), "train", stats))
    assert recs and stats.dropped["bad_frame"] == 1
    with pytest.raises(ConfigError, match="frame_check"):
        SampleSpec(frame_check="none")
