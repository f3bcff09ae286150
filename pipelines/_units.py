"""Per-Episode units of the stages that read Episodes and write shards (build_samples, label_traversability).

    entries, skipped = scan_episodes(paths)          Episode folders -> entries (id, recording, digest)
    infos, skipped = run_units(fn, todo, dirs, ...)   one unit Parquet file + stats JSON per Episode
    files = merge_units(groups, units_dir, staging, schema, ...)   units -> {family}/{split}-NNNNN.parquet

A unit is `units_dir/{episode id}-{digest[:16]}.parquet` with its stats beside it (`.json`), both written
atomically by the worker; a unit an interrupted run finished is reused (`finished_unit`). Merging streams
the units of each (family, split) in Episode-id order into the final shards, so the same Episodes and
config give the same bytes.
"""

from __future__ import annotations

import json
import logging
import shutil
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from socnav_data.engine import run_items
from socnav_data.episode import find_episodes
from socnav_data.errors import EpisodeError, SocnavError
from socnav_data.io.shards import ShardWriter, expand_frames, iter_row_groups, row_group_sizes
from socnav_data.manifest import tree_digest

log = logging.getLogger(__name__)


def scan_episodes(paths: list[Path]) -> tuple[list[dict[str, Any]], list[dict[str, str]]]:
    """Episode folders -> (entries {dir, id, recording_id, sha256} sorted by id; skipped items)."""
    entries: list[dict[str, Any]] = []
    skipped: list[dict[str, str]] = []
    seen: dict[str, str] = {}
    for d in find_episodes(paths):
        try:
            rec = json.loads((d / "episode.json").read_text())
            ep_id, rec_id = rec["id"], rec["recording_id"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            skipped.append({"item": str(d.name), "code": EpisodeError.code, "reason": f"episode.json unreadable: {exc}"})
            continue
        if ep_id in seen:
            skipped.append({"item": str(d.name), "code": "duplicate_episode_id",
                            "reason": f"{d.parent.name}/{d.name}: id '{ep_id}' also in {seen[ep_id]}; ids must be unique"})
            continue
        seen[ep_id] = f"{d.parent.name}/{d.name}"
        entries.append({"dir": d, "id": ep_id, "recording_id": rec_id, "sha256": tree_digest(d)})
    entries.sort(key=lambda e: e["id"])
    return entries, skipped


def unit_path(units_dir: Path, entry: dict[str, Any]) -> Path:
    """The unit file of one Episode entry (its digest in the name: a changed Episode is a new unit)."""
    return units_dir / f"{entry['id']}-{entry['sha256'][:16]}.parquet"


def finished_unit(path: Path) -> dict[str, Any] | None:
    """The stats of a unit an earlier run finished (its file opens with as many rows), else None."""
    stats_path = path.with_suffix(".json")
    if not (stats_path.is_file() and path.is_file()):
        return None
    try:
        info = json.loads(stats_path.read_text())
        return info if sum(row_group_sizes(path)) == info["samples"] else None
    except (OSError, ValueError, KeyError, SocnavError):
        return None  # a damaged unit is rebuilt


def relative(message: str, episode_dir: Path) -> str:
    """A skip reason without the folder the episodes were read from (manifests hold no such paths)."""
    for prefix in {str(episode_dir.resolve().parent), str(episode_dir.parent)}:
        if prefix not in ("", "."):
            message = message.replace(prefix + "/", "")
    return message


def run_units(fn: Callable[[Any], dict[str, Any]], entries: list[dict[str, Any]], units_dir: Path,
              make_unit: Callable[[dict[str, Any], Path], Any], *, workers: int, progress: bool
              ) -> tuple[dict[str, dict[str, Any]], list[dict[str, str]], int]:
    """Run `fn(make_unit(entry, unit path))` for every entry without a finished unit.

    Returns (infos by episode id, skipped items with reason codes, units reused from an earlier run).
    """
    todo, infos = [], {}
    for e in entries:
        path = unit_path(units_dir, e)
        finished = finished_unit(path)
        if finished is not None:  # finished by an earlier, interrupted run
            infos[e["id"]] = finished
        else:
            todo.append((e["id"], make_unit(e, path)))
    dirs = {e["id"]: e["dir"] for e in entries}
    skipped: list[dict[str, str]] = []
    for res in run_items(fn, todo, workers=workers, desc="episodes", progress=progress):
        if res.ok:
            infos[res.item_id] = res.value
        else:
            reason = relative(res.message, dirs[res.item_id])
            skipped.append({"item": res.item_id, "code": res.code, "reason": reason})
            log.warning("skipped %s: %s", res.item_id, reason)
    return infos, skipped, len(entries) - len(todo)


def merge_units(groups: Iterable[tuple[tuple[str, str], list[dict[str, Any]]]], units_dir: Path, staging: Path,
                schema: str, rows_per_file: int, row_group_rows: int) -> list[dict[str, Any]]:
    """Stream the units of each ((family, split), entries) group, in the order given, into that group's shards.

    Whatever else lies at the top of the staging folder (shards of an interrupted earlier run) is removed
    first. Returns the manifest's file records.
    """
    for stale in staging.iterdir():
        if stale.name != "_units":
            shutil.rmtree(stale) if stale.is_dir() else stale.unlink()
    files: list[dict[str, Any]] = []
    for (family, split), members in groups:
        writer = ShardWriter(staging, family, split, schema, rows_per_file, row_group_rows)
        for e in members:
            for table in iter_row_groups(unit_path(units_dir, e)):
                writer.write_table(expand_frames(table))  # re-pooled per output row group
        files.extend({"path": f.path, "family": f.family, "split": f.split, "samples": f.samples, "sha256": f.sha256,
                      "bytes": f.bytes} for f in writer.close())
    return files
