"""Stage `reconstruct_sfm`: extract_frames output -> SfM per chunk -> audited metric scale -> Episodes.

    run(cfg, [frames folder, ...], out_dir, depth_dir=None) -> StageResult

Per video (one unit of work):
1. every chunk of `video.json` is reconstructed (`video/backend.py`: pycolmap by default) from its kept
   frames; every sub-model with enough frames is a candidate (never only model 0);
2. each candidate gets gravity and metric scale (`video/scale.py`): local ground planes and the
   camera-height prior (per model and in ~5 s windows, positions integrated with the windowed scale),
   metric depth maps where supplied, and a plausible walking speed. The `primary` method sets the scale;
   the others cross-check it within `scale_tolerance`;
3. geometric quality checks (`video/quality.py`); a chunk whose models fail a check or a cross-check is
   retried (another seed, then the other mapper; features and matches are reused) and the attempt that
   accepts the most frames is kept; what is still rejected is counted by reason code;
4. accepted pieces of consecutive chunks are joined on their shared frames (`video/stitch.py`); a gap
   (no shared frames, a hole in the frames longer than `max_frame_gap_s`, a bad alignment) starts a new
   segment;
5. each segment becomes an Episode (family `video`): its registered frames with their presentation
   times, the 2-D trajectory in metres on the ground plane, the scale record (method, estimate,
   cross-checks, relative uncertainty, intrinsics source), and the frames the near-duplicate filter left
   out of SfM kept as a stationary stretch (the pose held).
A video with no accepted segment is a skip with a typed error: `sfm_failed` (too few frames register:
no texture, too fast), `scale_disagreement`, or `failed_quality_checks`.
"""

from __future__ import annotations

import json
import logging
import math
import shutil
import zipfile
from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from socnav_data.config import NonNegativeFloat, PositiveFloat, Share
from socnav_data.engine import run_items
from socnav_data.episode import Camera, EpisodeMeta, PoseTrack, ScaleCheck, ScaleRecord, TagSpan, write_episode
from socnav_data.errors import ConfigError, QualityCheckError, ScaleDisagreementError, SocnavError
from socnav_data.io.colmap import CAMERA_PARAMS, Model, SfmError, SfmOptions
from socnav_data.manifest import config_dict, inputs_digest, sha256_file, tree_digest, write_manifest
from socnav_data.outputs import entry_size
from socnav_data.plots import trajectory_sheet
from socnav_data.video.backend import BACKENDS, Attempt, Reconstructor, get_backend
from socnav_data.video.quality import Failure, QualitySpec, check_model
from socnav_data.video.scale import ScaleSpec, depth_scale, fit_ground, to_ground_plane, walking_speed_mps, windowed_scale
from socnav_data.video.stitch import Piece, Segment, StitchSpec, stitch

from ._stage import StageResult, commit_output, config_hash, existing_output, guarded_output, partial_dir

STAGE = "reconstruct_sfm"
PICTURE = "_trajectories.png"
TYPICAL_WALK_MPS = 1.4
SCALE_METHODS = ("camera_height", "metric_depth")
# Rejections another seed or mapper may cure (a mis-registered stretch); too short a model is not one.
QUALITY_CODES = {"height_spread", "height_noise", "speed_outlier", "collapsed_positions", "scale_window_spread",
                 "implausible_focal"}
RETRYABLE = {"no_model", "no_ground", "scale_disagreement", "implausible_speed"} | QUALITY_CODES
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Config:
    sfm: SfmOptions = field(default_factory=SfmOptions)
    scale: ScaleSpec = field(default_factory=ScaleSpec)
    quality: QualitySpec = field(default_factory=QualitySpec)
    stitch: StitchSpec = field(default_factory=StitchSpec)
    backend: str = "colmap"  # a name given to video.backend.register_backend
    primary: str = "camera_height"  # or metric_depth (needs depth maps; camera_height where a model has none)
    scale_tolerance: float = 0.10  # cross-checking scale estimates must agree within this share
    retries: tuple[str, ...] = ("seed", "mapper")  # after a failed check: another seed, then the other mapper
    # Sub-models spanning less than min_model_s, or less than min_model_share of their chunk when the chunk
    # is shorter than that (a short clip is not a short model), are dropped (too_short).
    min_model_s: NonNegativeFloat = 5.0
    min_model_share: Share = 0.8
    # Given intrinsics (sfm.camera, --intrinsics) are in pixels of the source video ("source": rescaled by the
    # size extract_frames decoded at) or of the extracted frames ("frames"). fov_deg > 0: a horizontal field of
    # view instead (principal point at the centre), for cameras known only by it.
    intrinsics_at: Literal["source", "frames"] = "source"
    fov_deg: NonNegativeFloat = 0.0
    max_frame_gap_s: PositiveFloat = 1.5  # a longer hole in the frames (not a stop) ends a segment
    camera_height_rel_sd: NonNegativeFloat = 0.10  # how far the height prior may be off (1 sigma), for the uncertainty
    estimated_focal_rel_sd: NonNegativeFloat = 0.08  # COLMAP's self-calibration on short forward clips: 4.5-8.8 % off
    # The footage's licence as its source states it (an SPDX id such as CC-BY-4.0): recorded in each
    # Episode's source.license, carried to the samples' manifest and dataset card. Empty: not recorded.
    license: str = ""

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ConfigError(None, "backend", f"{self.backend!r}: known are {', '.join(sorted(BACKENDS))}",
                              "a reconstructor implements video.backend.Reconstructor and calls register_backend")
        if self.scale.camera_height_m <= 0:
            raise ConfigError(None, "scale.camera_height_m", "must be > 0 metres")
        if self.primary not in SCALE_METHODS:
            raise ConfigError(None, "primary", f"{self.primary!r}: use one of {', '.join(SCALE_METHODS)}")
        if bad := [r for r in self.retries if r not in ("seed", "mapper")]:
            raise ConfigError(None, "retries", f"{bad}: each retry is 'seed' or 'mapper'")
        if not 0 < self.scale_tolerance < 1:
            raise ConfigError(None, "scale_tolerance", "need 0 < scale_tolerance < 1")


