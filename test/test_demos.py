"""Demonstrations (drl_maca.rl.demos, drl_maca.eval.demos, PPOConfig.demo_imitation): the file
format and its refusals, what the collector records for the planner and for a plain controller,
and the trainer's imitation term (it pulls the policy towards the demonstrated actions, logs,
refuses a changed file on resume and another laser)."""
import csv
import json
from pathlib import Path

import numpy as np
import pytest

from drl_maca.eval.demos import collect_demos, collect_episode, main
from drl_maca.eval.planner import pursue_action
from drl_maca.eval.policies import GroundTruth, make_controller
from drl_maca.eval.runner import ControllerSpec, ScenarioSpec, repeat_seed, run_episode
from drl_maca.rl.config import ConfigError, PPOConfig
from drl_maca.rl.demos import FORMAT, DemoSet, files_digest, laser_meta
from drl_maca.rl.trainer import Trainer
from drl_maca.sim import SimConfig

from test_trainer import SMALL_FAST, open_area

ROOT = Path(__file__).resolve().parents[1]
#: the tenth release (the default until session 35), whose corridor robots 2 and 3 the planner
#: takes past their blocks (the shipped eleventh release learnt those passes from it)
MODEL = str(ROOT / "models" / "stage2_tenth")


def _set(n=5, frames=3, beams=512, seed=0, config=None, **meta):
    rng = np.random.default_rng(seed)
    m = laser_meta(config or SimConfig(frames=frames, num_beams=beams))
    m.update(meta)
    return DemoSet(rng.uniform(0.1, 4.0, (n, frames, beams)), rng.normal(size=(n, 2)),
                   rng.normal(size=(n, 2)), np.column_stack([rng.uniform(0, 1, n), rng.uniform(-1, 1, n)]), m)


def test_demo_file_round_trip_and_refusals(tmp_path):
    """save / load keep every array bit for bit and the meta (with the format); a file that is
    not a demonstration file, a pickle inside, another format, bad shapes, NaN, missing laser
    keys, sets of two lasers and actions beyond the bounds are refused with what is wrong."""
    d = _set(7, source={"policy": "x"})
    p = d.save(tmp_path / "d.npz")
    e = DemoSet.load(p)
    for k in ("scans", "goal", "vel", "action"):
        np.testing.assert_array_equal(getattr(e, k), getattr(d, k))
    assert e.meta["format"] == FORMAT and e.meta["source"] == {"policy": "x"} and len(e) == 7
    two = DemoSet.load_many(f"{p}, {d.save(tmp_path / 'e.npz')}")
    assert len(two) == 14 and two.meta["source"] == [{"policy": "x"}] * 2
    assert files_digest(str(p)) == files_digest([p]) != files_digest([p, p])
    with pytest.raises(FileNotFoundError, match="drl-maca demos"):
        DemoSet.load(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable"):
        DemoSet.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", scans=np.zeros(3))
    with pytest.raises(ValueError, match="lacks"):
        DemoSet.load(tmp_path / "other.npz")
    arrays = {k: getattr(d, k) for k in ("scans", "goal", "vel", "action")}
    np.savez(tmp_path / "pickled.npz", meta=np.array([{"a": 1}], dtype=object), **arrays)
    with pytest.raises(ValueError):  # an object array needs pickle: never loaded
        DemoSet.load(tmp_path / "pickled.npz")
    np.savez(tmp_path / "v0.npz", meta=np.array(json.dumps({**d.meta, "format": "v0"})), **arrays)
    with pytest.raises(ValueError, match="format"):
        DemoSet.load(tmp_path / "v0.npz")
    with pytest.raises(ValueError, match=".npz"):
        d.save(tmp_path / "d.npy")
    m = laser_meta(SimConfig())
    with pytest.raises(ValueError, match="goal"):
        DemoSet(np.zeros((2, 3, 512)), np.zeros((3, 2)), np.zeros((2, 2)), np.zeros((2, 2)), m)
    with pytest.raises(ValueError, match="NaN"):
        DemoSet(np.zeros((2, 3, 512)), np.full((2, 2), np.nan), np.zeros((2, 2)), np.zeros((2, 2)), m)
    with pytest.raises(ValueError, match="lacks"):
        DemoSet(np.zeros((2, 3, 512)), np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)), {})
    with pytest.raises(ValueError, match="frames"):
        DemoSet(np.zeros((2, 2, 512)), np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)), m)
    with pytest.raises(ValueError, match="frames"):
        DemoSet.concat([d, _set(2, frames=2)])
    d.check_compatible(frames=3, beams=512, range_max=4.0, laser_offset=m["laser_offset"])
    with pytest.raises(ValueError, match="range_max 4.0 \\(the run: 6.0\\)"):
        d.check_compatible(range_max=6.0)
    fast = DemoSet(d.scans, d.goal, d.vel, d.action + [[1.0, 0.0]], d.meta)
    with pytest.raises(ValueError, match="bounds"):
        fast.check_compatible()


