"""The evaluation harness end to end: runner, controllers, ``drl-maca eval`` and its outputs."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drl_maca.eval.metrics import OUTCOME_ROBOT_COLLISION, aggregate, path_lengths
from drl_maca.eval.policies import NHORCAController, StraightController, make_controller
from drl_maca.eval.runner import ControllerSpec, ScenarioSpec, evaluate, repeat_seed, run_episode
from drl_maca.sim.scenario import RobotSpec, Scenario
from drl_maca.sim.scenarios import get_generator

RECORD_KEYS = {"policy", "suite", "scenario", "robots", "repeats", "success_rate", "extra_time_mean",
               "extra_time_std", "extra_distance_mean", "extra_distance_std", "avg_speed_mean",
               "avg_speed_std", "collisions", "timeouts"}


def _drl_maca():
    exe = Path(sys.executable).with_name("drl-maca")
    return [str(exe)] if exe.is_file() else [sys.executable, "-m", "drl_maca.cli"]


def _strip_timing(results):
    out = json.loads(json.dumps(results))
    out.pop("elapsed_s", None)
    for r in out["records"]:
        r.pop("elapsed_s", None)
    return out


def test_repeat_seeds_depend_on_seed_and_repeat_only():
    assert repeat_seed(0, 0) == repeat_seed(0, 0)
    assert len({repeat_seed(0, k) for k in range(50)}) == 50
    assert repeat_seed(1, 0) != repeat_seed(0, 0)


def test_every_method_sees_the_same_starts_and_path_lengths_are_consistent():
    gen = get_generator("circle", num_robots=6)
    a = run_episode(StraightController(), gen, seed=repeat_seed(7, 3))
    b = run_episode(NHORCAController(), gen, seed=repeat_seed(7, 3))
    c = run_episode(StraightController(), gen, seed=repeat_seed(7, 4))
    np.testing.assert_array_equal(a.traj[0], b.traj[0])
    assert not np.array_equal(a.traj[0], c.traj[0])  # the jitter differs between repeats
    for ep in (a, b):
        np.testing.assert_allclose(path_lengths(ep.traj), ep.path_length, atol=1e-9)
        # travel time = steps driven x dt, never beyond the episode
        assert np.all(ep.travel_time <= ep.steps * 0.1 + 1e-9)
    # going straight at each other: everyone collides in the middle, nobody is dropped
    assert a.metrics["robot_collisions"] == 6 and a.metrics["success_rate"] == 0.0
    assert a.metrics["outcomes"] == str(OUTCOME_ROBOT_COLLISION) * 6  # every robot's own outcome
    # ... at full speed, every impact listed: six robots driving radially inwards touch their
    # neighbours on the circle first, 60 degrees apart, so each hits one at (180 - 60) / 2 = 60
    # degrees to its left or right. They meet 0.24 m from the centre, where the start jitter
    # (0.01 m, 0.01 rad: up to ~4 cm after 3.8 m) turns that by up to ~10 degrees; straight
    # ahead (0) or beside (90) would be a wrong bearing.
    hits = a.metrics["impacts"]
    assert len(hits) == 6 and all(h["kind"] == "robot" for h in hits)
    assert all(h["speed"] == pytest.approx(1.0) for h in hits)
    np.testing.assert_allclose([abs(h["bearing_deg"]) for h in hits], 60.0, atol=12.0)
    # ... and each hit a neighbour heading 60 degrees off its own (radially inwards from 60
    # degrees further round the circle): none of them "along" (within 45 degrees)
    np.testing.assert_allclose([abs(h["heading_deg"]) for h in hits], 60.0, atol=3.0)
    assert aggregate([a.metrics])["impacts_along"] == 0


def test_noncooperative_robots_are_not_counted_and_not_driven():
    gen = get_generator("noncooperative", num_robots=4)
    ep = run_episode(NHORCAController(), gen, seed=1)
    assert ep.controlled.sum() == 4 and len(ep.controlled) == 6
    assert ep.metrics["robots"] == 4
    assert [o == "." for o in ep.metrics["outcomes"]] == (~ep.controlled).tolist()
    # the two non-cooperative robots drove straight along their lines (y = -0.8 and y = +0.8)
    for i in np.flatnonzero(~ep.controlled):
        ys = ep.traj[:, i, 1]
        assert np.ptp(ys) < 0.05


def test_nh_orca_keeps_off_static_obstacles():
    """A robot whose goal is behind a box (given to pyrvo as a polygon) never touches it."""
    box = [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)]
    robots = [RobotSpec(start=(-3.0, 0.05, 0.0), goal=(3.0, 0.0)),
              RobotSpec(start=(-3.0, 1.5, 0.0), goal=(3.0, -1.0))]
    sc = Scenario("box", robots, polygons=[box], segments=[(-4, -2.5, 4, -2.5)], time_limit=25.0).validate()
    ep = run_episode(NHORCAController(), sc, seed=0)
    assert ep.metrics["obstacle_collisions"] == 0 and ep.metrics["robot_collisions"] == 0
    xy = ep.traj[:, :, :2]
    inside = (np.abs(xy[..., 0]) < 0.5 + 0.12) & (np.abs(xy[..., 1]) < 0.5 + 0.12)
    assert not inside.any()


def test_evaluate_is_reproducible_and_independent_of_workers():
    spec = ControllerSpec("straight")
    case = ScenarioSpec("circle", 4, (), "circle_4")
    one = evaluate(spec, case, repeats=3, seed=11, workers=1)
    two = evaluate(spec, case, repeats=3, seed=11, workers=2)
    assert one["seeds"] == two["seeds"] == [repeat_seed(11, k) for k in range(3)]
    np.testing.assert_equal(one["episodes"], two["episodes"])  # NaN == NaN here
    np.testing.assert_array_equal(one["first"].traj, two["first"].traj)


def test_cli_end_to_end_and_same_seed_same_results(tmp_path):
    out1, out2 = tmp_path / "a", tmp_path / "b"
    args = ["eval", "--policy", "straight", "--policy", "nh-orca", "--suite", "circle", "--robots", "4",
            "--repeats", "2", "--workers", "1"]
    proc = subprocess.run(_drl_maca() + args + ["--out", str(out1)], capture_output=True, text=True,
                          timeout=600, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert proc.returncode == 0, proc.stderr
    res = json.loads((out1 / "results.json").read_text())
    assert len(res["records"]) == 2
    for r in res["records"]:
        assert RECORD_KEYS <= set(r)
        assert r["suite"] == "circle" and r["scenario"] == "circle_4" and r["robots"] == 4 and r["repeats"] == 2
        assert 0.0 <= r["success_rate"] <= 1.0
        assert 0 <= r["collisions"] <= 8 and 0 <= r["timeouts"] <= 8
        assert r["arrived"] + r["collisions"] + r["timeouts"] == 8
        assert len(r["seeds"]) == 2 and len(r["episodes"]) == 2
    straight, nh = res["records"]
    assert straight["policy"] == "Straight" and straight["success_rate"] == 0.0 and straight["collisions"] == 8
    assert straight["extra_time_mean"] is None  # no successful robot: no value, not 0
    assert straight["failures_by_robot"] == {str(i): {"robot_collision": 2} for i in range(4)}
    assert nh["policy"] == "NH-ORCA" and nh["success_rate"] == 1.0 and nh["collisions"] == 0
    assert 0.0 <= nh["extra_time_mean"] < 10.0 and nh["extra_time_std"] >= 0.0
    assert -0.1 <= nh["extra_distance_mean"] < 2.0
    assert 0.3 < nh["avg_speed_mean"] <= 1.0
    st = res["settings"]
    assert st["seed"] == 0 and st["repeats"] == 2
    assert st["machine"]["cpu_count"] >= 1 and st["machine"]["numpy"] == np.__version__  # where it ran
    assert "start_jitter" in st["symmetry_breaking"] and "NH-ORCA" in st["symmetry_breaking"]["methods"]
    assert st["methods"]["NH-ORCA"]["time_horizon"] > 0
    md = (out1 / "results.md").read_text()
    assert "NH-ORCA (paper)" in md and "| Success Rate |" in md and "0.622 / 0.080" in md
    assert "- Straight, circle_4: robot 0 in 2 of 2 (robot collision 2); robot 1 in 2 of 2" in md
    assert "- NH-ORCA, circle_4" not in md and nh["failures_by_robot"] == {}
    assert (out1 / "table.md").is_file()
    assert (out1 / "plots" / "circle_4__NH-ORCA.png").stat().st_size > 1000
    assert (out1 / "plots" / "circle_4__Straight.png").is_file()

    from drl_maca.cli import main

    assert main(args + ["--out", str(out2), "--no-plots"]) == 0
    res2 = json.loads((out2 / "results.json").read_text())
    assert _strip_timing(res) == _strip_timing(res2)


def test_cli_errors_are_clear(tmp_path, capsys):
    from drl_maca.eval.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["--policy", "straight", "--suite", "nope", "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert main(["--policy", str(tmp_path / "missing_model"), "--suite", "circle", "--robots", "4",
                 "--repeats", "1", "--out", str(tmp_path / "o")]) == 2
    assert "not a model directory" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nrobots: []\n")
    assert main(["--policy", "straight", "--scenario-file", str(bad), "--repeats", "1",
                 "--out", str(tmp_path / "o2")]) == 2
    assert "bad.yaml" in capsys.readouterr().err
    assert main(["--policy", "straight", "--suite", "circle", "--robots", "4,x", "--out", str(tmp_path / "o3")]) == 2
    assert main(["--policy", "nh-orca", "--suite", "circle", "--nh", "bogus=1", "--out", str(tmp_path / "o4")]) == 2


def test_cli_scenario_evaluates_a_registered_training_generator(tmp_path, capsys):
    """--scenario NAME[:N]: any registered generator (here a training group), the same episodes as
    the runner's evaluate() on that generator with the same seeds; bad names and counts are clear
    errors."""
    from drl_maca.eval.cli import main
    from drl_maca.eval.runner import ControllerSpec, ScenarioSpec, evaluate

    out = tmp_path / "o"
    assert main(["--policy", "nh-orca", "--scenario", "train_group_swap:4", "--repeats", "2", "--seed", "5",
                 "--workers", "1", "--no-plots", "--out", str(out)]) == 0
    (rec,) = json.loads((out / "results.json").read_text())["records"]
    assert rec["scenario"] == "train_group_swap_4" and rec["robots"] == 4 and rec["repeats"] == 2
    assert rec["arrived"] + rec["collisions"] + rec["timeouts"] == 8
    ref = evaluate(ControllerSpec("nh-orca"), ScenarioSpec("train_group_swap", 4), repeats=2, seed=5)
    assert rec["seeds"] == ref["seeds"]
    assert rec["success_rate"] == ref["aggregate"]["success_rate"]
    keys = ("arrived", "robot_collisions", "obstacle_collisions", "timeouts", "success_rate")
    assert [[e[k] for k in keys] for e in rec["episodes"]] == [[e[k] for k in keys] for e in ref["episodes"]]
    assert rec["extra_time_mean"] == pytest.approx(ref["aggregate"]["extra_time_mean"], nan_ok=True)
    gen = ScenarioSpec("train_group_swap", 4).generator()
    a, b = (gen(np.random.default_rng(s)) for s in ref["seeds"])
    assert not np.allclose([r.start for r in a.robots], [r.start for r in b.robots])  # a layout per repeat
    capsys.readouterr()
    for bad, msg in (("train_nope", "unknown scenario 'train_nope'"), ("train_group_swap:x", "integer >= 1"),
                     ("train_group_swap:7", "even number of robots")):
        assert main(["--policy", "straight", "--scenario", bad, "--repeats", "1", "--out", str(tmp_path / "e")]) == 2
        assert msg in capsys.readouterr().err
    assert main(["--policy", "straight", "--scenario", "train_group_swap", "--jitter", "0.1", "--repeats", "1",
                 "--out", str(tmp_path / "e")]) == 2
    assert "does not take 'jitter'" in capsys.readouterr().err


def test_make_controller_rejects_unknown_policy(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a model directory"):
        make_controller(str(tmp_path))
    assert make_controller("NH-ORCA").name == "nh-orca"


def test_learned_controller_runs_a_saved_model(tmp_path):
    """An (untrained) model directory goes through the same path as a trained one: it acts on its
    own observations only, within the action bounds, deterministically."""
    from drl_maca.eval.policies import LearnedController
    from drl_maca.rl.model_io import save_model
    from drl_maca.rl.network import PolicyNet
    from drl_maca.rl.normalizer import ObsNormalizer

    model = tmp_path / "tiny"
    save_model(model, PolicyNet(512, 3, 1.0, 1.0, seed=0), None, ObsNormalizer(512, 3), {"note": "test"})
    ctrl = make_controller(str(model))
    assert isinstance(ctrl, LearnedController) and ctrl.name == "tiny"
    sc = Scenario("pair", [RobotSpec(start=(-2.0, 0.0, 0.0), goal=(2.0, 0.0)),
                           RobotSpec(start=(2.0, 0.3, 3.1), goal=(-2.0, 0.3))], time_limit=3.0).validate()
    a = run_episode(ctrl, sc, seed=5)
    b = run_episode(ctrl, sc, seed=5)
    np.testing.assert_array_equal(a.traj, b.traj)
    m = a.metrics
    assert a.steps <= 30
    assert m["robots"] == 2 and m["arrived"] + m["robot_collisions"] + m["obstacle_collisions"] + m["timeouts"] == 2
    steps = np.diff(a.traj[:, :, :2], axis=0)
    assert np.all(np.hypot(steps[..., 0], steps[..., 1]) <= 1.0 * 0.1 + 1e-9)  # v <= v_max


def test_the_evaluation_puts_the_laser_where_the_model_was_trained_with_it(tmp_path):
    """A model's ``laser.offset`` (0.05 m here; the shipped stage 1: 0.08, stage 2: 0) is where
    run_episode's simulator mounts the laser; an explicit SimConfig still wins."""
    from drl_maca.eval.policies import LearnedController
    from drl_maca.rl.model_io import save_model
    from drl_maca.rl.network import PolicyNet
    from drl_maca.rl.normalizer import ObsNormalizer
    from drl_maca.sim import SimConfig

    class Spy(LearnedController):
        def reset(self, sim, seed=0):
            self.seen = sim.config.laser_offset
            super().reset(sim, seed)

    model = tmp_path / "ahead"
    save_model(model, PolicyNet(512, 3, 1.0, 1.0, seed=0), None, ObsNormalizer(512, 3), {"note": "t"},
               laser={"beams": 512, "fov_rad": np.pi, "range_max": 4.0, "offset": 0.05})
    ctrl = Spy(str(model))
    assert ctrl.laser_offset == 0.05 and ctrl.settings()["laser_offset"] == 0.05
    sc = Scenario("one", [RobotSpec(start=(0.0, 0.0, 0.0), goal=(1.0, 0.0))], time_limit=0.5).validate()
    run_episode(ctrl, sc, seed=0)
    assert ctrl.seen == 0.05
    run_episode(ctrl, sc, seed=0, config=SimConfig(laser_offset=0.02))
    assert ctrl.seen == 0.02


