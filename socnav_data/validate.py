"""Validate a folder of shards against its manifest and the sample schema; report every problem.

(A plan_trajectories folder, manifest kind `trajectory.v1`, is checked by `sim.check` instead.)

Per file (parallel over files): sha256 and size against the manifest, Parquet footer (a truncated file
fails to open), page checksums (a changed byte is located to its column and row group), Arrow columns
(missing, extra, retyped, nullable), row counts, every value against the JSON Schema compiled into
vectorised Arrow checks (NaN/inf included), rules the schema cannot state (masked slots hold zeros,
o_t present at the origin, times in order, arrived flag, tags and goal distance consistent, keys under
their episode), plausibility against the manifest's config (no step between consecutive present
slots faster than `poses.max_speed_mps` and longer than `poses.jump_min_m`; goals no farther than
`samples.goal_max_m`, or later than `samples.goal_max_s`, unless arrived), image columns (a present
slot holds a JPEG that decodes at the row's size, a masked slot is empty), and each row's family/split
against its file. Across files: duplicate keys, recordings in two splits, the manifest's file entries,
config hash, kind and counts.

The rules beyond the schema depend on the row kind (the manifest's `kind`): point-goal rows get the
semantic and plausibility checks above; traversability rows (`sample.traversability.v1`, family
`cog_traversability`) get theirs: one label a polygon, every label known, every polygon usable
(`io.polygons.polygon_problems`: 3 to the schema's `x-max-vertices` distinct vertices, simple,
non-zero area, inside the row's image), each problem naming the polygon's index, and the key under
its `source_id`; VQA rows (`sample.vqa.v1`, family `cog_vqa`) get theirs (`cog.vqa.row_problems`): one
text a role, roles in conversation order, the key under its dataset, `recording_id` the image's
sha256, and a row not re-encoded holding the source bytes. Image columns are decoded at the row's size
for all of them.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from .cog.vqa import row_problems as vqa_row_problems
from .config import check_config
from .engine import run_items
from .errors import ConfigError, SocnavError
from .io.images import ImageError, looks_like_jpeg
from .io.jpeg import decode_rgb
from .io.polygons import polygon_problems, polygons_ok
from .io.shards import SHARD_SUFFIX, column_numpy, open_shard
from .manifest import MANIFEST_NAME, canonical_json, read_manifest, sha256_file, sha256_text
from .pose_checks import PoseChecks, slot_jumps
from .samples import SampleSpec
from .schemas import POINT_GOAL_KINDS, arrow_schema, binary_fields, load_schema
from .splits import overlapping_recordings
from .table_checks import table_checker

IMAGE_MODES = ("decode", "header", "none")
MAX_REACH_M = 1.0e5  # no waypoint, history position or goal lies 100 km from its robot
POINT_GOAL = "sample.point_goal.v1"
TRAVERSABILITY = "sample.traversability.v1"
COT = "sample.cot.v1"
VQA = "sample.vqa.v1"
ROW_SCHEMAS = (*POINT_GOAL_KINDS, TRAVERSABILITY, COT, VQA)


@dataclass(frozen=True)
class Problem:
    """One problem: where (shard, key, field) and what."""

    shard: str
    key: str | None
    field: str | None
    message: str

    def __str__(self) -> str:
        where = self.shard
        if self.key:
            where += f" key={self.key}"
        if self.field:
            where += f" field={self.field}"
        return f"{where}: {self.message}"


@dataclass
class FileReport:
    """What one file contributed: its problems and what the global checks need."""

    path: str
    problems: list[Problem] = field(default_factory=list)
    rows: int = 0
    keys: list[str] = field(default_factory=list)
    recording_splits: dict[tuple[str, str], str] = field(default_factory=dict)  # (recording, split) -> first key
    counts: dict[str, Counter] = field(default_factory=dict)


@dataclass
class Report:
    """The whole validation: every problem, and what was checked."""

    root: str
    problems: list[Problem]
    files: int
    samples: int

    @property
    def ok(self) -> bool:
        return not self.problems


@dataclass(frozen=True)
class Limits:
    """Plausibility limits of a dataset's samples: the pose checks and sample spec build-samples ran with."""

    poses: PoseChecks = field(default_factory=PoseChecks)
    samples: SampleSpec = field(default_factory=SampleSpec)

    @staticmethod
    def from_config(config: dict[str, Any] | None) -> tuple[Limits, list[Problem]]:
        """The limits of a manifest's config (defaults for what it lacks), and its problems if unusable."""
        sections = {"poses": PoseChecks, "samples": SampleSpec}
        got: dict[str, Any] = {}
        problems = []
        for name, cls in sections.items():
            given = (config or {}).get(name) or {}
            try:
                got[name] = check_config(cls, {**dataclasses.asdict(cls()), **given})
            except (ConfigError, TypeError) as exc:
                problems.append(Problem(MANIFEST_NAME, None, f"config.{name}", f"unusable ({exc}); checking with defaults"))
                got[name] = cls()
        return Limits(**got), problems


