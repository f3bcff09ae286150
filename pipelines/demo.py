"""The demo job: built-in inputs -> Episodes -> build_samples -> validate, end to end.

    run(cfg, out_dir) -> StageResult

Writes `out_dir/episodes/` (synthetic Episodes drawn with OpenCV: a walk with a stop and a turn),
`out_dir/logs/` (small SCAND-like ROS1 bags written with rosbags at demo time: 50 Hz odometry, 10 Hz JPEG
frames), `out_dir/real_episodes/` (those bags through `convert_logs`), `out_dir/video/` (a synthetic street
video through extract_frames and reconstruct_sfm: metric Episodes), `out_dir/sim/` (a synthetic semantic
city, through `plan_trajectories`: standard and recovery trajectories, validated, `plan.png`; then
`render_views`: rendered sim Episodes, `sim/episodes/_views.png`; and `label_traversability`: auto
traversability polygons as `cog_traversability` shards, validated), `out_dir/cog/` (human traversability
polygons: `select_frames` exports an annotation task of the rendered frames, `cog/task/`; LabelMe files are
drawn into `cog/labelme/` at demo time from the class maps, standing in for an annotator; `import_polygons`
turns them into `cog_traversability` shards, `cog/traversability/`, validated), `out_dir/samples/` (shards + manifest
from every family, `stats.json`, the `README.md` card), validated, `out_dir/preview.png`, `out_dir/report.html`;
then a short training run and its evaluation; last, every dataset of the tree validated by its kind.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from socnav_data.cog.annotations import labelme_with_polygons
from socnav_data.cog.selection import SelectSpec, read_frames_index
from socnav_data.episode import find_episodes, read_episode
from socnav_data.errors import UnsafeOutputError, ValidationFailed
from socnav_data.io.images import decode_png_ids
from socnav_data.logs.presets import presets
from socnav_data.logs.synthetic_logs import BagSpec, write_bag
from socnav_data.manifest import write_json_atomic
from socnav_data.outputs import OutputLock
from socnav_data.plots import contact_sheet, pick_rows
from socnav_data.sim.synthetic import SemanticCitySpec, write_semantic_city
from socnav_data.sim.traversability import PolygonSpec, auto_label
from socnav_data.sim.views import WalkTiming
from socnav_data.splits import SplitSpec
from socnav_data.synthetic import WalkSpec, make_episode
from socnav_data.validate import validate
from socnav_data.validate_tree import validate_tree
from socnav_data.video.synthetic import StreetSpec, write_street_video

from . import (
    build_samples,
    convert_logs,
    evaluate,
    export,
    extract_frames,
    import_polygons,
    label_traversability,
    plan_trajectories,
    reconstruct_sfm,
    render_views,
    select_frames,
)
from . import report as report_stage
from . import train as train_stage
from ._stage import StageResult

STAGE = "demo"
STAMP = "_demo.json"  # the spec a folder of demo inputs was generated from: only such folders are replaced


DEMO_STREET = StreetSpec(duration_s=16.0, stop_at_s=6.0, stop_for_s=2.0, turn_at_s=10.0)
# Seconds, not minutes: small observations and few steps (the mechanics, not a useful policy).
DEMO_TRAIN = replace(train_stage.PRESETS["tiny"], steps=40, batch_size=16, image_height=48, image_width=64,
                     checkpoint_every=40, optim=replace(train_stage.PRESETS["tiny"].optim, warmup_steps=5))
# D_sim views: 6 of the city's standard trajectories and their recoveries, walked at 1.2 m/s and rendered
# at 2 fps (samples are cut at 1 Hz); one recording per standard trajectory, so every split gets some.
DEMO_RENDER = replace(render_views.PRESETS["default"], max_trajectories=6, split_unit="trajectory",
                      timing=WalkTiming(frame_rate_hz=2.0, pose_rate_hz=10.0))
DEMO_LABELS = replace(label_traversability.PRESETS["small"], frame_stride=2)
# Human traversability polygons: 4 frames per recording of the rendered views, 3 s apart, as a LabelMe task.
DEMO_SELECT = replace(select_frames.PRESETS["default"], select=SelectSpec(frame_stride=2, max_per_recording=4, min_gap_s=3.0))


@dataclass(frozen=True)
class Config:
    """Size of the demo dataset."""

    recordings: int = 4
    episodes_per_recording: int = 2
    seed: int = 0
    walk: WalkSpec = field(default_factory=WalkSpec)
    bags: int = 2  # SCAND-like bags converted by convert_logs (0: none)
    bag: BagSpec = field(default_factory=lambda: BagSpec(kind="ros1", layout="scand_spot", reverse_at_s=20.0,
                                                          walk=WalkSpec(duration_s=36.0, pose_rate_hz=50.0, frame_rate_hz=10.0,
                                                                        stop_at_s=6.0, turn_at_s=12.0)))
    logs_preset: str = "scand_spot"
    # D_sim: a synthetic semantic city (buildings, sidewalks, roads, crosswalks) planned with plan_trajectories,
    # rendered with render_views (None: planned only) and auto-labelled with label_traversability.
    city: SemanticCitySpec = field(default_factory=SemanticCitySpec)
    plan: plan_trajectories.Config = field(default_factory=lambda: plan_trajectories.PRESETS["small"])
    render: render_views.Config | None = field(default_factory=lambda: DEMO_RENDER)
    labels: label_traversability.Config = field(default_factory=lambda: DEMO_LABELS)
    # D_cog's human polygons: an annotation task of rendered frames (None: left out), LabelMe files drawn
    # into it at demo time, imported as cog_traversability shards.
    select: select_frames.Config | None = field(default_factory=lambda: DEMO_SELECT)
    human_labels: import_polygons.Config = field(default_factory=lambda: import_polygons.PRESETS["default"])
    # D_video: a synthetic street video through extract_frames and reconstruct_sfm (None: left out).
    street: StreetSpec | None = field(default_factory=lambda: DEMO_STREET)
    # Small files so that even the demo has several shards and row groups; even splits of recordings.
    samples: build_samples.Config = field(
        default_factory=lambda: replace(build_samples.PRESETS["small"], splits=SplitSpec(0.5, 0.25, 0.25, seed=1))
    )
    # A short training run of the tiny policy on the shards, then its evaluation (None: left out).
    train: train_stage.Config | None = field(default_factory=lambda: DEMO_TRAIN)


PRESETS = {
    "default": Config(),
    "no_video": Config(street=None),
    "tiny": Config(
        recordings=2, episodes_per_recording=1, bags=1,
        walk=WalkSpec(duration_s=20.0, stop_at_s=6.0, turn_at_s=11.0),
        samples=replace(build_samples.PRESETS["small"], splits=SplitSpec(0.5, 0.5, 0.0, seed=2)),  # one train, one val
        street=None, render=None,
    ),
}


def _episodes(cfg: Config, folder: Path, overwrite: bool) -> list[Path]:
    """The demo's Episode folders, regenerated when the demo config changed (or on `overwrite`)."""
    spec = {"recordings": cfg.recordings, "episodes_per_recording": cfg.episodes_per_recording,
            "seed": cfg.seed, "walk": asdict(cfg.walk)}
    if overwrite or not _current(folder, spec):
        _reset(folder)
    paths = []
    for r in range(cfg.recordings):
        for e in range(cfg.episodes_per_recording):
            ep_id = f"demo_r{r:02d}_e{e:02d}"
            if not (folder / ep_id / "episode.json").is_file():
                make_episode(folder, ep_id, seed=cfg.seed * 1000 + r * 100 + e, spec=cfg.walk,
                             recording_id=f"demo_rec_{r:02d}", overwrite=True)
            paths.append(folder / ep_id)
    write_json_atomic(folder / STAMP, spec)
    return paths


