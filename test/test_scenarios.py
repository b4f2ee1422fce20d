"""Named scenario generators (drl_maca.sim.scenarios) and the YAML file format (scenario_io)."""
import math
import pickle
import re
from pathlib import Path

import numpy as np
import pytest

from drl_maca.sim.scenario import RobotSpec, Scenario, ScenarioError
from drl_maca.sim import scenarios as S
from drl_maca.sim.scenario_io import (
    export_builtin,
    load_scenario_file,
    resolve_scenario,
    save_scenario_file,
    scenario_to_dict,
)

ROOT = Path(__file__).resolve().parent.parent
SCEN_DIR = ROOT / "config" / "scenarios"
SEEDS = [0, 1, 2, 3, 4]
RANDOMIZED = [n for n, k in S.SCENARIO_KIND.items() if k in ("stage1", "train")]
FIXED = [n for n, k in S.SCENARIO_KIND.items() if k in ("eval", "generalization")]


def rng(seed):
    return np.random.default_rng(seed)


def as_dict(sc):
    """Scenario -> plain nested lists / dicts for equality checks."""
    import json

    return json.loads(json.dumps(scenario_to_dict(sc)))


# --------------------------------------------------------------------------- geometry helpers
def seg_point_dist(p, s):
    a, b = np.asarray(s[:2]), np.asarray(s[2:])
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-300), 0.0, 1.0)
    return float(np.linalg.norm(a + t * ab - p))


def seg_seg_dist(s, t):
    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    p1, p2, q1, q2 = np.asarray(s[:2]), np.asarray(s[2:]), np.asarray(t[:2]), np.asarray(t[2:])
    if cross(p1, p2, q1) * cross(p1, p2, q2) < 0 and cross(q1, q2, p1) * cross(q1, q2, p2) < 0:
        return 0.0
    return min(seg_point_dist(p1, t), seg_point_dist(p2, t), seg_point_dist(q1, s), seg_point_dist(q2, s))


def inside_poly(p, poly):
    from matplotlib.path import Path as MPath

    return bool(MPath(np.asarray(poly)).contains_point(p))


def clearance(sc, p):
    """Distance from p to the nearest obstacle surface (negative-ish 0 if inside a polygon)."""
    d = math.inf
    for s in sc.all_segments():
        d = min(d, seg_point_dist(np.asarray(p), s))
    for x, y, r in sc.circles:
        d = min(d, math.hypot(p[0] - x, p[1] - y) - r)
    for poly in sc.polygons:
        if inside_poly(p, poly):
            return 0.0
    return d


def all_generators():
    gens = [(n, S.get_generator(n)) for n in S.SCENARIOS if n != "random_eval"]
    gens += [(f"random_eval[{k}]", S.get_generator("random_eval", index=k)) for k in range(5)]
    return gens


# --------------------------------------------------------------------------- registry
def test_registry_names_kinds_counts_consistent():
    assert set(S.SCENARIOS) == set(S.SCENARIO_KIND) == set(S.DEFAULT_NUM_ROBOTS)
    assert [n for n, _ in S.STAGE2] == ["train_crossing", "train_narrow_room", "train_wall_gap", "train_circle",
                                        "train_swap_corridor", "train_cluttered", "train_random"]
    for name in S.SCENARIOS:
        assert name in (ROOT / "config/scenarios/README.md").read_text(), f"{name} missing from the format doc"


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError) as exc:
        S.get_generator("circel")
    msg = str(exc.value)
    assert "circel" in msg
    for name in S.SCENARIOS:
        assert name in msg


def test_unknown_option_and_bad_counts_are_value_errors():
    with pytest.raises(ValueError, match="jiter"):
        S.get_generator("circle", jiter=0.0)
    with pytest.raises(ValueError, match="num_robots"):
        S.get_generator("circle", num_robots=0)
    with pytest.raises(ValueError, match="12 robots"):
        S.get_generator("group_swap", num_robots=10)
    for bad in (-1, 5, 1.0, True):
        with pytest.raises(ValueError, match="index"):
            S.get_generator("random_eval", index=bad)
    with pytest.raises(ValueError, match="jitter"):
        S.get_generator("corridor", jitter=-0.1)


def test_stage_lists():
    assert sum(n for _, n in S.STAGE2) == 58
    assert S.STAGE1 == [("random_open", 20)]
    gens = S.stage2_generators()
    assert [g.name for g in gens] == [n for n, _ in S.STAGE2]
    scs = [g(rng(0)) for g in gens]
    assert [sc.num_robots for sc in scs] == [n for _, n in S.STAGE2]
    assert sum(sc.num_robots for sc in scs) == 58
    (g1,) = S.stage1_generators()
    assert g1(rng(0)).num_robots == 20 and g1(rng(0)).name == "random_open"



def test_stage2_mixes():
    assert S.STAGE2_MIXES["paper"] == S.STAGE2
    assert [g.name for g in S.stage2_generators("paper")] == [n for n, _ in S.STAGE2]
    circles = S.stage2_generators("circles")
    assert [(g.name, g.num_robots) for g in circles] == S.STAGE2 + [("train_circle_even", 10),
                                                                    ("train_circle_even", 20)]
    assert sum(g(rng(0)).num_robots for g in circles) == 88
    dense = S.stage2_generators("circles_dense")
    assert [(g.name, g.num_robots) for g in dense] == S.STAGE2 + [("train_circle_even", 20),
                                                                  ("train_circle_even", 30)]
    assert sum(g(rng(0)).num_robots for g in dense) == 108
    # 30 robots do not fit the 4 m evaluation radius with the angle noise: r_min is raised to
    # where 6 sigma of noise still leaves MIN_SEPARATION, 0.6 / (2 sin(pi/30) - 6 * 0.02) m
    assert dense[-1].params["r_min"] == pytest.approx(0.6 / (2 * np.sin(np.pi / 30) - 0.12), rel=1e-6)
    assert dense[-1].params["r_min"] == pytest.approx(6.737, abs=1e-3)
    assert dense[-2].params["r_min"] == 4.0  # 20 robots: the evaluation radius, unchanged
    arrival = S.stage2_generators("circles_arrival")
    assert [(g.name, g.num_robots) for g in arrival] == [(g.name, g.num_robots) for g in circles] + [
        ("train_arrival", 10), ("train_arrival", 10)]
    assert sum(g(rng(0)).num_robots for g in arrival) == 108
    dense_arrival = S.stage2_generators("circles_dense_arrival")
    assert [(g.name, g.num_robots) for g in dense_arrival] == [(g.name, g.num_robots) for g in dense] + [
        ("train_arrival", 10), ("train_arrival", 10)]
    assert sum(g(rng(0)).num_robots for g in dense_arrival) == 128
    converge = S.stage2_generators("circles_arrival_converge")
    assert [(g.name, g.num_robots) for g in converge] == [(g.name, g.num_robots) for g in arrival] + [
        ("train_converge", 12), ("train_converge", 12)]
    assert sum(g(rng(0)).num_robots for g in converge) == 132
    arr_corr = S.stage2_generators("circles_arrival_corridor")
    assert [(g.name, g.num_robots) for g in arr_corr] == [(g.name, g.num_robots) for g in arrival] + [
        ("train_blocked_corridor", 6), ("train_blocked_corridor", 6)]
    assert sum(g(rng(0)).num_robots for g in arr_corr) == 120
    arr_obst = S.stage2_generators("circles_arrival_obstacles")
    assert [(g.name, g.num_robots) for g in arr_obst] == [(g.name, g.num_robots) for g in arrival] + [
        ("train_wall_gap", 8), ("train_cluttered", 8), ("train_narrow_room", 6)]
    assert sum(g(rng(0)).num_robots for g in arr_obst) == 130
    with pytest.raises(ValueError, match="unknown stage-2 mix 'dense'; valid: paper, circles, circles_corridor, circles_dense, circles_arrival, circles_dense_arrival, circles_arrival_converge, circles_arrival_corridor, circles_arrival_obstacles"):
        S.stage2_generators("dense")


