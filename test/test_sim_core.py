"""Simulator core: hand-computed kinematics, laser, contacts, rewards, episode flags."""
import math

import numpy as np
import pytest

from drl_maca.sim import MultiRobotSim, RobotSpec, Scenario, SimConfig
from drl_maca.sim import reference
from drl_maca.sim.world import (OUTCOME_ARRIVED, OUTCOME_OBSTACLE_COLLISION, OUTCOME_ROBOT_COLLISION,
                                OUTCOME_TIMEOUT)


def make_sim(robots, segments=(), circles=(), time_limit=30.0, mode="eval", **cfg):
    sc = Scenario("t", robots, segments=np.array(segments, dtype=float).reshape(-1, 4),
                  circles=np.array(circles, dtype=float).reshape(-1, 3), time_limit=time_limit)
    sim = MultiRobotSim([sc], seed=0, mode=mode, config=SimConfig(**cfg))
    return sim, sim.reset()


# ------------------------------------------------------------------ kinematics
def test_unicycle_straight_and_quarter_arc_by_hand():
    x, y, t = reference.unicycle_step(0.0, 0.0, 0.0, 1.0, 0.0, 0.1)
    assert (x, y, t) == pytest.approx((0.1, 0.0, 0.0))
    # v = 1, w = 1 over pi/2 s: a quarter of the unit circle, centre (0, 1)
    x, y, t = reference.unicycle_step(0.0, 0.0, 0.0, 1.0, 1.0, math.pi / 2)
    assert (x, y, t) == pytest.approx((1.0, 1.0, math.pi / 2), abs=1e-12)
    # heading pi/2, turning right (w = -1) for pi s: half circle to (2, 0) facing -pi/2
    x, y, t = reference.unicycle_step(0.0, 0.0, math.pi / 2, 1.0, -1.0, math.pi)
    assert (x, y, t) == pytest.approx((2.0, 0.0, -math.pi / 2), abs=1e-12)


def test_sim_step_matches_kinematics_and_clips_actions():
    sim, _ = make_sim([RobotSpec(start=(0, 0, 0.3), goal=(9, 9))])
    obs, *_ = sim.step(np.array([[0.5, 0.4]]))
    x, y, t = reference.unicycle_step(0, 0, 0.3, 0.5, 0.4, 0.1)
    assert sim.state.pos[0] == pytest.approx([float(x), float(y)], abs=1e-12)
    assert sim.state.theta[0] == pytest.approx(float(t), abs=1e-12)
    assert obs.vel[0] == pytest.approx([0.5, 0.4])
    obs, *_ = sim.step(np.array([[2.0, -3.0]]))  # clipped to the bounds
    assert obs.vel[0] == pytest.approx([1.0, -1.0])
    obs, *_ = sim.step(np.array([[-1.0, 0.0]]))  # no backwards motion
    assert obs.vel[0, 0] == 0.0


def test_nan_action_is_a_clear_error():
    sim, _ = make_sim([RobotSpec(start=(0, 0, 0), goal=(5, 0)), RobotSpec(start=(0, 2, 0), goal=(5, 2))])
    with pytest.raises(ValueError, match=r"robots \[1\]"):
        sim.step(np.array([[0.5, 0.0], [np.nan, 0.0]]))
    with pytest.raises(ValueError, match="shape"):
        sim.step(np.zeros((3, 2)))


# ------------------------------------------------------------------ laser
def test_beam_hits_wall_at_known_distance():
    # laser 0.08 m ahead of (0,0), facing +x; wall at x = 2 from y=-10..10
    sim, obs = make_sim([RobotSpec(start=(0, 0, 0), goal=(1, 0))], segments=[[2, -10, 2, 10]],
                        laser_offset=0.08)
    a = SimConfig().beam_angles()
    expected = np.where(np.cos(a) > 1e-12, (2 - 0.08) / np.maximum(np.cos(a), 1e-12), np.inf)
    expected = np.minimum(expected, 4.0)
    assert obs.scans[0, -1] == pytest.approx(expected.astype(np.float32), abs=1e-5)
    # the two central beams are at +-pi/1022: 1.92 / cos(pi / 1022)
    assert obs.scans[0, -1, 255] == pytest.approx(1.92 / math.cos(math.pi / 1022), abs=1e-5)
    assert obs.scans[0, -1, 0] == 4.0  # parallel to the wall: no hit


