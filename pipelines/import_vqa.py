"""Stage `import_vqa`: a VQA annotation file + its images -> deduplicated `cog_vqa` shards.

    run(cfg, annotations_file, images_dir, out_dir) -> StageResult

D_cog's general VQA part (paper section 3: about 1 M samples curated from COCO, Objects365, LLaVA-style
instruction sets and others). Input: LLaVA conversation JSON or plain question/answer JSONL
(`socnav_data.cog.vqa` reads both), image paths relative to `images_dir`. Each importable entry is one
row of schema `sample.vqa.v1`: the image as JPEG (copied as its bytes; PNG and other formats
re-encoded, `reencoded`), the turns, the import's dataset name and licence, the source dataset.

Records are read in file order and cut into units of `unit_records` (one unit of work each, run by
the engine, resumable: a killed run reuses the units it finished). Then, in file order, rows are
deduplicated by (sha256 of the source image file, normalised first question): the first is kept,
later ones are `duplicate` skips. Keys are `{dataset}/{id}` (path-safe), `{dataset}/{line or index}`
without id, made unique in file order. Splits are seeded by image (`recording_id` = `image_sha256`):
VQA has no recording, and an image asked about in several rows never spans two splits. Every skip
is counted by reason and listed (file:line or file[index]) in the manifest: `malformed_line`,
`malformed_entry`, `no_image`, `multi_image`, `image_missing`, `image_outside`, `image_unreadable`,
`duplicate`. A file that is not JSON (or not a list, for LLaVA) raises `VqaFileError` naming it.
Same inputs and config give byte-identical shards, whatever `unit_records` and `workers`.
"""

from __future__ import annotations

import dataclasses
import logging
import re
import shutil
from collections import Counter, OrderedDict
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Annotated, Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from annotated_types import Interval

from socnav_data.cog.vqa import (
    ImageOutsideError,
    Record,
    VqaError,
    VqaFile,
    VqaImage,
    dedup_key,
    image_path,
    image_paths,
    load_image,
    name_part,
    parse_entry,
    safe_id,
)
from socnav_data.config import PositiveInt, raise_problems
from socnav_data.engine import run_items
from socnav_data.errors import NoSamplesError, SocnavError
from socnav_data.io.shards import ShardWriter, iter_row_groups, write_rows_streaming
from socnav_data.manifest import (
    canonical_json,
    config_dict,
    inputs_digest,
    sha256_file,
    sha256_text,
    write_json_atomic,
    write_manifest,
)
from socnav_data.splits import SPLITS, SplitSpec, split_of

from ._stage import StageResult, commit_output, config_hash, existing_output, guarded_output, partial_dir
from ._units import finished_unit

STAGE = "import_vqa"
SCHEMA = "sample.vqa.v1"
FAMILY = "cog_vqa"
UNIT_RECORDS = 1000
_NAME = re.compile(r"[a-z0-9_]+")
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Config:
    """import_vqa parameters (paths are arguments of `run`)."""

    format: Literal["auto", "llava", "jsonl"] = "auto"  # auto: .jsonl/.ndjson are JSONL, anything else a LLaVA JSON list
    dataset: str | None = None  # the import's name, [a-z0-9_]+; None: the annotation file's stem, lower-cased
    source_dataset: str | None = None  # every row's source (coco, gqa, ...); None: see source_from_folder
    source_from_folder: bool = False  # source = each image path's first folder (LLaVA mixes: coco/, gqa/, vg/); else the dataset
    license: str = "unknown"  # the source's licence (e.g. cc-by-4.0), written into every row
    jpeg_quality: Annotated[int, Interval(ge=1, le=100)] = 95  # for re-encoding non-JPEG images
    splits: SplitSpec = field(default_factory=SplitSpec)  # shares of images (the split unit) per split
    rows_per_file: PositiveInt = 1000
    row_group_rows: PositiveInt = 100

    def __post_init__(self) -> None:
        problems = []
        for name in ("dataset", "source_dataset"):
            value = getattr(self, name)
            if value is not None and not _NAME.fullmatch(value):
                problems.append((name, f"'{value}' must be lower-case letters, digits and '_' (e.g. coco_vqa)"))
        if not self.license.strip():
            problems.append(("license", "empty; say 'unknown' when the terms are not known"))
        raise_problems(problems)


