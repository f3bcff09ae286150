"""Stage `render_views`: planned trajectories + a scene -> egocentric frames -> sim Episodes.

    run(cfg, trajectories_dir, scene_path, out_dir, *, depth=None) -> StageResult

Inputs: a `plan_trajectories` output folder (`{map_id}/trajectories.parquet` + `_manifest.json`) and the
scene to render it in: the map it was planned on (map_server YAML, semantic legend, MovingAI `.map`:
extruded by `sim.scene.scene_from_map`) or a mesh file (`.ply .obj .glb .gltf`, with an optional sidecar
YAML `map_to_mesh` transform). Each trajectory is one unit of work (resumable, one process each with
`--workers`): walked with a speed profile (`sim.views`), given pedestrians near its path, rendered by
open3d ray casting (`sim.render`) at `frame_rate_hz`, and written as one Episode (family `sim`):
    frames/{i:06d}.jpg        RGB (JPEG)
    classes/{i:06d}.png       class ids (`sim.classes`, single-channel PNG): the auto traversability labels'
                              input (`socnav traversability`), and segmentation supervision
    depth/{i:06d}.npy         with `depth`: float32 metres along the optical axis, 0 where nothing was hit
                              (`socnav reconstruct --depth EPISODE/depth` reads this layout)
    episode.json              camera intrinsics and `mount_height_m`, tags (standard | recovery over the whole
                              Episode, `recovering` until a recovery rejoins its path, crowd, proximity and
                              crossing spans from the render), `extra.map` (the map id; the poses ARE in the
                              map frame, so samples carry their map-frame pose for SAFE-GRPO), the trajectory's
                              key, kind and parent, the people placed, frames dropped by reason.
A frame whose view is mostly nearer than `inside_min_depth_m` (the camera inside geometry) is dropped
(`inside_geometry`, counted); a trajectory leaving the scene is a skip (`outside_scene`). Same inputs,
config and seed give byte-identical Episodes.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import shutil
import time
from collections import Counter
from dataclasses import asdict, dataclass, field, replace
from functools import cache
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from annotated_types import Interval

from socnav_data.config import NonNegativeInt, PositiveFloat, Seed, Share
from socnav_data.engine import run_items
from socnav_data.episode import EPISODE_SCHEMA, Camera, EpisodeMeta, PoseTrack, ScaleRecord, TagSpan, write_episode
from socnav_data.errors import ConfigError, InsideGeometryError, OutsideSceneError, TrajectoryError
from socnav_data.io.images import encode_jpeg, encode_png_ids
from socnav_data.io.shards import iter_row_groups
from socnav_data.manifest import (
    MANIFEST_NAME,
    config_dict,
    inputs_digest,
    read_manifest,
    sha256_file,
    tree_digest,
    write_json_atomic,
    write_manifest,
)
from socnav_data.outputs import entry_size
from socnav_data.plots import views_sheet
from socnav_data.sim import classes
from socnav_data.sim.maps import OccupancyMap, load_map
from socnav_data.sim.render import CAMERA_PRESETS, CameraSpec, LightSpec, Renderer
from socnav_data.sim.scene import Scene, SceneSpec, add_people, load_scene, occupancy_from_scene
from socnav_data.sim.views import (
    SIM_START_NS,
    PeopleSpec,
    TagSpec,
    WalkTiming,
    clock,
    flag_spans,
    frame_tags,
    place_people,
    poses_at,
    timed_path,
)

from ._stage import StageResult, commit_output, config_hash, existing_output, guarded_output, partial_dir

STAGE = "render_views"
UNIT_INFO = "_unit.json"
PICTURE = "_views.png"
MESH_SUFFIXES = (".ply", ".obj", ".glb", ".gltf")
KINDS = ("standard", "recovery")
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Config:
    """render_views parameters (see the module docstring)."""

    camera: CameraSpec = field(default_factory=lambda: CAMERA_PRESETS["person"])
    light: LightSpec = field(default_factory=LightSpec)
    scene: SceneSpec = field(default_factory=SceneSpec)
    timing: WalkTiming = field(default_factory=WalkTiming)
    people: PeopleSpec = field(default_factory=PeopleSpec)
    tags: TagSpec = field(default_factory=TagSpec)
    seed: Seed = 0  # pedestrians (the scene's own seed is scene.seed)
    kinds: tuple[str, ...] = KINDS  # which trajectories to render
    max_trajectories: NonNegativeInt = 0  # standard trajectories to render (with their recoveries); 0: all
    dataset: str = "sim_scene"
    split_unit: Literal["scene", "trajectory"] = "scene"  # the recording id: the scene, or each standard trajectory
    class_maps: bool = True  # classes/{i}.png per frame (the traversability labels need them)
    depth: bool = False  # depth/{i}.npy per frame (--depth)
    jpeg_quality: Annotated[int, Interval(ge=1, le=100)] = 90
    inside_min_depth_m: PositiveFloat = 0.2
    inside_share: Share = 0.5  # frames with more than this share of pixels nearer than inside_min_depth_m are dropped
    occupancy_resolution_m: PositiveFloat = 0.1  # mesh scenes: the occupancy grid people are placed on
    movingai_resolution_m: PositiveFloat = 1.0

    def __post_init__(self) -> None:
        bad = [k for k in self.kinds if k not in KINDS]
        if bad or not self.kinds:
            raise ConfigError(None, "kinds", f"{list(self.kinds)}: each must be one of {KINDS}")
        if not isinstance(self.jpeg_quality, int) or not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(None, "jpeg_quality", f"{self.jpeg_quality!r} is not an integer in 1..100")
        if not self.dataset or not self.dataset.replace("_", "").isalnum() or self.dataset.lower() != self.dataset:
            raise ConfigError(None, "dataset", f"'{self.dataset}' must be lower-case letters, digits and _")


PRESETS: dict[str, Config] = {
    "default": Config(),
    "quadruped": Config(camera=CAMERA_PRESETS["quadruped"]),
    "small": Config(max_trajectories=4, timing=WalkTiming(frame_rate_hz=2.0)),
}


@dataclass(frozen=True)
class _Traj:
    """One planned trajectory, as the unit of work carries it."""

    key: str
    kind: str
    parent_key: str
    xy_m: np.ndarray
    yaw_rad: np.ndarray
    prefix_points: int
    info: dict[str, Any]

    @property
    def episode_id(self) -> str:
        return self.key.replace("/", "_")


@dataclass(frozen=True)
class _Unit:
    traj: _Traj
    cfg: Config
    scene_path: str
    units_dir: str
    source_files: tuple[dict[str, Any], ...]


# -- inputs -------------------------------------------------------------------------------------------
def _trajectory_files(plan_dir: Path) -> tuple[dict[str, Any], list[Path]]:
    """The plan manifest and its trajectory files; typed errors for a folder plan_trajectories did not write."""
    if not (plan_dir / MANIFEST_NAME).is_file():
        raise TrajectoryError(plan_dir, MANIFEST_NAME, "not a plan_trajectories output (no _manifest.json)",
                              "pass the --out folder of socnav plan")
    manifest = read_manifest(plan_dir)
    if manifest.get("stage") != "plan_trajectories":
        raise TrajectoryError(plan_dir, "stage", f"written by {manifest.get('stage')}, not plan_trajectories",
                              "pass the --out folder of socnav plan")
    files = [plan_dir / f["path"] for f in manifest["files"]]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise TrajectoryError(Path(missing[0]), None, "listed in the plan manifest but missing", "rerun socnav plan")
    return manifest, files


def read_trajectories(path: Path) -> list[_Traj]:
    """Every trajectory of one `trajectories.parquet` (schema trajectory.v1), in file order."""
    out = []
    for table in iter_row_groups(path):
        cols = {n: table.column(n) for n in table.column_names}
        for i in range(table.num_rows):
            x = cols["x_m"][i].values.to_numpy(zero_copy_only=False)
            y = cols["y_m"][i].values.to_numpy(zero_copy_only=False)
            yaw = cols["yaw_rad"][i].values.to_numpy(zero_copy_only=False)
            info = {k: cols[k][i].as_py() for k in ("map_id", "length_m", "geodesic_m", "side", "lateral_offset_m",
                                                     "heading_offset_rad", "convergence_m", "min_clearance_m", "seed")}
            out.append(_Traj(cols["key"][i].as_py(), cols["kind"][i].as_py(), cols["parent_key"][i].as_py(),
                             np.stack([x, y], axis=1), yaw, int(cols["prefix_points"][i].as_py()), info))
    return out


def _select(trajs: list[_Traj], cfg: Config) -> list[_Traj]:
    """The trajectories to render: kinds asked for, the first `max_trajectories` standard ones and theirs."""
    keep = [t for t in trajs if t.kind in cfg.kinds]
    if cfg.max_trajectories:
        parents = sorted({t.key if t.kind == "standard" else t.parent_key for t in trajs})[: cfg.max_trajectories]
        keep = [t for t in keep if (t.key if t.kind == "standard" else t.parent_key) in parents]
    return keep


# -- per-process scene cache (spawned workers render many trajectories of one scene) --------------------
@cache
def _scene(scene_path: str, spec_json: str, movingai_resolution_m: float, occ_res_m: float) -> tuple[Scene, OccupancyMap]:
    spec = SceneSpec(**_tuples(json.loads(spec_json)))
    path = Path(scene_path)
    scene = load_scene(path, spec, movingai_resolution_m=movingai_resolution_m)
    if path.suffix.lower() in MESH_SUFFIXES:
        occ = occupancy_from_scene(scene, occ_res_m)
    else:
        occ = load_map(path, movingai_resolution_m=movingai_resolution_m)
    return scene, occ


def _tuples(d: dict[str, Any]) -> dict[str, Any]:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}


def _scene_of(cfg: Config, scene_path: str) -> tuple[Scene, OccupancyMap]:
    return _scene(scene_path, json.dumps(asdict(cfg.scene), sort_keys=True), cfg.movingai_resolution_m,
                  cfg.occupancy_resolution_m)


# -- one trajectory -> one Episode --------------------------------------------------------------------
def render_trajectory(unit: _Unit) -> dict[str, Any]:
    """Render one trajectory into `units_dir/<episode id>` (atomically); returns its unit record."""
    t, cfg = unit.traj, unit.cfg
    scene, occ = _scene_of(cfg, unit.scene_path)
    x0, y0, x1, y1 = scene.bounds_xy_m
    out = (t.xy_m[:, 0] < x0) | (t.xy_m[:, 0] > x1) | (t.xy_m[:, 1] < y0) | (t.xy_m[:, 1] > y1)
    if out.any():
        k = int(np.argmax(out))
        raise OutsideSceneError(None, t.key, f"point {k} at ({t.xy_m[k, 0]:.2f}, {t.xy_m[k, 1]:.2f}) m lies outside the scene "
                              f"[{x0:.1f}, {x1:.1f}] x [{y0:.1f}, {y1:.1f}] m",
                              "render the trajectories with the scene they were planned on")
    length = float(np.hypot(*np.diff(t.xy_m, axis=0).T).sum())
    timing = timed_path(length, cfg.timing)
    pose_ns, pose_t = clock(timing.duration_s, cfg.timing.pose_rate_hz)
    px, py, pyaw = poses_at(t.xy_m, t.yaw_rad, timing.arc_at(pose_t))
    frame_ns, frame_t = clock(timing.duration_s, cfg.timing.frame_rate_hz)
    fx_, fy_, fyaw = poses_at(t.xy_m, t.yaw_rad, timing.arc_at(frame_t))
    rng = np.random.default_rng([cfg.seed, _key_seed(t.key)])
    people = place_people(t.xy_m, occ, cfg.people, rng)
    renderer = Renderer(add_people(scene, people) if people else scene, cfg.camera, cfg.light, threads=1)
    ground = scene.ground_class_at(np.stack([fx_, fy_], axis=1))
    dropped: Counter[str] = Counter()
    kept_ns: list[int] = []
    flags: dict[str, list[bool]] = {"crowd": [], "proximity": [], "crossing": []}
    people_seen: list[int] = []

    def frames():
        for i in range(len(frame_ns)):
            view = renderer.render(float(fx_[i]), float(fy_[i]), float(fyaw[i]))
            near = (view.depth_m > 0) & (view.depth_m < cfg.inside_min_depth_m)
            if near.mean() > cfg.inside_share:
                dropped["inside_geometry"] += 1
                continue
            tags = frame_tags(view.class_id, view.instance, int(ground[i]), cfg.tags)
            for name in flags:
                flags[name].append(bool(tags[name]))
            people_seen.append(int(tags["people"]))
            kept_ns.append(int(frame_ns[i]))
            sidecars: dict[str, tuple[str, bytes]] = {}
            if cfg.class_maps:
                sidecars["classes"] = (".png", encode_png_ids(view.class_id))
            if cfg.depth:
                buf = io.BytesIO()
                np.save(buf, view.depth_m.astype(np.float32), allow_pickle=False)
                sidecars["depth"] = (".npy", buf.getvalue())
            yield int(frame_ns[i]), encode_jpeg(view.rgb, cfg.jpeg_quality), sidecars

    fx, fy, cx, cy = cfg.camera.intrinsics()
    # The renderer counts pixel centres at integers (OpenCV); Episodes record COLMAP's convention (pixel
    # corners at integers, as pycolmap and samples.resized_intrinsics do): the same rays, shifted by half a pixel.
    cam = Camera(width=cfg.camera.width, height=cfg.camera.height, model="pinhole", fx=fx, fy=fy, cx=cx + 0.5,
                 cy=cy + 0.5, mount_height_m=cfg.camera.mount_height_m)
    parent = t.key if t.kind == "standard" else t.parent_key
    recording = t.info["map_id"] if cfg.split_unit == "scene" else parent.replace("/", "_")
    base_tags = [TagSpan(t.kind, int(pose_ns[0]), int(pose_ns[-1]))]
    if t.kind == "recovery" and t.prefix_points > 0:
        # Until the recovery rejoins its standard path (the convergence point, prefix_points into the polyline).
        arc = float(np.hypot(*np.diff(t.xy_m[: t.prefix_points + 1], axis=0).T).sum())
        t_conv = float(np.interp(arc, timing.arc_at(pose_t), pose_t))
        base_tags.append(TagSpan("recovering", int(pose_ns[0]), SIM_START_NS + int(round(t_conv * 1e9))))
    units = Path(unit.units_dir)
    dest = units / t.episode_id

    def meta(frame_tag_spans: list[TagSpan]) -> EpisodeMeta:
        return EpisodeMeta(
            id=t.episode_id, family="sim", dataset=cfg.dataset, recording_id=recording, camera=cam,
            scale=ScaleRecord(method="synthetic", metres_per_unit=1.0, confidence=1.0),
            source={"files": list(unit.source_files), "generator": "socnav render (open3d RaycastingScene)",
                    "time_source": "synthetic", "time_range_ns": [int(pose_ns[0]), int(pose_ns[-1])],
                    "trajectory": t.key},
            tags=tuple(sorted(base_tags + frame_tag_spans, key=lambda s: (s.start_ns, s.name))),
            max_gap_s=0.5,
            extra={"map": {"map_id": t.info["map_id"], "frame": "poses", "scene": scene.source.get("kind", ""),
                           "scene_flags": list(scene.flags)},
                   "trajectory": {"key": t.key, "kind": t.kind, "parent_key": t.parent_key,
                                  **{k: v for k, v in t.info.items() if k != "map_id"}},
                   "walk": {"duration_s": round(timing.duration_s, 4), "v_peak_mps": round(timing.v_peak_mps, 4)},
                   "people": [{"x_m": round(p.x_m, 3), "y_m": round(p.y_m, 3), "height_m": round(p.height_m, 3)}
                              for p in people],
                   "frames_dropped": dict(dropped)},
        )

    def finish(_: EpisodeMeta) -> EpisodeMeta:
        # Frame tags are only known once the frames are rendered (the folder is still hidden here).
        if not kept_ns:
            raise InsideGeometryError(None, t.key, f"every one of {len(frame_ns)} frames dropped ({dict(dropped)})",
                                      "the camera is inside geometry along the whole path: check the scene's "
                                      "transform and camera.mount_height_m")
        stamps = np.asarray(kept_ns, dtype=np.int64)
        return meta([s for name, f in flags.items() for s in flag_spans(name, stamps, np.asarray(f))])

    poses = PoseTrack(stamp_ns=pose_ns, x_m=px, y_m=py, yaw_rad=pyaw)
    write_episode(dest, meta([]), poses, frames(), overwrite=True, finish=finish)
    info = {"key": t.key, "episode": t.episode_id, "kind": t.kind, "frames": len(kept_ns), "poses": len(pose_ns),
            "duration_s": round(timing.duration_s, 3), "path_m": round(length, 3), "people": len(people),
            "people_seen_max": max(people_seen, default=0), "dropped": dict(dropped),
            "tags": {name: int(sum(f)) for name, f in flags.items()}}
    write_json_atomic(units / f"{t.episode_id}{UNIT_INFO}", info)
    return info


def _key_seed(key: str) -> int:
    """A stable integer of a trajectory key (Python's hash() is salted per process)."""
    return int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "big")


