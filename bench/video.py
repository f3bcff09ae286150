"""Benchmark: D_video on synthetic walking videos: registration, ATE, scale error per method, CPU per minute.

    .venv/bin/python bench/video.py [--seconds 24] [--fps 2,3,5] [--clips street,whip,long,kitti]

Clips (`socnav_data/video/synthetic.py`, 640x360, ground truth known, given intrinsics, camera-height
prior 1.5 m):
- street: `--seconds` long, a stop and an S-bend. Per sampling rate: frames registered, ATE RMSE in metres
  after a rigid alignment (rotation + translation, no scale: the recovered metric scale is what is
  tested), the scale error of each method (ground plane / camera height, and metric depth from true
  depth maps of every third kept frame), and CPU seconds per minute of video by stage
  (extract_frames, reconstruct_sfm; this process and its threads);
- whip: 30 s with a whip pan (1.6 rad out and back in 1 s, motion-blurred) and a 3 s textureless stretch;
- long: 84 s with two U-turns (two 60 s chunks joined on their shared frames).
- kitti: real footage (`../shared/corpus/video/kitti_excerpt_a`: 51 frames of a KITTI odometry drive at
  10 Hz, 1226x370, a car camera 1.65 m above the road, ground-truth poses), as an image sequence at 10 fps
  through extract_frames and reconstruct_sfm with default checks and `--mover vehicle`, with the calibrated
  intrinsics in source pixels and with intrinsics estimated: registered frames, path-length error and ATE
  against the truth, CPU seconds per minute (targets, issue 16: |path error| < 2 % known, < 5 % unknown;
  skipped when the corpus is absent).
For whip and long (3 fps): the share of kept frames in accepted segments, the segments, and the worst
ATE among them. The per-model scale (no windows) is measured beside the windowed default on long.
Targets (issue 5, this 2-core machine): ATE < 0.10 m, ground-plane scale error < 3 %, <= 120 CPU-s per
minute of video at 3 fps, no accepted segment with ATE above 0.3 m. Exit 1 when one is missed.
"""

from __future__ import annotations

import argparse
import logging
import resource
import shutil
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _checks import report  # noqa: E402

from pipelines import extract_frames, reconstruct_sfm  # noqa: E402
from socnav_data.episode import find_episodes, read_episode  # noqa: E402
from socnav_data.geometry import align_2d  # noqa: E402
from socnav_data.video.synthetic import StreetSpec, write_depth_for_frames, write_street_video  # noqa: E402

CLIPS = {
    "whip": StreetSpec(duration_s=30.0, pans=((12.0, 1.0, 1.6),), blank=((20.0, 3.0),)),
    "long": StreetSpec(duration_s=84.0, u_turns=(22.0, 52.0), u_turn_s=8.0, street_half_width_m=8.0, start_y_m=-3.6),
}


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _config(spec: StreetSpec, **kw) -> reconstruct_sfm.Config:
    cfg = reconstruct_sfm.PRESETS["default"]
    return replace(cfg, sfm=replace(cfg.sfm, camera=(spec.focal_px, spec.focal_px, spec.width / 2, spec.height / 2)), **kw)


def _measure(eps_dir: Path, gt: np.ndarray, spec: StreetSpec) -> list[dict]:
    """Per Episode: frames, rigid ATE (m), path-length ratio to the truth, per-method scale errors."""
    out = []
    for p in find_episodes([eps_dir]):
        e = read_episode(p)
        x, y, _, _ = e.poses.interpolate(e.frame_stamp_ns, 2.0)
        idx = np.round(e.frame_stamp_ns / 1e9 * spec.fps).astype(int)
        src, dst = np.stack([x, y], 1), gt[idx, 1:3]
        ratio = np.hypot(*np.diff(src, axis=0).T).sum() / np.hypot(*np.diff(dst, axis=0).T).sum()
        errors = {}
        pieces = e.meta.scale.details["pieces"]
        if len(pieces) == 1:  # one model: its true scale is the used one divided by the length ratio
            true_mpu = e.meta.scale.metres_per_unit / ratio
            errors = {m: v / true_mpu - 1 for m, v in pieces[0]["estimates"].items()}
        out.append({"frames": len(x), "ate": align_2d(src, dst)[3], "ratio": ratio, "errors": errors,
                    "t": (e.frame_stamp_ns[0] / 1e9, e.frame_stamp_ns[-1] / 1e9)})
    return out


