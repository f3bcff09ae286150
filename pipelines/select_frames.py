"""Stage `select_frames`: Episodes or samples datasets -> frames worth annotating, as an annotation task.

    run(cfg, [episodes_or_samples, ...], out_dir) -> StageResult

Every `frame_stride`-th frame of each Episode (or the o_t frame of every point-goal sample of a samples
dataset) is scored with cheap image statistics (and its depth map, where the Episode has `depth/`), then
filtered and spread over recordings and time (`socnav_data.cog.selection`: appendix A.2's automatic
filtering; every rejection counted by reason). The kept frames are written as a task the common
annotation tools open:

    images/{frame_id}.jpg    the frame's JPEG, bytes as stored
    labelme/{frame_id}.json  an empty LabelMe 5 file per image (`labelme OUT/images --output OUT/labelme
                             --labels OUT/labels.txt --nodata`)
    coco.json                COCO images (ids, file names, sizes) and the schema's labels as categories
                             (CVAT: create a task from images/ with these labels, import coco.json)
    labels.txt               the label names, one a line (LabelMe's --labels)
    frames.json              frame id -> Episode, recording, dataset, index, time, size (import-polygons
                             reads it back)
    _manifest.json           config, inputs, files, counts, rejections by reason

Frame ids are `{episode_id}_{index:06d}`. Same inputs and config give byte-identical files. Per-Episode
scoring runs on `workers` processes (one item an Episode or a shard file).

People annotate in `labelme/` (its manifest entry says `editable`): a rerun then reports the task up to
date, and a rerun with another config or inputs is refused (`UnsafeOutputError`, `overwrite` or not)
rather than rebuilding the folder over the annotations.
"""

from __future__ import annotations

import logging
import shutil
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from socnav_data.cog.selection import (
    Candidate,
    SelectSpec,
    categories,
    coco_record,
    frame_id,
    frame_stats,
    frames_index,
    labelme_record,
    rejection_counts,
    select,
)
from socnav_data.config import PositiveInt
from socnav_data.engine import run_items
from socnav_data.episode import read_episode
from socnav_data.errors import NoSamplesError, SocnavError, UnsafeOutputError
from socnav_data.io.images import ImageError
from socnav_data.io.jpeg import decode_rgb
from socnav_data.io.shards import iter_row_groups, row_jpegs, table_columns
from socnav_data.manifest import (
    MANIFEST_NAME,
    config_dict,
    inputs_digest,
    read_manifest,
    sha256_file,
    tree_digest,
    write_json_atomic,
    write_manifest,
    write_text_atomic,
)
from socnav_data.outputs import entry_size
from socnav_data.schemas import POINT_GOAL_KINDS

from ._stage import StageResult, commit_output, config_hash, existing_output, guarded_output, partial_dir
from ._units import relative, scan_episodes

STAGE = "select_frames"
KIND = "annotation_task.v1"  # not a shard kind: validate-tree checks the files the manifest lists
log = logging.getLogger(__name__)
_SAMPLE_COLUMNS = ["key", "episode_id", "recording_id", "dataset", "history_stamp_ns", "history_mask", "image_width",
                   "image_height"]


@dataclass(frozen=True)
class Config:
    """select_frames parameters."""

    select: SelectSpec = field(default_factory=SelectSpec)
    max_frames: PositiveInt = 100_000  # refuse to write a task larger than this (a config mistake, not a task)


PRESETS: dict[str, Config] = {
    "default": Config(),
    "small": Config(select=SelectSpec(max_per_recording=3, min_gap_s=3.0)),
}


@dataclass(frozen=True)
class _Item:
    kind: str  # "episode" | "samples"
    path: str
    spec: SelectSpec


