"""The dataset card: `README.md` in a samples dataset folder, ready for a Hugging Face Hub upload.

    dataset_card(dataset_dir, manifest) -> str        write_card(dataset_dir, manifest=None) -> Path

A YAML front matter block for the Hub (licence, task categories, tags, size category, and `configs` whose
`data_files` globs match our shard paths `{family}/{split}-*.parquet`: a `default` config over every
family and one config per family, each with only the splits it has files for), then Markdown: what the
folder holds (counts by family, dataset, split and tag, image sizes, skipped inputs), the schema versions,
how to load it (our loader, pyarrow, DuckDB, Hugging Face `datasets`), the columns with their units, the
sources' licences as recorded in provenance, and the config with its hash.

Deterministic: the same manifest and shards give the same text (no dates, no absolute paths). Reads the
manifest given (so a stage can write the card into its staging folder before the manifest) and the two
image-size columns of each shard.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import pyarrow as pa
import yaml

from .io.shards import read_columns
from .manifest import write_text_atomic
from .schemas import POINT_GOAL_V1, arrow_schema, load_schema

CARD_NAME = "README.md"
SPLIT_ORDER = ("train", "val", "test")
# Units by name suffix (STYLE.md 7: names carry units and frames); the frame of map_* columns by prefix.
UNIT_SUFFIXES = (("_m_per_unit", "metres per reconstruction unit"), ("_xy_m", "metres"), ("_m", "metres"),
                 ("_rad", "radians"), ("_ns", "nanoseconds, source clock"))
ROBOT_FRAME = "robot frame at t (x forward, y left)"
OTHER_UNITS = {"scale_confidence": "0..1", "image_width": "pixels", "image_height": "pixels"}
# Said here only where the schema file has no description of its own (the schema's text wins).
FALLBACK_DESCRIPTIONS = {
    "dataset": "Source dataset name.",
    "episode_id": "The Episode this sample was cut from.",
    "recording_id": "The recording (bag, video, scene) of the Episode: the unit of splitting.",
    "history_mask": "True where the history slot holds a real observation and pose.",
    "history_xy_m": "Positions P_t-5 .. P_t (slot 5 is the origin).",
    "history_yaw_rad": "Headings of the history poses (slot 5 is 0).",
    "future_stamp_ns": "Source time of each future waypoint (the nominal time where masked).",
    "future_mask": "True where the future waypoint is present.",
    "future_xy_m": "Future waypoints A_t+1 .. A_t+5.",
    "future_yaw_rad": "Headings at the future waypoints.",
    "goal_xy_m": "The goal g.",
    "goal_stamp_ns": "Source time at which the trajectory reaches the goal.",
    "scale_method": "How the trajectory's metric scale was obtained (ground_truth, synthetic, camera_height, ...).",
    "scale_m_per_unit": "Metres per unit of the source trajectory (1 for metric sources).",
    "scale_confidence": "Confidence in the scale (1 for metric sources).",
    "tags": "Sample tags (turning, stationary, history_padded, arrived, ...), including scenario categories where known.",
    "image_width": "Width of the observation images.",
    "image_height": "Height of the observation images.",
}
UNKNOWN_LICENCE = "unknown"


def final_name(dataset_dir: Path) -> str:
    """The folder's name, or for a staging folder `.{name}.partial` (pipelines/_stage.partial_dir) `name`."""
    name = Path(dataset_dir).resolve().name
    if name.startswith(".") and name.endswith(".partial") and len(name) > len("..partial"):
        return name[1 : -len(".partial")]
    return name


def size_category(n: int) -> str:
    """The Hub's `size_categories` bucket of n samples."""
    bounds = ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"), (1_000_000, "100K<n<1M"),
              (10_000_000, "1M<n<10M"), (100_000_000, "10M<n<100M"), (1_000_000_000, "100M<n<1B"))
    return next((name for limit, name in bounds if n < limit), "n>1B")


def _splits(names: set[str]) -> list[str]:
    return [s for s in SPLIT_ORDER if s in names] + sorted(names - set(SPLIT_ORDER))


def shard_configs(manifest: dict[str, Any]) -> list[dict[str, Any]]:
    """Hub `configs`: `default` (every family) and one per family, each split a glob over its shards."""
    have: dict[str, set[str]] = {}
    for f in manifest["files"]:
        if f["path"].endswith(".parquet") and "family" in f and "split" in f:
            have.setdefault(f["family"], set()).add(f["split"])
    configs = [{"config_name": "default", "default": True,
                "data_files": [{"split": s, "path": f"*/{s}-*.parquet"} for s in _splits(set().union(*have.values()))]}]
    configs += [{"config_name": fam, "data_files": [{"split": s, "path": f"{fam}/{s}-*.parquet"} for s in _splits(splits)]}
                for fam, splits in sorted(have.items())]
    return configs