PRESETS = {"default": Config(), "fast": Config(retries=()), "global": Config(sfm=SfmOptions(mapper="global"))}
# What carries the camera: the plausible speed range of a model (scale.walking_speed_mps) and the fastest step
# between two frames before it is a jump (quality.max_step_speed_mps). Walkers 0.5-2.5 m/s; cyclists in cities
# 2-8 m/s (7-29 km/h); cars in town 2-25 m/s (KITTI's drives reach ~14 m/s).
MOVERS: dict[str, tuple[tuple[float, float], float]] = {
    "walk": ((0.5, 2.5), 3.5),
    "bike": ((1.5, 9.0), 12.0),
    "vehicle": ((2.0, 25.0), 35.0),
}


SEQUENCE_TIME = {"file_name_seconds": "file_name_seconds", "index_at_fps": "nominal_rate"}  # video.json -> episode.v1


def with_mover(cfg: Config, mover: str) -> Config:
    """`cfg` with the speed checks of what carries the camera (`MOVERS`)."""
    if mover not in MOVERS:
        raise ConfigError(None, "--mover", f"unknown mover '{mover}'; known: {', '.join(MOVERS)}")
    speeds, step = MOVERS[mover]
    return replace(cfg, scale=replace(cfg.scale, walking_speed_mps=speeds), quality=replace(cfg.quality, max_step_speed_mps=step))


def _camera(model: Model, width: int, height: int) -> Camera:
    p = model.intrinsics
    if model.camera_model == "PINHOLE":
        return Camera(width, height, "pinhole", p[0], p[1], p[2], p[3])
    if model.camera_model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        return Camera(width, height, "opencv" if len(p) > 3 else "pinhole", p[0], p[0], p[1], p[2], tuple(p[3:]))
    return Camera(width, height, "unknown")


def _intrinsics_matrix(cam: Camera) -> np.ndarray:
    return np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1.0]])


class DepthMaps(Mapping[str, np.ndarray]):
    """Metric depth maps by frame name, read when asked for (`<frame stem>.npy` or `.npz`); unreadable
    ones are left out and listed in `skipped` with the reason."""

    def __init__(self, files: dict[str, Path]):
        self.files = files
        self.skipped: list[dict[str, str]] = []

    def __getitem__(self, name: str) -> np.ndarray:
        return self._load(self.files[name])

    def get(self, name: str, default: Any = None) -> Any:
        if name not in self.files:
            return default
        try:
            return self._load(self.files[name])
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:  # unreadable: skipped, listed
            self.skipped.append({"file": self.files[name].name, "reason": str(exc)})
            self.files.pop(name)
            return default

    def __iter__(self) -> Iterator[str]:
        return iter(self.files)

    def __len__(self) -> int:
        return len(self.files)

    @staticmethod
    def _load(path: Path) -> np.ndarray:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                keys = list(z.keys())
                if "depth" not in keys and len(keys) != 1:
                    raise KeyError(f"field depth: none of {keys} (want 'depth' or a single array)")
                d = z["depth" if "depth" in keys else keys[0]]
        else:
            d = np.load(path, allow_pickle=False)
        if d.ndim == 3 and d.shape[-1] == 1:
            d = d[..., 0]
        if d.ndim != 2 or not np.issubdtype(d.dtype, np.number):
            raise ValueError(f"shape {d.shape} dtype {d.dtype}: want a 2-D array of metres")
        return d


