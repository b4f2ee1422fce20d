"""Geodesic progress (SimConfig.progress = "geodesic"): the distance field against its slow
reference and hand-computed paths, and the simulator's progress reward with it."""
import math

import numpy as np
import pytest

from drl_maca.sim import MultiRobotSim, RobotSpec, Scenario, SimConfig
from drl_maca.sim import geodesic as geo

WALL = [(0.0, -2.0, 0.0, 2.0)]  # a thin wall between x < 0 and x > 0, ends at y = +-2
C = 0.12  # clearance: the robot's radius


def around_wall_end(p, g, end=(0.0, 2.0), c=C):
    """Shortest path from p to g around a disc of radius c at the wall's end (both points
    outside it, the straight line blocked): two tangents and the arc between them."""
    p, g, e = (np.asarray(v, dtype=float) for v in (p, g, end))
    dp, dg = np.linalg.norm(p - e), np.linalg.norm(g - e)
    between = math.acos(np.dot(p - e, g - e) / (dp * dg))
    arc = 2 * math.pi - between - math.acos(c / dp) - math.acos(c / dg)
    return math.sqrt(dp ** 2 - c ** 2) + math.sqrt(dg ** 2 - c ** 2) + c * arc


def wall_grid(res=0.05):
    return geo.grid_for(WALL, np.zeros((0, 3)), [(-1.0, 0.0), (1.0, 0.0), (-3, -3), (3, 3)],
                        resolution=res, clearance=C)


def test_path_around_a_wall_end_by_hand():
    grid = wall_grid()
    goal = (1.0, 0.0)
    field = geo.distance_field(grid, goal)
    exact = around_wall_end((-1.0, 0.0), goal)  # 4.744 m, against 2 m in a straight line
    assert exact == pytest.approx(4.744, abs=1e-3)
    got = geo.geodesic_distance(grid, field, (-1.0, 0.0), goal)
    # the 16 moves' direction error (<= 2.8 %) and the cells' discretisation of the clearance
    assert exact - 2 * grid.res <= got <= 1.028 * exact + 2 * grid.res
    # a point in sight of the goal: exactly the straight line
    assert geo.geodesic_distance(grid, field, (2.5, -1.0), goal) == math.sqrt(1.5 ** 2 + 1.0 ** 2)
    # the wall's cells are blocked (no field there), both sides are reachable around it
    i, j = geo._cell(0.0, 0.0, grid.origin[0], grid.origin[1], grid.res)
    assert grid.blocked[i, j] and not np.isfinite(field[i, j])
    i, j = geo._cell(-2.0, 0.0, grid.origin[0], grid.origin[1], grid.res)
    assert np.isfinite(field[i, j])


def test_field_matches_the_reference():
    segs = np.array([(-2.0, -1.0, 1.0, -1.0), (1.0, -1.0, 1.0, 1.5), (-3, 2, 3, 2)])
    circles = np.array([(-1.0, 0.6, 0.4)])
    grid = geo.grid_for(segs, circles, [(-2.5, -2.0), (2.5, 1.0)], resolution=0.1, clearance=C)
    for goal in [(0.0, 0.0), (2.5, -2.0), (-2.5, 1.5)]:
        fast, slow = geo.distance_field(grid, goal), geo.distance_field_reference(grid, goal)
        assert np.array_equal(np.isfinite(fast), np.isfinite(slow))
        ok = np.isfinite(fast)
        assert ok.sum() > 100
        np.testing.assert_allclose(fast[ok], slow[ok], rtol=0, atol=1e-12)


def test_grid_validation_and_coarsening():
    with pytest.raises(ValueError, match="resolution"):
        geo.grid_for(WALL, np.zeros((0, 3)), [(0, 0)], resolution=0.0, clearance=C)
    with pytest.raises(ValueError, match="clearance"):
        geo.grid_for(WALL, np.zeros((0, 3)), [(0, 0)], resolution=0.1, clearance=-1.0)
    big = geo.grid_for([(-50.0, -50.0, 50.0, 50.0)], np.zeros((0, 3)), [(0, 0)], resolution=0.05,
                       clearance=C, max_cells=10_000)
    assert big.blocked.size <= 10_000 and big.res > 0.05
    # a grid coarser than the clearance still blocks a thin wall: nothing is in sight through it
    coarse = geo.grid_for(WALL, np.zeros((0, 3)), [(-3.2, -3), (3, 3)], resolution=0.5, clearance=0.05)
    assert not np.any(np.isclose(coarse.origin[0] + 0.5 * np.arange(coarse.blocked.shape[1]), 0.0))
    field = geo.distance_field(coarse, (1.0, 0.0))
    assert geo.geodesic_distance(coarse, field, (-1.0, 0.0), (1.0, 0.0)) > 4.0