PRESETS: dict[str, Config] = {
    "default": Config(),
    "llava_mix": Config(source_from_folder=True),  # llava_v1_5_mix665k and the like: coco/, gqa/, ocr_vqa/, textvqa/, vg/
    "small": Config(rows_per_file=40, row_group_rows=10),
}


@dataclass(frozen=True)
class _Unit:
    records: tuple[Record, ...]
    images_dir: str
    out_path: str
    cfg: Config  # resolved: dataset set


def import_unit(unit: _Unit) -> dict[str, Any]:
    """Worker: consecutive records -> one unit Parquet file of candidate rows (provisional keys, not yet
    deduplicated) + its stats JSON: per row (where, ordinal, dedup key), and the unit's skips."""
    cfg = unit.cfg
    images = _ImageCache(Path(unit.images_dir), cfg.jpeg_quality)
    meta: list[list[Any]] = []
    skipped: list[dict[str, Any]] = []

    def rows():
        for rec in unit.records:
            try:
                entry = parse_entry(rec)
                img = images.get(entry.image, rec.where)
            except VqaError as exc:
                skipped.append({"item": rec.where, "code": exc.code, "reason": _reason(exc), "ordinal": rec.ordinal})
                continue
            meta.append([rec.where, rec.ordinal, dedup_key(img.sha256, entry.texts, entry.roles)])
            yield {
                "key": f"{cfg.dataset}/{safe_id(entry.source_id) or f'{entry.ordinal:06d}'}",
                "family": FAMILY, "dataset": cfg.dataset, "split": split_of(img.sha256, cfg.splits),
                "recording_id": img.sha256, "source_dataset": _source(cfg, entry.image), "source_id": entry.source_id,
                "source_image": entry.image, "license": cfg.license, "image_width": img.width,
                "image_height": img.height, "image_sha256": img.sha256, "reencoded": img.reencoded,
                "turn_roles": list(entry.roles), "turn_texts": list(entry.texts), "image_jpeg": img.jpeg,
            }

    out = Path(unit.out_path)
    n = write_rows_streaming(out, rows(), SCHEMA, cfg.row_group_rows)
    info = {"samples": n, "rows": meta, "skipped": skipped}
    write_json_atomic(out.with_suffix(".json"), info)
    return info


def _reason(exc: VqaError) -> str:
    return f"{exc.field}: {exc.reason}" if exc.field else exc.reason


def _source(cfg: Config, rel: str) -> str:
    if cfg.source_dataset:
        return cfg.source_dataset
    parts = PurePosixPath(rel.replace("\\", "/")).parts
    if cfg.source_from_folder and len(parts) > 1:
        return name_part(parts[0])
    return str(cfg.dataset)


class _ImageCache:
    """Images by path within one unit: the last few kept whole (entries about one image are often
    neighbours), failures remembered (re-raised for each entry naming it)."""

    def __init__(self, images_dir: Path, quality: int, size: int = 32) -> None:
        self.images_dir, self.quality, self.size = images_dir, quality, size
        self._images: OrderedDict[str, VqaImage] = OrderedDict()
        self._failed: dict[str, VqaError] = {}

    def get(self, rel: str, where: str) -> VqaImage:
        if rel in self._failed:
            exc = self._failed[rel]
            raise type(exc)(where, exc.field, exc.reason, exc.hint)
        img = self._images.get(rel)
        if img is not None:
            self._images.move_to_end(rel)
            return img
        try:
            img = load_image(self.images_dir, rel, where, self.quality)
        except VqaError as exc:
            self._failed[rel] = exc
            raise
        self._images[rel] = img
        if len(self._images) > self.size:
            self._images.popitem(last=False)
        return img


def run(cfg: Config, source: Path, images_dir: Path, out_dir: Path, *, overwrite: bool = False, workers: int = 1,
        progress: bool = True, verify: bool = False, unit_records: int = UNIT_RECORDS) -> StageResult:
    """Import `source` (LLaVA JSON or Q/A JSONL) with images under `images_dir` into `out_dir` (locked).

    `unit_records` (records per unit of work) changes neither the shards nor the config hash.
    """
    source, images_dir, out_dir = Path(source), Path(images_dir), Path(out_dir)
    with guarded_output(out_dir, [source, images_dir]):
        return _run(cfg, source, images_dir, out_dir, overwrite, workers, progress, verify, max(1, unit_records))


