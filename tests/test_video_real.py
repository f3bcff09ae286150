"""D_video on real footage: image sequences, intrinsics in source pixels or by FOV, movers, short clips,
the height check on real ground; and the real KITTI excerpt end to end (slow)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipelines import extract_frames, reconstruct_sfm
from socnav_data.errors import ConfigError, VideoError
from socnav_data.io import video as vio
from socnav_data.video.quality import QualitySpec, check_model
from socnav_data.video.scale import running_spread

from .conftest import CORPUS

KITTI = CORPUS / "video" / "kitti_excerpt_a"
KITTI_K = (707.0912, 707.0912, 601.8873, 183.1104)  # calib.txt P0, pixels of the 1226x370 images


def _images(folder: Path, names: list[str], size=(96, 64)) -> Path:
    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for n in names:
        cv2.imwrite(str(folder / n), (rng.random((size[1], size[0], 3)) * 255).astype(np.uint8))
    return folder


def test_numbered_images_take_their_times_from_the_sequence_rate(tmp_path):
    seq = _images(tmp_path / "seq", [f"{i:06d}.png" for i in range(5)])
    info, files, t, source = vio.probe_sequence(seq, 10.0)
    assert source == "index_at_fps" and list(t) == [0, 100_000_000, 200_000_000, 300_000_000, 400_000_000]
    assert (info.width, info.height, info.fps, info.declared_frames) == (96, 64, 10.0, 5)
    with pytest.raises(VideoError, match="--sequence-fps"):
        vio.probe_sequence(seq, 0.0)


def test_images_named_by_time_keep_their_clock_exactly(tmp_path):
    names = ["1341847980.722988.png", "1341847981.726650.png", "1341847982.730674.png"]
    seq = _images(tmp_path / "tum", names)
    _, files, t, source = vio.probe_sequence(seq, 0.0)
    assert source == "file_name_seconds"
    assert list(t) == [1341847980722988000, 1341847981726650000, 1341847982730674000]  # no float rounding


def test_sequences_need_numeric_names_and_distinct_times(tmp_path):
    bad = _images(tmp_path / "bad", ["a.png", "b.png"])
    with pytest.raises(VideoError, match="must be numbers"):
        vio.probe_sequence(bad, 10.0)
    dup = _images(tmp_path / "dup", ["1.0.png", "1.00.png"])
    with pytest.raises(VideoError, match="not after"):
        vio.probe_sequence(dup, 0.0)


def test_extract_frames_takes_an_image_folder_as_one_input(tmp_path):
    from socnav_data.video.synthetic import StreetSpec, _planes, render_frame, walk_poses

    spec = StreetSpec(duration_s=3.0, fps=10.0, width=320, height=180, focal_px=250.0)
    gt = walk_poses(spec)
    tiles = _planes(spec, float(gt[:, 1].min()), float(gt[:, 1].max()), np.random.default_rng(0))
    seq = tmp_path / "in" / "walk"
    seq.mkdir(parents=True)
    for k, (_, x, y, yaw) in enumerate(gt):
        cv2.imwrite(str(seq / f"{k:06d}.png"), cv2.cvtColor(render_frame(spec, tiles, x, y, yaw), cv2.COLOR_RGB2BGR))
    (seq / "notes.txt").write_text("not an image")
    res = extract_frames.run(replace(extract_frames.PRESETS["default"], fps=5.0, sequence_fps=10.0), [tmp_path / "in"],
                             tmp_path / "frames", progress=False)
    rec = json.loads(next((tmp_path / "frames").glob("*/video.json")).read_text())
    assert res.manifest["stats"]["videos"] == 1 and rec["source"]["kind"] == "image_sequence"
    assert rec["source"]["images"] == 30 and rec["source"]["time_source"] == "index_at_fps"
    assert rec["video"]["fps"] == 10.0 and rec["video"]["width"] == 320
    assert [k["pts_ns"] for k in rec["kept"]][:3] == [0, 200_000_000, 400_000_000]  # 5 Hz samples of the 10 Hz clock


def _rec(width=1226, height=370, fw=640, fh=193):
    return {"video": {"width": width, "height": height, "frame_width": fw, "frame_height": fh}}


def test_intrinsics_given_in_source_pixels_are_brought_to_the_frames():
    cfg = reconstruct_sfm.PRESETS["default"]
    cfg = replace(cfg, sfm=replace(cfg.sfm, camera=KITTI_K))
    out, info = reconstruct_sfm.video_intrinsics(cfg, _rec())
    s = 640 / 1226
    assert out.sfm.camera == pytest.approx((KITTI_K[0] * s, KITTI_K[1] * 193 / 370, KITTI_K[2] * s, KITTI_K[3] * 193 / 370))
    assert info["given_as"].startswith("source pixels") and info["source_params"] == list(KITTI_K)
    frames, info = reconstruct_sfm.video_intrinsics(replace(cfg, intrinsics_at="frames"), _rec())
    assert frames.sfm.camera == KITTI_K and info["given_as"] == "frames pixels"


def test_a_field_of_view_gives_the_focal_and_a_centred_principal_point():
    cfg = replace(reconstruct_sfm.PRESETS["default"], fov_deg=90.0)
    out, info = reconstruct_sfm.video_intrinsics(cfg, _rec(1920, 1080, 640, 360))
    assert out.sfm.camera == pytest.approx((320.0, 320.0, 320.0, 180.0))
    assert "field of view 90" in info["given_as"]
    with pytest.raises(ConfigError, match="below 180"):
        reconstruct_sfm.video_intrinsics(replace(cfg, fov_deg=200.0), _rec())


def test_movers_set_the_speed_checks():
    car = reconstruct_sfm.with_mover(reconstruct_sfm.PRESETS["default"], "vehicle")
    assert car.scale.walking_speed_mps == (2.0, 25.0) and car.quality.max_step_speed_mps == 35.0
    with pytest.raises(ConfigError, match="known: walk, bike, vehicle"):
        reconstruct_sfm.with_mover(car, "boat")


def test_a_short_clip_is_not_a_short_model():
    cfg = reconstruct_sfm.PRESETS["default"]
    assert reconstruct_sfm.min_span_s(cfg, 60.0) == 5.0  # long clips: 5 s models at the least
    assert reconstruct_sfm.min_span_s(cfg, 5.0) == pytest.approx(4.0)  # a 5 s clip keeps a model of 4 s and more


def test_the_height_check_ignores_frame_noise_but_not_a_stretch_at_another_height():
    rng = np.random.default_rng(0)
    noisy = 1.0 + rng.normal(0.0, 0.13, 60)  # a real road: every frame's plane off by ~13 %
    stretch = 1.0 + rng.normal(0.0, 0.02, 60)
    stretch[25:45] *= 0.78  # 20 frames registered at another height (a broken model)
    raw = [float(np.std(h) / np.median(h)) for h in (noisy, stretch)]
    smooth = [running_spread(h, 3) / float(np.median(h)) for h in (noisy, stretch)]
    spec = QualitySpec()
    assert raw[0] > spec.max_height_spread  # the raw spread would reject the sound model ...
    assert smooth[0] < spec.max_height_spread  # ... its running median does not
    assert smooth[1] > spec.max_height_spread  # the broken one is still refused
    xs = np.arange(60) * 0.5
    fails = check_model(xs, np.zeros(60), np.zeros(60), np.arange(60) / 3.0, smooth[1], 0.0, spec, raw[1])
    assert [f.code for f in fails] == ["height_spread"]
    fails = check_model(xs, np.zeros(60), np.zeros(60), np.arange(60) / 3.0, 0.01, 0.0, spec, 0.5)
    assert [f.code for f in fails] == ["height_noise"]  # planes that fit nothing at all


def _kitti_path_error(tmp_path: Path, intrinsics: tuple | None) -> tuple[float, int, dict]:
    from socnav_data.episode import read_episode

    frames = tmp_path / "frames"
    extract_frames.run(replace(extract_frames.PRESETS["default"], fps=10.0, sequence_fps=10.0), [KITTI / "image_l"],
                       frames, progress=False)
    cfg = reconstruct_sfm.with_mover(reconstruct_sfm.PRESETS["default"], "vehicle")
    cfg = replace(cfg, scale=replace(cfg.scale, camera_height_m=1.65), sfm=replace(cfg.sfm, camera=intrinsics))
    out = tmp_path / ("eps_known" if intrinsics else "eps_unknown")
    res = reconstruct_sfm.run(cfg, [frames], out, progress=False)
    assert res.counts["total"] == 1
    ep = read_episode(next(p for p in out.iterdir() if (p / "episode.json").is_file()))
    x, y, _, _ = ep.poses.interpolate(ep.frame_stamp_ns, 1.0)
    length = float(np.hypot(np.diff(x), np.diff(y)).sum())
    gt = np.loadtxt(KITTI / "poses.txt").reshape(-1, 3, 4)[:, [0, 2], 3]  # camera x right, z forward
    truth = float(np.hypot(*np.diff(gt, axis=0).T).sum())
    return length / truth - 1.0, len(ep.frame_stamp_ns), ep.meta.scale.details["intrinsics"]


@pytest.mark.slow
def test_real_kitti_footage_gives_a_metric_path_within_2_percent_known_and_5_unknown(tmp_path):
    if not (KITTI / "image_l").is_dir():
        pytest.skip(f"corpus footage missing: {KITTI}")
    err, frames, intr = _kitti_path_error(tmp_path, KITTI_K)
    assert frames == 51 and abs(err) < 0.02, err
    assert intr["given_as"].startswith("source pixels")
    err_u, frames_u, intr_u = _kitti_path_error(tmp_path, None)
    assert frames_u >= 45 and abs(err_u) < 0.05, err_u
    assert intr_u["given_as"] == "estimated"
    print(f"KITTI excerpt: path length error {100 * err:+.2f} % (intrinsics given), {100 * err_u:+.2f} % (estimated)")
    assert math.isfinite(err)


@pytest.mark.slow
@pytest.mark.parametrize("ground", ["slope", "camber", "kerb", "ramp"])
def test_real_looking_ground_is_accepted_with_a_metric_path(tmp_path, ground):
    """Sloped, cambered, kerbed and ramped streets (synthetic, ground truth known) pass the default checks."""
    from socnav_data.episode import read_episode
    from socnav_data.video.synthetic import StreetSpec, write_street_video

    spec = StreetSpec(duration_s=16.0, stop_at_s=100.0, turn_at_s=6.0, ground=ground, seed=3)
    gt = write_street_video(tmp_path / f"{ground}.mp4", spec)
    frames = tmp_path / "frames"
    extract_frames.run(extract_frames.PRESETS["default"], [tmp_path / f"{ground}.mp4"], frames, progress=False)
    cfg = reconstruct_sfm.PRESETS["default"]
    cfg = replace(cfg, sfm=replace(cfg.sfm, camera=(spec.focal_px, spec.focal_px, spec.width / 2, spec.height / 2)))
    res = reconstruct_sfm.run(cfg, [frames], tmp_path / "eps", progress=False)
    assert res.counts["total"] >= 1
    ep = read_episode(next(p for p in (tmp_path / "eps").iterdir() if (p / "episode.json").is_file()))
    x, y, _, _ = ep.poses.interpolate(ep.frame_stamp_ns, 1.0)
    t = ep.frame_stamp_ns / 1e9  # the video's presentation times: frame k of the truth at k / fps
    i0, i1 = int(round(t[0] * spec.fps)), int(round(t[-1] * spec.fps))
    truth = float(np.hypot(*np.diff(gt[i0 : i1 + 1, 1:3], axis=0).T).sum())
    length = float(np.hypot(np.diff(x), np.diff(y)).sum())
    piece = ep.meta.scale.details["pieces"][0]
    err = 100 * (length / truth - 1)
    print(f"{ground}: {len(ep.frame_stamp_ns)} frames, path {length:.2f} m vs {truth:.2f} m ({err:+.2f} %), "
          f"height spread {piece['height_spread']} (raw {piece['height_noise']})")
    assert abs(length / truth - 1) < 0.03


@pytest.mark.slow
def test_deliberately_broken_models_are_still_refused(tmp_path):
    """A real SfM model of the synthetic street passes; copies of it broken as incremental mapping breaks
    models (a stretch registered at another height, a jump, a stretch collapsed onto one spot) fail."""
    from socnav_data.video.backend import Attempt, get_backend
    from socnav_data.video.scale import fit_ground
    from socnav_data.video.synthetic import StreetSpec, write_street_video

    spec = StreetSpec(duration_s=16.0, stop_at_s=100.0, turn_at_s=6.0, seed=5)
    write_street_video(tmp_path / "s.mp4", spec)
    extract_frames.run(extract_frames.PRESETS["default"], [tmp_path / "s.mp4"], tmp_path / "f", progress=False)
    folder = next((tmp_path / "f").glob("*/video.json")).parent
    rec = json.loads((folder / "video.json").read_text())
    cfg = reconstruct_sfm.PRESETS["default"]
    cfg = replace(cfg, sfm=replace(cfg.sfm, camera=(spec.focal_px, spec.focal_px, spec.width / 2, spec.height / 2)))
    cfg, intr = reconstruct_sfm.video_intrinsics(cfg, rec)
    names = [Path(k["file"]).name for k in rec["kept"]]
    backend = get_backend(cfg.backend, cfg.sfm)
    (model,) = backend.reconstruct(folder / "frames", names, tmp_path / "work", Attempt("incremental", 0))
    v = reconstruct_sfm._Video(rec, folder, cfg, backend, reconstruct_sfm.DepthMaps({}),
                               {Path(k["file"]).name: k["pts_ns"] for k in rec["kept"]}, tmp_path / "w2", intrinsics=intr)
    piece, fails = reconstruct_sfm._evaluate(v, model, "sound", 16.0)
    assert piece is not None and not fails
    K = np.array([[spec.focal_px, 0, spec.width / 2], [0, spec.focal_px, spec.height / 2], [0, 0, 1.0]])
    fit = fit_ground(model, K, spec.height, cfg.scale)
    h = float(np.nanmedian(fit.heights))
    n = len(model.names)
    fwd = model.centres[-1] - model.centres[0]
    fwd /= np.linalg.norm(fwd)

    def broken(change) -> list[str]:
        c = model.centres.copy()
        change(c)
        m = replace(model, centres=c)
        piece, fails = reconstruct_sfm._evaluate(v, m, "broken", 16.0)
        assert piece is None
        return [f.code for f in fails]

    a, b = n // 3, 2 * n // 3

    def lower(c):  # a stretch registered 30 % of the camera height off the ground
        c[a:b] -= 0.3 * h * fit.up

    def jump(c):  # the second half 3 m (model units of it) ahead
        c[n // 2:] += fwd * 3.0 / piece.info["metres_per_unit"]

    def collapse(c):  # ten frames onto one spot
        c[a:a + 10] = c[a]

    codes = {name: broken(fn) for name, fn in (("stretch", lower), ("jump", jump), ("collapse", collapse))}
    print(codes)
    assert "height_spread" in codes["stretch"] or "scale_window_spread" in codes["stretch"]
    assert "speed_outlier" in codes["jump"]
    assert "collapsed_positions" in codes["collapse"]
