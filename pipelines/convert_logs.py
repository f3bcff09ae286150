"""Stage `convert_logs`: robot logs -> Episodes (family `real`).

    run(cfg, [input, ...], out_dir) -> StageResult

Inputs: ROS1 `.bag`, ROS2 bag folders (sqlite3 or MCAP storage), bare `.mcap`, RECON `.h5`/`.hdf5`,
CityWalker `pose_label_N.txt`, or folders holding any of them (searched recursively). Per input (one
unit of work, resumable): stream the log into a Track, cut it into segments, write one Episode per
segment into `.{out}.partial/_units/<input>/`. A failing input is recorded as a skip with its reason
code and the others go on. Then the Episodes are moved to `out/<episode_id>/` and the manifest is
written last. Same inputs and preset give byte-identical Episodes.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import shutil
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from socnav_data.engine import run_items
from socnav_data.episode import EPISODE_SCHEMA
from socnav_data.errors import LogError, SocnavError
from socnav_data.io import hdf5
from socnav_data.io.bags import log_files, open_log
from socnav_data.logs.citywalker import read_citywalker
from socnav_data.logs.presets import LogPreset
from socnav_data.logs.recon import read_recon
from socnav_data.logs.rosbag import read_bag
from socnav_data.logs.track import drops, is_info, write_track_episodes
from socnav_data.manifest import (
    MANIFEST_NAME,
    config_dict,
    inputs_digest,
    sha256_file,
    sha256_text,
    tree_digest,
    write_json_atomic,
    write_manifest,
)
from socnav_data.outputs import entry_size
from socnav_data.plots import trajectory_sheet

from ._stage import StageResult, commit_output, config_hash, existing_output, guarded_output, partial_dir

STAGE = "convert_logs"
UNIT_INFO = "_unit.json"
PICTURE = "_trajectories.png"
log = logging.getLogger(__name__)
LOG_SUFFIXES = (".bag", ".mcap")
HDF5_SUFFIXES = (".h5", ".hdf5")


@dataclass(frozen=True)
class LogInput:
    """One recording to convert."""

    kind: str  # bag | recon | citywalker
    path: Path
    key: str = ""  # stem + digest: the unit's folder name and the recording id's tail
    sha256: str = ""
    files: tuple[tuple[str, str, int], ...] = ()  # (name, sha256, bytes) of each source file


def _kind(p: Path) -> str | None:
    if p.is_dir() and (p / "metadata.yaml").is_file():
        return "bag"
    if p.is_file():
        if p.suffix in LOG_SUFFIXES:
            return "bag"
        if p.suffix in HDF5_SUFFIXES:
            return "recon"
        if p.suffix == ".txt" and (p.name.startswith("pose_label") or p.name.startswith("pose_traj")):
            return "citywalker"
    return None


def discover(paths: list[Path]) -> tuple[list[LogInput], list[dict[str, str]]]:
    """Inputs under `paths` (files, ROS2 bag folders, or folders searched recursively) and skips."""
    found: dict[Path, LogInput] = {}
    skipped: list[dict[str, str]] = []
    for p in map(Path, paths):
        if not p.exists():
            skipped.append({"item": p.name, "code": "missing_input", "reason": f"{p.name}: does not exist"})
            continue
        kind = _kind(p)
        if kind:
            found.setdefault(p.resolve(), LogInput(kind, p))
            continue
        if p.is_file():
            skipped.append({"item": p.name, "code": "unknown_input",
                            "reason": f"{p.name}: not a .bag, .mcap, ROS2 bag folder, .h5/.hdf5 or pose_label_N.txt"})
            continue
        bag_dirs = sorted(q.parent for q in p.rglob("metadata.yaml"))
        for q in sorted(p.rglob("*")):
            if any(d == q or d in q.parents for d in bag_dirs) and q not in bag_dirs:
                continue  # the storage files of a ROS2 bag are read through its folder
            k = _kind(q)
            if k:
                found.setdefault(q.resolve(), LogInput(k, q))
    return [found[k] for k in sorted(found, key=lambda r: str(found[r].path))], skipped


def _files_of(inp: LogInput) -> list[Path]:
    if inp.kind == "citywalker":
        from socnav_data.logs.citywalker import image_folder

        try:
            return [inp.path, image_folder(inp.path)]
        except LogError:
            return [inp.path]
    return log_files(inp.path)


def fingerprint(inp: LogInput) -> LogInput:
    """`inp` with its source files hashed and its key (stem + digest) set."""
    files = []
    for f in _files_of(inp):
        if f.is_dir():
            size = sum(q.stat().st_size for q in f.rglob("*") if q.is_file())
            files.append((f.name, tree_digest(f), size))
        else:
            files.append((f.name, sha256_file(f), f.stat().st_size))
    digest = files[0][1] if len(files) == 1 else hashlib.sha256(json.dumps(files).encode()).hexdigest()
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", inp.path.stem if inp.path.is_file() else inp.path.name).strip("._-") or "log"
    return LogInput(inp.kind, inp.path, f"{stem[:80]}-{digest[:8]}", digest, tuple(files))


@dataclass(frozen=True)
class _Unit:
    inp: LogInput
    cfg: LogPreset
    units_dir: str
    progress: bool = False


def unit_name(inp: LogInput) -> str:
    """A hashed input's unit folder: its key, and its path (two copies of one log get two units)."""
    return f"{inp.key}-{sha256_text(str(inp.path.resolve()))[:8]}"


