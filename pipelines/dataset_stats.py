"""Stage `dataset_stats` (`socnav stats DATASET`): a point-goal samples folder -> `stats.json` beside its manifest.

    run(dataset_dir, *, seed=0, image_samples=256) -> StageResult

Per numeric feature, per family and overall: count, mean, std, min, max and quantiles (exact moments and a
DDSketch, mergeable across shards; `socnav_data.stats` says how), tag and scenario-category counts and
shares, and per-channel image mean/std of a seeded subsample of o_t frames. A rerun is skipped while
`stats.json` covers exactly the shards the manifest lists, with the same settings; `overwrite` recomputes.
The same shards give byte-identical `stats.json`.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from socnav_data.stats import ALPHA, STATS_NAME, compute_stats, current_stats, samples_manifest, write_stats

from ._stage import StageResult

STAGE = "dataset_stats"
log = logging.getLogger(__name__)


def run(dataset_dir: Path, *, seed: int = 0, image_samples: int = 256, overwrite: bool = False,
        progress: bool = True) -> StageResult:
    """Compute and write `dataset_dir/stats.json`.

    Args:
        dataset_dir: a build-samples output (its `_manifest.json` has kind sample.point_goal.*).
        seed: seeds the image subsample (which rows' o_t frames are decoded).
        image_samples: rows per family whose o_t frame is decoded for the image statistics (0: none).
        overwrite: recompute even when `stats.json` is up to date.

    Returns:
        StageResult (out_dir = dataset_dir) with counts rows, files, image_frames and by_family.
        Raises `SocnavError` for a folder that is not a point-goal samples dataset (see `compute_stats`).
    """
    dataset_dir = Path(dataset_dir)
    log.info("dataset_stats config: %s", json.dumps({"seed": seed, "image_samples": image_samples, "alpha": ALPHA}))
    samples_manifest(dataset_dir)  # refuse another kind of folder before anything else
    if not overwrite and (current := current_stats(dataset_dir, seed=seed, image_samples=image_samples)) is not None:
        return StageResult(STAGE, dataset_dir, True, _counts(current), _summary(dataset_dir, current, skipped=True))
    stats = compute_stats(dataset_dir, seed=seed, image_samples=image_samples, progress=progress)
    write_stats(dataset_dir, stats)
    summary = _summary(dataset_dir, stats)
    log.info(summary)
    return StageResult(STAGE, dataset_dir, False, _counts(stats), summary)


def _counts(stats: dict) -> dict:
    return {"rows": stats["rows"]["all"], "files": len(stats["files"]), "by_family": stats["rows"]["by_family"],
            "image_frames": stats["images"]["all"]["frames"]}


def _summary(dataset_dir: Path, stats: dict, skipped: bool = False) -> str:
    fam = " ".join(f"{k}={v}" for k, v in stats["rows"]["by_family"].items())
    head = f"{STAGE} (up to date)" if skipped else STAGE
    return (f"{head}: rows={stats['rows']['all']} {fam} files={len(stats['files'])} features={len(stats['features'])} "
            f"image_frames={stats['images']['all']['frames']} -> {dataset_dir / STATS_NAME}")
