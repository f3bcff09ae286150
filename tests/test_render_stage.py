"""Stage render_views end to end on a small city: planned trajectories -> rendered sim Episodes -> samples."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pipelines import build_samples, plan_trajectories, render_views
from socnav_data.episode import read_episode
from socnav_data.errors import ConfigError, OutputExistsError, TrajectoryError
from socnav_data.io.shards import read_columns
from socnav_data.manifest import tree_digest
from socnav_data.sim.render import CameraSpec
from socnav_data.sim.synthetic import CitySpec, write_city
from socnav_data.sim.views import PeopleSpec, WalkTiming

SMALL_CITY = CitySpec(blocks_x=2, blocks_y=2, block_m=24.0, street_m=10.0, resolution_m=0.25, seed=3)
CAMERA = CameraSpec(width=64, height=48, hfov_deg=90.0, mount_height_m=1.5)
FAST = replace(render_views.PRESETS["default"], camera=CAMERA, max_trajectories=2,
               timing=WalkTiming(frame_rate_hz=1.0, pose_rate_hz=10.0), people=PeopleSpec(people_per_100m=6.0))


@pytest.fixture(scope="module")
def planned(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("city")
    yml, net = write_city(root / "maps", "city", SMALL_CITY)
    cfg = replace(plan_trajectories.PRESETS["small"], trajectories=3, recoveries=1)
    plan_trajectories.run(cfg, yml, net, root / "plan")
    return yml, root / "plan"


@pytest.fixture(scope="module")
def rendered(planned, tmp_path_factory) -> Path:
    yml, plan = planned
    out = tmp_path_factory.mktemp("render") / "episodes"
    render_views.run(FAST, plan, yml, out, depth=True, progress=False)
    return out


def test_each_trajectory_becomes_a_sim_episode_with_frames_classes_and_depth(rendered):
    manifest = json.loads((rendered / "_manifest.json").read_text())
    assert manifest["stage"] == "render_views" and manifest["counts"]["total"] >= 2
    assert set(manifest["counts"]["by_tag"]) <= {"standard", "recovery"}
    assert (rendered / "_views.png").is_file()
    for f in manifest["files"]:
        ep = read_episode(rendered / f["path"])
        m = ep.meta
        assert m.family == "sim" and m.camera.mount_height_m == 1.5 and (m.camera.width, m.camera.height) == (64, 48)
        assert m.extra["map"]["map_id"] == "city" and m.extra["map"]["frame"] == "poses"
        kind = m.extra["trajectory"]["kind"]
        assert any(t.name == kind for t in m.tags)
        n = len(ep.frame_stamp_ns)
        assert n == f["samples"] and n >= 10
        assert len(list((ep.root / "classes").glob("*.png"))) == n
        depth = np.load(ep.root / "depth" / "000000.npy")
        assert depth.shape == (48, 64) and depth.dtype == np.float32
        assert 0 < depth[-1, 32] < 10  # the ground a few metres ahead of the bottom row
        # Poses walk the planned trajectory, at rest at both ends, at most the cruise speed between.
        p = ep.poses
        v = np.hypot(np.diff(p.x_m), np.diff(p.y_m)) / (np.diff(p.stamp_ns) / 1e9)
        assert v.max() <= FAST.timing.speed_mps + 1e-6 and v[0] < 0.2 and v[-1] < 0.2
        assert p.stamp_ns[0] <= ep.frame_stamp_ns[0] and ep.frame_stamp_ns[-1] <= p.stamp_ns[-1]


def test_samples_of_rendered_episodes_carry_their_map_pose(rendered, tmp_path):
    out = tmp_path / "samples"
    res = build_samples.run(build_samples.PRESETS["small"], [rendered], out, progress=False)
    assert res.counts["total"] > 0 and set(res.counts["by_family"]) == {"sim"}
    shard = next(out.rglob("*.parquet"))
    cols = read_columns(shard, ["episode_id", "anchor_stamp_ns", "map_id", "map_xy_m", "map_yaw_rad"])
    assert set(cols["map_id"]) == {"city"}
    ep = read_episode(rendered / cols["episode_id"][0])
    x, y, yaw, ok = ep.poses.interpolate(np.array([cols["anchor_stamp_ns"][0]]), 0.5)
    assert ok[0] and np.allclose(cols["map_xy_m"][0], [x[0], y[0]], atol=1e-6)
    assert cols["map_yaw_rad"][0] == pytest.approx(float(yaw[0]), abs=1e-6)


def test_same_inputs_give_the_same_bytes_and_a_rerun_is_up_to_date(planned, rendered, tmp_path):
    yml, plan = planned
    again = tmp_path / "again"
    render_views.run(FAST, plan, yml, again, depth=True, progress=False)
    names = sorted(p.name for p in rendered.iterdir() if p.is_dir())
    assert names == sorted(p.name for p in again.iterdir() if p.is_dir())
    assert all(tree_digest(rendered / n) == tree_digest(again / n) for n in names)
    rerun = render_views.run(FAST, plan, yml, again, depth=True, progress=False)
    assert rerun.skipped
    with pytest.raises(OutputExistsError):
        render_views.run(replace(FAST, seed=1), plan, yml, again, depth=True, progress=False)


def test_a_killed_run_reuses_its_finished_trajectories(planned, tmp_path):
    yml, plan = planned
    out = tmp_path / "out"
    first = render_views.run(FAST, plan, yml, out, progress=False)
    # Put one finished unit back into a staging folder, as a run killed after it would leave it.
    chash = first.manifest["config_hash"]
    units = out.parent / f".{out.name}.partial" / "_units" / chash[:16]
    units.mkdir(parents=True)
    ep = first.manifest["files"][0]["path"]
    import shutil

    shutil.copytree(out / ep, units / ep)
    info = {"key": ep, "episode": ep, "kind": "standard", "frames": first.manifest["files"][0]["samples"], "poses": 1,
            "duration_s": 1.0, "path_m": 1.0, "people": 0, "people_seen_max": 0, "dropped": {}, "tags": {}}
    (units / f"{ep}_unit.json").write_text(json.dumps(info))
    shutil.rmtree(out)
    again = render_views.run(FAST, plan, yml, out, progress=False)
    assert again.resumed == 1 and again.counts["total"] == first.counts["total"]


def test_a_scene_the_trajectories_were_not_planned_on_is_refused(planned, tmp_path):
    _, plan = planned
    other, _ = write_city(tmp_path / "other", "other", replace(SMALL_CITY, seed=9))
    with pytest.raises(ConfigError, match="not planned on this map"):
        render_views.run(FAST, plan, other, tmp_path / "out", progress=False)


def test_a_camera_against_a_surface_drops_its_frames_as_inside_geometry(planned, tmp_path):
    yml, plan = planned
    # 10 cm above the ground, looking straight down: every pixel is nearer than 0.2 m.
    cfg = replace(FAST, camera=replace(CAMERA, mount_height_m=0.1, pitch_deg=89.0), max_trajectories=1)
    with pytest.raises(TrajectoryError, match=r"none of \d+ trajectories rendered; first: \[inside_geometry\]"):
        render_views.run(cfg, plan, yml, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists() and not (tmp_path / ".out.partial").exists()


def test_trajectories_leaving_a_smaller_scene_are_skipped_as_outside_scene(planned, tmp_path):
    from socnav_data.io.meshes import export_mesh
    from socnav_data.sim.maps import OccupancyMap
    from socnav_data.sim.scene import scene_from_map

    _, plan = planned
    free = np.ones((40, 40), bool)  # a 10 m x 10 m yard at the city's corner: the trajectories leave it
    yard = export_mesh(tmp_path / "yard.ply", scene_from_map(OccupancyMap("yard", free, 0.25)))
    with pytest.raises(TrajectoryError, match=r"\[outside_scene\].*outside the scene"):
        render_views.run(FAST, plan, yard, tmp_path / "out", progress=False)


def test_the_recorded_intrinsics_are_colmaps_and_the_class_maps_match_the_frames(rendered):
    ep = read_episode(next(p for p in sorted(rendered.iterdir()) if (p / "episode.json").is_file()))
    cam = ep.meta.camera
    # Principal point at the image centre in COLMAP's convention (pixel corners at integers).
    assert (cam.cx, cam.cy) == (32.0, 24.0) and cam.fx == pytest.approx(32.0)  # 90 deg HFOV over 64 px
    import cv2

    ids = cv2.imread(str(ep.root / "classes" / "000000.png"), cv2.IMREAD_UNCHANGED)
    from socnav_data.sim import classes

    assert ids.shape == (48, 64) and ids.dtype == np.uint8
    # A plain occupancy map: free cells are floor, the rest 2.5 m walls (unknown); the top row is sky or wall.
    assert set(np.unique(ids[0])) <= {classes.SKY, classes.BY_NAME["unknown"].id}
    assert ids[-1, 32] == classes.BY_NAME["floor"].id  # the ground below the camera


def test_auto_traversability_labels_of_the_rendered_frames_validate(rendered, tmp_path):
    from pipelines import label_traversability
    from socnav_data.validate import validate

    out = tmp_path / "labels"
    cfg = replace(label_traversability.PRESETS["small"], frame_stride=2)
    res = label_traversability.run(cfg, [rendered], out, progress=False)
    st = res.manifest["stats"]
    assert res.counts["total"] > 10 and st["mask_iou_mean"] > 0.95 and (out / "_polygons.png").is_file()
    report = validate(out, progress=False)
    assert report.ok, report.problems[:5]
    rows = read_columns(next(out.rglob("*.parquet")), ["key", "source_id", "polygon_label", "label_source", "mask_iou"])
    assert set(rows["label_source"]) == {"auto_render"}
    assert all(k.startswith(s) for k, s in zip(rows["key"], rows["source_id"], strict=True))
    assert all(labels for labels in rows["polygon_label"])
    again = label_traversability.run(cfg, [rendered], tmp_path / "again", progress=False)
    assert [f["sha256"] for f in again.manifest["files"]] == [f["sha256"] for f in res.manifest["files"]]


def test_episodes_without_class_maps_are_counted_skips(tmp_path):
    from pipelines import label_traversability
    from socnav_data.errors import NoSamplesError
    from socnav_data.synthetic import make_episode

    make_episode(tmp_path / "eps", "plain", seed=1)
    with pytest.raises(NoSamplesError, match="bad_episode"):
        label_traversability.run(label_traversability.PRESETS["small"], [tmp_path / "eps"], tmp_path / "out", progress=False)


def test_shards_written_before_the_map_columns_still_validate(rendered, tmp_path):
    """The map columns are optional additions to sample.point_goal.v1: older shards lack them and stay valid."""
    import pyarrow.parquet as pq

    from socnav_data.manifest import sha256_file
    from socnav_data.validate import validate

    out = tmp_path / "samples"
    build_samples.run(build_samples.PRESETS["small"], [rendered], out, progress=False)
    manifest = json.loads((out / "_manifest.json").read_text())
    for f in manifest["files"]:
        path = out / f["path"]
        table = pq.read_table(path)
        old = table.drop_columns(["map_id", "map_xy_m", "map_yaw_rad"])
        old = old.replace_schema_metadata(table.schema.metadata)
        pq.write_table(old, path, row_group_size=10)
        f["sha256"], f["bytes"] = sha256_file(path), path.stat().st_size
    (out / "_manifest.json").write_text(json.dumps(manifest))
    report = validate(out, images="none", progress=False)
    assert report.ok, report.problems[:3]


def test_the_real_willow_garage_map_renders_into_valid_episodes_samples_and_labels(tmp_path):
    """A map nobody on this project drew (ROS map_server, the Willow Garage building at 0.1 m)."""
    from pipelines import label_traversability
    from socnav_data.validate import validate

    from .conftest import CORPUS

    willow = CORPUS / "maps" / "willow-2010-02-18-0.10.yaml"
    if not willow.is_file():
        pytest.skip(f"corpus map missing: {willow}")
    plan = tmp_path / "plan"
    plan_trajectories.run(replace(plan_trajectories.PRESETS["small"], trajectories=2, recoveries=1), willow, None, plan)
    res = render_views.run(replace(FAST, max_trajectories=1), plan, willow, tmp_path / "eps", progress=False)
    assert res.counts["total"] >= 1 and res.manifest["stats"]["frames"] > 20 and not res.manifest["skipped"]
    built = build_samples.run(build_samples.PRESETS["small"], [tmp_path / "eps"], tmp_path / "samples", progress=False)
    assert built.counts["total"] > 10 and validate(tmp_path / "samples", progress=False).ok
    labels = label_traversability.run(label_traversability.PRESETS["small"], [tmp_path / "eps"], tmp_path / "labels",
                                      progress=False)
    assert labels.manifest["stats"]["mask_iou_mean"] > 0.9 and validate(tmp_path / "labels", progress=False).ok


def test_a_map_whose_image_changed_after_planning_is_refused(planned, tmp_path):
    import shutil

    yml, plan = planned
    copy = tmp_path / "maps"
    shutil.copytree(yml.parent, copy)
    pgm = copy / "city.pgm"
    data = bytearray(pgm.read_bytes())
    data[-1] ^= 0xFF  # the same YAML, another image: not the map the trajectories were planned on
    pgm.write_bytes(bytes(data))
    with pytest.raises(ConfigError, match="not planned on this map"):
        render_views.run(FAST, plan, copy / "city.yaml", tmp_path / "out", progress=False)