def episode_candidates(item: _Item) -> list[Candidate]:
    """Worker: the candidates of one Episode (every `frame_stride`-th frame, scored)."""
    ep = read_episode(Path(item.path))
    m, spec = ep.meta, item.spec
    out = []
    for i in range(0, len(ep.frame_stamp_ns), spec.frame_stride):
        depth_path = ep.root / "depth" / f"{i:06d}.npy"
        try:
            rgb = decode_rgb(ep.checked_frame(i, decode=False), where=str(ep.frame_path(i)))
            depth = np.load(depth_path, allow_pickle=False) if depth_path.is_file() else None
            stats = frame_stats(rgb, spec, depth)
        except (SocnavError, OSError, ValueError):  # counted as `unreadable`, never lost silently
            stats = None
        out.append(Candidate(frame_id(m.id, i), m.id, m.recording_id, m.dataset, i, "frame", int(ep.frame_stamp_ns[i]),
                             m.camera.width, m.camera.height, ("episode", item.path, i), stats))
    return out


def shard_candidates(item: _Item) -> list[Candidate]:
    """Worker: the candidates of one point-goal shard file: each sample's o_t frame (history slot 5)."""
    out = []
    for g, table in enumerate(iter_row_groups(Path(item.path))):
        cols = table_columns(table)
        for r in range(table.num_rows):
            key = cols["key"][r]
            jpeg = row_jpegs(cols, r)[-1]
            stats = None
            if jpeg:
                try:
                    stats = frame_stats(decode_rgb(jpeg), item.spec)
                except ImageError:
                    pass
            anchor = int(key.rsplit("/", 1)[1])
            out.append(Candidate(frame_id(cols["episode_id"][r], anchor), cols["episode_id"][r], cols["recording_id"][r],
                                 cols["dataset"][r], anchor, "sample_anchor", int(cols["history_stamp_ns"][r][-1]),
                                 int(cols["image_width"][r]), int(cols["image_height"][r]),
                                 ("samples", item.path, g, r, key), stats))
    return out


def run(cfg: Config, inputs: list[Path], out_dir: Path, *, overwrite: bool = False, workers: int = 1,
        progress: bool = True, verify: bool = False) -> StageResult:
    """Write an annotation task of selected frames from Episodes and/or samples datasets into `out_dir`."""
    out_dir = Path(out_dir)
    with guarded_output(out_dir, inputs):
        return _run(cfg, [Path(p) for p in inputs], out_dir, overwrite, workers, progress, verify)


def _scan(inputs: list[Path]) -> tuple[list[tuple[str, _Item | str]], list[dict[str, str]], list[dict[str, str]]]:
    """(items [(id, kind-or-path)], inputs list for the manifest, skipped) of Episode folders and samples datasets."""
    ep_paths, items, listed = [], [], []
    for p in inputs:
        kind = None
        if (p / MANIFEST_NAME).is_file():
            try:
                kind = read_manifest(p).get("kind")
            except SocnavError:
                kind = None
        if kind in POINT_GOAL_KINDS:
            for f in sorted(read_manifest(p)["files"], key=lambda f: f["path"]):
                item_id = f"{p.name}/{f['path']}"
                items.append((item_id, ("samples", str(p / f["path"]))))
                listed.append({"id": f"samples:{item_id}", "sha256": f["sha256"]})
        else:
            ep_paths.append(p)
    skipped: list[dict[str, str]] = []
    if ep_paths:
        entries, skipped = scan_episodes(ep_paths)
        for e in entries:
            items.append((e["id"], ("episode", str(e["dir"]))))
            listed.append({"id": e["id"], "sha256": e["sha256"]})
    return items, listed, skipped


