"""SAFE-GRPO's rewards on hand-computed cases (paper appendix "SAFE-GRPO Reward Design")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from socnav_data.training.rewards import RewardSpec, r_eff, r_expert, r_smooth, r_social, sigmoid, to_map, total

STRAIGHT = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0], [5.0, 0.0]])


def test_sigmoid_is_stable_and_symmetric():
    assert sigmoid(np.array([0.0]))[0] == 0.5
    assert sigmoid(np.array([1000.0]))[0] == 1.0 and sigmoid(np.array([-1000.0]))[0] == 0.0
    assert sigmoid(np.array([1.0]))[0] + sigmoid(np.array([-1.0]))[0] == pytest.approx(1.0)


def test_social_reward_compares_mean_clearances():
    # Equal clearance: beta * sigmoid(0) = 1; half a metre more: 2 * sigmoid(1) = 1.46212; less: below 1.
    assert r_social(np.full(5, 1.0), np.full(5, 1.0)) == pytest.approx(1.0)
    assert r_social(np.full(5, 1.5), np.full(5, 1.0)) == pytest.approx(2.0 / (1.0 + math.exp(-1.0)))
    assert r_social(np.array([0.0, 0.0, 1.0, 1.0, 1.0]), np.full(5, 1.0)) == pytest.approx(2.0 / (1.0 + math.exp(0.8)))
    # alpha and beta are the paper's 0.5 and 2.0; the batch axes are kept.
    assert r_social(np.zeros((3, 4, 5)), np.zeros((3, 4, 5))).shape == (3, 4)


def test_expert_reward_on_the_expert_is_one():
    assert r_expert(STRAIGHT, STRAIGHT) == pytest.approx(1.0)


def test_expert_reward_of_a_parallel_offset_path():
    pred = STRAIGHT + np.array([0.0, 1.0])
    # Mean distance 1 m: 0.7 exp(-1). Steps: the first from the origin to (1, 1) is 45 degrees off the
    # expert's (1, 0), the other four are parallel: mean angle 9 degrees.
    want = 0.7 * math.exp(-1.0) + 0.3 * 0.5 * (math.cos(math.radians(9.0)) + 1.0)
    assert r_expert(pred, STRAIGHT) == pytest.approx(want)


def test_expert_reward_direction_term_for_opposite_steps_is_zero():
    back = -STRAIGHT
    # Every step opposite: cos(pi) = -1, direction term 0; mean distance 2 * 3 = 6 m.
    assert r_expert(back, STRAIGHT) == pytest.approx(0.7 * math.exp(-6.0))


def test_expert_reward_ignores_directionless_steps():
    still = np.zeros((5, 2))  # standing still: no step has a direction, the direction term counts as aligned
    assert r_expert(still, STRAIGHT) == pytest.approx(0.7 * math.exp(-3.0) + 0.3)


def test_smoothness_reward_penalises_uneven_steps():
    assert r_smooth(STRAIGHT) == pytest.approx(1.0)
    uneven = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [5.0, 0.0], [7.0, 0.0]])  # steps 1, 1, 2, 2: std 0.5
    assert r_smooth(uneven) == pytest.approx(math.exp(-0.5 / 0.8))


def test_efficiency_reward_compares_net_advance():
    assert r_eff(STRAIGHT, STRAIGHT) == pytest.approx(1.0)
    assert r_eff(STRAIGHT * 2, STRAIGHT) == pytest.approx(2.0 / (1.0 + math.exp(-1.0)))  # 10 m against 5 m
    assert r_eff(STRAIGHT * 0, STRAIGHT) == pytest.approx(2.0 / (1.0 + math.exp(1.0)))


def test_robot_frame_points_go_to_the_map_frame_of_the_pose():
    p = to_map(np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([10.0, 5.0, math.pi / 2]))
    assert np.allclose(p, [[10.0, 6.0], [9.0, 5.0]])  # forward is +y of the map, left is -x


def test_total_weights_the_terms_and_looks_clearance_up_in_the_map_frame():
    seen = []

    def clearance(xy):
        seen.append(xy.copy())
        return np.where(xy[:, 1] > 100.0, 2.0, 1.0)  # more room on the north side of the map

    spec = RewardSpec(lambda_expert=2.0, lambda_smooth=0.5, lambda_eff=0.25)
    pose = np.array([0.0, 100.0, 0.0])
    left = STRAIGHT + np.array([0.0, 0.5])  # half a metre to the left (north): clearance 2 against 1
    r = total(left[None], STRAIGHT, pose, clearance, spec)
    assert r["social"][0] == pytest.approx(2.0 * sigmoid(np.array([2.0]))[0])
    want = r["social"] + 2.0 * r["expert"] + 0.5 * r["smooth"] + 0.25 * r["eff"]
    assert r["total"][0] == pytest.approx(want[0])
    assert np.allclose(seen[0][:, 1], 100.5) and np.allclose(seen[1][:, 1], 100.0)  # map-frame y of pred, then gt