def test_collector_records_the_planned_steps_of_the_planner_and_every_step_otherwise():
    """Around the shipped model on the evaluation corridor the planner's demonstrations are its
    plans' steps only (the robots it stands or steers, with exactly the actions it took: zero
    while standing, pure pursuit to the passage point while driving), with the robots' own
    observations, and with all_steps every robot-step of the episode, those included; a plain controller's are every step of every robot it drives (their count is
    the episode's robot-steps) and the first is the simulator's first observation."""
    gen = ScenarioSpec("corridor").generator()
    seed = repeat_seed(0, 0)
    planner = make_controller("planner:" + MODEL, threads=1)
    arrays, info = collect_episode(planner, gen, seed)
    assert info["outcomes"] == "111111" and info["demonstrated"] == len(arrays["action"]) > 0
    # the same episode again (deterministic), checking each step from outside
    seen = []

    def hook(obs, actions, state):
        rows = np.flatnonzero(planner.planned & state.active)
        for i in rows.tolist():
            t_go, point, _, speed = planner.plans[i]
            want = np.zeros(2) if planner.t - 1 < t_go else pursue_action(
                state.pos[i], state.theta[i], point, speed, state.w_max)
            np.testing.assert_allclose(actions[i], want, atol=1e-12)
            seen.append((obs.scans[i].copy(), obs.goal[i].copy(), actions[i].copy(), i))

    run_episode(planner, gen, seed, record=False, step_hook=hook)
    assert len(seen) == len(arrays["action"])
    np.testing.assert_array_equal(np.stack([s[0] for s in seen]), arrays["scans"])
    np.testing.assert_array_equal(np.stack([s[1] for s in seen]), arrays["goal"])
    np.testing.assert_allclose(np.stack([s[2] for s in seen]), arrays["action"], atol=1e-6)
    assert {s[3] for s in seen} <= {2, 3, 0, 5} and {2, 3} <= {s[3] for s in seen}  # robots at blocks
    assert info["laser"] == laser_meta(SimConfig(frames=3, laser_offset=planner.inner.laser_offset))
    # --all-steps: every robot-step of the episode, the plans' steps among them with their actions
    every, info_all = collect_episode(planner, gen, seed, all_steps=True)
    res = run_episode(planner, gen, seed, record=False)
    assert len(every["action"]) == int(round(res.travel_time[res.controlled].sum() / 0.1)) > len(arrays["action"])
    assert info_all["outcomes"] == "111111"
    rows = [np.flatnonzero((every["scans"] == sc).all(axis=(1, 2)) & (every["goal"] == g).all(axis=1))
            for sc, g in zip(arrays["scans"], arrays["goal"])]
    assert all(len(r) == 1 for r in rows)
    np.testing.assert_array_equal(every["action"][np.concatenate(rows)], arrays["action"])

    straight = make_controller("straight")
    arrays, info = collect_episode(straight, gen, seed)
    res = run_episode(straight, gen, seed, record=False)
    assert len(arrays["action"]) == int(round(res.travel_time[res.controlled].sum() / 0.1))
    from drl_maca.sim import MultiRobotSim

    sim = MultiRobotSim([gen], seed=seed, mode="eval", config=SimConfig())
    obs = sim.reset()
    np.testing.assert_array_equal(arrays["scans"][0], obs.scans[0])
    np.testing.assert_array_equal(arrays["action"][0],
                                  straight.act(obs, GroundTruth.from_sim(sim))[0].astype(np.float32))