def _current(folder: Path, spec: dict[str, Any]) -> bool:
    """Whether `folder` holds the demo's inputs for `spec` (its stamp says so)."""
    try:
        return json.loads((folder / STAMP).read_text()) == spec
    except (OSError, ValueError):
        return False


def _reset(folder: Path) -> None:
    """Empty a folder of demo inputs for regeneration; one the demo did not write (no stamp) is refused."""
    if folder.exists() and any(folder.iterdir()):
        if not (folder / STAMP).is_file():
            raise UnsafeOutputError(folder, None, "exists and the demo did not write it (no _demo.json): not replacing it",
                                    "pick another --out for the demo")
        shutil.rmtree(folder)
    folder.mkdir(parents=True, exist_ok=True)


def _bags(cfg: Config, folder: Path) -> list[Path]:
    """The demo's bags, written with rosbags (rewritten when the spec changed: same spec, same bytes)."""
    spec = {"bags": cfg.bags, "bag": asdict(cfg.bag), "seed": cfg.seed}
    if not _current(folder, spec):
        _reset(folder)
    paths = []
    for b in range(cfg.bags):
        path = folder / f"scand_like_{b:02d}.bag"
        if not path.is_file():
            tmp = folder / f".{path.name}.tmp.bag"
            tmp.unlink(missing_ok=True)
            write_bag(tmp, replace(cfg.bag, seed=cfg.seed * 1000 + 500 + b))
            tmp.rename(path)
        paths.append(path)
    write_json_atomic(folder / STAMP, spec)
    return paths