@dataclass(frozen=True)
class _FileTask:
    root: str
    rel: str
    schema_name: str
    expected: dict[str, Any] | None  # the manifest's entry for this file
    images: str
    limits: Limits = field(default_factory=Limits)


def _check_file(task: _FileTask) -> FileReport:
    rel = task.rel
    rep = FileReport(rel, counts={k: Counter() for k in ("by_family", "by_dataset", "by_split", "by_tag")})
    path = Path(task.root) / rel
    add = rep.problems.append
    exp = task.expected
    if exp is not None:
        size = path.stat().st_size
        if size != exp["bytes"]:
            add(Problem(rel, None, None, f"size {size} bytes, manifest says {exp['bytes']} (truncated or rewritten)"))
        digest = sha256_file(path)
        if digest != exp["sha256"]:
            add(Problem(rel, None, None, f"sha256 {digest[:12]}… differs from the manifest's {exp['sha256'][:12]}…"))
    try:
        pf = open_shard(path, verify_checksums=True)
    except SocnavError as exc:
        add(Problem(rel, None, None, exc.reason))
        return rep
    want = arrow_schema(task.schema_name)
    have = pf.schema_arrow
    usable: list[str] = []  # columns present with the right type: these are still checked
    for name in want.names:
        if name not in have.names:
            if not want.field(name).nullable:  # an optional column added since the file was written: fine
                add(Problem(rel, None, name, "column missing"))
        elif not have.field(name).type.equals(want.field(name).type):
            add(Problem(rel, None, name, f"type {have.field(name).type}, expected {want.field(name).type}"))
        elif have.field(name).nullable and not want.field(name).nullable:
            add(Problem(rel, None, name, "nullable column, expected not null"))
            usable.append(name)
        else:
            usable.append(name)
    for name in have.names:
        if name not in want.names:
            add(Problem(rel, None, name, "unexpected column"))
    parts = Path(rel).parts
    file_family = parts[-2] if len(parts) >= 2 else None
    file_split = Path(rel).name.split("-")[0]
    binary = binary_fields(task.schema_name)
    checker = table_checker(task.schema_name)
    for g in range(pf.num_row_groups):
        try:
            table = pf.read_row_group(g, columns=usable)
        except (OSError, pa.ArrowException):
            table = _readable_part(pf, g, usable, rel, add)
            if table is None:
                continue
        _check_rows(task, rel, table, binary, checker, file_family, file_split, rep)
    if exp is not None and rep.rows != exp["samples"]:
        add(Problem(rel, None, None, f"{rep.rows} rows, manifest says {exp['samples']}"))
    return rep


def _readable_part(pf, g: int, columns: list[str], rel: str, add) -> pa.Table | None:
    """Row group `g` without its unreadable columns, each of those reported (e.g. a page whose
    checksum fails: changed bytes); None when not even the keys can be read."""
    good, keys = [], None
    for c in columns:
        try:
            col = pf.read_row_group(g, columns=[c])
            good.append(c)
            if c == "key":
                keys = col.column("key").to_pylist()
        except (OSError, pa.ArrowException) as exc:
            where = f" (rows {keys[0]} .. {keys[-1]})" if keys else ""
            add(Problem(rel, keys[0] if keys else None, c, f"row group {g}{where} unreadable: {exc}"))
    if "key" not in good:
        return None
    return pf.read_row_group(g, columns=good)