def test_collect_demos_seeds_and_cli(tmp_path, capsys):
    """collect_demos uses the evaluation's seeds rule (the same set with 1 or 2 workers); the
    command writes a loadable file with its source and refuses bad arguments with exit 2."""
    spec, cases = ControllerSpec("straight"), [ScenarioSpec("circle", num_robots=4)]
    one, eps = collect_demos(spec, cases, 2, seed=3, workers=1)
    two, _ = collect_demos(spec, cases, 2, seed=3, workers=2)
    np.testing.assert_array_equal(one.scans, two.scans)
    assert [e["seed"] for e in eps] == [repeat_seed(3, 0), repeat_seed(3, 1)]
    assert one.meta["source"] == {"policy": "straight", "repeats": 2, "seed": 3, "all_steps": False,
                                  "scenarios": [{"spec": "circle", "robots": 4, "options": {}}]}
    out = tmp_path / "s.npz"
    assert main(["--policy", "straight", "--scenario", "circle:4", "--repeats", "1", "--workers", "1",
                 "--out", str(out)]) == 0
    assert "demonstrated robot-steps" in capsys.readouterr().out
    assert len(DemoSet.load(out)) > 0
    for bad, msg in ((["--policy", "straight", "--out", str(out)], "--scenario"),
                     (["--policy", str(tmp_path / "none"), "--scenario", "circle:4", "--out", str(out)], "model"),
                     (["--policy", "straight", "--scenario", "circle:4", "--out", str(tmp_path / "x.npy")], ".npz"),
                     (["--policy", "straight", "--scenario", "nowhere", "--out", str(out)], "unknown scenario")):
        assert main(bad) == 2
        assert msg in capsys.readouterr().err