def depth_files(depth_dir: Path | None, rec: dict[str, Any]) -> dict[str, Path]:
    """Depth maps for one video's kept frames: `depth_dir/<video id>/`, `depth_dir/<video file stem>/`,
    or `depth_dir` itself, holding `<frame stem>.npy|.npz` (metres along the optical axis)."""
    if depth_dir is None:
        return {}
    stems = {Path(k["file"]).stem: Path(k["file"]).name for k in rec["kept"]}
    for d in (depth_dir / rec["id"], depth_dir / Path(rec["source"]["name"]).stem, depth_dir):
        if d.is_dir():
            found = {stems[p.stem]: p for p in sorted(d.iterdir()) if p.suffix in (".npy", ".npz") and p.stem in stems}
            if found:
                return found
    return {}


@dataclass
class _Video:
    """What every chunk of one video needs."""

    rec: dict[str, Any]
    folder: Path
    cfg: Config
    backend: Reconstructor
    depth: DepthMaps
    t_of: dict[str, int]
    work: Path
    held: str | None = None  # with estimated intrinsics: the piece whose estimate later chunks hold fixed
    intrinsics: dict[str, Any] = field(default_factory=dict)  # where given intrinsics came from (video_intrinsics)

    @property
    def size(self) -> tuple[int, int]:
        return self.rec["video"]["frame_width"], self.rec["video"]["frame_height"]


def min_span_s(cfg: Config, chunk_s: float) -> float:
    """The shortest sub-model kept: `min_model_s`, or `min_model_share` of a shorter chunk."""
    return min(cfg.min_model_s, cfg.min_model_share * chunk_s)


def video_intrinsics(cfg: Config, rec: dict[str, Any]) -> tuple[Config, dict[str, Any]]:
    """The config one video is reconstructed with: given intrinsics brought to the extracted frames'
    pixels, or made from `fov_deg`; and a record of where they came from (for the scale record)."""
    vid = rec["video"]
    fw, fh = vid["frame_width"], vid["frame_height"]
    if cfg.fov_deg > 0:
        if not cfg.fov_deg < 180:
            raise ConfigError(None, "fov_deg", f"{cfg.fov_deg}: a horizontal field of view is below 180 degrees")
        f = (fw / 2) / math.tan(math.radians(cfg.fov_deg) / 2)
        cam = (f, f, fw / 2, fh / 2)
        return replace(cfg, sfm=replace(cfg.sfm, camera=cam, camera_model="PINHOLE")), {
            "given_as": f"horizontal field of view {cfg.fov_deg:g} deg", "frames_params": [round(c, 4) for c in cam]}
    if cfg.sfm.camera is None:
        return cfg, {"given_as": "estimated"}
    if cfg.intrinsics_at == "frames" or cfg.sfm.camera_model != "PINHOLE":
        return cfg, {"given_as": "frames pixels", "frames_params": [round(c, 4) for c in cfg.sfm.camera]}
    sx, sy = fw / vid["width"], fh / vid["height"]
    fx, fy, cx, cy = cfg.sfm.camera
    cam = (fx * sx, fy * sy, cx * sx, cy * sy)  # pixel corners at integers (COLMAP): the principal point scales too
    return replace(cfg, sfm=replace(cfg.sfm, camera=cam)), {
        "given_as": f"source pixels ({vid['width']}x{vid['height']})", "source_params": list(cfg.sfm.camera),
        "scale": [round(sx, 6), round(sy, 6)], "frames_params": [round(c, 4) for c in cam]}


