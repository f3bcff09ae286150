"""`socnav <stage> ...`: the command line of the pipeline.

Logging and progress bars are configured here only; library code stays silent. A `SocnavError`
becomes a one-line message on stderr and its `exit_code`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from collections import Counter
from pathlib import Path
from typing import Any

from socnav_data import __version__
from socnav_data.config import apply_overrides as overrides
from socnav_data.engine import ENGINES, TRANSIENT_CODES, use_engine
from socnav_data.errors import ConfigError, SocnavError, ValidationFailed
from socnav_data.logs.presets import PRESET_NAMES

log = logging.getLogger("socnav")
MAX_SKIPS_SHOWN = 50  # skip lines a stage prints (an import of 600k entries may skip tens of thousands)


def apply_overrides(cfg: Any, pairs: list[str]) -> Any:
    """The config with every `--set KEY=VALUE` applied, checked once as a whole (`socnav_data.config`)."""
    return overrides(cfg, pairs)[0]


def _preset(presets: dict[str, Any], name: str) -> Any:
    if name not in presets:
        raise ConfigError(None, "--preset", f"unknown preset '{name}'; known: {', '.join(presets)}")
    return presets[name]


def cmd_demo(args: argparse.Namespace) -> int:
    from pipelines import demo

    cfg = apply_overrides(_preset(demo.PRESETS, args.preset), args.set)
    res = demo.run(cfg, Path(args.out), overwrite=args.overwrite, workers=args.workers, progress=not args.quiet)
    print(res.summary)
    return 0


def cmd_build_samples(args: argparse.Namespace) -> int:
    from pipelines import build_samples

    cfg = apply_overrides(_preset(build_samples.PRESETS, args.preset), args.set)
    if _show_config(args, cfg):
        return 0
    res = build_samples.run(cfg, [Path(p) for p in args.episodes], Path(args.out), overwrite=args.overwrite,
                            workers=args.workers, progress=not args.quiet, verify=args.verify)
    return _finish(res)


def cmd_convert_logs(args: argparse.Namespace) -> int:
    from pipelines import convert_logs
    from socnav_data.logs.presets import presets

    cfg, keys = overrides(_preset(presets(), args.preset), args.set)
    for role in ("pose", "image"):  # topics the user names are strict (the preset's own lists are not)
        if f"{role}_topics" in keys and f"discover_{role}_topics" not in keys:
            cfg = dataclasses.replace(cfg, **{f"discover_{role}_topics": False})
    if _show_config(args, cfg):
        return 0
    res = convert_logs.run(cfg, [Path(p) for p in args.inputs], Path(args.out), preset=args.preset,
                           overwrite=args.overwrite, workers=args.workers, progress=not args.quiet, verify=args.verify)
    return _finish(res)


def _show_config(args: argparse.Namespace, cfg: Any) -> bool:
    """With --show-config: print the resolved config (the stage then stops)."""
    if args.show_config:
        print(json.dumps(dataclasses.asdict(cfg), indent=1))
    return bool(args.show_config)


def _finish(res: Any) -> int:
    """A finished stage: its skips (with hints) on stderr, its one-line summary on stdout; exit 0."""
    _report_skips(res)
    print(res.summary)
    return 0


def _report_skips(res: Any) -> None:
    """Print a finished stage's skips (one line each) and a retry hint for transient ones."""
    skipped = res.manifest.get("skipped", [])
    shown = skipped[:MAX_SKIPS_SHOWN] if not res.skipped else []
    for s in shown:
        print(f"skipped {s['item']} [{s['code']}]: {s['reason']}", file=sys.stderr)
    if not res.skipped and len(skipped) > len(shown):
        codes = Counter(s["code"] for s in skipped[len(shown):])
        print(f"... and {len(skipped) - len(shown)} more skipped ({', '.join(f'{k}={v}' for k, v in codes.most_common())}): "
              f"every one is listed in {Path(res.out_dir) / '_manifest.json'} (skipped)", file=sys.stderr)
    transient = [s["item"] for s in skipped if s["code"] in TRANSIENT_CODES]
    if transient:
        print(f"note: {len(transient)} item(s) failed for reasons that may pass on a retry "
              f"({', '.join(transient[:5])}...): rerun with --overwrite", file=sys.stderr)
    bugs = [s["item"] for s in skipped if s["code"] == "unexpected_error"]
    if bugs:
        print(f"note: {len(bugs)} item(s) hit an internal error ({', '.join(bugs[:5])}): this is a bug in socnav, not "
              "in your data; the traceback is in the log above, please report it with the input", file=sys.stderr)


def cmd_plan(args: argparse.Namespace) -> int:
    from pipelines import plan_trajectories

    cfg = apply_overrides(_preset(plan_trajectories.PRESETS, args.preset), args.set)
    if _show_config(args, cfg):
        return 0
    res = plan_trajectories.run(cfg, Path(args.map), Path(args.road_network) if args.road_network else None, Path(args.out),
                                overwrite=args.overwrite, verify=args.verify, workers=args.workers, progress=not args.quiet)
    print(res.summary)
    return 0


def cmd_grid_check(args: argparse.Namespace) -> int:
    from socnav_data.sim.maps import read_movingai
    from socnav_data.sim.scenarios import read_scenarios, run_check

    free = read_movingai(Path(args.map))
    scenarios = read_scenarios(Path(args.scen))[:: args.every]
    if args.limit:
        scenarios = scenarios[: args.limit]
    outcomes, qps = run_check(free, scenarios, progress=not args.quiet)
    bad = [o for o in outcomes if o.mismatch]
    for o in bad[: args.max_problems]:
        sc = o.scenario
        print(f"{Path(args.scen).name}:{sc.line}: start (x={sc.start_rc[1]}, y={sc.start_rc[0]}) goal (x={sc.goal_rc[1]}, "
              f"y={sc.goal_rc[0]}): {o.mismatch}")
    print(f"scenarios={len(outcomes)} mismatches={len(bad)} queries_per_s={qps:.1f}")
    return ValidationFailed.exit_code if bad else 0


