"""Conflict starts (drl_maca.sim.conflicts, drl_maca.eval.conflicts, PPOConfig.conflict_bank):
the cut of an episode by hand, a real head-on collision cut and replayed, the bank file and its
refusals, the generator's fillers and draws, the mix's train_conflicts group in the trainer
(and its refusal of a changed bank on resume), and the `drl-maca conflicts` command."""
import dataclasses
import json
import math

import numpy as np
import pytest

from drl_maca.eval.conflicts import conflict_steps, cut_episode, main, mine, replay
from drl_maca.eval.policies import StraightController
from drl_maca.eval.runner import ControllerSpec, ScenarioSpec, episode_config, run_episode
from drl_maca.rl import train_cli
from drl_maca.rl.config import ConfigError, PPOConfig
from drl_maca.rl.demos import files_digest
from drl_maca.rl.trainer import Trainer, stage_generators
from drl_maca.sim import RobotSpec, Scenario, SimConfig
from drl_maca.sim.conflicts import (BANK_FORMAT, CONFLICT_GROUP, FILLER_MARGIN, FILLER_PITCH, FILLER_TRIP,
                                    ConflictGenerator, load_bank, save_bank, snapshot_scenario,
                                    with_fillers)
from drl_maca.sim.scenario import ScenarioError
from drl_maca.sim.scenarios import stage2_generators, stage2_mix_entries, time_limit_for

from test_trainer import SMALL_FAST


def _three():
    """Three discs and a disc obstacle; robot 2's goal is where robot 1 will stand."""
    robots = [RobotSpec((-3.0, 0.0, 0.0), (3.0, 0.0)), RobotSpec((0.0, -3.0, 1.5), (0.0, 3.0)),
              RobotSpec((3.0, 2.0, math.pi), (-2.0, -2.0), radius=0.2)]
    return Scenario("layout", robots, circles=[[0.0, 1.5, 0.3]], segments=[[-5.0, -5.0, 5.0, -5.0]], time_limit=30.0)


def _swap(gap=6.0):
    """Two robots head-on along x, 6 m apart: the straight controller drives them into each other."""
    h = gap / 2
    return Scenario("swap", [RobotSpec((-h, 0.0, 0.0), (h, 0.0)), RobotSpec((h, 0.0, math.pi), (-h, 0.0))],
                    time_limit=20.0)


def test_snapshot_by_hand():
    """The driving robots start where the pose says (their goal, footprint kept), a robot that had
    ended stands as a disc of its radius, the time limit is the training rule of the remaining
    distances; none driving -> None; a stopped robot on a driving robot's goal is no layout."""
    lay = _three()
    pose = np.array([[-1.0, 0.5, 0.1], [0.0, 1.0, 1.5], [1.0, 1.0, 3.0]])
    sc = snapshot_scenario(lay, pose, np.array([True, False, True]))
    assert sc.name == CONFLICT_GROUP and sc.num_robots == 2
    assert [r.start for r in sc.robots] == [(-1.0, 0.5, 0.1), (1.0, 1.0, 3.0)]
    assert [r.goal for r in sc.robots] == [(3.0, 0.0), (-2.0, -2.0)]
    assert sc.robots[1].radius == 0.2
    np.testing.assert_array_equal(sc.circles, [[0.0, 1.5, 0.3], [0.0, 1.0, lay.robots[1].radius]])
    np.testing.assert_array_equal(sc.segments, lay.segments)
    trips = [math.hypot(4.0, 0.5), math.hypot(3.0, 3.0)]
    assert sc.time_limit == time_limit_for(trips, train=True) == 15.0  # 2 x 4.24 s < the 15 s floor
    assert snapshot_scenario(lay, pose, np.zeros(3, bool)) is None
    blocked = pose.copy()
    blocked[1, :2] = (-2.0, -2.0)  # robot 1 stopped on robot 2's goal
    with pytest.raises(ScenarioError, match="goal"):
        snapshot_scenario(lay, blocked, np.array([True, False, True]))
    with pytest.raises(ValueError, match="3 robots"):
        snapshot_scenario(lay, pose[:2], np.ones(2, bool))


