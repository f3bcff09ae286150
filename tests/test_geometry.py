import numpy as np
import pytest

from socnav_data.geometry import (
    Pose2D,
    cumulative_path_m,
    interpolate_se2,
    stationary_spans,
    to_robot_frame,
    wrap_angle,
)

S = 1_000_000_000


def test_wrap_angle_range():
    a = np.array([-3 * np.pi, -np.pi, 0.0, np.pi, 3 * np.pi + 0.1])
    w = wrap_angle(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    assert np.allclose(np.cos(w), np.cos(a)) and np.allclose(np.sin(w), np.sin(a))


def test_interpolation_linear_position_and_shortest_arc_yaw():
    t = np.array([0, S], dtype=np.int64)
    # yaw crosses +-pi: the shortest arc goes through pi, not through 0.
    x, y, yaw, ok = interpolate_se2(t, np.array([0.0, 2.0]), np.array([0.0, -4.0]),
                                    np.array([np.pi - 0.1, -np.pi + 0.1]), np.array([S // 2]), max_gap_ns=S)
    assert ok[0]
    assert x[0] == pytest.approx(1.0) and y[0] == pytest.approx(-2.0)
    assert abs(abs(yaw[0]) - np.pi) < 1e-9


def test_interpolation_exact_stamps_return_the_pose():
    t = np.array([0, 10, 20], dtype=np.int64)
    x, _, _, ok = interpolate_se2(t, np.array([1.0, 2.0, 3.0]), np.zeros(3), np.zeros(3), t, max_gap_ns=1)
    assert ok.all() and np.array_equal(x, [1.0, 2.0, 3.0])


def test_interpolation_refuses_gaps_and_extrapolation():
    t = np.array([0, S, 5 * S], dtype=np.int64)
    z = np.zeros(3)
    q = np.array([-1, S // 2, 3 * S, 5 * S + 1], dtype=np.int64)
    x, _, _, ok = interpolate_se2(t, np.array([0.0, 1.0, 2.0]), z, z, q, max_gap_ns=2 * S)
    assert ok.tolist() == [False, True, False, False]
    assert np.isnan(x[0]) and np.isnan(x[2]) and np.isnan(x[3])
    # Within the edge tolerance the end pose is held, never extrapolated.
    x, _, _, ok = interpolate_se2(t, np.array([0.0, 1.0, 2.0]), z, z, q, max_gap_ns=2 * S, edge_tolerance_ns=10)
    assert ok.tolist() == [True, True, False, True]
    assert x[0] == 0.0 and x[3] == 2.0


def test_robot_frame_x_forward_y_left():
    origin = Pose2D(1.0, 1.0, np.pi / 2)  # facing +y of the world
    rx, ry, ryaw = to_robot_frame(origin, np.array([1.0, 0.0]), np.array([3.0, 1.0]), np.array([np.pi / 2, 0.0]))
    assert rx[0] == pytest.approx(2.0) and ry[0] == pytest.approx(0.0)  # ahead
    assert rx[1] == pytest.approx(0.0) and ry[1] == pytest.approx(1.0)  # world -x is the robot's left
    assert ryaw[0] == pytest.approx(0.0) and ryaw[1] == pytest.approx(-np.pi / 2)


def test_path_length_and_stationary_spans():
    t = np.arange(0, 11, dtype=np.int64) * S
    x = np.array([0, 1, 2, 2, 2, 2, 2, 3, 4, 5, 6], dtype=float)
    assert cumulative_path_m(x, np.zeros_like(x))[-1] == pytest.approx(6.0)
    spans = stationary_spans(t, x, np.zeros_like(x), max_speed_mps=0.1, min_duration_s=2.0)
    assert spans == [(2 * S, 6 * S)]
    assert stationary_spans(t, x, np.zeros_like(x), min_duration_s=5.0) == []
