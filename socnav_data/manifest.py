"""Stage manifests (`_manifest.json`, schema `manifest.v1`): config hash, input digests, files, counts.

A manifest is deterministic (no clock times, no absolute paths) so that the same inputs and config give
the same bytes, and it is written last: its presence means the folder is complete.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path
from typing import Any

from . import __version__
from .errors import NotASamplesDatasetError, SocnavError
from .schemas import POINT_GOAL_KINDS, check_record

MANIFEST_NAME = "_manifest.json"
MANIFEST_SCHEMA = "manifest.v1"


def config_dict(cfg: Any) -> dict[str, Any]:
    """A dataclass config as a plain dict (nested dataclasses included)."""
    return dataclasses.asdict(cfg)


def canonical_json(obj: Any) -> str:
    """The one JSON spelling used for hashing: sorted keys, no whitespace."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    """sha256 of a file, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def tree_digest(root: Path) -> str:
    """sha256 over the relative names and contents of every file under `root` (sorted).

    A symbolic link counts by its target's name, never its content, and is not followed: what it
    points to lies outside what the digest vouches for (and a link out of the tree is a separate
    refusal, e.g. `Episode.frame_bytes`).
    """
    h = hashlib.sha256()
    root = Path(root)
    entries: list[tuple[Path, bool]] = []
    for dirpath, dirnames, filenames in os.walk(root):  # followlinks=False: linked folders are not entered
        here = Path(dirpath)
        entries += [(here / n, True) for n in dirnames if (here / n).is_symlink()]
        entries += [(here / n, (here / n).is_symlink()) for n in filenames]
    for p, link in sorted(entries):
        if link:  # a target inside the tree by its path there, so the digest does not depend on where it lies
            target = os.readlink(p)
            inside = Path(os.path.normpath(p.parent / target))
            if inside.is_relative_to(root):
                target = f"./{inside.relative_to(root).as_posix()}"
            h.update(p.relative_to(root).as_posix().encode() + b"\x00")
            h.update(f"symlink:{target}".encode())
        elif p.is_file():
            h.update(p.relative_to(root).as_posix().encode() + b"\x00")
            h.update(sha256_file(p).encode())
    return h.hexdigest()


def inputs_digest(inputs: list[dict[str, str]]) -> str:
    return sha256_text(canonical_json(sorted(inputs, key=lambda d: d["id"])))


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write JSON to a temporary name, fsync, then rename into place."""
    write_text_atomic(path, json.dumps(obj, indent=1, sort_keys=True) + "\n")


def write_text_atomic(path: Path, text: str, what: str | None = None) -> Path:
    """Write UTF-8 text to a temporary name, fsync, then rename into place (a reader never sees half).

    With `what` ("the report", ...), a failure is a `SocnavError` naming the file; else the OSError."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        if what is None:
            raise
        raise SocnavError(path, None, f"cannot write {what}: {exc.strerror or exc}") from exc
    return path


def write_manifest(folder: Path, manifest: dict[str, Any]) -> Path:
    """Check `manifest` against manifest.v1 and write it as `folder/_manifest.json`."""
    manifest = {"schema": MANIFEST_SCHEMA, "package_version": __version__, **manifest}
    path = Path(folder) / MANIFEST_NAME
    check_record(MANIFEST_SCHEMA, manifest, path)
    write_json_atomic(path, manifest)
    return path


def read_json_record(
    path: Path, schema: str, error: type[SocnavError], missing_hint: str, missing: str = "file missing"
) -> dict[str, Any]:
    """Read a JSON record and check it against `schema`; `error` (naming `path`) when missing or invalid."""
    try:
        rec = json.loads(Path(path).read_text())
    except FileNotFoundError as exc:
        raise error(path, None, missing, missing_hint) from exc
    except UnicodeDecodeError as exc:  # a binary or non-UTF-8 file (JSON is UTF-8 by definition)
        raise error(path, None, f"not UTF-8 text (byte {exc.start}: {exc.reason}): is this a JSON file?") from exc
    except json.JSONDecodeError as exc:
        raise error(path, None, f"invalid JSON: {exc}") from exc
    except OSError as exc:
        raise error(path, None, f"cannot read: {exc}") from exc
    check_record(schema, rec, path)
    return rec


def read_manifest(folder: Path) -> dict[str, Any]:
    """Read and check `folder/_manifest.json`."""
    return read_json_record(Path(folder) / MANIFEST_NAME, MANIFEST_SCHEMA, SocnavError,
                            "the stage did not finish; rerun it", missing="manifest missing")


SAMPLES_STAGE = "build_samples"


def samples_manifest(dataset_dir: Path) -> dict[str, Any]:
    """The checked `_manifest.json` of a point-goal samples dataset (a build-samples output).

    Raises `NotASamplesDatasetError` naming what the folder is instead, and what to point at.
    """
    dataset_dir = Path(dataset_dir)
    hint = "point it at the output folder of build-samples (the one holding _manifest.json and {family}/ shards)"
    if not dataset_dir.is_dir():
        raise NotASamplesDatasetError(dataset_dir, None, "no such folder", hint)
    if not (dataset_dir / MANIFEST_NAME).is_file():
        raise NotASamplesDatasetError(dataset_dir, None, f"no {MANIFEST_NAME}: not a dataset folder", hint)
    manifest = read_manifest(dataset_dir)
    stage, kind = manifest.get("stage"), manifest.get("kind")
    if stage != SAMPLES_STAGE or kind not in POINT_GOAL_KINDS:
        raise NotASamplesDatasetError(dataset_dir, "kind", f"written by stage {stage} (kind {kind}), not a "
                                      f"{SAMPLES_STAGE} dataset of point-goal samples ({', '.join(POINT_GOAL_KINDS)})", hint)
    return manifest
