"""NH-ORCA: our RVO2 linear program against pyrvo, the NH layer's bounds, a 4-robot circle."""
import math

import numpy as np
import pytest

from drl_maca.eval.nh_orca import (NHORCAParams, ORCAGroup, calc_vstar, circle_polygon,
                                   holonomic_to_unicycle, max_track_speed, nh_constraint_lines,
                                   solve_velocity)


def _random_group(rng, trial):
    n = int(rng.integers(2, 14))
    obstacles = []
    if trial % 2:
        for _ in range(int(rng.integers(1, 4))):
            c = rng.uniform(-4, 4, 2)
            obstacles.append(circle_polygon(c[0], c[1], rng.uniform(0.2, 1.0), 6))
        obstacles.append(np.array([[-5.0, -5.0], [5.0, -5.0]]))  # a wall segment
    params = NHORCAParams(time_horizon=float(rng.uniform(1, 10)), time_horizon_obst=float(rng.uniform(1, 5)))
    return n, ORCAGroup(n, obstacles, params, 0.1, 1.0)


def test_linear_program_reproduces_pyrvo_velocities():
    """eps = 0, no extra constraints: solving pyrvo's own ORCA lines gives pyrvo's new velocity.

    Random, often overlapping, configurations so that both linearProgram2 (feasible) and the
    linearProgram3 fallback (infeasible) are exercised many times."""
    rng = np.random.default_rng(0)
    worst, feasible, infeasible = 0.0, 0, 0
    for trial in range(150):
        n, group = _random_group(rng, trial)
        pos = rng.uniform(-3, 3, (n, 2))
        vel = rng.uniform(-1, 1, (n, 2))
        radius = rng.uniform(0.1, 0.6, n)
        pref = rng.uniform(-1.5, 1.5, (n, 2))
        max_speed = rng.uniform(0.3, 1.5, n)
        new = group.step(pos, vel, radius, pref, max_speed)
        for i in range(n):
            lines, n_obst, nbr = group.lines(i)
            assert len(lines) - n_obst == len(nbr)
            vx, vy, ok = solve_velocity(lines, n_obst, max_speed[i], pref[i, 0], pref[i, 1])
            feasible += ok
            infeasible += not ok
            worst = max(worst, abs(vx - new[i, 0]), abs(vy - new[i, 1]))
    assert feasible > 100 and infeasible > 100
    assert worst <= 1e-6


def test_max_track_speed_formulas():
    T, eps, vmax, wmax = 0.4, 0.1, 1.0, 1.0
    # straight ahead: the speed limit
    assert max_track_speed(0.0, T, eps, vmax, wmax) == vmax
    # |theta| <= T w_max: eps / (T |sin(theta / 2)|) (capped)
    th = 0.3
    assert max_track_speed(th, T, eps, vmax, wmax) == pytest.approx(min(eps / (T * math.sin(th / 2)), vmax))
    th = 0.35
    assert max_track_speed(-th, 0.4, 0.01, vmax, wmax) == pytest.approx(0.01 / (0.4 * math.sin(th / 2)))
    # turning rate saturated: eps w_max / |theta|
    assert max_track_speed(1.2, T, eps, vmax, wmax) == pytest.approx(eps * wmax / 1.2)
    # the tracking error of v* at the limit speed is eps: e = V T |sin(theta / 2)|
    v = float(max_track_speed(0.35, 0.4, 0.01, vmax, wmax))
    assert v * 0.4 * abs(math.sin(0.35 / 2)) == pytest.approx(0.01)
    # v* -> V_H as theta -> 0; v* formula by hand at theta = pi / 2: V * (pi/2) * 1 / 2
    assert calc_vstar(0.7, 0.0) == pytest.approx(0.7)
    assert calc_vstar(0.7, math.pi / 2) == pytest.approx(0.7 * math.pi / 4)


def test_nh_constraints_allow_only_trackable_velocities():
    """collvoid's construction: the half-planes of the polygon edges through V_max at 11 angles.

    Their intersection lies inside the polygon (it cuts off non-convex corners), so a velocity
    it allows is never faster than the larger V_max of the two sample angles around it."""
    heading = 0.7
    eps, T = 0.1, 0.4
    lines = nh_constraint_lines(heading, 0.0, eps, T, 1.0, 1.0, edges=10)
    assert lines.shape == (10, 4)
    np.testing.assert_allclose(np.hypot(lines[:, 2], lines[:, 3]), 1.0)

    def inside(v):
        return all(l[2] * (l[1] - v[1]) - l[3] * (l[0] - v[0]) <= 1e-12 for l in lines)

    assert inside(np.zeros(2))
    assert inside(0.999 * np.array([math.cos(heading), math.sin(heading)]))  # full speed ahead
    angles = np.linspace(-math.pi / 2, math.pi / 2, 11)
    limits = max_track_speed(angles, T, eps, 1.0, 1.0)
    for th, sp in zip(angles, limits):  # beyond a sample's V_max: never allowed
        assert not inside(1.01 * sp * np.array([math.cos(heading + th), math.sin(heading + th)]))
    rng = np.random.default_rng(0)
    n_in = 0
    for v in rng.uniform(-1.1, 1.1, (4000, 2)):
        if not inside(v):
            continue
        n_in += 1
        speed = math.hypot(*v)
        rel = (math.atan2(v[1], v[0]) - heading + math.pi) % (2 * math.pi) - math.pi
        if abs(rel) > math.pi / 2:  # the extended side edges close a small wedge behind the robot
            continue
        k = min(int(np.searchsorted(angles, rel)), 10)
        assert speed <= max(limits[max(k - 1, 0)], limits[k]) + 1e-9
    assert n_in > 20
    # turn-on-the-spot constraints when the goal is behind: two lines parallel to the heading
    back = nh_constraint_lines(heading, 2.5, eps, T, 1.0, 1.0)
    assert back.shape == (2, 4)
    np.testing.assert_allclose(np.abs(back[:, 2:] @ [math.cos(heading), math.sin(heading)]), 1.0)