def _run(cfg: Config, inputs: list[Path], out_dir: Path, overwrite: bool, workers: int, progress: bool,
         verify: bool) -> StageResult:
    log.info("select_frames: %s", config_dict(cfg))
    items, inputs_list, skipped = _scan(inputs)
    digest = inputs_digest(inputs_list)
    chash = config_hash(cfg)
    annotated = _annotated(out_dir, chash, digest)
    if annotated is not None:
        return StageResult(STAGE, out_dir, True, annotated["counts"], _summary(annotated, skipped=True) + " (labelme/ "
                           "holds annotations)", annotated)
    done = existing_output(out_dir, chash, digest, overwrite, stage=STAGE, verify=verify)
    if done is not None:
        return StageResult(STAGE, out_dir, True, done["counts"], _summary(done, skipped=True), done)
    if not items:
        raise SocnavError(out_dir, None, f"no Episode or samples dataset under {', '.join(map(str, inputs))}",
                          "point select-frames at Episode folders (or folders of them) or a build-samples output")
    todo = [(item_id, _Item(kind, path, cfg.select)) for item_id, (kind, path) in items]
    fns = {"episode": episode_candidates, "samples": shard_candidates}
    cands: list[Candidate] = []
    dirs = {item_id: Path(path) for item_id, (_, path) in items}
    for kind in ("episode", "samples"):
        group = [t for t in todo if t[1].kind == kind]
        for res in run_items(fns[kind], group, workers=workers, desc=f"{kind}s", progress=progress):
            if res.ok:
                cands += res.value or []
            else:
                reason = relative(res.message, dirs[res.item_id])
                skipped.append({"item": res.item_id, "code": res.code, "reason": reason})
                log.warning("skipped %s: %s", res.item_id, reason)
    cands, dupes = _dedupe(cands)
    kept, rejected = select(cands, cfg.select)
    counts = rejection_counts(rejected) | ({"duplicate_frame": dupes} if dupes else {})
    if not cands and skipped:
        raise NoSamplesError(None, None, f"no readable input: {len(skipped)} item(s) skipped, e.g. "
                             f"{skipped[0]['item']} [{skipped[0]['code']}]: {skipped[0]['reason']}")
    if not kept:
        raise NoSamplesError(None, None, f"no frame kept of {len(cands)} candidate(s): "
                             + (", ".join(f"{k}={v}" for k, v in counts.items()) or "no frames"),
                             "relax the filters (--set select.max_sky_share=0.8, select.min_gap_s=0, ...)")
    if len(kept) > cfg.max_frames:
        raise SocnavError(out_dir, "max_frames", f"{len(kept)} frames selected, more than max_frames={cfg.max_frames}",
                          "lower select.max_per_recording or raise max_frames")
    staging = partial_dir(out_dir)
    if staging.exists():
        shutil.rmtree(staging)
    files = _write_task(staging, kept)
    manifest = _manifest(cfg, chash, inputs_list, digest, files, kept, cands, counts, skipped)
    write_manifest(staging, manifest)
    commit_output(staging, out_dir)
    summary = _summary(manifest)
    log.info(summary)
    return StageResult(STAGE, out_dir, False, manifest["counts"], summary, manifest)


def _annotated(out_dir: Path, chash: str, digest: str) -> dict[str, Any] | None:
    """An existing task whose labelme/ people have drawn in since this stage wrote it: its manifest when
    config and inputs match (up to date: nothing to do). Raises `UnsafeOutputError` when they do not, even
    with `overwrite`: rebuilding would delete the annotations. None when there is no such task."""
    try:
        manifest = read_manifest(out_dir)
    except SocnavError:
        return None  # no task here (or not one this stage wrote: existing_output decides)
    entry = next((f for f in manifest.get("files", []) if f["path"] == "labelme"), None)
    if manifest.get("stage") != STAGE or entry is None or not (out_dir / "labelme").is_dir() \
            or tree_digest(out_dir / "labelme") == entry["sha256"]:
        return None
    if manifest["config_hash"] == chash and manifest["inputs_digest"] == digest:
        return manifest
    raise UnsafeOutputError(out_dir / "labelme", None, "holds annotations drawn since select-frames wrote it: not "
                            "rebuilding the task over them, --overwrite or not",
                            f"import them first (socnav import-polygons {out_dir} --frames {out_dir} --out ...) and move "
                            "labelme/ out of the folder, or pick another --out")


