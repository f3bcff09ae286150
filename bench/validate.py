"""Benchmark: `socnav validate` throughput against the naive validator it replaces.

    .venv/bin/python bench/validate.py [--samples N]

Same shards, one run: our validator with images unchecked, JPEG markers checked, and every JPEG
decoded (the default), one process; against the naive way (every row to a Python dict, then
`jsonschema.validate` per row), which the architecture rules out for millions of samples.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import jsonschema
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shards import SCHEMA, make_rows, write_ours  # noqa: E402

from socnav_data.schemas import binary_fields, load_schema  # noqa: E402
from socnav_data.validate import validate  # noqa: E402


def naive(folder: Path) -> int:
    schema = dict(load_schema(SCHEMA))
    binary = set(binary_fields(SCHEMA))
    schema["properties"] = {k: v for k, v in schema["properties"].items() if k not in binary}
    schema["required"] = [k for k in schema["required"] if k not in binary]
    n = 0
    for f in sorted(folder.rglob("*.parquet")):
        for row in pq.read_table(f).drop_columns(sorted(binary)).to_pylist():
            jsonschema.validate(row, schema)
            n += 1
    return n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=3000)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="socnav-bench-validate-"))
    try:
        rows = make_rows(args.samples, tmp)
        write_ours(rows, tmp / "ds")
        del rows
        rates = {}
        for mode in ("none", "header", "decode"):
            t = time.perf_counter()
            report = validate(tmp / "ds", images=mode, progress=False)
            rates[mode] = report.samples / (time.perf_counter() - t)
            assert report.ok, report.problems[:3]
        t = time.perf_counter()
        n = naive(tmp / "ds")
        rates["naive jsonschema"] = n / (time.perf_counter() - t)
        for name, rate in rates.items():
            print(f"{name:18s} {rate:10.0f} samples/s")
        print(f"schema checks: socnav (images none) / naive = {rates['none'] / rates['naive jsonschema']:.1f}x; "
              f"1M samples with every JPEG decoded: {1e6 / rates['decode'] / 60:.1f} min on one core")
        return 0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