def street(args, tmp: Path, checks: list) -> None:
    spec = StreetSpec(duration_s=args.seconds)
    gt = write_street_video(tmp / "street.mp4", spec)
    minutes = args.seconds / 60.0
    print(f"street: {args.seconds:.0f} s, {spec.width}x{spec.height} at {spec.fps:.0f} fps, camera {spec.camera_height_m} m "
          f"above the ground, a stop of {spec.stop_for_s:.0f} s and an S-bend")
    for rate in (float(v) for v in args.fps.split(",")):
        t0 = cpu_s()
        extract_frames.run(replace(extract_frames.PRESETS["default"], fps=rate), [tmp / "street.mp4"], tmp / f"f{rate}",
                           progress=False)
        t1 = cpu_s()
        vjson = next((tmp / f"f{rate}").glob("*/video.json"))
        res = reconstruct_sfm.run(_config(spec), [tmp / f"f{rate}"], tmp / f"e{rate}", progress=False)
        t2 = cpu_s()
        # The metric-depth estimate, from true depth maps of every third kept frame (timed apart).
        write_depth_for_frames(spec, vjson, tmp / f"d{rate}" / vjson.parent.name, every=3)
        reconstruct_sfm.run(_config(spec), [tmp / f"f{rate}"], tmp / f"ed{rate}", depth_dir=tmp / f"d{rate}", progress=False)
        eps = _measure(tmp / f"e{rate}", gt, spec)
        with_depth = _measure(tmp / f"ed{rate}", gt, spec)
        kept = res.manifest["stats"]["kept_frames"]
        reg = sum(e["frames"] for e in eps)
        ate = max(e["ate"] for e in eps)
        err_h = max((e["errors"].get("camera_height", 0.0) for e in eps), key=abs)
        err_d = max((e["errors"].get("metric_depth", 0.0) for e in with_depth), key=abs)
        per_min = (t2 - t0) / minutes
        print(f"  {rate:.0f} fps: {reg} of {kept} kept frames registered in {len(eps)} episode(s); ATE (rigid) {ate:.3f} m; "
              f"scale error: ground plane {100 * err_h:+.2f} %, metric depth {100 * err_d:+.2f} %; CPU {per_min:.0f} s per "
              f"minute of video (extract {(t1 - t0) / minutes:.0f}, reconstruct {(t2 - t1) / minutes:.0f})")
        tag = f"street {rate:.0f} fps"
        checks.append((f"ATE rigid, m ({tag})", ate, "< 0.10", ate < 0.10))
        checks.append((f"ground-plane scale error, % ({tag})", 100 * abs(err_h), "< 3", abs(err_h) < 0.03))
        checks.append((f"metric-depth scale error, % ({tag})", 100 * abs(err_d), "no target", None))
        checks.append((f"registered share ({tag})", reg / max(kept, 1), "no target", None))
        if rate == 3.0:
            checks.append(("CPU s per minute of video (street 3 fps)", per_min, "<= 120", per_min <= 120))
            # Intrinsics estimated by COLMAP (SIMPLE_RADIAL) instead of given: the scale follows the focal length.
            cfg = reconstruct_sfm.PRESETS["default"]
            est = reconstruct_sfm.run(cfg, [tmp / f"f{rate}"], tmp / f"ee{rate}", progress=False)
            eps_e = _measure(tmp / f"ee{rate}", gt, spec)
            focal = [read_episode(p).meta.camera.fx for p in find_episodes([tmp / f"ee{rate}"])]
            err_e = max((e["errors"].get("camera_height", 0.0) for e in eps_e), key=abs)
            print(f"  {rate:.0f} fps, intrinsics estimated: focal {', '.join(f'{f:.1f}' for f in focal)} px (true "
                  f"{spec.focal_px:.0f}); ATE (rigid) {max(e['ate'] for e in eps_e):.3f} m; ground-plane scale error "
                  f"{100 * err_e:+.2f} %; accepted {est.manifest['stats']['accepted_share']:.2f} of the kept frames")
            checks.append(("ground-plane scale error, intrinsics estimated, % (3 fps)", 100 * abs(err_e), "no target", None))