def _video(street: StreetSpec, folder: Path, overwrite: bool, workers: int, progress: bool) -> StageResult:
    """The synthetic street video (rewritten when its spec changed), its frames and its metric Episodes."""
    spec_rec = json.loads(json.dumps(asdict(street)))  # as it reads back (tuples become lists)
    if not _current(folder, spec_rec):
        _reset(folder)
    video = folder / "street.mp4"
    if not video.is_file():
        tmp = folder / ".street.tmp.mp4"
        write_street_video(tmp, street)
        tmp.rename(video)
    write_json_atomic(folder / STAMP, spec_rec)
    extract_frames.run(extract_frames.PRESETS["default"], [video], folder / "frames", overwrite=overwrite, workers=workers,
                       progress=progress)
    cfg = reconstruct_sfm.PRESETS["default"]
    cfg = replace(cfg, sfm=replace(cfg.sfm, camera=(street.focal_px, street.focal_px, street.width / 2, street.height / 2)),
                  scale=replace(cfg.scale, camera_height_m=street.camera_height_m))
    return reconstruct_sfm.run(cfg, [folder / "frames"], folder / "episodes", overwrite=overwrite, progress=progress)


def _demo_annotations(task: Path, episodes: Path, folder: Path) -> Path:
    """LabelMe files for a task's frames in `folder` (rewritten each run, same bytes for the same task),
    drawn from the renderer's class maps by the auto-label protocol, standing in for an annotator."""
    _reset(folder)
    dirs = {read_episode(d).meta.id: d for d in find_episodes([episodes])}
    for fid, f in sorted(read_frames_index(task).items()):
        ids = decode_png_ids((dirs[f["episode_id"]] / "classes" / f"{f['index']:06d}.png").read_bytes())
        label = auto_label(ids, PolygonSpec())
        if label.reason:
            continue  # nothing walkable in view: left unannotated (a no_polygons skip)
        empty = json.loads((task / "labelme" / f"{fid}.json").read_text())
        write_json_atomic(folder / f"{fid}.json", labelme_with_polygons(empty, [(p.label, p.xy_px) for p in label.polygons]))
    write_json_atomic(folder / STAMP, {"task": str(task.name)})  # "_" files are not read as annotations
    return folder