def _render_unit(unit: _Unit) -> dict[str, Any]:
    return render_trajectory(unit)


def _finished(units: Path, t: _Traj) -> dict[str, Any] | None:
    try:
        info = json.loads((units / f"{t.episode_id}{UNIT_INFO}").read_text())
    except (OSError, ValueError):
        return None
    return info if (units / t.episode_id / "episode.json").is_file() else None


# -- the stage ----------------------------------------------------------------------------------------
def run(cfg: Config, trajectories_dir: Path, scene_path: Path, out_dir: Path, *, depth: bool | None = None,
        overwrite: bool = False, workers: int = 1, progress: bool = True, verify: bool = False) -> StageResult:
    """Render every selected trajectory of `trajectories_dir` in the scene `scene_path` into Episodes
    under `out_dir` (+ `_manifest.json`, `_views.png`). `depth` (if given) overrides `cfg.depth`. Failing
    trajectories are skips with a reason; raises when none renders. `out_dir` is locked for the run."""
    trajectories_dir, scene_path, out_dir = Path(trajectories_dir), Path(scene_path), Path(out_dir)
    if depth is not None:
        cfg = replace(cfg, depth=depth)
    with guarded_output(out_dir, [trajectories_dir, scene_path]):
        return _run(cfg, trajectories_dir, scene_path, out_dir, overwrite, workers, progress, verify)


