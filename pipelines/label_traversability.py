"""Stage `label_traversability`: rendered sim Episodes -> auto traversability polygons -> `cog_traversability` shards.

    run(cfg, [episodes_dir, ...], out_dir) -> StageResult

The renderer (`socnav render`) writes a class-id map beside every frame (`classes/{i:06d}.png`). Here,
every `frame_stride`-th frame of each Episode becomes one row of schema `sample.traversability.v1`: the
frame's JPEG as stored, and the socially traversable region connected to the camera's viewpoint as
coarse polygons (`sim.traversability.auto_label`: the paper's appendix A.2 protocol), with the IoU of the
polygons' pixels against the class map. Per Episode (one unit of work, resumable) a unit file; then per
split the units, in Episode-id order, are streamed into `cog_traversability/{split}-NNNNN.parquet`.
Splits are by recording (`render --set split_unit=scene`: the scene), seeded. Frames with no walkable
ground in view or polygons below `min_iou` are counted drops; an Episode without class maps is a skip.
Same Episodes and config give byte-identical shards.
"""

from __future__ import annotations

import logging
import shutil
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from socnav_data.config import PositiveInt, Share
from socnav_data.episode import read_episode
from socnav_data.errors import EpisodeError, NoSamplesError, SocnavError
from socnav_data.io.images import decode_png_ids
from socnav_data.io.shards import read_rows, write_rows_streaming
from socnav_data.manifest import config_dict, inputs_digest, write_json_atomic, write_manifest
from socnav_data.plots import polygon_sheet
from socnav_data.sim.traversability import PolygonSpec, auto_label
from socnav_data.splits import SPLITS, SplitSpec, assign_splits

from ._stage import StageResult, commit_output, config_hash, existing_output, guarded_output, partial_dir
from ._units import merge_units, run_units, scan_episodes

STAGE = "label_traversability"
SCHEMA = "sample.traversability.v1"
FAMILY = "cog_traversability"
PICTURE = "_polygons.png"
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Config:
    """label_traversability parameters."""

    polygons: PolygonSpec = field(default_factory=PolygonSpec)
    frame_stride: PositiveInt = 5  # every 5th frame: 1 Hz of a 5 fps render (neighbouring frames look alike)
    min_iou: Share = 0.5  # polygons this far from the class map's region are dropped (low_iou), not written
    splits: SplitSpec = field(default_factory=SplitSpec)
    rows_per_file: PositiveInt = 1000
    row_group_rows: PositiveInt = 100


PRESETS: dict[str, Config] = {
    "default": Config(),
    "all": Config(frame_stride=1),
    "small": Config(rows_per_file=40, row_group_rows=10),
}


@dataclass(frozen=True)
class _Unit:
    episode_dir: str
    out_path: str
    split: str
    cfg: Config


def label_episode(unit: _Unit) -> dict[str, Any]:
    """Worker: one Episode's frames -> one unit Parquet file of traversability rows + its stats JSON."""
    ep = read_episode(Path(unit.episode_dir))
    classes_dir = ep.root / "classes"
    if not classes_dir.is_dir():
        raise EpisodeError(classes_dir, None, "no class-id maps: this Episode was not rendered by socnav render",
                           "auto traversability labels need the renderer's classes/ folder")
    cfg = unit.cfg
    dropped: Counter[str] = Counter()
    ious: list[float] = []
    polys = 0

    def rows():
        nonlocal polys
        m = ep.meta
        for i in range(0, len(ep.frame_stamp_ns), cfg.frame_stride):
            path = classes_dir / f"{i:06d}.png"
            if not path.is_file():
                dropped["class_map_missing"] += 1
                continue
            ids = decode_png_ids(path.read_bytes(), str(path))
            if ids.shape != (m.camera.height, m.camera.width):
                raise EpisodeError(path, None, f"class map is {ids.shape[1]}x{ids.shape[0]}, the camera "
                                   f"{m.camera.width}x{m.camera.height}", "render the Episode again")
            label = auto_label(ids, cfg.polygons)
            if label.reason:
                dropped[label.reason] += 1
                continue
            if label.iou < cfg.min_iou:
                dropped["low_iou"] += 1
                continue
            ious.append(label.iou)
            polys += len(label.polygons)
            yield {
                "key": f"{m.id}/{i:06d}", "family": FAMILY, "dataset": m.dataset, "split": unit.split,
                "recording_id": m.recording_id, "source_id": m.id, "source_frame_index": i,
                "source_stamp_ns": int(ep.frame_stamp_ns[i]), "image_width": m.camera.width,
                "image_height": m.camera.height,
                "polygon_label": [p.label for p in label.polygons],
                "polygon_xy_px": [np.round(p.xy_px, 2).tolist() for p in label.polygons],
                "label_source": "auto_render", "mask_iou": round(float(label.iou), 5),
                "image_jpeg": ep.checked_frame(i, decode=False),
            }

    out = Path(unit.out_path)
    n = write_rows_streaming(out, rows(), SCHEMA, cfg.row_group_rows)
    info = {"episode_id": ep.meta.id, "dataset": ep.meta.dataset, "recording_id": ep.meta.recording_id,
            "split": unit.split, "samples": n, "polygons": polys, "dropped": dict(sorted(dropped.items())),
            "iou_sum": float(np.sum(ious)), "iou_min": float(min(ious)) if ious else None}
    write_json_atomic(out.with_suffix(".json"), info)
    return info


