"""Benchmark: the CPU ray-casting renderer on a city map scene, against open3d's cast alone on the same rays.

    .venv/bin/python bench/render.py [--quick] [--poses 40] [--repeats 3] [--threads 0] [--sizes 224x224,640x360]
                                     [--plain] [--target 0.7]

The scene: the synthetic city of `socnav_data/sim/synthetic.py` (`write_city`, default `CitySpec`: 4 x 3
blocks, 220 m x 168 m at 0.25 m a cell), loaded by `maps.load_map` and built by `scene.scene_from_map`
with `SceneSpec(free_as="sidewalk", unknown_as="building")` (seeded building heights 6-30 m, textured
ground and wall tiles; `--plain`: the default spec, 2.5 m grey walls). The walk: `--poses` poses along the
street centreline y = 6 m from x = 10 m, 0.24 m apart (1.2 m/s at 5 frames/s), facing east, with a slow
sway of the heading (+-0.15 rad) so the yaw changes every frame as on a planned path.

Per image size (the `person` camera's optics: 90 deg horizontal field of view, 1.5 m high), best of
`--repeats`, the three measured in turn so that a busy moment hits all alike:

1. cast alone: `Renderer.cast` on each pose's rays, built beforehand (`Renderer.rays`) - the limit;
2. end to end: `Renderer.render` (rays, cast, shading, depth, class and instance maps) and the frame's
   JPEG (`io.images.encode_jpeg`), per frame;
3. as 2, plus the stage's per-frame files written to a temp folder: the JPEG, the depth `.npy` and the
   class-id PNG (`io.images.encode_png_ids`).

4. the whole stage (`pipelines.render_views.run`, one worker, one cast thread) on the semantic demo city
   (`write_semantic_city`, planned with `plan_trajectories` preset small), its first two standard trajectories and
   their recoveries at 224x160 (the stage's default camera), 5 frames/s, pedestrians, class maps: scene build,
   timing, people, rendering, JPEG, class PNGs, Episode folders and manifest, all included; against cast
   alone (one thread) on the rays of the very frames the stage wrote (their poses read back from the
   Episodes, the same people added). Skipped with `--quick`.

Target: 2 / 1 >= `--target` (0.7) at every size, and 4 / its cast alone >= `--target`. Also printed:
frames per CPU-second of 2 (process time, all threads), and the time to render 1 km of trajectory at
5 frames/s (1000 m / 1.2 m/s x 5 = 4,167 frames), extrapolated from the frames/s of 3 at 224x224.
`--quick` (4 poses, one repeat) checks the mechanics only: no target applies. Exit 1 when a target is
missed.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _checks import report  # noqa: E402

from socnav_data.io.images import encode_jpeg, encode_png_ids  # noqa: E402
from socnav_data.sim.maps import load_map  # noqa: E402
from socnav_data.sim.render import CAMERA_PRESETS, Renderer  # noqa: E402
from socnav_data.sim.scene import SceneSpec, scene_from_map  # noqa: E402
from socnav_data.sim.synthetic import write_city  # noqa: E402

WALK_MPS, FPS = 1.2, 5.0
KM_FRAMES = 1000.0 / WALK_MPS * FPS


def walk(n: int) -> list[tuple[float, float, float]]:
    step = WALK_MPS / FPS
    return [(10.0 + step * i, 6.0, 0.15 * math.sin(i / 7.0)) for i in range(n)]


def measure(r: Renderer, poses: list, out: Path, repeats: int) -> dict[str, float]:
    """Best-of-`repeats` seconds per frame of: cast alone, render + JPEG, render + JPEG + files; CPU s per frame."""
    rays = [r.rays(*p) for p in poses]
    r.cast(rays[0])
    encode_jpeg(r.render(*poses[0]).rgb)  # warm-up: first-call allocations, the sky and direction caches
    best = {"cast": math.inf, "render_jpeg": math.inf, "with_files": math.inf, "cpu": math.inf}
    n = len(poses)
    for _ in range(repeats):
        t = time.perf_counter()
        for q in rays:
            r.cast(q)
        best["cast"] = min(best["cast"], (time.perf_counter() - t) / n)
        t, c = time.perf_counter(), time.process_time()
        for p in poses:
            encode_jpeg(r.render(*p).rgb)
        best["render_jpeg"] = min(best["render_jpeg"], (time.perf_counter() - t) / n)
        best["cpu"] = min(best["cpu"], (time.process_time() - c) / n)
        t = time.perf_counter()
        for i, p in enumerate(poses):
            v = r.render(*p)
            (out / f"{i:06d}.jpg").write_bytes(encode_jpeg(v.rgb))
            np.save(out / f"{i:06d}.npy", v.depth_m)
            (out / f"{i:06d}.png").write_bytes(encode_png_ids(v.class_id))
        best["with_files"] = min(best["with_files"], (time.perf_counter() - t) / n)
    return best


def stage_run(tmp: Path) -> tuple[float, float, int]:
    """(stage seconds, cast-alone seconds, frames) of `render_views.run` on the semantic city (item 4)."""
    from pipelines import plan_trajectories, render_views
    from socnav_data.episode import read_episode
    from socnav_data.sim.scene import Person, add_people, load_scene
    from socnav_data.sim.synthetic import write_semantic_city

    yml, net = write_semantic_city(tmp / "semantic", "city")
    plan_trajectories.run(plan_trajectories.PRESETS["small"], yml, net, tmp / "plan")
    cfg = replace(render_views.PRESETS["default"], max_trajectories=2)
    t = time.perf_counter()
    res = render_views.run(cfg, tmp / "plan", yml, tmp / "episodes", progress=False)
    stage_s = time.perf_counter() - t
    scene = load_scene(yml, cfg.scene)
    cast_s, frames = 0.0, 0
    for f in res.manifest["files"]:
        ep = read_episode(tmp / "episodes" / f["path"])
        people = [Person(p["x_m"], p["y_m"], k + 1, height_m=p["height_m"]) for k, p in enumerate(ep.meta.extra["people"])]
        r = Renderer(add_people(scene, people) if people else scene, cfg.camera, threads=1)
        x, y, yaw, _ = ep.poses.interpolate(ep.frame_stamp_ns, 1.0)
        rays = [r.rays(float(a), float(b), float(c)) for a, b, c in zip(x, y, yaw, strict=True)]
        t = time.perf_counter()
        for q in rays:
            r.cast(q)
        cast_s += time.perf_counter() - t
        frames += len(rays)
    return stage_s, cast_s, frames


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 poses, one repeat: mechanics only, no target applies")
    ap.add_argument("--poses", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0, help="open3d cast threads (0: all cores)")
    ap.add_argument("--sizes", default="224x224,640x360", help="WxH image sizes, comma-separated")
    ap.add_argument("--plain", action="store_true", help="the default SceneSpec (2.5 m grey walls) instead of buildings")
    ap.add_argument("--target", type=float, default=0.7, help="end to end / cast alone, at least")
    args = ap.parse_args()
    if args.quick:
        args.poses, args.repeats = 4, 1
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    tmp = Path(tempfile.mkdtemp(prefix="socnav-bench-render-"))
    try:
        t = time.perf_counter()
        yml, _ = write_city(tmp / "city")
        m = load_map(yml)
        spec = SceneSpec() if args.plain else SceneSpec(free_as="sidewalk", unknown_as="building")
        scene = scene_from_map(m, spec)
        build_s = time.perf_counter() - t
        print(f"{'quick mode: mechanics only, no target applies. ' if args.quick else ''}scene: synthetic city "
              f"{m.shape[1]}x{m.shape[0]} cells at {m.resolution_m} m ({'plain walls' if args.plain else 'buildings'}): "
              f"{len(scene.faces):,} triangles, ground raster {scene.ground.rgb.shape[1]}x{scene.ground.rgb.shape[0]} "
              f"texels, built in {build_s:.2f} s; walk of {args.poses} poses, best of {args.repeats}, "
              f"open3d threads {args.threads or 'all'}")
        print(f"{'size':>9s} {'cast fps':>9s} {'render+jpeg fps':>16s} {'ratio':>6s} {'+files fps':>11s} {'ratio':>6s} "
              f"{'frames/cpu-s':>13s}")
        checks: list = []
        fps224 = None
        for w, h in sizes:
            r = Renderer(scene, replace(CAMERA_PRESETS["person"], width=w, height=h), threads=args.threads)
            out = tmp / f"frames-{w}x{h}"
            out.mkdir()
            b = measure(r, walk(args.poses), out, args.repeats)
            ratio, ratio_files = b["cast"] / b["render_jpeg"], b["cast"] / b["with_files"]
            print(f"{w:>4d}x{h:<4d} {1 / b['cast']:9.1f} {1 / b['render_jpeg']:16.1f} {ratio:6.2f} {1 / b['with_files']:11.1f} "
                  f"{ratio_files:6.2f} {1 / b['cpu']:13.1f}")
            checks.append((f"render + JPEG / cast alone, {w}x{h}", ratio, f">= {args.target}",
                           None if args.quick else ratio >= args.target))
            checks.append((f"render + JPEG + files / cast alone, {w}x{h}", ratio_files, "", None))
            checks.append((f"frames per CPU-second (render + JPEG), {w}x{h}", 1 / b["cpu"], "", None))
            if (w, h) == (224, 224):
                fps224 = 1 / b["with_files"]
        if fps224:
            km_s = KM_FRAMES / fps224
            print(f"1 km at {FPS:g} fps ({KM_FRAMES:,.0f} frames at 224x224, render + JPEG + files): {km_s:.0f} s "
                  f"({km_s / 60:.1f} min)")
            checks.append(("time to render 1 km at 5 fps, 224x224, s", km_s, "", None))
        if not args.quick:
            stage_s, cast_s, frames = stage_run(tmp)
            ratio = cast_s / stage_s
            print(f"stage render_views (1 worker, 1 thread, 224x160, semantic city): {frames} frames in {stage_s:.1f} s "
                  f"({frames / stage_s:.1f} frames/s); cast alone on the same rays: {cast_s:.1f} s -> {ratio:.2f}")
            checks.append(("stage end to end / cast alone, 224x160, 1 thread", ratio, f">= {args.target}",
                           ratio >= args.target))
        ratios = [c[1] for c in checks if c[0].startswith("render + JPEG /")]
        print(f"RESULT render+jpeg/cast ratio {' '.join(f'{r:.2f}' for r in ratios)} "
              f"({', '.join(f'{w}x{h}' for w, h in sizes)}; target >= {args.target})")
        return report(checks, 56, "9.2f")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
