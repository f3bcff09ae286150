"""What every stage shares: the result record, config hashing and the atomic output folder.

A stage writes into `.{out}.partial/` beside its output folder, writes its manifest last and renames
the folder into place. A rerun whose config hash and input digest match the existing manifest is
skipped when the files it lists are intact; a mismatch needs `overwrite`, which only ever replaces a
folder this stage wrote. A killed run leaves only the `.partial` folder, whose finished per-item units
the next run reuses. A run holds the output's lock from start to end (`guarded_output`).
"""

from __future__ import annotations

import logging
import shutil
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from socnav_data.errors import OutputExistsError, SocnavError, UnsafeOutputError
from socnav_data.manifest import MANIFEST_NAME, canonical_json, config_dict, read_manifest, sha256_text
from socnav_data.outputs import OutputLock, check_location, file_problems, foreign_entries

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StageResult:
    """What a stage wrote: the folder, whether it was skipped, its counts, a one-line summary."""

    stage: str
    out_dir: Path
    skipped: bool
    counts: dict[str, Any] = field(default_factory=dict)
    summary: str = ""
    manifest: dict[str, Any] = field(default_factory=dict)
    resumed: int = 0  # items whose finished output an interrupted earlier run left and this run reused


def config_hash(cfg: Any) -> str:
    """sha256 of the config's canonical JSON: the cache key of a stage's output."""
    return sha256_text(canonical_json(config_dict(cfg)))


def partial_dir(out_dir: Path) -> Path:
    return out_dir.parent / f".{out_dir.name}.partial"


@contextmanager
def guarded_output(out_dir: Path, inputs: Iterable[Path]) -> Iterator[None]:
    """Hold the output's lock for a whole run, after refusing an output that is, holds or lies inside an
    input (`socnav_data.outputs`)."""
    check_location(out_dir, inputs)
    with OutputLock(out_dir):
        yield


def existing_output(out_dir: Path, cfg_hash: str, digest: str, overwrite: bool, *, stage: str,
                    verify: bool = False) -> dict[str, Any] | None:
    """The manifest of a finished, matching, intact output (skip the stage), or None to (re)build.

    Only a folder whose manifest says `stage` wrote it is ever replaced: a folder without one (or with
    another stage's) raises `UnsafeOutputError`, `overwrite` or not. A matching output whose listed files
    are missing or changed in size (or sha256, with `verify`) is rebuilt. Raises `OutputExistsError`
    when the output was built with another config or inputs and `overwrite` is not given.
    """
    if not (out_dir / MANIFEST_NAME).is_file():
        if out_dir.is_file() or (out_dir.exists() and any(out_dir.iterdir())):
            raise UnsafeOutputError(out_dir, None, "exists and no socnav stage wrote it (no _manifest.json): not "
                                    "replacing it, --overwrite or not",
                                    f"pick another --out, or look at what it holds and remove it by hand (rm -r '{out_dir}')")
        return None
    try:
        manifest = read_manifest(out_dir)
    except SocnavError as exc:
        raise UnsafeOutputError(out_dir, MANIFEST_NAME, f"unreadable, so not replacing the folder: {exc.reason}",
                                f"pick another --out, or remove it by hand (rm -r '{out_dir}')") from exc
    if manifest["stage"] != stage:
        raise UnsafeOutputError(out_dir, "stage", f"written by stage {manifest['stage']}, not {stage}: not replacing it",
                                "pick another --out")
    if manifest["config_hash"] == cfg_hash and manifest["inputs_digest"] == digest and not overwrite:
        damaged = file_problems(out_dir, manifest["files"], deep=verify)
        if not damaged:
            return manifest
        log.warning("%s: %d listed file(s) damaged (%s): rebuilding", out_dir, len(damaged), "; ".join(damaged[:3]))
        return None
    if not overwrite:
        what = "config" if manifest["config_hash"] != cfg_hash else "inputs"
        raise OutputExistsError(out_dir, None, f"was built with other {what}", "pass --overwrite or pick another --out")
    return None


def commit_output(staging: Path, out_dir: Path) -> None:
    """Move a finished staging folder into place, replacing an old output of the same stage.

    Raises `UnsafeOutputError` (the finished run stays in the staging folder) when the old folder holds
    files its stage did not write, such as notes a user put there: they would be deleted.
    """
    if out_dir.exists():
        try:
            listed = [f["path"] for f in read_manifest(out_dir)["files"]]
        except SocnavError:
            listed = []  # an empty folder (a foreign one never gets here: existing_output refused it)
        if foreign := foreign_entries(out_dir, staging, listed):
            raise UnsafeOutputError(out_dir, None, f"holds {len(foreign)} file(s) its stage did not write "
                                    f"({', '.join(foreign[:5])}{' ...' if len(foreign) > 5 else ''}): not replacing it",
                                    f"move them out of {out_dir} and rerun (the finished run waits in {staging})")
        trash = out_dir.parent / f".{out_dir.name}.old"
        if trash.exists():
            shutil.rmtree(trash)
        out_dir.rename(trash)
        staging.rename(out_dir)
        shutil.rmtree(trash)
    else:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        staging.rename(out_dir)