def test_conflict_steps_join_collisions_of_one_event():
    """End steps of the collided robots only (outcomes 2 and 3 of driven robots), those within
    ``merge`` steps of an event's first one joined."""
    end = np.array([50, 52, 80, 10, 61, 30])
    outcome = np.array([2, 2, 3, 1, 2, 3])
    controlled = np.array([True, True, True, True, True, False])
    assert conflict_steps(end, outcome, controlled, merge=10) == [50, 61, 80]
    assert conflict_steps(end, outcome, controlled, merge=11) == [50, 80]
    assert conflict_steps(end, np.ones(6, int), controlled, merge=10) == []


def test_cut_of_a_real_head_on_collision_replays_it():
    """Two robots 6 m apart driven straight into each other (0.24 m of footprint between their
    centres: contact after (6 - 0.24) / 2 m at 1 m/s, 29 steps): the cut 10 steps before starts
    them at the poses of step 19, and the same controller from the cut collides 10 steps later."""
    ctrl = StraightController()
    cfg = episode_config(ctrl)
    res = run_episode(ctrl, _swap(), 0, config=cfg, record=True)
    assert res.metrics["outcomes"] == "22"
    e = int(round(res.travel_time[0] / cfg.dt))
    assert e == math.ceil((6.0 - 0.24) / 2 / cfg.v_max / cfg.dt)
    scs, srcs, rejected = cut_episode(res, cfg.dt, [10, 40], merge=10, name=CONFLICT_GROUP)
    assert rejected == 0 and [s["step"] for s in srcs] == [e - 10, 0]  # the 40-step lead: the start
    assert srcs[0] == {"scenario": "swap", "seed": 0, "step": e - 10, "collision_step": e, "lead": 10}
    np.testing.assert_allclose([r.start for r in scs[0].robots], res.traj[e - 10])
    np.testing.assert_allclose([r.start for r in scs[1].robots], res.traj[0])
    again = run_episode(ctrl, scs[0], 0, config=cfg, record=False)
    assert again.metrics["outcomes"] == "22" and int(round(again.travel_time[0] / cfg.dt)) == 10


def test_bank_file_round_trip_and_refusals(tmp_path):
    lay = _three()
    a = snapshot_scenario(lay, np.array([[-1.0, 0.5, 0.1], [0.0, 1.0, 1.5], [1.0, 1.0, 3.0]]),
                          np.array([True, False, True]))
    b = snapshot_scenario(lay, np.array([[-3.0, 0.0, 0.0], [0.0, -3.0, 1.5], [3.0, 2.0, 3.0]]), np.ones(3, bool))
    p = save_bank(tmp_path / "b.json", [a, b], [{"step": 5}, {"step": 0}], {"policy": "x"})
    scs, srcs, meta = load_bank(p)
    assert [s.num_robots for s in scs] == [2, 3] and srcs == [{"step": 5}, {"step": 0}] and meta == {"policy": "x"}
    for x, y in zip(scs, (a, b)):
        assert [r.start for r in x.robots] == [r.start for r in y.robots]
        np.testing.assert_array_equal(x.circles, y.circles)
        assert x.time_limit == y.time_limit
    data = json.loads(p.read_text())
    assert data["format"] == BANK_FORMAT and data["version"] == 1
    assert files_digest(str(p)) == files_digest([p]) != files_digest(f"{p},{p}")
    with pytest.raises(ValueError, match="no such file.*drl-maca conflicts"):
        load_bank(tmp_path / "missing.json")
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(ValueError, match="not a JSON"):
        load_bank(tmp_path / "junk.json")
    (tmp_path / "other.json").write_text(json.dumps({"format": "x"}))
    with pytest.raises(ValueError, match="not a conflict bank"):
        load_bank(tmp_path / "other.json")
    (tmp_path / "v2.json").write_text(json.dumps({**data, "version": 2}))
    with pytest.raises(ValueError, match="version 2"):
        load_bank(tmp_path / "v2.json")
    (tmp_path / "empty.json").write_text(json.dumps({**data, "entries": []}))
    with pytest.raises(ValueError, match="no entries"):
        load_bank(tmp_path / "empty.json")
    bad = json.loads(p.read_text())
    bad["entries"][1]["scenario"]["robots"][0]["goal"] = [1.0, 2.0, 3.0]
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"entries\[1\].*goal"):
        load_bank(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="2 scenarios and 1 sources"):
        save_bank(tmp_path / "c.json", [a, b], [{}], {})


