"""Stage `import_polygons`: human traversability polygons -> `cog_traversability` shards.

    run(cfg, [annotations, ...], frames_dir, out_dir) -> StageResult

Reads LabelMe JSON (a folder of them, or a select-frames task folder), COCO segmentation polygons and
CVAT for images 1.1 XML (`socnav_data.cog.annotations`: format detection, label mapping, the -0.5 px
shift from the tools' corner-origin pixels to the schema's pixel centres), checks every polygon with
shapely (`io.polygons`) and writes one row of schema `sample.traversability.v1` per annotated image:
its JPEG from `frames_dir/images/{frame_id}.jpg` (a select-frames task), where it comes from
(`frames_dir/frames.json`), its polygons with their labels, `label_source` the tool's format and
`mask_iou` null. Splits are by recording, seeded (`splits.assign_splits`); shards are
`cog_traversability/{split}-NNNNN.parquet`, rows in key order, so the same inputs give the same bytes.

Every problem of every file is found in one run and listed in the manifest (`stats.problems`: file,
image, polygon index, code, message, coordinates in the schema's pixel centres, i.e. the tool's - 0.5;
`stats.problems_by_reason`). An image with any problem is a
counted skip (`bad_polygon`; image-level: `unknown_image`, `size_mismatch`, `duplicate_image`,
`bad_frame`), unless `drop_bad_polygons` keeps its good polygons (the bad ones counted as dropped); an
image with no polygon is skipped as `no_polygons`; a file that cannot be read at all is skipped as
`malformed_annotation`. Nothing else is lost: an input that is not an annotation file or task folder
at all raises `AnnotationError` / `TaskError`, and a run that writes no row raises `NoSamplesError`
naming the causes.
"""

from __future__ import annotations

import logging
import shutil
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from socnav_data.cog.annotations import (
    DECIMALS,
    POLYGON_CODES,
    ImageAnnotations,
    Problem,
    check_images,
    find_annotation_files,
    read_annotations,
)
from socnav_data.cog.selection import read_frames_index
from socnav_data.config import PositiveInt
from socnav_data.errors import ConfigError, NoSamplesError
from socnav_data.io.images import ImageError
from socnav_data.io.jpeg import check_jpeg
from socnav_data.io.shards import ShardWriter, read_rows
from socnav_data.manifest import config_dict, inputs_digest, sha256_file, tree_digest, write_manifest
from socnav_data.plots import polygon_sheet
from socnav_data.schemas import load_schema
from socnav_data.splits import SPLITS, SplitSpec, assign_splits

from ._stage import StageResult, commit_output, config_hash, existing_output, guarded_output, partial_dir

STAGE = "import_polygons"
SCHEMA = "sample.traversability.v1"
FAMILY = "cog_traversability"
PICTURE = "_polygons.png"
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Config:
    """import_polygons parameters."""

    drop_bad_polygons: bool = False  # keep an image's good polygons instead of skipping the whole image
    max_vertices: PositiveInt = 256  # per polygon; at most the schema's x-max-vertices
    splits: SplitSpec = field(default_factory=SplitSpec)
    rows_per_file: PositiveInt = 1000
    row_group_rows: PositiveInt = 100

    def __post_init__(self) -> None:
        cap = int(load_schema(SCHEMA)["x-max-vertices"])
        if self.max_vertices > cap:
            raise ConfigError(None, "max_vertices", f"{self.max_vertices}: the schema allows at most {cap} vertices a polygon")


PRESETS: dict[str, Config] = {
    "default": Config(),
    "lenient": Config(drop_bad_polygons=True),
    "small": Config(rows_per_file=40, row_group_rows=10),
}


@dataclass(frozen=True)
class _Row:
    """One image to write (its JPEG is read when the row is written)."""

    key: str
    frame_id: str
    split: str
    record: dict[str, Any]


def run(cfg: Config, annotations: list[Path], frames_dir: Path, out_dir: Path, *, overwrite: bool = False,
        progress: bool = True, verify: bool = False) -> StageResult:
    """Write `cog_traversability` shards from annotation files over a select-frames task in `frames_dir`."""
    out_dir, frames_dir = Path(out_dir), Path(frames_dir)
    annotations = [Path(p) for p in annotations]
    with guarded_output(out_dir, [*annotations, frames_dir]):
        return _run(cfg, annotations, frames_dir, out_dir, overwrite, verify)


