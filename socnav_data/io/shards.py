"""pyarrow adapter: write and read sample shards (Parquet). Every pyarrow.parquet call lives here.

A shard is `{family}/{split}-{index:05d}.parquet`: about 1,000 rows per file in row groups of about
100, JPEG columns stored uncompressed (they are compressed already) and without statistics, the
other columns zstd-compressed. Files are written to a temporary name, fsynced and renamed, so a file
with the final name is always complete.

Point-goal rows are built, checked and merged in their *wide* form (`sample.point_goal.v1`: six JPEG
columns per row) and written, by default, in the frame-once form (`sample.point_goal.v2`): each row
group is pooled on its own (`pool_frames`), so every row group stays self-contained. `expand_frames`
turns a v2 row group back into the wide form, `row_jpegs` reads a row's frames from either.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import ShardError
from ..manifest import sha256_file
from ..schemas import POINT_GOAL_V1, POINT_GOAL_V2, arrow_schema, binary_fields, record_problems
from ..table_checks import table_checker

SHARD_SUFFIX = ".parquet"


@dataclass(frozen=True)
class ShardFile:
    """One written shard: path relative to the dataset folder, counts, digest."""

    path: str
    family: str
    split: str
    samples: int
    sha256: str
    bytes: int


def shard_name(family: str, split: str, index: int) -> str:
    return f"{family}/{split}-{index:05d}{SHARD_SUFFIX}"


def _write_options(schema_name: str) -> dict[str, Any]:
    binary = set(binary_fields(schema_name))
    names = arrow_schema(schema_name).names
    return {
        "compression": {n: ("none" if n in binary else "zstd") for n in names},
        "write_statistics": [n for n in names if n not in binary],
        "use_dictionary": [n for n in names if n not in binary],
        # CRC32 per page: a changed byte is then located to its column and row group on reading.
        "write_page_checksum": True,
    }


def _fsync(path: Path) -> None:
    """Flush a written file to disk before it is renamed into place (a crash then leaves it whole)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp")


OBS_SLOTS = 6  # o_{t-5} .. o_t
OBS_COLUMNS = [f"obs_jpeg_{k}" for k in range(OBS_SLOTS)]


def row_form(schema_name: str) -> str:
    """The schema rows of `schema_name` are built and checked in (v2 files take v1's wide rows)."""
    return POINT_GOAL_V1 if schema_name == POINT_GOAL_V2 else schema_name


def pool_frames(table: pa.Table) -> pa.Table:
    """One row group of wide point-goal rows (`obs_jpeg_0..5`, masked slots null or b"") -> the
    frame-once form: `obs_frame` [6] int32 indexes the row group's frame pool (-1 masked), `frames`
    holds the JPEGs each row adds to it. Equal JPEG bytes are one frame. Deterministic.
    """
    slots = [table.column(c).to_pylist() for c in OBS_COLUMNS]
    index = np.full((table.num_rows, OBS_SLOTS), -1, dtype=np.int32)
    pool: dict[bytes, int] = {}
    added: list[list[bytes]] = []
    for r in range(table.num_rows):
        new: list[bytes] = []
        for k in range(OBS_SLOTS):
            data = slots[k][r]
            if not data:
                continue
            i = pool.get(data)
            if i is None:
                i = pool[data] = len(pool)
                new.append(data)
            index[r, k] = i
        added.append(new)
    out = table.drop_columns(OBS_COLUMNS)
    out = out.append_column("obs_frame", pa.FixedSizeListArray.from_arrays(pa.array(index.ravel(), pa.int32()), OBS_SLOTS))
    out = out.append_column("frames", pa.array(added, pa.list_(pa.binary())))
    return out.cast(arrow_schema(POINT_GOAL_V2))


def expand_frames(table: pa.Table) -> pa.Table:
    """A row group of the frame-once form -> wide rows (`obs_jpeg_0..5`, null where masked); any
    other table as it is."""
    if "obs_frame" not in table.column_names:
        return table
    pool = table.column("frames").combine_chunks().flatten()
    index = column_numpy(table.column("obs_frame"))
    out = table.drop_columns(["obs_frame", "frames"])
    for k, name in enumerate(OBS_COLUMNS):
        out = out.append_column(name, pool.take(pa.array(index[:, k], pa.int32(), mask=index[:, k] < 0)))
    return out.cast(arrow_schema(POINT_GOAL_V1))