def test_generator_fills_the_group_with_lone_robots_and_draws_with_its_rng(tmp_path):
    """Every draw has the group's robot count: the layout's robots, then fillers in a row
    FILLER_MARGIN above the layout, FILLER_PITCH apart (beyond one another's 4 m laser), each
    FILLER_TRIP from a goal straight ahead; the same rng draws the same layouts; a layout with
    more robots than the group is refused with the count it needs."""
    lay = _three()
    a = snapshot_scenario(lay, np.array([[-1.0, 0.5, 0.1], [0.0, 1.0, 1.5], [1.0, 1.0, 3.0]]),
                          np.array([True, False, True]))
    b = snapshot_scenario(lay, np.array([[-3.0, 0.0, 0.0], [0.0, -3.0, 1.5], [3.0, 2.0, 3.0]]), np.ones(3, bool))
    p = save_bank(tmp_path / "b.json", [a, b], [{}, {}], {})
    f = with_fillers(a, 5)
    assert f.num_robots == 5 and f.robots[:2] == a.robots
    fill = np.array([r.start for r in f.robots[2:]])
    # the layout's top: the obstacle disc at (0, 1.5), r 0.3; its left end: the wall from x = -5
    np.testing.assert_allclose(fill[:, 1], 1.8 + FILLER_MARGIN)
    np.testing.assert_allclose(fill[:, 0], -5.0 + FILLER_PITCH * np.arange(3))
    assert FILLER_PITCH > 2 * SimConfig().range_max
    np.testing.assert_allclose([r.goal for r in f.robots[2:]], fill[:, :2] + [FILLER_TRIP, 0.0])
    assert with_fillers(b, 3) is b
    with pytest.raises(ValueError, match="more than the group's 2"):
        with_fillers(b, 2)
    gen = ConflictGenerator(str(p), 4, jitter=0.02)
    assert len(gen) == 2 and gen.name == CONFLICT_GROUP and not gen.supports_respawn
    draws = [gen(np.random.default_rng(7)) for _ in range(2)]
    assert all(d.num_robots == 4 and d.name == CONFLICT_GROUP for d in draws)
    assert [r.start for r in draws[0].robots] == [r.start for r in draws[1].robots]
    starts = {len([r for r in gen(np.random.default_rng(s)).robots if r.start[1] < 5]) for s in range(20)}
    assert starts == {2, 3}  # both layouts drawn
    exact = ConflictGenerator(str(p), 3, jitter=0.0)
    got = exact(np.random.default_rng(0))
    assert [r.start for r in got.robots[:2]] in ([r.start for r in a.robots], [r.start for r in b.robots[:2]])
    with pytest.raises(ValueError, match="fewer.*at least as many robots as the bank's largest layout \\(3\\)"):
        ConflictGenerator(str(p), 2)
    with pytest.raises(ValueError, match="at least one file"):
        ConflictGenerator("", 4)