def source_licences(manifest: dict[str, Any]) -> dict[str, str | None]:
    """Dataset name -> the licence its provenance records (None: not recorded).

    Looks for a top-level `licenses` map {dataset: SPDX id} and for a `license` on each input entry
    (with its `dataset`); today's build-samples manifests carry neither, so every dataset maps to None.
    """
    found: dict[str, set[str]] = {}
    for ds, lic in (manifest.get("licenses") or {}).items():
        found.setdefault(ds, set()).add(str(lic))
    for inp in manifest.get("inputs", []):
        if inp.get("license") and inp.get("dataset"):
            found.setdefault(str(inp["dataset"]), set()).add(str(inp["license"]))
    names = sorted(manifest["counts"].get("by_dataset", {}))
    return {ds: " AND ".join(sorted(found[ds])) if ds in found else None for ds in names}


def hub_licence(licences: dict[str, str | None]) -> str:
    """The Hub's `license` field: the one licence every source shares, `other` for several, else `unknown`."""
    values = set(licences.values())
    if not values or None in values:
        return UNKNOWN_LICENCE
    return values.pop().lower() if len(values) == 1 else "other"


def image_sizes(dataset_dir: Path, manifest: dict[str, Any]) -> Counter[tuple[int, int]]:
    """(width, height) -> samples, from each shard's two image-size columns."""
    sizes: Counter[tuple[int, int]] = Counter()
    for f in sorted(manifest["files"], key=lambda f: f["path"]):
        if f["path"].endswith(".parquet"):
            cols = read_columns(Path(dataset_dir) / f["path"], ["image_width", "image_height"])
            sizes.update(zip(cols["image_width"], cols["image_height"], strict=True))
    return sizes


def _unit(name: str) -> str:
    if name in OTHER_UNITS:
        return OTHER_UNITS[name]
    unit = next((u for suffix, u in UNIT_SUFFIXES if name.endswith(suffix)), "")
    if unit in ("metres", "radians") and name != "goal_path_m":
        unit += ", map frame" if name.startswith("map_") else f", {ROBOT_FRAME}"
    return unit


def _type_name(typ: pa.DataType) -> str:
    """An Arrow type in a short spelling: `double [6, 2]` for nested fixed-size lists, `list<string>`."""
    shape = []
    while pa.types.is_fixed_size_list(typ):
        shape.append(str(typ.list_size))
        typ = typ.value_type
    base = f"list<{_type_name(typ.value_type)}>" if pa.types.is_list(typ) else str(typ)
    return f"{base} [{', '.join(shape)}]" if shape else base


def columns_table(kind: str) -> str:
    """Markdown table of the shard columns: name, Arrow type, unit, description (from the schema file)."""
    schema, arrow = load_schema(kind), arrow_schema(kind)
    lines = ["| column | type | unit | description |", "|---|---|---|---|"]
    for fld in arrow:
        prop = schema["properties"].get(fld.name, {})
        desc = prop.get("description") or FALLBACK_DESCRIPTIONS.get(fld.name, "")
        if "enum" in prop:
            desc = (desc + " " if desc else "") + "One of " + ", ".join(f"`{v}`" for v in prop["enum"]) + "."
        typ = _type_name(fld.type)
        opt = " (nullable)" if fld.nullable else ""
        desc = desc.replace("|", "\\|")
        lines.append(f"| `{fld.name}` | `{typ}`{opt} | {_unit(fld.name)} | {desc} |")
    return "\n".join(lines)


def _count_table(what: str, counts: dict[str, int], total: int) -> str:
    names = _splits(set(counts)) if what == "split" else sorted(counts)
    rows = [f"| {what} | samples | share |", "|---|---:|---:|"]
    rows += [f"| {k} | {counts[k]:,} | {100 * counts[k] / total:.1f} % |" for k in names] if total else []
    return "\n".join(rows)


def _front_matter(name: str, manifest: dict[str, Any], licence: str) -> str:
    c = manifest["counts"]
    families, datasets = sorted(c.get("by_family", {})), sorted(c.get("by_dataset", {}))
    tags = ["robotics", "navigation", "point-goal-navigation", "social-navigation", "trajectory-prediction", "socnav"]
    tags += [t.replace("_", "-") for t in families + datasets if t.replace("_", "-") not in tags]
    meta = {
        "license": licence,
        "pretty_name": f"SocNav point-goal samples ({name})",
        "task_categories": ["robotics"],
        "tags": tags,
        "size_categories": [size_category(int(c["total"]))],
        "configs": shard_configs(manifest),
    }
    return "---\n" + yaml.safe_dump(meta, sort_keys=False, default_flow_style=False, allow_unicode=True) + "---\n"