def _semantic_problems(table: pa.Table, keys: list) -> list[tuple[int, str, str]]:
    """Rules JSON Schema cannot say: masked slots hold zeros, o_t is present at the origin, times agree."""
    # Columns with nulls are left to the schema checks (which report the nulls).
    names = {n for n in table.column_names if table.column(n).null_count == 0}
    out: list[tuple[int, str, str]] = []

    def col(name: str) -> np.ndarray:
        return column_numpy(table.column(name))

    for prefix in ("history", "future"):
        if f"{prefix}_mask" not in names:
            continue
        mask = col(f"{prefix}_mask").astype(bool)
        for name in (f"{prefix}_xy_m", f"{prefix}_yaw_rad"):
            if name in names:
                vals = col(name).reshape(mask.shape[0], mask.shape[1], -1)
                for row in np.flatnonzero(np.any((vals != 0) & ~mask[:, :, None], axis=(1, 2))):
                    out.append((int(row), name, "masked slot holds a non-zero value"))
    if "history_mask" in names:
        for row in np.flatnonzero(~col("history_mask")[:, -1].astype(bool)):
            out.append((int(row), "history_mask", "the current observation o_t (slot 5) is masked"))
    if {"history_xy_m", "history_yaw_rad"} <= names:
        off = np.abs(col("history_xy_m")[:, -1, :]).max(axis=1) + np.abs(col("history_yaw_rad")[:, -1])
        for row in np.flatnonzero(off > 1e-6):
            out.append((int(row), "history_xy_m", "slot 5 is not the origin of the robot frame at t"))
    if {"history_stamp_ns", "anchor_stamp_ns"} <= names:
        for row in np.flatnonzero(col("history_stamp_ns")[:, -1] != col("anchor_stamp_ns")):
            out.append((int(row), "history_stamp_ns", "slot 5 time differs from anchor_stamp_ns"))
    if {"future_stamp_ns", "anchor_stamp_ns"} <= names:
        for row in np.flatnonzero(col("future_stamp_ns")[:, 0] <= col("anchor_stamp_ns")):
            out.append((int(row), "future_stamp_ns", "first waypoint is not after o_t"))
    if {"goal_stamp_ns", "anchor_stamp_ns"} <= names:
        for row in np.flatnonzero(col("goal_stamp_ns") < col("anchor_stamp_ns")):
            out.append((int(row), "goal_stamp_ns", "goal lies before o_t"))
    for prefix in ("history", "future"):  # present slots in time order (history: ending at o_t)
        if {f"{prefix}_stamp_ns", f"{prefix}_mask"} <= names:
            stamps, mask = col(f"{prefix}_stamp_ns"), col(f"{prefix}_mask").astype(bool)
            present = np.where(mask, stamps, np.iinfo(np.int64).min)
            later = np.maximum.accumulate(present, axis=1)[:, :-1]
            bad = np.any(mask[:, 1:] & (stamps[:, 1:] <= later), axis=1)
            for row in np.flatnonzero(bad):
                out.append((int(row), f"{prefix}_stamp_ns", "present slots are not in increasing time order"))
    if {"goal_arrived", "goal_stamp_ns", "future_stamp_ns", "future_mask"} <= names:
        mask = col("future_mask").astype(bool)
        last = np.where(mask, col("future_stamp_ns"), np.iinfo(np.int64).min).max(axis=1)
        arrived = col("goal_stamp_ns") <= last
        for row in np.flatnonzero(arrived != col("goal_arrived").astype(bool)):
            out.append((int(row), "goal_arrived", "disagrees with the goal time and the last present waypoint"))
    if {"goal_path_m", "goal_xy_m"} <= names:
        straight = np.hypot(*col("goal_xy_m").T)
        for row in np.flatnonzero(col("goal_path_m") < straight * (1 - 1e-6) - 1e-6):
            out.append((int(row), "goal_path_m", "shorter than the straight line to the goal"))
    if "tags" in names:
        tags = table.column("tags").to_pylist()
        derived = [("history_padded", "history_mask", False), ("future_padded", "future_mask", False),
                   ("arrived", "goal_arrived", True)]
        for tag, name, direct in derived:
            if name not in names:
                continue
            flag = col(name).astype(bool) if direct else ~col(name).astype(bool).all(axis=1)
            for row in np.flatnonzero(flag != np.array([tag in t for t in tags])):
                out.append((int(row), "tags", f"'{tag}' tag disagrees with {name}"))
    if {"key", "episode_id"} <= names:
        for row, (key, ep) in enumerate(zip(keys, table.column("episode_id").to_pylist(), strict=True)):
            if key is not None and not key.startswith(f"{ep}/"):
                out.append((row, "key", f"does not start with its episode_id '{ep}/'"))
    return out