def convert_one(inp: LogInput, cfg: LogPreset, units_dir: Path, progress: bool = False) -> dict[str, Any]:
    """Convert one input into Episodes under `units_dir / unit_name(input)`; returns the unit's info.

    An input not yet hashed (`inp.sha256` empty) is hashed on a thread while its log is read: the digest
    is needed only when the Episodes are written (it is in their recording id), so a first run reads each
    log once for both. The unit is written into a `.tmp` folder and renamed when done, with `_unit.json`
    (what was written, every drop by reason). Raises the input's `SocnavError` (the tmp folder is removed).
    """
    units_dir = Path(units_dir)
    tmp = units_dir / f".{sha256_text(str(inp.path.resolve()))[:16]}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    pool = ThreadPoolExecutor(1, thread_name_prefix="sha256")
    hashing = None if inp.sha256 else pool.submit(fingerprint, inp)
    try:
        with ExitStack() as stack:
            if inp.kind == "bag":
                reader = stack.enter_context(open_log(inp.path))
                bar = stack.enter_context(tqdm(total=sum(t.count for t in reader.topics.values()), desc=inp.path.name,
                                               unit="msg", unit_scale=True, leave=False, disable=None if progress else True))
                track = read_bag(reader, cfg, tmp / "_spool", "", [], progress=bar.update)
            elif inp.kind == "recon":
                f = stack.enter_context(hdf5.open_h5(inp.path))
                track = read_recon(f, inp.path, cfg, "", [])
            else:
                track = read_citywalker(inp.path, cfg, "", [])
            if hashing is not None:
                inp = hashing.result()
            track.recording_id = f"{cfg.dataset}_{inp.key}"
            track.source_files = [{"name": n, "sha256": h, "bytes": b} for n, h, b in inp.files]
            with_frames = track.streams.get("image") is not None
            episodes = write_track_episodes(track, cfg, tmp, with_frames=with_frames)
        shutil.rmtree(tmp / "_spool", ignore_errors=True)
        if not episodes:
            raise LogError(inp.path, None, f"no Episode written: dropped {drops(track.counts)}", _why_nothing(track))
        info = {"input": inp.key, "sha256": inp.sha256, "unit": unit_name(inp), "kind": inp.kind,
                "recording_id": track.recording_id, "episodes": episodes, "streams": track.streams,
                "time_source": track.time_source, "counts": dict(sorted((+track.counts).items())), "extra": track.extra}
        write_json_atomic(tmp / UNIT_INFO, info)
        final = units_dir / unit_name(inp)
        if final.exists():
            shutil.rmtree(final)
        tmp.rename(final)
        return info
    except SocnavError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if exc.path is None:  # errors raised below the reader (TF chain, camera) name the input here
            raise type(exc)(inp.path, exc.field, exc.reason, exc.hint) from exc
        raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        pool.shutdown(wait=False, cancel_futures=True)  # a failed read does not wait for the hash