def _layout_note(kind: str) -> str:
    if kind == POINT_GOAL_V1:
        return ("Observations are six JPEG columns per row, `obs_jpeg_0` (o_t-5) .. `obs_jpeg_5` (o_t); a masked "
                "slot is empty or null.")
    return ("Observations are stored once per row group: each row's `frames` adds the JPEGs no earlier row of "
            "its row group uses, and `obs_frame` gives each of the six slots (o_t-5 .. o_t) an index into the "
            "row group's pool (-1 where masked). A row's images therefore need its whole row group: read row "
            "groups (our loader, or pyarrow below) to get them; row-wise readers (DuckDB, `datasets`) are for "
            "the metadata and trajectories.")


def dataset_card(dataset_dir: Path, manifest: dict[str, Any], name: str | None = None) -> str:
    """The Markdown text of `README.md` for the samples dataset in `dataset_dir` described by `manifest`.

    `name`: the dataset's folder name used in the title and the loading snippets (default: the name of
    `dataset_dir`, or for a stage's staging folder `.{name}.partial` the name it will be renamed to).
    """
    dataset_dir = Path(dataset_dir)
    name = name or final_name(dataset_dir)
    c = manifest["counts"]
    total = int(c["total"])
    kind = manifest.get("kind", POINT_GOAL_V1)
    licences = source_licences(manifest)
    licence = hub_licence(licences)
    shards = [f for f in manifest["files"] if f["path"].endswith(".parquet")]
    size_mb = sum(int(f["bytes"]) for f in shards) / 1e6
    sizes = image_sizes(dataset_dir, manifest)
    (w, h), _ = sizes.most_common(1)[0] if sizes else ((224, 160), 0)
    splits = _splits(set(c.get("by_split", {})))
    skipped = Counter(s["code"] for s in manifest["skipped"])
    stats = manifest.get("stats", {})
    lic_rows = "\n".join(f"| {ds} | {lic or 'not recorded in provenance'} |" for ds, lic in licences.items())
    size_rows = "\n".join(f"| {sw}×{sh} | {n:,} |" for (sw, sh), n in sorted(sizes.items()))
    skip_rows = "\n".join(f"| `{code}` | {n:,} |" for code, n in sorted(skipped.items()))
    skip_table = f"\n| skipped input, reason | inputs |\n|---|---:|\n{skip_rows}\n" if skip_rows else ""
    data_files = ", ".join(f'"{s}": f"{{root}}/*/{s}-*.parquet"' for s in splits)
    config = json.dumps(manifest["config"], indent=1, sort_keys=True)
    licence_note = ("" if licence != UNKNOWN_LICENCE else
                    "\nThe licence of at least one source is not recorded in this dataset's provenance, so the card "
                    "says `unknown`. Check each source's terms before redistributing or uploading.\n")
    return f"""{_front_matter(name, manifest, licence)}
# SocNav point-goal samples: `{name}`

Point-goal navigation training samples written by the `socnav` pipeline (stage `build_samples`). Each row
is one sample in the robot frame at time t (x forward, y left, metres): six observations o_t-5 .. o_t
with their positions and headings, the goal g, and five future waypoints A_t+1 .. A_t+5, with pad masks
near episode ends, the time of every frame, the episode and recording ids, the split, the scale record of
its trajectory and its tags.

- **{total:,} samples** in {len(shards)} Parquet shards ({size_mb:.1f} MB), from {int(stats.get("episodes", 0)):,} Episodes
  of {len(manifest.get("splits", {})):,} recordings; {len(manifest["skipped"]):,} input(s) skipped.
- Shards: `{{family}}/{{split}}-{{index:05d}}.parquet`, row groups of about {manifest["config"].get("row_group_rows", "?")} rows.
  Splits are by recording (no recording in two splits).
- Schema versions: rows `{kind}`, manifest `{manifest.get("schema", "manifest.v1")}`, input Episodes `episode.v1`;
  written by socnav-data {manifest.get("package_version", "?")}.
- Config hash: `{manifest["config_hash"]}` (sha256 of the canonical JSON of the config below).
- Beside the shards: `_manifest.json` (files with sha256, counts, inputs, splits, skipped inputs) and, where
  written, `stats.json` (feature statistics per family, `socnav stats`) and `report.html` (`socnav report`).

## Contents

{_count_table("family", c.get("by_family", {}), total)}

{_count_table("dataset", c.get("by_dataset", {}), total)}

{_count_table("split", c.get("by_split", {}), total)}

{_count_table("tag", c.get("by_tag", {}), total)}

| image size (W×H) | samples |
|---|---:|
{size_rows}
{skip_table}
## Loading

{_layout_note(kind)}

With our loader (PyTorch; shuffles by row group, decodes JPEGs in the workers, resumes exactly):

```python
from torch.utils.data import DataLoader
from socnav_data.training.dataset import ShardDataset

root = "{name}"
ds = ShardDataset(root, "train", shuffle=True, seed=0, batch_size=32, batched=True, image_size=({h}, {w}))
loader = DataLoader(ds, batch_size=None, num_workers=2)
batch = next(iter(loader))  # batch["obs"]: uint8 [32, 6, 3, {h}, {w}]; positions in metres; masks
```

With pyarrow (one split; `partitioning=None`: the folder names are families, not Hive partitions). Pass the
shard files, not the folder: `pyarrow.dataset.dataset(root)` would also try to read `README.md` and `stats.json`.

```python
from pathlib import Path
import pyarrow.dataset as pads
import pyarrow.parquet as pq

root = "{name}"
train = pads.dataset(sorted(str(p) for p in Path(root).glob("*/train-*.parquet")), format="parquet",
                     partitioning=None)
table = train.to_table(columns=["key", "family", "goal_xy_m", "future_xy_m", "future_mask"])

# A row's six observation JPEGs (None where masked), whatever the layout: read its row group.
from socnav_data.io.shards import row_jpegs, table_columns
first = sorted(Path(root).glob("*/train-*.parquet"))[0]
cols = table_columns(pq.ParquetFile(first).read_row_group(0))
jpegs = row_jpegs(cols, 0)
```

With DuckDB:

```sql
SELECT family, split, count(*) AS samples, avg(goal_path_m) AS mean_goal_path_m
FROM read_parquet('{name}/**/*.parquet', hive_partitioning = false)
GROUP BY ALL ORDER BY ALL;
```

With Ray Data (its default `iter_torch_batches` refuses nested and nullable fixed-size lists such as
`history_xy_m` and `map_xy_m`: collate the Arrow batch into dense tensors, NaN where null):

```python
import ray
import torch
from ray.data.collate_fn import ArrowBatchCollateFn
from socnav_data.io.shards import column_numpy

class Dense(ArrowBatchCollateFn):
    def __call__(self, batch):
        return {{c: torch.tensor(column_numpy(batch.column(c))) for c in batch.column_names}}

root = "{name}"
ds = ray.data.read_parquet(root, file_extensions=["parquet"], partitioning=None)
cols = ["history_xy_m", "history_mask", "future_xy_m", "future_mask", "goal_xy_m"]
batch = next(iter(ds.select_columns(cols).iter_torch_batches(batch_size=32, collate_fn=Dense())))
# batch["history_xy_m"]: float64 [32, 6, 2], metres
```

With Hugging Face `datasets` (locally, or from the Hub once this folder is uploaded: the `configs` above
give a `default` config and one per family; `load_dataset(root)` reads them from this card):

```python
from datasets import load_dataset

root = "{name}"
ds = load_dataset("parquet", data_files={{{data_files}}}, streaming=True)
# from the Hub: load_dataset("ORG/{name}", "default", split="train", streaming=True)
```

## Columns

{columns_table(kind)}

## Sources and licences

Licences as recorded in the provenance of the input Episodes:

| dataset | licence |
|---|---|
{lic_rows}
{licence_note}
Every input Episode is listed in `_manifest.json` (`inputs`: id and sha256 of its folder), with the split
of each recording (`splits`) and every skipped input with its reason (`skipped`).

## Config

Config hash `{manifest["config_hash"]}`:

```json
{config}
```
"""


def write_card(dataset_dir: Path, manifest: dict[str, Any] | None = None, name: str | None = None) -> Path:
    """Write `dataset_card` as `dataset_dir/README.md` atomically (temporary name, fsync, rename).

    `manifest`: the dataset's manifest; None reads `dataset_dir/_manifest.json` (checked to be a samples
    dataset). `name`: see `dataset_card`. Returns the path written.
    """
    dataset_dir = Path(dataset_dir)
    if manifest is None:
        from .manifest import samples_manifest

        manifest = samples_manifest(dataset_dir)
    return write_text_atomic(dataset_dir / CARD_NAME, dataset_card(dataset_dir, manifest, name), "the dataset card")

