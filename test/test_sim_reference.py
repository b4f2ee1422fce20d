"""The fast numba kernels against the slow, obvious references, on many random scenes."""
import math

import numpy as np
import pytest

from drl_maca.sim import MultiRobotSim, RobotSpec, Scenario, SimConfig, kernels, reference


def random_scene(rng, n_groups=2, robots_per_group=(4, 9)):
    scenarios = []
    for g in range(n_groups):
        robots, pts = [], []
        n = int(rng.integers(*robots_per_group))
        while len(robots) < n:
            p = rng.uniform(-3, 3, 2)
            if any(np.hypot(*(p - q)) < 0.7 for q in pts):
                continue
            pts.append(p)
            kind = rng.integers(3)
            start = (float(p[0]), float(p[1]), float(rng.uniform(-math.pi, math.pi)))
            goal = (float(rng.uniform(-3, 3)), float(rng.uniform(-3, 3)))
            if kind == 0:
                robots.append(RobotSpec(start=start, goal=goal, radius=float(rng.uniform(0.08, 0.3))))
            elif kind == 1:
                robots.append(RobotSpec(start=start, goal=goal, shape="rect",
                                        size=(float(rng.uniform(0.15, 0.5)), float(rng.uniform(0.15, 0.5)))))
            else:
                m = int(rng.integers(3, 9))
                r = rng.uniform(0.12, 0.3)
                ang = np.linspace(0, 2 * math.pi, m, endpoint=False) + rng.uniform(0, 1)
                robots.append(RobotSpec(start=start, goal=goal, shape="polygon",
                                        vertices=np.stack([r * np.cos(ang), r * np.sin(ang)], 1).tolist()))
        segs = rng.uniform(-5, 5, (int(rng.integers(0, 12)), 4))
        k = int(rng.integers(0, 6))
        circs = np.concatenate([rng.uniform(-5, 5, (k, 2)), rng.uniform(0.05, 0.6, (k, 1))], axis=1)
        scenarios.append(Scenario(f"g{g}", robots, segments=segs, circles=circs))
    return scenarios


def reference_inputs(sim):
    st = sim.state
    robots = []
    for i in range(sim.num_robots):
        g = int(sim.group[i])
        if st.shape[i] == 0:
            robots.append((g, "disc", (st.pos[i, 0], st.pos[i, 1], st.radius[i])))
        else:
            robots.append((g, "poly", reference.footprint_world(1, st.radius[i], st.poly_local[i], st.nverts[i],
                                                                st.pos[i], st.theta[i])))
    segments = [(int(np.searchsorted(st.seg_start, k, side="right") - 1), st.segments[k]) for k in range(len(st.segments))]
    circles = [(int(np.searchsorted(st.circ_start, k, side="right") - 1), st.circles[k]) for k in range(len(st.circles))]
    return robots, segments, circles


@pytest.mark.parametrize("seed", range(40))
def test_raycast_and_contacts_match_reference(seed):
    rng = np.random.default_rng(seed)
    sim = MultiRobotSim(random_scene(rng), seed=seed, mode="eval", config=SimConfig(laser_offset=float(rng.uniform(0, 0.2))))
    sim.reset()
    st = sim.state
    # scramble poses freely (overlaps and lasers inside other bodies included)
    st.pos[:] = rng.uniform(-3, 3, st.pos.shape)
    st.theta[:] = rng.uniform(-math.pi, math.pi, st.theta.shape)
    sim._update_footprints()
    cfg = sim.config
    out = np.zeros((sim.num_robots, cfg.num_beams))
    mask = np.ones(sim.num_robots, dtype=bool)
    kernels.raycast(cfg.laser_offset, st.theta, mask, st.pos, st.shape, st.radius, st.polyw, st.nverts,
                    sim.group, sim.grp_start, st.segments, st.seg_start, st.circles, st.circ_start,
                    sim.beam_angles[0], cfg.angle_increment, cfg.range_max, out)
    robots, segments, circles = reference_inputs(sim)
    origin, heading = sim.laser_origin()
    ref = reference.raycast_reference(origin, heading, robots, segments, circles, sim.beam_angles, cfg.range_max)
    assert np.max(np.abs(out - ref)) < 1e-4
    assert np.mean(ref < cfg.range_max) > 0.05  # the scene really has hits
    hr, ho = np.zeros(sim.num_robots, bool), np.zeros(sim.num_robots, bool)
    kernels.contacts(mask, st.pos, st.shape, st.radius, st.polyw, st.nverts, sim.group, sim.grp_start,
                     st.segments, st.seg_start, st.circles, st.circ_start, hr, ho)
    ref_r, ref_o = reference.contacts_reference(robots, segments, circles)
    assert hr.tolist() == ref_r.tolist()
    assert ho.tolist() == ref_o.tolist()