def _plausibility_problems(table: pa.Table, lim: Limits) -> list[tuple[int, str, str]]:
    """Rows whose motion or goal no agent of the dataset's config could produce: a position beyond
    `MAX_REACH_M`, a step between two consecutive present slots (history then waypoints) that is a
    pose jump, a goal beyond the configured range. (Bounds here, not in the v1 schema: tightening a
    schema's constraint needs a new version, schemas/README.md.)"""
    names = {n for n in table.column_names if table.column(n).null_count == 0}
    out: list[tuple[int, str, str]] = []

    def col(name: str) -> np.ndarray:
        return column_numpy(table.column(name))

    for name in ("history_xy_m", "future_xy_m", "goal_xy_m", "goal_path_m"):
        if name in names:
            vals = np.abs(col(name).astype(np.float64)).reshape(table.num_rows, -1)
            for row in np.flatnonzero(np.any(np.isfinite(vals) & (vals > MAX_REACH_M), axis=1)):
                out.append((int(row), name, f"{vals[row].max():.3g} m from the robot: beyond {MAX_REACH_M:g} m "
                            "(a unit or frame error)"))
    chain = {"history_xy_m", "history_stamp_ns", "history_mask", "future_xy_m", "future_stamp_ns", "future_mask"}
    if chain <= names:
        xy = np.concatenate([col("history_xy_m"), col("future_xy_m")], axis=1).astype(np.float64)
        t_ns = np.concatenate([col("history_stamp_ns"), col("future_stamp_ns")], axis=1)
        mask = np.concatenate([col("history_mask"), col("future_mask")], axis=1).astype(bool)
        jump = slot_jumps(xy, t_ns, mask, lim.poses)  # the rule build-samples drops samples by
        with np.errstate(over="ignore", invalid="ignore"):
            step = np.hypot(*np.moveaxis(np.diff(xy, axis=1), -1, 0))
        dt_s = np.diff(t_ns, axis=1) / 1e9
        n_hist = col("history_mask").shape[1]
        for row, k in zip(*np.nonzero(jump), strict=True):
            fld = "history_xy_m" if k + 1 < n_hist else "future_xy_m"
            out.append((int(row), fld, f"step {k}->{k + 1} of the history+future chain covers {step[row, k]:.3g} m in "
                        f"{dt_s[row, k]:.3g} s: faster than poses.max_speed_mps={lim.poses.max_speed_mps} (a pose jump)"))
    if {"goal_arrived", "goal_path_m", "goal_stamp_ns", "anchor_stamp_ns"} <= names:
        open_goal = ~col("goal_arrived").astype(bool)
        spec = lim.samples
        if spec.goal_policy == "time_ahead":
            ahead_s = (col("goal_stamp_ns") - col("anchor_stamp_ns")) / 1e9
            for row in np.flatnonzero(open_goal & (ahead_s > spec.goal_max_s + 1e-6)):
                out.append((int(row), "goal_stamp_ns", f"goal {ahead_s[row]:.3g} s ahead: beyond samples.goal_max_s="
                            f"{spec.goal_max_s}"))
        else:
            path = col("goal_path_m")
            for row in np.flatnonzero(open_goal & np.isfinite(path) & (path > spec.goal_max_m * (1 + 1e-6) + 1e-6)):
                out.append((int(row), "goal_path_m", f"{path[row]:.6g} m: beyond samples.goal_max_m={spec.goal_max_m}"))
    return out


