"""The trainer end to end: config files and overrides, outputs, determinism, the paper-mode
iteration, and a real small learning run whose success rate rises from ~0 to >= 0.9."""
import copy
import dataclasses
import csv
import io
import itertools
import json
import math
import re
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from drl_maca.rl import train_cli
from drl_maca.rl.config import ConfigError, PPOConfig
from drl_maca.rl.model_io import load_model
from drl_maca.rl.trainer import Trainer
from drl_maca.sim import MultiRobotSim, RobotSpec, Scenario, SimConfig
from drl_maca.sim.scenarios import stage2_mix_entries

ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------- a small task
def open_area(num_robots=1, side=5.0, trip=(1.5, 3.0), heading_noise=math.pi,
              time_limit=12.0, name="open_small"):
    """Generator: robots in an empty square, goals 1.5-3 m away, random headings (within
    ``heading_noise`` of the goal direction; pi = uniform), starts and goals 0.6 m apart."""

    def gen(rng: np.random.Generator) -> Scenario:
        robots, starts, goals = [], [], []
        while len(robots) < num_robots:
            s = rng.uniform(-side / 2, side / 2, 2)
            ang = rng.uniform(-math.pi, math.pi)
            g = s + rng.uniform(*trip) * np.array([math.cos(ang), math.sin(ang)])
            if any(np.hypot(*(s - p)) < 0.6 for p in starts) or \
                    any(np.hypot(*(g - q)) < 0.6 for q in goals):
                continue
            starts.append(s)
            goals.append(g)
            th = ang + rng.uniform(-heading_noise, heading_noise)
            robots.append(RobotSpec(start=(float(s[0]), float(s[1]), float(th)),
                                    goal=(float(g[0]), float(g[1]))))
        return Scenario(name, robots, time_limit=time_limit)

    return gen


def evaluate(policy, normalizer, gens, seeds):
    """Deterministic success rate (arrived / all robot-episodes) in eval mode."""
    from drl_maca.rl.policy import LearnedPolicy

    actor = LearnedPolicy.from_modules(policy, normalizer, deterministic=True, backend="torch")
    arrived = total = 0
    for seed in seeds:
        sim = MultiRobotSim(gens, seed=seed, mode="eval")
        obs = sim.reset()
        while not sim.all_done:
            obs, *_ = sim.step(actor.act(obs.scans, obs.goal, obs.vel))
        arrived += int(np.sum(sim.outcome[sim.controlled] == 1))
        total += int(np.sum(sim.controlled))
    return arrived / total


#: fast mode, sized for the small task (PPOConfig fields; see config/ppo_fast.yaml)
SMALL_FAST = dict(mode="fast", t_max=2000, epochs_policy=10, epochs_value=5, minibatch_size=128,
                  lr_policy=1e-3, lr_value=1e-3, clip_range=0.2, fast_kl_stop=0.05,
                  max_grad_norm=0.5, value_target="gae", bf16=False, threads=2,
                  checkpoint_every=1000, seed=0)


# ---------------------------------------------------------------------------- config
def test_shipped_configs_load_and_stage_files_are_table_one():
    for name in ("stage1", "stage2", "fast"):
        path = train_cli.resolve_config_path(name)
        assert path == ROOT / "config" / f"ppo_{name}.yaml"
        PPOConfig().with_yaml(str(path))
    assert PPOConfig().with_yaml(str(ROOT / "config/ppo_stage1.yaml")) == PPOConfig()
    c = PPOConfig()
    assert (c.lam, c.gamma, c.t_max, c.epochs_policy, c.beta_init, c.kl_target, c.xi) == \
        (0.95, 0.99, 8000, 20, 1.0, 15e-4, 50.0)
    assert (c.lr_policy, c.lr_policy_stage2, c.epochs_value, c.lr_value) == (5e-5, 2e-5, 10, 1e-3)
    assert (c.beta_high, c.alpha, c.beta_low) == (2.0, 1.5, 0.5)
    assert c.policy_lr(1) == 5e-5 and c.policy_lr(2) == 2e-5
    fast = PPOConfig().with_yaml(str(ROOT / "config/ppo_fast.yaml"))
    assert fast.mode == "fast" and fast.minibatch_size > 0
    # the recipe of the shipped models (Makefile `reproduce`): each stage-2 run halves or keeps
    # the step of the one before and only 2b / 2c add the pre-activation margin
    runs = [PPOConfig().with_yaml(str(train_cli.resolve_config_path(n)))
            for n in ("fast_stage2", "fast_stage2b", "fast_stage2c")]
    assert [r.preact_margin for r in runs] == [0.0, 3.0, 3.0]
    assert [r.lr_policy_stage2 for r in runs] == [1e-4, 1e-4, 5e-5]
    assert [r.fast_kl_stop for r in runs] == [0.03, 0.03, 0.015]
    assert all(r.value_warmup == 0 for r in runs)  # each starts from its parent's value network
    assert all(r.preact_penalty == 3e-3 and r.mode == "fast" for r in runs)

    # stage 2d: 2c's step on the "circles" mix, with a critic warm-up for the new scenarios
    d = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2d")))
    assert (d.stage2_mix, d.value_warmup) == ("circles", 20)
    assert dataclasses.replace(d, stage2_mix="paper", value_warmup=0) == runs[2]
    assert all(r.stage2_mix == "paper" for r in runs)
    # stage 2e: half 2d's step, from 2d's model with its value network (no warm-up)
    e = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2e")))
    assert dataclasses.replace(e, lr_policy_stage2=5e-5, fast_kl_stop=0.015, value_warmup=20) == d
    assert (e.lr_policy_stage2, e.fast_kl_stop, e.value_warmup) == (2.5e-5, 0.0075, 0)
    # stage 2m (the fourth release): 2e's step on the "circles_arrival" mix, from the shipped 2e
    # (no value network: a critic warm-up), fp32 and 2 value epochs (a CPU without AMX)
    m = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2m")))
    assert dataclasses.replace(m, stage2_mix="circles", value_warmup=0, bf16=True, epochs_value=4) == e
    assert (m.stage2_mix, m.value_warmup, m.bf16, m.epochs_value) == ("circles_arrival", 30, False, 2)
    # stage 2o (tried in session 10, not shipped): 2m's settings on "circles_dense_arrival",
    # from the shipped 2m with its critic (no warm-up)
    o = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2o")))
    assert dataclasses.replace(o, stage2_mix="circles_arrival", value_warmup=30) == m
    # stage 2q (session 10): the same on "circles_arrival_converge"
    q = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2q")))
    assert dataclasses.replace(q, stage2_mix="circles_arrival", value_warmup=30) == m
    # stage 2x (the sixth release): 2m's settings with the speed gain and an anchor, from the
    # shipped 2m (the fifth release) with its critic and laser mount
    x = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2x")))
    assert dataclasses.replace(x, value_warmup=30, laser_offset=0.08, anchor_kl=0.0, v_gain=1.0) == m
    assert (x.v_gain, x.anchor_kl, x.laser_offset, x.value_warmup) == (1.05, 1.0, 0.04, 0)
    # stage 2y (the seventh release): 2x with four times the step (2b's), no anchor, and the
    # merge scenarios added to 2x's mix, from the shipped 2x (the sixth release) with its critic
    y = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2y")))
    assert dataclasses.replace(y, lr_policy_stage2=2.5e-5, fast_kl_stop=0.0075, anchor_kl=1.0,
                               stage2_mix="circles_arrival") == x
    assert (y.lr_policy_stage2, y.fast_kl_stop) == (runs[1].lr_policy_stage2, runs[1].fast_kl_stop)
    assert stage2_mix_entries(y.stage2_mix) == stage2_mix_entries("circles_arrival") + [
        ("train_wall_gap", 8), ("train_wall_gap", 8), ("train_blocked_corridor", 6),
        ("train_blocked_corridor", 6), ("train_swap_corridor", 6)]
    assert sum(n for _, n in stage2_mix_entries(y.stage2_mix)) == 142
    # stage 2z (the eighth release): 2y with half the exploration noise and the shield's
    # imitation term, from the shipped 2y (the seventh release) with its critic
    z = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2z")))
    assert dataclasses.replace(z, init_std_scale=1.0, shield_imitation=0.0) == y
    assert (z.init_std_scale, z.shield_imitation) == (0.5, 20.0)
    # stage 2zt (the ninth release): 2z with the turn of the shield's correction weighted 0.3,
    # from the shipped 2y as well (a sibling of 2z)
    zt = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2zt")))
    assert dataclasses.replace(zt, shield_imitation_turn=1.0) == z
    assert zt.shield_imitation_turn == 0.3
    # the direct recipe (session 25, not a release): 2y's settings in one run straight from the
    # stage-1 model (no critic: a warm-up), with bf16
    direct = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2_direct")))
    assert dataclasses.replace(direct, value_warmup=0, bf16=False) == y
    assert (direct.value_warmup, direct.bf16, direct.shield_imitation) == (20, True, 0.0)
    # its step (session 27, models/stage2_direct's last two runs): 2zt's settings with bf16
    step = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2_direct_step")))
    assert dataclasses.replace(step, bf16=False) == zt and step.bf16
    # the crowd distillation (session 30; the tenth release's run, session 31): 2zt's settings
    # with bf16 and the init model's noise, two converging flows, an open group swap and a
    # 15-robot random group added, the 2-hour model teaching the flows, the ninth every other group
    crowd = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2_crowd")))
    assert crowd.stage2_mix == zt.stage2_mix + ",train_converge:12,train_converge:12,train_group_swap:12,train_random:15"
    assert (crowd.teacher_imitation, crowd.teacher_model, crowd.teacher_groups, crowd.teacher_others) == (
        1000.0, "models/stage2_direct", "train_converge", "models/stage2_ninth")
    assert dataclasses.replace(crowd, bf16=False, init_std_scale=0.5, stage2_mix=zt.stage2_mix, teacher_imitation=0.0,
                               teacher_model="", teacher_groups="", teacher_others="") == zt
    with pytest.raises(ConfigError, match="stage2_mix: unknown stage-2 mix 'dense'; valid: paper, circles, circles_corridor, circles_dense, circles_arrival, circles_dense_arrival, circles_arrival_converge, circles_arrival_corridor, circles_arrival_obstacles, or a custom mix 'scenario:robots,"):
        PPOConfig(stage2_mix="dense")
    # a custom mix is checked at construction, down to the generators' robot counts
    assert PPOConfig(stage2_mix="train_wall_gap:8, train_wall_gap:8").stage2_mix == "train_wall_gap:8, train_wall_gap:8"
    with pytest.raises(ConfigError, match="stage2_mix: stage-2 mix 'corridor:6': 'corridor' is not a training scenario"):
        PPOConfig(stage2_mix="corridor:6")
    with pytest.raises(ConfigError, match="stage2_mix: .*need >= 0.6 m"):
        PPOConfig(stage2_mix="train_circle_even:200")

MAKEFILE = ROOT / "Makefile"


def _make_iterations() -> dict:
    """The Makefile's STAGE*_ITERATIONS defaults, by name."""
    return {k: int(v) for k, v in re.findall(r"^(STAGE\w+_ITERATIONS) \?= (\d+)$", MAKEFILE.read_text(), re.M)}


def _make_recipe(target: str) -> str:
    """The tab-indented lines under the Makefile rule of ``target``."""
    make = MAKEFILE.read_text()
    lines = make[make.index(f"\n{target}:") + 1:].splitlines()[1:]
    return "\n".join(itertools.takewhile(lambda line: line.startswith("\t"), lines))


def test_shipped_direct_model_is_what_make_reproduce_direct_repeats():
    """models/stage2_direct (the 2-hour recipe, session 27) records the runs that the
    Makefile's `reproduce-direct` repeats: stage 1, one fast_stage2_direct run, two steps with
    fast_stage2_direct_step, with the recipe's iterations and its last seed; the critic kept
    (to continue from it) and the laser where it was trained."""
    make = MAKEFILE.read_text()
    var = _make_iterations()
    recipe = _make_recipe("reproduce-stage1") + _make_recipe("reproduce-direct")
    assert "\nreproduce-direct: reproduce-stage1\n" in make
    seeds = [int(x) for x in re.findall(r"--seed (\d+)", recipe)]
    configs = re.findall(r"--config (\w+)", recipe)
    assert configs == ["fast", "fast_stage2_direct", "fast_stage2_direct_step", "fast_stage2_direct_step"]
    m = load_model(ROOT / "models" / "stage2_direct")
    lineage = m.meta["lineage"]  # newest first
    assert [(x["stage"], x["iterations"]) for x in lineage] == [
        (2, var["STAGE2_DIRECT_STEP_ITERATIONS"]), (2, var["STAGE2_DIRECT_STEP_ITERATIONS"]),
        (2, var["STAGE2_DIRECT_ITERATIONS"]), (1, var["STAGE1_ITERATIONS"])]
    assert lineage[-1]["model"] == "models/stage1"
    assert m.meta["lineage_total"]["robot_steps"] == sum(x["robot_steps"] for x in lineage)
    step = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2_direct_step")))
    assert PPOConfig.from_dict(m.meta["config"]) == dataclasses.replace(step, seed=seeds[-1])
    assert m.value is not None and m.laser["offset"] == step.laser_offset == 0.04
    assert (ROOT / "models" / "stage2_direct" / "config.yaml").read_text() == \
        train_cli.resolve_config_path("fast_stage2_direct_step").read_text()