def clip(name: str, tmp: Path, checks: list) -> None:
    spec = CLIPS[name]
    gt = write_street_video(tmp / f"{name}.mp4", spec)
    t0 = cpu_s()
    extract_frames.run(extract_frames.PRESETS["default"], [tmp / f"{name}.mp4"], tmp / f"f_{name}", progress=False)
    runs = {"windowed": _config(spec)}
    if name == "long":
        cfg = runs["windowed"]
        runs["per-model"] = replace(cfg, scale=replace(cfg.scale, windowed=False))
    for label, cfg in runs.items():
        t1 = cpu_s()
        res = reconstruct_sfm.run(cfg, [tmp / f"f_{name}"], tmp / f"e_{name}_{label}", progress=False)
        t2 = cpu_s()
        eps = _measure(tmp / f"e_{name}_{label}", gt, spec)
        st = res.manifest["stats"]
        worst = max(e["ate"] for e in eps)
        spans = ", ".join(f"{e['t'][0]:.0f}-{e['t'][1]:.0f} s ({e['ate']:.3f} m, length {100 * (e['ratio'] - 1):+.1f} %)"
                          for e in eps)
        print(f"{name} ({spec.duration_s:.0f} s, {label} scale): {st['accepted_frames']} of {st['kept_frames']} kept frames "
              f"in {len(eps)} accepted segment(s): {spans}; rejected/other: {st['rejected'] or 'none'}; "
              f"CPU {(t2 - t1 + (t1 - t0 if label == 'windowed' else 0)) / (spec.duration_s / 60):.0f} s per minute")
        tag = f"{name}, {label}"
        checks.append((f"share of frames in accepted segments ({tag})", st["accepted_share"], "no target", None))
        checks.append((f"worst ATE of an accepted segment, m ({tag})", worst, "<= 0.3", worst <= 0.3))


KITTI = Path(__file__).resolve().parents[1].parent / "shared" / "corpus" / "video" / "kitti_excerpt_a"
KITTI_K = (707.0912, 707.0912, 601.8873, 183.1104)  # calib.txt P0, in pixels of the 1226x370 images


def kitti(tmp: Path, checks: list) -> None:
    """The real KITTI excerpt: known and estimated intrinsics (see the module docstring)."""
    from socnav_data.episode import read_episode
    from socnav_data.geometry import align_2d

    if not (KITTI / "image_l").is_dir():
        print(f"kitti: skipped, corpus footage missing ({KITTI})")
        return
    truth_xz = np.loadtxt(KITTI / "poses.txt").reshape(-1, 3, 4)[:, [0, 2], 3]  # camera x right, z forward
    truth = float(np.hypot(*np.diff(truth_xz, axis=0).T).sum())
    t0 = cpu_s()
    extract_frames.run(replace(extract_frames.PRESETS["default"], fps=10.0, sequence_fps=10.0), [KITTI / "image_l"],
                       tmp / "f_kitti", progress=False)
    t_extract = cpu_s() - t0
    for label, cam, target in (("intrinsics given", KITTI_K, 0.02), ("intrinsics estimated", None, 0.05)):
        cfg = reconstruct_sfm.with_mover(reconstruct_sfm.PRESETS["default"], "vehicle")
        cfg = replace(cfg, scale=replace(cfg.scale, camera_height_m=1.65), sfm=replace(cfg.sfm, camera=cam))
        t1 = cpu_s()
        out = tmp / f"e_kitti_{label.split()[1]}"
        reconstruct_sfm.run(cfg, [tmp / "f_kitti"], out, progress=False)
        secs = cpu_s() - t1 + t_extract
        ep = read_episode(next(p for p in out.iterdir() if (p / "episode.json").is_file()))
        x, y, _, _ = ep.poses.interpolate(ep.frame_stamp_ns, 1.0)
        est = np.stack([x, y], axis=1)
        k = np.round(ep.frame_stamp_ns / 1e8).astype(int)  # frame numbers at 10 Hz
        _, _, _, ate = align_2d(est, truth_xz[k], with_scale=False)
        err = float(np.hypot(*np.diff(est, axis=0).T).sum()) / float(np.hypot(*np.diff(truth_xz[k], axis=0).T).sum()) - 1
        print(f"kitti ({label}): {len(k)} of 51 frames registered, path {100 * err:+.2f} % against {truth:.2f} m of "
              f"truth, ATE (rigid) {ate:.3f} m, CPU {secs / (5.1 / 60):.0f} s per minute")
        checks.append((f"path-length error, KITTI excerpt ({label})", abs(err), f"< {target}", abs(err) < target))
        checks.append((f"ATE (rigid), m, KITTI excerpt ({label})", ate, "no target", None))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=24.0, help="street video length (>= 20 s for the issue's figures)")
    ap.add_argument("--fps", default="2,3,5", help="sampling rates to measure on the street video, comma-separated")
    ap.add_argument("--clips", default="street,whip,long,kitti", help="which clips: street, whip, long, kitti")
    args = ap.parse_args()
    logging.disable(logging.WARNING)
    tmp = Path(tempfile.mkdtemp(prefix="socnav-bench-video-"))
    checks: list = []
    try:
        for name in args.clips.split(","):
            if name == "kitti":
                kitti(tmp, checks)
            else:
                street(args, tmp, checks) if name == "street" else clip(name, tmp, checks)
        return report(checks, 58, "8.3f")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