def test_a_laser_nearer_the_centre_sees_a_shoulder_to_shoulder_neighbour_on_more_beams():
    """A neighbour 0.3 m to the left, side by side: 67 beams see it from the centre (by hand: its
    tangents from the centre are at 90 +- asin(0.12 / 0.3) = 66.4..113.6 deg, and the beams end at
    90 deg: 23.6 deg / (180 / 511) = 67), 45 from the default mount 0.04 m ahead, 23 from 0.08 m."""
    robots = [RobotSpec(start=(0, 0, 0), goal=(5, 0)), RobotSpec(start=(0, 0.3, 0), goal=(5, 0.3))]
    assert SimConfig().laser_offset == 0.04
    counts = {}
    for offset in (0.0, 0.04, 0.08):
        _, obs = make_sim(robots, laser_offset=offset)
        counts[offset] = int(np.sum(obs.scans[0, -1] < 4.0))
    assert counts == {0.0: 67, 0.04: 45, 0.08: 23}
    for bad in (-0.01, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="laser_offset"):
            SimConfig(laser_offset=bad)


def test_beam_hits_disc_at_known_distance():
    robots = [RobotSpec(start=(0, 0, 0), goal=(0, 1)), RobotSpec(start=(3, 0, 1.0), goal=(3, 1), radius=0.12)]
    sim, obs = make_sim(robots, laser_offset=0.0)
    a = math.pi / 1022  # beam 256 (and 255 mirrored)
    expected = 3 * math.cos(a) - math.sqrt(0.12 ** 2 - (3 * math.sin(a)) ** 2)
    assert obs.scans[0, -1, 256] == pytest.approx(expected, abs=1e-5)
    assert obs.scans[0, -1, 255] == pytest.approx(expected, abs=1e-5)
    # beams outside the disc's angular half-width asin(0.12 / 3) read the max range
    half = math.asin(0.12 / 3)
    ang = SimConfig().beam_angles()
    assert np.all(obs.scans[0, -1][np.abs(ang) > half + 1e-3] == 4.0)
    assert np.all(obs.scans[0, -1][np.abs(ang) < half - 1e-3] < 3.0)


def test_circle_obstacle_and_range_limit():
    sim, obs = make_sim([RobotSpec(start=(0, 0, 0), goal=(0, 1))], circles=[[2.5, 0, 0.5], [0, 5, 0.3]],
                        laser_offset=0.0)
    assert obs.scans[0, -1, 256] == pytest.approx(2.5 * math.cos(math.pi / 1022) - math.sqrt(0.25 - (2.5 * math.sin(math.pi / 1022)) ** 2), abs=1e-5)
    assert obs.scans[0, -1, -1] == 4.0  # the circle at 5 m straight left is out of range
    assert obs.scans.max() == 4.0


def test_robot_never_sees_itself():
    for spec in (RobotSpec(start=(0, 0, 0.7), goal=(3, 3)),
                 RobotSpec(start=(0, 0, 0.7), goal=(3, 3), shape="rect", size=(0.5, 0.3))):
        for offset in (0.0, 0.08, 0.3):
            sim, obs = make_sim([spec], laser_offset=offset)
            assert np.all(obs.scans == 4.0)


def test_square_robot_is_seen_by_its_edges():
    robots = [RobotSpec(start=(0, 0, 0), goal=(0, 1)),
              RobotSpec(start=(2, 0, 0), goal=(2, 1), shape="rect", size=(0.4, 0.4))]
    sim, obs = make_sim(robots, laser_offset=0.0)
    # the near face is at x = 1.8: central beams read 1.8 / cos(a)
    assert obs.scans[0, -1, 256] == pytest.approx(1.8 / math.cos(math.pi / 1022), abs=1e-5)


# ------------------------------------------------------------------ contacts
def test_contact_exactly_at_combined_radius():
    # 0.125 and 0.25 are exact binary fractions: centre distance == r1 + r2 exactly
    touching = [RobotSpec(start=(0, 0, 0), goal=(0, 3), radius=0.125),
                RobotSpec(start=(0.25 + 1e-9, 0, 0), goal=(0.25, 3), radius=0.125)]
    with pytest.raises(Exception):  # overlapping starts are rejected by validation
        Scenario("x", [RobotSpec(start=(0, 0, 0), goal=(0, 3), radius=0.125),
                       RobotSpec(start=(0.25, 0, 0), goal=(0.25, 3), radius=0.125)]).validate()
    sim, _ = make_sim(touching)
    # move robot 1 left by exactly 1e-9 is not representable; instead place it directly
    sim.state.pos[1] = (0.25, 0.0)
    from drl_maca.sim import kernels
    st = sim.state
    hr, ho = np.zeros(2, bool), np.zeros(2, bool)
    args = (st.pos, st.shape, st.radius, st.polyw, st.nverts, sim.group, sim.grp_start,
            st.segments, st.seg_start, st.circles, st.circ_start, hr, ho)
    kernels.contacts(np.ones(2, bool), *args)
    assert hr.tolist() == [True, True]
    sim.state.pos[1] = (0.25 + 1e-6, 0.0)
    kernels.contacts(np.ones(2, bool), *args)
    assert hr.tolist() == [False, False]