def test_custom_stage2_mix():
    # "scenario:robots" entries, in order, repeats kept: the groups of the training simulator
    assert S.stage2_mix_entries("circles") == S.STAGE2_MIXES["circles"]
    mix = "train_wall_gap:8, train_wall_gap:8,train_blocked_corridor:6,train_circle_even:12"
    assert S.stage2_mix_entries(mix) == [("train_wall_gap", 8), ("train_wall_gap", 8),
                                         ("train_blocked_corridor", 6), ("train_circle_even", 12)]
    gens = S.stage2_generators(mix)
    assert [(g.name, g.num_robots) for g in gens] == S.stage2_mix_entries(mix)
    assert [g(rng(3)).num_robots for g in gens] == [8, 8, 6, 12]
    # a mix name inside a custom mix stands for its groups
    assert S.stage2_mix_entries("circles_arrival, train_wall_gap:8") == S.STAGE2_MIXES["circles_arrival"] + [
        ("train_wall_gap", 8)]
    assert S.stage2_mix_entries("paper,paper") == S.STAGE2 + S.STAGE2
    for bad, msg in [("corridor:6", "'corridor' is not a training scenario or a mix; valid scenarios: train_"),
                     ("random_open:20", "'random_open' is not a training scenario"),
                     ("train_wall_gap", "unknown stage-2 mix 'train_wall_gap'"),
                     ("train_wall_gap:0", "'train_wall_gap:0' needs a positive robot count, e.g. train_wall_gap:8"),
                     ("train_wall_gap:8,train_cluttered", "'train_cluttered' needs a positive robot count"),
                     ("train_wall_gap:2.5", "needs a positive robot count"),
                     ("train_wall_gap:\u00b2", "needs a positive robot count"),  # a digit, not a count
                     ("train_wall_gap:8,", "'' is not a training scenario"),
                     ("circles_arrival,dense", "'dense' is not a training scenario or a mix; valid scenarios: train_.*; mixes: paper, ")]:
        with pytest.raises(ValueError, match=msg):
            S.stage2_generators(bad)
    with pytest.raises(ValueError, match="expected a string"):
        S.stage2_mix_entries(None)

# --------------------------------------------------------------------------- every generator
@pytest.mark.parametrize("label,gen", all_generators(), ids=[l for l, _ in all_generators()])
def test_generator_outputs_valid_layouts(label, gen):
    name = label.split("[")[0]
    for seed in SEEDS:
        sc = gen(rng(seed))
        assert isinstance(sc, Scenario)
        sc.validate()
        assert sc.num_robots == S.DEFAULT_NUM_ROBOTS[name] == gen.num_robots
        starts = np.array([r.start[:2] for r in sc.robots])
        goals = np.array([r.goal for r in sc.robots])
        bound = np.array([r.bounding_radius() for r in sc.robots])
        for i in range(sc.num_robots):
            for j in range(i + 1, sc.num_robots):
                need = bound[i] + bound[j]
                assert np.linalg.norm(starts[i] - starts[j]) > need, f"{label} seed {seed}: starts {i},{j} overlap"
                assert np.linalg.norm(goals[i] - goals[j]) > need, f"{label} seed {seed}: goals {i},{j} overlap"
        for i, r in enumerate(sc.robots):
            assert clearance(sc, starts[i]) > bound[i], f"{label}: start {i} touches an obstacle"
            assert clearance(sc, goals[i]) > bound[i], f"{label}: goal {i} touches an obstacle"
            min_trip = 0.3 - 1e-9 if name == "train_arrival" else 1.0  # the last metre by design
            assert np.linalg.norm(goals[i] - starts[i]) > min_trip, f"{label}: robot {i} starts at its goal"
            assert -math.pi - 1e-3 <= r.start[2] <= math.pi + 1e-3
        # time limit rule: ceil(max(floor, factor * longest straight path)), >= for detours
        factor, floor = S.TRAIN_TIME_RULE if name in RANDOMIZED else S.EVAL_TIME_RULE
        if name in FIXED:  # the rule uses the nominal layout, before the start jitter
            nominal = S.get_generator(name, jitter=0, **({"index": int(label[-2])} if "[" in label else {}))(rng(0))
            starts = np.array([r.start[:2] for r in nominal.robots])
        longest = float(np.max(np.linalg.norm(goals - starts, axis=1)))
        assert sc.time_limit == int(sc.time_limit)
        assert sc.time_limit >= max(floor, factor * longest) - 1e-3
        if name not in ("train_wall_gap", "train_narrow_room"):  # these two use the detour length
            assert sc.time_limit == math.ceil(max(floor, factor * longest) - 1e-4)


@pytest.mark.parametrize("name", RANDOMIZED)
def test_randomized_same_seed_same_scenario_different_seed_differs(name):
    gen = S.get_generator(name)
    a, b, c = gen(rng(7)), gen(rng(7)), gen(rng(8))
    assert as_dict(a) == as_dict(b)
    assert as_dict(a) != as_dict(c)
    sa = np.array([r.start for r in a.robots])
    sc_ = np.array([r.start for r in c.robots])
    assert np.max(np.abs(sa - sc_)) > 0.1  # not just a rounding difference


@pytest.mark.parametrize("name", FIXED)
def test_fixed_layout_jitter(name):
    exact = S.get_generator(name, jitter=0)
    a, b = exact(rng(1)), exact(rng(2))
    assert as_dict(a) == as_dict(b)  # seed does not matter without jitter
    jit = S.get_generator(name)
    j1, j1b, j2 = jit(rng(1)), jit(rng(1)), jit(rng(2))
    assert as_dict(j1) == as_dict(j1b)
    assert as_dict(j1) != as_dict(j2)
    d = np.array([np.subtract(r.start, q.start) for r, q in zip(j1.robots, a.robots)])
    d[:, 2] = (d[:, 2] + math.pi) % (2 * math.pi) - math.pi  # headings near +-pi wrap
    assert 0 < np.max(np.abs(d)) < 0.06  # 0.01 std noise, 12+ samples: well under 6 sigma
    assert [r.goal for r in j1.robots] == [r.goal for r in a.robots]  # goals never perturbed


def test_jitter_statistics_on_circle100():
    nominal = S.get_generator("circle100", jitter=0)(rng(0))
    noisy = S.get_generator("circle100", jitter=0.01)(rng(0))
    d = np.array([np.subtract(r.start, q.start) for r, q in zip(noisy.robots, nominal.robots)])
    d[:, 2] = (d[:, 2] + math.pi) % (2 * math.pi) - math.pi
    std = d.std(axis=0)
    assert np.all((std > 0.007) & (std < 0.013)), std  # 300 samples of N(0, 0.01)
    assert np.all(np.abs(d.mean(axis=0)) < 0.003)


def test_generators_pickle_and_accept_int_seed():
    for gen in S.stage2_generators() + [S.get_generator("circle"), S.get_generator("random_eval", index=2)]:
        clone = pickle.loads(pickle.dumps(gen))
        assert as_dict(clone(rng(3))) == as_dict(gen(rng(3)))
        assert as_dict(gen(3)) == as_dict(gen(rng(3)))
    with pytest.raises(TypeError):
        S.get_generator("circle")("not a generator")


# --------------------------------------------------------------------------- circle geometry
@pytest.mark.parametrize("n,radius", [(4, 4.0), (12, 4.0), (20, 4.0), (41, 4.0), (50, 50 * 0.6 / (2 * math.pi)),
                                      (100, 100 * 0.6 / (2 * math.pi))])
def test_circle_nominal_is_exactly_antipodal(n, radius):
    assert S.circle_radius(n) == pytest.approx(radius)
    sc = S.get_generator("circle", num_robots=n, jitter=0)(rng(0))
    assert sc.num_robots == n
    for k, r in enumerate(sc.robots):
        sx, sy, th = r.start
        assert r.goal == (-sx, -sy)  # exact
        assert math.hypot(sx, sy) == pytest.approx(radius, abs=2e-6)
        a = 2 * math.pi * k / n
        assert (sx, sy) == pytest.approx((radius * math.cos(a), radius * math.sin(a)), abs=1e-6)
        face = math.atan2(-sy - sy, -sx - sx)
        assert math.cos(th - face) == pytest.approx(1.0, abs=1e-9)  # faces its goal
        assert r.shape == "disc" and r.radius == 0.12
    assert sc.time_limit == math.ceil(max(20.0, 3 * 2 * radius) - 1e-4)