def _run(cfg: Config, source: Path, images_dir: Path, out_dir: Path, overwrite: bool, workers: int, progress: bool,
         verify: bool, unit_records: int) -> StageResult:
    vfile = VqaFile(source, cfg.format)
    cfg = dataclasses.replace(cfg, dataset=cfg.dataset or name_part(source.stem))
    log.info("import_vqa %s (%s): %s", source.name, vfile.format, canonical_json(config_dict(cfg)))
    records = list(vfile.records())
    inputs_list = [{"id": f"annotations/{source.name}", "sha256": sha256_file(source)},
                   {"id": "images", "sha256": _images_digest(images_dir, records)}]
    digest = inputs_digest(inputs_list)
    chash = config_hash(cfg)
    done = existing_output(out_dir, chash, digest, overwrite, stage=STAGE, verify=verify)
    if done is not None:
        return StageResult(STAGE, out_dir, True, done["counts"], _summary(done, skipped=True), done)
    staging = partial_dir(out_dir)
    units_dir = staging / "_units" / sha256_text(chash + digest)[:16]
    units_dir.mkdir(parents=True, exist_ok=True)
    chunks = [tuple(records[i:i + unit_records]) for i in range(0, len(records), unit_records)]
    # A unit is named by its first record and its size: a run with another unit_records makes new ones.
    paths = [units_dir / f"{c[0].ordinal:09d}-{len(c)}.parquet" for c in chunks]
    infos: dict[int, dict[str, Any]] = {}
    todo = []
    for i, (chunk, path) in enumerate(zip(chunks, paths, strict=True)):
        finished = finished_unit(path)
        if finished is not None:
            infos[i] = finished
        else:
            todo.append((str(i), _Unit(chunk, str(images_dir), str(path), cfg)))
    for res in run_items(import_unit, todo, workers=workers, desc="records", progress=progress):
        if not res.ok:  # a unit never fails on its input (bad entries are skips): the disk, the machine or a bug
            raise res.error or SocnavError(None, None, f"import_vqa records unit {res.item_id}: {res.message}",
                                           "rerun to resume; if it fails again, please report it")
        infos[int(res.item_id)] = res.value
    for stale in staging.iterdir():
        if stale.name != "_units":
            shutil.rmtree(stale) if stale.is_dir() else stale.unlink()
    merged = _merge([(paths[i], infos[i]) for i in range(len(chunks))], staging, cfg)
    manifest = _manifest(cfg, chash, inputs_list, digest, len(records), merged)
    if manifest["counts"]["total"] == 0:
        shutil.rmtree(staging, ignore_errors=True)
        causes = Counter(s["code"] for s in manifest["skipped"])
        raise NoSamplesError(source, None, f"no importable entry of {len(records)}: "
                             + (", ".join(f"{k}={v}" for k, v in causes.most_common()) or "the file holds none"),
                             f"check that image paths are relative to {images_dir}")
    shutil.rmtree(staging / "_units")
    write_manifest(staging, manifest)
    commit_output(staging, out_dir)
    summary = _summary(manifest)
    log.info(summary)
    return StageResult(STAGE, out_dir, False, manifest["counts"], summary, manifest, len(chunks) - len(todo))


def _images_digest(images_dir: Path, records: list[Record]) -> str:
    """sha256 over (path, size) of every image the records name: a changed image set is another input.
    (Sizes, not contents: hashing a million images before knowing whether to run costs as much as the run;
    `--overwrite` rebuilds after an edit that keeps a size. The rows hold each image's sha256.)"""
    listing = []
    for rel in sorted({p for r in records for p in image_paths(r.obj)}):
        try:
            size = image_path(images_dir, rel, rel).stat().st_size
        except (ImageOutsideError, OSError):
            size = -1
        listing.append([rel, size])
    return sha256_text(canonical_json(listing))


@dataclass
class _Merged:
    files: list[dict[str, Any]]
    skipped: list[dict[str, Any]]
    by_split: Counter[str]
    by_source: Counter[str]
    turns: int
    reencoded: int
    images: int