def test_wall_contact_at_radius():
    sim, _ = make_sim([RobotSpec(start=(0, 0, 0), goal=(0, 3), radius=0.125)], segments=[[0.5, -1, 0.5, 1]])
    from drl_maca.sim import kernels
    st = sim.state
    hr, ho = np.zeros(1, bool), np.zeros(1, bool)
    for x, expect in ((0.375, True), (0.375 - 1e-6, False), (0.5, True)):
        st.pos[0] = (x, 0.0)
        kernels.contacts(np.ones(1, bool), st.pos, st.shape, st.radius, st.polyw, st.nverts, sim.group,
                         sim.grp_start, st.segments, st.seg_start, st.circles, st.circ_start, hr, ho)
        assert ho[0] == expect, x


# ------------------------------------------------------------------ rewards and episodes
def test_progress_and_rotation_rewards_by_hand():
    sim, _ = make_sim([RobotSpec(start=(0, 0, 0), goal=(5, 0))])
    _, r, term, trunc, info = sim.step(np.array([[1.0, 0.0]]))
    assert r[0] == pytest.approx(2.5 * 0.1)
    assert info["reward_terms"]["progress"][0] == pytest.approx(0.25)
    assert info["reward_terms"]["rotation"][0] == 0.0
    p0 = sim.state.pos[0].copy()
    _, r, *_ , info = sim.step(np.array([[1.0, 0.8]]))
    d_before = math.hypot(5 - p0[0], p0[1])
    d_after = math.hypot(5 - sim.state.pos[0, 0], sim.state.pos[0, 1])
    assert info["reward_terms"]["rotation"][0] == pytest.approx(-0.1 * 0.8)
    assert r[0] == pytest.approx(2.5 * (d_before - d_after) - 0.08, abs=1e-6)
    _, r, *_ , info = sim.step(np.array([[0.0, 0.7]]))  # |w| = 0.7 is not above the threshold
    assert info["reward_terms"]["rotation"][0] == 0.0


def test_arrival_reward_and_freeze_in_eval_mode():
    sim, _ = make_sim([RobotSpec(start=(0, 0, 0), goal=(0.15, 0)), RobotSpec(start=(0, 2, 0), goal=(5, 2))])
    _, r, term, trunc, info = sim.step(np.array([[1.0, 0.0], [1.0, 0.0]]))
    assert r[0] == 15.0 and term[0] and not trunc[0]
    assert info["outcome"][0] == OUTCOME_ARRIVED and info["reward_terms"]["arrival"][0] == 15.0
    assert not term[1]
    pos = sim.state.pos[0].copy()
    _, r, term, trunc, info = sim.step(np.array([[1.0, 0.0], [1.0, 0.0]]))
    assert not info["valid"][0] and r[0] == 0.0 and not term[0]
    assert np.array_equal(sim.state.pos[0], pos)  # frozen on its goal


def test_collision_penalty_robot_and_obstacle():
    robots = [RobotSpec(start=(0, 0, 0), goal=(5, 0)), RobotSpec(start=(0.3, 0, math.pi), goal=(-5, 0)),
              RobotSpec(start=(0, 3, 0), goal=(5, 3))]
    sim, _ = make_sim(robots, segments=[[0.2, 2.5, 0.2, 3.5]])
    _, r, term, trunc, info = sim.step(np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]]))
    assert term.tolist() == [True, True, True]
    assert info["outcome"].tolist() == [OUTCOME_ROBOT_COLLISION, OUTCOME_ROBOT_COLLISION, OUTCOME_OBSTACLE_COLLISION]
    assert info["reward_terms"]["collision"].tolist() == [-15.0, -15.0, -15.0]
    assert r[0] == pytest.approx(-15 + 0.25) and r[2] == pytest.approx(-15 + 0.25)
    # a training run's own collision penalty (PPOConfig.collision_reward): the same contacts
    sim, _ = make_sim(robots, segments=[[0.2, 2.5, 0.2, 3.5]], r_collision=-30.0)
    _, r, *_, info = sim.step(np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]]))
    assert info["reward_terms"]["collision"].tolist() == [-30.0, -30.0, -30.0]
    assert r[0] == pytest.approx(-30 + 0.25)
    for bad in (0.0, 15.0, float("inf")):
        with pytest.raises(ValueError, match="r_collision: must be a finite reward < 0"):
            SimConfig(r_collision=bad)