def test_circle100_and_hand_computed_time_limits():
    sc = S.get_generator("circle100", jitter=0)(rng(0))
    assert sc.num_robots == 100 and sc.name == "circle100"
    assert math.hypot(*sc.robots[0].start[:2]) == pytest.approx(9.549297, abs=1e-6)
    assert sc.time_limit == 58.0  # 3 * 19.0986 = 57.3 -> 58
    assert S.get_generator("circle", jitter=0)(rng(0)).time_limit == 24.0  # 3 * 8 m
    assert S.get_generator("group_swap", jitter=0)(rng(0)).time_limit == 27.0  # 3 * 8.8 m = 26.4
    assert S.get_generator("group_crossing", jitter=0)(rng(0)).time_limit == 24.0  # 3 * 8 m
    assert S.get_generator("corridor", jitter=0)(rng(0)).time_limit == 26.0  # 3 * 8.6 m = 25.8
    assert S.get_generator("noncooperative", jitter=0)(rng(0)).time_limit == 36.0  # 3 * 12 m
    assert S.time_limit_for([1.0], train=True) == 15.0
    assert S.time_limit_for([9.01], train=True) == 19.0
    assert S.time_limit_for([5.0], train=False) == 20.0


def test_heterogeneous_team():
    sc = S.get_generator("heterogeneous", jitter=0)(rng(0))
    assert sc.num_robots == 8
    kinds = [(r.shape, r.radius if r.shape == "disc" else tuple(r.size)) for r in sc.robots]
    assert kinds[:4] == [("disc", 0.12), ("rect", (0.3, 0.3)), ("disc", 0.2), ("rect", (0.4, 0.25))]
    assert kinds[4:] == kinds[:4]  # antipodal partners share a footprint
    for r in sc.robots:
        assert r.goal == (-r.start[0], -r.start[1])
        assert math.hypot(*r.start[:2]) == pytest.approx(4.0, abs=1e-6)


def test_noncooperative_agents_cross_the_circle():
    sc = S.get_generator("noncooperative", jitter=0)(rng(0))
    assert sc.num_robots == 8
    coop, nc = sc.robots[:6], sc.robots[6:]
    assert not any(r.noncooperative for r in coop)
    for r in coop:
        assert r.goal == (-r.start[0], -r.start[1]) and math.hypot(*r.start[:2]) == pytest.approx(4.0, abs=1e-6)
    for r in nc:
        assert r.noncooperative and r.speed == 0.8 and r.shape == "rect" and tuple(r.size) == (0.4, 0.3)
        # the straight line start -> goal passes within 1 m of the centre and is > 8 m long (crosses the circle)
        line = (*r.start[:2], *r.goal)
        assert seg_point_dist(np.zeros(2), line) < 1.0
        assert math.dist(r.start[:2], r.goal) > 8.0
    # the two non-cooperative paths are parallel and 1.6 m apart: they never meet each other
    assert seg_seg_dist((*nc[0].start[:2], *nc[0].goal), (*nc[1].start[:2], *nc[1].goal)) == pytest.approx(1.6)
    for n in (10, 80):  # the lanes move out with the circle: larger teams still validate
        big = S.get_generator("noncooperative", num_robots=n)(rng(0))
        assert big.num_robots == n + 2 and [r.noncooperative for r in big.robots[-3:]] == [False, True, True]


# --------------------------------------------------------------------------- group / corridor layouts
def test_group_swap_and_crossing_layouts():
    sw = S.get_generator("group_swap", jitter=0)(rng(0))
    starts = {tuple(r.start[:2]) for r in sw.robots}
    assert {tuple(r.goal) for r in sw.robots} == starts  # a swap: goals are the other group's starts
    for r in sw.robots:
        assert r.goal == (-r.start[0], r.start[1])
        assert math.cos(r.start[2]) == pytest.approx(-math.copysign(1, r.start[0]))  # facing the other block
    assert sorted({abs(x) for x, _ in starts}) == [3.6, 4.4] and sorted({y for _, y in starts}) == [-0.8, 0.0, 0.8]
    cr = S.get_generator("group_crossing", jitter=0)(rng(0))
    a = [r for r in cr.robots if r.start[2] == 0.0]
    b = [r for r in cr.robots if r.start[2] != 0.0]
    assert len(a) == len(b) == 6
    for r in a:  # +x flow
        assert r.goal[1] == r.start[1] and r.goal[0] - r.start[0] == pytest.approx(8.0)
    for r in b:  # +y flow, perpendicular
        assert r.goal[0] == r.start[0] and r.goal[1] - r.start[1] == pytest.approx(8.0)
    # the paths of the two groups cross inside the central square
    for r in a:
        for q in b:
            assert abs(q.start[0]) <= 0.8 and abs(r.start[1]) <= 0.8
            assert r.start[0] < q.start[0] < r.goal[0] and q.start[1] < r.start[1] < q.goal[1]


def test_corridor_geometry_leaves_room_to_pass():
    sc = S.get_generator("corridor", jitter=0)(rng(0))
    walls = sc.segments
    ys = sorted({w[1] for w in walls if w[1] == w[3]})
    assert ys == [-1.1, 1.1]  # 2.2 m wide
    xs = sorted({w[0] for w in walls if w[0] == w[2]})
    assert xs == [-5.0, 5.0]  # 10 m long
    assert len(sc.polygons) == 2
    for poly in sc.polygons:
        lo_y, hi_y = poly[:, 1].min(), poly[:, 1].max()
        free = 2.2 - (hi_y - lo_y)
        assert free == pytest.approx(1.6)  # each block leaves 1.6 m: two 0.24 m robots pass side by side
    left = [r for r in sc.robots if r.start[0] < 0]
    right = [r for r in sc.robots if r.start[0] > 0]
    assert len(left) == len(right) == 3
    for r in sc.robots:
        assert r.goal == (-r.start[0], r.start[1])


# --------------------------------------------------------------------------- training layouts
def test_random_open_areas_and_trip_lengths():
    for n in (5, 20, 40):
        side = max(8.0, 2.5 * math.sqrt(n))
        for seed in SEEDS:
            sc = S.get_generator("random_open", num_robots=n)(rng(seed))
            assert sc.num_robots == n and len(sc.segments) == len(sc.circles) == len(sc.polygons) == 0
            pts = np.array([r.start[:2] for r in sc.robots] + [r.goal for r in sc.robots])
            assert np.all(np.abs(pts) <= side / 2)
            trips = [math.dist(r.start[:2], r.goal) for r in sc.robots]
            assert min(trips) >= 2.0 and max(trips) <= 8.0
            for P in (pts[:n], pts[n:]):
                d = np.hypot(*(P[:, None] - P[None]).transpose(2, 0, 1))
                assert d[np.triu_indices(n, 1)].min() >= 0.6
    headings = [r.start[2] for r in S.get_generator("random_open")(rng(0)).robots]
    assert np.std(headings) > 1.0  # random headings, not all facing one way