def test_shipped_tenth_model_is_what_make_reproduce_crowd_repeats():
    """models/stage2_tenth (the tenth release, session 31; the default until session 35)
    records the run that the Makefile's `reproduce-crowd` repeats: the ninth release (models/stage2_ninth, `reproduce`'s last copy)
    continued with fast_stage2_crowd and the recipe's seed and iterations, taught by the 2-hour
    model (`reproduce-direct`'s copy) and by the ninth itself; its lineage is the ninth's with
    that run on top; the critic kept and the laser where it was trained."""
    make = MAKEFILE.read_text()
    var = _make_iterations()
    assert "\nreproduce-crowd: reproduce reproduce-direct\n" in make
    recipe = _make_recipe("reproduce-crowd")
    assert re.findall(r"--config (\w+)", recipe) == ["fast_stage2_crowd"]
    seed = int(re.search(r"--seed (\d+)", recipe).group(1))
    init = re.search(r"--init (\S+)", recipe).group(1)
    sets = dict(re.findall(r"--set (\w+)=(\S+)", recipe))
    # the teachers are the runs' own copies of the two models the shipped config names
    ninth_ship = re.search(r"ship-model runs/stage2zt (\S+)", make).group(1)
    direct_ship = re.search(r"ship-model runs/stage2_direct_s2 (\S+)", make).group(1)
    assert init == ninth_ship == sets["teacher_others"] == "runs/shipped/stage2_ninth"
    assert sets["teacher_model"] == direct_ship == "runs/shipped/stage2_direct"
    assert "ship-model runs/stage2_crowd runs/shipped/stage2_tenth --keep-value" in recipe

    m = load_model(ROOT / "models" / "stage2_tenth")
    ninth = load_model(ROOT / "models" / "stage2_ninth")
    crowd = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2_crowd")))
    # trained when the ninth was models/stage2 (renamed models/stage2_ninth in session 31)
    assert PPOConfig.from_dict(m.meta["config"]) == dataclasses.replace(
        crowd, seed=seed, teacher_others="models/stage2")
    assert (crowd.teacher_model, crowd.teacher_others) == ("models/stage2_direct", "models/stage2_ninth")
    assert m.meta["init_model"] == "models/stage2" and m.meta["iterations"] == var["STAGE2_CROWD_ITERATIONS"]
    lineage = m.meta["lineage"]  # newest first
    # the ninth as the tenth's init: its run (2zt), shipped; then the same ancestors
    assert lineage[1]["shipped_from"] == ninth.meta["lineage"][0]["model"] == "runs/stage2zt"
    assert {k: lineage[1][k] for k in ("stage", "iterations", "robot_steps", "wall_time_s")} == \
        {k: ninth.meta["lineage"][0][k] for k in ("stage", "iterations", "robot_steps", "wall_time_s")}
    assert lineage[1]["iterations"] == var["STAGE2ZT_ITERATIONS"]
    assert lineage[2:] == ninth.meta["lineage"][1:]
    assert m.meta["lineage_total"]["robot_steps"] == sum(x["robot_steps"] for x in lineage)
    assert m.value is not None and m.laser["offset"] == ninth.laser["offset"] == crowd.laser_offset
    assert (ROOT / "models" / "stage2_tenth" / "config.yaml").read_text() == \
        train_cli.resolve_config_path("fast_stage2_crowd").read_text()
    assert (ROOT / "models" / "stage2_ninth" / "config.yaml").read_text() == \
        train_cli.resolve_config_path("fast_stage2zt").read_text()


def _make_commands(target: str, *assignments: str) -> list:
    """The commands ``make -n`` prints for ``target`` (with these variable assignments), each
    split into words (continued lines joined; a ``test -f F || cmd`` guard dropped)."""
    import shlex
    import subprocess

    out = subprocess.run(["make", "--no-print-directory", "-n", target, *assignments], cwd=ROOT,
                         capture_output=True, text=True, timeout=60, check=True).stdout
    cmds = []
    for line in out.replace("\\\n", " ").splitlines():
        words = shlex.split(line)
        if "||" in words:
            words = words[words.index("||") + 1:]
        cmds.append(words)
    return cmds


def _opt(words: list, name: str) -> str:
    """The value after option ``name`` in a command's words."""
    return words[words.index(name) + 1]


def _scenario_words(words: list) -> list:
    """The values of every ``--scenario`` option in a command's words, in order."""
    return [w for i, w in enumerate(words) if i and words[i - 1] == "--scenario"]


def _chained_recipe(target: str, var: str, needs: str, run: str, default: str, shipped: str):
    """``(commands, drl-maca tools)`` of ``make -n target var=shipped``, after checking that
    ``target`` starts from ``var`` (default: ``default``, the copy that ``needs``'s recipe ships
    from ``run``, which then runs first) or, given a shipped model, from it alone."""
    make = MAKEFILE.read_text()
    assert f"\n{target}: $(if $(filter {default},$({var})),{needs},$(STAMP))\n" in make
    assert re.search(rf"^{var} \?= (\S+)$", make, re.M).group(1) == \
        re.search(rf"ship-model {run} (\S+)", make).group(1) == default
    cmds = _make_commands(target, f"{var}={shipped}")
    return cmds, [c[1] for c in cmds if c and c[0].endswith("/drl-maca")]


def test_shipped_eleventh_model_is_what_make_reproduce_corridor_repeats():
    """models/stage2_eleventh (the eleventh release, session 35; the default until session 38) is what `make reproduce-corridor`
    trains from the shipped tenth (CORRIDOR_FROM=models/stage2_tenth): its config is the last
    run's, built from the commands make runs exactly as `drl-maca train` builds it; each round
    starts from the model before it and imitates the planner around the model recorded for it;
    its lineage is the three runs on top of the tenth's; the critic kept, the config copied."""
    # by default it starts from the tenth that reproduce-crowd trains
    cmds, tools = _chained_recipe("reproduce-corridor", "CORRIDOR_FROM", "reproduce-crowd",
                                  "runs/stage2_crowd", "runs/shipped/stage2_tenth", "models/stage2_tenth")
    assert tools == ["demos", "demos", "train", "demos", "train", "demos", "train", "ship-model"]
    trains = [train_cli.build_parser().parse_args(c[2:]) for c in cmds if c[1:2] == ["train"]]
    demos = [c[2:] for c in cmds if c[1:2] == ["demos"]]
    configs = [train_cli.config_from_args(a) for a in trains]

    # round k continues round k-1 and is held to it; its demonstrations: the planner around
    # the model before it (round 2's around round 1's snapshot of iteration 75)
    assert [a.init for a in trains] == ["models/stage2_tenth", "runs/stage2_corridor1/model",
                                        "runs/stage2_corridor2/model"]
    assert [a.out for a in trains] == ["runs/stage2_corridor1", "runs/stage2_corridor2", "runs/stage2_corridor3"]
    assert all(c.teacher_model == c.teacher_others == a.init for a, c in zip(trains, configs))
    assert [_opt(d, "--policy") for d in demos] == [
        "planner:models/stage2_tenth", "planner:models/stage2_tenth",
        "planner:runs/stage2_corridor1/snapshots/it000075", "planner:runs/stage2_corridor2/model"]
    assert 75 % trains[0].snapshot_every == 0 and trains[0].iterations >= 75
    assert ["--all-steps" in d for d in demos] == [False, True, False, False]
    r1, a1, r2, r3 = (_opt(d, "--out") for d in demos)
    assert [c.demo_path.split(",") for c in configs] == [
        [r1, a1], [r1, r2, r1, r2, a1], [r1, r2, r3, r1, r2, r3, a1]]
    ship = cmds[[c[1:2] for c in cmds].index(["ship-model"])]
    assert ship[2:] == [trains[-1].out, "runs/shipped/stage2_eleventh", "--keep-value"]

    m = load_model(ROOT / "models" / "stage2_eleventh")
    tenth = load_model(ROOT / "models" / "stage2_tenth")
    assert PPOConfig.from_dict(m.meta["config"]) == configs[-1]
    assert m.meta["init_model"] == trains[-1].init and m.meta["iterations"] == trains[-1].iterations
    assert m.meta["demos"]["path"] == configs[-1].demo_path
    lineage = m.meta["lineage"]  # newest first: the three rounds, then the tenth's own chain
    assert [x["model"] for x in lineage[:3]] == [trains[2].out, trains[2].init, trains[1].init]
    assert [x["iterations"] for x in lineage[:3]] == [a.iterations for a in trains[::-1]]
    # the tenth as the first round's init: its run (T22), shipped; then the same ancestors
    assert lineage[3]["model"] == trains[0].init and lineage[3]["shipped_from"] == tenth.meta["lineage"][0]["model"]
    assert {k: lineage[3][k] for k in ("stage", "iterations", "robot_steps", "wall_time_s")} == \
        {k: tenth.meta["lineage"][0][k] for k in ("stage", "iterations", "robot_steps", "wall_time_s")}
    assert lineage[4:] == tenth.meta["lineage"][1:]
    assert m.meta["lineage_total"]["robot_steps"] == sum(x["robot_steps"] for x in lineage)
    assert m.value is not None and m.laser["offset"] == tenth.laser["offset"] == configs[-1].laser_offset
    assert (ROOT / "models" / "stage2_eleventh" / "config.yaml").read_text() == \
        train_cli.resolve_config_path("fast_stage2_corridor").read_text()
    # the config file: the crowd distillation's settings in fp32, the corridor groups added to
    # the mix and taught by PPO and the demonstrations alone, the --init model as the teacher
    crowd = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2_crowd")))
    corridor = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2_corridor")))
    assert corridor.stage2_mix == crowd.stage2_mix + ",train_lane_block:4,train_squeeze_corridor:6"
    assert dataclasses.replace(corridor, bf16=True, stage2_mix=crowd.stage2_mix, teacher_model=crowd.teacher_model,
                               teacher_others=crowd.teacher_others, teacher_free="", demo_path="",
                               demo_imitation=0.0) == crowd
    assert (corridor.teacher_free, corridor.demo_imitation) == (
        "train_blocked_corridor,train_lane_block,train_squeeze_corridor", 300.0)


def _recorded_settings(distilled: dict) -> dict:
    """A distilled model's recorded ``DistillConfig`` settings (``training.distill``) with every
    field added since it was made at its default (what the field's absence meant then)."""
    from drl_maca.rl import distill as distill_mod

    return {**dataclasses.asdict(distill_mod.DistillConfig()), **distilled["settings"]}