def cmd_extract_frames(args: argparse.Namespace) -> int:
    from pipelines import extract_frames

    cfg = apply_overrides(_preset(extract_frames.PRESETS, args.preset), args.set)
    if args.fps is not None:
        cfg = dataclasses.replace(cfg, fps=args.fps)
    if args.sequence_fps is not None:
        cfg = dataclasses.replace(cfg, sequence_fps=args.sequence_fps)
    if _show_config(args, cfg):
        return 0
    res = extract_frames.run(cfg, [Path(p) for p in args.videos], Path(args.out), overwrite=args.overwrite,
                             workers=args.workers, progress=not args.quiet, verify=args.verify)
    return _finish(res)


def cmd_reconstruct(args: argparse.Namespace) -> int:
    from pipelines import reconstruct_sfm

    cfg = apply_overrides(_preset(reconstruct_sfm.PRESETS, args.preset), args.set)
    if args.camera_height_m is not None:
        cfg = dataclasses.replace(cfg, scale=dataclasses.replace(cfg.scale, camera_height_m=args.camera_height_m))
    if args.intrinsics:
        try:
            fx, fy, cx, cy = (float(v) for v in args.intrinsics.split(","))
        except ValueError as exc:
            raise ConfigError(None, "--intrinsics", f"'{args.intrinsics}' is not fx,fy,cx,cy") from exc
        cfg = dataclasses.replace(cfg, sfm=dataclasses.replace(cfg.sfm, camera=(fx, fy, cx, cy)))
    if args.intrinsics_at:
        cfg = dataclasses.replace(cfg, intrinsics_at=args.intrinsics_at)
    if args.fov_deg is not None:
        cfg = dataclasses.replace(cfg, fov_deg=args.fov_deg)
    if args.mover:
        cfg = reconstruct_sfm.with_mover(cfg, args.mover)
    if _show_config(args, cfg):
        return 0
    if args.scale_from:
        cfg = dataclasses.replace(cfg, primary=args.scale_from)
    if cfg.primary == "metric_depth" and not args.depth:
        raise ConfigError(None, "--scale-from", "metric_depth needs depth maps", "pass --depth DIR (<frame stem>.npy per frame)")
    res = reconstruct_sfm.run(cfg, [Path(p) for p in args.frames], Path(args.out), overwrite=args.overwrite,
                              depth_dir=Path(args.depth) if args.depth else None, workers=args.workers, progress=not args.quiet,
                              verify=args.verify)
    return _finish(res)


def cmd_render(args: argparse.Namespace) -> int:
    from pipelines import render_views

    cfg = _preset(render_views.PRESETS, args.preset)
    if args.camera:
        cfg = render_views.with_camera(cfg, args.camera)
    cfg = apply_overrides(cfg, args.set)
    if _show_config(args, cfg):
        return 0
    res = render_views.run(cfg, Path(args.trajectories), Path(args.scene), Path(args.out), depth=args.depth,
                           overwrite=args.overwrite, workers=args.workers, progress=not args.quiet, verify=args.verify)
    return _finish(res)


def cmd_traversability(args: argparse.Namespace) -> int:
    from pipelines import label_traversability

    cfg = apply_overrides(_preset(label_traversability.PRESETS, args.preset), args.set)
    if _show_config(args, cfg):
        return 0
    res = label_traversability.run(cfg, [Path(p) for p in args.episodes], Path(args.out), overwrite=args.overwrite,
                                   workers=args.workers, progress=not args.quiet, verify=args.verify)
    return _finish(res)


def cmd_select_frames(args: argparse.Namespace) -> int:
    from pipelines import select_frames

    cfg = apply_overrides(_preset(select_frames.PRESETS, args.preset), args.set)
    if _show_config(args, cfg):
        return 0
    res = select_frames.run(cfg, [Path(p) for p in args.inputs], Path(args.out), overwrite=args.overwrite,
                            workers=args.workers, progress=not args.quiet, verify=args.verify)
    return _finish(res)


def cmd_import_polygons(args: argparse.Namespace) -> int:
    from pipelines import import_polygons

    named = ["drop_bad_polygons=true"] if args.drop_bad_polygons else []
    cfg = apply_overrides(_preset(import_polygons.PRESETS, args.preset), named + args.set)
    if _show_config(args, cfg):
        return 0
    res = import_polygons.run(cfg, [Path(p) for p in args.annotations], Path(args.frames), Path(args.out),
                              overwrite=args.overwrite, progress=not args.quiet, verify=args.verify)
    return _finish(res)


def cmd_import_vqa(args: argparse.Namespace) -> int:
    from pipelines import import_vqa

    named = [f"{k}={v}" for k, v in (("dataset", args.dataset), ("license", args.license),
                                      ("source_dataset", args.source), ("format", args.format)) if v is not None]
    cfg = apply_overrides(_preset(import_vqa.PRESETS, args.preset), named + args.set)
    if _show_config(args, cfg):
        return 0
    res = import_vqa.run(cfg, Path(args.file), Path(args.images), Path(args.out), overwrite=args.overwrite,
                         workers=args.workers, progress=not args.quiet, verify=args.verify)
    return _finish(res)


def cmd_cot(args: argparse.Namespace) -> int:
    from pipelines import cot
    from socnav_data.io.openai_client import ClientOptions

    pairs = [*args.set, f"model={args.model}"] + ([f"limit={args.limit}"] if args.limit is not None else [])
    cfg = apply_overrides(_preset(cot.PRESETS, args.preset), pairs)
    if _show_config(args, cfg):
        return 0
    opts = ClientOptions(concurrency=args.concurrency, timeout_s=args.timeout, retries=args.retries,
                         api_key_env=args.api_key_env)
    res = cot.run(cfg, Path(args.samples), Path(args.out), endpoint=args.endpoint,
                  cache_dir=Path(args.cache) if args.cache else None, client=opts, overwrite=args.overwrite,
                  progress=not args.quiet, verify=args.verify)
    return _finish(res)


