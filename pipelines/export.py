"""Stage `export`: a samples dataset or a folder of Episodes -> LeRobot v3.0 or ViNT/GNM training layouts.

    run(fmt, input, out_dir, *, overwrite=False, progress=True, **options) -> StageResult

`fmt` is `lerobot` (`socnav_data/exports/lerobot.py`: one LeRobot episode per source episode, images as
`image` features, meta/ as LeRobotDataset v3.0 reads it) or `vint` (`socnav_data/exports/vint.py`:
numbered JPEGs and traj_data.pkl per trajectory, split lists). The input kind is told apart by its
folder (`exports.detect_input`): build_samples' output (`_manifest.json` of kind sample.point_goal.v1)
or Episodes. Both are streamed, one episode at a time. Splits: a samples dataset's own; Episodes get
build-samples' assignment by recording (`splits`, seeded), and exports list their episodes split by split.

Like every stage it writes into `.{out}.partial/`, manifest last, and renames it into place; a rerun with
the same input and config is skipped, and the same input and config give byte-identical folders. The
manifest records the source (kind, its stage's config hash and inputs digest), the counts by split,
dataset and family, every frame dropped by reason and every source episode skipped with its reason code.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from socnav_data.config import check_config
from socnav_data.errors import ConfigError, NoSamplesError
from socnav_data.exports import FORMATS, ExportResult, detect_input, sample_files, source_sample_period_ns
from socnav_data.exports import lerobot as lerobot_export
from socnav_data.exports import vint as vint_export
from socnav_data.exports.lerobot import LeRobotOptions
from socnav_data.exports.vint import VintOptions
from socnav_data.manifest import config_dict, inputs_digest, samples_manifest, write_manifest
from socnav_data.splits import SPLITS, SplitSpec, assign_splits

from ._stage import StageResult, commit_output, config_hash, existing_output, guarded_output, partial_dir
from ._units import scan_episodes

STAGE = "export"
KINDS = {"lerobot": f"lerobot.{lerobot_export.CODEBASE_VERSION}", "vint": "vint.traj_data"}
UNITS = {"lerobot": "lerobot_episodes", "vint": "trajectories"}
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Config:
    """export parameters (the input and output folders are arguments of `run`)."""

    format: Literal["lerobot", "vint"] = "lerobot"
    # How each Episode frame is checked before export ("decode": strict decode too, as build-samples).
    frame_check: Literal["decode", "header"] = "decode"
    splits: SplitSpec = field(default_factory=SplitSpec)  # Episodes input: split by recording, as build-samples
    lerobot: LeRobotOptions = field(default_factory=LeRobotOptions)
    vint: VintOptions = field(default_factory=VintOptions)


PRESETS: dict[str, Config] = {
    "lerobot": Config(format="lerobot"),
    "vint": Config(format="vint"),
}


def make_config(fmt: str, options: dict[str, Any]) -> Config:
    """The config of `fmt` with `options` applied: Config fields (`frame_check`, `splits`, ...) or the
    chosen format's own (`task`, `dataset_name`, ...), checked together; `ConfigError` naming every bad one."""
    if fmt not in FORMATS:
        raise ConfigError(None, "format", f"'{fmt}' is not one of {', '.join(FORMATS)}")
    tree = config_dict(PRESETS[fmt])
    own = tree[fmt]
    unknown = []
    for key, value in options.items():
        value = dataclasses.asdict(value) if dataclasses.is_dataclass(value) and not isinstance(value, type) else value
        if key in tree and key != "format":
            tree[key] = value
        elif key in own:
            own[key] = value
        else:
            unknown.append(key)
    if unknown:
        known = sorted([k for k in tree if k not in ("format", *FORMATS)] + list(own))
        raise ConfigError(None, ", ".join(sorted(unknown)), f"unknown option(s) for --format {fmt}",
                          f"known: {', '.join(known)}")
    return check_config(Config, tree)


def run(fmt: str, input: Path, out_dir: Path, *, overwrite: bool = False, progress: bool = True,
        verify: bool = False, **options: Any) -> StageResult:
    """Export `input` (a samples dataset or Episodes) as `fmt` into `out_dir` (locked for the run).

    Args:
        fmt: `lerobot` or `vint`.
        input: a samples dataset folder, an Episode folder or a folder of Episodes.
        out_dir: the folder to create; an existing export with another config or input needs `overwrite`.
        progress: progress bars on stderr.
        verify: the up-to-date check compares each listed file's sha256 too (not only its size).
        options: config fields (see `Config`, `LeRobotOptions`, `VintOptions`).

    Returns:
        StageResult with frames by split, dataset and family; its manifest's stats hold the rest.
    """
    return run_config(make_config(fmt, options), input, out_dir, overwrite=overwrite, progress=progress, verify=verify)


def run_config(cfg: Config, input: Path, out_dir: Path, *, overwrite: bool = False, progress: bool = True,
               verify: bool = False) -> StageResult:
    """`run` for a ready config (the CLI's `--preset`/`--set` path)."""
    input, out_dir = Path(input), Path(out_dir)
    with guarded_output(out_dir, [input]):
        return _run(cfg, input, out_dir, overwrite, progress, verify)