def test_stage2_walls_and_passages():
    # plus-shaped crossing: 12 outline walls, arms 3.2 m wide
    cr = S.get_generator("train_crossing")(rng(0))
    assert len(cr.segments) == 12
    assert sorted({abs(v) for v in cr.segments[:, [0, 1, 2, 3]].ravel()}) == [1.6, 7.0]
    # every robot's start and goal are at opposite arm ends
    for r in cr.robots:
        s, g = np.array(r.start[:2]), np.array(r.goal)
        axis = int(np.argmax(np.abs(s)))
        assert abs(s[axis]) > 4.5 and abs(g[axis]) > 4.5 and np.sign(s[axis]) != np.sign(g[axis])
    # wall gap: the internal wall at y = 0 leaves exactly one 1.6 m gap
    wg = S.get_generator("train_wall_gap")(rng(0))
    inner = [s for s in wg.segments if s[1] == 0.0 and s[3] == 0.0]
    assert len(inner) == 2
    (a, b) = sorted(inner, key=lambda s: s[0])
    assert b[0] - a[2] == pytest.approx(1.6)
    for r in wg.robots:
        assert np.sign(r.start[1]) != np.sign(r.goal[1])  # everyone crosses the wall
    # narrow room: the neck is 2 m wide
    nr = S.get_generator("train_narrow_room")(rng(0))
    neck = [s for s in nr.segments if s[0] == s[2] and abs(s[0]) < 2]
    assert sorted(s[0] for s in neck) == [-1.0, 1.0]
    for r in nr.robots:
        assert np.sign(r.start[1]) != np.sign(r.goal[1])
    # swap corridor: 3 m wide, the two groups swap ends
    sw = S.get_generator("train_swap_corridor")(rng(0))
    assert sorted({s[1] for s in sw.segments if s[1] == s[3]}) == [-1.5, 1.5]
    assert sum(r.start[0] < 0 for r in sw.robots) == 3
    for r in sw.robots:
        assert np.sign(r.start[0]) != np.sign(r.goal[0])
    # cluttered room: 4 room walls + 12 short walls, every gap >= 1 m
    cl = S.get_generator("train_cluttered")(rng(0))
    assert len(cl.segments) == 16
    short = cl.segments[4:]
    assert np.all(np.hypot(short[:, 2] - short[:, 0], short[:, 3] - short[:, 1]) <= 1.3)
    for i in range(len(cl.segments)):
        for j in range(max(i + 1, 4), len(cl.segments)):
            assert seg_seg_dist(cl.segments[i], cl.segments[j]) >= 1.0 - 1e-9, (i, j)


def test_train_circle_varies_radius_and_is_antipodal():
    radii = []
    for seed in range(20):
        sc = S.get_generator("train_circle")(rng(seed))
        rs = [math.hypot(*r.start[:2]) for r in sc.robots]
        for r in sc.robots:
            assert r.goal == (-r.start[0], -r.start[1])
        assert max(rs) - min(rs) <= 0.6 + 1e-9  # radial offset +-0.3 m
        radii.append(np.mean(rs))
    assert min(radii) >= 3.0 - 0.3 and max(radii) <= 6.0 + 0.3
    assert max(radii) - min(radii) > 1.5  # the radius really varies between episodes


def test_train_circle_even_is_evenly_spaced_facing_the_centre_and_antipodal():
    radii = []
    for seed in range(20):
        sc = S.get_generator("train_circle_even", 20)(rng(seed))
        assert sc.num_robots == 20 and sc.name == "train_circle_even"
        pos = np.array([r.start[:2] for r in sc.robots])
        rs = np.hypot(pos[:, 0], pos[:, 1])
        assert np.ptp(rs) < 1e-9  # one radius per episode
        for r in sc.robots:
            assert r.goal == (-r.start[0], -r.start[1])
            to_centre = math.atan2(-r.start[1], -r.start[0])
            assert abs(math.remainder(r.start[2] - to_centre, 2 * math.pi)) < 1.0  # 5 std of 0.2 rad
        ang = np.sort(np.arctan2(pos[:, 1], pos[:, 0]))
        gaps = np.diff(np.r_[ang, ang[0] + 2 * math.pi])
        assert np.all(np.abs(gaps - 2 * math.pi / 20) < 0.15)  # 2 pi / 20 = 0.314, noise 0.02 rad
        assert sc.time_limit == S.time_limit_for([2 * rs[0]], train=True)
        radii.append(rs[0])
    # the evaluation radius (4 m for 20 robots) up to 2 m more
    assert min(radii) >= 4.0 and max(radii) <= 6.0 and max(radii) - min(radii) > 1.0
    with pytest.raises(ValueError, match="0.31 m apart"):
        S.get_generator("train_circle_even", 80, r_min=4.0)
    with pytest.raises(ValueError, match="r_min <= r_max"):
        S.get_generator("train_circle_even", 10, r_min=5.0, r_max=4.0)
    with pytest.raises(ValueError, match="must be >= 0 rad"):
        S.get_generator("train_circle_even", 10, heading_noise=-0.1)

def _walled_corridor(sc):
    """``(hl, hw, blocks)`` of a closed corridor scenario with two blocks: half length and half
    width [m] and the block polygons; asserts one block stands on each wall."""
    seg = np.asarray(sc.segments, float)
    hl, hw = seg[:, [0, 2]].max(), seg[:, [1, 3]].max()
    blocks = [np.asarray(p, float) for p in sc.polygons]
    on_top = [bool(np.isclose(b[:, 1].max(), hw)) for b in blocks]
    on_bottom = [bool(np.isclose(b[:, 1].min(), -hw)) for b in blocks]
    assert sorted(on_top) == [False, True] and sorted(on_bottom) == [False, True]
    return hl, hw, blocks


def test_train_blocked_corridor_leaves_a_passage_and_swaps_ends():
    widths = []
    for seed in range(20):
        sc = S.get_generator("train_blocked_corridor")(rng(seed))
        assert sc.num_robots == 6 and len(sc.polygons) == 2
        hl, hw, blocks = _walled_corridor(sc)  # one block on each wall,
        assert 5.0 <= hl <= 6.0 and 1.0 <= hw <= 1.3
        # each leaving a 1.4-1.8 m passage
        for b in blocks:
            passage = 2 * hw - np.ptp(b[:, 1])
            assert 1.4 - 1e-9 <= passage <= 1.8 + 1e-9
            assert np.isclose(np.ptp(b[:, 0]), 0.8) and 0.8 - 1e-9 <= abs(b[:, 0].mean()) <= 2.5 + 1e-9
        assert (blocks[0][:, 0].mean() < 0) != (blocks[1][:, 0].mean() < 0)  # left and right of the middle
        for r in sc.robots:
            assert (r.start[0] < 0) != (r.goal[0] < 0) and abs(r.start[0]) >= hl - 2.0 - 1e-9
        widths.append(2 * hw)
    assert max(widths) - min(widths) > 0.3  # redrawn every episode
    with pytest.raises(ValueError, match="passage < width"):
        S.get_generator("train_blocked_corridor", passage=(1.4, 2.2))

def test_train_lane_block_puts_every_robot_in_a_blocks_lane():
    def rect_dist(p, b):  # distance from point p to the axis-aligned rectangle b (a polygon)
        dx = max(b[:, 0].min() - p[0], 0.0, p[0] - b[:, 0].max())
        dy = max(b[:, 1].min() - p[1], 0.0, p[1] - b[:, 1].max())
        return math.hypot(dx, dy)

    depths = []
    for seed in range(20):
        sc = S.get_generator("train_lane_block")(rng(seed))
        assert sc.num_robots == 4 and len(sc.polygons) == 2
        hl, hw, blocks = _walled_corridor(sc)
        assert 4.5 <= hl <= 6.0 and 1.0 <= hw <= 1.3
        for b in blocks:
            assert 2 * hw - np.ptp(b[:, 1]) >= S.LANE_BLOCK_MIN_PASSAGE - 1e-9
            assert 0.6 - 1e-9 <= np.ptp(b[:, 0]) <= 1.0 + 1e-9
        depths.append(np.ptp(blocks[0][:, 1]))
        hit = []
        for r in sc.robots:
            (sx, sy), (gx, gy) = r.start[:2], r.goal
            assert (sx < 0) != (gx < 0) and np.sign(sy) == np.sign(gy)  # other end, same lane
            line = [(sx + t * (gx - sx), sy + t * (gy - sy)) for t in np.linspace(0.0, 1.0, 400)]
            blocking = [i for i, b in enumerate(blocks) if min(rect_dist(p, b) for p in line) < r.radius]
            assert len(blocking) == 1  # its straight line runs into exactly one block
            hit.append(blocking[0])
        assert sorted(hit) == [0, 0, 1, 1]  # two robots in each block's lane (one from each end)
    assert max(depths) - min(depths) > 0.15  # redrawn every episode
    with pytest.raises(ValueError, match="passage"):
        S.get_generator("train_lane_block", width=(2.0, 2.6), depth=(0.8, 0.9))
    with pytest.raises(ValueError, match="no lane"):
        S.get_generator("train_lane_block", depth=(0.3, 0.5))


