"""Benchmark: shard write/read against bare pyarrow (the limit) and webdataset (the field's usual
choice), the PyTorch loader with JPEG decoding against decoding the same JPEGs alone, and the two
sample layouts against each other: v1 (six JPEG columns in every row) and v2 (each frame once per row
group, the default since issue 13): bytes per sample and loader samples/s for both.

    .venv/bin/python bench/shards.py [--samples N] [--workers 2]

Everything runs in one process on the same N samples (real demo samples: 6 JPEGs of 224x160 each),
so the ratios compare like with like on this machine. Targets (issue 2): write and read >= 0.8x bare
pyarrow, >= 2x webdataset; loader >= 0.8x the decode limit.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from socnav_data.episode import read_episode  # noqa: E402
from socnav_data.io.jpeg import decode_rgb  # noqa: E402
from socnav_data.io.shards import ShardWriter, iter_row_groups, table_columns  # noqa: E402
from socnav_data.manifest import canonical_json, sha256_text, write_manifest  # noqa: E402
from socnav_data.samples import SampleSpec, build_samples  # noqa: E402
from socnav_data.schemas import arrow_schema, binary_fields  # noqa: E402
from socnav_data.synthetic import WalkSpec, make_episode  # noqa: E402

SCHEMA = "sample.point_goal.v1"  # the bare-pyarrow and webdataset comparisons take the wide rows
LAYOUTS = {"v1 per-sample": "sample.point_goal.v1", "v2 frames-once": "sample.point_goal.v2"}
ROWS_PER_FILE, ROW_GROUP = 1000, 100


def make_rows(n: int, tmp: Path) -> list[dict]:
    """n real sample rows from synthetic episodes (rate 5 Hz so that few episodes suffice)."""
    rows: list[dict] = []
    spec = SampleSpec(sample_rate_hz=5.0)
    i = 0
    while len(rows) < n:
        ep = read_episode(make_episode(tmp / "eps", f"bench_{i:03d}", seed=i, spec=WalkSpec(duration_s=60.0)))
        rows.extend(build_samples(ep, spec, "train"))
        i += 1
    return rows[:n]  # keys {episode}/{anchor}: unique and sorted, episodes in id order


def timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


# -- writers --------------------------------------------------------------------------------------
def write_ours(rows, out: Path, schema: str = SCHEMA) -> None:
    w = ShardWriter(out, "sim", "train", schema, ROWS_PER_FILE, ROW_GROUP)
    for r in rows:
        w.write(r)
    files = [f.__dict__ for f in w.close()]
    total = sum(f["samples"] for f in files)
    write_manifest(out, {
        "stage": "bench", "kind": schema, "config": {}, "config_hash": sha256_text(canonical_json({})), "inputs": [],
        "inputs_digest": "0" * 64, "files": files, "counts": {"total": total}, "skipped": [],
    })


def write_pyarrow(rows, out: Path) -> None:
    schema = arrow_schema(SCHEMA)
    out.mkdir(parents=True, exist_ok=True)
    for i in range(0, len(rows), ROWS_PER_FILE):
        table = pa.Table.from_pylist(rows[i : i + ROWS_PER_FILE], schema=schema)
        pq.write_table(table, out / f"{i // ROWS_PER_FILE:05d}.parquet", row_group_size=ROW_GROUP)


def _wds_sample(r: dict, binary: list[str]) -> dict:
    meta = {k: v for k, v in r.items() if k not in binary}
    s = {"__key__": r["key"].replace("/", "_"), "json": json.dumps(meta).encode()}
    for k, name in enumerate(binary):
        s[f"obs{k}.jpg"] = r[name] or b""
    return s


def write_wds(rows, out: Path) -> None:
    import webdataset as wds

    out.mkdir(parents=True, exist_ok=True)
    binary = binary_fields(SCHEMA)
    with wds.ShardWriter(str(out / "%05d.tar"), maxcount=ROWS_PER_FILE, verbose=0) as sink:
        for r in rows:
            sink.write(_wds_sample(r, binary))


# -- readers: each yields every sample with its arrays and JPEG bytes in Python hands ------------------
def read_ours(out: Path) -> int:
    n = 0
    for f in sorted(out.rglob("*.parquet")):
        for table in iter_row_groups(f):
            cols = table_columns(table)
            for r in range(table.num_rows):
                sample = {k: v[r] for k, v in cols.items()}
                n += len(sample)
    return n


def read_pyarrow(out: Path) -> int:
    n = 0
    for f in sorted(out.rglob("*.parquet")):
        table = pq.ParquetFile(f).read()
        cols = {}
        for name, col in zip(table.column_names, table.columns, strict=True):
            arr = col.combine_chunks()
            if arr.null_count:  # an optional column (map_xy_m of non-sim rows): Python values
                cols[name] = arr.to_pylist()
                continue
            shape = [len(arr)]
            while pa.types.is_fixed_size_list(arr.type):
                shape.append(arr.type.list_size)
                arr = arr.flatten()
            if pa.types.is_integer(arr.type) or pa.types.is_floating(arr.type) or pa.types.is_boolean(arr.type):
                cols[name] = arr.to_numpy(zero_copy_only=False).reshape(shape)
            else:
                cols[name] = arr.to_pylist()
        for r in range(table.num_rows):
            sample = {k: v[r] for k, v in cols.items()}
            n += len(sample)
    return n


def read_wds(out: Path) -> int:
    import webdataset as wds

    n = 0
    urls = [str(p) for p in sorted(out.glob("*.tar"))]
    for s in wds.WebDataset(urls, shardshuffle=False, empty_check=False):
        meta = json.loads(s["json"])
        sample = {k: np.asarray(v) if isinstance(v, list) else v for k, v in meta.items()}
        sample.update({k: v for k, v in s.items() if k.endswith(".jpg")})
        n += len(sample)
    return n


# -- loader vs decode limit -------------------------------------------------------------------------
def _decode_chunk(blobs: list[bytes]) -> int:
    return sum(decode_rgb(b).shape[0] for b in blobs)


def _decode_into_shared_batches(chunks: list[list[bytes]]) -> int:
    """Decode each chunk (one batch of samples) into a fresh shared-memory batch, as a loader must."""
    import torch

    from socnav_data.training.dataset import _populate

    n = 0
    for blobs in chunks:
        shape = (len(blobs), 160, 224, 3)
        base = torch.empty(0, dtype=torch.uint8)
        storage = base._typed_storage()._new_shared(int(np.prod(shape)), device=base.device)
        out = base.new(storage).view(shape)
        _populate(out.data_ptr(), out.numel())
        view = out.numpy()
        for i, b in enumerate(blobs):
            decode_rgb(b, out=view[i])
        n += len(blobs)
    return n


def delivery_limit(rows, workers: int) -> float:
    """Samples/s when `workers` processes decode the same JPEGs into fresh shared-memory batches of 32
    samples (what any multi-process loader must produce), without reading shards or batching metadata."""
    binary = binary_fields(SCHEMA)
    per_sample = [[r[b] for b in binary if r[b]] for r in rows]
    batches = [sum(per_sample[i : i + 32], []) for i in range(0, len(per_sample), 32)]
    parts = [batches[i::workers] for i in range(workers)]
    with mp.get_context("fork").Pool(workers) as pool:
        pool.map(_decode_into_shared_batches, [[p[0]] for p in parts])
        t = time.perf_counter()
        pool.map(_decode_into_shared_batches, parts)
        return len(rows) / (time.perf_counter() - t)


def decode_limit(rows, workers: int) -> float:
    """Samples/s when `workers` processes only decode the same JPEGs (no reading, no batching)."""
    binary = binary_fields(SCHEMA)
    per_sample = [[r[b] for b in binary if r[b]] for r in rows]
    chunks = [sum(per_sample[i::workers], []) for i in range(workers)]
    ctx = mp.get_context("fork")
    with ctx.Pool(workers) as pool:
        pool.map(_decode_chunk, [[c[0]] for c in chunks])  # warm up the workers
        t = time.perf_counter()
        pool.map(_decode_chunk, chunks)
        return len(rows) / (time.perf_counter() - t)


def loader_rate(out: Path, workers: int, batched: bool) -> float:
    """Samples/s of DataLoader(ShardDataset) with `workers` workers decoding, batches of 32, after warm-up.

    batched=False: per-sample items collated by the DataLoader; True: batches built in the workers.
    """
    import torch

    from socnav_data.training.dataset import ShardDataset

    ds = ShardDataset(out, "train", shuffle=True, seed=0, batch_size=32, batched=batched)
    dl = torch.utils.data.DataLoader(ds, batch_size=None if batched else 32, num_workers=workers,
                                     multiprocessing_context="fork")
    it = iter(dl)
    first = next(it)  # workers started and warm
    n = 0
    t = time.perf_counter()
    for batch in it:
        n += batch["obs"].shape[0]
    rate = n / (time.perf_counter() - t)
    assert first["obs"].dtype == torch.uint8
    return rate


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=6000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3, help="best of this many runs per measurement")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="socnav-bench-"))
    try:
        rows = make_rows(args.samples, tmp)
        mb = sum(len(r[b] or b"") for r in rows for b in binary_fields(SCHEMA)) / 1e6
        print(f"{len(rows)} samples, {mb:.1f} MB of JPEG, {ROWS_PER_FILE} rows/file, {ROW_GROUP} rows/row group")
        results: dict[str, dict[str, float]] = {}
        for name, write, read in (("socnav", write_ours, read_ours), ("pyarrow", write_pyarrow, read_pyarrow),
                                  ("webdataset", write_wds, read_wds)):
            w_best, r_best = float("inf"), float("inf")
            for k in range(args.repeats):
                out = tmp / f"{name}-{k}"
                w_best = min(w_best, timed(lambda out=out, write=write: write(rows, out)))
                r_best = min(r_best, timed(lambda out=out, read=read: read(out)))
                if k:
                    shutil.rmtree(out)
            results[name] = {"write": len(rows) / w_best, "read": len(rows) / r_best}
        print(f"{'':12s}{'write/s':>10s}{'read/s':>10s}")
        for name, r in results.items():
            print(f"{name:12s}{r['write']:10.0f}{r['read']:10.0f}")
        ours, pa_, wds_ = results["socnav"], results["pyarrow"], results["webdataset"]
        checks = []
        for op in ("write", "read"):
            checks.append((f"{op}: socnav / pyarrow", ours[op] / pa_[op], 0.8))
            checks.append((f"{op}: socnav / webdataset", ours[op] / wds_[op], 2.0))
        layouts = {}
        for label, schema in LAYOUTS.items():
            out = tmp / f"layout-{schema}"
            w = timed(lambda out=out, schema=schema: write_ours(rows, out, schema))
            size = sum(f.stat().st_size for f in out.rglob("*.parquet"))
            rate = max(loader_rate(out, args.workers, True) for _ in range(args.repeats))
            layouts[label] = {"bytes": size / len(rows), "write": len(rows) / w, "loader": rate}
        print(f"{'layout':16s}{'bytes/sample':>14s}{'write/s':>10s}{'loader/s':>10s}")
        for label, r in layouts.items():
            print(f"{label:16s}{r['bytes']:14.0f}{r['write']:10.0f}{r['loader']:10.0f}")
        v1, v2 = layouts["v1 per-sample"], layouts["v2 frames-once"]
        print(f"v2 stores {v1['bytes'] / v2['bytes']:.2f}x fewer bytes per sample than v1")
        checks.append(("loader v2 / v1 (batched)", v2["loader"] / v1["loader"], 0.95))
        checks.append(("bytes v1 / v2", v1["bytes"] / v2["bytes"], 3.0))
        limit = max(decode_limit(rows, args.workers) for _ in range(args.repeats))
        delivery = max(delivery_limit(rows, args.workers) for _ in range(args.repeats))
        default = tmp / f"layout-{LAYOUTS['v2 frames-once']}"  # what build-samples writes
        batched = layouts["v2 frames-once"]["loader"]
        collated = max(loader_rate(default, args.workers, False) for _ in range(args.repeats))
        print(f"decode alone ({args.workers} processes) {limit:.0f} samples/s; DataLoader ({args.workers} workers, "
              f"decoding, v2 shards): batched in workers {batched:.0f}, per-sample + default collate {collated:.0f} samples/s")
        checks.append(("loader (batched) / decode", batched / limit, 0.8))
        checks.append(("loader (collate) / decode", collated / limit, 0.0))
        print(f"decode into fresh shared-memory batches ({args.workers} processes) {delivery:.0f} samples/s "
              f"(the loader's delivery limit: decode plus handing pixels to another process)")
        checks.append(("loader (batched) / delivery", batched / delivery, 0.8))
        ok = True
        for label, ratio, target in checks:
            met = ratio >= target
            ok &= met
            print(f"{label:28s} {ratio:6.2f}x  (target >= {target}x: {'met' if met else 'MISSED'})")
        return 0 if ok else 1
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