def _human_labels(cfg: Config, out_dir: Path, overwrite: bool, workers: int, progress: bool) -> tuple[StageResult, StageResult]:
    """select_frames -> LabelMe files drawn at demo time -> import_polygons -> validated shards, under out_dir/cog."""
    assert cfg.select is not None
    cog = out_dir / "cog"
    task = select_frames.run(cfg.select, [out_dir / "sim" / "episodes"], cog / "task", overwrite=overwrite, workers=workers,
                             progress=progress)
    drawn = _demo_annotations(cog / "task", out_dir / "sim" / "episodes", cog / "labelme")
    human = import_polygons.run(cfg.human_labels, [drawn], cog / "task", cog / "traversability", overwrite=overwrite,
                                progress=progress)
    report = validate(cog / "traversability", workers=workers, progress=False)
    if not report.ok:
        raise ValidationFailed(cog / "traversability", report.problems)
    return task, human


def run(cfg: Config, out_dir: Path, *, overwrite: bool = False, workers: int = 1, progress: bool = True) -> StageResult:
    """Build, shard and validate the demo dataset under `out_dir` (locked for the run); raises
    `ValidationFailed` on problems."""
    out_dir = Path(out_dir)
    with OutputLock(out_dir):
        return _run(cfg, out_dir, overwrite, workers, progress)