def cmd_train(args: argparse.Namespace) -> int:
    from pipelines import train

    cfg = apply_overrides(_preset(train.PRESETS, args.preset), args.set)
    if args.steps is not None:
        cfg = apply_overrides(cfg, [f"steps={args.steps}"])
    if _show_config(args, cfg):
        return 0
    res = train.run(cfg, [Path(p) for p in args.data], Path(args.out), device=args.device,
                    init=Path(args.init) if args.init else None, overwrite=args.overwrite, check_images=args.check_images,
                    stop_after=args.stop_after, progress=not args.quiet, maps=[Path(p) for p in args.maps])
    print(res.summary)
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from pipelines import evaluate

    res = evaluate.run(Path(args.run), [Path(p) for p in args.data], Path(args.out), split=args.split, device=args.device,
                       overwrite=args.overwrite, progress=not args.quiet, maps=[Path(p) for p in args.maps])
    print(res.summary)
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from socnav_data.manifest import MANIFEST_NAME, read_manifest
    from socnav_data.validate import validate
    from socnav_data.validate_tree import SHARD_KINDS, find_datasets, validate_tree

    path = Path(args.path)
    if path.is_dir():
        if (path / MANIFEST_NAME).is_file():
            tree = read_manifest(path).get("kind") not in SHARD_KINDS  # an Episode, frames or other dataset
        else:  # a folder of datasets; a folder of bare shards (no manifest) is still checked as shards
            tree = bool(find_datasets(path)) or not any(path.rglob("*.parquet"))
        if tree:
            return _validate_tree(args, validate_tree(path, images=args.images, workers=args.workers,
                                                      progress=not args.quiet))
    report = validate(path, images=args.images, workers=args.workers, progress=not args.quiet)
    for p in report.problems[: args.max_problems]:
        print(str(p))
    if len(report.problems) > args.max_problems:
        print(f"... and {len(report.problems) - args.max_problems} more problem(s)")
    status = "ok" if report.ok else "FAILED"
    print(f"validate: {status} files={report.files} samples={report.samples} problems={len(report.problems)} -> {report.root}")
    return 0 if report.ok else ValidationFailed.exit_code


def _validate_tree(args: argparse.Namespace, results: list) -> int:
    """A folder of datasets (or one Episode or frames dataset): each dataset's problems and one line; totals."""
    if not results:
        raise SocnavError(Path(args.path), None, "holds no dataset (no _manifest.json in it or below)",
                          "point socnav validate at a stage's output folder, or a folder holding them")
    root = Path(args.path)
    shown = 0
    for folder, _, report in results:
        for p in report.problems[: max(0, args.max_problems - shown)]:
            print(f"{folder.relative_to(root) if folder != root else '.'}: {p}")
        shown += len(report.problems)
    for folder, kind, report in results:
        name = folder.relative_to(root).as_posix() if folder != root else "."
        print(f"validate: {'ok' if report.ok else 'FAILED'} {name} [{kind}] files={report.files} "
              f"samples={report.samples} problems={len(report.problems)}")
    bad = [f for f, _, r in results if not r.ok]
    print(f"validate: {'ok' if not bad else 'FAILED'} datasets={len(results)} failed={len(bad)} "
          f"problems={sum(len(r.problems) for _, _, r in results)} -> {root}")
    return ValidationFailed.exit_code if bad else 0


def cmd_preview(args: argparse.Namespace) -> int:
    """A picture of one dataset, by its kind: samples (contact sheet), traversability shards (polygons),
    planned trajectories (the plan pictures), Episodes (top-down per recording)."""
    from socnav_data.episode import find_episodes
    from socnav_data.manifest import MANIFEST_NAME, read_manifest
    from socnav_data.plots import contact_sheet, pick_rows, polygon_sheet, stack_pictures, trajectory_sheet
    from socnav_data.schemas import POINT_GOAL_KINDS
    from socnav_data.validate_tree import find_datasets

    path, out = Path(args.path), Path(args.out)
    manifest = read_manifest(path) if (path / MANIFEST_NAME).is_file() else None
    kind = manifest.get("kind") if manifest else None
    if manifest is None and path.is_dir() and len(datasets := find_datasets(path)) > 0 and not any(path.glob("*.parquet")):
        names = ", ".join(f"{d.relative_to(path).as_posix()} [{read_manifest(d).get('kind')}]" for d in datasets[:12])
        raise SocnavError(path, None, f"is a folder of {len(datasets)} datasets, not one dataset",
                          f"preview one of them, e.g. socnav preview {datasets[0]}; here: {names}")
    if kind == "trajectory.v1":
        pictures = sorted(path.glob("*/plan.png"))
        if not pictures:
            raise SocnavError(path, None, "planned trajectories without their plan.png", "rerun socnav plan --overwrite")
        print(f"preview: plan of {len(pictures)} map(s) -> {stack_pictures(pictures, out)}")
        return 0
    files = [path / f["path"] for f in manifest["files"]] if manifest and "files" in manifest and kind != "episode.v1" else None
    if kind == "sample.traversability.v1":
        from socnav_data.io.shards import read_rows

        rows = [r for f in files[:1] for r in read_rows(f, list(range(min(args.n, read_manifest(path)["files"][0]["samples"]))))]
        if not rows or polygon_sheet(rows, out) is None:
            raise SocnavError(path, None, "no traversability samples to preview")
        print(f"preview: {len(rows)} traversability samples -> {out}")
        return 0
    if kind not in (None, *POINT_GOAL_KINDS) or (files is None and find_episodes([path])):
        episodes = find_episodes([path])
        if not episodes:
            raise SocnavError(path, None, f"holds '{kind}' records, which preview cannot draw",
                              "preview a samples, traversability, trajectories or Episode folder")
        written = trajectory_sheet(episodes, out, max_recordings=max(args.n, 1))
        print(f"preview: {len(episodes)} episodes -> {written}")
        return 0
    rows = pick_rows(path, args.n, seed=args.seed, split=args.split, keys=args.key, episodes=args.episode, files=files)
    missing = [k for k in args.key or [] if k not in {r["key"] for r in rows}]
    if missing:
        raise SocnavError(path, "key", f"no sample with key {', '.join(missing[:5])}",
                          "keys look like EPISODE/000012 (socnav stats or the manifest list the episodes)")
    if not rows:
        what = f" of episode(s) {', '.join(args.episode)}" if args.episode else ""
        raise SocnavError(path, None, f"no samples{what} to preview", "point it at a dataset folder holding shards")
    written = contact_sheet(rows, out)
    print(f"preview: {len(rows)} samples -> {written}")
    return 0


