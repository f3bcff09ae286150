"""Stage `extract_frames`: walking videos -> frames with their presentation times, chunked for SfM.

    run(cfg, [video or folder, ...], out_dir) -> StageResult

Per video (one unit of work): decode (at most `max_width` wide), sample at `fps` by presentation time,
drop textureless, blurred and near-duplicate frames, split at scene cuts, and cut each segment into
overlapping chunks whose overlaps fall on straight stretches. Writes `out/<video_id>/frames/{k:06d}.jpg`
and `out/<video_id>/video.json` (schema
`video_frames.v1`: sha256, duration, fps, resolution, codec, every kept and dropped frame, chunks), each
video folder renamed into place when done, the manifest last. An unreadable video is a skip with its
reason; the others go on.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import shutil
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from socnav_data.engine import run_items
from socnav_data.errors import SocnavError, VideoError
from socnav_data.io import video as vio
from socnav_data.io.images import encode_jpeg
from socnav_data.manifest import config_dict, inputs_digest, sha256_file, tree_digest, write_json_atomic, write_manifest
from socnav_data.outputs import entry_size
from socnav_data.schemas import check_record
from socnav_data.video.frames import FrameSpec, chunks, select

from ._stage import StageResult, commit_output, config_hash, existing_output, guarded_output, partial_dir

STAGE = "extract_frames"
SCHEMA = "video_frames.v1"
VIDEO_SUFFIXES = (".mp4", ".mkv", ".webm", ".avi", ".mov", ".m4v")
log = logging.getLogger(__name__)
Config = FrameSpec
PRESETS: dict[str, FrameSpec] = {"default": FrameSpec(), "dense": FrameSpec(fps=5.0), "sparse": FrameSpec(fps=2.0)}


def _is_sequence(folder: Path) -> bool:
    """A folder holding at least two images directly: an image sequence (one input)."""
    return sum(1 for q in folder.iterdir() if q.is_file() and q.suffix.lower() in vio.IMAGE_SUFFIXES) >= 2


def discover(paths: list[Path]) -> tuple[list[Path], list[dict[str, str]]]:
    """Inputs under `paths`: video files and image-sequence folders (folders holding 2+ images directly),
    searched recursively; and skips for missing ones."""
    found, skipped = {}, []
    for p in map(Path, paths):
        if p.is_dir():
            for q in [p, *sorted(p.rglob("*"))]:
                if q.is_file() and q.suffix.lower() in VIDEO_SUFFIXES:
                    found.setdefault(q.resolve(), q)
                elif q.is_dir() and _is_sequence(q):
                    found.setdefault(q.resolve(), q)
        elif p.is_file():
            found.setdefault(p.resolve(), p)
        else:
            skipped.append({"item": p.name, "code": "missing_input", "reason": f"{p.name}: does not exist"})
    return sorted(found.values(), key=str), skipped


def fingerprint(path: Path) -> str:
    """sha256 of a video file, or of an image sequence (its image files' names and contents, in order)."""
    if not path.is_dir():
        return sha256_file(path)
    h = hashlib.sha256()
    for f in vio.sequence_files(path):
        h.update(f.name.encode() + b"\x00" + sha256_file(f).encode() + b"\n")
    return h.hexdigest()


def video_id(path: Path, sha256: str) -> str:
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", path.stem).strip("._-") or "video"
    return f"{stem[:80]}-{sha256[:8]}"


@dataclass(frozen=True)
class _Unit:
    path: str
    sha256: str
    out_dir: str
    spec: FrameSpec


def extract_one(path: Path, sha256: str, spec: FrameSpec, out_dir: Path) -> dict[str, Any]:
    """Extract one video into `out_dir` (written as `.tmp` beside it, renamed when done); its video.json."""
    path, out_dir = Path(path), Path(out_dir)
    if path.is_dir():  # an image sequence: the same filters and chunking, times from the file names
        info, files, times, time_source = vio.probe_sequence(path, spec.sequence_fps)
        source = {"name": path.name, "sha256": sha256, "bytes": sum(f.stat().st_size for f in files),
                  "kind": "image_sequence", "images": len(files), "time_source": time_source}
        decode = vio.sequence_frames(files, times, spec.max_width)
    else:
        info = vio.probe(path)
        source = {"name": path.name, "sha256": sha256, "bytes": path.stat().st_size}
        decode = vio.frames(path, spec.max_width)
    tmp = out_dir.with_name(f".{out_dir.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "frames").mkdir(parents=True)
    try:
        kept: list[dict[str, Any]] = []
        dropped: list[dict[str, Any]] = []
        counts: Counter[str] = Counter()
        decoded = {"n": 0, "first": None, "last": None, "size": None}

        def frames():
            for i, pts, rgb in decode:
                decoded["n"] += 1
                decoded["first"] = pts if decoded["first"] is None else decoded["first"]
                decoded["last"] = pts
                decoded["size"] = rgb.shape[:2]
                yield i, pts, rgb

        last_pts = None
        for d in select(frames(), spec):
            counts["sampled"] += 1
            counts["scene_cuts"] += int(d.scene_cut)
            if last_pts is not None and d.pts_ns <= last_pts:  # a damaged stream's clock running backwards
                counts["non_increasing_pts"] += 1
                continue
            last_pts = d.pts_ns
            if not d.keep:
                counts[d.reason] += 1
                dropped.append({"index": d.index, "pts_ns": d.pts_ns, "reason": d.reason})
                continue
            name = f"frames/{len(kept):06d}.jpg"
            (tmp / name).write_bytes(encode_jpeg(d.rgb, spec.jpeg_quality))
            kept.append({"file": name, "index": d.index, "pts_ns": d.pts_ns, "segment": d.segment,
                         "sharpness": round(d.sharpness, 3), "shift_px": round(d.shift_px, 2)})
        if decoded["n"] == 0:
            raise VideoError(path, None, "no frame decodes", "the file is damaged or not a video")
        if not kept:
            raise VideoError(path, None, f"no frame kept of {counts['sampled']} sampled: {dict(+counts)}")
        period = 1.0 / info.fps if info.fps > 0 else 0.0
        truncated = info.declared_frames > 0 and decoded["n"] < 0.98 * info.declared_frames - 2
        pts = np.array([k["pts_ns"] for k in kept], dtype=np.int64)
        segs = np.array([k["segment"] for k in kept], dtype=np.int64)
        shifts = np.array([k["shift_px"] for k in kept])
        counts["kept"] = len(kept)
        counts["decoded"] = decoded["n"]
        rec = {
            "schema": SCHEMA, "id": out_dir.name,
            "source": source,
            "video": {"width": info.width, "height": info.height, "fps": info.fps, "codec": info.codec,
                      "declared_frames": info.declared_frames, "decoded_frames": decoded["n"],
                      "duration_s": round((decoded["last"] - decoded["first"]) / 1e9 + period, 6), "truncated": bool(truncated),
                      "frame_width": int(decoded["size"][1]), "frame_height": int(decoded["size"][0])},
            "spec": asdict(spec), "kept": kept, "dropped": dropped, "chunks": chunks(pts, segs, spec, shifts),
            "counts": dict(sorted(counts.items())),
        }
        check_record(SCHEMA, rec, out_dir / "video.json")
        write_json_atomic(tmp / "video.json", rec)
        if out_dir.exists():
            shutil.rmtree(out_dir)
        tmp.rename(out_dir)
        return {"id": out_dir.name, "kept": len(kept), "counts": rec["counts"], "truncated": bool(truncated),
                "duration_s": rec["video"]["duration_s"], "chunks": len(rec["chunks"])}
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _extract_unit(unit: _Unit) -> dict[str, Any]:
    return extract_one(Path(unit.path), unit.sha256, unit.spec, Path(unit.out_dir))


def run(cfg: FrameSpec, inputs: list[Path], out_dir: Path, *, overwrite: bool = False, workers: int = 1,
        progress: bool = True, verify: bool = False) -> StageResult:
    """Extract frames from videos into `out_dir` (one folder per video + `_manifest.json`; locked for
    the run); `verify` makes the up-to-date check compare sha256 too."""
    out_dir = Path(out_dir)
    with guarded_output(out_dir, inputs):
        return _run(cfg, [Path(p) for p in inputs], out_dir, overwrite, workers, progress, verify)


def _run(cfg: FrameSpec, inputs: list[Path], out_dir: Path, overwrite: bool, workers: int, progress: bool,
         verify: bool) -> StageResult:
    videos, skipped = discover(inputs)
    hashes = {str(v): fingerprint(v) for v in videos}
    inputs_list = [{"id": video_id(v, hashes[str(v)]), "sha256": hashes[str(v)]} for v in videos]
    digest = inputs_digest(inputs_list)
    chash = config_hash(cfg)
    done = existing_output(out_dir, chash, digest, overwrite, stage=STAGE, verify=verify)
    if done is not None:
        return StageResult(STAGE, out_dir, True, done["counts"], _summary(done, True), done)
    if not videos:
        raise SocnavError(None, None, f"no video under {', '.join(map(str, inputs))}",
                          f"pass video files ({', '.join(VIDEO_SUFFIXES)}), folders of images (a sequence), or folders "
                          "holding them")
    staging = partial_dir(out_dir)
    staging.mkdir(parents=True, exist_ok=True)
    todo, infos = [], {}
    for v in videos:
        vid = video_id(v, hashes[str(v)])
        if (staging / vid / "video.json").is_file():  # finished by an interrupted earlier run
            rec = json.loads((staging / vid / "video.json").read_text())
            infos[vid] = {"id": vid, "kept": len(rec["kept"]), "counts": rec["counts"], "truncated": rec["video"]["truncated"],
                          "duration_s": rec["video"]["duration_s"], "chunks": len(rec["chunks"])}
            continue
        todo.append((vid, _Unit(str(v), hashes[str(v)], str(staging / vid), cfg)))
    names = {vid: Path(u.path).name for vid, u in todo}
    failed = []
    for res in run_items(_extract_unit, todo, workers=workers, desc="videos", progress=progress):
        if res.ok:
            infos[res.item_id] = res.value
        else:
            failed.append(res)
            reason = res.message.replace(str(Path(dict(todo)[res.item_id].path).parent) + "/", "")
            skipped.append({"item": names[res.item_id], "code": res.code, "reason": reason})
    if not infos:
        shutil.rmtree(staging, ignore_errors=True)
        if len(failed) == 1 and failed[0].error is not None:
            raise failed[0].error
        raise VideoError(None, None, f"none of {len(failed)} videos extracted", "rerun with -v for each reason")
    for stale in staging.iterdir():  # folders of videos no longer among the inputs
        if stale.name not in infos:
            shutil.rmtree(stale) if stale.is_dir() else stale.unlink()
    files = [{"path": vid, "sha256": tree_digest(staging / vid),
              "bytes": entry_size(staging / vid), "samples": infos[vid]["kept"]}
             for vid in sorted(infos)]
    totals: Counter[str] = Counter()
    for i in infos.values():
        totals.update(i["counts"])
    manifest = {
        "stage": STAGE, "kind": SCHEMA, "config": config_dict(cfg), "config_hash": chash, "inputs": inputs_list,
        "inputs_digest": digest, "files": files,
        "counts": {"total": sum(i["kept"] for i in infos.values()), "by_family": {"video": len(infos)}},
        "skipped": sorted(skipped, key=lambda s: s["item"]),
        "stats": {"videos": len(infos), "counts": dict(sorted(totals.items())),
                  "duration_s": round(sum(i["duration_s"] for i in infos.values()), 3),
                  "chunks": sum(i["chunks"] for i in infos.values()),
                  "truncated": sorted(v for v, i in infos.items() if i["truncated"])},
    }
    write_manifest(staging, manifest)
    commit_output(staging, out_dir)
    return StageResult(STAGE, out_dir, False, manifest["counts"], _summary(manifest), manifest, len(videos) - len(todo))


def _summary(manifest: dict[str, Any], skipped: bool = False) -> str:
    st = manifest["stats"]
    c = st["counts"]
    head = "extract_frames (up to date)" if skipped else "extract_frames"
    return (f"{head}: videos={st['videos']} duration={st['duration_s']:.0f}s kept={manifest['counts']['total']} "
            f"blurred={c.get('blurred', 0)} near_duplicate={c.get('near_duplicate', 0)} scene_cuts={c.get('scene_cuts', 0)} "
            f"chunks={st['chunks']} skipped={len(manifest['skipped'])}")
