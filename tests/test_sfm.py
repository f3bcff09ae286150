"""D_video foundations: the synthetic street video (ground truth) and pycolmap SfM on its extracted frames."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipelines import extract_frames as ef
from socnav_data.io.colmap import SfmError, SfmOptions, reconstruct
from socnav_data.video.synthetic import StreetSpec, camera_pose, walk_poses, write_street_video


def test_street_walk_ground_truth():
    spec = StreetSpec()
    gt = walk_poses(spec)
    assert gt.shape == (int(spec.duration_s * spec.fps), 4)
    speed = np.hypot(np.diff(gt[:, 1]), np.diff(gt[:, 2])) * spec.fps
    t = gt[:-1, 0]
    assert np.allclose(speed[t < spec.stop_at_s - 1.0], spec.speed_mps)
    assert np.all(speed[(t > spec.stop_at_s) & (t < spec.stop_at_s + spec.stop_for_s)] < 1e-9)  # the stop
    assert abs(gt[:, 2]).max() < spec.street_half_width_m - 1.0  # stays in the street
    R, C = camera_pose(0.0, 0.0, np.pi / 2, 1.5)  # facing +y: the optical axis (row 2) is world +y
    np.testing.assert_allclose(R[2], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(R[1], [0, 0, -1], atol=1e-12)  # image y points down
    assert np.allclose(R @ R.T, np.eye(3)) and C[2] == 1.5


def _similarity_ate(C: np.ndarray, G: np.ndarray) -> tuple[float, float]:
    """(ATE RMSE after the best similarity alignment of C onto G, its scale)."""
    mc, mg = C.mean(0), G.mean(0)
    xc, xg = C - mc, G - mg
    u, s, vt = np.linalg.svd(xg.T @ xc / len(C))
    d = np.eye(3)
    d[2, 2] = np.sign(np.linalg.det(u @ vt))
    scale = np.trace(np.diag(s) @ d) / ((xc**2).sum() / len(C))
    aligned = (scale * (u @ d @ vt @ xc.T)).T + mg
    return float(np.sqrt(((aligned - G) ** 2).sum(1).mean())), float(scale)


@pytest.mark.slow
def test_sfm_registers_the_street_video_with_centimetre_error(tmp_path):
    spec = StreetSpec()
    gt = write_street_video(tmp_path / "street.mp4", spec)
    ef.run(ef.PRESETS["default"], [tmp_path / "street.mp4"], tmp_path / "frames", progress=False)
    vdir = next((tmp_path / "frames").glob("*/video.json")).parent
    rec = json.loads((vdir / "video.json").read_text())
    assert rec["counts"]["near_duplicate"] >= 5  # the stop
    names = [Path(k["file"]).name for k in rec["kept"]]
    t_of = {Path(k["file"]).name: k["pts_ns"] / 1e9 for k in rec["kept"]}
    models = reconstruct(vdir / "frames", names, tmp_path / "colmap", SfmOptions(camera=(500.0, 500.0, 320.0, 180.0)))
    m = models[0]
    assert len(m.names) >= 0.95 * len(names) and m.reprojection_error_px < 1.0 and len(m.points_xyz) > 1000
    idx = np.round(np.array([t_of[n] for n in m.names]) * spec.fps).astype(int)
    G = np.column_stack([gt[idx, 1], gt[idx, 2], np.full(len(idx), spec.camera_height_m)])
    ate, _ = _similarity_ate(m.centres, G)
    assert ate < 0.05  # metres, up to an unknown scale: the metric scale is the next step


@pytest.mark.slow
def test_sfm_on_textureless_frames_fails_with_a_reason(tmp_path):
    import cv2

    for i in range(12):
        cv2.imwrite(str(tmp_path / f"{i:06d}.jpg"), np.full((180, 320, 3), 128, np.uint8))
    with pytest.raises(SfmError, match=r"no model with >= 10 of 12 frames registered"):
        reconstruct(tmp_path, [f"{i:06d}.jpg" for i in range(12)], tmp_path / "colmap")


@pytest.mark.slow
def test_video_to_metric_episode_to_shards(tmp_path, capsys):
    """The whole D_video path through the CLI: video -> frames -> SfM -> metric Episode -> validated shards."""
    from cli.main import main
    from socnav_data.episode import find_episodes, read_episode

    spec = StreetSpec()
    gt = write_street_video(tmp_path / "street.mp4", spec)
    assert main(["extract-frames", str(tmp_path / "street.mp4"), "--out", str(tmp_path / "frames"), "-q"]) == 0
    assert main(["reconstruct", str(tmp_path / "frames"), "--out", str(tmp_path / "eps"), "--intrinsics", "500,500,320,180",
                 "--camera-height-m", "1.5", "-q"]) == 0
    (ep,) = [read_episode(p) for p in find_episodes([tmp_path / "eps"])]
    assert ep.meta.family == "video" and ep.meta.scale.method == "camera_height" and ep.meta.source["time_source"] == "pts"
    sc = ep.meta.scale
    assert sc.details["intrinsics"]["source"] == "given" and sc.details["windowed"] is True
    assert 0.09 < sc.uncertainty_rel < 0.12  # the height prior's 10 %, the fit's share, no focal share (given)
    assert [c.method for c in sc.checks] == ["walking_speed"] and sc.checks[0].agrees
    t = ep.frame_stamp_ns / 1e9
    x, y, yaw, ok = ep.poses.interpolate(ep.frame_stamp_ns, 1.5)
    idx = np.round(t * spec.fps).astype(int)
    gx, gy = gt[idx, 1] - gt[idx[0], 1], gt[idx, 2] - gt[idx[0], 2]
    ate = float(np.sqrt(((x - gx) ** 2 + (y - gy) ** 2).mean()))  # no alignment beyond the first pose: metric
    assert ok.all() and ate < 0.10
    path_ratio = np.hypot(np.diff(x), np.diff(y)).sum() / np.hypot(np.diff(gx), np.diff(gy)).sum()
    assert abs(path_ratio - 1) < 0.03  # metric scale within 3 %
    (stop,) = [s for s in ep.meta.tags if s.name == "stationary"]
    assert 7.0 < stop.start_ns / 1e9 < 9.0 and 10.0 < stop.end_ns / 1e9 < 12.0
    assert main(["build-samples", str(tmp_path / "eps"), "--out", str(tmp_path / "samples"), "-q"]) == 0
    assert main(["validate", str(tmp_path / "samples"), "-q"]) == 0
    assert (tmp_path / "eps" / "_trajectories.png").is_file()

    # The same frames scaled by metric depth maps (here the true ones, as a metric-depth model would give).
    from socnav_data.video.synthetic import write_depth_for_frames

    vjson = next((tmp_path / "frames").glob("*/video.json"))
    write_depth_for_frames(spec, vjson, tmp_path / "depth", every=5)
    assert main(["reconstruct", str(tmp_path / "frames"), "--out", str(tmp_path / "eps_d"), "--intrinsics", "500,500,320,180",
                 "--depth", str(tmp_path / "depth"), "--scale-from", "metric_depth", "-q"]) == 0
    (ep_d,) = [read_episode(p) for p in find_episodes([tmp_path / "eps_d"])]
    assert ep_d.meta.scale.method == "metric_depth"
    assert abs(ep_d.meta.scale.metres_per_unit / ep.meta.scale.metres_per_unit - 1) < 0.03


# ---- the audited pipeline: determinism, metric depth, gaps, chunk joins, typed failures ----------------

SHORT = StreetSpec(duration_s=16.0, stop_at_s=6.0, stop_for_s=2.0, turn_at_s=10.0)
K_SHORT = (SHORT.focal_px, SHORT.focal_px, SHORT.width / 2, SHORT.height / 2)


def _cfg(**kw):
    from dataclasses import replace

    from pipelines import reconstruct_sfm as rs

    cfg = rs.PRESETS["default"]
    return replace(cfg, sfm=replace(cfg.sfm, camera=K_SHORT), **kw)


@pytest.fixture(scope="module")
def short_frames(tmp_path_factory):
    root = tmp_path_factory.mktemp("short")
    gt = write_street_video(root / "street.mp4", SHORT)
    ef.run(ef.PRESETS["default"], [root / "street.mp4"], root / "frames", progress=False)
    return root, gt


def _episodes(out):
    from socnav_data.episode import find_episodes, read_episode

    return [read_episode(p) for p in find_episodes([out])]


def _rigid_ate(ep, gt, fps):
    from socnav_data.geometry import align_2d

    x, y, _, ok = ep.poses.interpolate(ep.frame_stamp_ns, 2.0)
    idx = np.round(ep.frame_stamp_ns / 1e9 * fps).astype(int)
    return align_2d(np.stack([x, y], 1), gt[idx, 1:3])[3]


@pytest.mark.slow
def test_reconstruct_twice_gives_identical_bytes(short_frames, tmp_path):
    from pipelines import reconstruct_sfm as rs
    from socnav_data.manifest import tree_digest

    root, _ = short_frames
    a = rs.run(_cfg(), [root / "frames"], tmp_path / "a", progress=False)
    rs.run(_cfg(), [root / "frames"], tmp_path / "b", progress=False)
    assert a.counts["total"] == 1
    assert tree_digest(tmp_path / "a") == tree_digest(tmp_path / "b")


@pytest.mark.slow
def test_metric_depth_sets_the_scale_and_a_wrong_depth_is_rejected(short_frames, tmp_path):
    from pipelines import reconstruct_sfm as rs
    from socnav_data.errors import ScaleDisagreementError
    from socnav_data.video.synthetic import write_depth_for_frames

    root, gt = short_frames
    vjson = next((root / "frames").glob("*/video.json"))
    assert write_depth_for_frames(SHORT, vjson, tmp_path / "depth" / vjson.parent.name, every=4) >= 8
    rs.run(_cfg(primary="metric_depth"), [root / "frames"], tmp_path / "eps", depth_dir=tmp_path / "depth", progress=False)
    (ep,) = _episodes(tmp_path / "eps")
    sc = ep.meta.scale
    assert sc.method == "metric_depth"
    height = [c for c in sc.checks if c.method == "camera_height"][0]
    assert height.agrees and abs(height.metres_per_unit / sc.metres_per_unit - 1) < 0.03
    assert _rigid_ate(ep, gt, SHORT.fps) < 0.10
    manifest = json.loads((tmp_path / "eps" / "_manifest.json").read_text())
    assert manifest["inputs"][0]["depth_maps"] >= 8  # the depth maps are inputs: changing one reruns the stage

    # Depth maps 30 % too deep: the two estimates disagree beyond the 10 % tolerance and the video is refused.
    write_depth_for_frames(SHORT, vjson, tmp_path / "bad" / vjson.parent.name, every=4, scale=1.3)
    with pytest.raises(ScaleDisagreementError, match="scale estimates disagree"):
        rs.run(_cfg(), [root / "frames"], tmp_path / "eps_bad", depth_dir=tmp_path / "bad", progress=False)
    assert not (tmp_path / "eps_bad").exists()


@pytest.mark.slow
def test_models_failing_the_checks_are_retried_then_refused(short_frames, tmp_path):
    from dataclasses import replace

    from pipelines import reconstruct_sfm as rs
    from socnav_data.errors import QualityCheckError

    root, _ = short_frames
    strict = _cfg()
    strict = replace(strict, quality=replace(strict.quality, max_height_spread=0.001))  # no real model is this flat
    tried = r"after 3 attempts \(incremental/seed0, incremental/seed1, global/seed0\)"
    with pytest.raises(QualityCheckError, match=tried + r".*height_spread=1"):
        rs.run(strict, [root / "frames"], tmp_path / "eps", progress=False)
    assert not (tmp_path / "eps").exists()
    # A model that passes is not retried.
    info = rs.reconstruct_video(next((root / "frames").glob("*/video.json")).parent, _cfg(), tmp_path / "unit")
    assert [a["attempt"] for a in info["chunks"][0]["attempts"]] == ["incremental/seed0"]


@pytest.mark.slow
def test_whip_pan_and_textureless_stretch_split_the_walk(tmp_path):
    from pipelines import reconstruct_sfm as rs

    spec = StreetSpec(duration_s=30.0, pans=((12.0, 1.0, 1.6),), blank=((20.0, 3.0),))
    gt = write_street_video(tmp_path / "whip.mp4", spec)
    ef.run(ef.PRESETS["default"], [tmp_path / "whip.mp4"], tmp_path / "frames", progress=False)
    rec = json.loads(next((tmp_path / "frames").glob("*/video.json")).read_text())
    assert rec["counts"]["textureless"] >= 8  # the covered lens: 3 s at 3 fps
    res = rs.run(_cfg(), [tmp_path / "frames"], tmp_path / "eps", progress=False)
    eps = _episodes(tmp_path / "eps")
    assert len(eps) >= 2
    for ep in eps:  # no Episode bridges the blank stretch, and what was accepted is accurate
        t = ep.frame_stamp_ns / 1e9
        assert not (t[0] < 20.0 and t[-1] > 23.0)
        assert _rigid_ate(ep, gt, spec.fps) < 0.3
    assert res.manifest["stats"]["accepted_share"] > 0.8


@pytest.mark.slow
def test_overlapping_chunks_are_joined_on_their_shared_frames(tmp_path):
    from dataclasses import replace

    from pipelines import reconstruct_sfm as rs

    spec = StreetSpec(duration_s=40.0, turn_at_s=24.0)
    gt = write_street_video(tmp_path / "walk.mp4", spec)
    chunked = replace(ef.PRESETS["default"], chunk_s=20.0, overlap_s=8.0)
    ef.run(chunked, [tmp_path / "walk.mp4"], tmp_path / "frames", progress=False)
    rec = json.loads(next((tmp_path / "frames").glob("*/video.json")).read_text())
    assert len(rec["chunks"]) >= 2
    rs.run(_cfg(), [tmp_path / "frames"], tmp_path / "eps", progress=False)
    (ep,) = _episodes(tmp_path / "eps")
    joins = ep.meta.extra["joins"]
    # Every chunk joined (a chunk may also hold two sub-models sharing frames, joined the same way).
    assert len(joins) >= len(rec["chunks"]) - 1 and all(j["rmse_m"] < 0.1 and j["shared"] >= 6 for j in joins)
    assert len(ep.meta.extra["pieces"]) == len(joins) + 1
    assert {p["label"][:3] for p in ep.meta.extra["pieces"]} == {f"c{c['chunk']:02d}" for c in rec["chunks"]}
    assert _rigid_ate(ep, gt, spec.fps) < 0.10
    x, y, _, _ = ep.poses.interpolate(ep.frame_stamp_ns, 2.0)
    idx = np.round(ep.frame_stamp_ns / 1e9 * spec.fps).astype(int)
    ratio = np.hypot(np.diff(x), np.diff(y)).sum() / np.hypot(*np.diff(gt[idx, 1:3], axis=0).T).sum()
    assert abs(ratio - 1) < 0.03


@pytest.mark.slow
def test_a_video_without_texture_fails_with_sfm_failed(tmp_path):
    from pipelines import reconstruct_sfm as rs
    from socnav_data.io.video import write_video

    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (360, 640, 3)).astype(np.uint8)
    import cv2

    # Smooth shading (sharp enough for extract_frames, ~10 SIFT blobs a frame): nothing SfM can hold on to.
    smooth = cv2.normalize(cv2.GaussianBlur(base, (0, 0), 24), None, 0, 255, cv2.NORM_MINMAX)
    frames = (np.roll(smooth, 3 * i, axis=1) for i in range(120))
    write_video(tmp_path / "fog.mp4", frames, 10.0, "mp4v")
    ef.run(ef.PRESETS["default"], [tmp_path / "fog.mp4"], tmp_path / "frames", progress=False)
    with pytest.raises(SfmError, match="too few frames registered"):
        rs.run(_cfg(), [tmp_path / "frames"], tmp_path / "eps", progress=False)


@pytest.mark.slow
def test_a_long_walk_with_u_turns_is_chunked_and_joined_off_the_turns(tmp_path):
    from pipelines import reconstruct_sfm as rs

    spec = StreetSpec(duration_s=84.0, u_turns=(22.0, 52.0), u_turn_s=8.0, street_half_width_m=8.0, start_y_m=-3.6)
    gt = write_street_video(tmp_path / "long.mp4", spec)
    assert abs(gt[-1, 3] - 2 * np.pi) < 1e-6  # two left U-turns: back along the street, then out again
    ef.run(ef.PRESETS["default"], [tmp_path / "long.mp4"], tmp_path / "frames", progress=False)
    rec = json.loads(next((tmp_path / "frames").glob("*/video.json")).read_text())
    assert len(rec["chunks"]) == 2 and rec["counts"].get("scene_cuts", 0) == 0  # a U-turn is not a cut
    # The second chunk starts up to 5 s before its nominal 51 s so that the overlap turns less.
    assert 46.0 <= rec["chunks"][1]["start_ns"] / 1e9 < 51.0
    res = rs.run(_cfg(), [tmp_path / "frames"], tmp_path / "eps", progress=False)
    eps = _episodes(tmp_path / "eps")
    assert res.manifest["stats"]["accepted_share"] > 0.9
    assert all(_rigid_ate(ep, gt, spec.fps) < 0.3 for ep in eps)
    joins = [j for ep in eps for j in ep.meta.extra["joins"]]
    assert any(j["from"].startswith("c00") and j["to"].startswith("c01") for j in joins)  # across the chunks
    for j in joins:  # joined where the walk is straight, never inside a U-turn
        assert not any(t0 + 1.0 < j["at_ns"] / 1e9 < t0 + spec.u_turn_s - 1.0 for t0 in spec.u_turns)


@pytest.mark.slow
def test_estimated_intrinsics_are_estimated_once_per_video(tmp_path):
    from dataclasses import replace

    from pipelines import reconstruct_sfm as rs

    spec = StreetSpec(duration_s=40.0, turn_at_s=24.0)
    gt = write_street_video(tmp_path / "walk.mp4", spec)
    ef.run(replace(ef.PRESETS["default"], chunk_s=20.0, overlap_s=8.0), [tmp_path / "walk.mp4"], tmp_path / "frames",
           progress=False)
    rs.run(rs.PRESETS["default"], [tmp_path / "frames"], tmp_path / "eps", progress=False)  # no --intrinsics
    eps = _episodes(tmp_path / "eps")
    pieces = [p for ep in eps for p in ep.meta.extra["pieces"]]
    # Estimated once, on the chunk that turns most (the bend at 24-28 s), and held for the others.
    (first,) = [p for p in pieces if p["intrinsics"]["source"] == "estimated"]
    assert first["intrinsics"]["model"] == "SIMPLE_RADIAL"
    chunks = json.loads(next((tmp_path / "frames").glob("*/video.json")).read_text())["chunks"]
    bend = [c["chunk"] for c in chunks if c["start_ns"] <= 24e9 and c["end_ns"] >= 28e9]
    assert int(first["label"][1:3]) in bend
    later = [p for p in pieces if p is not first]
    assert later and all(p["intrinsics"]["source"] == f"estimated in {first['label']}" for p in later)
    assert all(p["intrinsics"]["params"] == first["intrinsics"]["params"] for p in later)  # held fixed
    assert abs(first["intrinsics"]["params"][0] / spec.focal_px - 1) < 0.05
    for ep in eps:
        assert ep.meta.scale.uncertainty_rel > 0.12  # the estimated focal widens it (0.10 with given intrinsics)
        assert _rigid_ate(ep, gt, spec.fps) < 0.3