def _polygons(table: pa.Table) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The polygon_xy_px column as flat arrays: (xy [V, 2], polygon offsets [P + 1], the first polygon
    of each row [rows + 1]). Null entries (reported by the schema checks) hold no polygon or vertex."""
    col = table.column("polygon_xy_px").combine_chunks()
    if col.null_count:
        col = pc.fill_null(col, pa.scalar([], col.type))
    polys = col.flatten()
    per_row = pc.list_value_length(col).to_numpy(zero_copy_only=False).astype(np.int64)
    if polys.null_count or polys.flatten().null_count:  # null polygons or vertices: rebuild without them
        rows = [[[v for v in poly if v is not None] for poly in (r or []) if poly is not None] for r in col.to_pylist()]
        per_row = np.array([len(r) for r in rows], dtype=np.int64)
        flat_polys = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for r in rows for p in r]
        sizes = np.array([len(p) for p in flat_polys], dtype=np.int64)
        xy = np.concatenate(flat_polys) if flat_polys else np.zeros((0, 2))
    else:
        sizes = pc.list_value_length(polys).to_numpy(zero_copy_only=False).astype(np.int64)
        xy = polys.flatten().flatten().to_numpy(zero_copy_only=False).astype(np.float64).reshape(-1, 2)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    return xy, offsets, np.concatenate([[0], np.cumsum(per_row)])


def _traversability_problems(table: pa.Table, keys: list) -> list[tuple[int, str, str]]:
    """Rules of traversability rows JSON Schema cannot say: polygon lists agree, labels are known,
    polygons are usable in their image (see the module docstring), keys lie under their source, and
    `mask_iou` is set exactly for the renderer's auto labels (`label_source` auto_render)."""
    names = {n for n in table.column_names if table.column(n).null_count == 0}
    schema = load_schema(TRAVERSABILITY)
    known = set(schema["properties"]["polygon_label"]["items"]["enum"])
    max_vertices = int(schema["x-max-vertices"])
    out: list[tuple[int, str, str]] = []
    labels = table.column("polygon_label").to_pylist() if "polygon_label" in table.column_names else None
    if labels is not None:
        for row, row_labels in enumerate(labels):
            for i, label in enumerate(row_labels or []):
                if label is not None and label not in known:
                    out.append((row, f"polygon_label[{i}]", f"polygon {i}: unknown label '{label}' (known: traversable, "
                                "non_traversable and the appendix's surface names, schemas/sample.traversability.v1.json)"))
    if "polygon_xy_px" in table.column_names:
        xy, offsets, first = _polygons(table)
        n_poly = np.diff(first)
        row_of = np.repeat(np.arange(table.num_rows), n_poly)
        big = np.iinfo(np.int32).max  # no size column to check against: bounds are not checked
        w = column_numpy(table.column("image_width")) if "image_width" in names else np.full(table.num_rows, big)
        h = column_numpy(table.column("image_height")) if "image_height" in names else np.full(table.num_rows, big)
        for p in np.flatnonzero(~polygons_ok(xy, offsets, w[row_of], h[row_of], max_vertices)):
            row, i = int(row_of[p]), int(p - first[row_of[p]])
            label = labels[row][i] if labels is not None and labels[row] is not None and i < len(labels[row]) else None
            what = f"polygon {i}" + (f" ({label})" if label is not None else "")
            for msg in polygon_problems(xy[offsets[p] : offsets[p + 1]], int(w[row]), int(h[row]), max_vertices):
                out.append((row, f"polygon_xy_px[{i}]", f"{what}: {msg}"))
        if labels is not None:
            for row in range(table.num_rows):
                if labels[row] is not None and len(labels[row]) != n_poly[row]:
                    out.append((row, "polygon_label", f"{len(labels[row])} labels for {n_poly[row]} polygons "
                                "(polygon_label and polygon_xy_px need one entry per polygon)"))
    if {"key", "source_id"} <= names:
        for row, (key, src) in enumerate(zip(keys, table.column("source_id").to_pylist(), strict=True)):
            if key is not None and not key.startswith(f"{src}/"):
                out.append((row, "key", f"does not start with its source_id '{src}/'"))
    if "label_source" in names and "mask_iou" in table.column_names:  # auto labels carry their IoU, human ones none
        for row, (src, iou) in enumerate(zip(table.column("label_source").to_pylist(),
                                             table.column("mask_iou").to_pylist(), strict=True)):
            if src == "auto_render" and iou is None:
                out.append((row, "mask_iou", "null for an auto_render label (the renderer's labels carry their mask IoU)"))
            elif src != "auto_render" and iou is not None:
                out.append((row, "mask_iou", f"{iou} for a {src} label: human polygons have no mask to compare with (null)"))
    return out


def _cot_problems(table: pa.Table, keys: list) -> list[tuple[int, str, str]]:
    """Rules of CoT rows JSON Schema cannot say: `agrees` is decision == implied_action, the prompt's
    current position (scene_xy[4]) is the origin, keys lie under their episode."""
    names = {n for n in table.column_names if table.column(n).null_count == 0}
    out: list[tuple[int, str, str]] = []
    if {"agrees", "decision", "implied_action"} <= names:
        same = pc.equal(table.column("decision"), table.column("implied_action"))
        for row in np.flatnonzero(pc.not_equal(same, table.column("agrees")).to_numpy(zero_copy_only=False)):
            out.append((int(row), "agrees", "is not decision == implied_action"))
    if "scene_xy" in names:
        current = column_numpy(table.column("scene_xy"))[:, 4, :]
        for row in np.flatnonzero(np.abs(current).max(axis=1) > 0):
            out.append((int(row), "scene_xy", "the current position (item 4) is not the origin of the robot frame at t"))
    if {"key", "episode_id"} <= names:
        for row, (key, ep) in enumerate(zip(keys, table.column("episode_id").to_pylist(), strict=True)):
            if key is not None and not key.startswith(f"{ep}/"):
                out.append((row, "key", f"does not start with its episode_id '{ep}/'"))
    return out


