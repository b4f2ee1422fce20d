"""The privileged swirl (drl_maca.eval.policies.SwirlController): its bulge by hand, its arcs by
hand, what it does on the evaluation circles (real simulator), where it applies, and its labels
for ``drl-maca demos --teacher swirl`` and ``drl-maca distill --teach-goal`` (teach labels); the
swirl inside NH-ORCA (``SwirlORCAController``, ``swirl-orca``): its preferred velocity by hand,
the circles, an agent on the arc, its labels."""
import math

import numpy as np
import pytest

from drl_maca.eval.demos import collect_demos
from drl_maca.eval.metrics import aggregate
from drl_maca.eval.policies import GroundTruth, SwirlController, make_controller
from drl_maca.eval.runner import ControllerSpec, ScenarioSpec, run_episode
from drl_maca.rl.demos import DemoSet
from drl_maca.rl.distill import DistillConfig, distill, shield_labels, teach_labels
from drl_maca.rl.model_io import load_model
from drl_maca.sim import MultiRobotSim
from drl_maca.sim.scenarios import circle_radius, get_generator

from test_distill import MODEL


def test_the_bulge_by_hand():
    """h = max(min_offset, (2 r + margin) / (2 sin(pi / N))): 4 robots of 0.12 m, margin 0.1:
    0.34 / (2 sin 45 deg) = 0.240 < 0.5, so 0.5; 20 robots: 0.34 / (2 sin 9 deg) = 1.087; with
    min_offset 0.05: 0.240. Bad settings are refused with the setting's name."""
    sw = SwirlController()
    assert sw.offset(4, 0.12) == 0.5
    assert sw.offset(20, 0.12) == pytest.approx(0.34 / (2 * math.sin(math.pi / 20)))
    assert sw.offset(20, 0.12) == pytest.approx(1.0867, abs=1e-4)
    assert SwirlController(min_offset=0.05).offset(4, 0.12) == pytest.approx(0.2404, abs=1e-4)
    for bad in ({"margin": 0.0}, {"min_offset": -1.0}, {"lookahead": float("nan")}, {"centre_tolerance": "x"},
                {"margin": True}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            SwirlController(**bad)
    assert make_controller("swirl").name == "swirl"
    assert make_controller("swirl-replan").name == "swirl-replan" and make_controller("swirl-replan").replan
    with pytest.raises(ValueError, match="replan"):
        SwirlController(replan=1)


def test_the_arcs_by_hand():
    """The 4-robot evaluation circle (radius 4 m, h 0.5 m): robot 0 starts at (4, 0) facing its
    goal (-4, 0); its arc passes through both and bulges 0.5 m to its left (y = -0.5 at x = 0: the
    left of a robot heading -x is -y), so its centre is (0, Ra - h) with Ra = (16 + 0.25) / 1.0
    = 16.25 m. The arc leaves the line at half its central angle, asin(8 / (2 Ra)) = 0.2487 rad;
    the aim 0.6 m along it lies 0.6 / (2 Ra) = 0.0185 rad inside the tangent, at a bearing of
    0.2302 rad: the first action is v = cos(0.2302) = 0.974 m/s and the pure-pursuit turn w = 2
    v_max sin(0.2302) / 0.6 = 0.761 rad/s to the left (within the start's 1 cm / 0.01 rad
    jitter)."""
    sim = MultiRobotSim([get_generator("circle", num_robots=4)], seed=0, mode="eval")
    obs = sim.reset()
    sw = SwirlController()
    sw.reset(sim, 0)
    assert sw.applies
    i = int(np.argmin(np.linalg.norm(sim.state.pos - [4.0, 0.0], axis=1)))
    assert sw.h[i] == 0.5
    assert sw.arc_radius[i] == pytest.approx(16.25, abs=0.01)
    np.testing.assert_allclose(sw.centre[i], [0.0, 15.75], atol=0.05)
    act = sw.act(obs, GroundTruth.from_sim(sim))
    assert act[i, 0] == pytest.approx(math.cos(0.2302), abs=0.01)
    assert act[i, 1] == pytest.approx(2 * math.sin(0.2302) / 0.6, abs=0.04)


def test_the_replanned_arc_by_hand():
    """``replan``: the aim lies on the circle through the robot, the bulge point and the goal.
    Robot 0 of the 4-robot circle (start (4, 0), goal (-4, 0), h 0.5 m: the bulge point (0,
    -0.5), the left of a robot heading -x being -y) put at (2, 0.3): the centre c of that circle
    solves the two perpendicular bisectors, x + 0.4 y = 0.96 (of (2, 0.3) and (0, -0.5)) and
    -8 x + y = 15.75 (of (0, -0.5) and (-4, 0)), so c = (-1.2714, 5.5786); the aim is 0.6 m round
    it clockwise (the robot, the bulge point and the goal lie at falling angles about c). Past
    the midpoint (x < 0) the aim is the goal; on the line through the bulge point and the goal
    ((4, -1)), the bulge point."""
    sim = MultiRobotSim([get_generator("circle", num_robots=4)], seed=0, mode="eval")
    sim.reset()
    sw = SwirlController(replan=True)
    sw.reset(sim, 0)
    i = int(np.argmin(np.linalg.norm(sim.state.pos - [4.0, 0.0], axis=1)))
    np.testing.assert_allclose(sw.bulge[i], [0.0, -0.5], atol=0.02)
    # the start's jitter moves the bulge point and goal by ~1 cm: set them exactly for the hand numbers
    sw.bulge[i], sw.goal[i], sw.mid[i], sw.along[i] = [0.0, -0.5], [-4.0, 0.0], [0.0, 0.0], [-1.0, 0.0]
    p = sim.state.pos.astype(np.float64).copy()
    p[i] = [2.0, 0.3]
    centre = np.array([-1.2714, 5.5786])
    rad = np.linalg.norm(p[i] - centre)
    np.testing.assert_allclose([np.linalg.norm(q - centre) for q in ([0.0, -0.5], [-4.0, 0.0])], rad, atol=1e-3)
    ang = math.atan2(*(p[i] - centre)[::-1]) - 0.6 / rad
    np.testing.assert_allclose(sw.replanned_aim(p)[i], centre + rad * np.array([math.cos(ang), math.sin(ang)]),
                               atol=1e-3)
    p[i] = [-0.5, 0.2]
    np.testing.assert_allclose(sw.replanned_aim(p)[i], [-4.0, 0.0])
    p[i] = [4.0, -1.0]  # on the line through (0, -0.5) and (-4, 0)
    np.testing.assert_allclose(sw.replanned_aim(p)[i], [0.0, -0.5])


@pytest.mark.parametrize("replan", [False, True])
def test_replanned_everyone_arrives_on_the_evaluation_circles(replan):
    """Re-planned or not, every robot of the 12-robot evaluation circle arrives without a
    collision within a few control steps of the straight-line time (real simulator, seed 0)."""
    res = run_episode(SwirlController(replan=replan), get_generator("circle", num_robots=12), 0)
    assert res.metrics["outcomes"] == "1" * 12
    assert 0.0 < aggregate([res.metrics])["extra_time_mean"] < 0.4


@pytest.mark.parametrize("n", [4, 20])
def test_on_the_evaluation_circles_everyone_arrives_and_passes_h_from_the_centre(n):
    """Every robot arrives, nobody collides, the extra time is a few control steps, and each
    robot's closest pass to the centre is its bulge h within 5 cm (real simulator, seed 0)."""
    sw = SwirlController()
    res = run_episode(sw, get_generator("circle", num_robots=n), 0)
    assert res.metrics["outcomes"] == "1" * n
    agg = aggregate([res.metrics])
    assert 0.0 < agg["extra_time_mean"] < (0.2 if n == 4 else 0.6)
    closest = np.linalg.norm(res.traj[:, :, :2], axis=2).min(axis=0)
    np.testing.assert_allclose(closest, sw.h, atol=0.05)
    assert circle_radius(n) == 4.0


def test_it_applies_only_to_antipodal_circles():
    """A circle applies; the group swap (no common middle), a circle with uneven trips and a trip
    shorter than 2 h do not."""
    from drl_maca.sim.scenario import RobotSpec, Scenario

    def applies(generator):
        sim = MultiRobotSim([generator], seed=0, mode="eval")
        sim.reset()
        sw = SwirlController()
        sw.reset(sim, 0)
        return sw.applies

    assert applies(get_generator("circle", num_robots=8))
    assert not applies(get_generator("group_swap"))
    uneven = Scenario("uneven", [RobotSpec(start=(3.0, 0.0, math.pi), goal=(-3.0, 0.0)),
                                 RobotSpec(start=(0.0, 5.0, -math.pi / 2), goal=(0.0, -5.0))], time_limit=30.0)
    assert not applies(uneven)
    short = Scenario("short", [RobotSpec(start=(0.4, 0.0, math.pi), goal=(-0.4, 0.0)),
                               RobotSpec(start=(-0.4, 0.0, 0.0), goal=(0.4, 0.0))], time_limit=30.0)
    assert not applies(short)


def _circle_and_swap_labels(teacher: str, seed: int):
    """One episode of the 6-robot training circle and one of the group swap recorded with the
    test model and ``teacher``'s labels (seeds ``seed`` and ``seed + 100``); checks that the
    circle's labels are finite actions within the bounds and the swap's all NaN NaN."""
    spec = ControllerSpec(MODEL)
    circ, _ = collect_demos(spec, [ScenarioSpec("train_circle_even", 6)], 1, seed=seed, workers=1,
                            all_steps=True, teacher=teacher)
    swap, _ = collect_demos(spec, [ScenarioSpec("train_group_swap", 12)], 1, seed=seed + 100, workers=1,
                            all_steps=True, teacher=teacher)
    assert circ.meta["teacher"] == teacher and np.isfinite(circ.teacher).all()
    assert (circ.teacher[:, 0] >= 0).all() and (circ.teacher[:, 0] <= 1.0 + 1e-6).all()
    assert (np.abs(circ.teacher[:, 1]) <= 1.0 + 1e-6).all()
    assert np.isnan(swap.teacher).all()
    return circ, swap


def test_recorded_as_a_teacher_it_labels_circles_and_leaves_the_rest_nan(tmp_path):
    """``teacher="swirl"``: on a training circle with the evaluation's symmetry every recorded row
    holds the swirl's action (finite, within the bounds); on the group swap every row is NaN NaN
    (no label); the file keeps both through save / load and a join, while half-NaN rows and
    infinite values are refused."""
    circ, swap = _circle_and_swap_labels("swirl", 47000)
    both = DemoSet.load(DemoSet.concat([circ, swap]).save(tmp_path / "both.npz"))
    assert np.isfinite(both.teacher[:len(circ)]).all() and np.isnan(both.teacher[len(circ):]).all()
    half = circ.teacher.copy()
    half[0, 1] = np.nan
    with pytest.raises(ValueError, match="half-NaN"):
        DemoSet(circ.scans, circ.goal, circ.vel, circ.action, circ.meta, teacher=half, clearance=circ.clearance)
    half[0] = np.inf
    with pytest.raises(ValueError, match="infinite"):
        DemoSet(circ.scans, circ.goal, circ.vel, circ.action, circ.meta, teacher=half, clearance=circ.clearance)


def test_teach_labels_by_hand():
    """Another robot 2 m away at the robot's right (beams 40-42 of the newest frame), the goal 3
    m off: the teach label is the teacher's whole action (the shield lets it: nothing ahead).
    No label where the teacher gave none (NaN), where the goal is within teach_goal, where
    nothing is nearer than teach_near, where a return is nearer than teach_clear, or with
    teach_goal None; where the shield cuts the teacher's speed the label is the cut one."""
    model = load_model(MODEL)
    laser = {"fov": math.pi, "range_max": 6.0, "laser_offset": 0.04, "dt": 0.1}
    cfg = DistillConfig(teach_goal=1.0, teach_near=4.0, teach_clear=0.3)
    scans = np.full((6, 3, 512), 6.0, np.float32)
    scans[:, -1, 40:43] = 2.0
    scans[3, -1] = 6.0                   # nothing in view
    scans[4, -1, 40:43] = 0.25           # a robot too near
    scans[5, -1, 255:257] = 0.35         # a return 0.35 m straight ahead: the shield cuts 1 m/s
    teacher = np.array([[0.9, 0.4], [np.nan, np.nan], [0.9, 0.4], [0.9, 0.4], [0.9, 0.4], [1.0, 0.0]], np.float32)
    goal = np.array([[3.0, 0.2], [3.0, 0.2], [0.8, 0.2], [3.0, 0.2], [3.0, 0.2], [3.0, 0.0]])
    tgt, msk = teach_labels(goal, teacher, scans, laser, model.policy, 0.12, cfg)
    assert msk.tolist() == [True, False, False, False, False, True]
    np.testing.assert_allclose(tgt[0], [0.9, 0.4], rtol=1e-6)
    cut, cut_m = shield_labels(np.array([[1.0, 0.0]]), scans[5:6], laser, model.policy, 0.12)
    assert cut_m[0] and cut[0, 0] < 1.0
    np.testing.assert_allclose(tgt[5], cut[0])
    assert not tgt[~msk].any()
    anywhere = DistillConfig(teach_goal=1.0)
    assert teach_labels(goal, teacher, scans, laser, model.policy, 0.12, anywhere)[1].tolist() == \
        [True, False, False, True, True, True]
    assert not teach_labels(goal, teacher, scans, laser, model.policy, 0.12, DistillConfig())[1].any()
    # the turn only: the model's own v (0.3 m/s here) with the teacher's w, the same states
    turn = DistillConfig(teach_goal=1.0, teach_near=4.0, teach_clear=0.3, teach_turn=True)
    means = np.tile([0.3, -0.2], (6, 1))
    t_tgt, t_msk = teach_labels(goal, teacher, scans, laser, model.policy, 0.12, turn, means=means)
    assert t_msk.tolist() == msk.tolist()
    np.testing.assert_allclose(t_tgt[0], [0.3, 0.4], rtol=1e-6)
    np.testing.assert_allclose(t_tgt[5], [0.3, 0.0], atol=1e-6)  # 0.3 m/s: the shield lets it
    with pytest.raises(ValueError, match="means"):
        teach_labels(goal, teacher, scans, laser, model.policy, 0.12, turn)
    with pytest.raises(ValueError, match="one \\(v, w\\) row per teacher row"):
        teach_labels(goal, teacher, scans, laser, model.policy, 0.12, turn, means=means[:3])
    with pytest.raises(ValueError, match="DistillConfig.teach_turn"):
        DistillConfig(teach_goal=1.0, teach_turn=1)
    with pytest.raises(ValueError, match="give teach_goal"):
        DistillConfig(teach_turn=True)
    for bad in ({"teach_goal": -1.0}, {"teach_near": 0.0}, {"teach_clear": float("nan")}):
        with pytest.raises(ValueError, match=f"DistillConfig.{next(iter(bad))}"):
            DistillConfig(**bad)


def test_teach_labels_need_a_teacher_and_are_fitted():
    """States without a teacher's actions are refused for teach labels (with how to record
    them); with the swirl's labels recorded on a circle (real episodes) the teach labels are
    logged first of the extra labels and their gap falls in the fit."""
    model = load_model(MODEL)
    spec = ControllerSpec(MODEL)
    plain, _ = collect_demos(spec, [ScenarioSpec("train_circle_even", 6)], 1, seed=47200, workers=1, all_steps=True)
    with pytest.raises(ValueError, match="drl-maca demos --teacher swirl"):
        distill(model, plain, DistillConfig(epochs=1, teach_goal=1.0))
    taught, _ = collect_demos(spec, [ScenarioSpec("train_circle_even", 6)], 2, seed=47300, workers=1,
                              all_steps=True, teacher="swirl")
    _, _, _, hist = distill(model, taught, DistillConfig(epochs=2, lr=5e-4, seed=1, teach_goal=1.0,
                                                         cruise_clear=2.0))
    first, last = hist[0], hist[-1]
    assert first["teach_labelled"] > 0.3
    assert last["gap_teach"] < first["gap_teach"]
    assert list(first).index("teach_labelled") < list(first).index("cruise_labelled")


def test_the_results_page_names_the_teach_labels():
    """The page's text of a distilled model names the teach labels and their conditions, and says
    nothing of them for a model made without."""
    from dataclasses import asdict

    from drl_maca.eval.results import _distill_text

    on = asdict(DistillConfig(teach_goal=1.0, teach_near=3.9, teach_clear=1.5))
    text = _distill_text({"init_model": "m", "distill": {"settings": on, "samples": 10}})
    assert ("the goal was farther than 1.0 m, a return within 3.9 m, nothing within 1.5 m, driving as it would "
            "(teach labels)") in text
    turn = asdict(DistillConfig(teach_goal=1.0, teach_turn=True))
    assert "farther than 1.0 m, turning as it would at the model's own speed (teach labels)" in \
        _distill_text({"init_model": "m", "distill": {"settings": turn, "samples": 10}})
    off = _distill_text({"init_model": "m", "distill": {"settings": asdict(DistillConfig()), "samples": 10}})
    assert "teach labels" not in off and off.startswith(" Made by `drl-maca distill` from `m`")


def test_nh_orca_step_takes_a_given_preferred_velocity():
    """``nh_orca_step(pref=...)``: a lone robot facing +x with nothing around keeps the given
    preferred velocity (0.8, 0) as its holonomic velocity and drives 0.8 m/s straight on (not the
    goal's direction: the goal is behind it); a pref of the wrong shape or with NaN is refused."""
    from drl_maca.eval.nh_orca import NHORCAParams, NHORCAState, ORCAGroup, nh_orca_step

    params = NHORCAParams(max_error=0.08)
    group = ORCAGroup(1, [], params, 0.1, 1.0)
    state = NHORCAState(eps=np.full(1, 0.08), last_w=np.zeros(1))
    one = np.ones(1, bool)
    args = (group, params, state, np.zeros((1, 2)), np.zeros(1), np.zeros((1, 2)), np.full(1, 0.12),
            np.array([[-5.0, 0.0]]), one, one, np.zeros((0, 4)), 1.0, 1.0)
    act, vh = nh_orca_step(*args, pref=np.array([[0.8, 0.0]]))
    np.testing.assert_allclose(vh, [[0.8, 0.0]], atol=1e-5)
    np.testing.assert_allclose(act, [[0.8, 0.0]], atol=1e-5)
    for bad in (np.zeros((2, 2)), np.array([[np.nan, 0.0]])):
        with pytest.raises(ValueError, match="pref"):
            nh_orca_step(*args, pref=bad)


def test_swirl_orca_prefers_the_swirl_at_full_speed():
    """``SwirlORCAController.preferred``: v_max towards the re-planned swirl's aim, by hand for a
    robot of the 4-robot circle at its start (4, 0) going to (-4, 0): the bulge point is (0, -0.5)
    (0.5 m to its left), so the aim lies below the x axis and the preferred velocity has unit
    length and points left of straight on; its settings name the swirl inside."""
    from drl_maca.eval.policies import SwirlORCAController

    so = make_controller("swirl-orca")
    assert isinstance(so, SwirlORCAController) and so.name == "swirl-orca" and so.swirl.replan
    sim = MultiRobotSim([get_generator("circle", num_robots=4, jitter=0.0)], seed=0, mode="eval")
    sim.reset()
    so.reset(sim, 0)
    assert so.applies
    st = sim.state
    pref = so.preferred(GroundTruth.from_sim(sim))
    np.testing.assert_allclose(np.linalg.norm(pref, axis=1), 1.0)
    i = int(np.argmax(st.pos[:, 0]))  # the robot at (4, 0)
    np.testing.assert_allclose(so.swirl.bulge[i], [0.0, -0.5], atol=1e-6)
    assert pref[i, 0] < -0.9 and pref[i, 1] < -0.05
    assert so.settings()["swirl"]["replan"] is True and so.settings()["name"] == "swirl-orca"


@pytest.mark.parametrize("n", [4, 20])
def test_swirl_orca_on_the_evaluation_circles(n):
    """Where everyone swirls NH-ORCA has almost nothing to do: every robot of the 4- and 20-robot
    evaluation circles arrives, nobody collides, and the extra time is the swirl's within a few
    tenths of a second (real simulator, seed 0; NH-ORCA alone takes 0.67 / 4.45 s on average)."""
    res = run_episode(make_controller("swirl-orca"), get_generator("circle", num_robots=n), 0)
    assert res.metrics["outcomes"] == "1" * n
    assert 0.0 < aggregate([res.metrics])["extra_time_mean"] < (0.25 if n == 4 else 1.2)


def test_swirl_orca_gives_way_to_an_agent_on_the_arc():
    """The 4-robot circle (radius 4 m, no jitter) with a non-cooperative disc standing on robot
    0's bulge point (0, -0.5): the plain swirl avoids nobody and robot 0 hits it; the swirl
    inside NH-ORCA takes every robot round it to its goal (real simulator)."""
    from drl_maca.sim.scenario import RobotSpec, Scenario

    robots = [RobotSpec(start=(4 * math.cos(a), 4 * math.sin(a), a + math.pi), goal=(-4 * math.cos(a), -4 * math.sin(a)))
              for a in (k * math.pi / 2 for k in range(4))]
    robots.append(RobotSpec(start=(0.0, -0.5, 0.0), goal=(1.0, -0.5), noncooperative=True, speed=0.0))
    scene = Scenario("blocked_arc", robots, time_limit=30.0)
    plain = run_episode(SwirlController(margin=0.2, replan=True), scene, 0).metrics
    so = run_episode(make_controller("swirl-orca"), scene, 0).metrics
    assert plain["outcomes"] == "2111." and plain["robot_collisions"] == 1
    assert so["outcomes"] == "1111." and so["robot_collisions"] == 0


def test_swirl_orca_labels_circles_only():
    """``teacher="swirl-orca"``: finite labels within the bounds on a training circle, NaN NaN on
    the group swap (as the swirl: it applies to antipodal circles only); they are not the plain
    swirl's (it gives way to the student's robots, which do not swirl)."""
    circ, _ = _circle_and_swap_labels("swirl-orca", 49000)
    plain, _ = _circle_and_swap_labels("swirl-replan", 49000)
    np.testing.assert_array_equal(circ.scans, plain.scans)  # the same states: the teacher never drives
    assert np.abs(circ.teacher - plain.teacher).max() > 0.1


def test_eval_cli_keeps_swirl_orca_s_own_settings_unless_nh_is_given(tmp_path):
    """``drl-maca eval --policy swirl-orca`` runs with its own defaults (tracking error at most
    0.08 m) beside NH-ORCA's (0.15 m); with ``--nh`` every controller takes NHORCAParams' defaults
    with the overrides (the results file's settings say which)."""
    import json

    from drl_maca.eval.cli import main

    def settings(out, *extra):
        assert main(["--policy", "swirl-orca", "--policy", "nh-orca", "--scenario", "circle:4", "--repeats", "1",
                     "--no-plots", "--out", str(out), *extra]) == 0
        return json.loads((out / "results.json").read_text())["settings"]["methods"]

    own = settings(tmp_path / "own")
    assert own["Swirl-ORCA"]["max_error"] == 0.08 and own["NH-ORCA"]["max_error"] == 0.15
    given = settings(tmp_path / "given", "--nh", "time_horizon=2")
    assert given["Swirl-ORCA"]["max_error"] == given["NH-ORCA"]["max_error"] == 0.15
    assert given["Swirl-ORCA"]["time_horizon"] == given["NH-ORCA"]["time_horizon"] == 2.0