def _dedupe(cands: list[Candidate]) -> tuple[list[Candidate], int]:
    """One candidate per frame id, and how many others had it (`duplicate_frame`): an Episode reached
    twice, or a samples dataset's anchor index equal to a frame index of the same Episode given as an
    Episode. The first by (frame id, source kind, source path) is kept."""
    seen: dict[str, Candidate] = {}
    for c in sorted(cands, key=lambda c: (c.frame_id, c.source[0], str(c.source[1]))):
        seen.setdefault(c.frame_id, c)
    return list(seen.values()), len(cands) - len(seen)


def _frame_bytes(kept: list[Candidate]) -> dict[str, bytes]:
    """The stored JPEG bytes of every kept frame (samples: re-read from their row groups, each once)."""
    out: dict[str, bytes] = {}
    by_group: dict[tuple[str, int], list[Candidate]] = {}
    for c in kept:
        if c.source[0] == "episode":
            out[c.frame_id] = (Path(c.source[1]) / "frames" / f"{c.source[2]:06d}.jpg").read_bytes()
        else:
            by_group.setdefault((c.source[1], c.source[2]), []).append(c)
    for (path, g), members in sorted(by_group.items()):
        table = next(t for k, t in enumerate(iter_row_groups(Path(path))) if k == g)
        cols = table_columns(table)
        for c in members:
            out[c.frame_id] = row_jpegs(cols, c.source[3])[-1] or b""
    return out


def _write_task(staging: Path, kept: list[Candidate]) -> list[dict[str, Any]]:
    """images/, labelme/, coco.json, labels.txt, frames.json in `staging`; their manifest file records."""
    (staging / "images").mkdir(parents=True)
    (staging / "labelme").mkdir()
    data = _frame_bytes(kept)
    for c in kept:
        (staging / "images" / f"{c.frame_id}.jpg").write_bytes(data[c.frame_id])
        write_json_atomic(staging / "labelme" / f"{c.frame_id}.json", labelme_record(c))
    write_json_atomic(staging / "coco.json", coco_record(kept))
    write_json_atomic(staging / "frames.json", frames_index(kept))
    write_text_atomic(staging / "labels.txt", "".join(f"{c['name']}\n" for c in categories()))
    files = []
    for name in ("coco.json", "frames.json", "images", "labelme", "labels.txt"):
        p = staging / name
        files.append({"path": name, "sha256": tree_digest(p) if p.is_dir() else sha256_file(p), "bytes": entry_size(p),
                      "samples": len(kept) if name == "images" else 0, **({"editable": True} if name == "labelme" else {})})
    return files


def _manifest(cfg, chash, inputs_list, digest, files, kept, cands, rejected: dict[str, int], skipped) -> dict[str, Any]:
    by_dataset = Counter(c.dataset for c in kept)
    by_rec_kept = Counter(c.recording_id for c in kept)
    by_rec_seen = Counter(c.recording_id for c in cands)
    return {
        "stage": STAGE, "kind": KIND, "config": config_dict(cfg), "config_hash": chash, "inputs": inputs_list,
        "inputs_digest": digest, "files": files,
        "counts": {"total": len(kept), "by_dataset": dict(sorted(by_dataset.items()))},
        "skipped": sorted(skipped, key=lambda s: s["item"]),
        "stats": {"candidates": len(cands), "selected": len(kept),
                  "rejected": rejected,
                  "recordings": {r: {"candidates": by_rec_seen[r], "selected": by_rec_kept[r]} for r in sorted(by_rec_seen)}},
    }


def _summary(manifest: dict[str, Any], skipped: bool = False) -> str:
    st = manifest["stats"]
    head = "select_frames (up to date)" if skipped else "select_frames"
    rej = " ".join(f"{k}={v}" for k, v in st["rejected"].items()) or "none"
    return (f"{head}: selected={st['selected']} of {st['candidates']} frames from {len(st['recordings'])} recording(s); "
            f"rejected: {rej}; skipped={len(manifest['skipped'])}")