def _check_distill_recipe(cmds, tools, rounds, model, base, go, cruise, first_ship, last_ship):
    """The checks of a recipe of distillation rounds (``make -n``'s commands and their drl-maca
    tools) and of the model it shipped (``model``, from ``base``; paths in the repository): each
    round records its model's own states on the recipe's groups (new seeds each round) and
    distils that model on them with the ``go`` / ``cruise`` labels given per round (the last
    round with both); round 1
    (inverse-range channels added) is shipped as ``first_ship``, each later round starts from
    the round before it, the last is shipped as ``last_ship`` with its critic; the earlier
    rounds' and ``base``'s lineage under it; the inverse channels in use, ``base``'s statistics
    of the ranges, goal and velocity kept; the labels fitted (their gaps fall)."""
    from drl_maca.rl import distill as distill_mod

    assert tools == ["demos", "demos", "distill", "ship-model"] * rounds
    demos = [c[2:] for c in cmds if c[1:2] == ["demos"]]
    dists = [distill_mod.build_parser().parse_args(c[2:]) for c in cmds if c[1:2] == ["distill"]]
    ships = [c[2:] for c in cmds if c[1:2] == ["ship-model"]]

    # round k distils its model on that model's own states; round k + 1 starts from k's ship
    assert [d.model for d in dists] == [base] + [s[1] for s in ships[:-1]]
    assert ships == [[d.out, s[1], "--keep-value"] for d, s in zip(dists, ships)]
    assert ships[0][1] == first_ship and ships[-1][1] == last_ship
    for k, dist in enumerate(dists):
        mine = demos[2 * k:2 * k + 2]
        assert all(_opt(d, "--policy") == dist.model and "--all-steps" in d for d in mine)
        assert dist.states.split(",") == [_opt(d, "--out") for d in mine]
        assert mine[0][mine[0].index("--scenario"):mine[0].index("--repeats")] == \
            demos[0][demos[0].index("--scenario"):demos[0].index("--repeats")]  # the same groups
    assert len({_opt(d, "--seed") for d in demos}) == len(demos) == 2 * rounds  # new episodes every round
    assert len({_opt(d, "--out") for d in demos}) == 2 * rounds and len({d.out for d in dists}) == rounds

    m = load_model(ROOT / model)
    first = load_model(ROOT / base)  # the model of round 1
    d = m.meta["distill"]
    assert [x.go_speed for x in dists] == go  # go labels
    assert [x.cruise_clear for x in dists] == cruise  # cruise labels
    # its command's settings; those added after the model was made (bf16, measure_every: session
    # 44; the teach labels: session 47) were their defaults then
    assert _recorded_settings(d) == dataclasses.asdict(distill_mod.config_from_args(dists[-1]))
    assert d["states"] == dists[-1].states.split(",") and len(d["states_sha256"]) == 64
    sources = d["states_source"]  # one per state file, in order
    assert [(s["policy"], s["seed"], s["repeats"], s["all_steps"]) for s in sources] == [
        (dists[-1].model, int(_opt(x, "--seed")), int(_opt(x, "--repeats")), True) for x in demos[-2:]]
    assert [[f"{c['spec']}:{c['robots']}" for c in s["scenarios"]] for s in sources] == [
        _scenario_words(x) for x in demos[-2:]]
    assert m.meta["init_model"] == dists[-1].model and m.meta["robot_steps"] == d["samples"]
    # the lineage: the last round, each round before it (shipped from its run), the first model's chain
    lineage = m.meta["lineage"]
    assert lineage[0]["model"] == dists[-1].out
    for k in range(1, rounds):
        link = lineage[k]
        assert (link["model"], link["shipped_from"]) == (dists[rounds - k].model, dists[rounds - k - 1].out)
        assert link["iterations"] == 0 and link["robot_steps"] > 0
    assert lineage[rounds]["model"] == dists[0].model
    assert lineage[rounds]["shipped_from"] == first.meta["shipped_from"]
    assert lineage[rounds + 1:] == first.meta["lineage"][1:]
    assert m.meta["lineage_total"]["robot_steps"] == sum(x["robot_steps"] for x in lineage)
    curves = {p.name for p in (ROOT / model).glob("progress*.csv")}
    assert {"progress.csv"} | {f"progress_{Path(d.out).name}.csv" for d in dists[:-1]} <= curves
    assert {p.name for p in (ROOT / base).glob("progress_*.csv")} < curves
    assert m.policy.inverse and m.value is not None and m.value.inverse
    assert m.normalizer.inverse_floor == distill_mod.DistillConfig().inverse_floor
    for g in ("scan", "goal", "vel"):
        np.testing.assert_array_equal(m.normalizer.mean(g), first.normalizer.mean(g))
    assert m.policy.conv1.weight[:, 3:].abs().sum() > 0  # the inverse channels are used
    assert m.laser == first.laser
    hist = d["history"]
    assert [h["epoch"] for h in hist] == distill_mod.config_from_args(dists[-1]).measured_epochs()
    # the fit: the gap to the shield's labels falls on the training states and the share of
    # held-out states the shield would still correct falls (round 6's held-out gap does not:
    # 0.088 -> 0.094 on its 0.34 % of labelled held-out states, docs/experiments.md "Session 41")
    assert hist[-1]["gap_train"] < 0.75 * hist[0]["gap_train"]
    assert hist[-1]["labelled_hold_out"] < hist[0]["labelled_hold_out"]
    assert 0 < hist[0]["go_labelled"] and hist[-1]["gap_go"] < 0.75 * hist[0]["gap_go"]  # the go labels fitted
    assert 0 < hist[0]["cruise_labelled"] and hist[-1]["gap_cruise"] < hist[0]["gap_cruise"]  # and the cruise labels


def test_shipped_seventeenth_model_is_what_make_reproduce_distill_repeats():
    """models/stage2_seventeenth (the seventeenth release, session 41; the default until session
    45) is what `make reproduce-distill` makes
    from the shipped eleventh (DISTILL_FROM=models/stage2_eleventh) in six rounds: each round
    records its model's own states on the recipe's groups (new seeds each round) and distils
    that model on them with drl-maca distill's defaults (rounds 1-2), with go labels (rounds
    3-4) or with go and cruise labels (rounds 5-6); round 1 (inverse-range channels added) is shipped as the twelfth, each later round
    starts from the round before it, the last is shipped with its critic; the earlier rounds'
    and the eleventh's lineage under it; the inverse channels in use, the eleventh's statistics
    of the ranges, goal and velocity kept; the go and cruise labels fitted (their gaps fall)."""
    cmds, tools = _chained_recipe("reproduce-distill", "DISTILL_FROM", "reproduce-corridor",
                                  "runs/stage2_corridor3", "runs/shipped/stage2_eleventh", "models/stage2_eleventh")
    _check_distill_recipe(cmds, tools, 6, "models/stage2_seventeenth", "models/stage2_eleventh",
                          go=[None, None, 0.5, 0.5, 0.5, 0.5],  # go labels from round 3
                          cruise=[None] * 4 + [2.0, 2.0],  # cruise labels in rounds 5 and 6
                          first_ship="runs/shipped/stage2_twelfth", last_ship="runs/shipped/stage2_seventeenth")


def test_shipped_direct_distilled_model_is_what_make_reproduce_direct_distill_repeats():
    """models/stage2_direct_distilled (session 44) is what `make reproduce-direct-distill` makes
    from the shipped 2-hour model (DIRECT_DISTILL_FROM=models/stage2_direct) in three rounds of
    the default model's distillation, go and cruise labels in every round, each fit under bf16
    autocast and measured only before and after; by default it starts from the copy that
    `reproduce-direct` ships. Its training from scratch fits in the issue's 2 hours."""
    cmds, tools = _chained_recipe("reproduce-direct-distill", "DIRECT_DISTILL_FROM", "reproduce-direct",
                                  "runs/stage2_direct_s2", "runs/shipped/stage2_direct", "models/stage2_direct")
    _check_distill_recipe(cmds, tools, 3, "models/stage2_direct_distilled", "models/stage2_direct",
                          go=[0.5] * 3, cruise=[2.0] * 3, first_ship="runs/shipped/stage2_direct_distilled_bf1",
                          last_ship="runs/shipped/stage2_direct_distilled")
    from drl_maca.rl import distill as distill_mod

    dists = [distill_mod.build_parser().parse_args(c[2:]) for c in cmds if c[1:2] == ["distill"]]
    assert all(d.bf16 and d.measure_every == 0 for d in dists)
    m = load_model(ROOT / "models" / "stage2_direct_distilled")
    assert m.meta["lineage_total"]["wall_time_s"] < 2 * 3600  # the aim (1 h 55 min, session 44)
    # the same groups and labels as the default model's recipe, other seeds
    default, _ = _chained_recipe("reproduce-distill", "DISTILL_FROM", "reproduce-corridor",
                                 "runs/stage2_corridor3", "runs/shipped/stage2_eleventh", "models/stage2_eleventh")
    demos = [c for c in cmds if c[1:2] == ["demos"]]
    default_demos = [c for c in default if c[1:2] == ["demos"]]
    assert [_scenario_words(c) for c in demos] == [_scenario_words(c) for c in default_demos][:len(demos)]
    assert not {_opt(c, "--seed") for c in demos} & {_opt(c, "--seed") for c in default_demos}
    last, default_last = ([c for c in x if c[1:2] == ["distill"]][-1] for x in (cmds, default))
    assert last[last.index("--out") + 2:] == default_last[default_last.index("--out") + 2:] + \
        ["--bf16", "--measure-every", "0"]  # its options, and the fast fit


def test_shipped_direct_paced_model_is_what_make_reproduce_direct_pace_repeats():
    """models/stage2_direct_paced (session 48) is what `make reproduce-direct-pace` makes from the
    shipped 2-hour model distilled (DIRECT_PACE_FROM=models/stage2_direct_distilled; by default
    from the copy `reproduce-direct-distill` ships): `make reproduce-pace`'s first pace round (its
    groups, repeats, teacher and options) on that model's own states, then three settling rounds
    (the distillation's two files of the crowded and the corridor-family groups on 12 episodes of
    each, not 25; PACE_SETTLE's labels), each on the round before's own states and new episodes.
    Its settings, states and lineage are those rounds', the statistics of the ranges, goal and
    velocity the 2-hour model distilled's, the critic kept, the labels fitted; its training from
    scratch fits in the issue's 2 hours."""
    from drl_maca.rl import distill as distill_mod

    cmds, tools = _chained_recipe("reproduce-direct-pace", "DIRECT_PACE_FROM", "reproduce-direct-distill",
                                  "runs/stage2_direct_distill_bf3", "runs/shipped/stage2_direct_distilled",
                                  "models/stage2_direct_distilled")
    assert tools == ["demos"] * 9 + ["distill", "ship-model"] + ["demos", "demos", "distill", "ship-model"] * 3
    demos = [c[2:] for c in cmds if c[1:2] == ["demos"]]
    dists = [distill_mod.build_parser().parse_args(c[2:]) for c in cmds if c[1:2] == ["distill"]]
    ships = [c[2:] for c in cmds if c[1:2] == ["ship-model"]]
    rounds = [demos[:9]] + [demos[9 + 2 * k:11 + 2 * k] for k in range(3)]
    assert [d.model for d in dists] == ["models/stage2_direct_distilled"] + [x[1] for x in ships[:-1]]
    assert ships == [[d.out, x[1], "--keep-value"] for d, x in zip(dists, ships)]
    assert ships[-1][1] == "runs/shipped/stage2_direct_paced"
    for dist, mine in zip(dists, rounds):
        assert all(_opt(d, "--policy") == dist.model and "--all-steps" in d for d in mine)
        assert dist.states.split(",") == [_opt(d, "--out") for d in mine]
    # round 1: reproduce-pace's round 1 on the 2-hour model distilled (other files, other seeds)
    pace_rounds, pace_dists, _ = _pace_recipe()
    assert [(_scenario_words(a), _opt(a, "--repeats"), _opt(a, "--teacher")) for a in rounds[0]] == \
        [(_scenario_words(b), _opt(b, "--repeats"), _opt(b, "--teacher")) for b in pace_rounds[0]]
    assert distill_mod.config_from_args(dists[0]) == distill_mod.config_from_args(pace_dists[0])
    # the settling rounds: the distillation recipe's groups on 12 episodes, PACE_SETTLE's labels
    default, _ = _chained_recipe("reproduce-distill", "DISTILL_FROM", "reproduce-corridor",
                                 "runs/stage2_corridor3", "runs/shipped/stage2_eleventh", "models/stage2_eleventh")
    default_demos = [c[2:] for c in default if c[1:2] == ["demos"]]
    for k in (1, 2, 3):
        assert [_scenario_words(c) for c in rounds[k]] == [_scenario_words(c) for c in default_demos[:2]]
        assert [_opt(c, "--repeats") for c in rounds[k]] == ["12", "12"]
        assert distill_mod.config_from_args(dists[k]) == distill_mod.config_from_args(pace_dists[3])  # PACE_SETTLE
    pairs = [(tuple(_scenario_words(d)), _opt(d, "--seed")) for d in demos]
    assert len(set(pairs)) == len(pairs) == len({_opt(d, "--out") for d in demos}) == 15

    m = load_model(ROOT / "models" / "stage2_direct_paced")
    base = load_model(ROOT / "models" / "stage2_direct_distilled")
    d = m.meta["distill"]
    assert _recorded_settings(d) == dataclasses.asdict(distill_mod.config_from_args(dists[-1]))
    assert d["states"] == dists[-1].states.split(",") and d["samples"] == m.meta["robot_steps"]
    assert [(x["policy"], x["seed"], x["repeats"]) for x in d["states_source"]] == [
        (dists[-1].model, int(_opt(x, "--seed")), 12) for x in rounds[-1]]
    assert m.meta["init_model"] == dists[-1].model
    lineage = m.meta["lineage"]
    assert [x["model"] for x in lineage[:5]] == [dists[-1].out] + [x.model for x in dists[::-1][:-1]] + [
        "models/stage2_direct_distilled"]
    assert [x["shipped_from"] for x in lineage[1:4]] == [x.out for x in dists[::-1][1:]]
    assert lineage[4]["shipped_from"] == base.meta["shipped_from"] and lineage[5:] == base.meta["lineage"][1:]
    assert m.meta["lineage_total"]["robot_steps"] == sum(x["robot_steps"] for x in lineage)
    assert m.meta["lineage_total"]["wall_time_s"] < 2 * 3600  # the aim (1 h 59.8 min, session 48)
    assert m.value is not None and m.value.inverse and m.laser == base.laser
    for g in ("scan", "goal", "vel"):
        np.testing.assert_array_equal(m.normalizer.mean(g), base.normalizer.mean(g))
    hist = d["history"]
    assert [h["epoch"] for h in hist] == [0, 5] and hist[0]["gap_anchor"] == 0.0
    assert hist[-1]["gap_train"] < hist[0]["gap_train"]
    for label in ("go", "arrive"):  # the labels fitted
        assert hist[0][f"{label}_labelled"] > 0 and hist[-1][f"gap_{label}"] < hist[0][f"gap_{label}"]