def _why_nothing(track) -> str:
    """What to do when a recording gave no Episode: the dominant reason decides the hint."""
    c = track.counts
    unpaired = c["outside_pose_range"] + c["no_pose_near"]
    if track.frame_ns.size and unpaired >= track.frame_ns.size / 2:
        f0, f1 = track.frame_ns[0] / 1e9, track.frame_ns[-1] / 1e9
        p0, p1 = track.pose_ns[0] / 1e9, track.pose_ns[-1] / 1e9
        return (f"frames ({f0:.1f}-{f1:.1f} s) and poses ({p0:.1f}-{p1:.1f} s) do not line up in time: "
                "if the streams use different clocks, try --set time_source=record")
    return "lower min_segment_s / min_segment_m, or check the pose stream"


def _convert_unit(unit: _Unit) -> dict[str, Any]:
    return convert_one(unit.inp, unit.cfg, Path(unit.units_dir), unit.progress)


def _finished(folder: Path) -> dict[str, Any] | None:
    try:
        info = json.loads((folder / UNIT_INFO).read_text())
    except (OSError, ValueError):
        return None
    return info if all((folder / e["id"] / "episode.json").is_file() for e in info["episodes"]) else None


def _fingerprint_all(found: list[LogInput], workers: int, progress: bool) -> tuple[list[LogInput], list[dict[str, str]]]:
    """Hash every input (in parallel); unreadable ones become skips."""
    hashed, skipped = [], []
    for res, inp in zip(run_items(fingerprint, [(str(i.path), i) for i in found], workers=workers, desc="hashing",
                                  progress=progress), found, strict=True):
        if res.ok:
            hashed.append(res.value)
        else:
            skipped.append({"item": inp.path.name, "code": res.code, "reason": _relative(res.message, inp)})
    return hashed, skipped


def run(cfg: LogPreset, inputs: list[Path], out_dir: Path, *, preset: str = "generic", overwrite: bool = False,
        workers: int = 1, progress: bool = True, verify: bool = False) -> StageResult:
    """Convert robot logs into Episode folders under `out_dir` (+ `_manifest.json`).

    Args:
        cfg: the converter preset (topics, rates, filters).
        inputs: logs, or folders holding them.
        out_dir: folder to create; one sub-folder per Episode.
        preset: the preset's name, recorded in the manifest.
        workers: processes, one input each.

        verify: the up-to-date check compares each listed Episode's sha256 too (not only its size).

    Raises `SocnavError` when no input converts; otherwise failures are skips in the manifest.
    `out_dir` is locked for the run.
    """
    out_dir = Path(out_dir)
    with guarded_output(out_dir, inputs):
        return _run(cfg, [Path(p) for p in inputs], out_dir, preset, overwrite, workers, progress, verify)