def _run(cfg: Config, annotations: list[Path], frames_dir: Path, out_dir: Path, overwrite: bool, verify: bool) -> StageResult:
    log.info("import_polygons: %s", config_dict(cfg))
    frames = read_frames_index(frames_dir)
    files = find_annotation_files(annotations)
    inputs_list = [{"id": f"annotations/{shown}", "sha256": sha256_file(path)} for _, path, shown in files]
    inputs_list += [{"id": "frames/frames.json", "sha256": sha256_file(frames_dir / "frames.json")},
                    {"id": "frames/images", "sha256": tree_digest(frames_dir / "images")}]
    digest = inputs_digest(inputs_list)
    chash = config_hash(cfg)
    done = existing_output(out_dir, chash, digest, overwrite, stage=STAGE, verify=verify)
    if done is not None:
        return StageResult(STAGE, out_dir, True, done["counts"], _summary(done, skipped=True), done)
    images, problems = read_annotations(files)
    skipped = [{"item": p.file, "code": "malformed_annotation", "reason": p.message} for p in problems]
    splits = assign_splits((f["recording_id"] for f in frames.values()), cfg.splits)
    rows, stats = _rows(cfg, images, frames, frames_dir, splits, problems, skipped)
    staging = partial_dir(out_dir)
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    if not rows:
        shutil.rmtree(staging, ignore_errors=True)
        causes = Counter(s["code"] for s in skipped)
        first = "; ".join(str(p) for p in problems[:5]) + (f" ... and {len(problems) - 5} more" if len(problems) > 5 else "")
        raise NoSamplesError(None, None, f"no usable annotated image in {len(files)} annotation file(s): "
                             + (", ".join(f"{k}={v}" for k, v in causes.most_common()) or "no images")
                             + (f" ({first})" if first else ""),
                             "fix the problems listed (or pass --drop-bad-polygons to keep the good polygons)" if problems
                             else f"draw polygons first, e.g. labelme {frames_dir}/images --output {frames_dir}/labelme "
                             f"--labels {frames_dir}/labels.txt --nodata")
    shard_files = _write(cfg, rows, frames_dir, staging)
    polygon_sheet(read_rows(staging / shard_files[0]["path"], list(range(min(6, shard_files[0]["samples"])))),
                  staging / PICTURE)
    manifest = _manifest(cfg, chash, inputs_list, digest, shard_files, rows, frames, splits, skipped, problems, stats)
    write_manifest(staging, manifest)
    commit_output(staging, out_dir)
    summary = _summary(manifest)
    log.info(summary)
    return StageResult(STAGE, out_dir, False, manifest["counts"], summary, manifest)


def _rows(cfg: Config, images: list[ImageAnnotations], frames: dict[str, dict[str, Any]], frames_dir: Path,
          splits: dict[str, str], problems: list[Problem], skipped: list[dict[str, str]]) -> tuple[list[_Row], dict[str, Any]]:
    """Check every image's annotations (appending to `problems` and `skipped`); the rows to write, sorted
    by key, and counts (polygons kept and dropped by label, images by format)."""

    def skip(ann: ImageAnnotations, code: str, found: list[Problem]) -> None:
        if code != "no_polygons":  # an image nobody annotated (yet) is no problem of the annotations
            problems.extend(found)
        skipped.append({"item": f"{ann.file}:{ann.image}", "code": code, "reason": "; ".join(_said(p) for p in found)})

    todo: list[tuple[ImageAnnotations, int, int]] = []
    seen: dict[str, str] = {}
    for ann in images:  # image-level checks first: the polygons of an image they refuse are not looked at
        frame = frames.get(ann.image)
        if frame is None:
            skip(ann, "unknown_image", [Problem(ann.file, ann.image, None, "unknown_image",
                                                f"no frame '{ann.image}' in {frames_dir.name}/frames.json")])
            continue
        if ann.image in seen:
            skip(ann, "duplicate_image", [Problem(ann.file, ann.image, None, "duplicate_image",
                                                  f"also annotated in {seen[ann.image]} (that one is used)")])
            continue
        seen[ann.image] = ann.file
        w, h = frame["width"], frame["height"]
        if (ann.width, ann.height) != (None, None) and (ann.width, ann.height) != (w, h):
            skip(ann, "size_mismatch", [Problem(ann.file, ann.image, None, "size_mismatch",
                                                f"the file says {ann.width}x{ann.height}, the frame is {w}x{h}")])
            continue
        if not ann.polygons:
            skip(ann, "no_polygons", [Problem(ann.file, ann.image, None, "no_polygons", "no polygon drawn")])
            continue
        if (bad := _frame_problem(frames_dir, ann.image, w, h)) is not None:
            skip(ann, "bad_frame", [Problem(ann.file, ann.image, None, "bad_frame", bad)])
            continue
        todo.append((ann, w, h))
    rows: dict[str, _Row] = {}
    kept_by_label: Counter[str] = Counter()
    by_format: Counter[str] = Counter()
    dropped = 0
    for (ann, w, h), (checked, found) in zip(todo, check_images(todo, cfg.max_vertices), strict=True):
        good = [c for c in checked if c is not None]
        if found and not (cfg.drop_bad_polygons and good):
            skip(ann, "bad_polygon", found)
            continue
        problems.extend(found)  # kept, less its bad polygons (drop_bad_polygons)
        dropped += len(checked) - len(good)
        frame = frames[ann.image]
        key = f"{frame['episode_id']}/{frame['index']:06d}"
        split = splits[frame["recording_id"]]
        by_format[ann.format] += 1
        kept_by_label.update(c.label for c in good)
        rows[key] = _Row(key, ann.image, split, {
            "key": key, "family": FAMILY, "dataset": frame["dataset"], "split": split,
            "recording_id": frame["recording_id"], "source_id": frame["episode_id"], "source_frame_index": frame["index"],
            "source_stamp_ns": frame["stamp_ns"], "label_source": ann.format, "image_width": w, "image_height": h,
            "polygon_label": [c.label for c in good],
            "polygon_xy_px": [[[round(float(x), DECIMALS), round(float(y), DECIMALS)] for x, y in c.xy_px] for c in good],
            "mask_iou": None,
        })
    stats = {"images_annotated": len(images), "polygons": sum(kept_by_label.values()), "polygons_dropped": dropped,
             "polygons_by_class": dict(sorted(kept_by_label.items())), "images_by_format": dict(sorted(by_format.items()))}
    return [rows[k] for k in sorted(rows)], stats


