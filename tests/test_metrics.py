"""CityWalker benchmark metrics and categories against hand-computed cases."""

import numpy as np
import pytest

from socnav_data.categories import CATEGORIES, categories_of, geometric_categories
from socnav_data.training.metrics import (
    angle_errors_deg,
    constant_velocity,
    evaluate_predictions,
    maoe_deg,
    markdown_table,
    mean_speed_mps,
    scored_mask,
    straight_to_goal,
)

S = 1_000_000_000


def _deg(d, r=1.0):
    a = np.radians(d)
    return [r * np.cos(a), r * np.sin(a)]


def _line(direction_deg=0.0, step_m=1.0):
    """Five waypoints 1..5 steps along a direction, as one sample [1, 5, 2]."""
    return np.array([[_deg(direction_deg, step_m * k) for k in range(1, 6)]])


def test_angle_errors_hand_cases():
    pred = np.array([[[1, 0], [_deg(30)[0], _deg(30)[1]], [2, 0], [-1, 0], [0, 0]]], float)
    true = np.array([[[0, 1], [1, 0], [5, 0], [1, 0], [1, 0]]], float)
    got = angle_errors_deg(pred, true)
    assert got.shape == (1, 5)
    assert np.allclose(got, [[90.0, 30.0, 0.0, 180.0, 90.0]])  # a zero vector gives 90 degrees
    assert np.allclose(angle_errors_deg(true, pred), got)  # symmetric
    assert angle_errors_deg(np.array([[0.0, 0.0]]), np.array([[0.0, 0.0]]))[0] == pytest.approx(90.0)
    with pytest.raises(ValueError):
        angle_errors_deg(np.zeros((1, 5, 2)), np.zeros((1, 4, 2)))


def test_maoe_is_the_max_angle_and_excludes_short_true_paths():
    true = np.concatenate([_line(0.0), _line(0.0, step_m=0.1)])  # last waypoints 5 m and 0.5 m away
    pred = true.copy()
    pred[0, 2] = _deg(40, 3)  # one waypoint 40 degrees off
    pred[1] = _line(90.0)  # all 90 off, but not scored
    assert scored_mask(true).tolist() == [True, False]
    assert maoe_deg(pred, true) == pytest.approx(40.0)
    mask = np.ones((2, 5), bool)
    mask[0, 1] = False  # a padded sample is not scored either
    assert maoe_deg(pred, true, mask) is None


def test_geometric_turn_and_detour():
    fut = np.concatenate([_line(0), _line(25), _line(15), _line(0), _line(0, step_m=0.1)])
    goal = np.array([[10, 0], [10, 0], [10, 0], _deg(60, 10), _deg(90, 10)])
    mask = np.ones((5, 5), bool)
    geo = geometric_categories(fut, mask, goal)
    assert geo["turn"].tolist() == [False, True, False, False, False]
    assert geo["detour"].tolist() == [False, False, False, True, False]  # last one: 0.5 m is too short
    mask[1, -1] = False  # the last waypoint masked: no geometry
    assert not geometric_categories(fut, mask, goal)["turn"][1]
    cats = categories_of([[], [], ["crossing"], ["crowd", "proximity", "stationary"], ["other"]], fut,
                         np.ones((5, 5), bool), goal)
    assert cats == [["other"], ["turn"], ["crossing"], ["detour", "proximity", "crowd"], ["other"]]
    assert categories_of([["turn", "other"]], _line(0), np.ones((1, 5), bool), np.array([[10.0, 0.0]])) == [["turn"]]


def _benchmark():
    """Four scored samples and one unscored (0.5 m), with predictions whose angles are known."""
    true = np.concatenate([_line(0), _line(30), _line(0), _line(0), _line(0, step_m=0.1)])
    goal = np.array([[10, 0], _deg(30, 10), [10, 0], _deg(90, 10), [1, 0]])
    tags = [[], [], ["crossing"], ["stationary"], []]
    pred = true.copy()
    pred[0] = _line(10)  # other: 10 degrees
    pred[1] = _line(0)  # turn: 30
    pred[2, 4] = _deg(20, 5)  # crossing: max 20
    pred[3] = _line(40)  # detour (goal 90 degrees off the last waypoint): 40
    pred[4] = _line(90)  # not scored
    return pred, true, np.ones((5, 5), bool), goal, tags


