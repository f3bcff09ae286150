"""Validate plan_trajectories output: every trajectory file against its manifest and `trajectory.v1`.

Per file: sha256 and size against the manifest, Parquet footer and page checksums, Arrow columns, every
value against the JSON Schema (compiled into Arrow checks, NaN/inf included), and rules the schema
cannot state: x/y/yaw of one length, points about `step_m` apart (recovery noise allowed), `length_m`
the polyline's length, start/goal the first/last points, a recovery's parent present and standard,
keys unique. The manifest's counts are checked against the rows. Files are streamed in bounded
batches (see `validate_trajectories`).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa

from ..errors import SocnavError
from ..io.shards import open_shard
from ..manifest import sha256_file
from ..schemas import arrow_schema
from ..table_checks import table_checker

if TYPE_CHECKING:
    import pyarrow.parquet as pq

SCHEMA = "trajectory.v1"
STEP_SLACK = 1.5  # a point may be this many steps from the next (resampling rounds up) ...
NOISE_SIGMAS = 8.0  # ... plus this many recovery noise sigmas, twice (both ends move)
POINT_FIELDS = ("x_m", "y_m", "yaw_rad")  # the long list columns
BATCH_BYTES = 64 * 2**20  # decoded bytes a batch aims at
BATCH_MAX_ROWS = 1024
MAX_LISTED = 20  # rows reported per file and field


def validate_trajectories(root: Path, manifest: dict[str, Any], problem) -> tuple[int, int]:
    """Check the files a plan manifest lists; `problem(shard, key, field, message)` collects findings.

    Files are read a row group at a time, in batches of about `BATCH_BYTES` of decoded values (fewer
    rows where rows are long), so memory stays bounded by one row group's pages and one batch (and
    the largest single row), not by the file. Per file and field at most `MAX_LISTED` rows
    are reported, then one line counts the rest.

    Returns (files checked, rows).
    """
    root = Path(root)
    state = _State()
    for entry in manifest["files"]:
        _check_file(root, entry, state, problem)
    for rel, key, parent in state.parents:
        if parent not in state.standard_keys:
            problem(rel, key, "parent_key", f"'{parent}' is not a standard trajectory of this output")
    counts = manifest["counts"]
    if counts.get("total") != state.rows:
        problem("_manifest.json", None, "counts.total", f"manifest says {counts.get('total')}, files hold {state.rows}")
    by_tag = counts.get("by_tag", {})
    for kind in ("standard", "recovery"):
        if kind in by_tag and by_tag[kind] != state.kinds[kind]:
            problem("_manifest.json", None, f"counts.by_tag.{kind}",
                    f"manifest says {by_tag[kind]}, files hold {state.kinds[kind]}")
    return len(manifest["files"]), state.rows


@dataclass
class _State:
    """What the checks across files need: the key of every row (not its points)."""

    rows: int = 0
    kinds: Counter[str] = field(default_factory=Counter)
    keys: dict[str, str] = field(default_factory=dict)
    standard_keys: set[str] = field(default_factory=set)
    parents: list[tuple[str, str, str]] = field(default_factory=list)


def _batches(pf: pq.ParquetFile) -> Iterator[pa.RecordBatch]:
    """The file's rows in batches of about BATCH_BYTES of decoded values, one row group at a time.

    One row group at a time: asked for the whole file, pyarrow reads row groups ahead and held the
    whole decoded file (measured: 490 MB of 480 MB file for 1-row batches, 150 MB this way)."""
    md = pf.metadata
    for i in range(md.num_row_groups):
        rg = md.row_group(i)
        per_row = rg.total_byte_size / max(rg.num_rows, 1)
        rows = int(max(1, min(BATCH_MAX_ROWS, BATCH_BYTES // max(per_row, 1.0))))
        yield from pf.iter_batches(batch_size=rows, row_groups=[i], use_threads=False)


def _check_file(root: Path, entry: dict[str, Any], state: _State, problem) -> None:
    rel = entry["path"]
    path = root / rel
    if not path.is_file():
        problem(rel, None, None, "listed in the manifest but missing on disk")
        return
    if path.stat().st_size != entry["bytes"]:
        problem(rel, None, None, f"size {path.stat().st_size} bytes, manifest says {entry['bytes']}")
    if sha256_file(path) != entry["sha256"]:
        problem(rel, None, None, "sha256 differs from the manifest's (changed after the run)")
    try:
        pf = open_shard(path, verify_checksums=True)
        have_schema = pf.schema_arrow
    except SocnavError as exc:
        problem(rel, None, None, exc.reason)
        return
    except (OSError, pa.ArrowException) as exc:
        problem(rel, None, None, f"unreadable: {exc}")
        return
    want = arrow_schema(SCHEMA)
    if not have_schema.equals(want, check_metadata=False):
        have = {f.name: f for f in have_schema}
        for f in want:
            if f.name not in have:
                problem(rel, None, f.name, "column missing")
            elif have[f.name].type != f.type:
                problem(rel, None, f.name, f"type {have[f.name].type}, expected {f.type}")
            elif have[f.name].nullable != f.nullable:
                problem(rel, None, f.name, "nullable, expected not null")
        for name in set(have) - set(want.names):
            problem(rel, None, name, "unexpected column")
        return
    checker = table_checker(SCHEMA)
    reported: Counter[str] = Counter()

    def row_problem(key: str | None, fld: str, msg: str) -> None:
        reported[fld] += 1
        if reported[fld] <= MAX_LISTED:
            problem(rel, key, fld, msg)

    n = 0
    try:
        for batch in _batches(pf):
            table = pa.Table.from_batches([batch])
            key_col = table.column("key").to_pylist()
            for v in checker(table):
                for r in v.rows:
                    row_problem(key_col[r], v.field, v.message)
            for rec in _records(table):
                _check_row(rel, rec, state, row_problem)
            n += table.num_rows
    except (OSError, pa.ArrowException) as exc:  # a page checksum or a corrupt page, part way through
        problem(rel, None, None, f"unreadable after {n} rows: {exc}")
    for fld, k in sorted(reported.items()):
        if k > MAX_LISTED:
            problem(rel, None, fld, f"{k - MAX_LISTED} more problems in this field (the first {MAX_LISTED} are listed)")
    state.rows += n
    if n != entry["samples"]:
        problem(rel, None, None, f"{n} rows, manifest says {entry['samples']}")


def _records(table: pa.Table) -> Iterator[dict[str, Any]]:
    """Rows as dicts; the point lists as numpy views of the batch (never Python lists of floats)."""
    scalar = {name: table.column(name).to_pylist() for name in table.column_names if name not in POINT_FIELDS}
    points = {}
    for name in POINT_FIELDS:
        arr = table.column(name).combine_chunks()
        offsets = arr.offsets.to_numpy()  # of this (maybe sliced) array, into its parent's values
        # flatten(): this slice's values only; null items become NaN (the checker reports them)
        points[name] = (offsets - offsets[0], arr.flatten().to_numpy(zero_copy_only=False))
    for i in range(table.num_rows):
        rec = {name: col[i] for name, col in scalar.items()}
        for name, (offsets, values) in points.items():
            rec[name] = values[offsets[i] : offsets[i + 1]]
        yield rec


def _check_row(rel: str, rec: dict[str, Any], state: _State, row_problem) -> None:
    key = rec["key"]
    if key in state.keys:
        row_problem(key, "key", f"duplicate key (also in {state.keys[key]})")
    state.keys[key] = rel
    state.kinds[rec["kind"]] += 1
    if rec["kind"] == "standard":
        state.standard_keys.add(key)
    else:
        state.parents.append((rel, key, rec["parent_key"]))
    for msg, fld in _row_problems(rec):
        row_problem(key, fld, msg)


def _row_problems(rec: dict[str, Any]) -> list[tuple[str, str]]:
    out = []
    x, y, yaw = (np.asarray(rec[k], dtype=np.float64) for k in ("x_m", "y_m", "yaw_rad"))
    if not (x.size == y.size == yaw.size):
        return [(f"x_m, y_m, yaw_rad have {x.size}, {y.size}, {yaw.size} points", "x_m")]
    if x.size < 2:
        return [("fewer than 2 points", "x_m")]
    steps = np.hypot(np.diff(x), np.diff(y))
    limit = rec["step_m"] * STEP_SLACK + 2 * NOISE_SIGMAS * rec["noise_std_m"]
    if steps.max() > limit:
        out.append((f"points {steps.max():.3f} m apart at index {int(steps.argmax())} (step_m {rec['step_m']})", "x_m"))
    if abs(steps.sum() - rec["length_m"]) > 1e-6 * max(1.0, rec["length_m"]):
        out.append((f"length_m {rec['length_m']:.4f} but the points span {steps.sum():.4f} m", "length_m"))
    for fld, i in (("start_xy_m", 0), ("goal_xy_m", -1)):
        if np.hypot(rec[fld][0] - x[i], rec[fld][1] - y[i]) > 1e-9:
            out.append((f"{fld} is not the {'first' if i == 0 else 'last'} point", fld))
    if rec["kind"] == "standard" and (rec["side"] or rec["parent_key"] or rec["prefix_points"]):
        out.append(("a standard trajectory with recovery fields set", "kind"))
    if rec["kind"] == "recovery" and (rec["side"] not in ("left", "right") or not 0 < rec["prefix_points"] < x.size):
        out.append((f"recovery side '{rec['side']}' / prefix_points {rec['prefix_points']} inconsistent", "side"))
    if rec["kind"] == "recovery" and rec["side"] in ("left", "right"):
        sign = 1 if rec["side"] == "left" else -1
        if sign * rec["heading_offset_rad"] <= 0:
            out.append((f"a {rec['side']} start turned {rec['heading_offset_rad']:.3f} rad faces the path", "heading_offset_rad"))
    return out