def _run(cfg: Config, out_dir: Path, overwrite: bool, workers: int, progress: bool) -> StageResult:
    t0 = time.perf_counter()
    episodes = _episodes(cfg, out_dir / "episodes", overwrite)
    converted = None
    if cfg.bags:
        bags = _bags(cfg, out_dir / "logs")
        converted = convert_logs.run(presets()[cfg.logs_preset], bags, out_dir / "real_episodes", preset=cfg.logs_preset,
                                     overwrite=overwrite, workers=workers, progress=progress)
        episodes.append(out_dir / "real_episodes")
    video_eps = None
    if cfg.street is not None:
        video_eps = _video(cfg.street, out_dir / "video", overwrite, workers, progress)
        episodes.append(out_dir / "video" / "episodes")
    city_yaml, city_net = write_semantic_city(out_dir / "sim" / "maps", "city", cfg.city)
    planned = plan_trajectories.run(cfg.plan, city_yaml, city_net, out_dir / "sim" / "trajectories", overwrite=overwrite,
                                    workers=workers, progress=progress)
    plan_report = validate(out_dir / "sim" / "trajectories", progress=False)
    if not plan_report.ok:
        raise ValidationFailed(out_dir / "sim" / "trajectories", plan_report.problems)
    views = labels = human = None
    if cfg.render is not None:
        views = render_views.run(cfg.render, out_dir / "sim" / "trajectories", city_yaml, out_dir / "sim" / "episodes",
                                 overwrite=overwrite, workers=workers, progress=progress)
        episodes.append(out_dir / "sim" / "episodes")
    built = build_samples.run(cfg.samples, episodes, out_dir / "samples", overwrite=overwrite,
                              workers=workers, progress=progress)
    report = validate(out_dir / "samples", workers=workers, progress=progress)
    if not report.ok:
        raise ValidationFailed(out_dir / "samples", report.problems)
    preview = contact_sheet(pick_rows(out_dir / "samples", 6, seed=cfg.seed), out_dir / "preview.png")
    # The page to look at before training (stats.json and README.md came with the samples).
    page = report_stage.run(out_dir / "samples", out_dir / "report.html", seed=cfg.seed,
                            episodes=[out_dir / "video" / "episodes"] if video_eps else (), progress=False)
    # Other people's trainers on our data: the samples as LeRobot v3.0, the Episodes of every family as ViNT.
    exported = [export.run("lerobot", out_dir / "samples", out_dir / "exports" / "lerobot", overwrite=overwrite,
                           progress=False),
                export.run("vint", out_dir / "episodes", out_dir / "exports" / "vint", overwrite=overwrite, progress=False)]
    if cfg.render is not None:
        labels = label_traversability.run(cfg.labels, [out_dir / "sim" / "episodes"], out_dir / "sim" / "traversability",
                                          overwrite=overwrite, workers=workers, progress=progress)
        label_report = validate(out_dir / "sim" / "traversability", workers=workers, progress=False)
        if not label_report.ok:
            raise ValidationFailed(out_dir / "sim" / "traversability", label_report.problems)
        if cfg.select is not None:
            human = _human_labels(cfg, out_dir, overwrite, workers, progress)
    learnt = ""
    if cfg.train is not None:
        trained = train_stage.run(cfg.train, [out_dir / "samples"], out_dir / "run", overwrite=overwrite, check_images="skip",
                                  progress=progress)
        split = "test" if built.counts["by_split"].get("test") else "val"
        scored = evaluate.run(out_dir / "run", [out_dir / "samples"], out_dir / "eval", split=split, overwrite=overwrite,
                              progress=progress)
        m = scored.manifest["stats"]["metrics"]
        learnt = (f"; train: steps={trained.counts['steps']} -> eval on {split}: MAOE all={m['maoe_all']:.1f} deg "
                  f"(constant velocity {m['cv_all']:.1f}, straight to goal {m['sg_all']:.1f}; {out_dir / 'eval' / 'table.md'})")
    tree = validate_tree(out_dir, workers=workers, progress=False)  # every dataset of the demo, by its kind
    if bad := [(folder, rep) for folder, _, rep in tree if not rep.ok]:
        raise ValidationFailed(bad[0][0], [p for _, rep in bad for p in rep.problems])
    secs = time.perf_counter() - t0
    c = built.counts
    tags = " ".join(f"{k}={v}" for k, v in c.get("by_tag", {}).items())
    logs = (f" bags={cfg.bags}->episodes={converted.counts['total']}" if converted else "")
    logs += f" video->episodes={video_eps.counts['total']}" if video_eps else ""
    summary = (
        f"demo: episodes={built.manifest['stats']['episodes']}{logs} samples={c['total']} "
        + " ".join(f"{k}={v}" for k, v in c["by_split"].items())
        + f" files={report.files} valid=yes [{tags}]; sim: standard={planned.counts['by_tag']['standard']} "
        f"recovery={planned.counts['by_tag']['recovery']} valid=yes{_sim_line(views, labels, human)}{learnt}; exports: "
        + " ".join(f"{e.manifest['config']['format']} frames={e.counts['total']}" for e in exported)
        + f"; tree: datasets={len(tree)} valid=yes; in {secs:.1f}s -> {out_dir / 'samples'} (stats.json, README.md; "
        f"report: {page.out_dir / 'report.html'}; pictures: {preview}, {out_dir / 'sim' / 'trajectories' / 'city' / 'plan.png'})"
    )
    # Navigation CoT needs a VLM endpoint (none is built in): the command to run against one.
    summary += (f"; navigation CoT (needs an OpenAI-compatible VLM endpoint): socnav cot {out_dir / 'samples'} "
                f"--endpoint http://127.0.0.1:8000/v1 --model Qwen/Qwen2.5-VL-72B-Instruct --out {out_dir / 'cog' / 'cot'}")
    return StageResult(STAGE, out_dir, built.skipped, c, summary, built.manifest)


def _sim_line(views: StageResult | None, labels: StageResult | None,
              human: tuple[StageResult, StageResult] | None = None) -> str:
    """The rendered part of the demo's summary: Episodes and frames, auto and human traversability labels."""
    if views is None:
        return ""
    line = f" rendered: episodes={views.counts['total']} frames={views.manifest['stats']['frames']}"
    if labels is not None:
        st = labels.manifest["stats"]
        line += f" traversability images={labels.counts['total']} (mask IoU mean={st['mask_iou_mean']}) valid=yes"
    if human is not None:
        task, imported = human
        line += (f" annotation task={task.counts['total']} frames -> human polygons images={imported.counts['total']} "
                 f"polygons={imported.manifest['stats']['polygons']} valid=yes")
    return line