def test_truncation_is_separate_from_termination():
    sim, _ = make_sim([RobotSpec(start=(0, 0, 0), goal=(5, 0))], time_limit=0.3)
    flags = [sim.step(np.array([[0.1, 0.0]]))[2:4] for _ in range(3)]
    assert [bool(t[0]) for t, _ in flags] == [False, False, False]
    assert [bool(u[0]) for _, u in flags] == [False, False, True]
    assert sim.outcome[0] == OUTCOME_TIMEOUT and sim.all_done


def test_train_mode_resets_finished_group_and_keeps_final_obs():
    def gen(rng):
        y = rng.uniform(-1, 1)
        return Scenario("g", [RobotSpec(start=(0, y, 0), goal=(0.15, y))], time_limit=5)
    sim = MultiRobotSim([gen], seed=3, mode="train")
    sim.reset()
    obs, r, term, trunc, info = sim.step(np.array([[1.0, 0.0]]))
    assert term[0] and info["reset_groups"].tolist() == [0]
    assert info["final_obs"].goal[0, 0] == pytest.approx(0.05, abs=1e-6)  # where it ended
    assert obs.goal[0, 0] == pytest.approx(0.15, abs=1e-6)  # the new episode's first observation
    assert np.array_equal(obs.scans[0, 0], obs.scans[0, 2]) and sim.active[0]


def test_respawn_redraws_single_robots_with_own_time_limit():
    """respawn=True (train mode, random_open): an ended robot gets a new start and goal at once
    (fresh scan stack, its own time limit); the others drive on; the group never resets."""
    from drl_maca.sim.scenarios import MIN_SEPARATION, get_generator

    gen = get_generator("random_open", 6)
    sim = MultiRobotSim([gen], seed=5, mode="train", respawn=True)
    obs = sim.reset()
    assert sim.respawn_group.tolist() == [True]
    limit0 = int(sim.robot_limit[1])
    goal0 = sim.state.goal[0].copy()
    events = []
    for t in range(limit0 + 5):
        ang = obs.goal[0, 1]
        a = np.zeros((6, 2))  # robot 0 drives to its goal, the others stand still
        a[0] = (max(math.cos(ang), 0.0), float(np.clip(ang / 0.4, -1, 1)))
        obs, r, term, trunc, info = sim.step(a)
        assert sim.active.all() and len(info["reset_groups"]) == 0
        if len(info["reset_robots"]):
            events.append((t, info["reset_robots"].tolist(), term.copy(), trunc.copy()))
            if 0 in info["reset_robots"]:
                assert term[0] and not np.array_equal(sim.state.goal[0], goal0)
                assert not np.array_equal(info["final_obs"].goal[0], obs.goal[0])  # old episode
                assert sim.state.steps[0] == 0 and np.all(sim.state.vel_cmd[0] == 0)
                d = np.hypot(*(sim.state.pos[1:] - sim.state.pos[0]).T)
                assert d.min() >= MIN_SEPARATION - 1e-9  # a free start
                trip = math.hypot(*(sim.state.goal[0] - sim.state.pos[0]))
                assert 2.0 <= trip <= 8.0
                assert sim.robot_limit[0] == math.ceil(max(15.0, 2 * trip) / 0.1 - 1e-6)
                assert np.array_equal(obs.scans[0, 0], obs.scans[0, 2])  # fresh scan stack
                goal0 = sim.state.goal[0].copy()
    # robot 0 ended (arrived or hit a standing robot) before the others' time limit, alone
    assert events and events[0][1] == [0] and events[0][0] < limit0 - 1
    # the standing robots were truncated at their own limit and redrawn together
    hit_early = set().union(*[set(e[1]) for e in events if e[0] < limit0 - 1])
    untouched = sorted(set(range(1, 6)) - hit_early)
    at_limit = [e for e in events if e[0] == limit0 - 1]
    assert len(untouched) >= 3 and at_limit and set(untouched) <= set(at_limit[0][1])
    assert all(at_limit[0][3][i] and not at_limit[0][2][i] for i in untouched)
    assert sim.episode_counts[0, 4] >= len(untouched) and sim.episode_counts[0].sum() >= len(untouched) + 2
    # without respawn (or in eval mode) nothing is redrawn one at a time
    assert MultiRobotSim([gen], seed=5, mode="train").respawn_group.tolist() == [False]
    assert MultiRobotSim([gen], seed=5, mode="eval", respawn=True).respawn_group.tolist() == [False]