def _check_squeeze_group(sc, group, spacings):
    """One group of a squeeze scenario: abreast 0.5-1 m from one end, the outer robot in the lane
    of the block it meets first, the others spaced towards the other wall, goals mirrored."""
    hl, hw, blocks = _walled_corridor(sc)
    for b in blocks:
        assert 2 * hw - np.ptp(b[:, 1]) >= S.LANE_BLOCK_MIN_PASSAGE - 1e-9
    xs = np.array([r.start[0] for r in group])
    ys = np.array([r.start[1] for r in group])
    assert np.all(np.sign(xs) == np.sign(xs[0])) and np.ptp(xs) < 0.5  # abreast at one end
    assert np.all((hl - np.abs(xs) > 0.25) & (hl - np.abs(xs) < 1.25))  # 0.5-1 m from it
    first = min(blocks, key=lambda b: abs(b[:, 0].mean() - xs[0]))  # the block it meets first
    top = bool(np.isclose(first[:, 1].max(), hw))
    outer = int(np.argmax(ys) if top else np.argmin(ys))
    assert outer == 0
    edge = first[:, 1].min() if top else first[:, 1].max()
    assert abs(ys[0]) + group[0].radius > abs(edge)  # the outer robot's disc is in the block's lane
    gaps = np.abs(np.diff(ys))
    assert np.all(gaps >= 2 * group[0].radius + 0.1 - 1e-9) and np.all(gaps <= 0.7 + 1e-9)
    spacings.append(gaps[0])
    for r in group:
        assert np.allclose(r.goal, (-r.start[0], r.start[1]))  # the mirror at the other end
        assert hw - abs(r.start[1]) >= r.radius + S.OBSTACLE_MARGIN


def test_train_squeeze_corridor_groups_abreast_with_the_outer_lane_blocked():
    spacings = []
    for seed in range(20):
        sc = S.get_generator("train_squeeze_corridor")(rng(seed))
        assert sc.num_robots == 6 and len(sc.polygons) == 2
        for group in (sc.robots[:3], sc.robots[3:]):
            _check_squeeze_group(sc, group, spacings)
        assert np.sign(sc.robots[0].start[0]) != np.sign(sc.robots[3].start[0])  # one group per end
        sc.validate()
    assert max(spacings) - min(spacings) > 0.05
    S.get_generator("train_squeeze_corridor", 8)(rng(0)).validate()
    with pytest.raises(ValueError, match="do not fit abreast"):
        S.get_generator("train_squeeze_corridor", 10)
    with pytest.raises(ValueError, match="spacing"):
        S.get_generator("train_squeeze_corridor", spacing=(0.2, 0.5))


def test_train_squeeze_flow_one_group_from_either_end():
    spacings, ends = [], set()
    for seed in range(20):
        sc = S.get_generator("train_squeeze_flow")(rng(seed))
        assert sc.name == "train_squeeze_flow" and sc.num_robots == 3 and len(sc.polygons) == 2
        _check_squeeze_group(sc, sc.robots, spacings)  # all robots in one group
        ends.add(float(np.sign(sc.robots[0].start[0])))
        sc.validate()
    assert ends == {-1.0, 1.0}  # the end is drawn
    assert max(spacings) - min(spacings) > 0.05
    assert S.get_generator("train_squeeze_flow", 4)(rng(0)).num_robots == 4
    with pytest.raises(ValueError, match="train_squeeze_flow: 5 robots per group do not fit abreast.*at most 4"):
        S.get_generator("train_squeeze_flow", 5)


def test_train_random_obstacles_redrawn_and_spread():
    gen = S.get_generator("train_random")
    a, b = gen(rng(0)), gen(rng(1))
    for sc in (a, b):
        assert len(sc.circles) + len(sc.polygons) == 9
        trips = [math.dist(r.start[:2], r.goal) for r in sc.robots]
        assert min(trips) >= 6.0
        # obstacles pairwise >= 1 m apart (bounding circles)
        obs = [(c[0], c[1], c[2]) for c in sc.circles]
        obs += [(*p.mean(axis=0), float(np.max(np.linalg.norm(p - p.mean(axis=0), axis=1)))) for p in sc.polygons]
        for i in range(len(obs)):
            for j in range(i + 1, len(obs)):
                assert math.dist(obs[i][:2], obs[j][:2]) - obs[i][2] - obs[j][2] >= 1.0 - 1e-9
    assert not np.array_equal(a.circles, b.circles) or len(a.polygons) != len(b.polygons)


def test_train_random_dense_draws_new_layouts_at_the_evaluations_density():
    """random_eval's distribution (15 robots in [-5, 5]^2, goals >= 4 m away, 8 obstacles with
    centres in [-3.5, 3.5]^2) with a new layout every episode, none of them an evaluation layout,
    and the training time limit."""
    gen = S.get_generator("train_random_dense")
    evals = [S.get_generator("random_eval", index=k)(rng(0)) for k in range(5)]
    seen = []
    for seed in range(5):
        sc = gen(rng(seed))
        assert sc.name == "train_random_dense" and sc.num_robots == 15
        assert len(sc.circles) + len(sc.polygons) == 8
        starts = np.array([r.start[:2] for r in sc.robots])
        goals = np.array([r.goal for r in sc.robots])
        assert np.abs(starts).max() <= 5.0 and np.abs(goals).max() <= 5.0
        assert min(math.dist(a, b) for a, b in zip(starts, goals)) >= 4.0
        centres = [c[:2] for c in sc.circles] + [np.mean(p, axis=0) for p in sc.polygons]
        assert np.abs(np.array(centres)).max() <= 3.5
        trips = [math.dist(a, b) for a, b in zip(starts, goals)]
        assert sc.time_limit == S.time_limit_for(trips, train=True)
        for ev in evals:
            assert not np.allclose(starts, [r.start[:2] for r in ev.robots], atol=0.1)
        seen.append(starts)
    assert not np.allclose(seen[0], seen[1])
    assert S.get_generator("train_random_dense", 10)(rng(0)).num_robots == 10


def test_train_arrival_goals_near_their_starts_clear_of_obstacles_and_other_robots():
    trips, behind = [], 0
    for seed in range(20):
        sc = S.get_generator("train_arrival")(rng(seed))
        assert sc.num_robots == 10 and len(sc.circles) + len(sc.polygons) == 4
        assert sc.time_limit == 15.0  # the training floor: a 1.5 m trip at most
        starts = np.array([r.start[:2] for r in sc.robots])
        goals = np.array([r.goal for r in sc.robots])
        assert np.abs(starts).max() <= 3.5 and np.abs(goals).max() <= 3.5
        for i, r in enumerate(sc.robots):
            trip = math.dist(r.start[:2], r.goal)
            assert 0.3 - 1e-9 <= trip <= 1.5 + 1e-9
            trips.append(trip)
            # clear of every obstacle by the sampling margin, and of the other robots' starts
            assert clearance(sc, r.goal) > 0.12 + 0.15 and clearance(sc, r.start[:2]) > 0.12 + 0.15
            others = np.delete(starts, i, axis=0)
            assert np.min(np.hypot(*(others - goals[i]).T)) >= 0.6 - 1e-9
            bearing = math.atan2(r.goal[1] - r.start[1], r.goal[0] - r.start[0]) - r.start[2]
            behind += math.cos(bearing) < 0
        assert np.min([math.dist(goals[i], goals[j]) for i in range(10) for j in range(i)]) >= 0.6 - 1e-9
    assert behind > 50  # of 200: the goal is often behind the robot (uniform headings)
    assert np.ptp(trips) > 1.0
    with pytest.raises(ValueError, match="trip must be"):
        S.get_generator("train_arrival", trip=(0.5, 0.2))