def _count(table: pa.Table, column: str) -> Counter:
    col = table.column(column).combine_chunks()
    if pa.types.is_list(col.type):
        col = pc.list_flatten(col)
    return Counter({str(v["values"]): int(v["counts"]) for v in pc.value_counts(col).to_pylist()})


def _check_rows(task, rel, table, binary, checker, file_family, file_split, rep: FileReport) -> None:
    """Vectorised checks of one row group; per-row work only for rows that fail.

    Only the columns of `table` are checked (a missing or retyped column is reported by the caller).
    """
    add = rep.problems.append
    names = set(table.column_names)
    keys = table.column("key").to_pylist() if "key" in names else [None] * table.num_rows
    if "key" in names:
        rep.keys.extend(keys)
    rep.rows += table.num_rows
    for v in checker(table):
        if task.schema_name == TRAVERSABILITY and v.field == "polygon_label" and v.message.startswith("an item is not one of"):
            continue  # reported per polygon, with its index, by _traversability_problems
        for row in v.rows:
            add(Problem(rel, keys[int(row)], v.field, v.message))
    if task.schema_name in POINT_GOAL_KINDS:
        extra = _semantic_problems(table, keys) + _plausibility_problems(table, task.limits)
    elif task.schema_name == TRAVERSABILITY:
        extra = _traversability_problems(table, keys)
    elif task.schema_name == VQA:
        extra = vqa_row_problems(table, keys)
    elif task.schema_name == COT:
        extra = _cot_problems(table, keys)
    else:
        extra = []
    for row, fld, msg in extra:
        add(Problem(rel, keys[row], fld, msg))
    for column, expected in (("family", file_family), ("split", file_split)):
        if expected is None or column not in names:
            continue
        col = table.column(column)
        for row in np.flatnonzero(pc.fill_null(pc.not_equal(col, expected), True).to_numpy(zero_copy_only=False)):
            add(Problem(rel, keys[int(row)], column, f"'{col[int(row)].as_py()}' in a file of {column} '{expected}'"))
    if {"recording_id", "split", "key"} <= names:
        sub = table.select(["recording_id", "split", "key"])
        pairs = sub.group_by(["recording_id", "split"]).aggregate([("key", "min")])
        for rec, split, key in zip(*(pairs.column(c).to_pylist() for c in ("recording_id", "split", "key_min")), strict=True):
            prev = rep.recording_splits.get((rec, split))
            rep.recording_splits[(rec, split)] = key if prev is None else min(prev, key)
    for k, col in (("by_family", "family"), ("by_dataset", "dataset"), ("by_split", "split"), ("by_tag", "tags")):
        if col in names:
            rep.counts[k].update(_count(table, col))
    mask = column_numpy(table.column("history_mask")).astype(bool) if "history_mask" in names else None
    size = None
    if {"image_width", "image_height"} <= names:
        size = list(zip(table.column("image_height").to_pylist(), table.column("image_width").to_pylist(), strict=True))
    if {"obs_frame", "frames"} <= names:
        _pool_problems(task, rel, table, keys, mask, size, add)
        return
    for name in [b for b in binary if b in names]:
        slot = binary.index(name)
        col = table.column(name).to_pylist()
        for row, data in enumerate(col):
            present = True if mask is None or mask.ndim != 2 else bool(mask[row, slot])
            if not present:
                if data:
                    add(Problem(rel, keys[row], name, "masked slot holds image bytes"))
                continue
            if not data:
                add(Problem(rel, keys[row], name, "image missing for an unmasked slot"))
            else:
                _image_problem(task, rel, keys[row], name, data, size[row] if size is not None else None, add)


def _image_problem(task, rel: str, key: str | None, name: str, data: bytes, size: tuple[int, int] | None, add) -> None:
    """Check one stored JPEG as `task.images` says: markers ("header") or a strict decode and its size."""
    if task.images == "none":
        return
    if task.images == "header":
        if not looks_like_jpeg(data):
            add(Problem(rel, key, name, "not a complete JPEG (markers missing)"))
        return
    try:
        img = decode_rgb(data)
    except ImageError:
        add(Problem(rel, key, name, f"JPEG does not decode ({len(data)} bytes, strict libjpeg-turbo)"))
        return
    if size is not None and img.shape[:2] != tuple(size):
        add(Problem(rel, key, name, f"image is {img.shape[1]}x{img.shape[0]}, row says {size[1]}x{size[0]}"))