def cmd_stats(args: argparse.Namespace) -> int:
    from pipelines import dataset_stats

    res = dataset_stats.run(Path(args.dataset), seed=args.seed, image_samples=args.image_samples,
                            overwrite=args.overwrite, progress=not args.quiet)
    print(res.summary)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from pipelines import report

    res = report.run(Path(args.dataset), Path(args.out) if args.out else None, seed=args.seed,
                     episodes=[Path(p) for p in args.episodes], progress=not args.quiet)
    print(res.summary)
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from pipelines import export

    cfg = apply_overrides(_preset(export.PRESETS, args.format), args.set)
    if _show_config(args, cfg):
        return 0
    res = export.run_config(cfg, Path(args.input), Path(args.out), overwrite=args.overwrite, progress=not args.quiet,
                            verify=args.verify)
    return _finish(res)


def _positive_int(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v} is not a positive integer")
    return v


def _common(p: argparse.ArgumentParser, workers: bool = True) -> None:
    if workers:
        p.add_argument("--workers", type=int, default=1, help="processes for per-item work (default 1); with "
                       "--engine ray and no address, the CPUs of the embedded cluster")
        p.add_argument("--engine", choices=ENGINES, help="where per-item work runs: local (default; a process pool "
                       "of --workers) or ray (one Ray task per item; default from SOCNAV_ENGINE)")
        p.add_argument("--ray-address", metavar="HOST:PORT", help="join this Ray cluster (`ray start --head` prints "
                       "it; default RAY_ADDRESS); without one, --engine ray starts an embedded cluster")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    p.add_argument("-v", "--verbose", action="store_true", help="log the resolved config and each skip")


def _output_options(p: argparse.ArgumentParser, overwrite_help: str, config_word: str = "config") -> None:
    """--show-config, --overwrite and --verify, which every stage writing an output folder takes."""
    p.add_argument("--show-config", action="store_true", help=f"print the resolved {config_word} and exit")
    p.add_argument("--overwrite", action="store_true", help=overwrite_help)
    p.add_argument("--verify", action="store_true",
                   help="the up-to-date check compares every listed file's sha256 too (default: existence and size)")


USAGE_EXIT = 64  # sysexits' EX_USAGE: a command line argparse cannot parse (bad config is 2, ConfigError)

EXAMPLES = {
    "demo": "socnav demo --out data/demo --workers 2",
    "build-samples": "socnav build-samples data/demo/episodes --out data/samples --set samples.sample_rate_hz=2",
    "convert-logs": "socnav convert-logs run.bag --preset scand_spot --out data/scand",
    "extract-frames": "socnav extract-frames walk.mp4 --out data/frames --fps 3",
    "reconstruct": "socnav reconstruct data/frames --out data/video_episodes --camera-height-m 1.6",
    "plan": "socnav plan map.yaml --road-network roads.geojson --out data/plan",
    "render": "socnav render data/plan --scene map.yaml --out data/sim_episodes --depth",
    "traversability": "socnav traversability data/sim_episodes --out data/traversability",
    "select-frames": "socnav select-frames data/video_episodes --out data/task --set select.max_per_recording=50",
    "import-polygons": "socnav import-polygons data/task --frames data/task --out data/human_traversability",
    "cot": "socnav cot data/samples --endpoint http://127.0.0.1:8000/v1 --model Qwen/Qwen2.5-VL-72B-Instruct --out data/cot",
    "import-vqa": "socnav import-vqa llava_v1_5_mix665k.json --images data/llava --out data/vqa --preset llava_mix",
    "grid-check": "socnav grid-check Berlin_0_256.map Berlin_0_256.map.scen --every 10",
    "train": "socnav train data/samples --out runs/tiny --preset tiny --steps 200",
    "evaluate": "socnav evaluate runs/tiny data/samples --out runs/tiny/eval",
    "validate": "socnav validate data/demo",
    "preview": "socnav preview data/demo/samples --episode walk_00 --out preview.png",
    "export": "socnav export data/demo/samples --format lerobot --out data/lerobot",
}


