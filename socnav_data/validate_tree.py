"""Validate every dataset under a folder, each by its kind (the `kind` its `_manifest.json` states).

    results = validate_tree(root)      [(folder, kind, Report)] for every dataset found
    report = validate_dataset(folder)  one dataset, whatever its kind

Shard kinds (`sample.point_goal.v1`, `sample.traversability.v1`) and planned trajectories (`trajectory.v1`)
go to `validate.validate`. Episode folders (`episode.v1`: convert-logs, render, reconstruct) are read as
the sample builder reads them (`episode.read_episode`: schema, pose arrays, frame stamps and files) and,
as `images` asks, every frame checked as a JPEG of the camera's size. Frame folders (`video_frames.v1`:
extract-frames) have each `video.json` checked against its schema and every kept frame's file. Any other
kind (an evaluation, a future stage) has the files its manifest lists checked. For every kind: each
listed entry's size and sha256 (folders by their tree digest; an entry marked `editable`, such as an
annotation task's labelme/, only its presence), and entries on disk the manifest does not list.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .errors import SocnavError
from .manifest import MANIFEST_NAME, read_manifest
from .outputs import file_problems
from .schemas import POINT_GOAL_KINDS, check_record
from .validate import Problem, Report, validate

SHARD_KINDS = (*POINT_GOAL_KINDS, "sample.traversability.v1", "sample.cot.v1", "sample.vqa.v1", "trajectory.v1")
STAGE_FILES = {"_trajectories.png", "_views.png", "_polygons.png", "_unit.json"}  # pictures stages write beside entries


def find_datasets(root: Path) -> list[Path]:
    """Every folder under `root` (itself included) holding a `_manifest.json`, sorted; hidden folders
    (a stage's `.partial` staging, `.old`) are left out."""
    root = Path(root)
    found = [p.parent for p in root.rglob(MANIFEST_NAME)
             if not any(part.startswith(".") for part in p.parent.relative_to(root).parts)]
    return sorted(set(found))


def validate_dataset(path: Path, *, images: str = "decode", workers: int = 1, progress: bool = True) -> tuple[str, Report]:
    """(kind, report) of one dataset folder, checked by its kind (see the module docstring)."""
    path = Path(path)
    try:
        manifest = read_manifest(path)
    except SocnavError as exc:
        return "unknown", Report(str(path), [Problem(MANIFEST_NAME, None, exc.field, exc.reason)], 0, 0)
    kind = manifest.get("kind", "")
    if kind in SHARD_KINDS:
        return kind, validate(path, images=images, workers=workers, progress=progress)
    # An entry marked editable (select-frames' labelme/, where people draw) may change: only its presence is checked.
    fixed = [f for f in manifest["files"] if not f.get("editable")]
    problems = [Problem(MANIFEST_NAME, None, None, m) for m in file_problems(path, fixed, deep=True)]
    problems += [Problem(MANIFEST_NAME, None, None, f"{f['path']}: missing") for f in manifest["files"]
                 if f.get("editable") and not (path / f["path"]).exists()]
    listed = {f["path"].split("/")[0] for f in manifest["files"]}
    for entry in sorted(p.name for p in path.iterdir()):
        if entry not in listed and entry != MANIFEST_NAME and entry not in STAGE_FILES and not entry.startswith("."):
            problems.append(Problem(entry, None, None, "on disk but not in the manifest"))
    samples = 0
    if kind == "episode.v1":
        samples = _episodes(path, manifest, images, problems)
    elif kind == "video_frames.v1":
        samples = _frame_folders(path, manifest, problems)
    else:
        samples = sum(int(f.get("samples", 0)) for f in manifest["files"])
    return kind, Report(str(path), problems, len(manifest["files"]), samples)


def _episodes(root: Path, manifest: dict[str, Any], images: str, problems: list[Problem]) -> int:
    """Read every listed Episode as the sample builder would; frames checked as `images` says. Returns frames."""
    from .episode import read_episode

    frames = 0
    for f in manifest["files"]:
        folder = root / f["path"]
        if not folder.is_dir():
            continue  # already reported missing
        try:
            ep = read_episode(folder)
        except SocnavError as exc:
            problems.append(Problem(f["path"], None, exc.field, exc.reason))
            continue
        n = len(ep.frame_stamp_ns)
        frames += n
        if images == "none":
            continue
        for i in range(n):
            try:
                ep.checked_frame(i, decode=images == "decode")
            except SocnavError as exc:
                problems.append(Problem(f"{f['path']}/frames/{i:06d}.jpg", None, exc.field, exc.reason))
    return frames


def _frame_folders(root: Path, manifest: dict[str, Any], problems: list[Problem]) -> int:
    """Each video folder's `video.json` against `video_frames.v1`, and every kept frame's file. Returns frames."""
    frames = 0
    for f in manifest["files"]:
        rec_path = root / f["path"] / "video.json"
        try:
            rec = json.loads(rec_path.read_text())
            check_record("video_frames.v1", rec, rec_path)
        except (OSError, ValueError) as exc:
            problems.append(Problem(f"{f['path']}/video.json", None, None, f"unreadable: {exc}"))
            continue
        except SocnavError as exc:
            problems.append(Problem(f"{f['path']}/video.json", None, exc.field, exc.reason))
            continue
        for k in rec["kept"]:
            if not (root / f["path"] / k["file"]).is_file():
                problems.append(Problem(f"{f['path']}/{k['file']}", None, None, "kept in video.json but missing"))
        frames += len(rec["kept"])
    return frames


def validate_tree(root: Path, *, images: str = "decode", workers: int = 1, progress: bool = True
                  ) -> list[tuple[Path, str, Report]]:
    """Every dataset under `root`, each validated by its kind; [] when there is none."""
    return [(d, *validate_dataset(d, images=images, workers=workers, progress=progress)) for d in find_datasets(root)]