def test_yield_config_is_the_corridor_config_with_the_crowded_groups_taught_by_the_conflict_planner():
    """config/ppo_fast_stage2_yield.yaml (session 36's candidates, not shipped): the corridor
    recipe's settings with the dense random group added, the three crowded groups free of the
    teacher, models/stage2 the teacher elsewhere, the conflict planner's demonstrations beside
    the corridor planner's."""
    corridor = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2_corridor")))
    y = PPOConfig().with_yaml(str(train_cli.resolve_config_path("fast_stage2_yield")))
    assert y.stage2_mix == corridor.stage2_mix + ",train_random_dense:15"
    assert (y.teacher_model, y.teacher_others) == ("models/stage2", "models/stage2")
    assert y.teacher_free == "train_random,train_random_dense,train_group_swap"
    assert y.demo_path.split(",") == ["runs/yield_demos/y2.npz"] + [f"runs/corridor_demos/r{k}.npz" for k in (1, 2, 3)]
    assert dataclasses.replace(y, stage2_mix=corridor.stage2_mix, teacher_model=corridor.teacher_model,
                               teacher_others=corridor.teacher_others, teacher_free=corridor.teacher_free,
                               demo_path=corridor.demo_path) == corridor
    from drl_maca.sim.scenarios import SCENARIOS

    for name in y.teacher_free.split(","):
        assert name in SCENARIOS and name in y.stage2_mix


def test_config_errors_name_the_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("t_max: 100\nepoch_policy: 3\n")
    with pytest.raises(ConfigError, match="unknown key 'epoch_policy'.*epochs_policy"):
        PPOConfig().with_yaml(str(bad))
    with pytest.raises(ConfigError, match="'t_max' expects a int"):
        PPOConfig().with_overrides(["t_max=lots"])
    with pytest.raises(ConfigError, match="mode: must be one of"):
        PPOConfig().with_overrides(["mode=turbo"])
    with pytest.raises(ConfigError, match="expected key=value"):
        PPOConfig().with_overrides(["t_max"])
    c = PPOConfig().with_overrides(["lr_policy=5e-4", "bf16=true", "t_max=123", "mode=fast"])
    assert (c.lr_policy, c.bf16, c.t_max, c.mode) == (5e-4, True, 123, "fast")
    assert PPOConfig.from_dict(c.to_dict()) == c


def test_cpu_bf16_flags_and_the_trainer_warns_where_bf16_is_emulated(tmp_path, monkeypatch):
    from drl_maca.rl import trainer as trainer_mod
    from drl_maca.bench import cpu_has_native_bf16

    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f\n\nprocessor\t: 1\n")
    assert cpu_has_native_bf16(info) is False
    info.write_text("processor\t: 0\nflags\t\t: fpu avx512f avx512_bf16 amx_tile\n")
    assert cpu_has_native_bf16(info) is True
    info.write_text("processor\t: 0\nflags\t\t: fpu amx_bf16 amx_tile\n")
    assert cpu_has_native_bf16(info) is True
    info.write_text("processor\t: 0\nmodel name\t: some ARM core\n")
    assert cpu_has_native_bf16(info) is None  # no flags line: unknown
    assert cpu_has_native_bf16(tmp_path / "missing") is None

    monkeypatch.setattr(trainer_mod, "cpu_has_native_bf16", lambda: False)
    cfg = PPOConfig(**{**SMALL_FAST, "bf16": True})
    with pytest.warns(RuntimeWarning, match="no bfloat16 hardware.*--set bf16=false"):
        Trainer(cfg, 1, tmp_path / "a", generators=[open_area()], tensorboard=False, stream=None)
    monkeypatch.setattr(trainer_mod, "cpu_has_native_bf16", lambda: True)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        Trainer(cfg, 1, tmp_path / "b", generators=[open_area()], tensorboard=False, stream=None)
        monkeypatch.setattr(trainer_mod, "cpu_has_native_bf16", lambda: False)
        Trainer(dataclasses.replace(cfg, bf16=False), 1, tmp_path / "c", generators=[open_area()],
                tensorboard=False, stream=None)


def test_cli_usage_errors(tmp_path, capsys):
    rc = train_cli.main(["--stage", "1", "--out", str(tmp_path / "r"), "--set", "tmax=5"])
    assert rc == 2 and "unknown key 'tmax'" in capsys.readouterr().err
    rc = train_cli.main(["--stage", "1", "--out", str(tmp_path / "r"), "--config",
                         str(tmp_path / "missing.yaml")])
    assert rc == 2 and "cannot read" in capsys.readouterr().err
    rc = train_cli.main(["--stage", "1", "--out", str(tmp_path / "r"), "--snapshot-every", "-1"])
    assert rc == 2 and "snapshot_every must be >= 0" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


