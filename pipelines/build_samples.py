"""Stage `build_samples`: Episodes -> point-goal samples -> sharded, validated Parquet.

    run(cfg, [episodes_dir, ...], out_dir) -> StageResult

Per episode (one unit of work, resumable): read, cut samples, write `_units/<episode>.parquet`.
Then per (family, split): units in episode-id order are streamed into `{family}/{split}-NNNNN.parquet`
of `rows_per_file` rows. Same episodes and config give byte-identical shards.
"""

from __future__ import annotations

import json
import logging
import shutil
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from socnav_data.card import write_card
from socnav_data.config import PositiveInt, raise_problems
from socnav_data.episode import read_episode
from socnav_data.errors import NoSamplesError, SocnavError
from socnav_data.io.shards import write_rows_streaming
from socnav_data.manifest import config_dict, inputs_digest, write_json_atomic, write_manifest
from socnav_data.pose_checks import PoseChecks, drop_across_jumps, pose_jump_spans
from socnav_data.samples import GOAL_POLICIES, LAYOUTS, SAMPLE_SCHEMA, BuildStats, SampleSpec, build_samples
from socnav_data.schemas import load_schema
from socnav_data.splits import SPLITS, SplitSpec, assign_splits
from socnav_data.stats import compute_stats, write_stats

from ._stage import StageResult, commit_output, config_hash, existing_output, guarded_output, partial_dir
from ._units import merge_units, run_units, scan_episodes

STAGE = "build_samples"
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Config:
    """build_samples parameters (paths are arguments of `run`, not config)."""

    samples: SampleSpec = field(default_factory=SampleSpec)
    splits: SplitSpec = field(default_factory=SplitSpec)
    poses: PoseChecks = field(default_factory=PoseChecks)
    rows_per_file: PositiveInt = 1000
    row_group_rows: PositiveInt = 100
    # "frames_once" (sample.point_goal.v2): each frame stored once per row group, the samples index it;
    # "per_sample" (v1): six JPEG columns in every row (what per-row image tools such as Hugging Face's
    # `Image()` feature want), ~5x the bytes. bench/shards.py measures both.
    layout: Literal["frames_once", "per_sample"] = "frames_once"

    @property
    def schema(self) -> str:
        """The schema of the shards this config writes."""
        return LAYOUTS[self.layout]

    def __post_init__(self) -> None:
        schema = load_schema(SAMPLE_SCHEMA)
        s = self.samples
        checks = [
            (self.layout in LAYOUTS, "layout", f"'{self.layout}' is not one of {sorted(LAYOUTS)}"),
            (s.history + 1 == schema["x-history"] and s.future == schema["x-future"], "samples.history/future",
             f"{SAMPLE_SCHEMA} holds {schema['x-history']} observations and {schema['x-future']} waypoints "
             "(other horizons need a new sample schema version)"),
            (1 <= self.row_group_rows <= self.rows_per_file, "rows_per_file/row_group_rows",
             "need 1 <= row_group_rows <= rows_per_file"),
            (0 < s.sample_rate_hz <= 1000 and 0.001 <= s.step_s <= 3600, "samples.sample_rate_hz/step_s",
             "need 0 < sample_rate_hz <= 1000 and 1 ms <= step_s <= 1 h"),
            (0 <= s.goal_min_m <= s.goal_max_m, "samples.goal_min_m/goal_max_m", "need 0 <= goal_min_m <= goal_max_m"),
            (0 <= s.goal_min_s <= s.goal_max_s, "samples.goal_min_s/goal_max_s", "need 0 <= goal_min_s <= goal_max_s"),
            (s.goal_policy in GOAL_POLICIES, "samples.goal_policy", f"'{s.goal_policy}' is not one of {GOAL_POLICIES}"),
            (s.seed >= 0 and self.splits.seed >= 0, "samples.seed/splits.seed", "seeds must be non-negative integers"),
            (0 <= s.arrived_share <= 1, "samples.arrived_share", "must lie in [0, 1]"),
        ]
        raise_problems([(name, why) for ok, name, why in checks if not ok])


PRESETS: dict[str, Config] = {
    "default": Config(),
    # Two anchors per second: twice the samples from the same episodes (overlapping windows).
    "dense": Config(samples=replace(SampleSpec(), sample_rate_hz=2.0)),
    # Small files, for demos and tests: several shards and row groups even from little data.
    "small": Config(rows_per_file=40, row_group_rows=10),
    # CityWalker's goal: a pose 5-50 s ahead on the same trajectory (its "next 50 poses" at 1 Hz).
    "citywalker": Config(samples=replace(SampleSpec(), goal_policy="time_ahead", goal_min_s=5.0, goal_max_s=50.0)),
}


@dataclass(frozen=True)
class _Unit:
    episode_dir: str
    out_path: str
    split: str
    spec: SampleSpec
    row_group_rows: int
    checks: PoseChecks
    schema: str = SAMPLE_SCHEMA