def _pool_problems(task, rel, table, keys, mask, size, add) -> None:
    """The frame-once layout (v2) of one row group: every slot index inside the row group's pool,
    -1 exactly where the slot is masked, each pooled frame first used by the row that adds it (so
    none is orphaned), and each frame checked once (decoded once; its size against every row using it)."""
    owner = np.repeat(np.arange(table.num_rows), pc.list_value_length(table.column("frames").combine_chunks())
                      .to_numpy(zero_copy_only=False))
    pool = table.column("frames").combine_chunks().flatten().to_pylist()
    index = column_numpy(table.column("obs_frame")).astype(np.int64)
    first_use = np.full(len(pool), -1)
    for row in range(table.num_rows):
        for slot in range(index.shape[1]):
            i = int(index[row, slot])
            masked = mask is not None and mask.ndim == 2 and not mask[row, slot]
            where = f"obs_frame[{slot}]"
            if i < -1 or i >= len(pool):
                add(Problem(rel, keys[row], where, f"index {i} outside the row group's frame pool (0..{len(pool) - 1})"))
            elif masked and i >= 0:
                add(Problem(rel, keys[row], where, "masked slot refers to a frame"))
            elif not masked and i < 0:
                add(Problem(rel, keys[row], where, "image missing for an unmasked slot"))
            elif i >= 0:
                if first_use[i] < 0:
                    first_use[i] = row
                    if owner[i] != row:
                        add(Problem(rel, keys[row], where, f"frame {i} is first used here but stored in row "
                                    f"{keys[int(owner[i])]} (a row group's pool must follow first use)"))
                    _image_problem(task, rel, keys[row], f"frames[{i}]", pool[i], size[row] if size else None, add)
                elif size is not None and task.images == "decode" and tuple(size[row]) != tuple(size[int(first_use[i])]):
                    add(Problem(rel, keys[row], where, f"frame {i} is shared with a row of another image size"))
    for i in np.flatnonzero(first_use < 0):
        add(Problem(rel, keys[int(owner[i])], "frames", f"frame {int(i)} of the row group's pool is used by no slot"))


def validate(
    path: Path,
    *,
    schema_name: str | None = None,
    images: str = "decode",
    workers: int = 1,
    progress: bool = True,
) -> Report:
    """Validate a dataset folder (with `_manifest.json`) or a single shard file.

    Args:
        path: dataset folder or one `.parquet` file (manifest checks are skipped for a lone file).
        schema_name: the row schema to check against where the manifest names none (None: a lone
            file's own, from its Arrow metadata, else sample.point_goal.v1).
        images: "decode" every present image, check JPEG markers only ("header"), or skip ("none").
        workers: processes checking files in parallel.

    Returns:
        A `Report` holding every problem found.
    """
    path = Path(path)
    if images not in IMAGE_MODES:
        raise SocnavError(None, "images", f"'{images}' is not one of {IMAGE_MODES}")
    problems: list[Problem] = []
    manifest: dict[str, Any] | None = None
    if path.is_file():
        root, rels = path.parent, [path.name]
        schema_name = schema_name or _own_schema(path)
    elif path.is_dir():
        root = path
        rels = sorted(
            p.relative_to(root).as_posix()
            for p in root.rglob(f"*{SHARD_SUFFIX}")
            if not any(part.startswith(".") for part in p.relative_to(root).parts)
        )
        try:
            manifest = read_manifest(root)
        except SocnavError as exc:
            problems.append(Problem(MANIFEST_NAME, None, exc.field, exc.reason))
    else:
        raise SocnavError(path, None, "no such file or folder", "give a dataset folder or a .parquet shard")
    schema_name = schema_name or (_own_schema(root / rels[0]) if rels else None) or POINT_GOAL
    if manifest is not None and manifest.get("kind") == "trajectory.v1":  # plan_trajectories output
        from .sim.check import validate_trajectories

        def add(shard, key, fld, message):
            problems.append(Problem(shard, key, fld, message))

        if sha256_text(canonical_json(manifest["config"])) != manifest["config_hash"]:
            add(MANIFEST_NAME, None, "config_hash", "does not match the manifest's config (config edited after the run?)")
        for rel in sorted(set(rels) - {f["path"] for f in manifest["files"]}):
            add(rel, None, None, "on disk but not in the manifest")
        n_files, n_rows = validate_trajectories(root, manifest, add)
        return Report(str(path), problems, n_files, n_rows)
    expected: dict[str, dict[str, Any]] = {}
    if manifest is not None:
        expected = {f["path"]: f for f in manifest["files"]}
        problems.extend(_file_entry_problems(manifest["files"]))
        kind = manifest.get("kind", schema_name)
        if kind not in ROW_SCHEMAS:
            problems.append(Problem(MANIFEST_NAME, None, "kind", f"'{kind}' is not a shard kind this validator knows "
                                    f"({', '.join(ROW_SCHEMAS)}); checking as {schema_name}"))
        else:
            schema_name = kind
        if sha256_text(canonical_json(manifest["config"])) != manifest["config_hash"]:
            problems.append(Problem(MANIFEST_NAME, None, "config_hash", "does not match the manifest's config "
                                    "(config edited after the run?)"))
        for rel in sorted(set(expected) - set(rels)):
            problems.append(Problem(rel, None, None, "listed in the manifest but missing on disk"))
        for rel in sorted(set(rels) - set(expected)):
            problems.append(Problem(rel, None, None, "on disk but not in the manifest"))
    limits, limit_problems = Limits.from_config(manifest["config"] if manifest is not None else None)
    problems.extend(limit_problems)
    tasks = [(rel, _FileTask(str(root), rel, schema_name, expected.get(rel), images, limits)) for rel in rels]
    reports: list[FileReport] = []
    for res in run_items(_check_file, tasks, workers=workers, desc="shards", progress=progress):
        if res.ok:
            reports.append(res.value)
        else:
            problems.append(Problem(res.item_id, None, None, f"could not be checked: {res.message}"))
    for rep in reports:
        problems.extend(rep.problems)
    problems.extend(_global_checks(reports, manifest))
    return Report(str(path), problems, len(rels), sum(r.rows for r in reports))