def _scene_inputs(cfg: Config, scene_path: Path) -> list[dict[str, str]]:
    """The files a scene is read from, with their sha256 (the input digest): a map's own files as its loader
    lists them (the YAML or legend and its image), or a mesh and its sidecar YAML."""
    if not scene_path.is_file():
        raise ConfigError(scene_path, None, "scene file missing", "give the map (.yaml/.map) or mesh the trajectories belong to")
    if scene_path.suffix.lower() not in MESH_SUFFIXES:
        m = load_map(scene_path, movingai_resolution_m=cfg.movingai_resolution_m)
        return [{"id": f"scene/{f['name']}", "sha256": f["sha256"]} for f in m.source["files"]]
    files = [scene_path] + [p for p in [scene_path.with_suffix(".yaml")] if p.is_file()]
    return [{"id": f"scene/{p.name}", "sha256": sha256_file(p)} for p in files]


def _run(cfg: Config, plan_dir: Path, scene_path: Path, out_dir: Path, overwrite: bool, workers: int,
         progress: bool, verify: bool) -> StageResult:
    t0 = time.perf_counter()
    plan_manifest, traj_files = _trajectory_files(plan_dir)
    scene_inputs = _scene_inputs(cfg, scene_path)
    if scene_path.suffix.lower() not in MESH_SUFFIXES:
        planned_on = {i["sha256"] for i in plan_manifest.get("inputs", [])}
        if any(i["sha256"] not in planned_on for i in scene_inputs):  # the map, and its image too
            raise ConfigError(scene_path, None, f"the trajectories in {plan_dir} were not planned on this map "
                              f"(planned on: {', '.join(i['id'] for i in plan_manifest.get('inputs', []))})",
                              "pass the map given to socnav plan, or a mesh of the same place")
    traj_inputs = [{"id": f"trajectories/{p.relative_to(plan_dir)}", "sha256": sha256_file(p)} for p in traj_files]
    inputs = sorted(traj_inputs + scene_inputs, key=lambda d: d["id"])
    digest = inputs_digest(inputs)
    chash = config_hash(cfg)
    done = existing_output(out_dir, chash, digest, overwrite, stage=STAGE, verify=verify)
    if done is not None:
        return StageResult(STAGE, out_dir, True, done["counts"], _summary(done, True), done)
    trajs = [t for f in traj_files for t in read_trajectories(f)]
    chosen = _select(trajs, cfg)
    if not chosen:
        raise TrajectoryError(plan_dir, "kinds", f"no trajectory of kinds {list(cfg.kinds)} among {len(trajs)}",
                              "check --set kinds=standard,recovery and max_trajectories")
    staging = partial_dir(out_dir)
    units = staging / "_units" / chash[:16]
    units.mkdir(parents=True, exist_ok=True)
    source_files = tuple({"name": i["id"], "sha256": i["sha256"]} for i in inputs)
    infos: dict[str, dict[str, Any]] = {}
    todo = []
    for t in chosen:
        fin = _finished(units, t)
        if fin is not None:
            infos[t.key] = fin
        else:
            todo.append((t.key, _Unit(t, cfg, str(scene_path.resolve()), str(units), source_files)))
    skipped = []
    for res in run_items(_render_unit, todo, workers=workers, desc="trajectories", progress=progress):
        if res.ok:
            infos[res.item_id] = res.value
        else:
            skipped.append({"item": res.item_id, "code": res.code, "reason": res.message.replace(str(units) + "/", "")})
            log.info("skipped %s: %s", res.item_id, res.message)
    if not infos:
        shutil.rmtree(staging, ignore_errors=True)
        first = skipped[0] if skipped else {"code": "", "reason": ""}
        raise TrajectoryError(plan_dir, None, f"none of {len(chosen)} trajectories rendered; first: [{first['code']}] "
                              f"{first['reason']}", "rerun with -v for each reason")
    for stale in staging.iterdir():
        if stale.name != "_units":
            shutil.rmtree(stale) if stale.is_dir() else stale.unlink()
    files = []
    for key in sorted(infos):
        ep = infos[key]["episode"]
        (units / ep).rename(staging / ep)
        files.append({"path": ep, "sha256": tree_digest(staging / ep), "bytes": entry_size(staging / ep),
                      "samples": infos[key]["frames"]})
    shutil.rmtree(staging / "_units")
    palette = np.array([c.rgb for c in classes.CLASSES], dtype=np.uint8)
    views_sheet([staging / f["path"] for f in files], staging / PICTURE, palette)
    manifest = _manifest(cfg, chash, inputs, digest, files, infos, skipped)
    write_manifest(staging, manifest)
    commit_output(staging, out_dir)
    summary = _summary(manifest, seconds=time.perf_counter() - t0)
    log.info(summary)
    return StageResult(STAGE, out_dir, False, manifest["counts"], summary, manifest, len(chosen) - len(todo))