def _build_unit(unit: _Unit) -> dict[str, Any]:
    """Worker: one episode -> one unit Parquet file + its stats JSON (both atomic)."""
    ep = read_episode(Path(unit.episode_dir))
    jumps = pose_jump_spans(ep, unit.checks)
    stats = BuildStats()
    tags: Counter[str] = Counter()

    def rows():
        for rec in drop_across_jumps(build_samples(ep, unit.spec, unit.split, stats), jumps, unit.checks,
                                     stats.dropped):
            tags.update(rec["tags"])
            yield rec

    out = Path(unit.out_path)
    n = write_rows_streaming(out, rows(), unit.schema, unit.row_group_rows)
    info = {
        "episode_id": ep.meta.id,
        "family": ep.meta.family,
        "dataset": ep.meta.dataset,
        "recording_id": ep.meta.recording_id,
        "split": unit.split,
        "samples": n,
        "anchors": stats.anchors,
        "dropped": dict(sorted(stats.dropped.items())),
        "tags": dict(sorted(tags.items())),
        # Provenance for the manifest's inputs (and so the dataset card and report).
        "license": ep.meta.source.get("license") if isinstance(ep.meta.source, dict) else None,
        "scale": _scale_record(ep.meta.scale),
    }
    write_json_atomic(out.with_suffix(".json"), info)
    return info


def _scale_record(scale: Any) -> dict[str, Any]:
    """An Episode's scale record as the manifest lists it per input (the report's scale table)."""
    return {"method": scale.method, "metres_per_unit": scale.metres_per_unit, "confidence": scale.confidence,
            "uncertainty_rel": scale.uncertainty_rel,
            "checks": [{"method": c.method, "metres_per_unit": c.metres_per_unit, "agrees": c.agrees} for c in scale.checks]}


def run(
    cfg: Config,
    inputs: list[Path],
    out_dir: Path,
    *,
    overwrite: bool = False,
    workers: int = 1,
    progress: bool = True,
    verify: bool = False,
) -> StageResult:
    """Build point-goal shards from Episode folders.

    Args:
        cfg: stage config.
        inputs: Episode folders, or folders holding them.
        out_dir: dataset folder to create (shards + `_manifest.json`); locked for the run.
        overwrite: rebuild over an existing output built with another config or inputs.
        workers: processes for per-episode work (1 = in-process).
        verify: the up-to-date check compares each listed file's sha256 too (not only its size).

    Returns:
        StageResult with counts by family, dataset, split and tag.
    """
    out_dir = Path(out_dir)
    with guarded_output(out_dir, inputs):
        return _run(cfg, [Path(p) for p in inputs], out_dir, overwrite, workers, progress, verify)


def _run(cfg: Config, inputs: list[Path], out_dir: Path, overwrite: bool, workers: int, progress: bool,
         verify: bool) -> StageResult:
    log.info("build_samples config: %s", json.dumps(config_dict(cfg), sort_keys=True))
    entries, skipped = scan_episodes(inputs)
    inputs_list = [{"id": e["id"], "sha256": e["sha256"]} for e in entries]
    digest = inputs_digest(inputs_list)
    chash = config_hash(cfg)
    done = existing_output(out_dir, chash, digest, overwrite, stage=STAGE, verify=verify)
    if done is not None:
        return StageResult(STAGE, out_dir, True, done["counts"], _summary(done, skipped=True), done)
    if not entries:
        raise SocnavError(out_dir, None, f"no readable Episode under {', '.join(map(str, inputs))}",
                          "point build-samples at Episode folders (holding episode.json)")

    splits = assign_splits((e["recording_id"] for e in entries), cfg.splits)
    staging = partial_dir(out_dir)
    units_dir = staging / "_units" / chash[:16]
    units_dir.mkdir(parents=True, exist_ok=True)

    def unit(e: dict[str, Any], path: Path) -> _Unit:
        return _Unit(str(e["dir"]), str(path), splits[e["recording_id"]], cfg.samples, cfg.row_group_rows, cfg.poses,
                     cfg.schema)

    infos, unit_skips, reused = run_units(_build_unit, entries, units_dir, unit, workers=workers, progress=progress)
    skipped += unit_skips
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for e in entries:
        info = infos.get(e["id"])
        if info and info["samples"] > 0:
            groups.setdefault((info["family"], info["split"]), []).append(e)
    files = merge_units(sorted(groups.items()), units_dir, staging, cfg.schema, cfg.rows_per_file, cfg.row_group_rows)
    manifest = _manifest(cfg, chash, inputs_list, digest, files, infos, splits, skipped)
    if manifest["counts"]["total"] == 0:
        shutil.rmtree(staging, ignore_errors=True)  # an empty dataset is refused, never written
        raise _no_samples(len(entries), manifest)
    if manifest["stats"]["empty_splits"]:
        log.warning("split(s) %s got no samples (%d recordings); set splits.seed or the shares",
                    ", ".join(manifest["stats"]["empty_splits"]), len(splits))
    shutil.rmtree(staging / "_units")
    write_manifest(staging, manifest)
    # Beside the manifest, committed with it: statistics (mergeable; the trainer's normalisation) and the card.
    write_stats(staging, compute_stats(staging, progress=progress))
    write_card(staging, name=out_dir.name)
    commit_output(staging, out_dir)
    summary = _summary(manifest)
    log.info(summary)
    return StageResult(STAGE, out_dir, False, manifest["counts"], summary, manifest, reused)