def _run(cfg: Config, input: Path, out_dir: Path, overwrite: bool, progress: bool, verify: bool) -> StageResult:
    log.info("export config: %s", json.dumps(config_dict(cfg), sort_keys=True))
    kind = detect_input(input)
    skipped: list[dict[str, str]] = []
    entries: list[dict[str, Any]] | None = None
    files: list[str] | None = None
    src: dict[str, Any] | None = None
    if kind == "samples":
        src = samples_manifest(input)
        files = sample_files(input, src)
        listed = {f["path"]: f["sha256"] for f in src["files"]}
        inputs_list = [{"id": rel, "sha256": listed[rel]} for rel in files]
        splits = dict(src.get("splits", {}))
        source = {"kind": "samples", "name": input.name, "stage": src["stage"], "schema": src["kind"],
                  "config_hash": src["config_hash"], "inputs_digest": src["inputs_digest"]}
    else:
        found, skipped = scan_episodes([input])
        splits = assign_splits((e["recording_id"] for e in found), cfg.splits)
        rank = {s: i for i, s in enumerate(SPLITS)}
        entries = sorted(({**e, "split": splits[e["recording_id"]]} for e in found),
                         key=lambda e: (rank[e["split"]], e["id"]))
        inputs_list = [{"id": e["id"], "sha256": e["sha256"]} for e in found]
        source = {"kind": "episodes", "name": input.name, "episodes": len(found)}
    digest = inputs_digest(inputs_list)
    chash = config_hash(cfg)
    done = existing_output(out_dir, chash, digest, overwrite, stage=STAGE, verify=verify)
    if done is not None:
        return StageResult(STAGE, out_dir, True, done["counts"], _summary(done, skipped=True), done)
    staging = partial_dir(out_dir)
    if staging.exists():  # an interrupted earlier run: an export restarts from nothing
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    try:
        res = _export(cfg, input, staging, progress, entries, files, src)
        res.skipped = skipped + res.skipped
        if res.frames == 0:
            raise _nothing_exported(res, source)
        manifest = _manifest(cfg, chash, inputs_list, digest, res, splits, source)
        write_manifest(staging, manifest)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    commit_output(staging, out_dir)
    summary = _summary(manifest)
    log.info(summary)
    return StageResult(STAGE, out_dir, False, manifest["counts"], summary, manifest)


def _export(cfg: Config, input: Path, staging: Path, progress: bool, entries: list[dict[str, Any]] | None,
            files: list[str] | None, src: dict[str, Any] | None) -> ExportResult:
    """Run the format's exporter for the input kind: `entries` (Episodes) or `files` and `src` (samples)."""
    module = lerobot_export if cfg.format == "lerobot" else vint_export
    opts = cfg.lerobot if cfg.format == "lerobot" else cfg.vint
    if entries is not None:
        return module.export_episodes(entries, staging, opts, decode=cfg.frame_check == "decode",  # type: ignore[arg-type]
                                      progress=progress)
    assert files is not None and src is not None
    return module.export_samples(input, files, staging, opts, period_ns=source_sample_period_ns(src),  # type: ignore[arg-type]
                                 progress=progress)


def _nothing_exported(res: ExportResult, source: dict[str, Any]) -> NoSamplesError:
    causes: Counter[str] = Counter(res.dropped)
    causes.update(s["code"] for s in res.skipped)
    listing = ", ".join(f"{k}={v}" for k, v in causes.most_common()) or "no frames at all"
    examples = "; ".join(f"{s['item']}: {s['reason']}" for s in res.skipped[:2])
    return NoSamplesError(None, None, f"nothing exported from {source['kind']} '{source['name']}': {listing}"
                          + (f" ({examples})" if examples else ""),
                          "see the reasons above; socnav validate checks a samples dataset")


def _manifest(cfg: Config, chash: str, inputs_list: list[dict[str, str]], digest: str, res: ExportResult,
              splits: dict[str, str], source: dict[str, Any]) -> dict[str, Any]:
    counts: dict[str, Any] = {"total": res.frames}
    for name, c in (("by_split", res.by_split), ("by_dataset", res.by_dataset), ("by_family", res.by_family)):
        counts[name] = dict(sorted(c.items()))
    return {
        "stage": STAGE, "kind": KINDS[cfg.format], "config": config_dict(cfg), "config_hash": chash,
        "inputs": inputs_list, "inputs_digest": digest, "files": res.files, "counts": counts, "splits": splits,
        "skipped": sorted(res.skipped, key=lambda s: s["item"]),
        "stats": {"format": cfg.format, "source": source, "episodes": res.episodes, UNITS[cfg.format]: res.units,
                  "dropped": dict(sorted(res.dropped.items())), **res.stats},
    }


def _summary(manifest: dict[str, Any], skipped: bool = False) -> str:
    c, st = manifest["counts"], manifest["stats"]
    fmt = st["format"]
    head = f"export {fmt} (up to date)" if skipped else f"export {fmt}"
    splits = " ".join(f"{k}={v}" for k, v in c.get("by_split", {}).items())
    drops = " ".join(f"{k}={v}" for k, v in st["dropped"].items()) or "none"
    return (f"{head}: frames={c['total']} {UNITS[fmt]}={st[UNITS[fmt]]} from {st['episodes']} "
            f"source episode(s) ({st['source']['kind']} input), files={len(manifest['files'])} {splits} dropped: {drops} "
            f"skipped={len(manifest['skipped'])}")