def test_train_converge_robots_side_by_side_on_an_arc_heading_through_the_centre():
    radii, gaps = [], []
    for seed in range(20):
        sc = S.get_generator("train_converge")(rng(seed))
        assert sc.num_robots == 12 and len(sc.circles) == len(sc.polygons) == len(sc.segments) == 0
        starts = np.array([r.start[:2] for r in sc.robots])
        goals = np.array([r.goal for r in sc.robots])
        r = np.hypot(*starts.T)
        assert np.ptp(r) < 1e-9 and 6.0 <= r[0] <= 10.0  # one circle per episode
        radii.append(r[0])
        np.testing.assert_allclose(goals, -starts)  # antipodes: every path passes the centre
        gap = np.hypot(*(starts[1:] - starts[:-1]).T)  # neighbours along the arc, one spacing
        assert np.ptp(gap) < 1e-9 and 0.6 - 1e-9 <= gap[0] <= 0.8
        gaps.append(gap[0])
        assert sc.time_limit == math.ceil(2.0 * 2.0 * r[0] - 1e-4)  # 2 x the trip at 1 m/s
        towards = np.arctan2(-starts[:, 1], -starts[:, 0])
        err = np.angle(np.exp(1j * (np.array([rb.start[2] for rb in sc.robots]) - towards)))
        assert np.abs(err).max() < 1.0 and np.abs(err).mean() < 0.4  # facing the centre, 0.2 rad noise
    assert np.ptp(radii) > 2.0 and np.ptp(gaps) > 0.1
    with pytest.raises(ValueError, match="spacing must be"):
        S.get_generator("train_converge", spacing=(0.4, 0.8))
    with pytest.raises(ValueError, match="r_range must be"):
        S.get_generator("train_converge", r_range=(5.0, 3.0))
    with pytest.raises(ValueError, match="do not fit on half of a 2 m circle"):
        S.get_generator("train_converge", r_range=(2.0, 3.0))



def _open_groups(sc):
    """What the two open-space group scenarios share, checked on one layout: 12 robots, no
    obstacles, starts at least the smallest pitch apart, headings along the trip, the training
    time limit. Returns starts, goals and both turned back so that robot 0 drives along +x."""
    assert sc.num_robots == 12 and len(sc.circles) == len(sc.polygons) == len(sc.segments) == 0
    starts = np.array([r.start[:2] for r in sc.robots])
    goals = np.array([r.goal for r in sc.robots])
    d = np.hypot(*(starts[:, None] - starts[None]).T)[~np.eye(12, dtype=bool)]
    assert d.min() >= 0.7 - 1e-9  # pitch 0.7-0.9 m: no robot closer than the pitch
    heading = np.array([rb.start[2] for rb in sc.robots])
    err = np.angle(np.exp(1j * (heading - np.arctan2(*(goals - starts).T[::-1]))))
    assert np.abs(err).max() < 1.0 and np.abs(err).mean() < 0.4  # facing along the trip
    lengths = np.hypot(*(goals - starts).T)
    assert sc.time_limit == max(15, math.ceil(2.0 * lengths.max() - 1e-4))
    a = math.atan2(*(goals[0] - starts[0])[::-1])  # undo the layout's turn
    rot = np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])
    return starts, goals, starts @ rot.T, goals @ rot.T, d.min()


def test_train_group_swap_two_blocks_pass_through_each_other_to_their_mirror_points():
    pitches, gaps, depths = [], [], set()
    for seed in range(30):
        _, _, p, q, pitch = _open_groups(S.get_generator("train_group_swap")(rng(seed)))
        pitches.append(pitch)
        np.testing.assert_allclose(q[:, 1], p[:, 1], atol=1e-9)  # every goal: the mirror point
        np.testing.assert_allclose(0.5 * (p[:, 0] + q[:, 0]), 0.0, atol=1e-9)  # across one middle line
        assert (p[:6, 0] < 0).all() and (p[6:, 0] > 0).all()  # the blocks on either side
        gap = p[6:, 0].min() - p[:6, 0].max()  # between the front columns
        assert 5.0 - 1e-9 <= gap <= 9.0 + 1e-9
        gaps.append(gap)
        cols = np.unique(np.round(p[:6, 0], 6))
        depths.add(len(cols))
        assert 1 <= len(cols) <= 3
    assert np.ptp(gaps) > 2.0 and np.ptp(pitches) > 0.1 and depths == {1, 2, 3}
    with pytest.raises(ValueError, match="gap must be"):
        S.get_generator("train_group_swap", gap=(6.0, 5.0))


def test_train_group_crossing_two_blocks_cross_at_right_angles_and_end_beyond_the_crossing_point():
    leads, pitches, depths, sides = [], [], set(), set()
    for seed in range(40):
        _, goals, p, q, pitch = _open_groups(S.get_generator("train_group_crossing")(rng(seed)))
        pitches.append(pitch)
        trip = q - p
        # every robot of a block drives the same vector: group A (the first 6) along +x, B along +y or -y
        np.testing.assert_allclose(trip[:6, 1], 0.0, atol=1e-9)
        np.testing.assert_allclose(trip[:6, 0], trip[0, 0], atol=1e-9)
        np.testing.assert_allclose(trip[6:, 0], 0.0, atol=1e-9)
        np.testing.assert_allclose(trip[6:, 1], trip[6, 1], atol=1e-9)
        s = np.sign(trip[6, 1])
        sides.add(s)
        pb, qb = s * p[6:, 1], s * q[6:, 1]  # B's coordinate along its travel
        # each block ends as far beyond the crossing point (the origin) as its front started before it
        np.testing.assert_allclose(p[:6, 0].max() + q[:6, 0].min(), 0.0, atol=1e-9)
        np.testing.assert_allclose(pb.max() + qb.min(), 0.0, atol=1e-9)
        for lead, half in ((-p[:6, 0].max(), np.abs(p[6:, 0]).max()), (-pb.max(), np.abs(p[:6, 1]).max())):
            assert 2.5 - 1e-9 <= lead <= max(5.0, half + 0.9) + 1e-9
            assert lead >= half + 0.7 - 1e-9  # no start in the other block's lane
            leads.append(lead)
        assert np.abs(p[:6, 1]).max() < 3.0 and np.abs(p[6:, 0]).max() < 3.0  # both lanes through the centre
        depths.add(len(np.unique(np.round(p[:6, 0], 6))))
        dg = np.hypot(*(goals[:, None] - goals[None]).T)[~np.eye(12, dtype=bool)]
        assert dg.min() >= 0.7 - 1e-9  # the goals keep the blocks' pitch
    assert np.ptp(leads) > 1.5 and np.ptp(pitches) > 0.1 and depths == {1, 2, 3} and sides == {-1.0, 1.0}
    with pytest.raises(ValueError, match="lead must be"):
        S.get_generator("train_group_crossing", lead=(0.0, 3.0))


@pytest.mark.parametrize("name", ["train_group_swap", "train_group_crossing"])
def test_open_group_scenarios_take_an_even_count_and_refuse_bad_options(name):
    assert S.get_generator(name, 4)(rng(0)).num_robots == 4
    with pytest.raises(ValueError, match="even number of robots"):
        S.get_generator(name, 7)
    with pytest.raises(ValueError, match="pitch must be"):
        S.get_generator(name, pitch=(0.5, 0.8))
    with pytest.raises(ValueError, match="pitch must be"):
        S.get_generator(name, pitch=(0.9, 0.8))
    with pytest.raises(ValueError, match="max_columns must be"):
        S.get_generator(name, max_columns=0)
    with pytest.raises(ValueError, match="max_columns must be"):
        S.get_generator(name, max_columns=1.5)
    with pytest.raises(ValueError, match="lateral_shift must be"):
        S.get_generator(name, lateral_shift=2.0)
    with pytest.raises(ValueError, match="heading_noise must be"):
        S.get_generator(name, heading_noise=-0.1)