def _evaluate(v: _Video, m: Model, label: str, chunk_s: float = float("inf")) -> tuple[Piece | None, list[Failure]]:
    """Metric scale, cross-checks and quality checks of one sub-model: a Piece, or why not."""
    cfg = v.cfg
    t_ns = np.array([v.t_of[n] for n in m.names], dtype=np.int64)
    span_s = (t_ns[-1] - t_ns[0]) / 1e9
    need = min_span_s(cfg, chunk_s)
    if span_s < need:
        return None, [Failure("too_short", span_s, round(need, 3))]
    w, h = v.size
    cam = _camera(m, w, h)
    K = _intrinsics_matrix(cam)
    failures = []
    given = cfg.sfm.camera is not None
    if not given and v.held is None and not 0.3 * w < cam.fx < 3.0 * w:
        failures.append(Failure("implausible_focal", cam.fx / w, 3.0))
    fit = fit_ground(m, K, h, cfg.scale)
    if fit is None:
        return None, [Failure("no_ground", 0, cfg.scale.min_frames_with_plane)]
    t_s = t_ns / 1e9
    window, window_spread = windowed_scale(fit, t_s, cfg.scale)
    estimates = {"camera_height": fit.metres_per_unit}
    ds = depth_scale(m, K, (w, h), v.depth, cfg.scale) if len(v.depth) else None
    if ds is not None:
        estimates["metric_depth"] = ds.metres_per_unit
    primary = cfg.primary if cfg.primary in estimates else "camera_height"
    mpu = estimates[primary]
    # The windowed scale keeps its shape (the drift); its level comes from the primary method. Where it
    # varies by less than 4 % the windows differ by their local bias (up to 2 % measured on a bend), not by
    # drift: one scale (a 12 % drift over a model shows as ~8 %: the end windows are half windows).
    drifts = cfg.scale.windowed and window.max() / window.min() - 1 > cfg.scale.drift_min_range
    shape = window / fit.metres_per_unit if drifts else np.ones(len(t_s))
    x, y, yaw = to_ground_plane(m, fit, mpu * shape)
    speed = walking_speed_mps(x, y, t_s)
    lo, hi = cfg.scale.walking_speed_mps
    checks = [ScaleCheck(k, round(e, 6), abs(e / mpu - 1) <= cfg.scale_tolerance) for k, e in estimates.items() if k != primary]
    # The walking-speed check states the scale a typical 1.4 m/s walk would imply, and whether the primary
    # scale gives a speed in the plausible range.
    checks.append(ScaleCheck("walking_speed", round(mpu * TYPICAL_WALK_MPS / max(speed, 1e-9), 6), bool(lo <= speed <= hi)))
    for c in checks[:-1]:
        if not c.agrees:
            failures.append(Failure("scale_disagreement", c.metres_per_unit / mpu, cfg.scale_tolerance))
    if not checks[-1].agrees:
        failures.append(Failure("implausible_speed", speed, hi if speed > hi else lo))
    failures += check_model(x, y, yaw, t_s, fit.height_drift, window_spread, cfg.quality, fit.height_spread)
    heights = int(np.isfinite(fit.heights).sum())
    fit_sd = fit.height_spread / math.sqrt(max(heights, 1))
    prior_sd = cfg.camera_height_rel_sd if primary == "camera_height" else ds.spread / math.sqrt(max(ds.frames, 1))
    focal_sd = 0.0 if given else cfg.estimated_focal_rel_sd
    info = {
        "label": label, "frames": len(m.names), "reprojection_error_px": round(m.reprojection_error_px, 4),
        "points": int(len(m.points_xyz)), "height_spread": round(fit.height_drift, 4),
        "height_noise": round(fit.height_spread, 4), "plane_frames": heights,
        "walking_speed_mps": round(speed, 4), "primary": primary, "metres_per_unit": round(mpu, 6),
        "estimates": {k: round(e, 6) for k, e in estimates.items()},
        "window_scale": {"min": round(float(mpu * window.min() / fit.metres_per_unit), 6), "applied": bool(drifts),
                         "max": round(float(mpu * window.max() / fit.metres_per_unit), 6), "spread": round(window_spread, 4)},
        "uncertainty_rel": round(math.sqrt(fit_sd**2 + prior_sd**2 + focal_sd**2), 4),
        "intrinsics": {"source": "given" if given else "estimated" if v.held is None else f"estimated in {v.held}",
                       "model": m.camera_model, "params": [round(p, 4) for p in m.intrinsics], "focal_rel_sd": focal_sd,
                       **({k: val for k, val in v.intrinsics.items() if k != "given_as"} if given else {}),
                       "given_as": v.intrinsics.get("given_as", "estimated") if given else "estimated"},
        "checks": [{"method": c.method, "metres_per_unit": c.metres_per_unit, "agrees": c.agrees} for c in checks],
    }
    if ds is not None:
        info["metric_depth"] = {"frames": ds.frames, "points": ds.points, "spread": round(ds.spread, 4)}
    if primary != cfg.primary:  # e.g. metric_depth asked for, but no depth map falls on this model
        info["primary_requested"] = cfg.primary
    if failures:
        return None, failures
    return Piece(m.names, t_ns, x, y, yaw, {**info, "camera": cam, "intrinsics_raw": (m.camera_model, tuple(m.intrinsics))}), []


def _attempts(cfg: Config) -> list[Attempt]:
    first = Attempt(cfg.sfm.mapper, cfg.sfm.seed)
    out = [first]
    for r in cfg.retries:
        if r == "seed":
            out.append(Attempt(first.mapper, first.seed + 1))
        else:
            out.append(Attempt("global" if first.mapper == "incremental" else "incremental", first.seed))
    return out


