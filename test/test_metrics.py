"""The paper's metrics (Sec. V-B) on hand-made episodes with hand-computed answers."""
import math

import numpy as np
import pytest

from drl_maca.eval.metrics import (aggregate, collision_impact, episode_metrics, failures_by_robot,
                                   impact_summary, nearest_obstacle_point, path_lengths)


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


def test_nearest_obstacle_point_hand_computed():
    walls = [[0.0, 1.0, 4.0, 1.0]]          # y = 1 from x = 0 to 4
    discs = [[3.0, -2.0, 0.5]]              # centre (3, -2), radius 0.5
    np.testing.assert_allclose(nearest_obstacle_point([2.0, 0.0], walls, discs), [2.0, 1.0])
    np.testing.assert_allclose(nearest_obstacle_point([-1.0, 1.0], walls, discs), [0.0, 1.0])  # the end
    np.testing.assert_allclose(nearest_obstacle_point([3.0, -0.8], walls, discs), [3.0, -1.5])
    assert nearest_obstacle_point([0.0, 0.0], np.zeros((0, 4)), np.zeros((0, 3))) is None


def test_collision_impact_hand_computed():
    pos = np.array([[0.0, 0.0], [0.0, 0.25], [5.0, 0.0]])
    radius = np.array([0.12, 0.12, 0.12])
    # robot 0 heads east (theta 0); robot 1 touches it on its left: bearing +90
    hit = collision_impact(0, "robot", pos, [0.0, 0.0, 0.0], radius, 0.8)
    assert hit == {"kind": "robot", "speed": 0.8, "bearing_deg": pytest.approx(90.0), "heading_deg": 0.0}
    # the neighbour heading north-west, robot 0 east: +135; robot 0 north-east (45) and the
    # neighbour at -157.5: -202.5, wrapped to +157.5
    assert collision_impact(0, "robot", pos, [0.0, 0.75 * np.pi, 0], radius, 0.8)["heading_deg"] == pytest.approx(135.0)
    assert collision_impact(0, "robot", pos, [0.25 * np.pi, -0.875 * np.pi, 0], radius,
                            0.8)["heading_deg"] == pytest.approx(157.5)
    # heading north, the same neighbour is straight ahead; heading south, behind (wrapped to 180)
    assert collision_impact(0, "robot", pos, [np.pi / 2, 0, 0], radius, 0.0)["bearing_deg"] == pytest.approx(0.0)
    assert collision_impact(0, "robot", pos, [-np.pi / 2, 0, 0], radius, 0.0)["bearing_deg"] == pytest.approx(180.0)
    # a wall 0.12 m below robot 2 heading east: on its right, -90
    wall = collision_impact(2, "obstacle", pos, [0.0, 0.0, 0.0], radius, 0.05, [[4.0, -0.12, 6.0, -0.12]], [])
    assert wall["kind"] == "obstacle" and wall["bearing_deg"] == pytest.approx(-90.0)
    assert math.isnan(wall["heading_deg"])  # an obstacle has no heading
    with pytest.raises(ValueError, match="kind must be 'robot' or 'obstacle'"):
        collision_impact(0, "wall", pos, [0.0] * 3, radius, 0.0)


def test_impact_summary_and_aggregate_hand_computed():
    impacts = [{"kind": "robot", "speed": 1.0, "bearing_deg": 90.0, "heading_deg": -45.0},  # beside, along
               {"kind": "robot", "speed": 0.05, "bearing_deg": -10.0, "heading_deg": 170.0},  # ahead, creeping
               {"kind": "obstacle", "speed": 0.6, "bearing_deg": 45.0, "heading_deg": math.nan},  # ahead (45 is the edge)
               {"kind": "robot", "speed": 0.2, "bearing_deg": -170.0}]    # behind (a record without a heading)
    s = impact_summary(impacts)
    assert (s["impacts_front"], s["impacts_side"], s["impacts_rear"], s["impacts_slow"]) == (2, 1, 1, 1)
    assert s["impacts_along"] == 1
    assert s["impact_speed_mean"] == pytest.approx(1.85 / 4)
    assert s["impact_speed_median"] == pytest.approx(0.4)
    none = impact_summary([])
    assert none["impacts_front"] == 0 and math.isnan(none["impact_speed_median"])
    e1 = episode_metrics([2, 2], [1.0, 1.0], [1.0, 1.0], [[0, 0], [0, 0]], [[4, 0], [0, 4]])
    e2 = episode_metrics([1, 3], [5.0, 1.0], [4.0, 1.0], [[0, 0], [0, 0]], [[4, 0], [0, 4]])
    assert "impacts_front" not in aggregate([e1, e2])  # episodes that do not list their impacts
    e1["impacts"], e2["impacts"] = impacts[:2], impacts[2:3]
    agg = aggregate([e1, e2])
    assert (agg["impacts_front"], agg["impacts_side"], agg["impacts_slow"], agg["impacts_along"]) == (2, 1, 1, 1)
    assert agg["impact_speed_median"] == pytest.approx(0.6)


def test_failures_by_robot_hand_computed():
    """Per robot (the scenario's index, robots not driven by the method skipped), how many
    episodes it ended by each failure; aggregate carries it where every episode lists outcomes."""
    episodes = [{"outcomes": "132."}, {"outcomes": "134."}, {"outcomes": "231."}]
    assert failures_by_robot(episodes) == {"0": {"robot_collision": 1}, "1": {"obstacle_collision": 3},
                                           "2": {"robot_collision": 1, "timeout": 1}}
    assert failures_by_robot([{"outcomes": "11"}]) == {}
    with pytest.raises(ValueError, match="different numbers of robots"):
        failures_by_robot([{"outcomes": "11"}, {"outcomes": "1"}])
    with pytest.raises(ValueError, match="robot 1 has outcome '0'"):  # a robot that never ended
        failures_by_robot([{"outcomes": "10"}])
    e1 = episode_metrics([1, 3], [5.0, 1.0], [4.0, 1.0], [[0, 0], [0, 0]], [[4, 0], [0, 4]])
    e2 = episode_metrics([1, 1], [5.0, 5.0], [4.0, 4.0], [[0, 0], [0, 0]], [[4, 0], [0, 4]])
    assert "failures_by_robot" not in aggregate([e1, e2])  # episodes that do not list outcomes
    e1["outcomes"], e2["outcomes"] = "13", "11"
    assert aggregate([e1, e2])["failures_by_robot"] == {"1": {"obstacle_collision": 1}}
