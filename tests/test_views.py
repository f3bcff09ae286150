"""sim.views: walking a planned path in time, pedestrians near it, scenario tags of a rendered frame."""

from __future__ import annotations

import numpy as np
import pytest

from socnav_data.errors import ConfigError
from socnav_data.geometry import NS_PER_S
from socnav_data.sim import classes
from socnav_data.sim.maps import OccupancyMap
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


def test_a_long_path_is_walked_trapezoidally_from_rest_to_rest():
    timing = WalkTiming(speed_mps=1.2, accel_mps2=0.5)
    p = timed_path(100.0, timing)
    # 2.4 s up to speed (1.44 m), 2.4 s down (1.44 m), the rest at 1.2 m/s.
    assert p.t_acc_s == pytest.approx(2.4)
    assert p.duration_s == pytest.approx(4.8 + (100.0 - 2.88) / 1.2)
    t = np.linspace(0, p.duration_s, 20001)
    s = p.arc_at(t)
    assert s[0] == 0.0 and s[-1] == pytest.approx(100.0)
    v = np.diff(s) / np.diff(t)
    assert np.all(v >= -1e-9) and v.max() == pytest.approx(1.2, abs=1e-3)
    assert v[0] < 0.01 and v[-1] < 0.01  # at rest at both ends
    a = np.diff(v) / np.diff(t)[1:]
    assert np.abs(a).max() <= 0.5 + 1e-3


def test_a_short_path_never_reaches_cruise_speed():
    p = timed_path(1.0, WalkTiming(speed_mps=1.2, accel_mps2=0.5))
    assert p.v_peak_mps == pytest.approx(np.sqrt(0.5 * 1.0))  # accelerate over half, decelerate over the rest
    assert p.arc_at(np.array([p.duration_s / 2]))[0] == pytest.approx(0.5)
    assert p.arc_at(np.array([p.duration_s]))[0] == pytest.approx(1.0)


def test_the_clock_ends_on_the_goal_and_starts_at_the_sim_epoch():
    stamps, t = clock(10.05, 5.0)
    assert stamps[0] == SIM_START_NS and t[-1] == pytest.approx(10.05)
    assert np.all(np.diff(stamps) > 0)
    assert (stamps[-1] - SIM_START_NS) == round(10.05 * NS_PER_S)
    assert len(clock(10.0, 5.0)[0]) == 51  # exactly on the rate: no duplicate end sample


def test_frames_faster_than_poses_are_refused():
    with pytest.raises(ConfigError, match="frame_rate_hz"):
        WalkTiming(pose_rate_hz=5.0, frame_rate_hz=10.0)


def test_poses_follow_the_polyline_and_its_headings():
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    yaw = np.array([0.0, np.pi / 2, np.pi / 2])
    x, y, h = poses_at(xy, yaw, np.array([0.0, 5.0, 10.0, 15.0, 20.0]))
    assert np.allclose(x, [0, 5, 10, 10, 10]) and np.allclose(y, [0, 0, 0, 5, 10])
    assert h[1] == pytest.approx(np.pi / 4)  # heading interpolated along the arc
    # Headings crossing +-pi are interpolated the short way round.
    _, _, h2 = poses_at(xy[:2], np.array([3.1, -3.1]), np.array([5.0]))
    assert abs(abs(h2[0]) - np.pi) < 0.01


def _street(width_m: float = 6.0, length_m: float = 60.0, res: float = 0.1) -> OccupancyMap:
    """A straight free street between two blocked bands, x along it."""
    h, w = int(round((width_m + 2.0) / res)), int(round(length_m / res))
    free = np.zeros((h, w), bool)
    free[int(1.0 / res): h - int(1.0 / res), :] = True
    return OccupancyMap("street", free, res)