def _chunk(v: _Video, ch: dict[str, Any], counts: Counter[str]) -> tuple[list[Piece], dict[str, Any]]:
    """Accepted pieces of one chunk (the best attempt), and the record of every attempt."""
    names = [Path(v.rec["kept"][i]["file"]).name for i in ch["frames"]]
    pts = [v.rec["kept"][i]["pts_ns"] for i in ch["frames"]]
    chunk_s = (max(pts) - min(pts)) / 1e9 if pts else 0.0
    tried: list[dict[str, Any]] = []
    best: tuple[int, list[Piece], list[dict[str, Any]]] | None = None
    attempts = _attempts(v.cfg)
    for att in attempts:
        try:
            models = v.backend.reconstruct(v.folder / "frames", names, v.work / f"chunk{ch['chunk']:03d}", att)
        except SfmError as exc:
            tried.append({"attempt": att.label, "result": "no_model", "reason": exc.reason})
            rejected = [{"label": f"c{ch['chunk']:02d}", "failures": [{"code": "no_model"}]}]
            if best is None:
                best = (0, [], rejected)
            continue
        pieces, rejected = [], []
        for mi, m in enumerate(models):
            label = f"c{ch['chunk']:02d}m{mi}" + ("" if att == attempts[0] else f"@{att.label}")
            piece, fails = _evaluate(v, m, label, chunk_s)
            if piece is not None:
                pieces.append(piece)
            else:
                rejected.append({"label": label, "frames": len(m.names), "failures": [f.as_dict() for f in fails]})
        accepted = len({n for p in pieces for n in p.names})  # sub-models of one chunk may share frames
        tried.append({"attempt": att.label, "models": len(models), "accepted": len(pieces), "accepted_frames": accepted,
                      "rejected": [r["failures"][0]["code"] for r in rejected]})
        if best is None or accepted > best[0]:
            best = (accepted, pieces, rejected)
        if not any(r["failures"][0]["code"] in RETRYABLE for r in rejected):
            break
    assert best is not None
    counts["retries"] += len(tried) - 1
    counts["primary_fallback"] += sum(1 for p in best[1] if "primary_requested" in p.info)
    for r in best[2]:
        counts[f"model_{r['failures'][0]['code']}"] += 1
    return best[1], {"chunk": ch["chunk"], "frames": len(names), "accepted_frames": best[0], "attempts": tried,
                     "rejected": best[2]}