def run(cfg: Config, inputs: list[Path], out_dir: Path, *, overwrite: bool = False, workers: int = 1,
        progress: bool = True, verify: bool = False) -> StageResult:
    """Write `cog_traversability` shards from rendered Episodes (folders of them); `out_dir` is locked."""
    out_dir = Path(out_dir)
    with guarded_output(out_dir, inputs):
        return _run(cfg, [Path(p) for p in inputs], out_dir, overwrite, workers, progress, verify)


def _run(cfg: Config, inputs: list[Path], out_dir: Path, overwrite: bool, workers: int, progress: bool,
         verify: bool) -> StageResult:
    entries, skipped = scan_episodes(inputs)
    inputs_list = [{"id": e["id"], "sha256": e["sha256"]} for e in entries]
    digest = inputs_digest(inputs_list)
    chash = config_hash(cfg)
    done = existing_output(out_dir, chash, digest, overwrite, stage=STAGE, verify=verify)
    if done is not None:
        return StageResult(STAGE, out_dir, True, done["counts"], _summary(done, skipped=True), done)
    if not entries:
        raise SocnavError(out_dir, None, f"no readable Episode under {', '.join(map(str, inputs))}",
                          "point socnav traversability at the output of socnav render")
    splits = assign_splits((e["recording_id"] for e in entries), cfg.splits)
    staging = partial_dir(out_dir)
    units_dir = staging / "_units" / chash[:16]
    units_dir.mkdir(parents=True, exist_ok=True)
    infos, unit_skips, reused = run_units(label_episode, entries, units_dir,
                                          lambda e, path: _Unit(str(e["dir"]), str(path), splits[e["recording_id"]], cfg),
                                          workers=workers, progress=progress)
    skipped += unit_skips
    labelled = [e for e in entries if infos.get(e["id"], {}).get("samples")]
    groups = [((FAMILY, split), [e for e in labelled if infos[e["id"]]["split"] == split]) for split in SPLITS]
    files = merge_units([g for g in groups if g[1]], units_dir, staging, SCHEMA, cfg.rows_per_file, cfg.row_group_rows)
    manifest = _manifest(cfg, chash, inputs_list, digest, files, infos, splits, skipped)
    if manifest["counts"]["total"] == 0:
        shutil.rmtree(staging, ignore_errors=True)
        causes = Counter(manifest["stats"]["dropped"]) + Counter(s["code"] for s in skipped)
        raise NoSamplesError(None, None, f"no labelled frame from {len(entries)} Episode(s): "
                             + (", ".join(f"{k}={v}" for k, v in causes.most_common()) or "no frames"),
                             "render with class maps (the default), or lower min_iou")
    shutil.rmtree(staging / "_units")
    _picture(staging, files)
    write_manifest(staging, manifest)
    commit_output(staging, out_dir)
    summary = _summary(manifest)
    log.info(summary)
    return StageResult(STAGE, out_dir, False, manifest["counts"], summary, manifest, reused)


def _picture(staging: Path, files: list[dict[str, Any]], n: int = 6) -> None:
    """`_polygons.png`: `n` labelled images spread over the first shard, polygons drawn on them."""
    first = staging / files[0]["path"]
    step = max(1, files[0]["samples"] // n)
    polygon_sheet(read_rows(first, list(range(0, files[0]["samples"], step))[:n]), staging / PICTURE)


def _manifest(cfg, chash, inputs_list, digest, files, infos, splits, skipped) -> dict[str, Any]:
    by: dict[str, Counter[str]] = {k: Counter() for k in ("by_family", "by_dataset", "by_split")}
    dropped: Counter[str] = Counter()
    rows = polys = 0
    iou_sum, iou_min = 0.0, None
    for info in infos.values():
        by["by_family"][FAMILY] += info["samples"]
        by["by_dataset"][info["dataset"]] += info["samples"]
        by["by_split"][info["split"]] += info["samples"]
        dropped.update(info["dropped"])
        rows += info["samples"]
        polys += info["polygons"]
        iou_sum += info["iou_sum"]
        if info["iou_min"] is not None:
            iou_min = info["iou_min"] if iou_min is None else min(iou_min, info["iou_min"])
    counts: dict[str, Any] = {"total": sum(f["samples"] for f in files)}
    counts.update({k: dict(sorted(v.items())) for k, v in by.items() if v})
    return {
        "stage": STAGE, "kind": SCHEMA, "config": config_dict(cfg), "config_hash": chash, "inputs": inputs_list,
        "inputs_digest": digest, "files": files, "counts": counts,
        "splits": splits, "skipped": sorted(skipped, key=lambda s: s["item"]),
        "stats": {"episodes": len(infos), "polygons": polys, "polygons_per_image": round(polys / rows, 3) if rows else 0.0,
                  "mask_iou_mean": round(iou_sum / rows, 4) if rows else None,
                  "mask_iou_min": round(iou_min, 4) if iou_min is not None else None,
                  "dropped": dict(sorted(dropped.items()))},
    }


def _summary(manifest: dict[str, Any], skipped: bool = False) -> str:
    c, st = manifest["counts"], manifest["stats"]
    head = "label_traversability (up to date)" if skipped else "label_traversability"
    splits = " ".join(f"{k}={v}" for k, v in c.get("by_split", {}).items())
    drops = " ".join(f"{k}={v}" for k, v in st["dropped"].items()) or "none"
    return (f"{head}: images={c['total']} {splits} polygons={st['polygons']} ({st['polygons_per_image']}/image) "
            f"mask IoU mean={st['mask_iou_mean']} min={st['mask_iou_min']} dropped: {drops} "
            f"skipped={len(manifest['skipped'])}")
