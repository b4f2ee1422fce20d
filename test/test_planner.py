"""The privileged lookahead planner (drl_maca.eval.planner): its geometry by hand, and on the
evaluation corridor with the shipped model, where the model alone fails deterministically."""
import json
import math
from pathlib import Path

import numpy as np
import pytest

from drl_maca.eval.planner import (LookaheadPlanner, PlannerParams, YieldParams, YieldPlanner, block_ahead,
                                   planner_kind, planner_model, pursue_action)
from drl_maca.eval.policies import make_controller
from drl_maca.eval.runner import ScenarioSpec, repeat_seed, run_episode

ROOT = Path(__file__).resolve().parents[1]
#: the tenth release (the default until session 35), whose corridor robots 2 and 3 the planner
#: takes past their blocks (the shipped eleventh release learnt those passes from it)
MODEL = str(ROOT / "models" / "stage2_tenth")
#: the eleventh release (the default of sessions 35-37), whose group-swap collisions the conflict planner clears
DEFAULT = str(ROOT / "models" / "stage2_eleventh")
#: seeds of the group swap where DEFAULT alone has a robot collision (validation set A's repeats
#: 0 and 3, drl-maca eval --seed 1000)
SWAP_SEEDS = (repeat_seed(1000, 0), repeat_seed(1000, 3))
#: the evaluation corridor's blocks (config/scenarios/corridor.yaml)
UPPER = [[-1.9, 0.5], [-1.1, 0.5], [-1.1, 1.1], [-1.9, 1.1]]
LOWER = [[1.1, -1.1], [1.9, -1.1], [1.9, -0.5], [1.1, -0.5]]


def test_block_ahead_by_hand():
    """The nearest block in the robot's lane within the look-ahead, and the point beside its
    middle on the corridor's centre side (inner edge -/+ radius + clearance)."""
    blocks = [UPPER, LOWER]
    point, d = block_ahead((-2.5, 0.6), (4.3, 0.6), 0.12, blocks)  # the upper block 0.6 m ahead
    assert d == 1.0
    np.testing.assert_allclose(point, [-1.5, 0.5 - 0.12 - 0.2])
    assert block_ahead((-2.5, -0.6), (4.3, -0.6), 0.12, blocks) is None  # the lower one 3.6 m ahead
    point, d = block_ahead((-2.5, -0.6), (4.3, -0.6), 0.12, blocks, lookahead=4.0)
    np.testing.assert_allclose(point, [1.5, -0.5 + 0.12 + 0.2])
    point, d = block_ahead((2.5, -0.6), (-4.3, -0.6), 0.12, blocks)  # heading -x: the near face is x = 1.9
    assert d == -1.0
    np.testing.assert_allclose(point, [1.5, -0.18])
    assert block_ahead((-1.2, 0.6), (4.3, 0.6), 0.12, blocks) is None  # past the face by more than 0.3 m
    assert block_ahead((-2.5, 0.2), (4.3, 0.2), 0.12, blocks) is None  # 0.2 + 0.17 < 0.5: beside the lane
    assert block_ahead((-2.5, 0.34), (4.3, 0.34), 0.12, blocks) is not None  # 0.34 + 0.17 > 0.5
    point, _ = block_ahead((-2.5, 0.6), (4.3, 0.6), 0.2, blocks, clearance=0.1)
    np.testing.assert_allclose(point, [-1.5, 0.2])