def reconstruct_video(folder: Path, cfg: Config, out_dir: Path, depth_dir: Path | None = None) -> dict[str, Any]:
    """All chunks of one extract_frames video folder -> Episodes under `out_dir` (`.tmp`, then renamed)."""
    folder, out_dir = Path(folder), Path(out_dir)
    rec = json.loads((folder / "video.json").read_text())
    tmp = out_dir.with_name(f".{out_dir.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        counts: Counter[str] = Counter()
        cfg, intrinsics = video_intrinsics(cfg, rec)
        v = _Video(rec, folder, cfg, get_backend(cfg.backend, cfg.sfm), DepthMaps(depth_files(depth_dir, rec)),
                   {Path(k["file"]).name: k["pts_ns"] for k in rec["kept"]}, tmp / "_sfm", intrinsics=intrinsics)
        pieces, chunk_log = [], []
        order = list(rec["chunks"])
        if cfg.sfm.camera is None:
            # Self-calibration is weak on straight forward walking (the focal length trades off against the
            # radial term: 300 px and k = 0.6 on two straight 20 s chunks of a 500 px synthetic camera, 495 px
            # on the one with a bend). The chunk that turns most (image shift, the turn proxy) goes first and
            # its estimate is held for the others.
            turn = {c["chunk"]: sum(abs(rec["kept"][i].get("shift_px", 0.0)) for i in c["frames"]) for c in order}
            order.sort(key=lambda c: (-round(turn[c["chunk"]], 3), c["chunk"]))
        for ch in order:
            got, logged = _chunk(v, ch, counts)
            pieces += got
            chunk_log.append(logged)
            if cfg.sfm.camera is None and v.held is None and got:
                # One camera per video: the first accepted estimate is held fixed for the later chunks, so that
                # chunks joined on shared frames share a focal length (the metric scale follows it).
                best = max(got, key=lambda p: len(p.names))
                model, params = best.info["intrinsics_raw"]
                if model in CAMERA_PARAMS:
                    v.held = best.info["label"]
                    v.backend = get_backend(cfg.backend, replace(cfg.sfm, camera=params, camera_model=model))
            why = ", ".join(r["failures"][0]["code"] for r in logged["rejected"])
            log.info("%s chunk %d/%d: %d of %d frames in %d accepted model(s) after %d attempt(s)%s", rec["id"], ch["chunk"] + 1,
                     len(rec["chunks"]), logged["accepted_frames"], logged["frames"], len(got), len(logged["attempts"]),
                     f"; rejected: {why}" if why else "")
        chunk_log.sort(key=lambda c: c["chunk"])
        segments, events = stitch(pieces, cfg.stitch)
        counts.update(f"stitch_{e['result']}" + (f"_{e['reason']}" if "reason" in e else "") for e in events)
        shutil.rmtree(tmp / "_sfm", ignore_errors=True)
        counts = +counts  # drop zero counts
        episodes = []
        clip_s = (max(k["pts_ns"] for k in rec["kept"]) - min(k["pts_ns"] for k in rec["kept"])) / 1e9
        for seg in segments:
            for part in _split_at_gaps(seg, rec, cfg):
                if (part[1][-1] - part[1][0]) / 1e9 < min_span_s(cfg, clip_s):
                    counts["segment_too_short"] += 1
                    continue
                episodes.append(_write(rec, folder, seg, part, len(episodes), cfg, tmp))
        if not episodes:
            raise _failure(folder, counts, chunk_log)
        counts["episodes"] = len(episodes)
        kept = len(rec["kept"])
        info = {"video": rec["id"], "episodes": episodes, "counts": dict(sorted(counts.items())), "kept_frames": kept,
                "accepted_frames": sum(e["frames"] for e in episodes), "chunks": chunk_log, "stitch": events,
                "depth_maps": len(v.depth), "depth_skipped": v.depth.skipped}
        (tmp / "_unit.json").write_text(json.dumps(info, indent=1, sort_keys=True))
        if out_dir.exists():
            shutil.rmtree(out_dir)
        tmp.rename(out_dir)
        return info
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _failure(folder: Path, counts: Counter[str], chunk_log: list[dict[str, Any]]) -> SocnavError:
    """The typed error for a video without an accepted segment, by what rejected its models."""
    codes = Counter(r["failures"][0]["code"] for c in chunk_log for r in c["rejected"])
    summary = ", ".join(f"{k}={n}" for k, n in sorted(codes.items())) or "none"
    if codes and set(codes) <= {"no_model", "too_short"}:
        return SfmError(folder, None, f"too few frames registered in any chunk (models rejected: {summary})",
                        "the video may lack texture or pan too fast; check extract_frames' textureless/blurred counts")
    if codes.get("scale_disagreement", 0) >= max(codes.values()):
        return ScaleDisagreementError(folder, "scale", f"the scale estimates disagree (models rejected: {summary})",
                                      "check the camera-height prior (--camera-height-m) and the depth maps' units (metres)")
    tried = max(chunk_log, key=lambda c: len(c["attempts"]))["attempts"] if chunk_log else []
    if codes and set(codes) & QUALITY_CODES:
        return QualityCheckError(folder, None, f"every model failed the quality checks after {len(tried)} attempts "
                                 f"({', '.join(a['attempt'] for a in tried)}): {summary}",
                                 "see the chunks' attempts in the unit log; try --set sfm.max_num_features=4000")
    return SfmError(folder, None, f"no accepted segment (models rejected: {summary}; {dict(+counts)})",
                    "the video may lack texture, pan too fast, or the camera-height prior may be wrong")


def _with_stops(seg: Segment, rec: dict[str, Any]):
    """The segment's poses with the near-duplicates between its frames holding the pose before them."""
    t_ns = seg.t_ns
    dup = np.array([d["pts_ns"] for d in rec["dropped"] if d["reason"] == "near_duplicate" and t_ns[0] < d["pts_ns"] < t_ns[-1]],
                   dtype=np.int64)
    idx = np.searchsorted(t_ns, dup) - 1
    pt = np.concatenate([t_ns, dup])
    order = np.argsort(pt, kind="stable")
    held = np.concatenate([np.zeros(len(t_ns), bool), np.ones(len(dup), bool)])[order]
    return (pt[order], np.concatenate([seg.x_m, seg.x_m[idx]])[order], np.concatenate([seg.y_m, seg.y_m[idx]])[order],
            np.concatenate([seg.yaw_rad, seg.yaw_rad[idx]])[order], held)


def _split_at_gaps(seg: Segment, rec: dict[str, Any], cfg: Config) -> list[tuple[np.ndarray, ...]]:
    """(frame index array, pose times, x, y, yaw, held) per stretch without a hole > max_frame_gap_s."""
    pt, px, py, pyaw, held = _with_stops(seg, rec)
    cuts = np.flatnonzero(np.diff(pt) > cfg.max_frame_gap_s * 1e9) + 1
    out = []
    for sl in np.split(np.arange(len(pt)), cuts):
        frames = np.flatnonzero(np.isin(seg.t_ns, pt[sl][~held[sl]]))
        if len(frames) >= 2:
            out.append((frames, pt[sl], px[sl], py[sl], pyaw[sl], held[sl]))
    return out


def _write(rec, folder, seg: Segment, part, k: int, cfg: Config, tmp: Path) -> dict[str, Any]:
    frames, pt, px, py, pyaw, held = part
    t_ns = seg.t_ns[frames]
    spans = []
    if held.any():
        runs = np.split(np.flatnonzero(held), np.flatnonzero(np.diff(np.flatnonzero(held)) > 1) + 1)
        spans = [TagSpan("stationary", int(pt[max(0, r[0] - 1)]), int(pt[r[-1]])) for r in runs]
    ep_id = f"{rec['id']}_s{k:02d}"
    first = seg.pieces[0]
    pieces = [{k2: v for k2, v in p.items() if k2 not in ("camera", "intrinsics_raw")} for p in seg.pieces]
    unc = max(p["uncertainty_rel"] for p in pieces)
    kept_in_span = sum(1 for kf in rec["kept"] if t_ns[0] <= kf["pts_ns"] <= t_ns[-1])
    meta = EpisodeMeta(
        id=ep_id, family="video", dataset="web_video", recording_id=rec["id"], camera=first["camera"],
        scale=ScaleRecord(first["primary"], first["metres_per_unit"], round(float(np.clip(1.0 - unc / 0.3, 0.0, 1.0)), 4),
                          tuple(ScaleCheck(**c) for c in first["checks"]), unc,
                          {"camera_height_m": cfg.scale.camera_height_m, "windowed": cfg.scale.windowed,
                           "window_s": cfg.scale.window_s, "intrinsics": first["intrinsics"],
                           "pieces": [{"label": p["label"], "estimates": p["estimates"], "window_scale": p["window_scale"],
                                       "uncertainty_rel": p["uncertainty_rel"], "height_spread": p["height_spread"],
                                       "height_noise": p.get("height_noise")} for p in pieces]}),
        source={"files": [{"name": rec["source"]["name"], "sha256": rec["source"]["sha256"], "bytes": rec["source"]["bytes"]}],
                "streams": {"video": rec["source"]["name"]},
                "time_source": SEQUENCE_TIME.get(rec["source"].get("time_source", ""), "pts"),
                "time_range_ns": [int(pt[0]), int(pt[-1])], **({"license": cfg.license} if cfg.license else {})},
        filters=tuple({"name": n, "dropped": int(c)} for n, c in sorted(rec["counts"].items())
                      if n in ("textureless", "blurred", "near_duplicate")),
        tags=tuple(spans), max_gap_s=cfg.max_frame_gap_s,
        extra={"registered": len(frames), "registered_share": round(len(frames) / max(kept_in_span, 1), 4),
               "reprojection_error_px": round(max(p["reprojection_error_px"] for p in pieces), 4),
               "height_spread": round(max(p["height_spread"] for p in pieces), 4),
               "walking_speed_mps": round(float(np.median([p["walking_speed_mps"] for p in pieces])), 4),
               "pieces": pieces, "joins": seg.joins},
    )
    poses = PoseTrack(stamp_ns=pt, x_m=px, y_m=py, yaw_rad=pyaw)
    names = [seg.names[i] for i in frames]
    images = ((int(t), (folder / "frames" / n).read_bytes()) for t, n in zip(t_ns, names, strict=True))
    write_episode(tmp / ep_id, meta, poses, images)
    return {"id": ep_id, "frames": len(names), "poses": int(len(pt)), "metres_per_unit": first["metres_per_unit"],
            "pieces": len(pieces), "uncertainty_rel": unc, "height_spread": meta.extra["height_spread"],
            "walking_speed_mps": meta.extra["walking_speed_mps"]}


def _unit(args: tuple[str, Config, str, str | None]) -> dict[str, Any]:
    return reconstruct_video(Path(args[0]), args[1], Path(args[2]), Path(args[3]) if args[3] else None)


def run(cfg: Config, inputs: list[Path], out_dir: Path, *, depth_dir: Path | None = None, overwrite: bool = False,
        workers: int = 1, progress: bool = True, verify: bool = False) -> StageResult:
    """Episodes from extract_frames folders (each holding video folders with video.json); `depth_dir`
    holds metric depth maps for some frames (see `depth_files`). `out_dir` is locked for the run;
    `verify` makes the up-to-date check compare sha256 too."""
    out_dir = Path(out_dir)
    with guarded_output(out_dir, [*inputs, *([depth_dir] if depth_dir else [])]):
        return _run(cfg, [Path(p) for p in inputs], out_dir, depth_dir, overwrite, workers, progress, verify)


def _run(cfg: Config, inputs: list[Path], out_dir: Path, depth_dir: Path | None, overwrite: bool, workers: int,
         progress: bool, verify: bool) -> StageResult:
    folders = sorted({p.parent for i in inputs for p in Path(i).rglob("video.json")}, key=str)
    if not folders:
        raise SocnavError(None, None, f"no video.json under {', '.join(map(str, inputs))}", "run socnav extract-frames first")
    if depth_dir is not None and not Path(depth_dir).is_dir():
        raise ConfigError(Path(depth_dir), "--depth", "is not a folder", "pass the folder holding <frame>.npy depth maps")
    inputs_list = []
    for f in folders:
        entry = {"id": f.name, "sha256": tree_digest(f)}
        dfiles = depth_files(Path(depth_dir) if depth_dir else None, json.loads((f / "video.json").read_text()))
        if dfiles:
            entry["depth_maps"] = len(dfiles)
            entry["depth_sha256"] = inputs_digest([{"id": n, "sha256": sha256_file(p)} for n, p in dfiles.items()])
        inputs_list.append(entry)
    digest = inputs_digest(inputs_list)
    chash = config_hash(cfg)
    done = existing_output(out_dir, chash, digest, overwrite, stage=STAGE, verify=verify)
    if done is not None:
        return StageResult(STAGE, out_dir, True, done["counts"], _summary(done, True), done)
    staging = partial_dir(out_dir)
    units = staging / "_units"
    units.mkdir(parents=True, exist_ok=True)
    dd = str(depth_dir) if depth_dir else None
    todo = [(f.name, (str(f), cfg, str(units / f.name), dd)) for f in folders if not (units / f.name / "_unit.json").is_file()]
    infos = {f.name: json.loads((units / f.name / "_unit.json").read_text()) for f in folders
             if (units / f.name / "_unit.json").is_file()}
    skipped = []
    failed = []
    # SfM runs COLMAP's own threads: a Ray task asks for 2 CPUs.
    for res in run_items(_unit, todo, workers=workers, desc="videos", progress=progress, cpus=2.0):
        if res.ok:
            infos[res.item_id] = res.value
        else:
            failed.append(res)
            skipped.append({"item": res.item_id, "code": res.code, "reason": res.message.split(": ", 1)[-1]})
    if not infos:
        shutil.rmtree(staging, ignore_errors=True)
        if len(failed) == 1 and failed[0].error is not None:
            raise failed[0].error
        raise SfmError(None, None, "no video gave an Episode: " + "; ".join(f"{s['item']}: {s['reason']}" for s in skipped[:3]))
    files = []
    counts: Counter[str] = Counter()
    for vid in sorted(infos):
        counts.update(infos[vid]["counts"])
        for e in infos[vid]["episodes"]:
            dest = staging / e["id"]
            if dest.exists():
                shutil.rmtree(dest)
            (units / vid / e["id"]).rename(dest)
            files.append({"path": e["id"], "sha256": tree_digest(dest),
                          "bytes": entry_size(dest), "samples": e["frames"]})
    shutil.rmtree(units)
    # The picture to check a reconstruction at a glance: each video's segments top-down (each segment in its
    # own frame: origin at its first camera), stops circled.
    trajectory_sheet([staging / f["path"] for f in files], staging / PICTURE)
    kept = sum(i["kept_frames"] for i in infos.values())
    accepted = sum(i["accepted_frames"] for i in infos.values())
    manifest = {"stage": STAGE, "kind": "episode.v1", "config": config_dict(cfg), "config_hash": chash, "inputs": inputs_list,
                "inputs_digest": digest, "files": files,
                "counts": {"total": len(files), "by_family": {"video": len(files)}, "by_dataset": {"web_video": len(files)}},
                "skipped": skipped,
                "stats": {"videos": len(infos), "kept_frames": kept, "accepted_frames": accepted,
                          "accepted_share": round(accepted / max(kept, 1), 4),
                          "rejected": {k: v for k, v in sorted(counts.items()) if k != "episodes"},
                          "episodes": {e["id"]: {k: round(v, 4) if isinstance(v, float) else v for k, v in e.items() if k != "id"}
                                       for i in infos.values() for e in i["episodes"]},
                          "chunks": {vid: i["chunks"] for vid, i in sorted(infos.items())},
                          "stitch": {vid: i["stitch"] for vid, i in sorted(infos.items())}}}
    write_manifest(staging, manifest)
    commit_output(staging, out_dir)
    return StageResult(STAGE, out_dir, False, manifest["counts"], _summary(manifest), manifest)


def _summary(manifest: dict[str, Any], skipped: bool = False) -> str:
    st = manifest["stats"]
    eps = st["episodes"]
    scales = " ".join(f"{k.rsplit('_', 1)[-1]}:{v['metres_per_unit']:.3f}m/u" for k, v in list(eps.items())[:4])
    head = "reconstruct_sfm (up to date)" if skipped else "reconstruct_sfm"
    rej = " ".join(f"{k}={v}" for k, v in st["rejected"].items()) or "none"
    return (f"{head}: videos={st['videos']} episodes={manifest['counts']['total']} "
            f"frames_in_episodes={st['accepted_frames']}/{st['kept_frames']} [{scales}] other: {rej}")