class _Parser(argparse.ArgumentParser):
    """argparse with its own exit code for usage errors (not ConfigError's 2) and each stage's example."""

    relaxed = False  # --show-config given: inputs and --out are not needed to print a config

    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        self.exit(USAGE_EXIT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")

    def add_argument(self, *names: Any, **kw: Any) -> argparse.Action:
        if self.relaxed and names and not str(names[0]).startswith("-"):
            kw["nargs"] = "*" if kw.get("nargs") in ("+", "*") else "?"
        elif self.relaxed:
            kw.pop("required", None)
        return super().add_argument(*names, **kw)


class _RelaxedParser(_Parser):
    relaxed = True


def build_parser(relaxed: bool = False) -> argparse.ArgumentParser:
    cls = _RelaxedParser if relaxed else _Parser
    parser = cls(prog="socnav", description="SocNav Dataset pipeline: sources -> Episodes -> point-goal shards.",
                 epilog="exit codes: 0 ok, 1 input error (or no sample produced), 2 bad config, 3 output in the way, "
                 f"4 validation problems, 5 output locked by another run, {USAGE_EXIT} bad command line, 130 interrupted")
    parser.add_argument("--version", action="version", version=f"socnav {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="STAGE")

    p = sub.add_parser("demo", help="build, shard and validate a small synthetic dataset end to end",
                       description="Synthetic Episodes (OpenCV frames, a walk with a stop and a turn) -> "
                       "build_samples -> validate. A rerun with the same config is skipped.")
    p.add_argument("--out", default="data/demo", help="output folder (default data/demo)")
    p.add_argument("--preset", default="default", help="demo preset: default (with a synthetic street video through "
                   "extract-frames and reconstruct), no_video, tiny (no video)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config field")
    p.add_argument("--overwrite", action="store_true", help="rebuild even if an output exists")
    _common(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("build-samples", help="Episodes -> point-goal samples -> Parquet shards + manifest",
                       description="Cut point-goal samples (6 observations, 5 waypoints, a goal; robot frame) "
                       "from Episode folders, split by recording, write shards atomically.")
    p.add_argument("episodes", nargs="+", help="Episode folders or folders holding them")
    p.add_argument("--out", required=True, help="dataset folder to write")
    p.add_argument("--preset", default="default", help="config preset: default, dense, small")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. samples.sample_rate_hz=2 or splits.seed=3")
    _output_options(p, "rebuild over an output made with another config")
    _common(p)
    p.set_defaults(func=cmd_build_samples)

    p = sub.add_parser("convert-logs", help="robot logs (ROS1/ROS2/MCAP bags, RECON HDF5, CityWalker teleop) -> Episodes",
                       description="Stream each log once: poses (odometry, pose or TF chain) at header stamps, images "
                       "sampled at the preset's rate and passed through as JPEG, paired with the pose at their own "
                       "stamp; split at gaps, pose jumps and sustained reversing (stops are kept and tagged). "
                       "A failing input is recorded as a skip with a reason code; the others go on.",
                       epilog="presets: " + ", ".join(PRESET_NAMES) + " (fields: socnav convert-logs X --out Y --show-config)")
    p.add_argument("inputs", nargs="+", help=".bag, .mcap, ROS2 bag folders, .h5/.hdf5, pose_label_N.txt, or folders of them")
    p.add_argument("--out", required=True, help="folder to write (one sub-folder per Episode + _manifest.json)")
    p.add_argument("--preset", default="generic", help=f"topics and filters: {', '.join(PRESET_NAMES)} (default generic)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a preset field, e.g. rate_hz=2, image_topics=/cam/compressed, require_images=false")
    _output_options(p, "rebuild over an output made with another preset or inputs", "preset")
    _common(p)
    p.set_defaults(func=cmd_convert_logs)

    p = sub.add_parser("extract-frames", help="videos -> frames with true timestamps, filtered and chunked for SfM",
                       description="Decode each video (at most max_width wide), sample frames at --fps by presentation "
                       "time (never renumbered), drop blurred and near-duplicate frames and split at scene cuts (each "
                       "counted), cut segments into ~60 s chunks with ~9 s overlap. Writes frames/*.jpg + video.json per video.")
    p.add_argument("videos", nargs="+", help="video files (mp4, mkv, webm, avi, mov), image-sequence folders (png, jpg "
                   "named by frame number or time in seconds), or folders of them")
    p.add_argument("--out", required=True, help="folder to write")
    p.add_argument("--fps", type=float, help="frames per second to sample (default 3)")
    p.add_argument("--sequence-fps", type=float, metavar="HZ", help="image sequences named by frame number (000000.png): "
                   "the rate they were taken at (names that are times in seconds keep their own clock)")
    p.add_argument("--preset", default="default", help="default (3 fps), dense (5 fps), sparse (2 fps)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field, e.g. max_width=480, chunk_s=45, blur_ratio=0.3")
    _output_options(p, "rebuild over an output made with another config")
    _common(p)
    p.set_defaults(func=cmd_extract_frames)

    p = sub.add_parser("reconstruct", help="extract-frames output -> pycolmap SfM -> metric Episodes",
                       description="Per chunk: SIFT, sequential matching, incremental mapping (every sub-model kept); "
                       "gravity and metric scale from local ground planes and the camera-height prior (per model and in "
                       "~5 s windows), cross-checked by metric depth maps (--depth) and a plausible walking speed; quality "
                       "checks (height spread, speed outliers, collapsed positions, windowed-scale spread) with retries "
                       "(another seed, the other mapper); overlapping chunks joined on their shared frames; each accepted "
                       "segment becomes an Episode (family video). Rejections are counted by reason in the manifest.")
    p.add_argument("frames", nargs="+", help="folders written by socnav extract-frames")
    p.add_argument("--out", required=True, help="folder to write")
    p.add_argument("--camera-height-m", type=float, help="camera height above the ground (default 1.5)")
    p.add_argument("--intrinsics", help="fx,fy,cx,cy in pixels of the source video or images (default: estimated by "
                   "COLMAP); rescaled to the extracted frames")
    p.add_argument("--intrinsics-at", choices=["source", "frames"],
                   help="what --intrinsics is in pixels of: source (default) or the extracted frames")
    p.add_argument("--fov-deg", type=float, help="horizontal field of view, for a camera known only by it (phones, "
                   "action cameras): the focal follows, principal point at the centre")
    p.add_argument("--mover", help="what carries the camera: walk (default), bike, vehicle (speed ranges and step limits)")
    p.add_argument("--depth", metavar="DIR", help="metric depth maps for some frames: DIR[/<video id or file stem>]/"
                   "<frame stem>.npy|.npz, metres along the optical axis, any resolution")
    p.add_argument("--scale-from", choices=["camera_height", "metric_depth"],
                   help="primary scale method (default camera_height); the others cross-check it")
    p.add_argument("--preset", default="default", help="default, fast (no retries), global (GLOMAP mapper)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field, e.g. sfm.max_num_features=3000, quality.max_height_spread=0.06")
    _output_options(p, "rebuild over an output made with another config")
    _common(p)
    p.set_defaults(func=cmd_reconstruct)

    p = sub.add_parser("plan", help="map + road network -> A* standard and recovery trajectories (paper A.1)",
                       description="Standard trajectories: start and goal on the road network at >= 50 m geodesic "
                       "distance, A* shortest path, densified. Recovery trajectories: start offset sideways and "
                       "turned 45-90 degrees away from the path, straight to the point 5 m ahead with 1 cm noise, then "
                       "the standard path; kept only with clearance. Writes trajectories.parquet, network.geojson, plan.png.")
    p.add_argument("map", help="map_server .yaml, semantic legend .yaml/.json, MovingAI .map, or a mesh (.ply/.obj/.glb/.gltf: "
                   "its occupancy is derived)")
    p.add_argument("--road-network", help="GeoJSON LineStrings or node/edge JSON in map metres (default: extracted "
                   "from the free space)")
    p.add_argument("--out", required=True, help="folder to write")
    p.add_argument("--preset", default="default", help="default (100 trajectories, 2 recoveries each), small")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. trajectories=500, recovery.lateral_offset_max_m=1.5, seed=3")
    _output_options(p, "rebuild over an output made with another config")
    _common(p)
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("render", help="planned trajectories + a scene -> rendered egocentric frames -> sim Episodes",
                       description="Walk each planned trajectory with a speed profile, place pedestrians near it, and "
                       "ray-cast the scene (a map extruded into buildings, walls and coloured ground, or a mesh file) "
                       "with open3d: RGB (JPEG), class-id maps, optional metric depth. Each trajectory becomes an "
                       "Episode (family sim) with its map id, camera, and crowd/proximity/crossing/recovery tags. "
                       "Writes one folder per Episode, _manifest.json and _views.png.")
    p.add_argument("trajectories", help="folder written by socnav plan")
    p.add_argument("--scene", required=True, help="the map the trajectories were planned on (.yaml/.json/.map), or a "
                   "mesh (.ply/.obj/.glb/.gltf, optional sidecar MESH.yaml with map_to_mesh: a 4x4 transform)")
    p.add_argument("--out", required=True, help="folder to write")
    p.add_argument("--depth", action="store_true", help="also write depth/{i:06d}.npy per frame (metres along the optical axis)")
    p.add_argument("--camera", help="camera preset: person (1.5 m, default) or quadruped (0.5 m)")
    p.add_argument("--preset", default="default", help="default, quadruped, small (4 trajectories and theirs, 2 fps)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field, e.g. camera.width=640, camera.height=360, timing.frame_rate_hz=2, "
                   "people.people_per_100m=0, max_trajectories=10")
    _output_options(p, "rebuild over an output made with another config")
    _common(p)
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("traversability", help="rendered sim Episodes -> auto traversability polygons (cog_traversability shards)",
                       description="From each rendered frame's class-id map: the socially traversable region connected "
                       "to the camera's viewpoint (appendix A.2's protocol: isolated regions dropped, crosswalks join "
                       "safety islands), as coarse low-vertex polygons, with their pixel IoU against the class map. "
                       "Writes cog_traversability/{split}-*.parquet shards split by scene, and _manifest.json.")
    p.add_argument("episodes", nargs="+", help="folders written by socnav render (Episodes with classes/)")
    p.add_argument("--out", required=True, help="dataset folder to write")
    p.add_argument("--preset", default="default", help="default (every 5th frame), all (every frame)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field, e.g. frame_stride=1, polygons.epsilon_px=3, splits.train=0.8")
    _output_options(p, "rebuild over an output made with another config")
    _common(p)
    p.set_defaults(func=cmd_traversability)

    p = sub.add_parser("cot", help="point-goal samples + an OpenAI-compatible VLM endpoint -> navigation chain-of-thought "
                       "(cog_cot shards)",
                       description="Each sample's four past positions, current position and goal (the paper's prompt "
                       "template, its frame: +Y forward, +X right) and its observations o_{t-4}..o_t go to a "
                       "chat-completions endpoint (vLLM, SGLang, TGI, llama.cpp's server, Ollama); the answer "
                       "is parsed strictly ([CoT]...[\\CoT][Decision]...[\\Decision], one of the seven actions) and "
                       "compared with the action the sample's true future implies. Writes cog_cot/{split}-*.parquet, "
                       "rejects.jsonl and _manifest.json (agreement rate, rejects by reason); answers are cached in "
                       "--cache, so a rerun after a kill or an endpoint failure resumes without asking twice.")
    p.add_argument("samples", help="a build-samples output folder")
    p.add_argument("--endpoint", required=True, metavar="URL", help="the API base, e.g. http://127.0.0.1:8000/v1")
    p.add_argument("--model", required=True, metavar="NAME", help="the model the endpoint serves (GET URL/models lists them)")
    p.add_argument("--out", required=True, help="dataset folder to write")
    p.add_argument("--limit", type=int, metavar="N", help="send at most N samples (the first, in dataset order)")
    p.add_argument("--cache", metavar="DIR", help="answer cache (default: <out>.cache beside --out)")
    p.add_argument("--concurrency", type=int, default=4, help="requests in flight (default 4)")
    p.add_argument("--timeout", type=float, default=120.0, metavar="S", help="seconds without an answer (default 120)")
    p.add_argument("--retries", type=int, default=4, help="re-sends on 429/5xx/timeouts, backing off (default 4)")
    p.add_argument("--api-key-env", default="OPENAI_API_KEY", metavar="VAR",
                   help="environment variable holding the API key (default OPENAI_API_KEY; unset: no key sent)")
    p.add_argument("--preset", default="default", help="default")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field, e.g. temperature=0.2, max_tokens=2048, stop_radius_m=0.3, action_horizon=3")
    _output_options(p, "rebuild over an output made with another config (answers come from the cache)")
    _common(p, workers=False)
    p.set_defaults(func=cmd_cot)

    p = sub.add_parser("select-frames", help="Episodes or samples -> frames worth annotating, as a LabelMe/COCO task",
                       description="Appendix A.2's automatic filtering with cheap image statistics: frames that are "
                       "textureless, dominated by a uniform top (sky, a plain wall) or bottom (ground), nearer than 1 m "
                       "over half the depth map (Episodes with depth/), blurred against their recording's median, too "
                       "close in time or near-duplicates of the last kept frame are rejected, each counted by reason; "
                       "then at most N per recording, drawn (seeded) from equal strata of its time. Writes images/, "
                       "labelme/ (empty LabelMe 5 files), coco.json (images + the traversability labels as categories; "
                       "CVAT imports it), labels.txt, frames.json and _manifest.json. Annotate with: labelme OUT/images "
                       "--output OUT/labelme --labels OUT/labels.txt --nodata")
    p.add_argument("inputs", nargs="+", help="Episode folders (or folders of them), or samples datasets (the o_t frame "
                   "of each sample)")
    p.add_argument("--out", required=True, help="task folder to write")
    p.add_argument("--preset", default="default", help="default (20 frames per recording, 2 s apart), small")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field, e.g. select.max_per_recording=50, select.min_gap_s=5, "
                   "select.frame_stride=5, select.max_sky_share=0.7, select.seed=1")
    _output_options(p, "rebuild over an output made with another config or inputs")
    _common(p)
    p.set_defaults(func=cmd_select_frames)

    p = sub.add_parser("import-polygons", help="LabelMe / COCO / CVAT polygons -> cog_traversability shards",
                       description="Reads LabelMe JSON (a folder of them, or a select-frames task folder), COCO "
                       "segmentation polygons (.json) and CVAT for images 1.1 (.xml), shifts vertices by -0.5 px into "
                       "the schema's pixel centres (the tools count from the image corner), maps labels to appendix "
                       "A.2's names (case-insensitive) and checks every polygon with shapely: 3..256 vertices, simple, "
                       "non-zero area, inside the image, a known class. Every problem is listed (file, image, polygon "
                       "index) in _manifest.json; an image with problems is a counted skip (bad_polygon) unless "
                       "--drop-bad-polygons keeps its good polygons; unannotated images are skipped as no_polygons. "
                       "Writes cog_traversability/{split}-*.parquet shards split by recording, and _manifest.json.")
    p.add_argument("annotations", nargs="+", help="LabelMe folder or .json, COCO .json, CVAT .xml, or a task folder")
    p.add_argument("--frames", required=True, help="the task folder select-frames wrote (images/ and frames.json)")
    p.add_argument("--out", required=True, help="dataset folder to write")
    p.add_argument("--drop-bad-polygons", action="store_true", help="keep an image's good polygons, drop its bad ones "
                   "(default: skip the whole image)")
    p.add_argument("--preset", default="default", help="default, lenient (= --drop-bad-polygons), small")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field, e.g. max_vertices=64, splits.train=0.8, rows_per_file=500")
    _output_options(p, "rebuild over an output made with another config or inputs")
    _common(p, workers=False)
    p.set_defaults(func=cmd_import_polygons)

    p = sub.add_parser("import-vqa", help="LLaVA conversation JSON or question/answer JSONL + images -> cog_vqa shards",
                       description="D_cog's general VQA: each entry with one readable image becomes a row (the image as "
                       "JPEG: JPEGs copied, other formats re-encoded; the turns, roles user/assistant/system, <image> "
                       "removed). Deduplicated by (image sha256, first question): the first in file order is kept. "
                       "Split by image, seeded (one image never in two splits). Text-only, multi-image, malformed and "
                       "duplicate entries and missing or unreadable images are counted skips, each named file:line "
                       "(JSONL) or file[index] (JSON). Writes cog_vqa/{split}-*.parquet shards and _manifest.json.")
    p.add_argument("file", help="LLaVA .json (a list of {id, image, conversations}) or .jsonl/.ndjson (one {image, "
                   "question, answer[, id]} or LLaVA entry a line)")
    p.add_argument("--images", required=True, help="the folder the entries' image paths are relative to")
    p.add_argument("--out", required=True, help="dataset folder to write")
    p.add_argument("--dataset", help="the import's name, [a-z0-9_]+ (default: the file's stem, lower-cased)")
    p.add_argument("--license", help="the source's licence, written into every row (default unknown)")
    p.add_argument("--source", help="every row's source dataset, [a-z0-9_]+ (default: the dataset; --preset llava_mix: "
                   "each image path's first folder, e.g. coco, gqa, vg)")
    p.add_argument("--format", choices=["auto", "llava", "jsonl"], help="default auto: .jsonl/.ndjson are JSONL, "
                   "anything else a LLaVA JSON list")
    p.add_argument("--preset", default="default", help="default, llava_mix (source from each image's folder), small")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field, e.g. jpeg_quality=90, splits.train=0.9, splits.val=0.05, splits.test=0.05")
    _output_options(p, "rebuild over an output made with another config or inputs")
    _common(p)
    p.set_defaults(func=cmd_import_vqa)

    p = sub.add_parser("grid-check", help="grid A* on every scenario of a MovingAI .scen against its optimal length",
                       description="Last line: scenarios=N mismatches=M queries_per_s=Q. A mismatch is a relative error "
                       "above 1e-3, a path where none should be, or none where one should. Exit 4 when M > 0. The "
                       "scenario file's map column is informational: MAP is the map used.")
    p.add_argument("map", help="MovingAI .map")
    p.add_argument("scen", help="MovingAI .scen")
    p.add_argument("--every", type=_positive_int, default=1, help="check every k-th scenario (default all)")
    p.add_argument("--limit", type=int, default=0, help="check at most this many (default all)")
    p.add_argument("--max-problems", type=int, default=20, help="mismatches to print (all are counted)")
    _common(p, workers=False)
    p.set_defaults(func=cmd_grid_check)

    p = sub.add_parser("train", help="sample datasets -> a trained waypoint policy (flow matching), checkpoints and curves",
                       description="Train the policy (vision CNN over the 6 observations, waypoint encoder, transformer "
                       "fusion, flow-matching action expert, arrived head) on the train split of DATA. Normalisation from "
                       "the shards' statistics; AdamW, warmup + cosine, gradient clipping; checkpoints every "
                       "checkpoint_every steps; a rerun with the same config resumes exactly. Writes RUN/run.json, "
                       "RUN/checkpoints/, RUN/metrics.jsonl, RUN/curves.png.")
    p.add_argument("data", nargs="+", help="sample datasets (folders with _manifest.json, written by build-samples)")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--preset", default="tiny", help="tiny (default), small, regression, pretrain, finetune, safe_grpo")
    p.add_argument("--maps", nargs="+", default=[], metavar="MAP",
                   help="safe_grpo: the map files the sim samples were rendered on (the social reward's distance transform)")
    p.add_argument("--steps", type=int, help="training steps (default: the preset's)")
    p.add_argument("--device", default="cpu", help="cpu (default), cuda, cuda:N")
    p.add_argument("--init", help="checkpoint or run folder whose weights start this run (e.g. finetune after pretrain)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field, e.g. batch_size=64, optim.lr=3e-4, families.real=0, freeze=vision,fusion")
    p.add_argument("--show-config", action="store_true", help="print the resolved config and exit")
    p.add_argument("--overwrite", action="store_true", help="replace a run made with another config")
    p.add_argument("--check-images", choices=["decode", "header", "none", "skip"], default="none",
                   help="validation of DATA before training: image checks decode/header/none (default none: "
                   "everything but images), or skip validation")
    p.add_argument("--stop-after", type=int, help="stop (with a checkpoint) after this many steps; rerun to go on")
    _common(p, workers=False)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="a trained run on a split -> CityWalker MAOE by scenario, baselines, predictions",
                       description="Predict the 5 waypoints of every sample of SPLIT and score them as the CityWalker "
                       "benchmark does (MAOE: the largest angle between predicted and true waypoint vectors; samples "
                       "whose last true waypoint lies beyond 1 m), by scenario category, beside the constant-velocity "
                       "and straight-to-goal baselines. Writes EVAL/metrics.json, EVAL/table.md, EVAL/predictions.parquet.")
    p.add_argument("run", help="run folder written by socnav train")
    p.add_argument("data", nargs="+", help="sample datasets")
    p.add_argument("--out", required=True, help="evaluation folder")
    p.add_argument("--split", choices=["train", "val", "test"], default="test", help="split to evaluate (default test)")
    p.add_argument("--maps", nargs="+", default=[], metavar="MAP",
                   help="the maps sim samples were rendered on: adds SAFE-GRPO's rewards, clearance and the share of "
                   "predicted waypoints on traversable cells (metrics.json: social)")
    p.add_argument("--device", default="cpu", help="cpu (default), cuda")
    p.add_argument("--overwrite", action="store_true", help="replace an evaluation of another run or data")
    _common(p, workers=False)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("validate", help="check shards against the schema and manifest; exit 0 only if all is well",
                       description="Checks every sample of every shard and the manifest (sha256, counts, "
                       "columns, NaN/inf, JPEG decoding, duplicate keys, split overlap) and lists every problem.")
    p.add_argument("path", help="dataset folder (with _manifest.json), one .parquet shard, or a folder of datasets "
                   "(each found and validated by its kind: shards, trajectories, Episodes, frames)")
    p.add_argument("--images", choices=["decode", "header", "none"], default="decode",
                   help="decode every image (default), check JPEG markers only, or skip images")
    p.add_argument("--max-problems", type=int, default=200, help="problems to print (all are counted)")
    _common(p)
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("stats", help="a samples dataset -> stats.json: mergeable feature, tag, category and image statistics",
                       description="Per feature (history and future waypoints, their step lengths, goal distance and "
                       "bearing, yaw changes, speeds, yaw rates) count, mean, std, min, max and quantiles, per family and "
                       "overall, over valid (unmasked) entries; tag and scenario-category counts and shares; per-channel "
                       "image statistics on a seeded subsample of o_t frames. Exact moments and a DDSketch (relative "
                       "accuracy 0.5 %) per feature: stats of shard subsets merge into those of their union without "
                       "rereading. build-samples writes it at the end of every run; this command recomputes it.",
                       epilog="example: socnav stats data/demo/samples")
    p.add_argument("dataset", help="a build-samples output folder")
    p.add_argument("--seed", type=int, default=0, help="seeds the image subsample (default 0)")
    p.add_argument("--image-samples", type=int, default=256, help="o_t frames per family decoded for image stats (default 256)")
    p.add_argument("--overwrite", action="store_true", help="recompute even when stats.json is up to date")
    _common(p, workers=False)
    p.set_defaults(func=cmd_stats)

    p = sub.add_parser("report", help="a samples dataset -> one self-contained HTML page to review before training",
                       description="Counts by family, dataset and split; scenario-category shares beside the "
                       "CityWalker benchmark's; histograms of goal distance, path length, speed and yaw rate per "
                       "family; top-down sample trajectories; a grid of observations; skipped inputs by reason; the "
                       "scale records of video Episodes. Plots are embedded (PNG data URIs): the file stands alone.",
                       epilog="example: socnav report data/demo/samples --out report.html")
    p.add_argument("dataset", help="a build-samples output folder")
    p.add_argument("--out", help="HTML file to write (default DATASET/report.html)")
    p.add_argument("--episodes", nargs="*", default=[], metavar="DIR",
                   help="the Episode folders the samples came from (adds each video Episode's scale uncertainty)")
    p.add_argument("--seed", type=int, default=0, help="which samples the plots show (default 0)")
    _common(p, workers=False)
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("export", help="samples or Episodes -> LeRobot v3.0 or ViNT/GNM training layouts",
                       description="lerobot: LeRobot v3.0 (meta/info.json, stats.json, tasks.parquet, episodes/, data/ "
                       "Parquet chunks; observations as image features holding the source JPEG bytes; true timestamps), "
                       "one LeRobot episode per source Episode. vint: visualnav-transformer's layout (one folder per "
                       "trajectory: 0.jpg, 1.jpg, ... and traj_data.pkl with position [N, 2] and yaw [N]; split lists). "
                       "From Episodes: every frame with its pose; from samples: one frame per sample (ViNT: poses "
                       "chained through each sample's history). Streams; same input, same bytes.")
    p.add_argument("input", help="a build-samples output, or Episode folders (a folder holding them)")
    p.add_argument("--format", required=True, choices=["lerobot", "vint"], help="the layout to write")
    p.add_argument("--out", required=True, help="folder to write")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field, e.g. lerobot.task='go to the goal', frame_check=header, splits.seed=3")
    _output_options(p, "rebuild over an output made with another config or input")
    _common(p, workers=False)
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("preview", help="draw samples (observations + robot-frame plot) or Episodes (top-down) into a PNG",
                       description="A contact sheet of samples: the six observations and a top-down view of the "
                       "robot frame at t (x forward up, y left) with history, waypoints and goal. Given a folder of "
                       "Episodes instead (e.g. convert-logs output), one top-down panel per recording; traversability "
                       "shards: frames with their polygons; planned trajectories: the plan pictures.")
    p.add_argument("path", help="a dataset folder: samples, traversability shards, planned trajectories or Episodes")
    p.add_argument("--out", default="preview.png", help="PNG to write (default preview.png)")
    p.add_argument("--n", type=int, default=6, help="samples (or recordings) to draw (default 6)")
    p.add_argument("--key", action="append", metavar="KEY", help="draw this sample (repeatable), e.g. walk_a0/000012")
    p.add_argument("--episode", action="append", metavar="ID", help="draw samples of this Episode only (repeatable)")
    p.add_argument("--split", choices=["train", "val", "test"], help="only this split")
    p.add_argument("--seed", type=int, default=0, help="which samples (default 0)")
    p.set_defaults(func=cmd_preview)
    for name, example in EXAMPLES.items():
        if name in sub.choices:
            stage = sub.choices[name]
            stage.epilog = f"{stage.epilog}; example: {example}" if stage.epilog and "example:" not in stage.epilog \
                else (stage.epilog or f"example: {example}")
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser(relaxed="--show-config" in argv).parse_args(argv)
    if hasattr(args, "engine"):  # a stage with per-item work: this command's engine (None: the environment's)
        use_engine(args.engine or ("ray" if args.ray_address else None), args.ray_address)
    logging.basicConfig(level=logging.INFO if getattr(args, "verbose", False) else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except ValidationFailed as exc:
        for p in exc.problems[:200]:
            print(str(p), file=sys.stderr)
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except SocnavError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except OSError as exc:  # the file system said no (read-only, full, permissions): not a bug of ours
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {where}{exc.strerror or exc} (check the path, its permissions and free space)", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted: rerun the same command to finish the job", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