def test_demo_imitation_pulls_the_policy_to_the_demonstrations_logs_and_resumes_safely(tmp_path):
    """PPOConfig.demo_imitation: demonstrations that turn left hard (w = 0.8 rad/s on observations
    of the run's own task) move the policy's turn on them much more than PPO alone does from the
    same start; progress.csv logs the term; a resume with changed files, demonstrations of another
    laser, and configs that cannot run are refused."""
    gens = [open_area(3, side=4.0, name="open_a")]
    base = dict(SMALL_FAST, t_max=400, epochs_policy=2, epochs_value=1, lr_policy=1e-3)
    probe = Trainer(PPOConfig(**base), 1, tmp_path / "probe", generators=gens, tensorboard=False, stream=None)
    ro = probe.collector.collect(400)
    n = ro.scans.shape[0]
    act = np.column_stack([np.full(n, 0.5), np.full(n, 0.8)])
    demos = DemoSet(ro.scans, ro.goal, ro.vel, act, laser_meta(probe.sim.config))
    path = demos.save(tmp_path / "left.npz")

    def turn_gap(trainer):  # mean |w_policy - 0.8| on the demonstrations
        means = trainer.collector._policy_mean(demos.scans, demos.goal, demos.vel)
        return float(np.mean(np.abs(np.clip(means[:, 1], -1, 1) - 0.8)))

    taught = dict(base, demo_path=str(path), demo_imitation=50.0, demo_batch=64)
    gaps = {}
    for w in (0.0, 50.0):
        tr = Trainer(PPOConfig(**(taught if w else base)), 1, tmp_path / f"r{w}", generators=gens,
                     tensorboard=False, stream=None)
        before = turn_gap(tr)
        rows = tr.train(3)
        gaps[w] = (before, turn_gap(tr))
        with open(tmp_path / f"r{w}" / "progress.csv") as f:
            assert ("demo_imitation" in next(csv.reader(f))) == (w > 0)
        if w:
            assert all(r["demo_imitation"] > 0 for r in rows)
            assert tr.demo_digest == files_digest(str(path))
            assert tr.model_meta()["demos"] == {"path": str(path), "sha256": tr.demo_digest, "samples": n}
        else:
            assert tr.model_meta()["demos"] is None
    assert gaps[0.0][0] == pytest.approx(gaps[50.0][0])  # the same policy at the start
    assert gaps[50.0][1] < 0.7 * gaps[50.0][0]
    assert gaps[50.0][1] < gaps[0.0][1] - 0.05
    # resume: the same files continue, changed ones are refused
    cfg = PPOConfig(**dict(taught, checkpoint_every=1))
    Trainer(cfg, 1, tmp_path / "run", generators=gens, tensorboard=False, stream=None).train(1)
    again = Trainer(cfg, 1, tmp_path / "run", generators=gens, resume=True, tensorboard=False, stream=None)
    assert again.iteration == 1
    DemoSet(demos.scans[:10], demos.goal[:10], demos.vel[:10], act[:10], demos.meta).save(path)
    with pytest.raises(ValueError, match="changed"):
        Trainer(cfg, 1, tmp_path / "run", generators=gens, resume=True, tensorboard=False, stream=None)
    other = DemoSet(demos.scans, demos.goal, demos.vel, act, {**demos.meta, "laser_offset": 0.2})
    for bad_meta, msg in ((other.meta, "laser"), ({**demos.meta, "w_max": 2.0}, "w_max")):
        DemoSet(demos.scans, demos.goal, demos.vel, act, bad_meta).save(tmp_path / "bad.npz")
        with pytest.raises(ValueError, match=msg):
            Trainer(PPOConfig(**dict(taught, demo_path=str(tmp_path / "bad.npz"))), 1, tmp_path / "b",
                    generators=gens, tensorboard=False, stream=None)
    for bad in (dict(demo_imitation=1.0), dict(demo_path=str(path)), dict(demo_imitation=-1.0, demo_path="x.npz"),
                dict(demo_imitation=1.0, demo_path="x.npz", demo_batch=0)):
        with pytest.raises(ConfigError, match="demo"):
            PPOConfig(mode="fast", **bad)
    with pytest.raises(ConfigError, match="demo_imitation"):
        PPOConfig(mode="paper", demo_imitation=1.0, demo_path="x.npz")
    from drl_maca.ros.trainer_node import check_topic_config

    with pytest.raises(ValueError, match="demo_imitation"):
        check_topic_config(PPOConfig(mode="fast", demo_imitation=1.0, demo_path="x.npz"))