def test_reference_scenes_cover_contacts_and_misses():
    """The random scenes above exercise both outcomes of every contact test."""
    seen = set()
    for seed in range(40):
        rng = np.random.default_rng(seed)
        sim = MultiRobotSim(random_scene(rng), seed=seed, mode="eval")
        sim.reset()
        sim.state.pos[:] = rng.uniform(-3, 3, sim.state.pos.shape)
        sim._update_footprints()
        r, o = reference.contacts_reference(*reference_inputs(sim))
        seen.update({("r", bool(x)) for x in r} | {("o", bool(x)) for x in o})
    assert seen == {("r", True), ("r", False), ("o", True), ("o", False)}


def test_rollout_matches_reference_step_by_step():
    """A whole rollout of the simulator equals the reference laser at every step."""
    rng = np.random.default_rng(7)
    sim = MultiRobotSim(random_scene(rng, n_groups=1, robots_per_group=(6, 7)), seed=1, mode="eval")
    obs = sim.reset()
    for _ in range(30):
        a = np.stack([rng.uniform(0, 1, sim.num_robots), rng.uniform(-1, 1, sim.num_robots)], 1)
        acting = sim.active.copy()
        obs, *_ = sim.step(a)
        robots, segments, circles = reference_inputs(sim)
        origin, heading = sim.laser_origin()
        ref = reference.raycast_reference(origin, heading, robots, segments, circles, sim.beam_angles, 4.0)
        assert np.max(np.abs(obs.scans[acting, -1] - ref[acting])) < 1e-4


def seeded_generator(n):
    def gen(rng):
        pts = []
        while len(pts) < n:
            p = rng.uniform(-4, 4, 2)
            if all(np.hypot(*(p - q)) > 0.5 for q in pts):
                pts.append(p)
        robots = [RobotSpec(start=(p[0], p[1], rng.uniform(-3, 3)), goal=tuple(rng.uniform(-4, 4, 2))) for p in pts]
        return Scenario("rnd", robots, segments=[[-5, -5, 5, -5], [5, -5, 5, 5], [5, 5, -5, 5], [-5, 5, -5, -5]],
                        circles=[[1.0, 1.0, 0.3]], time_limit=4.0)
    return gen


def run(seed, steps=120):
    sim = MultiRobotSim([seeded_generator(8), seeded_generator(5)], seed=seed, mode="train")
    obs = sim.reset()
    rng = np.random.default_rng(123)
    traj, rews, scans = [], [], []
    for _ in range(steps):
        a = np.stack([rng.uniform(0, 1, sim.num_robots), rng.uniform(-1, 1, sim.num_robots)], 1)
        obs, r, term, trunc, info = sim.step(a)
        traj.append(np.concatenate([sim.state.pos, sim.state.theta[:, None]], 1).copy())
        rews.append(r)
        scans.append(obs.scans.copy())
    return np.array(traj), np.array(rews), np.array(scans)


def test_same_seed_same_trajectory_bit_for_bit():
    a, b = run(5), run(5)
    for x, y in zip(a, b):
        assert x.tobytes() == y.tobytes()
    c = run(6)
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_proximity_penalty_matches_reference_clearance(seed):
    """proximity_phase against reference.clearance_reference on scrambled scenes (scans with
    hits at every distance, lasers at random offsets, some inside the own disc's edge)."""
    rng = np.random.default_rng(100 + seed)
    offset = float(rng.uniform(0, 0.15))
    sim = MultiRobotSim(random_scene(rng), seed=seed, mode="eval", config=SimConfig(laser_offset=offset))
    sim.reset()
    st, cfg = sim.state, sim.config
    st.pos[:] = rng.uniform(-2, 2, st.pos.shape)
    st.theta[:] = rng.uniform(-math.pi, math.pi, st.theta.shape)
    sim._update_footprints()
    n = sim.num_robots
    scan = np.zeros((n, cfg.num_beams))
    rows = np.ones(n, dtype=bool)
    kernels.raycast(cfg.laser_offset, st.theta, rows, st.pos, st.shape, st.radius, st.polyw, st.nverts,
                    sim.group, sim.grp_start, st.segments, st.seg_start, st.circles, st.circ_start,
                    sim.beam_angles[0], cfg.angle_increment, cfg.range_max, scan)
    rows[0] = False
    margin, weight = 1.5, -2.0
    r_prox = np.full(n, np.nan, dtype=np.float32)
    reward = np.ones(n, dtype=np.float32)
    kernels.proximity_phase(rows, scan, st.radius, offset, np.cos(sim.beam_angles), np.sin(sim.beam_angles),
                            margin, weight, r_prox, reward)
    want = np.array([0.0] + [weight * max(0.0, margin - reference.clearance_reference(
        scan[i], st.radius[i], offset, sim.beam_angles)) for i in range(1, n)])
    np.testing.assert_allclose(r_prox, want, atol=1e-5)
    np.testing.assert_allclose(reward, 1.0 + want, atol=1e-5)
    assert np.sum(want < 0) >= 2  # the scenes really have robots inside the margin
