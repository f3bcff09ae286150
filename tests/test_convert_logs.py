"""convert_logs on bags written at test time with rosbags' writers (ROS1, ROS2 sqlite3, ROS2 MCAP)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cli.main import main
from pipelines import build_samples, convert_logs
from pipelines._stage import config_hash
from socnav_data.episode import find_episodes, read_episode
from socnav_data.errors import (
    ConfigError,
    CorruptLogError,
    EmptyLogError,
    MissingTopicError,
    UnknownMessageTypeError,
    ZeroMotionError,
)
from socnav_data.io.bags import open_log
from socnav_data.io.images import decode_jpeg
from socnav_data.logs.messages import COMPRESSED, ImageSpec, image_jpeg
from socnav_data.logs.presets import PRESET_NAMES, LogPreset, presets
from socnav_data.logs.synthetic_logs import BagSpec, write_bag
from socnav_data.manifest import sha256_text, tree_digest
from socnav_data.synthetic import WalkSpec
from socnav_data.timing import RateSampler
from socnav_data.validate import validate

WALK = WalkSpec(duration_s=24.0, pose_rate_hz=50.0, frame_rate_hz=10.0, stop_at_s=6.0, turn_at_s=13.0)


def spec(**kw) -> BagSpec:
    return BagSpec(walk=kw.pop("walk", WALK), **kw)


def bag_path(root: Path, name: str, kind: str) -> Path:
    return root / (f"{name}.bag" if kind == "ros1" else name)


def convert(paths, cfg: LogPreset, out: Path, **kw):
    return convert_logs.run(cfg, [Path(p) for p in paths], out, progress=False, **kw)


def episodes(out: Path):
    return [read_episode(p) for p in find_episodes([out])]


@pytest.fixture(scope="module")
def spot_bag(tmp_path_factory) -> Path:
    return write_bag(tmp_path_factory.mktemp("bags") / "spot.bag", spec())


def test_every_named_preset_loads():
    assert set(PRESET_NAMES) == set(presets())
    assert presets()["sacson"].pose_topics == ("/odometry",)
    assert presets()["scand_jackal"].pose_topics[0] == "/jackal_velocity_controller/odom"


@pytest.mark.parametrize("kind,layout,preset", [
    ("ros1", "scand_spot", "scand_spot"), ("ros2", "scand_spot", "scand_spot"), ("mcap", "scand_spot", "scand_spot"),
    ("ros1", "scand_jackal", "scand_jackal"), ("ros1", "sacson", "sacson"), ("ros2", "sacson", "sacson"),
])
def test_layouts_and_storage_formats(tmp_path, kind, layout, preset):
    bag = write_bag(bag_path(tmp_path, "b", kind), spec(kind=kind, layout=layout))
    res = convert([bag], presets()[preset], tmp_path / "out", preset=preset)
    (ep,) = episodes(tmp_path / "out")
    odom, image = {"scand_spot": ("/odom", "/image_raw/compressed"),
                   "scand_jackal": ("/jackal_velocity_controller/odom", "/camera/rgb/image_raw/compressed"),
                   "sacson": ("/odometry", "/fisheye_image/compressed")}[layout]
    assert ep.meta.source["streams"]["pose"] == odom and ep.meta.source["streams"]["image"] == image
    assert ep.meta.family == "real" and ep.meta.dataset == presets()[preset].dataset
    assert ep.meta.source["time_source"] == "header"
    # 4 Hz from a 10 Hz camera over 24 s: about 96 frames, each at its own header stamp.
    assert 90 <= len(ep.frame_stamp_ns) <= 97
    assert np.all(np.abs(np.diff(ep.frame_stamp_ns) / 1e9 - 0.25) <= 0.051)
    assert res.manifest["stats"]["dropped"]["rate"] == res.manifest["stats"]["seen"]["images_seen"] - len(ep.frame_stamp_ns)
    assert ep.meta.camera.fx == pytest.approx(0.8 * WALK.width)  # from CameraInfo
    assert ep.meta.camera.model == ("fisheye" if layout == "sacson" else "pinhole")
    # Poses are the odometry stream itself (50 Hz), at header stamps.
    assert len(ep.poses) > 1000


def test_passthrough_keeps_jpeg_bytes(tmp_path, spot_bag):
    convert([spot_bag], presets()["scand_spot"], tmp_path / "out")
    (ep,) = episodes(tmp_path / "out")
    originals = {}
    with open_log(spot_bag) as log:
        for m in log.messages(["/image_raw/compressed"]):
            originals[m.msg.header.stamp.sec * 10**9 + m.msg.header.stamp.nanosec] = m.msg.data.tobytes()
    for i, stamp in enumerate(ep.frame_stamp_ns[:10]):
        assert ep.frame_bytes(i) == originals[int(stamp)]
    assert ep.meta.extra["images_reencoded"] is False


def test_resize_reencodes_and_carries_intrinsics(tmp_path, spot_bag):
    cfg = replace(presets()["scand_spot"], image_width=160, image_height=120)
    convert([spot_bag], cfg, tmp_path / "out")
    (ep,) = episodes(tmp_path / "out")
    assert decode_jpeg(ep.frame_bytes(0)).shape == (120, 160, 3)
    cam = ep.meta.camera
    assert (cam.width, cam.height) == (160, 120)
    # 224x160 centre-cropped to 4:3 (213x160, x0=5), then scaled by 160/213 (pixel centres at integers).
    s = 160 / 213
    assert cam.fx == pytest.approx(179.2 * s) and cam.cx == pytest.approx((112 - 5 + 0.5) * s - 0.5)
    assert cam.fy == pytest.approx(179.2 * 120 / 160) and cam.cy == pytest.approx((80 + 0.5) * 120 / 160 - 0.5)
    assert ep.meta.extra["images_reencoded"] is True


@pytest.mark.parametrize("fmt", ["jpeg", "jpg", "rgb8; jpeg compressed bgr8", "png"])
def test_compressed_formats(tmp_path, fmt):
    image = "png" if fmt == "png" else "jpeg"
    bag = write_bag(tmp_path / "b.bag", spec(image=image, jpeg_format=fmt, walk=replace(WALK, duration_s=8.0)))
    with open_log(bag) as log:
        m = next(log.messages(["/image_raw/compressed"]))
    data, reencoded = image_jpeg(m.msg, COMPRESSED, ImageSpec())
    assert data[:2] == b"\xff\xd8" and reencoded == (fmt == "png")
    assert decode_jpeg(data).shape == (WALK.height, WALK.width, 3)


@pytest.mark.parametrize("enc", ["rgb8", "bgr8", "mono8", "bgra8", "rgba8"])
def test_raw_image_encodings_keep_colours(tmp_path, enc):
    w = replace(WALK, duration_s=8.0)
    raw = write_bag(tmp_path / "raw.bag", spec(layout="generic", image=enc, walk=w))
    ref = write_bag(tmp_path / "ref.bag", spec(layout="generic", image="png", walk=w))
    cfg = replace(presets()["generic"], rate_hz=0.0, min_segment_s=1.0)
    with open_log(raw) as a, open_log(ref) as b:
        ma = next(a.messages(["/robot/camera/image_raw"]))
        mb = next(b.messages(["/robot/camera/image_raw"]))
    got = decode_jpeg(image_jpeg(ma.msg, ma.msgtype, ImageSpec(jpeg_quality=95))[0]).astype(int)
    want = decode_jpeg(image_jpeg(mb.msg, mb.msgtype, ImageSpec(jpeg_quality=95))[0]).astype(int)
    if enc == "mono8":
        want = np.repeat(want.mean(axis=2, keepdims=True), 3, axis=2)
    assert np.abs(got - want).mean() < 4.0  # same picture, same channel order (JPEG noise only)
    convert([raw], cfg, tmp_path / "out")
    assert len(episodes(tmp_path / "out")[0].frame_stamp_ns) >= 70


def test_unsupported_encoding_is_a_typed_error(tmp_path):
    bag = write_bag(tmp_path / "b.bag", spec(layout="generic", image="16UC1", walk=replace(WALK, duration_s=8.0)))
    with pytest.raises(UnknownMessageTypeError, match=r"b\.bag.*encoding.*16UC1.*supported: rgb8"):
        convert([bag], presets()["generic"], tmp_path / "out")


def test_zero_header_stamps_fall_back_to_record_time(tmp_path):
    bag = write_bag(tmp_path / "b.bag", spec(zero_image_stamps=True))
    convert([bag], presets()["scand_spot"], tmp_path / "out")
    (ep,) = episodes(tmp_path / "out")
    assert ep.meta.source["time_source"] == "record"
    assert "zero header stamps on image" in ep.meta.extra["time_fallback"]
    assert ep.frame_stamp_ns[0] > 1e18  # the recorder's epoch clock, for poses and frames alike
    assert ep.poses.stamp_ns[0] > 1e18


def test_simulated_clock_near_zero(tmp_path):
    # Header stamps run on a sim clock that starts near zero while the recorder used wall time.
    bag = write_bag(tmp_path / "b.bag", spec(header_offset_s=-1_700_000_000 + 12.0))
    convert([bag], presets()["scand_spot"], tmp_path / "out")
    (ep,) = episodes(tmp_path / "out")
    assert ep.meta.source["time_source"] == "header"
    assert 10e9 < ep.poses.stamp_ns[0] < 20e9 and 10e9 < ep.frame_stamp_ns[0] < 40e9


def test_stops_are_kept_and_tagged(tmp_path, spot_bag):
    convert([spot_bag], presets()["scand_spot"], tmp_path / "out")
    (ep,) = episodes(tmp_path / "out")
    (stop,) = [t for t in ep.meta.tags if t.name == "stationary"]
    t0 = ep.poses.stamp_ns[0]
    assert 5.5 < (stop.start_ns - t0) / 1e9 < 7.0 and 9.0 < (stop.end_ns - t0) / 1e9 < 11.0
    assert (ep.poses.stamp_ns[-1] - t0) / 1e9 > 23.0  # one Episode, not cut at the stop


def test_sustained_reversing_splits_and_is_counted(tmp_path):
    bag = write_bag(tmp_path / "b.bag", spec(reverse_at_s=14.0, reverse_for_s=3.0, walk=replace(WALK, duration_s=30.0)))
    res = convert([bag], presets()["scand_spot"], tmp_path / "out")
    eps = episodes(tmp_path / "out")
    assert len(eps) == 2
    assert res.manifest["stats"]["dropped"]["reversing"] > 100  # ~3 s of 50 Hz odometry
    gap = (eps[1].poses.stamp_ns[0] - eps[0].poses.stamp_ns[-1]) / 1e9
    assert 2.0 < gap < 3.5
    f = {x["name"]: x for x in eps[0].meta.filters}
    assert f["reversing"]["dropped"] > 100 and f["reversing"]["params"]["reverse_min_s"] == 1.5


def test_odometry_hole_and_pose_jump_split(tmp_path):
    bag = write_bag(tmp_path / "b.bag", spec(odom_hole=(8.0, 9.5), jump_at_s=17.0, walk=replace(WALK, duration_s=30.0)))
    res = convert([bag], presets()["scand_spot"], tmp_path / "out")
    seen = res.manifest["stats"]["seen"]
    assert seen["split_gap"] == 1 and seen["split_pose_jump"] == 1
    eps = episodes(tmp_path / "out")
    assert len(eps) == 3
    for ep in eps:
        assert np.max(np.hypot(np.diff(ep.poses.x_m), np.diff(ep.poses.y_m))) < 0.2
    # Frames inside the hole have no pose near them: dropped with that reason.
    assert res.manifest["stats"]["dropped"]["no_pose_near"] >= 3


def test_corrupt_frame_is_dropped_not_fatal(tmp_path):
    bag = write_bag(tmp_path / "b.bag", spec(corrupt_frame=40))
    res = convert([bag], replace(presets()["scand_spot"], rate_hz=0.0), tmp_path / "out")
    assert res.manifest["stats"]["dropped"]["bad_image"] == 1
    (ep,) = episodes(tmp_path / "out")
    assert len(ep.frame_stamp_ns) == res.manifest["stats"]["seen"]["images_seen"] - 1


def test_rate_sampler_picks_nearest_image_per_tick():
    s = RateSampler(4.0)
    got = [st for t in range(0, 2_000_000_000, 100_000_000) for st, _ in s.offer(t, None)]
    assert got == [0, 200_000_000, 500_000_000, 700_000_000, 1_000_000_000, 1_200_000_000, 1_500_000_000, 1_700_000_000]
    s = RateSampler(4.0)  # a hole: ticks inside it are skipped, the clock restarts after it
    got = [st for t in (0, 250, 500, 3000, 3250) for st, _ in s.offer(t * 1_000_000, None)]
    assert got == [0, 250_000_000, 500_000_000, 3_000_000_000, 3_250_000_000]
    assert [st for t in range(5) for st, _ in RateSampler(0).offer(t, None)] == [0, 1, 2, 3, 4]


def test_discovery_by_type_and_ambiguity(tmp_path):
    bag = write_bag(tmp_path / "b.bag", spec(layout="generic"))
    convert([bag], presets()["generic"], tmp_path / "out")
    (ep,) = episodes(tmp_path / "out")
    assert ep.meta.source["streams"]["pose"] == "/robot/odom"
    two = write_bag(tmp_path / "two.bag", spec(extra_image_topic="/rear/image/compressed", walk=replace(WALK, duration_s=8.0)))
    cfg = replace(presets()["generic"], image_topics=())
    with pytest.raises(MissingTopicError, match=r"2 candidate image topics.*/image_raw/compressed.*/rear/image/compressed"):
        convert([two], cfg, tmp_path / "out2")
    convert([two], replace(cfg, image_topics=("/rear/image/compressed",)), tmp_path / "out3")
    assert episodes(tmp_path / "out3")[0].meta.source["streams"]["image"] == "/rear/image/compressed"


def test_listed_topic_of_wrong_type(tmp_path, spot_bag):
    cfg = replace(presets()["scand_spot"], image_topics=("/odom",))
    with pytest.raises(UnknownMessageTypeError, match=r"\[/odom\].*image topic has type nav_msgs/msg/Odometry"):
        convert([spot_bag], cfg, tmp_path / "out")


def test_zero_motion_recording(tmp_path):
    bag = write_bag(tmp_path / "still.bag", spec(walk=replace(WALK, speed_mps=0.0, duration_s=10.0)))
    with pytest.raises(ZeroMotionError, match=r"still\.bag \[/odom\]: the poses move 0\.00 m"):
        convert([bag], presets()["scand_spot"], tmp_path / "out")


def test_truncated_corrupt_and_empty_logs(tmp_path, spot_bag):
    data = spot_bag.read_bytes()
    (tmp_path / "trunc.bag").write_bytes(data[: len(data) // 2])
    (tmp_path / "empty.bag").write_bytes(b"")
    (tmp_path / "junk.bag").write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 40)
    with pytest.raises(CorruptLogError, match=r"trunc\.bag: cannot open as ros1"):
        convert([tmp_path / "trunc.bag"], presets()["scand_spot"], tmp_path / "o1")
    with pytest.raises(EmptyLogError, match=r"empty\.bag: file is empty"):
        convert([tmp_path / "empty.bag"], presets()["scand_spot"], tmp_path / "o2")
    with pytest.raises(CorruptLogError, match=r"junk\.bag"):
        convert([tmp_path / "junk.bag"], presets()["scand_spot"], tmp_path / "o3")


def test_truncated_mcap_is_salvaged_and_flagged(tmp_path):
    folder = write_bag(tmp_path / "m", spec(kind="mcap"))
    (mcap_file,) = folder.glob("*.mcap")
    data = mcap_file.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) * 2 // 3])
    with open_log(tmp_path / "cut.mcap") as log:
        assert log.backend == "mcap"
        n = sum(1 for _ in log.messages(list(log.topics)))
        assert n > 100 and "readable part ends" in log.truncated
    res = convert([tmp_path / "cut.mcap"], presets()["scand_spot"], tmp_path / "out")
    (ep,) = episodes(tmp_path / "out")
    assert "readable part ends" in ep.meta.extra["truncated"] and ep.meta.extra["backend"] == "mcap"
    assert res.manifest["stats"]["seen"]["truncated_log"] == 1


def test_multi_input_run_isolates_failures(tmp_path, spot_bag):
    data = spot_bag.read_bytes()
    (tmp_path / "bad.bag").write_bytes(data[: len(data) // 3])
    odom_only = write_bag(tmp_path / "noimg.bag", spec(camera=False, walk=replace(WALK, duration_s=8.0)))
    cfg = replace(presets()["scand_spot"], image_topics=("/image_raw/compressed",), pose_topics=("/odom",))
    res = convert([spot_bag, tmp_path / "bad.bag", odom_only, tmp_path / "nothing.bag"], cfg, tmp_path / "out")
    codes = {s["item"]: s["code"] for s in res.manifest["skipped"]}
    assert codes == {"bad.bag": "corrupt_log", "noimg.bag": "missing_topic", "nothing.bag": "missing_input"}
    assert len(episodes(tmp_path / "out")) == 1
    assert all(str(tmp_path) not in s["reason"] for s in res.manifest["skipped"])  # no absolute paths


def test_cli_convert_logs(tmp_path, spot_bag, capsys):
    assert main(["convert-logs", str(spot_bag), "--out", str(tmp_path / "out"), "--preset", "scand_spot", "-q"]) == 0
    assert "convert_logs: inputs=1 episodes=1" in capsys.readouterr().out
    # Topics asked for by name and absent: an error naming them (issue 10: not a silent fallback) ...
    assert main(["convert-logs", str(spot_bag), "--out", str(tmp_path / "o2"), "--set", "image_topics=/nope/compressed,/cam",
                 "-q"]) == 1
    err = capsys.readouterr().err
    assert "none of the requested image topics (/nope/compressed, /cam)" in err and "discover_image_topics=true" in err
    # ... unless discovery is asked for too: it finds the only camera.
    assert main(["convert-logs", str(spot_bag), "--out", str(tmp_path / "o2"), "--set", "image_topics=/nope/compressed,/cam",
                 "--set", "discover_image_topics=true", "-q"]) == 0
    capsys.readouterr()
    # Naming one role's topic leaves the other role's discovery alone: sacson lists /odometry, the bag has /odom.
    assert main(["convert-logs", str(spot_bag), "--out", str(tmp_path / "o4"), "--preset", "sacson",
                 "--set", "image_topics=/image_raw/compressed", "-q"]) == 0
    assert main(["convert-logs", str(spot_bag), "--out", str(tmp_path / "o5"), "--preset", "sacson",
                 "--set", "pose_topics=/odometry", "--set", "image_topics=/image_raw/compressed", "-q"]) == 1
    assert "none of the requested pose topics (/odometry)" in capsys.readouterr().err
    assert main(["convert-logs", str(spot_bag), "--out", str(tmp_path / "o3"), "--preset", "nope"]) == ConfigError.exit_code
    assert "unknown preset 'nope'" in capsys.readouterr().err
    assert main(["convert-logs", "x.bag", "--out", "y", "--preset", "sacson", "--show-config", "--set", "rate_hz=2",
                 "--set", "image_topics=/a,/b"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["rate_hz"] == 2.0 and shown["image_topics"] == ["/a", "/b"] and shown["dataset"] == "sacson"


def test_deterministic_and_resumable(tmp_path, spot_bag):
    other = write_bag(tmp_path / "other.bag", spec(seed=4))
    cfg = presets()["scand_spot"]
    convert([spot_bag, other], cfg, tmp_path / "a")
    convert([spot_bag, other], cfg, tmp_path / "b", workers=2)
    assert tree_digest(tmp_path / "a") == tree_digest(tmp_path / "b")
    assert convert([spot_bag, other], cfg, tmp_path / "a").skipped
    with pytest.raises(Exception, match="built with other config"):
        convert([spot_bag, other], replace(cfg, rate_hz=2.0), tmp_path / "a")
    # A run killed after one input leaves that unit in .partial; the rerun reuses it, same bytes.
    units = tmp_path / ".d.partial" / "_units" / config_hash(cfg)[:16]
    convert_logs.convert_one(convert_logs.LogInput("bag", spot_bag), cfg, units)  # hashes while it reads
    killed = units / f".{sha256_text(str(other.resolve()))[:16]}.tmp"  # the other unit, killed mid-write
    (killed / "_spool").mkdir(parents=True)
    (killed / "_spool" / "00000000.jpg").write_bytes(b"half")
    res = convert([spot_bag, other], cfg, tmp_path / "d")
    assert res.resumed == 1 and tree_digest(tmp_path / "d") == tree_digest(tmp_path / "a")
    assert not (tmp_path / ".d.partial").exists()


def test_episodes_flow_into_shards(tmp_path, spot_bag):
    other = write_bag(tmp_path / "other.bag", spec(seed=5, layout="scand_jackal"))
    convert([spot_bag], presets()["scand_spot"], tmp_path / "eps")
    convert([other], presets()["scand_jackal"], tmp_path / "eps2")
    res = build_samples.run(build_samples.PRESETS["small"], [tmp_path / "eps", tmp_path / "eps2"], tmp_path / "samples",
                            progress=False)
    assert res.counts["by_family"] == {"real": res.counts["total"]} and res.counts["total"] > 30
    assert res.counts["by_tag"].get("stationary", 0) > 0
    assert validate(tmp_path / "samples", progress=False).ok


def test_pose_from_tf_requested_without_tf(tmp_path, spot_bag):
    with pytest.raises(MissingTopicError, match=r"spot\.bag \[pose\]: no pose topic.*no /tf.*the log holds: /camera_info"):
        convert([spot_bag], replace(presets()["scand_spot"], pose_source="tf"), tmp_path / "out")


@pytest.mark.slow
def test_every_source_kind_end_to_end_through_the_cli(tmp_path, capsys):
    from socnav_data.logs.synthetic_logs import write_citywalker, write_recon

    src = tmp_path / "logs"
    src.mkdir()
    long = replace(WALK, duration_s=60.0)
    write_bag(src / "a.bag", spec(walk=long, reverse_at_s=30.0))
    write_bag(src / "b_ros2", spec(kind="ros2", seed=2, walk=long))
    write_bag(src / "c_mcap", spec(kind="mcap", seed=3, walk=long, image="rgb8"))
    write_recon(src / "d.hdf5", seed=4, duration_s=60.0, collision_at=(90,))
    write_citywalker(src / "cw", 0, seed=5, duration_s=60.0)
    (src / "broken.bag").write_bytes(b"#ROSBAG V2.0\n")
    out = tmp_path / "eps"
    assert main(["convert-logs", str(src / "a.bag"), str(src / "b_ros2"), str(src / "c_mcap"), str(src / "broken.bag"),
                 "--preset", "scand_spot", "--out", str(out / "scand"), "--workers", "2", "-q"]) == 0
    err = capsys.readouterr().err
    assert "skipped broken.bag [corrupt_log]" in err
    assert main(["convert-logs", str(src / "d.hdf5"), "--preset", "recon", "--out", str(out / "recon"), "-q"]) == 0
    assert main(["convert-logs", str(src / "cw"), "--preset", "citywalker_teleop", "--out", str(out / "cw"), "-q"]) == 0
    eps = episodes(out)
    assert {e.meta.dataset for e in eps} == {"scand", "recon", "citywalker"} and len(eps) >= 6
    assert main(["build-samples", str(out), "--out", str(tmp_path / "samples"), "--workers", "2", "-q"]) == 0
    assert main(["validate", str(tmp_path / "samples"), "-q"]) == 0
    assert "validate: ok" in capsys.readouterr().out


@pytest.mark.parametrize("kind", ["ros1", "ros2", "mcap"])
def test_wire_readers_agree_with_rosbags(tmp_path, kind):
    from socnav_data.logs.messages import IMAGE_TYPES, POSE_TYPES, image_stamp_ns, pose_of
    from socnav_data.logs.wire import compressed_image_fields, header_stamp_ns, pose_fields

    bag = write_bag(bag_path(tmp_path, "b", kind), spec(kind=kind, walk=replace(WALK, duration_s=6.0)))
    checked = 0
    with open_log(bag) as log:
        topics = [t.name for t in log.topics.values() if t.msgtype in POSE_TYPES + IMAGE_TYPES]
        for raw in log.raw_messages(topics):
            msg = log.decode(raw)
            if raw.msgtype in POSE_TYPES:
                fast, full = pose_fields(raw.data, raw.msgtype, log.cdr), pose_of(msg, raw.msgtype)
                assert fast[0] == full[0] and np.allclose(fast[1:], full[1:], atol=1e-12)
            else:
                assert header_stamp_ns(raw.data, log.cdr) == image_stamp_ns(msg)
                fmt, data = compressed_image_fields(raw.data, log.cdr)
                assert fmt == msg.format and bytes(data) == msg.data.tobytes()
            checked += 1
    assert checked > 300
    assert pose_fields(b"\x00\x00\x00\x00" + bytes(40), "nav_msgs/msg/Odometry", True) is None  # big-endian CDR: decline


def test_conversion_draws_its_trajectories(tmp_path, spot_bag, capsys):
    other = write_bag(tmp_path / "other.bag", spec(seed=6, reverse_at_s=12.0))
    convert([spot_bag, other], presets()["scand_spot"], tmp_path / "out")
    img = decode_jpeg((tmp_path / "out" / "_trajectories.png").read_bytes())
    assert img.shape == (394, 720, 3)  # two recordings side by side: 34 px label + 360 px panel each
    assert (img[34:, 360:] != 255).any(axis=2).sum() > 500  # the second panel is drawn on, not blank
    assert main(["preview", str(tmp_path / "out"), "--out", str(tmp_path / "p.png"), "--n", "1"]) == 0
    assert decode_jpeg((tmp_path / "p.png").read_bytes()).shape == (394, 360, 3)
    assert "preview: 3 episodes" in capsys.readouterr().out


@pytest.mark.parametrize("kind", ["ros1", "ros2"])
@pytest.mark.parametrize("pose_type", ["pose_stamped", "pose_cov", "tf"])
def test_pose_message_types_give_the_same_trajectory(tmp_path, kind, pose_type):
    w = replace(WALK, duration_s=12.0)
    ref = write_bag(bag_path(tmp_path, "ref", kind), spec(kind=kind, walk=w))
    bag = write_bag(bag_path(tmp_path, "b", kind), spec(kind=kind, walk=w, pose_type=pose_type))
    convert([ref], presets()["generic"], tmp_path / "ref_out")
    convert([bag], presets()["generic"], tmp_path / "out")
    (want,), (got,) = episodes(tmp_path / "ref_out"), episodes(tmp_path / "out")
    expected_stream = "tf:odom->base_footprint->base_link" if pose_type == "tf" else "/robot_pose"
    assert got.meta.source["streams"]["pose"] == expected_stream
    x, y, yaw, ok = got.poses.interpolate(want.poses.stamp_ns[5:-5], 0.5)
    assert ok.all()
    # base_link is the same point in every layout (the TF one composes odom->base_footprint with a static offset).
    assert np.max(np.hypot(x - want.poses.x_m[5:-5], y - want.poses.y_m[5:-5])) < 1e-6
    assert np.max(np.abs(np.angle(np.exp(1j * (yaw - want.poses.yaw_rad[5:-5]))))) < 1e-6
    assert len(got.frame_stamp_ns) == len(want.frame_stamp_ns)


@pytest.mark.parametrize("kind", ["ros1", "ros2"])
def test_bag_without_messages_is_empty(tmp_path, kind):
    from socnav_data.io.bags import BagWriter

    with BagWriter(bag_path(tmp_path, "e", kind), kind) as bw:
        bw.add_topic("/odom", "nav_msgs/msg/Odometry")
    with pytest.raises(EmptyLogError, match=r"e(\.bag)?: holds no messages"):
        convert([bag_path(tmp_path, "e", kind)], presets()["generic"], tmp_path / "out")


def test_a_few_unstamped_frames_on_a_sim_clock_are_dropped_not_used(tmp_path):
    bag = write_bag(tmp_path / "b.bag", spec(header_offset_s=-1_700_000_000 + 5.0, zero_stamp_images=3))
    res = convert([bag], replace(presets()["scand_spot"], rate_hz=0.0), tmp_path / "out")
    (ep,) = episodes(tmp_path / "out")
    assert ep.meta.source["time_source"] == "header" and ep.frame_stamp_ns[0] < 100e9  # the sim clock
    assert res.manifest["stats"]["dropped"]["zero_stamp_image"] == 3
    assert len(ep.frame_stamp_ns) == res.manifest["stats"]["seen"]["images_seen"] - 3


def test_tf_poses_follow_the_record_time_fallback(tmp_path):
    # Header clock 5 s behind the recorder; frames unstamped: everything must move to receive time.
    w = replace(WALK, duration_s=16.0)
    ref = write_bag(tmp_path / "ref.bag", spec(walk=w, zero_image_stamps=True, header_offset_s=-5.0))
    bag = write_bag(tmp_path / "tf.bag", spec(walk=w, zero_image_stamps=True, header_offset_s=-5.0, pose_type="tf"))
    r1 = convert([ref], presets()["generic"], tmp_path / "ref_out")
    r2 = convert([bag], presets()["generic"], tmp_path / "out")
    (want,), (got,) = episodes(tmp_path / "ref_out"), episodes(tmp_path / "out")
    assert got.meta.source["time_source"] == "record" and got.meta.source["streams"]["pose"].startswith("tf:")
    assert "outside_pose_range" not in r2.manifest["stats"]["dropped"]
    assert len(got.frame_stamp_ns) == len(want.frame_stamp_ns) == r1.manifest["stats"]["frames"]
    x, y, _, ok = got.poses.interpolate(want.poses.stamp_ns[5:-5], 0.5)
    assert ok.all() and np.max(np.hypot(x - want.poses.x_m[5:-5], y - want.poses.y_m[5:-5])) < 1e-6


def test_rate_sampler_does_not_reach_back_across_a_hole():
    s = RateSampler(4.0)
    got = [st for t in (0, 25, 750, 1000) for st, _ in s.offer(t * 1_000_000, None)]
    assert got == [0, 750_000_000, 1_000_000_000]


def test_stale_episodes_of_a_killed_run_are_not_committed(tmp_path, spot_bag):
    staging = tmp_path / ".out.partial"
    (staging / "scand_other-12345678_s000").mkdir(parents=True)  # collected by a killed run with other inputs
    (staging / "scand_other-12345678_s000" / "episode.json").write_text("{}")
    res = convert([spot_bag], presets()["scand_spot"], tmp_path / "out")
    assert sorted(p.name for p in (tmp_path / "out").iterdir() if p.is_dir()) == [f["path"] for f in res.manifest["files"]]
    assert not staging.exists()


def test_failed_runs_leave_nothing_behind(tmp_path):
    (tmp_path / "junk.bag").write_bytes(b"#ROSBAG V2.0\n" + bytes(500))
    with pytest.raises(CorruptLogError):
        convert([tmp_path / "junk.bag"], presets()["generic"], tmp_path / "out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["junk.bag"]


def test_one_log_under_two_names_is_converted_once(tmp_path, spot_bag):
    (tmp_path / "x").mkdir()
    copy = tmp_path / "x" / "copy.bag"
    copy.write_bytes(spot_bag.read_bytes())
    for workers, out in ((1, "a"), (2, "b")):
        res = convert([copy, spot_bag], presets()["scand_spot"], tmp_path / out, workers=workers)
        later = max([copy, spot_bag], key=str).name  # the first path is kept, whichever finished first
        assert [(s["item"], s["code"]) for s in res.manifest["skipped"]] == [(later, "duplicate_input")]
        assert len(res.manifest["inputs"]) == 1 and res.counts["total"] == 1
    assert tree_digest(tmp_path / "a") == tree_digest(tmp_path / "b")


def test_odometry_only_episodes_are_counted_not_sampled(tmp_path, spot_bag):
    frameless = write_bag(tmp_path / "odom.bag", spec(camera=False, seed=7))
    convert([frameless], replace(presets()["scand_spot"], require_images=False), tmp_path / "odom_eps")
    convert([spot_bag], presets()["scand_spot"], tmp_path / "eps")
    (ep,) = episodes(tmp_path / "odom_eps")
    assert len(ep.frame_stamp_ns) == 0 and ep.meta.camera.model == "none"
    res = build_samples.run(build_samples.PRESETS["small"], [tmp_path / "odom_eps", tmp_path / "eps"], tmp_path / "s",
                            progress=False)
    assert res.manifest["stats"]["dropped"]["episode_without_frames"] == 1
    assert res.manifest["stats"]["samples_per_episode"][ep.meta.id] == 0 and res.counts["total"] > 0