def _run(cfg: LogPreset, inputs: list[Path], out_dir: Path, preset: str, overwrite: bool, workers: int, progress: bool,
         verify: bool) -> StageResult:
    found, skipped = discover(inputs)
    chash = config_hash(cfg)
    staging = partial_dir(out_dir)
    # Inputs are hashed first only where that can save work: a finished output to compare with (a rerun
    # is skipped), or units of a killed run to reuse. Otherwise each unit hashes its log while reading it.
    if (out_dir / MANIFEST_NAME).is_file() or staging.exists():
        found, hash_skips = _fingerprint_all(found, workers, progress)
        skipped += hash_skips
        done = existing_output(out_dir, chash, inputs_digest(_inputs_list(found)), overwrite, stage=STAGE, verify=verify)
        if done is not None:
            return StageResult(STAGE, out_dir, True, done["counts"], _summary(done, skipped=True), done)
    else:
        existing_output(out_dir, chash, "", overwrite, stage=STAGE)  # only refuses a foreign folder in the way
    if not found:
        reasons = "; ".join(s["reason"] for s in skipped[:3])
        where = ", ".join(map(str, inputs))
        raise SocnavError(None, None, f"no log to convert under {where}" + (f": {reasons}" if reasons else ""),
                          "pass .bag/.mcap files, ROS2 bag folders, RECON .h5 files or CityWalker pose_label_N.txt files")
    units_dir = staging / "_units" / chash[:16]
    units_dir.mkdir(parents=True, exist_ok=True)
    infos: dict[str, dict[str, Any]] = {}  # input path -> unit info
    todo = []
    for inp in found:
        finished = _finished(units_dir / unit_name(inp)) if inp.sha256 else None
        if finished is not None:  # finished by an earlier, interrupted run
            infos[str(inp.path)] = finished
        else:
            todo.append((str(inp.path), _Unit(inp, cfg, str(units_dir), progress and workers <= 1)))
    by_path = {str(i.path): i for i in found}
    failed = []
    for res in run_items(_convert_unit, todo, workers=workers, desc="logs", progress=progress):
        if res.ok:
            infos[res.item_id] = res.value
        else:
            inp = by_path[res.item_id]
            failed.append(res)
            skipped.append({"item": inp.path.name, "code": res.code, "reason": _relative(res.message, inp)})
            log.info("skipped %s: %s", inp.path.name, res.message)
    # One content under two names: the first path is kept, whichever finished first.
    kept: dict[str, str] = {}
    for path in sorted(infos):
        sha = infos[path]["sha256"]
        if sha in kept:
            skipped.append({"item": Path(path).name, "code": "duplicate_input",
                            "reason": f"{Path(path).name}: same content as {Path(kept[sha]).name}"})
            shutil.rmtree(units_dir / infos[path]["unit"], ignore_errors=True)
        else:
            kept[sha] = path
    infos = {infos[p]["input"]: infos[p] for p in kept.values()}
    if not infos:
        shutil.rmtree(staging, ignore_errors=True)  # nothing finished: nothing worth resuming
        if len(failed) == 1 and failed[0].error is not None:  # one input: its own error, as if converted alone
            raise failed[0].error
        raise LogError(None, None, f"none of {len(failed)} inputs converted: "
                       + "; ".join(f"{by_path[r.item_id].path.name} [{r.code}]" for r in failed[:10]),
                       "rerun with -v for each reason, or convert one input to see its error")
    # The manifest lists every readable input, converted or not (failed ones hashed now if not yet).
    failed_inputs = [by_path[r.item_id] for r in failed]
    unhashed = [i for i in failed_inputs if not i.sha256]
    rehashed, _ = _fingerprint_all(unhashed, 1, False) if unhashed else ([], [])
    listed = [LogInput(i["kind"], Path("."), i["input"], i["sha256"]) for i in infos.values()]
    listed += [i for i in failed_inputs if i.sha256] + rehashed
    inputs_list = _inputs_list([i for i in listed if i.sha256 not in kept or i.key in infos])
    digest = inputs_digest(inputs_list)
    files = _collect(infos, units_dir, staging)
    manifest = _manifest(cfg, preset, chash, inputs_list, digest, files, infos, skipped)
    shutil.rmtree(staging / "_units")
    # The picture to check a conversion at a glance: each recording top-down, split into its Episodes.
    trajectory_sheet([staging / f["path"] for f in files], staging / PICTURE)
    write_manifest(staging, manifest)
    commit_output(staging, out_dir)
    summary = _summary(manifest)
    log.info(summary)
    return StageResult(STAGE, out_dir, False, manifest["counts"], summary, manifest, len(found) - len(todo))