def test_teacher_labels_round_trip_join_and_refusals(tmp_path):
    """A set with a teacher's actions and clearances keeps both through save / load and
    concatenation; one of the two alone, a wrong shape, infinite values, a NaN clearance, a
    negative clearance and sets of different teachers joined are refused with what is wrong
    (NaN NaN teacher rows, no label there, are kept); a file without them loads as before
    (None)."""
    from drl_maca.rl.demos import FAR

    d = _set(4, teacher="nh-orca")
    t = np.column_stack([np.linspace(0, 1, 4), np.zeros(4)])
    c = np.array([0.5, 2.0, FAR, 3.0])
    lab = DemoSet(d.scans, d.goal, d.vel, d.action, d.meta, teacher=t, clearance=c)
    e = DemoSet.load(lab.save(tmp_path / "t.npz"))
    np.testing.assert_array_equal(e.teacher, t.astype(np.float32))
    np.testing.assert_array_equal(e.clearance, c.astype(np.float32))
    both = DemoSet.concat([e, e])
    assert len(both) == 8 and both.meta["teacher"] == "nh-orca"
    np.testing.assert_array_equal(both.clearance[4:], e.clearance)
    assert DemoSet.load(d.save(tmp_path / "plain.npz")).teacher is None
    with pytest.raises(ValueError, match="come together"):
        DemoSet(d.scans, d.goal, d.vel, d.action, d.meta, teacher=t)
    with pytest.raises(ValueError, match="clearance must be"):
        DemoSet(d.scans, d.goal, d.vel, d.action, d.meta, teacher=t, clearance=c[:3])
    with pytest.raises(ValueError, match="teacher must be"):
        DemoSet(d.scans, d.goal, d.vel, d.action, d.meta, teacher=t[:, :1], clearance=c)
    with pytest.raises(ValueError, match="teacher holds infinite values or half-NaN rows"):
        DemoSet(d.scans, d.goal, d.vel, d.action, d.meta, teacher=np.full((4, 2), np.inf), clearance=c)
    with pytest.raises(ValueError, match="clearance holds NaN"):
        DemoSet(d.scans, d.goal, d.vel, d.action, d.meta, teacher=t, clearance=np.full(4, np.nan))
    nan_rows = DemoSet(d.scans, d.goal, d.vel, d.action, d.meta, teacher=np.full((4, 2), np.nan), clearance=c)
    assert np.isnan(nan_rows.teacher).all()  # NaN NaN: no label there (the swirl off a circle)
    with pytest.raises(ValueError, match="negative"):
        DemoSet(d.scans, d.goal, d.vel, d.action, d.meta, teacher=t, clearance=-c)
    with pytest.raises(ValueError, match="different teachers"):
        DemoSet.concat([e, _set(3)])


def test_obstacle_clearance_by_hand():
    """A wall from (0, 0) to (2, 0) and a disc of radius 1 at (5, 5): (1, 1) is 1 m from the
    wall, (3, 0) 1 m from its end, (5, 7) 1 m from the disc's surface, (-3, -4) 5 m from the
    wall's end (0, 0); no obstacle: inf."""
    from drl_maca.eval.demos import obstacle_clearance
    from drl_maca.sim.scenario import RobotSpec, Scenario

    robots = [RobotSpec(start=(8.0, 8.0, 0.0), goal=(9.0, 8.0))]
    sc = Scenario("probe", robots, segments=np.array([[0.0, 0.0, 2.0, 0.0]]), circles=np.array([[5.0, 5.0, 1.0]]))
    pos = np.array([[1.0, 1.0], [3.0, 0.0], [5.0, 7.0], [-3.0, -4.0]])
    np.testing.assert_allclose(obstacle_clearance(sc, pos), [1.0, 1.0, 1.0, 5.0])
    assert np.isinf(obstacle_clearance(Scenario("open", robots), pos)).all()


def test_nh_orca_as_its_own_teacher_labels_its_own_actions():
    """Recorded with ``teacher="nh-orca"``, NH-ORCA driving: the teacher's labels are the
    executed actions bit for bit (the same controller on the same ground truth and seed), and
    the clearances of an open circle are FAR; on a group with walls every clearance is finite and
    at least the robot's radius."""
    from drl_maca.rl.demos import FAR

    spec = ControllerSpec("nh-orca")
    d, _ = collect_demos(spec, [ScenarioSpec("train_circle", 6)], 2, seed=45100, workers=1, all_steps=True,
                         teacher="nh-orca")
    assert len(d) > 100 and d.meta["teacher"] == "nh-orca" and d.meta["source"]["teacher"] == "nh-orca"
    np.testing.assert_array_equal(d.teacher, d.action)
    assert (d.clearance == FAR).all()
    w, _ = collect_demos(ControllerSpec(MODEL), [ScenarioSpec("train_squeeze_corridor", 6)], 1, seed=45200,
                         workers=1, all_steps=True, teacher="nh-orca")
    assert (w.clearance < FAR).all() and w.clearance.min() >= 0.1
    assert not np.array_equal(w.teacher, w.action)  # NH-ORCA would drive otherwise than the model
    with pytest.raises(ValueError, match="teacher 'orca'"):
        collect_demos(spec, [ScenarioSpec("train_circle", 6)], 1, teacher="orca")
