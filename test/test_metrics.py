"""The paper's metrics (Sec. V-B) on hand-made episodes with hand-computed answers."""
import math

import numpy as np
import pytest

from drl_maca.eval.metrics import aggregate, episode_metrics, path_lengths


def test_path_lengths_of_a_hand_made_trajectory():
    # robot 0: (0,0) -> (3,4) -> (3,4) (frozen): 5 m; robot 1: a 1 x 1 square's three sides: 3 m.
    traj = np.array([
        [[0, 0, 0], [0, 0, 0]],
        [[3, 4, 0], [1, 0, 0]],
        [[3, 4, 0], [1, 1, 0]],
        [[3, 4, 0], [0, 1, 0]],
    ], dtype=float)
    np.testing.assert_allclose(path_lengths(traj), [5.0, 3.0])
    # NaN rows after a robot ended contribute nothing
    traj[2:, 0] = np.nan
    np.testing.assert_allclose(path_lengths(traj), [5.0, 3.0])


def test_episode_metrics_hand_computed():
    # 4 robots, straight distances 5, 3, 8, 10 m; arrival radius 0 for round numbers.
    start = np.zeros((4, 2))
    goal = np.array([[3.0, 4.0], [3.0, 0.0], [0.0, 8.0], [6.0, 8.0]])
    outcome = np.array([1, 1, 2, 4])  # two arrived, one robot collision, one timeout
    travel = np.array([6.0, 4.0, 2.0, 30.0])
    length = np.array([5.5, 3.5, 1.0, 12.0])
    m = episode_metrics(outcome, travel, length, start, goal, v_max=1.0, arrival_radius=0.0)
    assert m["success_rate"] == 0.5
    # successful robots 0 and 1: mean time 5, mean lower bound (5 + 3) / 2 / 1 = 4 -> 1.0 s
    assert m["extra_time"] == pytest.approx(1.0)
    # mean length 4.5 - mean straight 4.0 = 0.5 m
    assert m["extra_distance"] == pytest.approx(0.5)
    # speeds 5.5 / 6 and 3.5 / 4 -> mean
    assert m["avg_speed"] == pytest.approx((5.5 / 6 + 3.5 / 4) / 2)
    counts = (m["robots"], m["arrived"], m["robot_collisions"], m["obstacle_collisions"], m["timeouts"])
    assert counts == (4, 2, 1, 0, 1)


def test_arrival_radius_and_vmax_enter_the_lower_bound():
    m = episode_metrics([1], [5.0], [4.9], [[0.0, 0.0]], [[5.0, 0.0]], v_max=0.5, arrival_radius=0.1)
    # lower bound distance 4.9 m, time 4.9 / 0.5 = 9.8 s
    assert m["extra_distance"] == pytest.approx(0.0)
    assert m["extra_time"] == pytest.approx(5.0 - 9.8)
    assert m["avg_speed"] == pytest.approx(4.9 / 5.0)


def test_no_successful_robot_gives_nan_not_zero():
    m = episode_metrics([3, 2], [1.0, 2.0], [1.0, 2.0], [[0, 0], [1, 1]], [[5, 0], [1, 6]])
    assert m["success_rate"] == 0.0
    assert math.isnan(m["extra_time"]) and math.isnan(m["extra_distance"]) and math.isnan(m["avg_speed"])
    assert m["obstacle_collisions"] == 1 and m["robot_collisions"] == 1


def test_aggregate_mean_std_over_repeats():
    e1 = episode_metrics([1, 1], [5.0, 5.0], [4.0, 4.0], [[0, 0], [0, 0]], [[4, 0], [0, 4]], arrival_radius=0.0)
    e2 = episode_metrics([1, 4], [7.0, 24.0], [4.0, 1.0], [[0, 0], [0, 0]], [[4, 0], [0, 4]], arrival_radius=0.0)
    e3 = episode_metrics([2, 3], [1.0, 1.0], [1.0, 1.0], [[0, 0], [0, 0]], [[4, 0], [0, 4]], arrival_radius=0.0)
    agg = aggregate([e1, e2, e3])
    # success 1, 0.5, 0 -> mean 0.5, population std sqrt(1/6)
    assert agg["success_rate"] == pytest.approx(0.5)
    assert agg["success_rate_std"] == pytest.approx(math.sqrt(1 / 6))
    # extra time: e1 = 1, e2 = 3, e3 = NaN (left out) -> mean 2, std 1
    assert agg["extra_time_mean"] == pytest.approx(2.0)
    assert agg["extra_time_std"] == pytest.approx(1.0)
    assert agg["extra_distance_mean"] == pytest.approx(0.0)
    assert agg["avg_speed_mean"] == pytest.approx((0.8 + 4.0 / 7.0) / 2)
    assert agg["repeats"] == 3 and agg["repeats_with_success"] == 2
    counts = (agg["arrived"], agg["timeouts"], agg["robot_collisions"], agg["obstacle_collisions"], agg["collisions"])
    assert counts == (3, 1, 1, 1, 2)


def test_bad_inputs_are_rejected_with_a_message():
    with pytest.raises(ValueError, match="same number of robots"):
        episode_metrics([1, 1], [1.0], [1.0, 1.0], [[0, 0]] * 2, [[1, 0]] * 2)
    with pytest.raises(ValueError, match="no episodes"):
        aggregate([])