def test_evaluate_category_means_and_mean_of_means():
    pred, true, mask, goal, tags = _benchmark()
    res = evaluate_predictions(pred, true, mask, goal, tags)
    m = res["maoe_deg"]
    assert set(m) == {"all", "mean", *CATEGORIES}
    assert m["other"] == pytest.approx(10) and m["turn"] == pytest.approx(30)
    assert m["crossing"] == pytest.approx(20) and m["detour"] == pytest.approx(40)
    assert m["proximity"] is None and m["crowd"] is None
    assert m["all"] == pytest.approx((10 + 30 + 20 + 40) / 4)
    assert m["mean"] == pytest.approx((10 + 30 + 20 + 40) / 4)  # over the four categories with samples
    assert res["samples"] == 4
    assert res["samples_by_category"] == {"turn": 1, "crossing": 1, "detour": 1, "proximity": 0, "crowd": 0, "other": 1}
    assert res["aoe_deg_per_step"] == pytest.approx([(10 + 30 + 0 + 40) / 4] * 4 + [(10 + 30 + 20 + 40) / 4])
    assert res["arrived_accuracy"] is None
    # Two categories for one sample: counted in each; "mean" weighs categories, "all" samples.
    tags[0] = ["crowd"]
    res = evaluate_predictions(pred, true, mask, goal, tags)
    assert res["maoe_deg"]["crowd"] == pytest.approx(10) and res["maoe_deg"]["other"] is None
    assert res["maoe_deg"]["mean"] == pytest.approx((30 + 20 + 40 + 10) / 4)
    tags[1] = ["crowd"]
    res = evaluate_predictions(pred, true, mask, goal, tags)
    assert res["maoe_deg"]["crowd"] == pytest.approx(20)  # samples 0 and 1
    assert res["maoe_deg"]["mean"] == pytest.approx((30 + 20 + 40 + 20) / 4)
    assert res["maoe_deg"]["all"] == pytest.approx(25)


def test_evaluate_l2_max_and_arrived_accuracy():
    pred, true, mask, goal, tags = _benchmark()
    pred = true.copy()
    pred[0, 3] += [0.0, 2.0]  # max error 2 m
    pred[4, 0] += [1.0, 0.0]  # 1 m on the unscored (short) sample: L2 counts it, as CityWalker does
    mask[2, 4] = False  # a padded sample: no L2, no angle
    res = evaluate_predictions(pred, true, mask, goal, tags, arrived_pred=np.array([0.9, 0.1, 0.2, 0.7, 0.4]),
                               arrived_true=np.array([True, False, False, False, False]))
    assert res["l2_max_m"] == pytest.approx((2 + 0 + 0 + 1) / 4)
    assert res["arrived_accuracy"] == pytest.approx(4 / 5)
    assert res["samples"] == 3 and res["maoe_deg"]["crossing"] is None
    both = evaluate_predictions(pred, true, mask, goal, tags, np.array([True, False, False, True, False]),
                                np.array([1.0, 0.0, 0.0, 0.0, 0.0]))
    assert both["arrived_accuracy"] == pytest.approx(4 / 5)


def test_evaluate_nothing_scored():
    true = _line(0, step_m=0.1)
    res = evaluate_predictions(true, true, np.ones((1, 5), bool), np.array([[1.0, 0.0]]), None)
    assert res["samples"] == 0 and res["maoe_deg"]["all"] is None and res["maoe_deg"]["mean"] is None
    assert res["aoe_deg_per_step"] == [None] * 5 and res["l2_max_m"] == pytest.approx(0.0)


def _history(xy, mask=None):
    xy = np.asarray(xy, float)[None]
    mask = np.ones((1, 6), bool) if mask is None else np.asarray(mask, bool)[None]
    stamps = (np.arange(-5, 1, dtype=np.int64) * S)[None]
    fut = (np.arange(1, 6, dtype=np.int64) * S)[None]
    return xy, mask, stamps, fut


