"""Point-goal sample builder: frames, masks, goals and tags on constructed episodes."""

import re
from dataclasses import replace

import numpy as np
import pytest

from socnav_data.episode import Camera, EpisodeMeta, PoseTrack, ScaleRecord, TagSpan, read_episode, write_episode
from socnav_data.geometry import stationary_spans
from socnav_data.io.images import encode_jpeg
from socnav_data.samples import BuildStats, SampleSpec, build_samples

S = 1_000_000_000
T0 = 100 * S


def _episode(tmp_path, x, y, yaw, pose_hz=10, frame_hz=5, name="ep", drop_pose=None, tags=()):
    n = len(x)
    stamps = T0 + np.arange(n, dtype=np.int64) * (S // pose_hz)
    keep = np.ones(n, bool)
    if drop_pose is not None:
        keep[drop_pose] = False
    track = PoseTrack(stamps[keep], np.asarray(x, float)[keep], np.asarray(y, float)[keep], np.asarray(yaw, float)[keep])
    dur_s = (n - 1) / pose_hz
    nf = int(dur_s * frame_hz) + 1
    img = np.zeros((24, 32, 3), np.uint8)
    frames = []
    for i in range(nf):
        img[:] = i % 256
        frames.append((int(T0 + i * (S // frame_hz)), encode_jpeg(img)))
    meta = EpisodeMeta(id=name, family="real", dataset="test", recording_id=f"rec_{name}",
                       camera=Camera(32, 24), scale=ScaleRecord("ground_truth"), max_gap_s=0.5, tags=tuple(tags))
    return read_episode(write_episode(tmp_path / name, meta, track, frames))


def _straight(tmp_path, seconds=30, yaw=0.0, **kw):
    n = seconds * 10 + 1
    s = np.arange(n) / 10.0  # 1 m/s
    return _episode(tmp_path, s * np.cos(yaw), s * np.sin(yaw), np.full(n, yaw), **kw)


@pytest.mark.parametrize("heading", [0.0, np.pi / 2, -2.5])
def test_robot_frame_history_and_future(tmp_path, heading):
    ep = _straight(tmp_path, yaw=heading)
    recs = list(build_samples(ep, SampleSpec(), "train"))
    mid = next(r for r in recs if r["key"] == "ep/000010")
    assert mid["history_mask"] == [True] * 6 and mid["future_mask"] == [True] * 5
    assert np.allclose(mid["history_xy_m"], [[-5, 0], [-4, 0], [-3, 0], [-2, 0], [-1, 0], [0, 0]], atol=1e-9)
    assert np.allclose(mid["future_xy_m"], [[1, 0], [2, 0], [3, 0], [4, 0], [5, 0]], atol=1e-9)
    assert np.allclose(mid["history_yaw_rad"], 0.0, atol=1e-9)
    # Each observation keeps its frame's own time; o_t is the anchor frame.
    assert mid["anchor_stamp_ns"] == T0 + 10 * S == mid["history_stamp_ns"][-1]
    assert mid["history_stamp_ns"] == [T0 + k * S for k in range(5, 11)]
    assert mid["future_stamp_ns"] == [T0 + k * S for k in range(11, 16)]


def test_masks_not_repeats_at_episode_ends(tmp_path):
    ep = _straight(tmp_path, seconds=12)
    recs = {r["key"]: r for r in build_samples(ep, SampleSpec(), "train")}
    first = recs["ep/000000"]
    assert first["history_mask"] == [False] * 5 + [True]
    assert all(first[f"obs_jpeg_{k}"] is None for k in range(5)) and first["obs_jpeg_5"]
    assert first["history_xy_m"][:5] == [[0.0, 0.0]] * 5
    assert "history_padded" in first["tags"]
    last = recs["ep/000010"]  # 2 s before the end: 2 future waypoints exist, 3 are masked
    assert last["future_mask"] == [True, True, False, False, False]
    assert np.allclose(last["future_xy_m"][:2], [[1, 0], [2, 0]])
    assert last["future_xy_m"][2:] == [[0.0, 0.0]] * 3
    assert "future_padded" in last["tags"]
    assert "ep/000012" not in recs  # no future at all: dropped, and counted
    stats = BuildStats()
    list(build_samples(ep, SampleSpec(), "train", stats))
    assert stats.dropped["short_future"] == 1 and stats.samples == len(recs)


def test_goals_lie_on_the_path_at_the_drawn_distance(tmp_path):
    ep = _straight(tmp_path, seconds=80)
    spec = SampleSpec(goal_min_m=5.0, goal_max_m=20.0, arrived_share=0.2)
    recs = list(build_samples(ep, spec, "train"))
    arrived = [r for r in recs if r["goal_arrived"]]
    assert 0.05 < len(arrived) / len(recs) < 0.4
    for r in recs:
        gx, gy = r["goal_xy_m"]
        assert abs(gy) < 1e-6 and gx >= -1e-9  # straight path ahead
        assert gx == pytest.approx(r["goal_path_m"], abs=1e-6)
        remaining = 80 - (r["anchor_stamp_ns"] - T0) / S
        if r["goal_arrived"]:
            assert gx <= 5.0 + 1e-6 and "arrived" in r["tags"]
        elif remaining >= 5.0:
            assert 5.0 - 1e-6 <= r["goal_path_m"] <= 20.0 + 1e-6
        else:  # the episode ends closer than goal_min_m: the end is the goal
            assert r["goal_path_m"] == pytest.approx(remaining, abs=1e-6)


def test_samples_do_not_depend_on_order_or_other_episodes(tmp_path):
    a = _straight(tmp_path, name="a")
    b = _straight(tmp_path, yaw=1.0, name="b")
    first = list(build_samples(a, SampleSpec(seed=3), "train"))
    list(build_samples(b, SampleSpec(seed=3), "train"))
    again = list(build_samples(a, SampleSpec(seed=3), "train"))
    assert first == again
    other_seed = list(build_samples(a, SampleSpec(seed=4), "train"))
    assert [r["goal_path_m"] for r in other_seed] != [r["goal_path_m"] for r in first]


def test_stationary_spans_are_kept_and_tagged(tmp_path):
    # Walk 10 s, stand 10 s, walk 10 s: every second of the stop still yields a sample.
    s = np.concatenate([np.arange(100) / 10, np.full(100, 10.0), 10 + np.arange(101) / 10])
    n = s.shape[0]
    stamps = T0 + np.arange(n, dtype=np.int64) * (S // 10)
    spans = [TagSpan("stationary", a, b) for a, b in stationary_spans(stamps, s, np.zeros(n))]
    ep = _episode(tmp_path, s, np.zeros(n), np.zeros(n), tags=spans)
    recs = list(build_samples(ep, SampleSpec(), "train"))
    idx = sorted(int(r["key"].split("/")[1]) for r in recs)
    assert idx == list(range(30))  # one anchor per second, none cut (the last has no future)
    stopped = [r for r in recs if "stationary" in r["tags"]]
    assert {int(r["key"].split("/")[1]) for r in stopped} == set(range(10, 21))
    mid_stop = next(r for r in recs if r["key"] == "ep/000015")
    assert np.allclose(mid_stop["future_xy_m"][:4], 0.0, atol=1e-9)  # standing still ahead too


def test_anchor_in_a_pose_gap_is_dropped_with_a_reason(tmp_path):
    n = 301
    s = np.arange(n) / 10.0
    ep = _episode(tmp_path, s, np.zeros(n), np.zeros(n), drop_pose=slice(95, 106))  # 1.1 s hole around t=10 s
    stats = BuildStats()
    recs = list(build_samples(ep, SampleSpec(), "train", stats))
    keys = {r["key"] for r in recs}
    assert "ep/000010" not in keys and "ep/000009" in keys
    assert stats.dropped["no_pose_at_anchor"] == 1
    nine = next(r for r in recs if r["key"] == "ep/000009")
    assert nine["future_mask"][0] is False and nine["future_mask"][1] is True  # t=10 s falls in the hole


def test_turning_tag_and_sample_rate(tmp_path):
    n = 301
    t = np.arange(n) / 10.0
    yaw = np.where(t < 15, 0.0, np.minimum((t - 15) * 0.5, np.pi / 2))
    x = np.cumsum(np.cos(yaw)) / 10
    y = np.cumsum(np.sin(yaw)) / 10
    ep = _episode(tmp_path, x, y, yaw)
    recs = list(build_samples(ep, SampleSpec(), "train"))
    turning = {int(r["key"].split("/")[1]) for r in recs if "turning" in r["tags"]}
    assert 12 in turning and 3 not in turning  # yaw at t+5 s exceeds 0.5 rad from anchor 12 on
    dense = list(build_samples(ep, replace(SampleSpec(), sample_rate_hz=2.0), "train"))
    assert len(dense) == pytest.approx(2 * len(recs), abs=2)


def test_time_ahead_goal_policy(tmp_path):
    ep = _straight(tmp_path, seconds=80)
    spec = SampleSpec(goal_policy="time_ahead", goal_min_s=10.0, goal_max_s=30.0, arrived_share=0.0)
    for r in build_samples(ep, spec, "train"):
        ahead_s = (r["goal_stamp_ns"] - r["anchor_stamp_ns"]) / S
        left_s = 80 - (r["anchor_stamp_ns"] - T0) / S
        if left_s >= 10.0:
            assert 10.0 - 1e-6 <= ahead_s <= 30.0 + 1e-6
        else:
            assert ahead_s == pytest.approx(left_s)
        assert r["goal_xy_m"][0] == pytest.approx(ahead_s, abs=1e-6)  # 1 m/s straight ahead
        assert r["goal_path_m"] == pytest.approx(ahead_s, abs=1e-6)


def test_stationary_spans_are_detected_when_the_episode_has_none(tmp_path):
    s = np.concatenate([np.arange(100) / 10, np.full(100, 10.0), 10 + np.arange(101) / 10])
    n = s.shape[0]
    ep = _episode(tmp_path, s, np.zeros(n), np.zeros(n))  # no tags, as from a converter that adds none
    assert not ep.meta.tags
    stopped = {int(r["key"].split("/")[1]) for r in build_samples(ep, SampleSpec(), "train") if "stationary" in r["tags"]}
    assert stopped == set(range(10, 21))


def test_benchmark_turn_and_detour_tags_from_the_geometry(tmp_path):
    # 20 m along +x, a left corner, 40 m along +y, at 1 m/s; every goal 30 m of path ahead.
    s = np.arange(601) / 10.0
    ep = _episode(tmp_path, np.minimum(s, 20.0), np.maximum(s - 20.0, 0.0), np.where(s < 20.0, 0.0, np.pi / 2))
    spec = SampleSpec(goal_min_m=30.0, goal_max_m=30.0, arrived_share=0.0)
    recs = {int(r["key"].split("/")[1]): r for r in build_samples(ep, spec, "train")}

    def has(j, tag):
        return tag in recs[j]["tags"]

    # Anchor 0: last waypoint (5, 0), goal (20, 10): 27 degrees apart, neither.
    assert not has(0, "turn") and not has(0, "detour")
    # Anchor 10: last waypoint (5, 0), goal (10, 20): 63 degrees, a detour on a straight walk.
    assert has(10, "detour") and not has(10, "turn") and not has(10, "turning")
    # Anchor 16: last waypoint (4, 1) 14 degrees off ahead, goal (4, 26): a detour; the heading turns.
    assert has(16, "detour") and not has(16, "turn") and has(16, "turning")
    # Anchor 18: last waypoint (2, 3), 56 degrees off ahead: a turn; goal (2, 28) 30 degrees from it.
    assert has(18, "turn") and not has(18, "detour") and has(18, "turning")
    # Anchor 30, after the corner: straight ahead to the goal.
    assert not has(30, "turn") and not has(30, "detour")
    # Anchor 57: the last waypoints are masked (episode end): no geometric tag at all.
    assert recs[57]["future_mask"][-1] is False and not has(57, "turn") and not has(57, "detour")
    for r in recs.values():
        assert r["tags"] == sorted(set(r["tags"])) and all(re.fullmatch(r"[a-z0-9_]+", t) for t in r["tags"])
        last, goal = np.array(r["future_xy_m"][-1]), np.array(r["goal_xy_m"])
        ahead = np.degrees(abs(np.arctan2(last[1], last[0])))
        apart = np.degrees(abs(np.arctan2(last[0] * goal[1] - last[1] * goal[0], last @ goal)))
        far = r["future_mask"][-1] and np.hypot(*last) >= 1.0
        assert ("turn" in r["tags"]) == bool(far and ahead > 20.0)
        assert ("detour" in r["tags"]) == bool(far and np.hypot(*goal) >= 1.0 and apart > 45.0)
    again = [r["tags"] for r in build_samples(ep, spec, "train")]
    assert again == [r["tags"] for r in recs.values()]