def _merge(units: list[tuple[Path, dict[str, Any]]], staging: Path, cfg: Config) -> _Merged:
    """Units in file order -> deduplicated rows with final keys -> `cog_vqa/{split}-NNNNN.parquet`."""
    first: dict[str, str] = {}  # dedup key -> where the kept row came from
    keys: set[str] = set()
    skipped: list[dict[str, Any]] = []
    by_split: Counter[str] = Counter()
    by_source: Counter[str] = Counter()
    turns = reencoded = 0
    images: set[str] = set()
    with ExitStack() as stack:  # each writer closes (writes what it holds) on leaving; on an error it only stops
        writers = {s: stack.enter_context(ShardWriter(staging, FAMILY, s, SCHEMA, cfg.rows_per_file, cfg.row_group_rows))
                   for s in SPLITS}
        for path, info in units:
            skipped.extend(info["skipped"])
            meta = info["rows"]
            start = 0
            for table in iter_row_groups(path):
                part = meta[start:start + table.num_rows]
                start += table.num_rows
                keep = np.zeros(table.num_rows, dtype=bool)
                final: list[str] = []
                for r, ((where, ordinal, dkey), key) in enumerate(zip(part, table.column("key").to_pylist(), strict=True)):
                    if dkey in first:
                        skipped.append({"item": where, "code": "duplicate", "ordinal": ordinal,
                                        "reason": f"same image and first question as {first[dkey]}"})
                        continue
                    first[dkey] = where
                    keep[r] = True
                    final.append(_unique(key, ordinal, keys))
                if not keep.any():
                    continue
                table = table.filter(pa.array(keep))
                k = table.schema.get_field_index("key")
                table = table.set_column(k, table.schema.field(k), pa.array(final, pa.string()))
                turns += int(pc.sum(pc.list_value_length(table.column("turn_roles"))).as_py())
                reencoded += int(pc.sum(pc.cast(table.column("reencoded"), pa.int64())).as_py())
                images.update(table.column("image_sha256").to_pylist())
                by_source.update(table.column("source_dataset").to_pylist())
                for split in SPLITS:
                    sub = table.filter(pc.equal(table.column("split"), split))
                    if sub.num_rows:
                        writers[split].write_table(sub)
                        by_split[split] += sub.num_rows
    files = [{"path": f.path, "family": f.family, "split": f.split, "samples": f.samples, "sha256": f.sha256,
              "bytes": f.bytes} for s in SPLITS for f in writers[s].files]
    skipped.sort(key=lambda s: s.pop("ordinal"))
    return _Merged(files, skipped, by_split, by_source, turns, reencoded, len(images))


def _unique(key: str, ordinal: int, used: set[str]) -> str:
    """`key`, or (taken by an earlier row) `key.{ordinal}`, then `key.{ordinal}.{n}`: unique in file order."""
    cand, n = key, 1
    while cand in used:
        cand = f"{key}.{ordinal}" if n == 1 else f"{key}.{ordinal}.{n}"
        n += 1
    used.add(cand)
    return cand


def _manifest(cfg: Config, chash: str, inputs_list: list[dict[str, str]], digest: str, n_records: int,
              m: _Merged) -> dict[str, Any]:
    total = sum(f["samples"] for f in m.files)
    counts: dict[str, Any] = {"total": total}
    if total:
        counts.update({"by_family": {FAMILY: total}, "by_dataset": {str(cfg.dataset): total},
                       "by_split": dict(sorted(m.by_split.items()))})
    reasons = Counter(s["code"] for s in m.skipped)
    return {
        "stage": STAGE, "kind": SCHEMA, "config": config_dict(cfg), "config_hash": chash, "inputs": inputs_list,
        "inputs_digest": digest, "files": m.files, "counts": counts, "skipped": m.skipped,
        "stats": {"records": n_records, "rows": total, "images": m.images, "turns": m.turns,
                  "turns_per_row": round(m.turns / total, 3) if total else 0.0, "reencoded": m.reencoded,
                  "duplicates": reasons.get("duplicate", 0), "skipped": dict(sorted(reasons.items())),
                  "by_source_dataset": dict(sorted(m.by_source.items()))},
    }


def _summary(manifest: dict[str, Any], skipped: bool = False) -> str:
    c, st = manifest["counts"], manifest["stats"]
    head = "import_vqa (up to date)" if skipped else "import_vqa"
    splits = " ".join(f"{k}={v}" for k, v in c.get("by_split", {}).items())
    skips = " ".join(f"{k}={v}" for k, v in st["skipped"].items()) or "none"
    return (f"{head}: rows={c['total']} {splits} images={st['images']} turns={st['turns']} "
            f"reencoded={st['reencoded']} of {st['records']} records; skipped: {skips}")