def _own_schema(path: Path) -> str | None:
    """The row schema a shard names in its Arrow metadata (the writers record it), if one known here."""
    try:
        pf = open_shard(path)
    except SocnavError:
        return None  # unreadable: _check_file reports it
    try:
        meta = pf.schema_arrow.metadata or {}
    finally:
        pf.close()
    name = meta.get(b"socnav.schema", b"").decode("utf-8", "replace")
    return name if name in ROW_SCHEMAS else None


def _file_entry_problems(files: list[dict[str, Any]]) -> list[Problem]:
    """The manifest's file list: no path twice, and each entry's family/split as its path says
    (the loader selects files by these entries)."""
    out, seen = [], set()
    for f in files:
        rel = f["path"]
        if rel in seen:
            out.append(Problem(MANIFEST_NAME, None, "files", f"'{rel}' listed twice"))
        seen.add(rel)
        parts = Path(rel).parts
        for key, value in (("family", parts[-2] if len(parts) >= 2 else None), ("split", Path(rel).name.split("-")[0])):
            if key in f and value is not None and f[key] != value:
                out.append(Problem(MANIFEST_NAME, None, f"files.{key}", f"'{rel}' listed as {key} '{f[key]}'"))
    return out


def _global_checks(reports: list[FileReport], manifest: dict[str, Any] | None) -> list[Problem]:
    out: list[Problem] = []
    first: dict[str, str] = {}
    for rep in reports:
        for key in rep.keys:
            if key in first:
                out.append(Problem(rep.path, key, "key", f"duplicate key (also in {first[key]})"))
            else:
                first[key] = rep.path
    pairs = [p for rep in reports for p in rep.recording_splits]
    listed = (manifest or {}).get("splits", {})
    for rec, splits in overlapping_recordings(pairs).items():
        # Name every file holding the recording in a split other than the manifest's (all, if unlisted).
        for rep in reports:
            for (r, split), key in sorted(rep.recording_splits.items()):
                if r == rec and split != listed.get(rec):
                    out.append(Problem(rep.path, key, "recording_id",
                                       f"recording '{rec}' appears in splits {splits}; this file holds it as {split}"))
    if manifest is None:
        return out
    for rec, split in sorted(set(pairs)):
        if rec in listed and listed[rec] != split:
            out.append(Problem(MANIFEST_NAME, None, "splits", f"recording '{rec}' listed as {listed[rec]} but has {split} rows"))
    total = sum(r.rows for r in reports)
    counts = manifest["counts"]
    if counts["total"] != total:
        out.append(Problem(MANIFEST_NAME, None, "counts.total", f"manifest says {counts['total']}, shards hold {total}"))
    for k in ("by_family", "by_dataset", "by_split", "by_tag"):
        seen: Counter = Counter()
        for rep in reports:
            seen.update(rep.counts[k])
        if k in counts and dict(sorted(seen.items())) != dict(sorted(counts[k].items())):
            out.append(Problem(MANIFEST_NAME, None, f"counts.{k}", f"manifest says {counts[k]}, shards hold {dict(seen)}"))
    return out