def test_random_eval_layouts_fixed_distinct_and_spread():
    layouts = [S.get_generator("random_eval", index=k, jitter=0)(rng(99)) for k in range(5)]
    assert [sc.name for sc in layouts] == [f"random_eval_{k}" for k in range(5)]
    for sc in layouts:
        assert sc.num_robots == 15 and len(sc.circles) + len(sc.polygons) == 8
        assert min(math.dist(r.start[:2], r.goal) for r in sc.robots) >= 4.0
    starts = [tuple(sc.robots[0].start) for sc in layouts]
    assert len(set(starts)) == 5
    # the layout comes from the fixed seed, not from the caller's rng
    again = S.get_generator("random_eval", index=3, jitter=0)(rng(12345))
    assert as_dict(again) == as_dict(layouts[3])


def test_more_robots_than_fit_is_a_clear_error():
    with pytest.raises(ScenarioError, match="could not place"):
        S.get_generator("train_swap_corridor", num_robots=80)(rng(0))


def test_generators_run_in_the_simulator():
    from drl_maca.sim import MultiRobotSim

    gens = S.stage2_generators() + S.stage1_generators()
    sim = MultiRobotSim(gens, seed=0, mode="train")
    sim.reset()
    _, _, term, _, info = sim.step(np.zeros((sim.num_robots, 2)))
    assert sim.num_robots == 78 and not term.any()  # nobody starts in contact with anything
    fixed = [S.get_generator(n) for n in FIXED if n != "circle100"] + [S.get_generator("random_eval", index=k) for k in range(5)]
    sim = MultiRobotSim(fixed, seed=0, mode="eval")
    sim.reset()
    _, _, term, _, info = sim.step(np.zeros((sim.num_robots, 2)))
    assert not term.any()
    assert int(np.sum(~sim.controlled)) == 2  # the noncooperative scenario's two agents


# --------------------------------------------------------------------------- YAML files
def handmade():
    robots = [
        RobotSpec(start=(-4.0, 0.0, 0.0), goal=(4.0, 0.0)),
        RobotSpec(start=(4.0, 0.0, math.pi), goal=(-4.0, 0.0), radius=0.2),
        RobotSpec(start=(0.0, -4.0, 1.5), goal=(0.0, 4.0), shape="rect", size=(0.4, 0.25)),
        RobotSpec(start=(0.0, 4.0, -1.5), goal=(0.0, -4.0), shape="polygon",
                  vertices=[(0.2, 0.0), (0.0, 0.15), (-0.15, 0.0), (0.0, -0.15)]),
        RobotSpec(start=(-6.0, -1.0, 0.1), goal=(6.0, -1.0), shape="rect", size=(0.4, 0.3), noncooperative=True, speed=0.8),
    ]
    return Scenario("hand", robots, segments=[[-7, -5, 7, -5], [-7, 5, 7, 5]], circles=[[2, 2, 0.3]],
                    polygons=[[[-2.5, 1.5], [-1.5, 1.5], [-1.5, 2.5], [-2.5, 2.5]]], time_limit=30.5).validate()


def test_yaml_round_trip_exact(tmp_path):
    cases = [handmade()] + [g(rng(4)) for g in S.stage2_generators()] + [S.get_generator("heterogeneous")(rng(1))]
    for sc in cases:
        p = save_scenario_file(sc, tmp_path / f"{sc.name}.yaml")
        back = load_scenario_file(p)
        assert as_dict(back) == as_dict(sc)
        assert back.name == sc.name and back.time_limit == sc.time_limit
        for r, q in zip(back.robots, sc.robots):
            assert r.start == tuple(float(v) for v in q.start)  # bit-exact floats
            assert r.goal == tuple(float(v) for v in q.goal)
            assert (r.shape, r.noncooperative, r.speed if r.noncooperative else 0) == (q.shape, q.noncooperative, q.speed if q.noncooperative else 0)
        np.testing.assert_array_equal(back.all_segments(), sc.all_segments())
        np.testing.assert_array_equal(back.circles, sc.circles)


def test_shipped_files_match_generators(tmp_path):
    for stem, name, kw in S.BUILTIN_FILES:
        path = SCEN_DIR / f"{stem}.yaml"
        assert path.is_file(), f"{path} missing: run export_builtin('config/scenarios')"
        assert as_dict(load_scenario_file(path)) == as_dict(S.get_generator(name, jitter=0, **kw)(rng(0))), (
            f"{path.name} is stale: regenerate with export_builtin('config/scenarios')")
        assert path.stat().st_size < 20_000
    written = export_builtin(tmp_path)
    assert sorted(p.name for p in written) == sorted(f"{s}.yaml" for s, _, _ in S.BUILTIN_FILES)
    for p in written:  # byte-identical to the committed files
        assert p.read_text() == (SCEN_DIR / p.name).read_text()


def test_readme_example_loads(tmp_path):
    text = (SCEN_DIR / "README.md").read_text()
    block = text.split("## YAML file format", 1)[1].split("```yaml", 1)[1].split("```", 1)[0]
    p = tmp_path / "example.yaml"
    p.write_text(block)
    sc = load_scenario_file(p)
    assert sc.num_robots == 5 and sc.name == "my_scenario" and sc.time_limit == 30.0
    assert [r.shape for r in sc.robots] == ["disc", "disc", "rect", "polygon", "rect"]
    assert [r.radius for r in sc.robots[:2]] == [0.12, 0.2]
    assert sc.robots[4].noncooperative and sc.robots[4].speed == 0.8
    assert len(sc.segments) == 2 and len(sc.circles) == 1 and len(sc.polygons) == 1


GOOD = """\
name: t
time_limit: 20
defaults: {radius: 0.12}
robots:
- {start: [0.0, 0.0, 0.0], goal: [3.0, 0.0]}
- {start: [0.0, 1.0, 0.0], goal: [3.0, 1.0]}
obstacles:
  circles: [[1.5, 3.0, 0.3]]
"""