# What to do about each reason a run can end with no sample (drop reasons of samples.py and skip codes).
NO_SAMPLE_HINTS = {
    "episode_without_frames": "the Episodes have no frames (odometry only): convert the logs with an image topic",
    "short_future": "the Episodes are shorter than the future horizon (samples.future x samples.step_s)",
    "no_pose_at_anchor": "no pose near the frames: check that poses and frames share one clock (stamp_ns)",
    "pose_jump": "every sample spans a pose jump: check the poses, or raise poses.max_speed_mps",
    "zero_motion": "the Episodes never move",
    "bad_episode": "the Episode folders are malformed: see the skipped items (-v)",
    "bad_frame": "frames are damaged or not JPEG: convert the source again",
    "frame_size_mismatch": "frames differ in size from episode.json's camera",
    "frame_outside_episode": "frames are symlinks leading out of the Episode folder: copy the files in",
    "anchor_frame_refused": "the frames at the anchors were refused (see bad_frame and friends)",
}


def _no_samples(episodes: int, manifest: dict[str, Any]) -> NoSamplesError:
    """The error of a run that gave no sample, naming its causes by count (drops and skips)."""
    causes: Counter[str] = Counter(manifest["stats"]["dropped"])
    causes.update(s["code"] for s in manifest["skipped"])
    listing = ", ".join(f"{k}={v}" for k, v in causes.most_common()) or "no anchor at all (frames too sparse?)"
    hints = "; ".join(NO_SAMPLE_HINTS[k] for k, _ in causes.most_common() if k in NO_SAMPLE_HINTS)
    examples = "; ".join(s["reason"] for s in manifest["skipped"][:2])
    return NoSamplesError(None, None, f"no samples from {episodes} Episode(s): {listing}"
                          + (f" ({examples})" if examples else ""), hints or None)


def _manifest(cfg, chash, inputs_list, digest, files, infos, splits, skipped) -> dict[str, Any]:
    by: dict[str, Counter[str]] = {k: Counter() for k in ("by_family", "by_dataset", "by_split", "by_tag")}
    dropped: Counter[str] = Counter()
    anchors = 0
    for info in infos.values():
        by["by_family"][info["family"]] += info["samples"]
        by["by_dataset"][info["dataset"]] += info["samples"]
        by["by_split"][info["split"]] += info["samples"]
        by["by_tag"].update(info["tags"])
        dropped.update(info["dropped"])
        anchors += info["anchors"]
    counts: dict[str, Any] = {"total": sum(f["samples"] for f in files)}
    counts.update({k: dict(sorted(v.items())) for k, v in by.items()})
    # Each input with its provenance (the digest covers id and sha256 only); licences by dataset.
    described = []
    licenses: dict[str, set[str]] = {}
    for entry in inputs_list:
        info = infos.get(entry["id"], {})
        described.append({**entry, **{k: info[k] for k in ("dataset", "license", "scale") if info.get(k) is not None}})
        if info.get("license"):
            licenses.setdefault(info["dataset"], set()).add(info["license"])
    return {
        "stage": STAGE,
        "kind": cfg.schema,
        "config": config_dict(cfg),
        "config_hash": chash,
        "inputs": described,
        "inputs_digest": digest,
        "licenses": {ds: " AND ".join(sorted(ids)) for ds, ids in sorted(licenses.items())},
        "files": files,
        "counts": counts,
        "splits": splits,
        "skipped": sorted(skipped, key=lambda s: s["item"]),
        "stats": {
            "episodes": len(infos),
            "anchors": anchors,
            "dropped": dict(sorted(dropped.items())),
            "samples_per_episode": {k: infos[k]["samples"] for k in sorted(infos)},
            # A split with a share but no samples: no recording hashed into it, or its episodes failed.
            "empty_splits": [n for n in SPLITS if getattr(cfg.splits, n) > 0 and not counts["by_split"].get(n)],
        },
    }


def _summary(manifest: dict[str, Any], skipped: bool = False) -> str:
    c = manifest["counts"]
    splits = " ".join(f"{k}={v}" for k, v in c.get("by_split", {}).items())
    head = "build_samples (up to date)" if skipped else "build_samples"
    empty = manifest["stats"].get("empty_splits") or []
    note = f" (no recording in {', '.join(empty)}: set splits.seed or the shares)" if empty else ""
    return (
        f"{head}: samples={c['total']} episodes={manifest['stats']['episodes']} files={len(manifest['files'])} "
        f"{splits} skipped={len(manifest['skipped'])}{note}"
    )