# ---------------------------------------------------------------------------- outputs
def test_two_iterations_write_csv_tensorboard_model_checkpoint(tmp_path):
    from drl_maca.rl.policy import LearnedPolicy

    cfg = PPOConfig(**{**SMALL_FAST, "t_max": 200, "epochs_policy": 2, "epochs_value": 2,
                       "checkpoint_every": 1, "laser_offset": 0.05})
    tr = Trainer(cfg, 1, tmp_path, generators=[open_area(2, name="a"), open_area(3, name="b")],
                 tensorboard=True, stream=None)
    assert tr.sim.config.laser_offset == 0.05
    hist = tr.train(2)
    assert [r["iteration"] for r in hist] == [1, 2]
    assert all(r["samples"] > 200 for r in hist)
    with open(tmp_path / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [1, 2]
    for key in ("wall_time_s", "robot_steps", "robot_steps_per_s", "mean_episode_reward",
                "success", "collision", "timeout", "kl", "beta", "entropy", "value_loss",
                "explained_variance", "clip_fraction", "policy_epochs", "a/success",
                "b/timeout", "a/mean_episode_reward"):
        assert key in rows[0], key
    assert int(rows[1]["robot_steps"]) == hist[0]["samples"] + hist[1]["samples"]
    from drl_maca.sim import REWARD_TERMS

    for r in rows:  # the named reward terms, each a mean per sample, sum to the step reward
        parts = [float(r[f"reward/{k}"]) for k in REWARD_TERMS]
        assert sum(parts) == pytest.approx(float(r["mean_step_reward"]), abs=1e-5)
        assert float(r["reward/progress"]) != 0.0 and float(r["reward/keep_right"]) == 0.0
    assert list((tmp_path / "tb").glob("events.out.tfevents.*"))
    m = load_model(tmp_path / "model")
    for key in ("config", "robot_steps", "wall_time_s", "iterations", "git_commit", "machine"):
        assert key in m.meta, key
    assert m.meta["iterations"] == 2 and m.meta["robot_steps"] == tr.robot_steps
    assert m.meta["config"]["mode"] == "fast"
    assert m.laser["offset"] == 0.05  # where the evaluation will put the laser
    torch.testing.assert_close(m.policy.state_dict()["log_std"], tr.policy.log_std.detach())
    np.testing.assert_array_equal(m.normalizer.mean("scan"), tr.normalizer.mean("scan"))
    act = LearnedPolicy(tmp_path / "model").act(np.full((2, 3, 512), 4.0, np.float32),
                                                np.ones((2, 2), np.float32),
                                                np.zeros((2, 2), np.float32))
    assert act.shape == (2, 2) and np.all(np.isfinite(act))
    assert (tmp_path / "checkpoint.pt").is_file()
    assert Trainer.saved_config(tmp_path) == cfg
    # a checkpoint written before laser_offset existed resumes with the 0.08 m it was trained with
    from drl_maca.rl import checkpoint as ckpt

    data = ckpt.load_checkpoint(tmp_path / "checkpoint.pt")
    meta = json.loads(data["meta_json"])
    del meta["config"]["laser_offset"]
    data["meta_json"] = json.dumps(meta)
    ckpt.save_checkpoint(tmp_path / "checkpoint.pt", data)
    assert Trainer.saved_config(tmp_path) == cfg.replace(laser_offset=0.08)
    # a second run into the same directory without --resume is refused
    with pytest.raises(ValueError, match="--resume"):
        Trainer(cfg, 1, tmp_path, generators=[open_area(2)], tensorboard=False, stream=None)


@pytest.mark.parametrize("mode", ["paper", "fast"])
def test_same_seed_identical_first_two_iterations(tmp_path, mode):
    cfg = PPOConfig(**{**SMALL_FAST, "mode": mode, "t_max": 300, "epochs_policy": 3,
                       "epochs_value": 2, "lr_policy": 3e-4 if mode == "fast" else 5e-5})
    runs = []
    for k in range(2):
        tr = Trainer(cfg, 1, tmp_path / f"run{k}", generators=[open_area(3)] * 2,
                     tensorboard=False, stream=None)
        hist = tr.train(2)
        runs.append((hist, tr.policy.state_dict(), tr.value.state_dict(), tr.learner.beta))
    skip = ("wall_time_s", "robot_steps_per_s", "rollout_steps_per_s", "collect_s", "batch_s",
            "update_s")
    for r0, r1 in zip(runs[0][0], runs[1][0]):
        for key in r0:
            if key not in skip:
                assert (r0[key] == r1[key]) or (np.isnan(r0[key]) and np.isnan(r1[key])), key
    for a, b in ((runs[0][1], runs[1][1]), (runs[0][2], runs[1][2])):
        for name in a:
            assert torch.equal(a[name], b[name]), name
    assert runs[0][3] == runs[1][3]
    # and a different seed gives a different run
    other = Trainer(cfg.replace(seed=1), 1, tmp_path / "other", generators=[open_area(3)] * 2,
                    tensorboard=False, stream=None)
    other.train(1)
    assert not torch.equal(other.policy.state_dict()["head.weight"], runs[0][1]["head.weight"])


def test_kl_starvation_warns_once_after_ten_one_step_updates(tmp_path):
    """A KL bound so tight that every update stops after its first minibatch step: the trainer
    says so (log line and RuntimeWarning) at the 10th such iteration in a row, not before and
    not again; an iteration with more steps restarts the count."""
    from drl_maca.rl import trainer as T

    log = io.StringIO()
    cfg = PPOConfig(**{**SMALL_FAST, "t_max": 256, "epochs_policy": 2, "epochs_value": 1,
                       "fast_kl_stop": 1e-12})
    tr = Trainer(cfg, 1, tmp_path, generators=[open_area(2)], tensorboard=False, stream=log)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning during the first 9
        for _ in range(T.KL_STARVED_ITERATIONS - 1):
            row = tr.iterate()
            assert row["early_stop"] == 1.0 and row["policy_steps"] == 1.0
    with pytest.warns(RuntimeWarning, match=r"KL bound \(fast_kl_stop 1e-12\) stopped the policy"):
        tr.iterate()
    assert log.getvalue().count("warning: the KL bound") == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tr.iterate()  # the 11th in a row: no second warning
    # the rule on rows: a two-step update in between restarts the count
    tr2 = Trainer(cfg, 1, tmp_path / "b", generators=[open_area(2)], tensorboard=False, stream=None)
    one = {"early_stop": 1.0, "policy_steps": 1.0, "iteration": 0, "std_v": 0.1, "std_w": 0.1}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for k in range(2 * T.KL_STARVED_ITERATIONS - 1):
            tr2._check_kl_starvation(dict(one, policy_steps=2.0) if k == T.KL_STARVED_ITERATIONS - 1 else one)
    with pytest.warns(RuntimeWarning, match="std now v 0.1"):
        tr2._check_kl_starvation(one)


def test_paper_mode_stage1_iteration_obeys_early_stop(tmp_path):
    """One Algorithm-1 iteration on the real stage-1 scenario (20 robots), with a learning
    rate large enough that the KL passes 4 KL_target within the 20 epochs."""
    cfg = PPOConfig(t_max=1000, lr_policy=2e-3, chunk_size=512)
    tr = Trainer(cfg, 1, tmp_path, tensorboard=False, stream=None)
    assert tr.sim.num_robots == 20 and tr.sim.group_names == ["random_open"]
    row = tr.iterate()
    assert row["samples"] > 1000
    assert row["early_stop"] == 1.0 and 1 <= row["policy_epochs"] < 20
    assert row["kl"] > 4 * cfg.kl_target
    assert row["value_epochs"] == 10
    assert row["beta"] == pytest.approx(1.5)  # KL > beta_high * KL_target -> beta * alpha


def test_small_learning_run_success_rises_to_ninety_percent(tmp_path):
    """Real learning from scratch: 16 independent open areas with one robot each, goals
    1.5-3 m away, random headings, fast mode.

    The random-init policy (deterministic and stochastic) almost never arrives (within 0.1 m).
    Training stops once a monitoring evaluation (96 robot-episodes) reaches 0.95; then a *fresh*
    deterministic evaluation on other seeds (160 robot-episodes) must reach 0.9.
    """
    gens = [open_area()] * 16
    cfg = PPOConfig(**SMALL_FAST)
    tr = Trainer(cfg, 1, tmp_path, generators=gens, tensorboard=False, stream=None)
    t0 = time.perf_counter()
    monitor = range(100, 106)
    start = evaluate(tr.policy, tr.normalizer, gens, seeds=monitor)
    curve = [(0, 0.0, float("nan"), start)]
    first_train_success = None
    for it in range(1, 41):
        row = tr.iterate()
        if first_train_success is None:
            first_train_success = row["success"]
        if it % 5 == 0:
            s = evaluate(tr.policy, tr.normalizer, gens, seeds=monitor)
            curve.append((it, time.perf_counter() - t0, row["success"], s))
            if s >= 0.95:
                break
    final = evaluate(tr.policy, tr.normalizer, gens, seeds=range(200, 210))
    print("\nlearning curve (iteration, wall s, train success (stochastic), eval success "
          "(deterministic)):")
    for it, wall, tr_s, ev in curve:
        print(f"  {it:3d} {wall:6.1f} s  train {tr_s:.2f}  eval {ev:.2f}")
    print(f"final deterministic success {final:.3f} after {tr.iteration} iterations, "
          f"{tr.robot_steps} robot-steps, {time.perf_counter() - t0:.0f} s")
    assert start <= 0.1 and first_train_success <= 0.1
    assert final >= 0.9


def test_stage2_init_from_stage1_model(tmp_path):
    """--init: stage 2 starts from a stage-1 model's weights and normaliser, lr_theta 2e-5,
    on the 58 robots of the 7 stage-2 scenarios."""

    s1 = Trainer(PPOConfig(**{**SMALL_FAST, "t_max": 200, "epochs_policy": 1, "epochs_value": 1}),
                 1, tmp_path / "s1", generators=[open_area(2)] * 2, tensorboard=False, stream=None)
    s1.train(1)
    m = load_model(tmp_path / "s1" / "model")
    cfg = PPOConfig(t_max=300, epochs_policy=1, epochs_value=1)
    s2 = Trainer(cfg, 2, tmp_path / "s2", init_model=tmp_path / "s1" / "model",
                 tensorboard=False, stream=None)
    assert s2.sim.num_robots == 58 and len(s2.sim.group_names) == 7
    for name, t in m.policy.state_dict().items():
        assert torch.equal(s2.policy.state_dict()[name], t), name
    for name, t in m.value.state_dict().items():
        assert torch.equal(s2.value.state_dict()[name], t), name
    np.testing.assert_array_equal(s2.normalizer.mean("goal"), m.normalizer.mean("goal"))
    assert s2.learner.opt_policy.param_groups[0]["lr"] == 2e-5
    row = s2.iterate()
    assert row["samples"] > 300
    assert s2.normalizer.count > m.normalizer.count  # statistics keep aggregating
    assert s2.model_meta()["init_model"] == str(tmp_path / "s1" / "model")
    # the "circles" mix (PPOConfig.stage2_mix) adds the two evenly spaced circles
    s3 = Trainer(dataclasses.replace(cfg, stage2_mix="circles"), 2, tmp_path / "s3",
                 init_model=tmp_path / "s1" / "model", tensorboard=False, stream=None)
    assert s3.sim.num_robots == 88 and len(s3.sim.group_names) == 9
    assert s3.sim.group_names[7:] == ["train_circle_even"] * 2
    # init_std_scale: the --init model's std times the factor at the start, not on --resume
    said = io.StringIO()
    s4 = Trainer(dataclasses.replace(cfg, init_std_scale=0.5), 2, tmp_path / "s4",
                 init_model=tmp_path / "s1" / "model", tensorboard=False, stream=said)
    v0, w0 = torch.exp(m.policy.log_std.detach()).tolist()
    assert f"policy std (v {v0:.3g} m/s, w {w0:.3g} rad/s) x init_std_scale 0.5 -> (v {0.5 * v0:.3g}, " \
        in said.getvalue()
    want = m.policy.log_std.detach() + np.log(0.5)
    torch.testing.assert_close(s4.policy.log_std.detach(), want, rtol=0, atol=1e-6)
    torch.testing.assert_close(torch.exp(s4.policy.log_std.detach()),
                               0.5 * torch.exp(m.policy.log_std.detach()), rtol=1e-6, atol=0)
    s4.iterate()
    after = s4.policy.log_std.detach().clone()
    back = Trainer(dataclasses.replace(cfg, init_std_scale=0.5), 2, tmp_path / "s4",
                   init_model=tmp_path / "s1" / "model", resume=True, tensorboard=False,
                   stream=None)
    assert torch.equal(back.policy.log_std.detach(), after)  # the run's own std, not halved again
    with pytest.raises(ConfigError, match="init_std_scale"):
        PPOConfig(init_std_scale=0.0)
    # proximity_weight / proximity_margin reach the training simulator's SimConfig
    s5 = Trainer(dataclasses.replace(cfg, t_max=100, proximity_weight=-1.5, proximity_margin=0.3), 2,
                 tmp_path / "s5", generators=[open_area(2)], tensorboard=False, stream=None)
    assert (s5.sim.config.w_proximity, s5.sim.config.proximity_margin) == (-1.5, 0.3)
    assert s5.model_meta()["sim_config"]["w_proximity"] == -1.5
    with pytest.raises(ValueError, match="proximity"):
        Trainer(dataclasses.replace(cfg, proximity_weight=-1.0), 2, tmp_path / "s6",
                generators=[open_area(2)], sim_config=SimConfig(), tensorboard=False, stream=None)
    with pytest.raises(ConfigError, match="proximity_weight"):
        PPOConfig(proximity_weight=1.0)
    # collision_reward is the training simulator's r_collision (the paper's -15 by default)
    assert cfg.sim_config().r_collision == -15.0
    s7 = Trainer(dataclasses.replace(cfg, t_max=100, collision_reward=-30.0), 2, tmp_path / "s7",
                 generators=[open_area(2)], tensorboard=False, stream=None)
    assert s7.sim.config.r_collision == -30.0 and s7.model_meta()["sim_config"]["r_collision"] == -30.0
    with pytest.raises(ValueError, match="collision_reward is -30.0 .* r_collision=-15.0"):
        Trainer(dataclasses.replace(cfg, collision_reward=-30.0), 2, tmp_path / "s8",
                generators=[open_area(2)], sim_config=SimConfig(), tensorboard=False, stream=None)
    for bad in (0.0, 5.0):
        with pytest.raises(ConfigError, match="collision_reward .*r_collision: must be a finite reward < 0"):
            PPOConfig(collision_reward=bad)
    with pytest.raises(ConfigError, match="collision_reward: must be a finite number"):
        PPOConfig(collision_reward=float("nan"))
    # progress is the training simulator's progress distance (the paper's straight line by default)
    assert cfg.sim_config().progress == "euclidean"
    s9 = Trainer(dataclasses.replace(cfg, t_max=100, progress="geodesic"), 2, tmp_path / "s9",
                 generators=[open_area(2)], tensorboard=False, stream=None)
    assert s9.sim.config.progress == "geodesic" and s9.model_meta()["sim_config"]["progress"] == "geodesic"
    with pytest.raises(ValueError, match="progress is 'geodesic' .* progress='euclidean'"):
        Trainer(dataclasses.replace(cfg, progress="geodesic"), 2, tmp_path / "s10",
                generators=[open_area(2)], sim_config=SimConfig(), tensorboard=False, stream=None)
    with pytest.raises(ConfigError, match="progress .*must be 'euclidean'"):
        PPOConfig(progress="manhattan")


def test_anchor_kl_anchors_to_the_init_policy_and_resumes_with_it(tmp_path):
    """PPOConfig.anchor_kl: the anchor is the --init policy (frozen), the log carries the KL
    from it, and a resumed run (even one resumed without --init) keeps the same anchor; a run
    without --init, or a run started without an anchor resumed with one, is refused."""

    s1 = Trainer(PPOConfig(**{**SMALL_FAST, "t_max": 200, "epochs_policy": 1, "epochs_value": 1}),
                 1, tmp_path / "s1", generators=[open_area(2)] * 2, tensorboard=False, stream=None)
    s1.train(1)
    init = load_model(tmp_path / "s1" / "model").policy.state_dict()
    cfg = PPOConfig(**{**SMALL_FAST, "t_max": 200, "epochs_policy": 2, "epochs_value": 1,
                       "lr_policy": 1e-3, "anchor_kl": 1.0})
    with pytest.raises(ValueError, match="--init"):
        Trainer(cfg, 1, tmp_path / "no_init", generators=[open_area(2)], tensorboard=False, stream=None)
    t = Trainer(cfg, 1, tmp_path / "a", generators=[open_area(2)], init_model=tmp_path / "s1" / "model",
                tensorboard=False, stream=None)
    rows = t.train(2)
    assert all(r["anchor_kl"] > 0 for r in rows)
    for name, w in init.items():  # the anchor stays the init policy; the policy moved
        assert torch.equal(t.anchor.state_dict()[name], w), name
    assert not all(torch.equal(t.policy.state_dict()[k], w) for k, w in init.items())
    assert not any(p.requires_grad for p in t.anchor.parameters())
    back = Trainer(cfg, 1, tmp_path / "a", generators=[open_area(2)], resume=True, tensorboard=False,
                   stream=None)
    for name, w in init.items():
        assert torch.equal(back.anchor.state_dict()[name], w), name
    assert back.iterate()["anchor_kl"] > 0
    plain = Trainer(dataclasses.replace(cfg, anchor_kl=0.0), 1, tmp_path / "p", generators=[open_area(2)],
                    init_model=tmp_path / "s1" / "model", tensorboard=False, stream=None)
    assert plain.anchor is None and "anchor_kl" not in plain.iterate()
    with pytest.raises(ValueError, match="without anchor_kl"):
        Trainer(cfg, 1, tmp_path / "p", generators=[open_area(2)], resume=True, tensorboard=False,
                stream=None)


def test_v_gain_trains_the_init_model_with_the_run_gain_and_resumes_with_it(tmp_path):
    """PPOConfig.v_gain: a run from scratch builds its policy with it; a run with --init trains
    the model with the run's gain (also its anchor), saves it in the model and keeps it when
    resumed without --init; paper mode refuses a gain."""

    small = {**SMALL_FAST, "t_max": 200, "epochs_policy": 1, "epochs_value": 1}
    s1 = Trainer(PPOConfig(**{**small, "v_gain": 0.9}), 1, tmp_path / "s1", generators=[open_area(2)],
                 tensorboard=False, stream=None)
    assert s1.policy.v_gain == 0.9
    s1.train(1)
    assert load_model(tmp_path / "s1" / "model").policy.v_gain == 0.9
    cfg = PPOConfig(**{**small, "v_gain": 1.05, "anchor_kl": 1.0})
    out = io.StringIO()
    t = Trainer(cfg, 1, tmp_path / "g", generators=[open_area(2)], init_model=tmp_path / "s1" / "model",
                tensorboard=False, stream=out)
    assert "has v_gain 0.9; this run trains it with PPOConfig.v_gain 1.05" in out.getvalue()
    assert t.policy.v_gain == 1.05 and t.anchor.v_gain == 1.05
    t.train(1)
    assert load_model(tmp_path / "g" / "model").policy.v_gain == 1.05
    back = Trainer(cfg, 1, tmp_path / "g", generators=[open_area(2)], resume=True, tensorboard=False,
                   stream=None)
    assert back.policy.v_gain == 1.05 and back.anchor.v_gain == 1.05
    for bad, match in (({"v_gain": 3.0}, "v_gain"), ({"v_gain": 1.05, "mode": "paper"}, "mode: fast")):
        with pytest.raises(ConfigError, match=match):
            PPOConfig(**{**small, **bad}).validate()


def test_ppo_continues_a_model_with_inverse_channels_saves_and_resumes(tmp_path):
    """A model with inverse-range channels (drl-maca distill's) as --init: the run keeps them,
    its normaliser updates their statistics, the saved model has them, --resume rebuilds them
    from the checkpoint."""
    from drl_maca.rl.model_io import save_model
    from drl_maca.rl.network import add_inverse_channels

    small = {**SMALL_FAST, "t_max": 200, "epochs_policy": 1, "epochs_value": 1}
    s1 = Trainer(PPOConfig(**small), 1, tmp_path / "s1", generators=[open_area(2)],
                 tensorboard=False, stream=None)
    s1.train(1)
    m = load_model(tmp_path / "s1" / "model")
    save_model(tmp_path / "inv", add_inverse_channels(m.policy), add_inverse_channels(m.value),
               m.normalizer.with_inverse(0.1), dict(m.meta))
    t = Trainer(PPOConfig(**small), 2, tmp_path / "r", generators=[open_area(2)], init_model=tmp_path / "inv",
                tensorboard=False, stream=None)
    assert t.policy.inverse and t.value.inverse and t.normalizer.inverse_floor == 0.1
    before = t.normalizer.count
    t.iterate()
    assert t.normalizer._count["scan_inv"] > 0 and t.normalizer.count > before
    assert t.policy.conv1.weight[:, 3:].abs().sum() > 0  # PPO moved the zero weights
    t.save_checkpoint()
    t.save_model()
    saved = load_model(tmp_path / "r" / "model")
    assert saved.policy.inverse and saved.normalizer.inverse_floor == 0.1
    back = Trainer(PPOConfig(**small), 2, tmp_path / "r", generators=[open_area(2)], resume=True,
                   init_model=tmp_path / "inv", tensorboard=False, stream=None)
    assert back.iteration == 1 and back.policy.inverse and back.normalizer.inverse_floor == 0.1
    for name, p in t.policy.state_dict().items():
        assert torch.equal(back.policy.state_dict()[name], p), name
    np.testing.assert_array_equal(back.normalizer.mean("scan_inv"), t.normalizer.mean("scan_inv"))


def test_init_model_widened_to_more_frames_trains_saves_and_evaluates(tmp_path):
    """PPOConfig.frames 5 from a 3-frame --init model: the simulator stacks 5 scans, the
    policy, critic and normaliser are widened (same actions on the same newest 3 scans), the
    run trains, saves a 5-frame model, resumes, and the evaluation stacks 5 scans for it."""
    from drl_maca.eval.policies import LearnedController
    from drl_maca.eval.runner import run_episode

    small = {**SMALL_FAST, "t_max": 200, "epochs_policy": 1, "epochs_value": 1}
    s1 = Trainer(PPOConfig(**small), 1, tmp_path / "s1", generators=[open_area(2)],
                 tensorboard=False, stream=None)
    s1.train(1)
    m = load_model(tmp_path / "s1" / "model")
    cfg = PPOConfig(**{**small, "frames": 5})
    t = Trainer(cfg, 2, tmp_path / "w", generators=[open_area(2)], init_model=tmp_path / "s1" / "model",
                tensorboard=False, stream=None)
    assert t.sim.config.frames == 5
    assert (t.policy.frames, t.value.frames, t.normalizer.frames) == (5, 5, 5)
    np.testing.assert_array_equal(t.normalizer.mean("scan"), m.normalizer.mean("scan"))
    rng = np.random.default_rng(3)
    scans = rng.uniform(0.2, 4.0, (4, 5, 512)).astype(np.float32)
    goal = rng.uniform(-2, 2, (4, 2)).astype(np.float32)
    vel = rng.uniform(0, 1, (4, 2)).astype(np.float32)
    with torch.no_grad():
        wide = t.policy(*map(torch.from_numpy, t.normalizer.normalize(scans, goal, vel)))
        m.normalizer.frozen = True
        narrow = m.policy(*map(torch.from_numpy, m.normalizer.normalize(scans[:, 2:], goal, vel)))
    torch.testing.assert_close(wide, narrow, rtol=0, atol=1e-6)
    row = t.iterate()
    assert row["samples"] > 200
    t.save_model()
    w = load_model(tmp_path / "w" / "model")
    assert w.policy.frames == 5 and w.info["architecture"]["frames"] == 5
    assert w.meta["sim_config"]["frames"] == 5 and w.meta["config"]["frames"] == 5
    back = Trainer(cfg, 2, tmp_path / "w", generators=[open_area(2)], resume=True,
                   init_model=tmp_path / "s1" / "model", tensorboard=False, stream=None)
    assert back.iteration == 1 and back.policy.frames == 5
    for name, p in t.policy.state_dict().items():
        assert torch.equal(back.policy.state_dict()[name], p), name
    # --init-value: the critic of another model (here the widened run's) replaces the init one's
    iv = Trainer(cfg, 2, tmp_path / "iv", generators=[open_area(2)], init_model=tmp_path / "s1" / "model",
                 init_value=tmp_path / "w" / "model", tensorboard=False, stream=None)
    for name, p in w.value.state_dict().items():
        assert torch.equal(iv.value.state_dict()[name], p), name
    wide_init = load_model(tmp_path / "s1" / "model").policy
    assert torch.equal(iv.policy.conv1.weight[:, 2:], wide_init.conv1.weight)  # the --init policy
    assert iv.model_meta()["init_value"] == str(tmp_path / "w" / "model")
    with pytest.raises(ValueError, match="needs --init"):
        Trainer(cfg, 2, tmp_path / "iv2", generators=[open_area(2)], init_value=tmp_path / "w" / "model",
                tensorboard=False, stream=None)
    from drl_maca.rl import ship

    assert ship.main([str(tmp_path / "s1"), str(tmp_path / "s1_shipped")]) == 0  # no critic
    with pytest.raises(ValueError, match="has no value network"):
        Trainer(cfg, 2, tmp_path / "iv3", generators=[open_area(2)], init_model=tmp_path / "s1" / "model",
                init_value=tmp_path / "s1_shipped", tensorboard=False, stream=None)
    ctrl = LearnedController(tmp_path / "w" / "model")
    assert ctrl.frames == 5 and ctrl.settings()["frames"] == 5
    ep = run_episode(ctrl, open_area(2, time_limit=3.0), seed=1, record=False)
    assert ep.steps > 0 and ep.outcome.shape == (2,)
    with pytest.raises(ValueError, match="5 scan frames"):
        run_episode(ctrl, open_area(2), seed=1, config=SimConfig())
    # fewer frames than the init model, a bad count, a conflicting sim_config: clear errors
    with pytest.raises(ValueError, match="widened to more frames"):
        Trainer(PPOConfig(**small), 2, tmp_path / "x", generators=[open_area(2)],
                init_model=tmp_path / "w" / "model", tensorboard=False, stream=None)
    with pytest.raises(ValueError, match="frames"):
        Trainer(cfg, 2, tmp_path / "y", generators=[open_area(2)], sim_config=SimConfig(),
                tensorboard=False, stream=None)
    with pytest.raises(ConfigError, match="frames"):
        PPOConfig(frames=0)


def test_value_warmup_holds_the_policy_for_its_iterations_across_resume(tmp_path):
    """value_warmup 2: iterations 1 and 2 fit the critic only (policy weights bit-identical,
    KL 0, 0 policy epochs) even when the run is resumed in between; iteration 3 moves the
    policy. And snapshot_every keeps the model of every N-th iteration."""
    cfg = PPOConfig(**{**SMALL_FAST, "t_max": 200, "epochs_policy": 2, "epochs_value": 1,
                       "value_warmup": 2, "checkpoint_every": 1})
    gens = [open_area(2)] * 2
    tr = Trainer(cfg, 1, tmp_path / "run", generators=gens, tensorboard=False, stream=None)
    start = copy.deepcopy(tr.policy.state_dict())
    row = tr.iterate()
    assert row["policy_epochs"] == 0 and row["kl"] == 0.0
    del tr
    back = Trainer(cfg, 1, tmp_path / "run", generators=gens, resume=True, tensorboard=False,
                   stream=None, snapshot_every=2)
    assert back.iteration == 1
    row = back.train(2)[-1]
    assert row["iteration"] == 2 and row["policy_epochs"] == 0 and row["kl"] == 0.0
    for k, t in back.policy.state_dict().items():
        assert torch.equal(t, start[k]), k
    row = back.train(3)[-1]
    assert row["iteration"] == 3 and row["policy_epochs"] > 0 and row["kl"] > 0
    assert any(not torch.equal(t, start[k]) for k, t in back.policy.state_dict().items())
    # snapshot_every 2: the model of iteration 2 (the warm-up's policy, its fitted critic) is kept

    assert sorted(p.name for p in (tmp_path / "run" / "snapshots").iterdir()) == ["it000002"]
    snap = load_model(tmp_path / "run" / "snapshots" / "it000002")
    assert snap.meta["iterations"] == 2 and snap.value is not None
    for k, t in snap.policy.state_dict().items():
        assert torch.equal(t, start[k]), k
    with pytest.raises(ValueError, match="snapshot_every"):
        Trainer(cfg, 1, tmp_path / "neg", generators=gens, tensorboard=False, stream=None,
                snapshot_every=-1)
    with pytest.raises(ConfigError, match="value_warmup"):
        PPOConfig(value_warmup=-1).validate()


def test_stage1_density_curriculum_shrinks_on_success_and_resumes(tmp_path):
    """curriculum_side: the random_open square starts at 30 m, shrinks by curriculum_shrink after
    each iteration whose success reaches curriculum_success (0 here: always), never below the
    scenario's own side, and is restored by --resume. Respawned robots start inside it."""
    from drl_maca.sim.scenarios import make_random_open

    cfg = PPOConfig(**{**SMALL_FAST, "t_max": 700, "epochs_policy": 1, "epochs_value": 1,
                       "curriculum_side": 30.0, "curriculum_success": 0.0,
                       "curriculum_shrink": 0.5, "checkpoint_every": 1})
    gen = make_random_open(4)  # own side: 8 m
    tr = Trainer(cfg, 1, tmp_path / "run", generators=[gen], tensorboard=False, stream=None)
    assert tr.sim.respawn_group.tolist() == [True]
    assert tr.curriculum_side == 30.0 and gen.params["side"] == 30.0
    assert np.abs(tr.sim.state.pos).max() <= 15.0
    sides = [tr.iterate()["curriculum_side"] for _ in range(3)]
    assert sides == [30.0, 15.0, 8.0] and tr.curriculum_side == 8.0 and gen.params["side"] == 8.0
    gen2 = make_random_open(4)
    back = Trainer(cfg, 1, tmp_path / "run", generators=[gen2], resume=True, tensorboard=False,
                   stream=None)
    assert back.curriculum_side == 8.0 and gen2.params["side"] == 8.0
    # a success threshold that is never met keeps the square where it is; 0 turns it off
    hold = Trainer(cfg.replace(curriculum_success=1.0), 1, tmp_path / "hold",
                   generators=[make_random_open(4)], tensorboard=False, stream=None)
    hold.iterate()
    assert hold.curriculum_side == 30.0
    off = Trainer(cfg.replace(curriculum_side=0.0), 1, tmp_path / "off",
                  generators=[make_random_open(4)], tensorboard=False, stream=None)
    assert off.curriculum_side is None and "curriculum_side" not in off.iterate()


def test_laser_offset_jitter_redraws_the_mount_every_iteration_and_resumes_with_it(tmp_path):
    """laser_offset 0.04 +- 0.03: each iteration's simulator has its own mount in [0.01, 0.07]
    (logged as laser_offset), the model keeps the centre of the range, and a resumed run draws
    the same mounts as an uninterrupted one."""
    cfg = PPOConfig(**{**SMALL_FAST, "t_max": 100, "epochs_policy": 1, "epochs_value": 1,
                       "checkpoint_every": 1, "laser_offset": 0.04, "laser_offset_jitter": 0.03})
    gens = [open_area(2)]
    tr = Trainer(cfg, 1, tmp_path / "a", generators=gens, tensorboard=False, stream=None)
    rows = tr.train(4)
    mounts = [r["laser_offset"] for r in rows]
    assert all(0.01 <= m <= 0.07 for m in mounts) and len(set(mounts)) == 4
    assert tr.model_meta()["laser"]["offset"] == 0.04
    part = Trainer(cfg, 1, tmp_path / "b", generators=gens, tensorboard=False, stream=None)
    part.train(2)
    del part
    back = Trainer(cfg, 1, tmp_path / "b", generators=gens, resume=True, tensorboard=False, stream=None)
    assert back.sim.config.laser_offset == mounts[1]
    assert [r["laser_offset"] for r in back.train(4)[-2:]] == mounts[2:]
    for bad in (-0.01, 0.05, float("nan")):
        with pytest.raises(ConfigError, match="laser_offset_jitter"):
            PPOConfig(laser_offset=0.04, laser_offset_jitter=bad).validate()


def test_shield_imitation_labels_the_rollout_logs_and_moves_the_policy(tmp_path):
    """PPOConfig.shield_imitation: the collector labels every sample with the shield's
    correction of its action mean (recomputed here from the stored observations), the log
    carries the labelled fraction and the term, labelling draws no random numbers (the first
    rollout equals one without labels), and the term changes the update. The topic trainer
    and the paper mode refuse it."""
    from drl_maca.rl.shield import imitation_targets
    from drl_maca.ros.trainer_node import check_topic_config

    # robots 0.6 m apart, head-on in a narrow area: the shield acts on some samples
    gens = [open_area(4, side=3.0, trip=(1.0, 2.0))] * 2
    base = dict(SMALL_FAST, t_max=400, epochs_policy=2, epochs_value=1, lr_policy=1e-3)
    rows, firsts = {}, {}
    for w in (0.0, 50.0):
        t = Trainer(PPOConfig(**base, shield_imitation=w), 1, tmp_path / f"w{w}", generators=gens,
                    tensorboard=False, stream=None)
        ro = t.collector.collect(400)
        firsts[w] = ro
        if w:
            sc = t.sim.config
            means = t.collector._policy_mean(ro.scans, ro.goal, ro.vel)
            radius = np.full(len(ro.scans), 0.12)
            tgt, mask = imitation_targets(means, ro.scans[:, -1], sc.beam_angles(),
                                          laser_offset=sc.laser_offset, range_max=sc.range_max,
                                          footprint=radius, dt=sc.dt, v_max=sc.v_max, w_max=sc.w_max)
            np.testing.assert_array_equal(ro.shield_mask, mask)
            np.testing.assert_allclose(ro.shield_target, tgt, rtol=0, atol=1e-6)
            assert 0 < mask.sum() < len(mask)
        else:
            assert ro.shield_target is None and ro.shield_mask is None
        t2 = Trainer(PPOConfig(**base, shield_imitation=w), 1, tmp_path / f"r{w}", generators=gens,
                     tensorboard=False, stream=None)
        rows[w] = t2.train(2)
        with open(tmp_path / f"r{w}" / "progress.csv") as f:
            header = next(csv.reader(f))
        assert ("shield_labelled" in header) == (w > 0)
    np.testing.assert_array_equal(firsts[0.0].actions, firsts[50.0].actions)
    np.testing.assert_array_equal(firsts[0.0].scans, firsts[50.0].scans)
    assert all(0 < r["shield_labelled"] < 1 and r["shield_imitation"] > 0 for r in rows[50.0])
    assert "shield_labelled" not in rows[0.0][0]
    assert rows[0.0][0]["kl"] != rows[50.0][0]["kl"]  # same data, another loss
    with pytest.raises(ConfigError, match="shield_imitation"):
        PPOConfig(mode="paper", shield_imitation=1.0)
    with pytest.raises(ConfigError, match="shield_imitation"):
        PPOConfig(mode="fast", shield_imitation=-1.0)
    with pytest.raises(ValueError, match="shield_imitation"):
        check_topic_config(PPOConfig(mode="fast", shield_imitation=1.0))


def test_teacher_imitation_labels_the_chosen_groups_and_pulls_the_student_there(tmp_path):
    """PPOConfig.teacher_imitation: after each rollout a saved teacher model labels the samples
    of the robots in teacher_groups with the actions it would drive (its own normaliser, the
    clipped mean: checked against reference_actions), the other samples are not labelled, the
    log carries the labelled fraction, and the term moves the student's turn towards the
    teacher's (a teacher whose head is biased to turn left at ~0.76 rad/s) much more than PPO
    alone does; teacher_free leaves a group to PPO alone, unlabelled by either teacher. A
    teacher from another laser mount, a group the mix lacks, and the configs that cannot run
    are refused."""
    from drl_maca.rl.policy import reference_actions
    from drl_maca.rl.teacher import Teacher
    from drl_maca.ros.trainer_node import check_topic_config

    gens = [open_area(3, side=4.0, name="open_a"), open_area(3, side=4.0, name="open_b")]
    base = dict(SMALL_FAST, t_max=400, epochs_policy=2, epochs_value=1, lr_policy=1e-3)
    tt = Trainer(PPOConfig(**dict(base, seed=5)), 1, tmp_path / "t", generators=gens,
                 tensorboard=False, stream=None)
    with torch.no_grad():
        tt.policy.head.bias.copy_(torch.tensor([2.0, 1.0]))  # v ~0.88 m/s, w tanh(1) = 0.76 rad/s
    tdir = tt.save_model(tmp_path / "teacher")
    teacher = load_model(tdir)

    taught = dict(base, teacher_model=str(tdir), teacher_imitation=50.0, teacher_groups="open_b")
    t = Trainer(PPOConfig(**taught), 1, tmp_path / "s", generators=gens, tensorboard=False,
                stream=None)
    ro = t.collector.collect(400)
    n = t.sim.num_robots
    np.testing.assert_array_equal(ro.group[:n], t.sim.group)  # first step: every robot acts
    tgt, mask = t.teachers[0].labels(ro.scans, ro.goal, ro.vel, ro.group)
    np.testing.assert_array_equal(mask, ro.group == 1)
    assert 0 < mask.sum() < len(mask)
    ref = reference_actions(teacher.policy, teacher.normalizer, ro.scans, ro.goal, ro.vel)
    np.testing.assert_allclose(tgt[mask], ref[mask], rtol=0, atol=1e-5)
    assert np.all(tgt[~mask] == 0)
    assert np.all(ref[mask, 1] > 0.7)  # the teacher turns left everywhere
    with pytest.raises(ValueError, match="group"):  # some groups only: the samples' groups needed
        t.teachers[0].labels(ro.scans, ro.goal, ro.vel)
    every, every_mask = Teacher(tdir, t.sim.config, t.sim.group_names).labels(
        ro.scans, ro.goal, ro.vel, ro.group)  # no groups: every sample
    assert every_mask.all()
    np.testing.assert_allclose(every, ref, rtol=0, atol=1e-5)
    # teacher_others: a second teacher (turning right) labels the groups the first leaves out
    with torch.no_grad():
        tt.policy.head.bias.copy_(torch.tensor([2.0, -1.0]))
    odir = tt.save_model(tmp_path / "other")
    two = Trainer(PPOConfig(**dict(taught, teacher_others=str(odir))), 1, tmp_path / "two",
                  generators=gens, tensorboard=False, stream=None)
    two.collector.collect(400)
    two_tgt, two_mask = two.teachers[1].labels(ro.scans, ro.goal, ro.vel, ro.group)
    np.testing.assert_array_equal(two_mask, ~mask)
    other = load_model(odir)
    np.testing.assert_allclose(two_tgt[~mask], reference_actions(
        other.policy, other.normalizer, ro.scans, ro.goal, ro.vel)[~mask], rtol=0, atol=1e-5)
    row = two.iterate()
    assert row["teacher_labelled"] == 1.0  # every sample has one teacher
    # teacher_free: a group no teacher labels, the others' teacher included
    free = Trainer(PPOConfig(**dict(taught, teacher_others=str(odir), teacher_free="open_a")), 1,
                   tmp_path / "free", generators=gens, tensorboard=False, stream=None)
    masks = [tm.labels(ro.scans, ro.goal, ro.vel, ro.group)[1] for tm in free.teachers]
    np.testing.assert_array_equal(masks[0], mask)
    assert not masks[1].any()
    assert 0.2 < free.iterate()["teacher_labelled"] < 0.8  # open_b's samples only

    def turn_gap(trainer):  # mean |w_student - w_teacher| on the labelled samples
        means = trainer.collector._policy_mean(ro.scans[mask], ro.goal[mask], ro.vel[mask])
        return float(np.mean(np.abs(np.clip(means[:, 1], -1, 1) - ref[mask, 1])))

    gaps = {}
    for w in (0.0, 50.0):
        cfg = PPOConfig(**(taught if w else base))
        tr = Trainer(cfg, 1, tmp_path / f"r{w}", generators=gens, tensorboard=False, stream=None)
        before = turn_gap(tr)
        rows = tr.train(3)
        gaps[w] = (before, turn_gap(tr))
        with open(tmp_path / f"r{w}" / "progress.csv") as f:
            header = next(csv.reader(f))
        assert ("teacher_labelled" in header) == (w > 0)
        if w:
            assert all(0.2 < r["teacher_labelled"] < 0.8 and r["teacher_imitation"] > 0
                       for r in rows)
    assert gaps[0.0][0] == pytest.approx(gaps[50.0][0])  # the same student at the start
    assert gaps[50.0][1] < 0.8 * gaps[50.0][0]
    assert gaps[50.0][1] < gaps[0.0][1] - 0.05

    for key in ("teacher_groups", "teacher_free"):
        with pytest.raises(ValueError, match=key):
            names = "open_b,circle" if key == "teacher_groups" else "circle"
            Trainer(PPOConfig(**dict(taught, **{key: names})), 1, tmp_path / f"u_{key}",
                    generators=gens, tensorboard=False, stream=None)
    with pytest.raises(ValueError, match="laser"):
        Trainer(PPOConfig(**dict(taught, laser_offset=0.08)), 1, tmp_path / "v",
                generators=gens, tensorboard=False, stream=None)
    for bad in (dict(teacher_imitation=1.0), dict(teacher_model=str(tdir)),
                dict(teacher_imitation=-1.0, teacher_model=str(tdir)),
                dict(teacher_imitation=1.0, teacher_model=str(tdir), teacher_groups="a,,b"),
                dict(teacher_imitation=1.0, teacher_model=str(tdir), teacher_others=str(tdir)),
                dict(teacher_free="open_a"),
                dict(teacher_imitation=1.0, teacher_model=str(tdir), teacher_free="open_a,"),
                dict(teacher_imitation=1.0, teacher_model=str(tdir), teacher_groups="open_a",
                     teacher_free="open_a")):
        with pytest.raises(ConfigError, match="teacher"):
            PPOConfig(mode="fast", **bad)
    with pytest.raises(ConfigError, match="teacher_imitation"):
        PPOConfig(mode="paper", teacher_imitation=1.0, teacher_model=str(tdir))
    with pytest.raises(ValueError, match="teacher_imitation"):
        check_topic_config(PPOConfig(mode="fast", teacher_imitation=1.0, teacher_model=str(tdir)))


def test_clear_view_labels_hand_computed():
    """teacher_clear_view's labels: a sample is labelled only where every beam of every frame
    reads at least the range; v = v_max cos(angle) (0 when the goal is behind), w = 2 angle
    clipped to w_max, the angle wrapped; unlabelled rows are 0."""
    from drl_maca.rl.teacher import clear_view_labels

    scans = np.full((7, 3, 8), 4.0, np.float32)
    scans[5, 0, 3] = 3.9  # something at 3.9 m in the oldest frame
    scans[6, 2, 7] = 2.0  # in the newest frame
    goal = np.array([[5.0, 0.0], [5.0, 0.3], [2.0, 1.0], [1.0, -2.0], [3.0, 2 * math.pi + 0.1],
                     [5.0, 0.0], [5.0, 0.0]], np.float32)
    tgt, mask = clear_view_labels(scans, goal, 4.0, v_max=1.0, w_max=1.0)
    np.testing.assert_array_equal(mask, [True, True, True, True, True, False, False])
    want = np.array([[1.0, 0.0], [math.cos(0.3), 0.6], [math.cos(1.0), 1.0], [0.0, -1.0],
                     [math.cos(0.1), 0.2], [0.0, 0.0], [0.0, 0.0]])
    np.testing.assert_allclose(tgt, want, rtol=0, atol=1e-5)
    tgt, mask = clear_view_labels(scans, goal, 3.9, v_max=0.5, w_max=0.5)  # 3.9 m is clear of 3.9
    np.testing.assert_array_equal(mask, [True] * 6 + [False])
    np.testing.assert_allclose(tgt[1], [0.5 * math.cos(0.3), 0.5], rtol=0, atol=1e-5)
    bad_goal = goal.copy()
    bad_goal[0, 1] = np.nan
    assert not clear_view_labels(scans, bad_goal, 4.0, 1.0, 1.0)[1][0]  # no label from NaN
    assert clear_view_labels(scans[:0], goal[:0], 4.0, 1.0, 1.0)[1].shape == (0,)
    with pytest.raises(ValueError, match="goal"):
        clear_view_labels(scans, goal[:3], 4.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="clear_range"):
        clear_view_labels(scans, goal, 0.0, 1.0, 1.0)


def test_teacher_clear_view_overrides_the_teacher_where_nothing_is_in_view(tmp_path):
    """PPOConfig.teacher_clear_view: the trainer labels the samples with nothing in view straight
    to the goal instead of the teacher's action, keeps the teacher's labels elsewhere, logs the
    fraction (clear_labelled); a range beyond the laser and a range without a teacher are refused."""
    from drl_maca.rl.teacher import clear_view_labels

    gens = [open_area(1, side=4.0, name="alone"), open_area(4, side=1.5, name="crowd")]
    base = dict(SMALL_FAST, t_max=400, epochs_policy=1, epochs_value=1)
    tt = Trainer(PPOConfig(**dict(base, seed=5)), 1, tmp_path / "t", generators=gens,
                 tensorboard=False, stream=None)
    with torch.no_grad():
        tt.policy.head.bias.copy_(torch.tensor([2.0, 1.0]))  # a teacher that turns left everywhere
    tdir = tt.save_model(tmp_path / "teacher")
    taught = dict(base, teacher_model=str(tdir), teacher_imitation=10.0, teacher_clear_view=4.0)
    t = Trainer(PPOConfig(**taught), 1, tmp_path / "s", generators=gens, tensorboard=False, stream=None)
    ro = t.collector.collect(400)
    teacher_tgt, _ = t.teachers[0].labels(ro.scans, ro.goal, ro.vel, ro.group)
    t.label_rollout(ro)
    straight, clear = clear_view_labels(ro.scans, ro.goal, 4.0, 1.0, 1.0)
    assert 0 < clear.sum() < len(clear)  # the lone robot sees nothing most of the time
    assert clear[ro.group == 0].mean() > clear[ro.group == 1].mean()  # the crowd sees each other
    assert ro.teacher_mask.all()
    np.testing.assert_array_equal(ro.teacher_target[clear], straight[clear])
    np.testing.assert_array_equal(ro.teacher_target[~clear], teacher_tgt[~clear])
    assert np.all(teacher_tgt[clear, 1] > 0.7) and np.all(np.abs(straight[clear, 1]) <= 1.0)
    assert t.clear_labelled == pytest.approx(clear.mean())
    row = t.iterate()
    assert 0 < row["clear_labelled"] < 1
    with open(tmp_path / "s" / "progress.csv") as f:
        assert "clear_labelled" in next(csv.reader(f))
    # no teacher model: the clear-view labels alone, the rest of the samples unlabelled
    alone = Trainer(PPOConfig(**dict(base, teacher_imitation=10.0, teacher_clear_view=4.0)), 1,
                    tmp_path / "alone", generators=gens, tensorboard=False, stream=None)
    assert alone.teachers == []
    ro2 = alone.collector.collect(400)
    alone.label_rollout(ro2)
    straight2, clear2 = clear_view_labels(ro2.scans, ro2.goal, 4.0, 1.0, 1.0)
    np.testing.assert_array_equal(ro2.teacher_mask, clear2)
    np.testing.assert_array_equal(ro2.teacher_target, straight2)
    row = alone.iterate()
    assert row["teacher_labelled"] == pytest.approx(row["clear_labelled"]) and 0 < row["clear_labelled"] < 1
    with pytest.raises(ValueError, match="range_max"):
        Trainer(PPOConfig(**dict(taught, teacher_clear_view=4.5)), 1, tmp_path / "far",
                generators=gens, tensorboard=False, stream=None)
    for bad in (dict(teacher_clear_view=4.0), dict(teacher_clear_view=-1.0, teacher_imitation=1.0,
                                                   teacher_model=str(tdir))):
        with pytest.raises(ConfigError, match="teacher_clear_view"):
            PPOConfig(mode="fast", **bad)
    with pytest.raises(ConfigError, match="teacher_model"):  # groups choose a teacher's samples
        PPOConfig(mode="fast", teacher_imitation=1.0, teacher_clear_view=4.0, teacher_groups="alone")


def _pace_recipe():
    """``(rounds, dists, ships)`` of ``make -n reproduce-pace PACE_FROM=models/stage2_seventeenth``
    (each round's ``demos`` commands and the ``ship-model`` commands as their words after the
    tool, the ``distill`` commands parsed), after checking that by default it starts from the copy ``reproduce-distill`` ships
    and that its tools are three pace rounds (nine recordings, one per group), one settling round
    (two recordings), a fourth pace round and three more settling rounds."""
    from drl_maca.rl import distill as distill_mod

    cmds, tools = _chained_recipe("reproduce-pace", "PACE_FROM", "reproduce-distill", "runs/stage2_distill6",
                                  "runs/shipped/stage2_seventeenth", "models/stage2_seventeenth")
    pace, settle = ["demos"] * 9 + ["distill", "ship-model"], ["demos", "demos", "distill", "ship-model"]
    assert tools == pace * 3 + settle + pace + settle * 3
    demos = [c[2:] for c in cmds if c[1:2] == ["demos"]]
    dists = [distill_mod.build_parser().parse_args(c[2:]) for c in cmds if c[1:2] == ["distill"]]
    ships = [c[2:] for c in cmds if c[1:2] == ["ship-model"]]
    ends = np.cumsum([9, 9, 9, 2, 9, 2, 2, 2])
    return [demos[a:b] for a, b in zip([0, *ends[:-1]], ends)], dists, ships


#: the pace rounds of `make reproduce-pace` (0-based; the others settle the round before)
PACE_ROUNDS = (0, 1, 2, 4)


def test_make_reproduce_pace_is_four_pace_rounds_and_four_settling_rounds():
    """`make reproduce-pace`: each round records its model's own states (the pace rounds 1-3 and
    5: one file per group, the crowded groups, two circles and the corridor family, with NH-ORCA's
    labels beside them, `--teacher nh-orca`; the settling rounds 4 and 6-8: the distillation's own
    two files of the crowded and the corridor-family groups, no teacher) on new episodes and
    distils that model on them: round 6's go and cruise labels, the arrival anchored, bf16; pace
    labels in the pace rounds, arrive labels from round 2. Round 2 is shipped as the eighteenth,
    round 4 as the nineteenth, round 8 as the default; each round starts from the ship of the
    round before."""
    from drl_maca.rl import distill as distill_mod

    rounds, dists, ships = _pace_recipe()
    demos = [d for r in rounds for d in r]
    assert [d.model for d in dists] == ["models/stage2_seventeenth"] + [s[1] for s in ships[:-1]]
    assert ships == [[d.out, s[1], "--keep-value"] for d, s in zip(dists, ships)]
    assert [s[1] for s in ships] == ["runs/shipped/stage2_pace1", "runs/shipped/stage2_eighteenth",
                                     "runs/shipped/stage2_pace3", "runs/shipped/stage2_nineteenth",
                                     "runs/shipped/stage2_pace5", "runs/shipped/stage2_pace6",
                                     "runs/shipped/stage2_pace7", "runs/shipped/stage2"]
    for k, (dist, mine) in enumerate(zip(dists, rounds)):
        paced = k in PACE_ROUNDS
        assert all(_opt(d, "--policy") == dist.model and "--all-steps" in d for d in mine)
        assert all(("--teacher" in d and _opt(d, "--teacher") == "nh-orca") == paced for d in mine)
        assert dist.states.split(",") == [_opt(d, "--out") for d in mine]
        cfg = distill_mod.config_from_args(dist)
        assert (cfg.go_speed, cfg.cruise_clear, cfg.anchor_goal, cfg.bf16, cfg.measure_every) == (0.5, 2.0, 1.0, True, 0)
        assert cfg.pace_near == (3.0 if paced else None) and cfg.arrive_goal == (None if k == 0 else 0.3)
        assert cfg.teach_goal is None
    for k in PACE_ROUNDS[1:]:  # the pace rounds: the same groups
        assert [_opt(d, "--scenario") for d in rounds[k]] == [_opt(d, "--scenario") for d in rounds[0]]
    # the settling rounds: the distillation recipe's own groups
    default, _ = _chained_recipe("reproduce-distill", "DISTILL_FROM", "reproduce-corridor",
                                 "runs/stage2_corridor3", "runs/shipped/stage2_eleventh", "models/stage2_eleventh")
    default_demos = [c[2:] for c in default if c[1:2] == ["demos"]]
    for k in set(range(len(rounds))) - set(PACE_ROUNDS):
        assert [_scenario_words(c) for c in rounds[k]] == [_scenario_words(c) for c in default_demos[:2]]
    # new episodes every round: no (group, seed) twice, no file twice
    pairs = [(tuple(_scenario_words(d)), _opt(d, "--seed")) for d in demos]
    assert len(set(pairs)) == len(pairs) == len({_opt(d, "--out") for d in demos}) == 44


@pytest.mark.parametrize("name, k, base, lineage_up", [
    ("stage2_eighteenth", 1, "stage2_seventeenth", ["runs/stage2_pace2", "runs/shipped/stage2_pace1"]),
    ("stage2_nineteenth", 3, "stage2_eighteenth", ["runs/stage2_pace4", "runs/shipped/stage2_pace3"]),
    ("stage2", 7, "stage2_nineteenth", ["runs/stage2_pace8", "runs/shipped/stage2_pace7", "runs/shipped/stage2_pace6",
                                        "runs/shipped/stage2_pace5"])])
def test_shipped_pace_models_are_what_make_reproduce_pace_repeats(name, k, base, lineage_up):
    """models/stage2_eighteenth (session 45, the default of session 45) is round 2 of `make
    reproduce-pace` from the shipped seventeenth, models/stage2_nineteenth (session 46, the
    default of session 46) its round 4 from the eighteenth, models/stage2 (the twentieth release,
    session 47) its round 8 from the nineteenth: each recorded its settings, states and sources,
    its lineage runs through the rounds since the model it starts from (kept in models/), the
    critic is kept, the statistics of the ranges, goal and velocity are the seventeenth's, the
    labels were fitted."""
    from drl_maca.rl import distill as distill_mod

    rounds, dists, ships = _pace_recipe()
    dist, mine = dists[k], rounds[k]
    m = load_model(ROOT / "models" / name)
    start = load_model(ROOT / "models" / base)
    d = m.meta["distill"]
    # its command's settings; those added after the model was made (the teach labels: session 47)
    # were their defaults then
    assert _recorded_settings(d) == dataclasses.asdict(distill_mod.config_from_args(dist))
    assert d["states"] == dist.states.split(",") and d["samples"] == m.meta["robot_steps"]
    assert [(s["policy"], s["seed"], s.get("teacher")) for s in d["states_source"]] == [
        (dist.model, int(_opt(x, "--seed")), _opt(x, "--teacher") if "--teacher" in x else None) for x in mine]
    assert m.meta["init_model"] == dist.model
    # the model's lineage: its own round, the rounds since the model it starts from (shipped), then that model
    lineage, up = m.meta["lineage"], len(lineage_up)
    assert [x["model"] for x in lineage[:up]] == lineage_up
    assert [x["shipped_from"] for x in lineage[1:up]] == [ships[k - j][0] for j in range(1, up)]
    assert lineage[up]["shipped_from"] == start.meta["shipped_from"] and lineage[up + 1:] == start.meta["lineage"][1:]
    assert m.meta["lineage_total"]["robot_steps"] == sum(x["robot_steps"] for x in lineage)
    assert m.value is not None and m.value.inverse and m.laser == start.laser
    seventeenth = load_model(ROOT / "models" / "stage2_seventeenth")
    for g in ("scan", "goal", "vel"):
        np.testing.assert_array_equal(m.normalizer.mean(g), seventeenth.normalizer.mean(g))
    hist = d["history"]
    assert [h["epoch"] for h in hist] == [0, 5]
    assert hist[0]["gap_anchor"] == 0.0
    for label in ("arrive",) + (("pace",) if dist.pace_near is not None else ()):  # the labels fitted
        assert hist[0][f"{label}_labelled"] > 0 and hist[-1][f"gap_{label}"] < hist[0][f"gap_{label}"]