def test_a_scanner_elsewhere_is_simulated_and_reprojected_to_the_models_laser(tmp_path):
    """--scanner-offset: the simulator renders the robots' own scanner (a 270 deg, 768-beam
    scanner 0.1 m ahead here) and the controller feeds the policy those scans re-projected to
    the model's laser (0.05 m ahead, 512 beams); re-projecting only the newest frame of each
    robot gives the same stack as re-projecting all three."""
    import math

    from drl_maca.eval.cli import main
    from drl_maca.eval.policies import LearnedController, SimulatedScanner
    from drl_maca.rl.model_io import save_model
    from drl_maca.rl.network import PolicyNet
    from drl_maca.rl.normalizer import ObsNormalizer

    model = tmp_path / "m"
    save_model(model, PolicyNet(512, 3, 1.0, 1.0, seed=0), None, ObsNormalizer(512, 3), {"note": "t"},
               laser={"beams": 512, "fov_rad": np.pi, "range_max": 4.0, "offset": 0.05})
    scanner = SimulatedScanner(offset=0.1, fov=1.5 * math.pi, beams=768)
    seen = []

    class Spy(LearnedController):
        def reset(self, sim, seed=0):
            self.cfg = sim.config
            super().reset(sim, seed)

        def act(self, obs, state):
            fresh = self.reprojector(obs.scans, -0.5 * self._src.fov, self._src.angle_increment)
            a = super().act(obs, state)
            seen.append((obs.scans.shape, np.array_equal(self._prev[1], fresh)))
            return a

    ctrl = Spy(str(model), scanner=scanner)
    sc = Scenario("pair", [RobotSpec(start=(-2.0, 0.0, 0.0), goal=(2.0, 0.0)),
                           RobotSpec(start=(2.0, 0.3, 3.1), goal=(-2.0, 0.3))], time_limit=2.0).validate()
    run_episode(ctrl, sc, seed=1)
    assert (ctrl.cfg.laser_offset, ctrl.cfg.num_beams, ctrl.cfg.fov) == (0.1, 768, 1.5 * math.pi)
    assert len(seen) >= 10 and all(shape == (2, 3, 768) and same for shape, same in seen)
    assert ctrl.settings()["scanner"] == {"offset": 0.1, "fov": 1.5 * math.pi, "beams": 768}
    with pytest.raises(ValueError, match="num_beams"):
        SimulatedScanner(offset=0.1, beams=1)
    out = tmp_path / "o"
    assert main(["--policy", str(model), "--policy", "straight", "--suite", "circle", "--robots", "4",
                 "--repeats", "1", "--workers", "1", "--no-plots", "--scanner-offset", "0.1",
                 "--scanner-fov", "270", "--scanner-beams", "768", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["settings"]["methods"]["m"]["scanner"]["beams"] == 768
    assert main(["--policy", "straight", "--suite", "circle", "--robots", "4", "--scanner-fov", "270",
                 "--out", str(tmp_path / "o2")]) == 2


def test_results_page_runs_each_method_once_and_reuses_finished_evaluations(tmp_path):
    """drl-maca results: one page with the model, the model with the safety shield and the stall
    recovery (policy_node's defaults) and the baseline on the same seeds; a second run reuses the
    finished evaluations (same records, no new episodes); a changed model is evaluated again;
    --no-recovery leaves the recovery out, --no-shield both."""
    import json

    from drl_maca.eval import results as results_mod
    from drl_maca.rl.model_io import save_model
    from drl_maca.rl.network import PolicyNet
    from drl_maca.rl.normalizer import ObsNormalizer

    model = tmp_path / "tiny"
    save_model(model, PolicyNet(512, 3, 1.0, 1.0, seed=0), None, ObsNormalizer(512, 3), {"note": "a"})
    out = tmp_path / "page"
    argv = ["--model", str(model), "--baseline", "straight", "--out", str(out), "--suite", "circle",
            "--robots", "4", "--repeats", "2", "--workers", "1"]
    assert results_mod.main(argv) == 0
    page = (out / "README.md").read_text()
    assert "| Success Rate | tiny |" in page and "Straight" in page and "(paper)" in page
    assert "- Straight, circle_4: robot 0 in 2 of 2 (robot collision 2)" in page  # head-on at the centre
    assert (f"Generated by `drl-maca results --model {model} --baseline straight --out {out} "
            f"--repeats 2 --circle100-repeats 10 --seed 0 --robots 4 --suite circle`") in page  # the command that repeats it
    assert (out / "figures" / "circle_4__tiny.png").is_file()
    first = json.loads((out / "circle" / "tiny" / "results.json").read_text())
    base = json.loads((out / "circle" / "straight" / "results.json").read_text())
    shielded = json.loads((out / "circle" / "tiny_shield_recovery" / "results.json").read_text())
    assert first["records"][0]["seeds"] == base["records"][0]["seeds"] == shielded["records"][0]["seeds"]
    assert "| tiny+shield+recovery |" in page and "safety shield" in page and "stall recovery" in page
    method = shielded["settings"]["methods"]["tiny+shield+recovery"]
    assert method["shield"]["horizon"] == 0.3 and method["recovery"]["stall_time"] == 5.0
    assert first["settings"]["methods"]["tiny"]["shield"] is None
    assert first["settings"]["methods"]["tiny"]["recovery"] is None
    mtime = (out / "circle" / "tiny" / "results.json").stat().st_mtime_ns
    assert results_mod.main(argv) == 0
    assert (out / "circle" / "tiny" / "results.json").stat().st_mtime_ns == mtime  # reused
    save_model(model, PolicyNet(512, 3, 1.0, 1.0, seed=1), None, ObsNormalizer(512, 3), {"note": "b"})
    assert results_mod.main(argv) == 0
    assert (out / "circle" / "tiny" / "results.json").stat().st_mtime_ns != mtime  # re-run
    from drl_maca.bench import describe_machine

    assert f"Evaluated on {describe_machine(first['settings']['machine'])}." in page
    # an evaluation from before the machine was recorded: the page says which
    old = json.loads((out / "circle" / "straight" / "results.json").read_text())
    del old["settings"]["machine"]
    (out / "circle" / "straight" / "results.json").write_text(json.dumps(old))
    assert results_mod.main(argv) == 0
    assert "Evaluated on several machines: " in (out / "README.md").read_text()
    assert "not recorded: Straight (circle)" in (out / "README.md").read_text()
    assert results_mod.main(argv + ["--out", str(tmp_path / "plain"), "--no-shield"]) == 0
    assert not (tmp_path / "plain" / "circle" / "tiny_shield_recovery").exists()
    assert "tiny+shield" not in (tmp_path / "plain" / "README.md").read_text()
    assert results_mod.main(argv + ["--out", str(tmp_path / "shield"), "--no-recovery"]) == 0
    alone = json.loads((tmp_path / "shield" / "circle" / "tiny_shield" / "results.json").read_text())
    assert alone["settings"]["methods"]["tiny+shield"]["recovery"] is None
    assert "--no-recovery`" in (tmp_path / "shield" / "README.md").read_text()
    assert not (tmp_path / "shield" / "circle" / "tiny_shield_recovery").exists()


def test_results_page_states_the_from_scratch_training_of_a_continued_model():
    from drl_maca.eval.results import _lineage_text

    meta = {"lineage": [{"stage": 2, "iterations": 600}, {"stage": 2, "iterations": 801},
                        {"stage": 1, "iterations": 450}],
            "lineage_total": {"robot_steps": 17058010, "wall_time_s": 10581.233, "runs": 3}}
    assert _lineage_text(meta) == (
        "; from scratch, with the runs it was initialised from: 17058010 robot-steps, 10581 s of "
        "training in 3 runs (stage 1 450 it., stage 2 801 it., stage 2 600 it.)")
    assert _lineage_text({"lineage_total": None, "lineage": meta["lineage"]}) == ""
    assert _lineage_text({}) == ""


def test_results_page_states_where_the_laser_is_and_where_it_was_trained():
    from drl_maca.eval.results import _laser_text

    moved = {"laser_moved": {"trained_offset": 0.08, "offset": 0.04}}
    assert _laser_text({"offset": 0.04}, moved) == (
        " Its laser is simulated 0.04 m ahead of the robot centre (model.json `laser.offset`; "
        "trained with it 0.08 m ahead, `training.laser_moved`).")
    assert _laser_text({"offset": 0.0}, {}) == (
        " Its laser is simulated 0 m ahead of the robot centre (model.json `laser.offset`).")
    assert _laser_text({}, moved) == "" and _laser_text(None, {}) == ""


def test_results_page_states_a_speed_gain_other_than_one():
    from drl_maca.eval.results import _v_gain_text

    assert _v_gain_text({"v_gain": 1.05}) == (
        " Its mean speed is sigmoid(x) × 1.05 × v_max, clipped to v_max (model.json "
        "`architecture.v_gain`; the paper: sigmoid(x) × v_max).")
    assert _v_gain_text({"v_gain": 1.0}) == "" and _v_gain_text({}) == "" and _v_gain_text(None) == ""