def _manifest(cfg, chash, inputs, digest, files, infos, skipped) -> dict[str, Any]:
    kinds = Counter(i["kind"] for i in infos.values())
    dropped: Counter[str] = Counter()
    tags: Counter[str] = Counter()
    for i in infos.values():
        dropped.update(i["dropped"])
        tags.update({k: v for k, v in i["tags"].items()})
    frames = sum(i["frames"] for i in infos.values())
    return {
        "stage": STAGE, "kind": EPISODE_SCHEMA, "config": config_dict(cfg), "config_hash": chash, "inputs": inputs,
        "inputs_digest": digest, "files": files,
        "counts": {"total": len(files), "by_family": {"sim": len(files)}, "by_dataset": {cfg.dataset: len(files)},
                   "by_tag": dict(sorted(kinds.items()))},
        "skipped": sorted(skipped, key=lambda s: s["item"]),
        "stats": {"frames": frames, "poses": sum(i["poses"] for i in infos.values()),
                  "duration_s": round(sum(i["duration_s"] for i in infos.values()), 3),
                  "path_m": round(sum(i["path_m"] for i in infos.values()), 3),
                  "people": sum(i["people"] for i in infos.values()), "frames_dropped": dict(sorted(dropped.items())),
                  "frames_tagged": dict(sorted(tags.items())), "depth": cfg.depth,
                  "camera": asdict(cfg.camera)},
    }