def _inputs_list(inputs: list[LogInput]) -> list[dict[str, str]]:
    """The manifest's inputs: one per distinct content (the first name of a duplicate), by key."""
    seen: dict[str, dict[str, str]] = {}
    for i in sorted(inputs, key=lambda i: i.key):
        seen.setdefault(i.sha256, {"id": i.key, "sha256": i.sha256})
    return sorted(seen.values(), key=lambda d: d["id"])


def _relative(message: str, inp: LogInput) -> str:
    """A skip reason naming its input by file name (manifests hold no absolute paths)."""
    for prefix in sorted({str(inp.path.resolve().parent), str(inp.path.parent)}, key=len, reverse=True):
        if prefix not in ("", "."):
            message = message.replace(prefix + "/", "")
    return message


def _collect(infos: dict[str, dict[str, Any]], units_dir: Path, staging: Path) -> list[dict[str, Any]]:
    """Move every unit's Episodes to `staging/<episode_id>`.

    Whatever else lies at the top of the staging folder was collected by a killed run (perhaps with other
    inputs) and is removed, so the committed folder holds exactly the manifest's Episodes.
    """
    for stale in staging.iterdir():
        if stale.name != "_units":
            shutil.rmtree(stale) if stale.is_dir() else stale.unlink()
    files = []
    for key in sorted(infos):
        for e in infos[key]["episodes"]:
            dest = staging / e["id"]
            (units_dir / infos[key]["unit"] / e["id"]).rename(dest)
            size = entry_size(dest)
            files.append({"path": e["id"], "sha256": tree_digest(dest), "bytes": size, "samples": e["frames"]})
    return files


def _manifest(cfg, preset, chash, inputs_list, digest, files, infos, skipped) -> dict[str, Any]:
    dropped: Counter[str] = Counter()
    seen: Counter[str] = Counter()
    by_dataset: Counter[str] = Counter()
    frames = poses = 0
    duration = path = 0.0
    for info in infos.values():
        dropped.update(drops(Counter(info["counts"])))
        seen.update({k: v for k, v in info["counts"].items() if is_info(k)})
        for e in info["episodes"]:
            by_dataset[cfg.dataset] += 1
            frames += e["frames"]
            poses += e["poses"]
            duration += e["duration_s"]
            path += e["path_m"]
    return {
        "stage": STAGE,
        "kind": EPISODE_SCHEMA,
        "config": config_dict(cfg),
        "config_hash": chash,
        "inputs": inputs_list,
        "inputs_digest": digest,
        "files": files,
        "counts": {"total": len(files), "by_family": {"real": len(files)}, "by_dataset": dict(by_dataset)},
        "skipped": sorted(skipped, key=lambda s: s["item"]),
        "stats": {
            "preset": preset,
            "inputs_converted": len(infos),
            "frames": frames, "poses": poses, "duration_s": round(duration, 3), "path_m": round(path, 3),
            "dropped": dict(sorted(dropped.items())),
            "seen": dict(sorted(seen.items())),
            "per_input": {k: {"recording_id": v["recording_id"], "episodes": [e["id"] for e in v["episodes"]],
                              "streams": v["streams"], "time_source": v["time_source"], "counts": v["counts"]}
                          for k, v in sorted(infos.items())},
        },
    }


def _summary(manifest: dict[str, Any], skipped: bool = False) -> str:
    st = manifest["stats"]
    head = "convert_logs (up to date)" if skipped else "convert_logs"
    return (f"{head}: inputs={st['inputs_converted']} episodes={manifest['counts']['total']} frames={st['frames']} "
            f"duration={st['duration_s']:.0f}s path={st['path_m']:.0f}m skipped={len(manifest['skipped'])}"
            + ("" if skipped else f" (picture: {PICTURE})"))