def test_scan_stack_shifts_oldest_first():
    sim, obs0 = make_sim([RobotSpec(start=(0, 0, 0), goal=(5, 0))], segments=[[2, -10, 2, 10]])
    assert np.array_equal(obs0.scans[0, 0], obs0.scans[0, 1]) and np.array_equal(obs0.scans[0, 1], obs0.scans[0, 2])
    obs1, *_ = sim.step(np.array([[1.0, 0.0]]))
    obs2, *_ = sim.step(np.array([[1.0, 0.0]]))
    assert np.array_equal(obs2.scans[0, 1], obs1.scans[0, 2])
    assert np.array_equal(obs2.scans[0, 0], obs1.scans[0, 1])
    assert obs2.scans[0, 2, 255] < obs1.scans[0, 2, 255]  # approaching the wall
    assert np.array_equal(obs0.scans[0, 2], obs1.scans[0, 1])  # returned arrays are not mutated later


def test_goal_in_polar_robot_frame():
    sim, obs = make_sim([RobotSpec(start=(1, 1, math.pi / 2), goal=(0, 1))])
    assert obs.goal[0] == pytest.approx([1.0, math.pi / 2], abs=1e-6)  # goal to the left


def test_keep_right_penalty_by_hand_and_off_by_default():
    """Goals 5 m straight ahead (+x) of robots 10 m apart. One step of v = 0.5 m/s with w = +1
    rad/s (a left arc, dt 0.1 s) ends at (0.5 sin 0.1, 0.5 (1 - cos 0.1)) heading 0.1 rad, the
    goal's bearing there atan2(-y, 5 - x) < 0: a = 0.1 - bearing, and the penalty is
    w_keep_right * (0.5 / v_max) * a. The same arc to the right (w = -1) and a left turn in
    place (v = 0) cost nothing."""
    robots = [RobotSpec(start=(0, 10 * k, 0), goal=(5, 10 * k)) for k in range(3)]
    sim, _ = make_sim(robots, w_keep_right=-0.2)
    actions = np.array([[0.5, 1.0], [0.5, -1.0], [0.0, 1.0]])
    _, r, *_, info = sim.step(actions)
    x, y = 0.5 / 1.0 * math.sin(0.1), -0.5 / 1.0 * (math.cos(0.1) - 1.0)  # the left arc's end
    a = 0.1 - math.atan2(0.0 - y, 5.0 - x)
    kr = info["reward_terms"]["keep_right"]
    assert a > 0.1 and kr[0] == pytest.approx(-0.2 * 0.5 * a, abs=1e-6)
    assert kr[1] == 0.0 and kr[2] == 0.0
    terms = info["reward_terms"]
    np.testing.assert_allclose(r, sum(terms[k] for k in terms), atol=1e-6)
    sim, _ = make_sim(robots)  # the paper's reward: no keep-right term
    _, r, *_, info = sim.step(actions)
    assert info["reward_terms"]["keep_right"].tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="w_keep_right"):
        SimConfig(w_keep_right=0.1)


def test_proximity_penalty_by_hand_and_off_by_default():
    """Robot 0 faces robot 1 (centres 0.4 m apart, radii 0.12 m): its scan sees a 0.16 m gap
    (the beam nearest the heading is pi/1022 off the centre line); robot 1 faces away and sees
    nothing. margin 0.2 m, weight -2 per m: robot 0 gets -2 * (0.2 - 0.16) = -0.08 per step."""
    robots = [RobotSpec(start=(0, 0, 0), goal=(0, 5)), RobotSpec(start=(0.4, 0, 0), goal=(5, 0))]
    sim, _ = make_sim(robots, w_proximity=-2.0, proximity_margin=0.2)
    _, r, *_, info = sim.step(np.zeros((2, 2)))
    prox = info["reward_terms"]["proximity"]
    assert prox[0] == pytest.approx(-0.08, abs=2e-4) and prox[1] == 0.0
    terms = info["reward_terms"]
    np.testing.assert_allclose(r, sum(terms[k] for k in terms), atol=1e-6)
    sim, _ = make_sim(robots)  # the paper's reward: no proximity term
    _, r, *_, info = sim.step(np.zeros((2, 2)))
    assert info["reward_terms"]["proximity"].tolist() == [0.0, 0.0]
    assert r.tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match="w_proximity"):
        SimConfig(w_proximity=0.5)
    with pytest.raises(ValueError, match="proximity_margin"):
        SimConfig(proximity_margin=-0.1)