def test_mix_group_and_config_need_each_other(tmp_path):
    lay = _three()
    b = snapshot_scenario(lay, np.array([[-3.0, 0.0, 0.0], [0.0, -3.0, 1.5], [3.0, 2.0, 3.0]]), np.ones(3, bool))
    p = str(save_bank(tmp_path / "b.json", [b], [{}], {}))
    assert stage2_mix_entries("train_random:4,train_conflicts:6") == [("train_random", 4), (CONFLICT_GROUP, 6)]
    gens = stage2_generators("train_random:4,train_conflicts:6", p)
    assert isinstance(gens[1], ConflictGenerator) and gens[1].num_robots == 6
    two = stage2_generators("train_conflicts:6,train_random:4,train_conflicts:6,train_conflicts:3", p)
    assert two[0] is two[2] and two[3].num_robots == 3  # the banks read once per group size
    with pytest.raises(ValueError, match="set PPOConfig.conflict_bank"):
        stage2_generators("train_conflicts:6")
    with pytest.raises(ValueError, match="no train_conflicts:N group"):
        stage2_generators("train_random:4", p)
    with pytest.raises(ValueError, match="needs a positive robot count"):
        stage2_mix_entries("train_random:4,train_conflicts")
    with pytest.raises(ConfigError, match="conflict_bank: is empty while stage2_mix has a train_conflicts"):
        PPOConfig(stage2_mix="train_random:4,train_conflicts:6")
    with pytest.raises(ConfigError, match="conflict_bank: is set while stage2_mix has no"):
        PPOConfig(conflict_bank=p)
    PPOConfig(stage2_mix="train_conflicts:6", conflict_bank="runs/not/yet/mined.json")  # read when training
    from drl_maca.ros.trainer_node import check_topic_config

    with pytest.raises(ValueError, match="conflict_bank"):  # sim_node draws its own scenario
        check_topic_config(PPOConfig(stage2_mix="train_conflicts:6", conflict_bank=p))


def test_trainer_draws_the_conflict_group_and_refuses_a_changed_bank_on_resume(tmp_path):
    """Stage 2 with a train_conflicts group: its episodes start at the bank's poses (the group's
    name in the logs), the digest goes into the checkpoint and the model's meta, and --resume
    refuses a bank whose bytes changed."""
    ctrl = StraightController()
    cfg_sim = episode_config(ctrl)
    res = run_episode(ctrl, _swap(), 0, config=cfg_sim, record=True)
    scs, srcs, _ = cut_episode(res, cfg_sim.dt, [10], merge=10, name=CONFLICT_GROUP)
    bank = save_bank(tmp_path / "bank.json", scs, srcs, {})
    cfg = PPOConfig(**{**SMALL_FAST, "t_max": 100, "epochs_policy": 1, "epochs_value": 1,
                       "stage2_mix": "train_conflicts:3", "conflict_bank": str(bank)})
    tr = Trainer(cfg, 2, tmp_path / "run", tensorboard=False, stream=None)
    assert tr.sim.group_names == [CONFLICT_GROUP]
    drawn = tr.sim.scenarios[0]
    np.testing.assert_allclose([r.start[:2] for r in drawn.robots[:2]], res.traj[srcs[0]["step"]][:, :2],
                               atol=0.1)  # jitter 0.02 m
    assert drawn.robots[2].start[1] > 5  # the filler, far above
    tr.iterate()
    tr.save_checkpoint()
    meta = tr.model_meta()
    assert meta["conflict_bank"] == {"path": str(bank), "sha256": files_digest(str(bank))}
    Trainer(cfg, 2, tmp_path / "run", resume=True, tensorboard=False, stream=None)
    data = json.loads(bank.read_text())
    data["meta"] = {"changed": True}
    bank.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="conflict banks .* changed"):
        Trainer(cfg, 2, tmp_path / "run", resume=True, tensorboard=False, stream=None)
    with pytest.raises(ValueError, match="stage-2 setting"):
        stage_generators(1, "paper", str(bank))