def test_unicycle_conversion_stays_in_bounds_and_matches_formulas():
    rng = np.random.default_rng(1)
    vh = rng.uniform(-3, 3, (2000, 2))
    vh[:50] = 0.0
    heading = rng.uniform(-math.pi, math.pi, 2000)
    last_w = rng.uniform(-1, 1, 2000)
    act = holonomic_to_unicycle(vh, heading, 0.4, 1.0, 1.0, last_w)
    assert np.all(np.isfinite(act))
    assert np.all((act[:, 0] >= 0) & (act[:, 0] <= 1.0))
    assert np.all((act[:, 1] >= -1.0) & (act[:, 1] <= 1.0))
    np.testing.assert_array_equal(act[:50], 0.0)
    # hand case: V_H = 0.5 at 0.2 rad left of the heading -> w = 0.2 / 0.4, v = v*(0.5, 0.2)
    a = holonomic_to_unicycle([[0.5 * math.cos(0.2), 0.5 * math.sin(0.2)]], [0.0], 0.4, 1.0, 1.0)
    th = 0.2
    assert a[0, 1] == pytest.approx(0.5)
    assert a[0, 0] == pytest.approx(0.5 * th * math.sin(th) / (2 * (1 - math.cos(th))))


def test_nh_orca_actions_within_bounds_in_random_crowds():
    """The full NH-ORCA step (pyrvo lines + NH constraints + LP + conversion) never leaves the
    action box, whatever the configuration (overlaps and obstacles included)."""
    from drl_maca.eval.nh_orca import NHORCAState, nh_orca_step

    rng = np.random.default_rng(2)
    params = NHORCAParams(pref_rotation=0.2)
    for trial in range(40):
        n = int(rng.integers(2, 12))
        obstacles = [circle_polygon(0.5, 0.5, 0.4, 8)] if trial % 2 else []
        group = ORCAGroup(n, obstacles, params, 0.1, 1.0)
        state = NHORCAState(eps=np.full(n, 0.15), last_w=np.zeros(n))
        coop = rng.random(n) < 0.8
        for _ in range(3):
            pos = rng.uniform(-2, 2, (n, 2))
            act, vh = nh_orca_step(group, params, state, pos, rng.uniform(-math.pi, math.pi, n),
                                   rng.uniform(-1, 1, (n, 2)), rng.uniform(0.1, 0.3, n),
                                   rng.uniform(-4, 4, (n, 2)), coop, coop, np.zeros((0, 4)), 1.0, 1.0, rng)
            assert act.shape == (n, 2) and np.all(np.isfinite(act))
            assert np.all((act[:, 0] >= 0) & (act[:, 0] <= 1.0))
            assert np.all(np.abs(act[:, 1]) <= 1.0)
            assert np.all(np.hypot(vh[:, 0], vh[:, 1]) <= 1.0 + 1e-5)
            np.testing.assert_array_equal(act[~coop], 0.0)
            assert np.all((state.eps >= params.min_error - 1e-12) & (state.eps <= params.max_error + 1e-12))


def test_four_robot_circle_completes_without_collision():
    from drl_maca.eval.policies import NHORCAController
    from drl_maca.eval.runner import run_episode
    from drl_maca.sim.scenarios import get_generator

    ep = run_episode(NHORCAController(), get_generator("circle", num_robots=4), seed=3)
    assert ep.metrics["robots"] == 4
    assert ep.metrics["robot_collisions"] == 0 and ep.metrics["obstacle_collisions"] == 0
    assert ep.metrics["arrived"] == 4, ep.outcome
    # the trajectory never brings two robots closer than their radii allow
    xy = ep.traj[:, :, :2]
    d = np.hypot(xy[:, :, None, 0] - xy[:, None, :, 0], xy[:, :, None, 1] - xy[:, None, :, 1])
    d[:, np.arange(4), np.arange(4)] = np.inf
    assert d.min() > 2 * 0.12