def test_pursue_action_by_hand():
    np.testing.assert_allclose(pursue_action((0, 0), 0.0, (1, 0), 0.6), [0.6, 0.0], atol=1e-12)
    np.testing.assert_allclose(pursue_action((0, 0), 0.0, (1, 1), 0.6), [0.3, 1.0], atol=1e-12)
    np.testing.assert_allclose(pursue_action((0, 0), 0.0, (1, 1), 0.6, w_max=2.0), [0.3, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(pursue_action((0, 0), 0.0, (0, 1), 0.6), [0.0, 1.0], atol=1e-12)  # beside: turn only
    np.testing.assert_allclose(pursue_action((1, 1), math.pi, (0, 1), 0.9), [0.9, 0.0], atol=1e-12)
    np.testing.assert_allclose(pursue_action((0, 0), 0.0, (-1, -0.001), 0.6)[0], 0.0, atol=1e-12)  # behind


def test_planner_params_and_specs_are_checked():
    for bad in (dict(horizon=0), dict(replan_every=1.5), dict(lookahead=-1.0), dict(waits=()),
                dict(waits=(-1,)), dict(speeds=(0.0,)), dict(offsets=(-0.1,)), dict(scenarios="corridor"),
                dict(scenarios=("",))):
        with pytest.raises(ValueError, match="PlannerParams"):
            PlannerParams(**bad)
    assert planner_model("planner:models/stage2") == "models/stage2"
    assert planner_model(" Planner: m ") == "m" and planner_model("models/stage2") is None
    with pytest.raises(ValueError, match="model directory"):
        make_controller("planner:nh-orca")
    with pytest.raises(FileNotFoundError):
        make_controller("planner:/nonexistent/model")


def test_planner_takes_the_corridor_robots_past_their_blocks():
    """On the evaluation corridor the tenth release alone loses robots 2 and 3 at the blocks on
    their left walls (deterministically: 19-20 of 20 repeats on the results page); the planner
    around it plans for them and every robot arrives, on the same seeds. Where no block stands
    in any lane (the 4-robot circle) it drives exactly like the model."""
    gen = ScenarioSpec("corridor").generator()
    alone = make_controller(MODEL, threads=1)
    planned = make_controller("planner:" + MODEL, threads=1)
    assert isinstance(planned, LookaheadPlanner) and planned.name == "stage2_tenth+planner"
    assert planned.frames == alone.frames and planned.sim_laser == alone.sim_laser
    for k in range(2):
        seed = repeat_seed(0, k)
        a = run_episode(alone, gen, seed, record=False)
        p = run_episode(planned, gen, seed, record=False)
        assert a.metrics["outcomes"] in ("113311", "111311", "113111"), a.metrics["outcomes"]
        assert p.metrics["outcomes"] == "111111"
        assert planned.plans_made >= 2  # for robots 2 and 3 at least
    for other in (ScenarioSpec("circle", num_robots=4), ScenarioSpec("random_eval", options=(("index", 3),))):
        a = run_episode(alone, other.generator(), 5)  # random layout 3 has blocks, not a corridor
        p = run_episode(planned, other.generator(), 5)
        assert planned.plans_made == 0
        np.testing.assert_array_equal(a.traj, p.traj)
    assert planned.settings()["planner"] == PlannerParams().to_dict()


def test_cli_names_the_planner(tmp_path):
    from drl_maca.eval.cli import main

    out = tmp_path / "o"
    assert main(["--policy", "planner:" + MODEL, "--suite", "corridor", "--repeats", "1", "--workers", "1",
                 "--no-plots", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    rec = res["records"][0]
    assert rec["policy"] == "stage2_tenth+planner" and rec["arrived"] == 6
    st = res["settings"]["methods"]["stage2_tenth+planner"]
    assert st["model_dir"] == MODEL and st["planner"]["horizon"] == PlannerParams().horizon
    assert main(["--policy", "planner:" + str(tmp_path / "missing"), "--suite", "corridor", "--repeats", "1",
                 "--out", str(tmp_path / "m")]) == 2


# ----------------------------------------------------------------------------- the conflict planner
def test_yield_params_and_specs_are_checked():
    for bad in (dict(horizon=0), dict(replan_every=True), dict(react_within=-3), dict(holds=()),
                dict(holds=((0, 0.0, 0.0),)), dict(holds=((10, 1.5, 0.0),)), dict(holds=((10, 0.0, float("nan")),)),
                dict(holds=((10, 0.0),)), dict(holds=(("ten", 0.0, 0.0),))):
        with pytest.raises(ValueError, match="YieldParams"):
            YieldParams(**bad)
    assert planner_kind("yield:models/stage2") == "yield" and planner_kind(" Planner:m") == "planner"
    assert planner_kind("models/stage2") is None and planner_model("yield: m ") == "m"
    assert isinstance(make_controller("yield:" + DEFAULT), YieldPlanner)
    with pytest.raises(ValueError, match="model directory"):
        make_controller("yield:straight")


def test_yield_plan_modulates_the_inner_action_by_hand():
    """A plan ``(first step, end step, speed scale, turn offset)`` scales ``v`` and adds to ``w``
    (clipped to the robot's limit) from its first step up to, not including, its end step; the
    robots it drove are marked; an inactive robot's action is left alone."""
    from drl_maca.eval.policies import GroundTruth
    from drl_maca.sim import MultiRobotSim

    sim = MultiRobotSim([ScenarioSpec("circle", num_robots=4).generator()], seed=0, mode="eval")
    sim.reset()
    st = GroundTruth.from_sim(sim)
    st.active[3] = False
    planner = YieldPlanner(make_controller("straight"))
    plans = {0: (10, 20, 0.0, 0.0), 1: (10, 20, 0.5, 0.6), 3: (0, 50, 0.0, 0.0)}
    act = np.tile([0.8, 0.7], (4, 1))
    for t, expect in ((9, [[0.8, 0.7], [0.8, 0.7]]), (10, [[0.0, 0.7], [0.4, st.w_max]]),
                      (19, [[0.0, 0.7], [0.4, st.w_max]]), (20, [[0.8, 0.7], [0.8, 0.7]])):
        driven = np.zeros(4, dtype=bool)
        out = planner._apply(act.copy(), t, plans, st, driven)
        np.testing.assert_allclose(out[:2], expect)
        np.testing.assert_allclose(out[2:], [[0.8, 0.7], [0.8, 0.7]])
        assert driven.tolist() == ([True, True, False, False] if 10 <= t < 20 else [False] * 4)
    out = planner._apply(np.tile([0.8, -0.7], (4, 1)), 12, {1: (10, 20, 1.0, -0.6)}, st)
    np.testing.assert_allclose(out[1], [0.8, -st.w_max])


def test_yield_planner_clears_the_eleventh_releases_collisions():
    """Where the eleventh release alone collides (two seeds of the group swap), the
    conflict planner around it plans and nobody collides; where nobody collides (the 4-robot
    circle) it never plans and drives exactly like the model; around the shipped default (a
    model with inverse-range channels) likewise."""
    alone = make_controller(DEFAULT, threads=1)
    planned = make_controller("yield:" + DEFAULT, threads=1)
    assert planned.name == "stage2_eleventh+yield" and planned.frames == alone.frames
    gen = ScenarioSpec("group_swap").generator()
    for seed in SWAP_SEEDS:
        a = run_episode(alone, gen, seed, record=False)
        p = run_episode(planned, gen, seed, record=False)
        assert "2" in a.metrics["outcomes"], a.metrics["outcomes"]
        assert set(p.metrics["outcomes"]) <= {"1", "4"} and "2" not in p.metrics["outcomes"], p.metrics["outcomes"]
        assert planned.plans_made >= 1
    other = ScenarioSpec("circle", num_robots=4).generator()
    a = run_episode(alone, other, 5)
    p = run_episode(planned, other, 5)
    assert planned.plans_made == 0
    np.testing.assert_array_equal(a.traj, p.traj)
    shipped = str(ROOT / "models" / "stage2")
    a12 = run_episode(make_controller(shipped, threads=1), other, 5)
    planned12 = make_controller("yield:" + shipped, threads=1)
    p12 = run_episode(planned12, other, 5)
    assert planned12.plans_made == 0 and set(a12.metrics["outcomes"]) == {"1"}
    np.testing.assert_array_equal(a12.traj, p12.traj)
    assert planned.settings()["yield"] == YieldParams().to_dict()
    from drl_maca.eval.demos import collect_episode

    arrays, info = collect_episode(planned, gen, SWAP_SEEDS[0])  # drl-maca demos --policy yield:DIR
    assert 0 < info["demonstrated"] == len(arrays["action"]) < info["steps"] * 12
    assert collect_episode(planned, other, 5)[1]["demonstrated"] == 0