def test_constant_velocity_extrapolates_the_last_velocity():
    # Walked along +x at 1 m/s, then the last second 0.5 m forward and 0.5 m left.
    xy, mask, stamps, fut = _history([[-4.5, -0.5], [-3.5, -0.5], [-2.5, -0.5], [-1.5, -0.5], [-0.5, -0.5], [0, 0]])
    got = constant_velocity(xy, mask, stamps, fut)
    assert np.allclose(got[0], [[0.5 * k, 0.5 * k] for k in range(1, 6)])
    # Slot t-1 masked: the velocity between t-2 and t (1 m over 2 s).
    mask[0, 4] = False
    xy[0, 4] = 0.0
    xy[0, 3] = [-1.0, 0.0]
    assert np.allclose(constant_velocity(xy, mask, stamps, fut)[0], [[0.5 * k, 0.0] for k in range(1, 6)])
    # Only o_t present: straight ahead at the fallback speed.
    only = np.array([[False] * 5 + [True]])
    assert np.allclose(constant_velocity(xy, only, stamps, fut, fallback_speed_mps=1.5)[0], [[1.5 * k, 0] for k in range(1, 6)])


def test_straight_to_goal_at_mean_speed_never_past_the_goal():
    xy, mask, stamps, fut = _history([[-6, 0], [-5, 0], [-4, 0], [-3, 0], [-1, 0], [0, 0]])  # 6 m in 5 s: 1.2 m/s
    assert mean_speed_mps(xy, mask, stamps)[0] == pytest.approx(1.2)
    goal = np.array([[0.0, 3.0]])  # 3 m to the left
    got = straight_to_goal(goal, xy, mask, stamps, fut)
    assert np.allclose(got[0], [[0, 1.2], [0, 2.4], [0, 3], [0, 3], [0, 3]])
    # Masked slots are skipped: t-5 and t-4 gone leaves 4 m in 3 s.
    mask[0, :2] = False
    assert mean_speed_mps(xy, mask, stamps)[0] == pytest.approx(4 / 3)
    # No history: the fallback speed; a goal at the origin: stay there.
    only = np.array([[False] * 5 + [True]])
    far = straight_to_goal(np.array([[_deg(45, 10)[0], _deg(45, 10)[1]]]), xy, only, stamps, fut)
    assert np.allclose(far[0], [_deg(45, k) for k in range(1, 6)])
    assert np.allclose(straight_to_goal(np.zeros((1, 2)), xy, mask, stamps, fut), 0.0)


def test_baselines_through_the_same_metrics():
    xy, mask, stamps, fut = _history([[-5, 0], [-4, 0], [-3, 0], [-2, 0], [-1, 0], [0, 0]])
    true = _line(0)
    cv = constant_velocity(xy, mask, stamps, fut)
    res = evaluate_predictions(cv, true, np.ones((1, 5), bool), np.array([[10.0, 0.0]]), [[]])
    assert res["maoe_deg"]["all"] == pytest.approx(0.0, abs=1e-6) and res["l2_max_m"] == pytest.approx(0.0, abs=1e-9)
    stg = straight_to_goal(np.array([_deg(90, 10)]), xy, mask, stamps, fut)
    res = evaluate_predictions(stg, true, np.ones((1, 5), bool), np.array([_deg(90, 10)]), [[]])
    assert res["maoe_deg"]["detour"] == pytest.approx(90.0)


def test_markdown_table():
    pred, true, mask, goal, tags = _benchmark()
    results = {"model": evaluate_predictions(pred, true, mask, goal, tags, np.ones(5, bool), np.ones(5, bool)),
               "constant_velocity": evaluate_predictions(true, true, mask, goal, tags)}
    text = markdown_table(results)
    lines = text.splitlines()
    assert lines[0] == "| Method | Mean | Turn | Crossing | Detour | Proximity | Crowd | Other | All |"
    assert lines[2] == "| *samples* | | 1 | 1 | 1 | 0 | 0 | 1 | 4 |"
    assert lines[3] == "| model | 25.0 | 30.0 | 20.0 | 40.0 | – | – | 10.0 | 25.0 |"
    assert lines[4] == "| constant_velocity | 0.0 | 0.0 | 0.0 | 0.0 | – | – | 0.0 | 0.0 |"
    assert lines[6] == "| Method | AOE@1 | AOE@2 | AOE@3 | AOE@4 | AOE@5 | L2 max (m) | Arrived acc. |"
    assert lines[8].startswith("| model | 20.0 | 20.0 | 20.0 | 20.0 | 25.0 | ") and lines[8].endswith(" | 100.0% |")
    assert lines[9].endswith("| 0.00 | – |")