def _row_groups(table: pa.Table, schema_name: str, row_group_rows: int) -> Iterator[pa.Table]:
    """`table` (rows of `row_form(schema_name)`) cut into the row groups of a file of `schema_name`."""
    for start in range(0, table.num_rows, row_group_rows):
        part = table.slice(start, row_group_rows)
        yield pool_frames(part) if schema_name == POINT_GOAL_V2 else part


def write_table_tmp(table: pa.Table, path: Path, schema_name: str, row_group_rows: int) -> Path:
    """Encode `table` (rows of `row_form(schema_name)`) as a Parquet file of `schema_name` into the
    temporary name of `path` (see `commit_file`), one row group per `row_group_rows` rows."""
    tmp = _tmp_name(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with pq.ParquetWriter(tmp, arrow_schema(schema_name), **_write_options(schema_name)) as writer:
            for part in _row_groups(table, schema_name, row_group_rows):
                writer.write_table(part, row_group_size=max(part.num_rows, 1))
    except (OSError, pa.ArrowException) as exc:
        tmp.unlink(missing_ok=True)
        raise ShardError(path, None, f"cannot write shard: {exc}") from exc
    return tmp


def commit_file(path: Path) -> tuple[str, int]:
    """fsync the temporary file of `path`, rename it into place, hash it (from the page cache).

    Returns (sha256, size in bytes). Until the rename, no file with the final name exists.
    """
    tmp = _tmp_name(path)
    try:
        _fsync(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ShardError(path, None, f"cannot write shard: {exc}") from exc
    return sha256_file(path), path.stat().st_size


def rows_to_table(rows: list[dict[str, Any]], schema_name: str) -> pa.Table:
    """Convert rows to an Arrow table of the schema and check every value (vectorised).

    Raises `ShardError` naming the key and fields of each bad row: the stage built an invalid row.
    """
    try:
        table = pa.Table.from_pylist(rows, schema=arrow_schema(schema_name))
    except (pa.ArrowException, TypeError, ValueError, OverflowError) as exc:
        # A wrong type or list size: find the rows with the detailed per-row validator.
        binary = set(binary_fields(schema_name))
        bad = []
        for rec in rows:
            problems = record_problems(schema_name, {k: v for k, v in rec.items() if k not in binary})
            bad.extend(f"row {rec.get('key')} [{f}]: {m}" for f, m in problems)
        raise ShardError(None, None, "; ".join(bad) or f"rows do not convert to {schema_name}: {exc}",
                         "the stage built an invalid row; please report it") from exc
    violations = table_checker(schema_name)(table)
    if violations:
        keys = table.column("key").to_pylist()
        detail = "; ".join(f"row {keys[int(v.rows[0])]} [{v.field}]: {v.message}" for v in violations)
        raise ShardError(None, ", ".join(v.field for v in violations), detail,
                         "the stage built an invalid row; please report it")
    return table


class ShardWriter:
    """Collect rows of one (family, split) and write them in files of `rows_per_file`.

    Rows arrive in `row_form(schema_name)` (a v2 file takes wide v1 rows and pools each row group).
    Rows (dicts via `write`, or Arrow tables already checked via `write_table`) must arrive in their
    final order (sorted by key). Dict rows are converted and checked a file at a time (one vectorised
    pass); a bad row raises `ShardError` naming its key and fields. A file is encoded on one
    background thread and fsynced, renamed into place and hashed on another (pyarrow, file I/O and
    hashlib release the GIL) while the next file's rows arrive; at most one file is being encoded,
    so memory holds at most two files of rows.
    Use as a context manager, or call `close()`, which returns every file written.
    """

    def __init__(
        self,
        folder: Path,
        family: str,
        split: str,
        schema_name: str,
        rows_per_file: int = 1000,
        row_group_rows: int = 100,
        validate: bool = True,
    ) -> None:
        self.folder = Path(folder)
        self.family, self.split = family, split
        self.schema_name = schema_name
        self.row_schema = row_form(schema_name)
        self.schema = arrow_schema(self.row_schema)
        self.rows_per_file, self.row_group_rows = rows_per_file, row_group_rows
        self.validate = validate
        self._rows: list[dict[str, Any]] = []
        self._tables: list[pa.Table] = []
        self._buffered = 0
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="shard-writer")
        self._hasher = ThreadPoolExecutor(max_workers=1, thread_name_prefix="shard-commit")
        self._in_flight: Future[tuple[str, int, Future[tuple[str, int]]]] | None = None
        self._written: list[tuple[str, int, Future[tuple[str, int]]]] = []
        self.files: list[ShardFile] = []

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._hasher.shutdown(wait=True)

    def write(self, rec: dict[str, Any]) -> None:
        """Buffer one row."""
        self._rows.append(rec)
        if len(self._rows) + self._buffered >= self.rows_per_file:
            self._rows_to_table()

    def write_table(self, table: pa.Table) -> None:
        """Buffer rows that are already a checked Arrow table of this schema."""
        self._rows_to_table()
        self._add_table(table)

    def _add_table(self, table: pa.Table) -> None:
        if table.schema != self.schema:
            table = table.cast(self.schema)
        self._tables.append(table)
        self._buffered += table.num_rows
        while self._buffered >= self.rows_per_file:
            self._flush(self.rows_per_file)

    def _rows_to_table(self) -> None:
        if self._rows:
            rows, self._rows = self._rows, []
            if self.validate:
                table = rows_to_table(rows, self.row_schema)
            else:
                table = pa.Table.from_pylist(rows, schema=self.schema)
            self._add_table(table)

    def _flush(self, n: int) -> None:
        if self._buffered == 0:
            return
        table = pa.concat_tables(self._tables)
        head, rest = table.slice(0, n), table.slice(n)
        rel = shard_name(self.family, self.split, len(self._written) + (self._in_flight is not None))
        self._collect()
        self._in_flight = self._pool.submit(self._write_file, head, rel)
        self._tables = [rest] if rest.num_rows else []
        self._buffered = rest.num_rows

    def _write_file(self, table: pa.Table, rel: str) -> tuple[str, int, Future[tuple[str, int]]]:
        path = self.folder / rel
        write_table_tmp(table, path, self.schema_name, self.row_group_rows)
        # fsync, rename and hash on a third thread: the disk flush overlaps the next file's encoding.
        return rel, table.num_rows, self._hasher.submit(commit_file, path)

    def _collect(self) -> None:
        """Wait for the file being encoded; re-raise its error here, in the caller's thread."""
        if self._in_flight is not None:
            fut, self._in_flight = self._in_flight, None
            self._written.append(fut.result())

    def close(self) -> list[ShardFile]:
        """Write what is left; return every file written."""
        try:
            self._rows_to_table()
            self._flush(self._buffered)
            self._collect()
            self.files = []
            for rel, n, done in self._written:
                sha, size = done.result()
                self.files.append(ShardFile(rel, self.family, self.split, n, sha, size))
        finally:
            self._pool.shutdown(wait=True)
            self._hasher.shutdown(wait=True)
        return self.files


def write_rows_streaming(
    path: Path, rows: Iterator[dict[str, Any]], schema_name: str, row_group_rows: int = 100
) -> int:
    """Check and write rows (of `row_form(schema_name)`) to one Parquet file of `schema_name`, one row
    group at a time (memory: one row group).

    Written to a temporary name and renamed. Returns the number of rows written.
    """
    schema = arrow_schema(schema_name)
    rows_schema = row_form(schema_name)
    tmp = _tmp_name(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    try:
        with pq.ParquetWriter(tmp, schema, **_write_options(schema_name)) as writer:
            batch: list[dict[str, Any]] = []
            for rec in rows:
                batch.append(rec)
                if len(batch) >= row_group_rows:
                    for part in _row_groups(rows_to_table(batch, rows_schema), schema_name, row_group_rows):
                        writer.write_table(part)
                    n, batch = n + len(batch), []
            if batch:
                for part in _row_groups(rows_to_table(batch, rows_schema), schema_name, row_group_rows):
                    writer.write_table(part)
                n += len(batch)
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException as exc:  # also a kill (KeyboardInterrupt): no half-written temporary stays
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError | pa.ArrowException):
            raise ShardError(path, None, f"cannot write: {exc}") from exc
        raise
    return n


def open_shard(path: Path, verify_checksums: bool = False) -> pq.ParquetFile:
    """Open a shard, raising `ShardError` for a file that is not complete Parquet.

    `verify_checksums` makes every page read check its CRC (written by our writers).
    """
    try:
        return pq.ParquetFile(path, page_checksum_verification=verify_checksums)
    except FileNotFoundError as exc:
        raise ShardError(path, None, "file missing") from exc
    except (OSError, pa.ArrowException) as exc:
        raise ShardError(path, None, f"not a readable Parquet file (truncated or corrupt?): {exc}") from exc


def iter_row_groups(path: Path, columns: list[str] | None = None) -> Iterator[pa.Table]:
    """Row groups of one shard as Arrow tables."""
    pf = open_shard(path)
    for i in range(pf.num_row_groups):
        yield pf.read_row_group(i, columns=columns)


def read_row_group(path: Path, index: int, columns: list[str] | None = None) -> pa.Table:
    return open_shard(path).read_row_group(index, columns=columns)


def row_group_sizes(path: Path) -> list[int]:
    """Rows per row group, from the footer only."""
    md = open_shard(path).metadata
    return [md.row_group(i).num_rows for i in range(md.num_row_groups)]


def column_numpy(col: pa.ChunkedArray | pa.Array) -> np.ndarray:
    """A (nested) fixed-size-list or scalar numeric column as a dense numpy array [N, ...]."""
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if arr.null_count and pa.types.is_fixed_size_list(arr.type):
        # An optional column (map_xy_m of non-sim rows): null rows become NaN, the others keep their values.
        valid = arr.is_valid().to_numpy(zero_copy_only=False)
        inner = column_numpy(arr.filter(arr.is_valid()))
        out = np.full((len(arr), *inner.shape[1:]), np.nan)
        out[valid] = inner
        return out
    shape = [len(arr)]
    while pa.types.is_fixed_size_list(arr.type):
        shape.append(arr.type.list_size)
        arr = arr.flatten()
    return arr.to_numpy(zero_copy_only=False).reshape(shape)


def table_columns(table: pa.Table) -> dict[str, Any]:
    """A row group as columns: numpy arrays for numbers and fixed-size lists, Python lists otherwise;
    the frame pool of the frame-once layout (`frames`) as one flat list of JPEGs (see `row_jpegs`)."""
    out: dict[str, Any] = {}
    for name, col in zip(table.column_names, table.columns, strict=True):
        typ = col.type
        if name == "frames" and "obs_frame" in table.column_names:
            out[name] = col.combine_chunks().flatten().to_pylist()
            continue
        if pa.types.is_fixed_size_list(typ) or pa.types.is_integer(typ) or pa.types.is_floating(typ) or pa.types.is_boolean(typ):
            out[name] = column_numpy(col)
        else:
            out[name] = col.to_pylist()
    return out


def read_columns(path: Path, columns: list[str]) -> dict[str, list[Any]]:
    """Whole columns of one shard as Python lists (for light columns: keys, tags)."""
    table = open_shard(path).read(columns=columns)
    return {c: table.column(c).to_pylist() for c in columns}


def read_rows(path: Path, rows: list[int]) -> list[dict[str, Any]]:
    """Rows of one shard by index, as dicts (point-goal rows in the wide form, `obs_jpeg_0..5`); only
    the row groups holding them are read."""
    pf = open_shard(path)
    sizes = [pf.metadata.row_group(i).num_rows for i in range(pf.num_row_groups)]
    starts = np.cumsum([0, *sizes])
    bad = [r for r in rows if not 0 <= r < starts[-1]]
    if bad:
        raise ShardError(path, None, f"rows {bad[:5]} out of range (the file has {int(starts[-1])} rows)")
    out: dict[int, dict[str, Any]] = {}
    for g in sorted({int(np.searchsorted(starts, r, side="right") - 1) for r in rows}):
        table = expand_frames(pf.read_row_group(g))
        for r in rows:
            if starts[g] <= r < starts[g + 1]:
                out[r] = table.slice(r - int(starts[g]), 1).to_pylist()[0]
    return [out[r] for r in rows]


def row_jpegs(cols: dict[str, Any], r: int) -> list[bytes | None]:
    """The six observation JPEGs of row `r` of a row group read with `table_columns`, None where masked.

    Works for every sample layout this package writes or has written: `obs_jpeg_0..5` columns (masked
    slots b"" or null) and the frame-once layout (a row-group frame pool indexed per slot).
    """
    if "obs_frame" in cols:
        pool, idx = cols["frames"], cols["obs_frame"][r]
        return [pool[int(i)] if i >= 0 else None for i in idx]
    return [cols[f"obs_jpeg_{k}"][r] or None for k in range(OBS_SLOTS)]


def read_wide(path: Path) -> pa.Table:
    """A whole shard with point-goal rows in the wide form (`obs_jpeg_0..5`); for small files and tests
    (it holds the file in memory: stream with `iter_row_groups` + `expand_frames` otherwise)."""
    pf = open_shard(path)
    tables = [expand_frames(pf.read_row_group(g)) for g in range(pf.num_row_groups)]
    return pa.concat_tables(tables) if tables else pf.schema_arrow.empty_table()
