"""The build_samples stage: contract (validates, rerun skipped, overwrite identical, resume), failures."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pipelines import build_samples
from pipelines._stage import partial_dir
from pipelines._units import scan_episodes
from socnav_data.card import dataset_card
from socnav_data.errors import ConfigError, OutputExistsError
from socnav_data.manifest import read_manifest
from socnav_data.samples import SampleSpec
from socnav_data.splits import SplitSpec
from socnav_data.synthetic import make_episode
from socnav_data.validate import validate

from .conftest import SHORT_WALK

CFG = build_samples.PRESETS["small"]


def _tree_bytes(root: Path) -> dict[str, bytes]:
    """Every file's bytes; the card's with the folder's name taken out (it names the folder in its title
    and loading snippets: the one thing that may differ between two folders of the same data)."""
    out = {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}
    if "README.md" in out:
        assert out["README.md"] == dataset_card(root, read_manifest(root)).encode()  # the card of these shards
        out["README.md"] = dataset_card(root, read_manifest(root), name="<folder>").encode()
    return out


def test_output_validates_and_counts_agree(tmp_path, episodes_dir):
    res = build_samples.run(CFG, [episodes_dir], tmp_path / "out", progress=False)
    assert not res.skipped and res.counts["total"] > 0
    report = validate(tmp_path / "out", progress=False)
    assert report.ok, report.problems
    assert report.samples == res.counts["total"]
    m = read_manifest(tmp_path / "out")
    assert sum(f["samples"] for f in m["files"]) == m["counts"]["total"]
    assert all(f["samples"] <= 40 for f in m["files"]) and len(m["files"]) >= 2
    # Episodes of one recording share a split, recorded in the manifest.
    assert set(m["splits"]) == {"rec_a", "rec_b"}
    assert not partial_dir(tmp_path / "out").exists()


def test_rerun_is_skipped_and_overwrite_gives_identical_bytes(tmp_path, episodes_dir):
    out = tmp_path / "out"
    build_samples.run(CFG, [episodes_dir], out, progress=False)
    before = _tree_bytes(out)
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("*.parquet")}
    again = build_samples.run(CFG, [episodes_dir], out, progress=False)
    assert again.skipped and "up to date" in again.summary
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.parquet")} == mtimes
    rebuilt = build_samples.run(CFG, [episodes_dir], out, overwrite=True, progress=False)
    assert not rebuilt.skipped
    assert _tree_bytes(out) == before  # manifest included: no clock times, no absolute paths


def test_same_bytes_with_a_process_pool(tmp_path, episodes_dir):
    build_samples.run(CFG, [episodes_dir], tmp_path / "one", progress=False)
    build_samples.run(CFG, [episodes_dir], tmp_path / "two", workers=2, progress=False)
    assert _tree_bytes(tmp_path / "one") == _tree_bytes(tmp_path / "two")


def test_other_config_needs_overwrite(tmp_path, episodes_dir):
    out = tmp_path / "out"
    build_samples.run(CFG, [episodes_dir], out, progress=False)
    other = replace(CFG, samples=replace(SampleSpec(), sample_rate_hz=2.0))
    with pytest.raises(OutputExistsError, match="other config"):
        build_samples.run(other, [episodes_dir], out, progress=False)
    res = build_samples.run(other, [episodes_dir], out, overwrite=True, progress=False)
    assert res.counts["total"] > build_samples.run(CFG, [episodes_dir], tmp_path / "o2", progress=False).counts["total"]


def test_bad_episode_is_skipped_with_a_reason(tmp_path, episodes_dir):
    eps = tmp_path / "eps"
    shutil.copytree(episodes_dir, eps)
    (eps / "walk_a1" / "poses.npz").write_bytes(b"truncated")
    res = build_samples.run(CFG, [eps], tmp_path / "out", progress=False)
    skipped = res.manifest["skipped"]
    assert [s["item"] for s in skipped] == ["walk_a1"]
    assert skipped[0]["code"] == "bad_episode" and skipped[0]["reason"].startswith("walk_a1/poses.npz: ")
    assert str(tmp_path) not in json.dumps(res.manifest)  # no absolute paths: same bytes wherever it ran
    assert set(res.manifest["stats"]["samples_per_episode"]) == {"walk_a0", "walk_b0"}
    assert validate(tmp_path / "out", progress=False).ok


def test_resume_reuses_finished_units_and_ignores_debris(tmp_path, episodes_dir):
    clean = tmp_path / "clean"
    build_samples.run(CFG, [episodes_dir], clean, progress=False)
    out = tmp_path / "out"
    # What a run killed mid-way leaves: one finished unit, a half-written unit, a half-written shard.
    staging = partial_dir(out)
    chash = build_samples.config_hash(CFG)
    entries, _ = scan_episodes([episodes_dir])
    units = staging / "_units" / chash[:16]
    e = entries[0]
    unit = build_samples._Unit(str(e["dir"]), str(units / f"{e['id']}-{e['sha256'][:16]}.parquet"), "train",
                               CFG.samples, CFG.row_group_rows, CFG.poses)
    build_samples._build_unit(unit)
    # A unit whose stats say done but whose file is damaged (a crash before the data reached disk).
    e2 = entries[2]
    damaged = units / f"{e2['id']}-{e2['sha256'][:16]}.parquet"
    damaged.write_bytes(b"PAR1")
    damaged.with_suffix(".json").write_text('{"samples": 12}')
    (units / ".walk_a1-x.parquet.tmp").write_bytes(b"PAR1 half")
    (staging / "sim").mkdir(parents=True)
    (staging / "sim" / ".train-00000.parquet.tmp").write_bytes(b"PAR1 half")
    (staging / "sim" / "train-00099.parquet").write_bytes(b"from a run with another config")
    res = build_samples.run(CFG, [episodes_dir], out, progress=False)
    assert res.resumed == 1
    assert _tree_bytes(out) == _tree_bytes(clean)
    assert not staging.exists()


def test_killed_run_leaves_nothing_that_looks_complete_and_rerun_finishes(tmp_path):
    eps = tmp_path / "eps"
    eps.mkdir()
    for i in range(10):
        make_episode(eps, f"walk_{i:02d}", seed=i, spec=SHORT_WALK, recording_id=f"rec_{i}")
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "cli.main", "build-samples", str(eps), "--out", str(out), "--preset", "small", "-q"]
    proc = subprocess.Popen(cmd, cwd=Path(__file__).resolve().parents[1])
    units = partial_dir(out) / "_units"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not list(units.rglob("*.json")):
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "_manifest.json").exists()
    # Nothing with a final shard name exists outside the staging folder.
    assert not out.exists() or not list(out.rglob("*.parquet"))
    res = build_samples.run(build_samples.PRESETS["small"], [eps], out, progress=False)
    assert validate(out, progress=False).ok
    clean = build_samples.run(build_samples.PRESETS["small"], [eps], tmp_path / "clean", progress=False)
    assert res.counts == clean.counts
    assert _tree_bytes(out) == _tree_bytes(tmp_path / "clean")


def test_split_follows_recordings_not_episodes(tmp_path, episodes_dir):
    res = build_samples.run(CFG, [episodes_dir], tmp_path / "out", progress=False)
    m = res.manifest
    for f in m["files"]:
        assert f["path"].startswith(f"sim/{f['split']}-")
    # walk_a0 and walk_a1 share rec_a; all their rows carry one split.
    import pyarrow.parquet as pq

    splits = {}
    for f in m["files"]:
        t = pq.read_table(tmp_path / "out" / f["path"], columns=["recording_id", "split"]).to_pylist()
        for row in t:
            splits.setdefault(row["recording_id"], set()).add(row["split"])
    assert all(len(s) == 1 for s in splits.values())
    assert splits["rec_a"] == {m["splits"]["rec_a"]}


@pytest.mark.parametrize(
    "change, field",
    [
        (lambda c: replace(c, samples=replace(c.samples, history=4)), "samples.history/future"),
        (lambda c: replace(c, row_group_rows=0), "rows_per_file/row_group_rows"),
        (lambda c: replace(c, samples=replace(c.samples, goal_min_m=60.0)), "samples.goal_min_m/goal_max_m"),
    ],
)
def test_config_errors_name_the_field(change, field):
    with pytest.raises(ConfigError) as info:
        change(CFG)
    assert info.value.field == field


def test_no_episodes_is_an_error_that_says_what_to_do(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(Exception, match="no readable Episode"):
        build_samples.run(CFG, [tmp_path / "empty"], tmp_path / "out", progress=False)


def test_stationary_and_frame_times_survive_into_shards(tmp_path, episodes_dir):
    import pyarrow.parquet as pq

    res = build_samples.run(CFG, [episodes_dir], tmp_path / "out", progress=False)
    assert res.counts["by_tag"].get("stationary", 0) > 0
    from socnav_data.episode import read_episode

    ep = read_episode(episodes_dir / "walk_a0")
    rows = [r for f in res.manifest["files"]
            for r in pq.read_table(tmp_path / "out" / f["path"], columns=["key", "history_stamp_ns", "history_mask"]).to_pylist()
            if r["key"].startswith("walk_a0/")]
    frame_times = set(ep.frame_stamp_ns.tolist())
    for r in rows:
        for stamp, ok in zip(r["history_stamp_ns"], r["history_mask"], strict=True):
            assert not ok or stamp in frame_times
    assert np.all(np.diff([r["history_stamp_ns"][-1] for r in rows]) > 0)


def test_goal_policy_must_be_known():
    with pytest.raises(ConfigError, match="goal_policy"):
        replace(CFG, samples=replace(CFG.samples, goal_policy="nearest"))
    assert build_samples.PRESETS["citywalker"].samples.goal_policy == "time_ahead"


def test_an_empty_split_is_reported(tmp_path, episodes_dir):
    cfg = replace(CFG, splits=SplitSpec(0.5, 0.5, 0.0, seed=0))
    res = build_samples.run(cfg, [episodes_dir], tmp_path / "out", progress=False)
    assert set(res.manifest["splits"].values()) == {"train"}  # seed 0 puts both recordings in train
    assert res.manifest["stats"]["empty_splits"] == ["val"]
    assert "no recording in val" in res.summary