def _summary(manifest: dict[str, Any], skipped: bool = False, seconds: float = 0.0) -> str:
    """One line; the wall time is the run's, never the manifest's (same inputs, same manifest bytes)."""
    st, c = manifest["stats"], manifest["counts"]
    head = "render_views (up to date)" if skipped else "render_views"
    kinds = " ".join(f"{k}={v}" for k, v in c.get("by_tag", {}).items())
    drop = " ".join(f"{k}={v}" for k, v in st["frames_dropped"].items()) or "none"
    fps = st["frames"] / seconds if seconds else 0.0
    return (f"{head}: episodes={c['total']} ({kinds}) frames={st['frames']} path={st['path_m']:.0f}m people={st['people']} "
            f"tagged frames: {' '.join(f'{k}={v}' for k, v in st['frames_tagged'].items())} dropped: {drop} "
            f"skipped={len(manifest['skipped'])}" + ("" if skipped else f" in {seconds:.1f}s ({fps:.1f} frames/s; "
                                                      f"picture: {PICTURE})"))


def with_camera(cfg: Config, preset: str) -> Config:
    """`cfg` with the named camera preset (person, quadruped)."""
    if preset not in CAMERA_PRESETS:
        raise ConfigError(None, "camera", f"unknown camera preset '{preset}'; known: {', '.join(CAMERA_PRESETS)}")
    return replace(cfg, camera=CAMERA_PRESETS[preset])