def test_mine_and_the_command(tmp_path, capsys):
    """`drl-maca conflicts` with the straight controller on the training group swap (two blocks
    driven into each other): a bank of cuts that load, with the mining's record; usage errors
    exit 2 with the reason."""
    spec = ScenarioSpec("train_group_swap", 4)
    got = mine(ControllerSpec("straight"), [spec], repeats=2, seed=31000, leads=(20,), merge=10)
    assert got["episodes"] == 2 and got["robots"] == 8 and got["collided"] >= 2
    assert got["scenarios"] and all(s["lead"] == 20 and s["step"] == max(0, s["collision_step"] - 20)
                                    for s in got["sources"])
    out = tmp_path / "c.json"
    assert main(["--policy", "straight", "--scenario", "train_group_swap:4", "--repeats", "2", "--seed", "31000",
                 "--lead", "20", "--workers", "1", "--out", str(out)]) == 0
    scs, srcs, meta = load_bank(out)
    assert len(scs) == len(got["scenarios"]) and srcs == got["sources"]
    assert meta["policy"] == "straight" and meta["leads"] == [20] and meta["collided"] == got["collided"]
    assert "conflict layouts" in capsys.readouterr().out
    # --replay: the same controller on every cut drives into the same collisions again
    again = replay(ControllerSpec("straight"), str(out))
    assert again["cuts"] == len(scs) and again["robots"] == sum(s.num_robots for s in scs)
    assert again["collided"] + again["timeouts"] + again["arrived"] == again["robots"]
    assert again["cuts_collided"] == again["cuts"]
    assert main(["--policy", "straight", "--replay", str(out), "--workers", "1"]) == 0
    assert f"{again['cuts_collided']} end in a collision" in capsys.readouterr().out
    for argv, why in ((["--replay", str(out), "--out", str(out)], "give neither --scenario nor --out"),
                      (["--scenario", "train_group_swap:4", "--out", str(out), "--shield"], "--shield / --recovery only with --replay"),
                      (["--replay", str(tmp_path / "none.json")], "no such file")):
        assert main(["--policy", "straight", "--workers", "1"] + argv) == 2
        assert why in capsys.readouterr().err
    for argv, why in ((["--lead", "0"], "--lead must be step counts >= 1"),
                      (["--lead", "a"], "--lead must be step counts"),
                      (["--out", str(tmp_path / "c.npz")], "--out must be a .json"),
                      (["--scenario", "nope"], "unknown scenario")):
        base = {"--policy": "straight", "--scenario": "train_group_swap:4", "--out": str(out), "--repeats": "1",
                "--workers": "1"}
        base.update(dict(zip(argv[::2], argv[1::2])))
        assert main([x for kv in base.items() for x in kv]) == 2
        assert why in capsys.readouterr().err


def test_conflicts_config_is_the_corridor_mix_with_the_conflict_groups():
    """config/ppo_fast_stage2_conflicts.yaml (session 37's candidates): the corridor recipe's
    settings, the dense random group and two conflict groups added, models/stage2 the teacher
    except on the conflict and crowded groups, no demonstrations."""
    corridor = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2_corridor")))
    c = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2_conflicts")))
    assert c.stage2_mix == corridor.stage2_mix + ",train_random_dense:15,train_conflicts:15,train_conflicts:15"
    assert (c.teacher_model, c.teacher_others) == ("models/stage2", "models/stage2")
    assert c.teacher_free == "train_conflicts,train_random,train_random_dense,train_group_swap"
    assert c.conflict_bank == "runs/conflicts/c1.json" and c.demo_imitation == 0 and not c.demo_path
    assert dataclasses.replace(c, stage2_mix=corridor.stage2_mix, teacher_model=corridor.teacher_model,
                               teacher_others=corridor.teacher_others, teacher_free=corridor.teacher_free,
                               conflict_bank="", demo_path=corridor.demo_path,
                               demo_imitation=corridor.demo_imitation) == corridor