BAD_CASES = [
    # (id, file text, regex the message must match after "<file>: ")
    ("syntax", "name: t\nrobots: [\n  {start: [0, 0, 0]\n", r"YAML syntax error at line \d+"),
    ("duplicate_key", GOOD.replace("goal: [3.0, 0.0]}", "goal: [3.0, 0.0], goal: [1.0, 1.0]}"), r"duplicate key 'goal'"),
    ("empty", "", r"empty"),
    ("top_not_mapping", "- 1\n- 2\n", r"top level must be a mapping"),
    ("missing_name", GOOD.replace("name: t\n", ""), r"^name: missing required field"),
    ("missing_time_limit", GOOD.replace("time_limit: 20\n", ""), r"^time_limit: missing required field"),
    ("missing_robots", GOOD.split("robots:")[0], r"^robots: missing required field"),
    ("missing_goal", GOOD.replace(", goal: [3.0, 1.0]", ""), r"^robots\[1\]\.goal: missing required field"),
    ("unknown_top_key", GOOD + "obstacle: {}\n", r"^obstacle: unknown key \(did you mean 'obstacles'\?\)"),
    ("robot_typo", GOOD.replace("goal: [3.0, 1.0]}", "goal: [3.0, 1.0], raduis: 0.2}"), r"^robots\[1\]\.raduis: unknown key \(did you mean 'radius'\?\)"),
    ("defaults_typo", GOOD.replace("{radius: 0.12}", "{radus: 0.12}"), r"^defaults\.radus: unknown key"),
    ("obstacles_typo", GOOD.replace("circles:", "circle:"), r"^obstacles\.circle: unknown key \(did you mean 'circles'\?\)"),
    ("goal_three_numbers", GOOD.replace("goal: [3.0, 1.0]", "goal: [3.0, 1.0, 2.0]"), r"^robots\[1\]\.goal: expected 2 numbers, got 3"),
    ("start_string", GOOD.replace("start: [0.0, 1.0, 0.0]", "start: [0.0, abc, 0.0]"), r"^robots\[1\]\.start\[1\]: expected a number, got string 'abc'"),
    ("radius_exponent_text", GOOD.replace("{radius: 0.12}", "{radius: 12e-2}"), r"^defaults\.radius: expected a number, got string '12e-2' \(YAML read it as text"),
    ("time_limit_string", GOOD.replace("time_limit: 20", "time_limit: soon"), r"^time_limit: expected a number, got string 'soon'"),
    ("time_limit_negative", GOOD.replace("time_limit: 20", "time_limit: -5"), r"^time_limit: must be > 0"),
    ("name_number", GOOD.replace("name: t", "name: 12"), r"^name: expected a non-empty string"),
    ("robots_not_list", GOOD.split("robots:")[0] + "robots: 3\n", r"^robots: expected a non-empty list"),
    ("robot_not_mapping", GOOD.replace("- {start: [0.0, 1.0, 0.0], goal: [3.0, 1.0]}", "- 7"), r"^robots\[1\]: expected a mapping"),
    ("bad_shape", GOOD.replace("goal: [3.0, 1.0]}", "goal: [3.0, 1.0], shape: box}"), r"^robots\[1\]\.shape: must be one of disc, rect, polygon"),
    ("rect_without_size", GOOD.replace("goal: [3.0, 1.0]}", "goal: [3.0, 1.0], shape: rect}"), r"^robots\[1\]\.size: missing required field"),
    ("radius_on_rect", GOOD.replace("goal: [3.0, 1.0]}", "goal: [3.0, 1.0], shape: rect, size: [0.3, 0.3], radius: 0.2}"), r"^robots\[1\]\.radius: only used by shape: disc"),
    ("speed_without_noncoop", GOOD.replace("goal: [3.0, 1.0]}", "goal: [3.0, 1.0], speed: 0.5}"), r"^robots\[1\]\.speed: only used by non-cooperative robots"),
    ("noncoop_without_speed", GOOD.replace("goal: [3.0, 1.0]}", "goal: [3.0, 1.0], noncooperative: true}"), r"^robots\[1\]\.speed: missing required field"),
    ("noncoop_not_bool", GOOD.replace("goal: [3.0, 1.0]}", "goal: [3.0, 1.0], noncooperative: 1, speed: 0.5}"), r"^robots\[1\]\.noncooperative: expected true or false"),
    ("defaults_unused_bad_size", GOOD.replace("{radius: 0.12}", "{radius: 0.12, size: [0.3]}"), r"^defaults\.size: expected 2 numbers, got 1"),
    ("negative_radius", GOOD.replace("{radius: 0.12}", "{radius: -0.1}"), r"^defaults\.radius: must be > 0"),
    ("tiny_radius", GOOD.replace("{radius: 0.12}", "{radius: 0.01}"), r"^robots\[0\]\.radius: must be >= 0\.05"),
    ("overlapping_starts", GOOD.replace("start: [0.0, 1.0, 0.0]", "start: [0.1, 0.0, 0.0]"), r"^robots\[1\]\.start: overlaps robots\[0\]\.start"),
    ("overlapping_goals", GOOD.replace("goal: [3.0, 1.0]", "goal: [3.1, 0.0]"), r"^robots\[1\]\.goal: overlaps robots\[0\]\.goal"),
    ("goal_in_circle", GOOD.replace("goal: [3.0, 1.0]", "goal: [1.5, 3.0]"), r"^robots\[1\]\.goal: lies inside or touching obstacles\.circles\[0\]"),
    ("goal_in_polygon", GOOD + "  polygons: [[[2.5, 0.5], [3.5, 0.5], [3.5, 1.5], [2.5, 1.5]]]\n", r"^robots\[1\]\.goal: lies inside obstacles\.polygons\[0\]"),
    ("start_on_segment", GOOD + "  segments: [[-1.0, 0.05, 1.0, 0.05]]\n", r"^robots\[0\]\.start: footprint touches obstacles\.segments\[0\]"),
    ("segment_three_numbers", GOOD + "  segments: [[0.0, 5.0, 1.0]]\n", r"^obstacles\.segments\[0\]: expected 4 numbers, got 3"),
    ("circle_zero_radius", GOOD.replace("[[1.5, 3.0, 0.3]]", "[[1.5, 3.0, 0.0]]"), r"^obstacles\.circles\[0\]\[2\]: radius must be > 0"),
    ("polygon_two_vertices", GOOD + "  polygons: [[[5.0, 5.0], [6.0, 5.0]]]\n", r"^obstacles\.polygons\[0\]: a polygon needs at least 3 vertices"),
    ("polygon_vertex_string", GOOD + "  polygons: [[[5.0, 5.0], [6.0, x], [6.0, 6.0]]]\n", r"^obstacles\.polygons\[0\]\[1\]\[1\]: expected a number"),
    ("obstacles_list", GOOD.split("obstacles:")[0] + "obstacles: [1, 2]\n", r"^obstacles: expected a mapping"),
    ("nonconvex_robot", GOOD.replace("goal: [3.0, 1.0]}", "goal: [3.0, 1.0], shape: polygon, vertices: [[0.2, 0.0], [0.0, 0.2], [-0.2, 0.0], [0.0, -0.2], [0.05, 0.0]]}"), r"^robots\[1\]\.vertices: polygon must be convex"),
    ("inf_number", GOOD.replace("goal: [3.0, 1.0]", "goal: [.inf, 1.0]"), r"^robots\[1\]\.goal\[0\]: expected a finite number"),
]


def test_good_file_loads(tmp_path):
    p = tmp_path / "good.yaml"
    p.write_text(GOOD)
    sc = load_scenario_file(p)
    assert sc.num_robots == 2 and sc.time_limit == 20.0 and sc.robots[1].goal == (3.0, 1.0)
    assert sc.circles.tolist() == [[1.5, 3.0, 0.3]]


@pytest.mark.parametrize("case,text,pattern", BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_file_raises_scenario_error_naming_the_field(tmp_path, case, text, pattern):
    p = tmp_path / f"{case}.yaml"
    p.write_text(text)
    with pytest.raises(ScenarioError) as exc:
        load_scenario_file(p)
    msg = str(exc.value)
    assert type(exc.value) is ScenarioError
    prefix = f"{case}.yaml: "
    assert msg.startswith(prefix), msg
    assert re.search(pattern, msg[len(prefix):]), msg


def test_missing_file_is_scenario_error(tmp_path):
    with pytest.raises(ScenarioError, match=r"^nope\.yaml: file not found"):
        load_scenario_file(tmp_path / "nope.yaml")


def test_resolve_scenario_names_files_and_jitter(tmp_path):
    g = resolve_scenario("circle", num_robots=6)
    assert g(rng(0)).num_robots == 6
    path = SCEN_DIR / "corridor.yaml"
    fixed = resolve_scenario(str(path), jitter=0)
    a, b = fixed(rng(0)), fixed(rng(1))
    assert as_dict(a) == as_dict(b) == as_dict(load_scenario_file(path))
    a.robots[0].start = (0.0, 0.0, 0.0)  # a deep copy: mutating it does not change the next draw
    assert fixed(rng(0)).robots[0].start == (-4.3, -0.6, 0.0)
    noisy = resolve_scenario(path)  # default jitter 0.01
    n1, n2 = noisy(rng(0)), noisy(rng(1))
    assert as_dict(n1) != as_dict(n2) and [r.goal for r in n1.robots] == [r.goal for r in a.robots]
    assert as_dict(resolve_scenario("corridor.yaml", jitter=0)(rng(0))) == as_dict(b)  # bare name -> config/scenarios
    with pytest.raises(ValueError, match="has 6 robots"):
        resolve_scenario(path, num_robots=4)
    with pytest.raises(ValueError, match="only jitter"):
        resolve_scenario(path, index=2)
    with pytest.raises(ValueError, match="not a registered name"):
        resolve_scenario("no_such_scenario")
    with pytest.raises(ScenarioError, match="file not found"):
        resolve_scenario(tmp_path / "missing.yaml")