def _frame_problem(frames_dir: Path, frame: str, w: int, h: int) -> str | None:
    """What is wrong with the task's JPEG of a frame (unreadable, corrupt, another size), or None."""
    path = frames_dir / "images" / f"{frame}.jpg"
    try:
        jh, jw = check_jpeg(path.read_bytes(), decode=True)
    except OSError as exc:
        return f"images/{frame}.jpg: cannot read: {exc.strerror or exc}"
    except ImageError as exc:
        return f"images/{frame}.jpg: {exc.reason}"
    return None if (jw, jh) == (w, h) else f"images/{frame}.jpg is {jw}x{jh}, frames.json says {w}x{h}"


def _said(p: Problem) -> str:
    return f"{p.code}: {p.message}" if p.polygon is None else f"polygon {p.polygon}: {p.code}: {p.message}"


def _write(cfg: Config, rows: list[_Row], frames_dir: Path, staging: Path) -> list[dict[str, Any]]:
    """Stream the rows, per split in key order, into shards (each JPEG read as its row is written)."""
    files: list[dict[str, Any]] = []
    for split in SPLITS:
        members = [r for r in rows if r.split == split]
        if not members:
            continue
        with ShardWriter(staging, FAMILY, split, SCHEMA, cfg.rows_per_file, cfg.row_group_rows) as writer:
            for r in members:
                writer.write({**r.record, "image_jpeg": (frames_dir / "images" / f"{r.frame_id}.jpg").read_bytes()})
        files += [{"path": f.path, "family": f.family, "split": f.split, "samples": f.samples, "sha256": f.sha256,
                   "bytes": f.bytes} for f in writer.files]
    return files


def _manifest(cfg, chash, inputs_list, digest, files, rows, frames, splits, skipped, problems, stats) -> dict[str, Any]:
    by: dict[str, Counter[str]] = {k: Counter() for k in ("by_family", "by_dataset", "by_split")}
    for r in rows:
        by["by_family"][FAMILY] += 1
        by["by_dataset"][r.record["dataset"]] += 1
        by["by_split"][r.split] += 1
    counts: dict[str, Any] = {"total": sum(f["samples"] for f in files)}
    counts.update({k: dict(sorted(v.items())) for k, v in by.items() if v})
    used = {r.record["recording_id"] for r in rows}
    reasons = Counter(p.code for p in problems)
    return {
        "stage": STAGE, "kind": SCHEMA, "config": config_dict(cfg), "config_hash": chash, "inputs": inputs_list,
        "inputs_digest": digest, "files": files, "counts": counts,
        "splits": {rec: s for rec, s in splits.items() if rec in used},
        "skipped": sorted(skipped, key=lambda s: (s["item"], s["code"])),
        "stats": {**stats, "task_frames": len(frames), "problem_coordinates": "the schema's pixel centres (tool - 0.5 px)",
                  "problems_by_reason": {k: reasons[k] for k in sorted(reasons, key=lambda c: (c not in POLYGON_CODES, c))},
                  "problems": [p.as_dict() for p in problems]},
    }


def _summary(manifest: dict[str, Any], skipped: bool = False) -> str:
    c, st = manifest["counts"], manifest["stats"]
    head = "import_polygons (up to date)" if skipped else "import_polygons"
    splits = " ".join(f"{k}={v}" for k, v in c.get("by_split", {}).items())
    skips = Counter(s["code"] for s in manifest["skipped"])
    return (f"{head}: images={c['total']} {splits} polygons={st['polygons']} (dropped {st['polygons_dropped']}) "
            f"problems={len(st['problems'])} skipped={len(manifest['skipped'])}"
            + (" (" + " ".join(f"{k}={v}" for k, v in sorted(skips.items())) + ")" if skips else ""))