def test_people_stand_inside_the_boundary_off_the_path_and_apart():
    m = _street()
    y_mid = 4.0  # the street's centre line (the band is 1 m .. 7 m)
    path = np.stack([np.linspace(2.0, 58.0, 561), np.full(561, y_mid)], axis=1)
    spec = PeopleSpec(people_per_100m=6.0)
    people = place_people(path, m, spec, np.random.default_rng(0))
    assert len(people) == round(6.0 * 56.0 / 100.0)
    xy = np.array([[p.x_m, p.y_m] for p in people])
    inside = m.clearance_at(xy) - m.resolution_m / 2  # to the boundary, not to the blocked cell's centre
    assert np.all(inside >= spec.boundary_min_m - 1e-9) and np.all(inside <= spec.boundary_max_m + 1e-9)
    to_path = np.hypot(*(xy[:, None, :] - path[None]).transpose(2, 0, 1)).min(axis=1)
    assert np.all(to_path >= spec.min_path_distance_m) and np.all(to_path <= spec.max_path_distance_m)
    d = np.hypot(*(xy[:, None] - xy[None]).transpose(2, 0, 1)) + np.eye(len(xy)) * 99
    assert d.min() >= spec.min_separation_m
    assert [p.instance for p in people] == list(range(1, len(people) + 1))
    again = place_people(path, m, spec, np.random.default_rng(0))
    assert again == people  # seeded


def test_coarse_maps_still_get_people_one_cell_from_the_wall():
    free = np.zeros((10, 60), bool)
    free[2:8, :] = True  # 2 m cells: a 12 m street, no cell centre lies 0.5-1 m from a wall's centre
    m = OccupancyMap("coarse", free, 2.0)
    path = np.stack([np.linspace(10.0, 110.0, 500), np.full(500, 10.0)], axis=1)
    people = place_people(path, m, PeopleSpec(people_per_100m=4.0, max_path_distance_m=8.0), np.random.default_rng(0))
    assert len(people) == 4
    assert np.allclose(m.clearance_at(np.array([[p.x_m, p.y_m] for p in people])), 2.0)  # the first row off the wall


def test_no_people_when_asked_for_none_or_above_the_benchmark_cap():
    m = _street()
    path = np.stack([np.linspace(2.0, 58.0, 100), np.full(100, 4.0)], axis=1)
    assert place_people(path, m, PeopleSpec(people_per_100m=0.0), np.random.default_rng(0)) == []
    with pytest.raises(ConfigError, match="6 per 100 m"):
        PeopleSpec(people_per_100m=7.0)


def test_frame_tags_count_people_and_their_area():
    ids = np.zeros((100, 100), np.uint8)
    inst = np.zeros((100, 100), np.int32)
    for k, (r, c) in enumerate([(10, 10), (10, 40), (10, 70)], start=1):
        ids[r: r + 5, c: c + 5] = classes.PERSON
        inst[r: r + 5, c: c + 5] = k
    sidewalk = classes.BY_NAME["sidewalk"].id
    crosswalk = classes.BY_NAME["crosswalk"].id
    t = frame_tags(ids, inst, sidewalk, TagSpec(crowd_min_people=3, min_person_px=20, proximity_area=0.03))
    assert t["people"] == 3 and t["crowd"] and not t["proximity"] and not t["crossing"]
    ids[50:90, 40:60] = classes.PERSON  # one person close by: 800 px of 10,000
    inst[50:90, 40:60] = 4
    t = frame_tags(ids, inst, crosswalk, TagSpec())
    assert t["proximity"] and t["crossing"] and t["nearest_area"] == pytest.approx(0.08)
    # A sliver of a person (below min_person_px) is not counted as seen.
    t = frame_tags(ids, inst, sidewalk, TagSpec(min_person_px=30))
    assert t["people"] == 1


def test_flag_spans_cover_each_run_of_flagged_frames():
    stamps = np.arange(8) * 10
    spans = flag_spans("crowd", stamps, np.array([0, 1, 1, 0, 0, 1, 0, 1], bool))
    assert [(s.start_ns, s.end_ns) for s in spans] == [(10, 20), (50, 50), (70, 70)]
    assert all(s.name == "crowd" for s in spans)