def wall_sim(progress, robots, **kw):
    sc = Scenario("wall", robots, segments=np.array(WALL), time_limit=30.0)
    sim = MultiRobotSim([sc], seed=0, mode="eval", config=SimConfig(progress=progress, **kw))
    sim.reset()
    return sim


def test_progress_towards_the_way_round_is_rewarded():
    # robot left of the wall facing +y (along the wall, towards its end), goal right of it
    robots = [RobotSpec(start=(-1.0, 0.0, math.pi / 2), goal=(1.0, 0.0))]
    straight, around = wall_sim("euclidean", robots), wall_sim("geodesic", robots, geodesic_resolution=0.05)
    grid, field = around.geodesic_grid(0), around.geodesic_field(0)
    assert straight.geodesic_grid(0) is None and straight.geodesic_field(0) is None
    before = geo.geodesic_distance(grid, field, (-1.0, 0.0), (1.0, 0.0))
    act = np.array([[1.0, 0.0]])
    *_, info_s = straight.step(act)
    *_, info_g = around.step(act)
    assert np.array_equal(straight.state.pos, around.state.pos)  # the reward never moves a robot
    after = geo.geodesic_distance(grid, field, around.state.pos[0], (1.0, 0.0))
    # straight line: 2 m -> hypot(2, 0.1): a small loss; around the wall's end: ~0.09 m gained
    assert info_s["reward_terms"]["progress"][0] == pytest.approx(2.5 * (2.0 - math.hypot(2.0, 0.1)), abs=1e-6)
    assert info_g["reward_terms"]["progress"][0] == pytest.approx(2.5 * (before - after), abs=1e-6)
    assert info_g["reward_terms"]["progress"][0] > 0.15 > 0 > info_s["reward_terms"]["progress"][0]


def test_geodesic_equals_the_straight_line_in_sight_and_in_the_open():
    rng = np.random.default_rng(4)
    for segments in (np.zeros((0, 4)), np.array([(-5.0, 3.0, 5.0, 3.0)])):  # none; one far from the paths
        robots = [RobotSpec(start=(-2.0, -1.0 + k, 0.0), goal=(2.0, -1.0 + k)) for k in range(3)]
        sims = []
        for progress in ("euclidean", "geodesic"):
            sc = Scenario("open", robots, segments=segments, time_limit=30.0)
            sims.append(MultiRobotSim([sc], seed=0, mode="eval", config=SimConfig(progress=progress)))
            sims[-1].reset()
        for _ in range(20):
            act = np.stack([rng.uniform(0, 1, 3), rng.uniform(-0.3, 0.3, 3)], axis=1)
            _, r_s, *_ = sims[0].step(act)
            _, r_g, *_ = sims[1].step(act)
            assert np.array_equal(r_s, r_g)


def test_a_checkpointed_simulator_resumes_its_geodesic_progress():
    from drl_maca.rl import checkpoint as ckpt
    from drl_maca.sim.scenarios import make_train_blocked_corridor

    def sim():
        return MultiRobotSim([make_train_blocked_corridor(6)], seed=5, mode="train",
                             config=SimConfig(progress="geodesic"))

    a, rng = sim(), np.random.default_rng(1)
    a.reset()
    acts = [np.stack([rng.uniform(0, 1, 6), rng.uniform(-1, 1, 6)], axis=1) for _ in range(400)]
    for act in acts[:200]:
        a.step(act)
    b = sim()
    b.reset()
    ckpt.restore_sim_state(b, ckpt.sim_state(a))
    for act in acts[200:]:
        _, r_a, *_ = a.step(act)
        _, r_b, *_ = b.step(act)
        assert np.array_equal(r_a, r_b)
    assert a.episode_counts.sum() > 1  # groups were re-drawn (new fields) on the way


def test_config_refuses_unknown_progress():
    with pytest.raises(ValueError, match="progress"):
        SimConfig(progress="manhattan")
    with pytest.raises(ValueError, match="geodesic_resolution"):
        SimConfig(progress="geodesic", geodesic_resolution=0.0)
