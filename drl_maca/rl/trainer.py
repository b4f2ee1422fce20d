"""Multi-scenario, multi-stage PPO training (paper Sec. IV-C, Algorithm 1).

:class:`Trainer` ties the pieces together: a train-mode simulator over the stage's scenario
groups, the shared policy and value networks, the observation normaliser, the rollout
collector and the PPO learner. Each iteration:

1. collect > t_max valid samples from all robots of all groups (:mod:`rollout`);
2. values, GAE, normaliser update, normalised batch;
3. the PPO update (:mod:`ppo`, paper or fast mode) and the beta rule;
4. one row of ``DIR/progress.csv``, TensorBoard scalars in ``DIR/tb``, then
   ``DIR/checkpoint.pt`` (every iteration, atomically: a ``kill -9`` loses at most the
   iteration in progress), and one progress line on the terminal; every
   ``checkpoint_every`` iterations and at the end,
   the model directory ``DIR/model`` (:func:`drl_maca.rl.model_io.save_model`).

Stage 1 trains on ``stage1_generators()`` (20 robots, random open scenario); stage 2 on
``stage2_generators()`` (58 robots in the 7 training scenarios) with lr_theta = 2e-5,
normally starting (``init_model``) from a stage-1 model's weights and normaliser.

Seeding: everything random derives from ``cfg.seed`` through ``np.random.SeedSequence``:
network initialisation (private torch generators), the simulator's scenario draws, the action
noise and the minibatch order; torch's global RNG is seeded too (and checkpointed) although
nothing in training draws from it.
"""
from __future__ import annotations

import copy
import csv
import dataclasses
import json
import math
import os
import platform
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, TextIO

import numpy as np
import torch

from drl_maca.rl import checkpoint as ckpt
from drl_maca.rl.config import PPOConfig
from drl_maca.bench import cpu_has_native_bf16
from drl_maca.rl.ppo import PPOLearner
from drl_maca.rl.rollout import RolloutCollector

#: Iterations a stage runs when none are given (the paper: ~600 iterations for both stages).
DEFAULT_ITERATIONS = {1: 200, 2: 400}
MODEL_SUBDIR = "model"
SNAPSHOT_SUBDIR = "snapshots"
PROGRESS_CSV = "progress.csv"
#: Consecutive iterations whose policy update the KL bound ended after at most one optimiser
#: step before the trainer warns (:meth:`Trainer._check_kl_starvation`).
KL_STARVED_ITERATIONS = 10
TB_SUBDIR = "tb"


def stage_generators(stage: int, mix: str = "paper", conflict_bank: str = "") -> list:
    """The scenario generators of a curriculum stage (paper Sec. IV-C); ``mix``: the stage-2
    mix (``PPOConfig.stage2_mix``), ``conflict_bank`` its ``train_conflicts`` group's banks
    (``PPOConfig.conflict_bank``)."""
    from drl_maca.sim import scenarios

    if stage == 1:
        if str(conflict_bank).strip():
            raise ValueError("PPOConfig.conflict_bank is a stage-2 setting (its train_conflicts group); "
                             "clear it for stage 1")
        return scenarios.stage1_generators()
    if stage == 2:
        return scenarios.stage2_generators(mix, conflict_bank)
    raise ValueError(f"stage must be 1 or 2, got {stage!r}")


def git_commit() -> Optional[str]:
    """``git rev-parse HEAD`` of the source checkout, or None."""
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                             text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else None


def machine() -> dict:
    try:
        from drl_maca.bench import machine_info

        return machine_info()
    except Exception:  # bench package unavailable: the essentials
        return {"cpu_count": os.cpu_count(), "python": platform.python_version(),
                "torch": torch.__version__}


def _frozen_copy(net):
    """A copy of ``net`` in eval mode with no gradients (PPOConfig.anchor_kl's anchor)."""
    a = copy.deepcopy(net).eval()
    for p in a.parameters():
        p.requires_grad_(False)
    return a


def _seeds(seed: int) -> dict:
    ss = np.random.SeedSequence(int(seed))
    words = ss.generate_state(3, dtype=np.uint32)
    kids = ss.spawn(2)
    return {"policy": int(words[0]), "value": int(words[1]), "sim": int(words[2]),
            "actions": kids[0], "minibatch": kids[1]}


def _fmt(x: float, spec: str) -> str:
    return "nan" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def open_run_dir(out_dir, stage: int, resume: bool, stage_opt: str = "--stage",
                 out_opt: str = "--out", resume_how: str = "pass --resume"):
    """Create ``out_dir`` and return ``(out, checkpoint path, saved checkpoint or None)``.

    Refuses to start over an existing run unless ``resume`` and to resume a run of another
    stage; the ``*_opt`` / ``resume_how`` words name the caller's options in the messages."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / ckpt.CHECKPOINT_FILE
    saved = None
    if resume and path.is_file():
        saved = ckpt.load_checkpoint(path)
        meta = json.loads(saved["meta_json"])
        if int(meta["stage"]) != int(stage):
            raise ckpt.CheckpointError(
                f"{path} is a stage-{meta['stage']} run; resume it with {stage_opt} "
                f"{meta['stage']} (or choose another {out_opt})")
    elif not resume and path.is_file():
        raise ckpt.CheckpointError(
            f"{out} already holds a training run ({path.name}); {resume_how} to continue it, "
            f"or choose another {out_opt}")
    return out, path, saved


class Trainer:
    """One training run in ``out_dir`` (see module docstring).

    Args:
        cfg: hyper-parameters.
        stage: 1 or 2 (scenarios and lr_theta).
        out_dir: run directory (created).
        generators: scenario groups; default :func:`stage_generators` of ``stage``.
        init_model: model directory to start from (weights + normaliser), e.g. stage 1's.
        resume: continue from ``out_dir/checkpoint.pt`` if it exists.
        sim_config: ``SimConfig`` of the simulator (default paper constants).
        tensorboard: write TensorBoard scalars to ``out_dir/tb``.
        stream: where progress lines go (None: silent).
        snapshot_every: also keep the model of every N-th iteration in
            ``out_dir/snapshots/itNNNNNN`` (weights, value network, normaliser, ~6 MB each), the
            candidates of a checkpoint choice on validation seeds; 0 = off.
    """

    #: class defaults, for subclasses with their own ``__init__`` (the ROS TopicTrainer)
    snapshot_every: int = 0
    stop_requested: bool = False
    init_value: Optional[str] = None
    conflict_digest: Optional[str] = None

    def __init__(self, cfg: PPOConfig, stage: int, out_dir, generators: Optional[Sequence] = None,
                 init_model=None, resume: bool = False, sim_config=None,
                 tensorboard: bool = True, stream: Optional[TextIO] = sys.stdout,
                 snapshot_every: int = 0, init_value=None):
        from drl_maca.rl.network import PolicyNet, ValueNet, widen_frames
        from drl_maca.rl.normalizer import ObsNormalizer
        from drl_maca.sim import MultiRobotSim

        if int(snapshot_every) < 0:
            raise ValueError(f"snapshot_every must be >= 0 iterations (0 = off), "
                             f"got {snapshot_every}")
        self.snapshot_every = int(snapshot_every)
        self._kl_starved = 0  # consecutive iterations the KL bound stopped after <= 1 step

        self.out, self.ckpt_path, saved = open_run_dir(out_dir, stage, resume)
        self.stream = stream
        self.cfg = cfg
        self.stage = int(stage)
        torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        if cfg.bf16 and cpu_has_native_bf16() is False:
            warnings.warn("PPOConfig.bf16 is true but this CPU has no bfloat16 hardware (neither "
                          "amx_bf16 nor avx512_bf16 in /proc/cpuinfo): the emulated bf16 update "
                          "can be several times slower than fp32 (compare with drl-maca bench "
                          "train); pass --set bf16=false to train in fp32", RuntimeWarning,
                          stacklevel=2)
        seeds = _seeds(cfg.seed)
        if sim_config is not None and cfg.proximity_weight != 0:
            raise ValueError("PPOConfig.proximity_weight is set and a sim_config is given: set the "
                             "proximity penalty in one of them (SimConfig.w_proximity)")
        if sim_config is not None and cfg.keep_right_weight != 0:
            raise ValueError("PPOConfig.keep_right_weight is set and a sim_config is given: set the "
                             "keep-right penalty in one of them (SimConfig.w_keep_right)")
        if sim_config is not None and cfg.collision_reward != sim_config.r_collision:
            raise ValueError(f"PPOConfig.collision_reward is {cfg.collision_reward} and the given "
                             f"sim_config has r_collision={sim_config.r_collision}: set the same "
                             f"reward in both")
        if sim_config is not None and cfg.progress != sim_config.progress:
            raise ValueError(f"PPOConfig.progress is {cfg.progress!r} and the given sim_config has "
                             f"progress={sim_config.progress!r}: set the same distance in both")
        if sim_config is not None and cfg.frames != sim_config.frames:
            raise ValueError(f"PPOConfig.frames is {cfg.frames} and the given sim_config has "
                             f"frames={sim_config.frames}: set the same number in both")
        self.sim_config = sim_config or cfg.sim_config()
        sc = self.sim_config
        self.generators = (list(generators) if generators is not None
                           else stage_generators(stage, cfg.stage2_mix, cfg.conflict_bank))
        self.sim = MultiRobotSim(self.generators, seed=seeds["sim"], mode="train", config=sc,
                                 respawn=cfg.respawn)
        #: SHA-256 of PPOConfig.conflict_bank's files (None without), checked on --resume
        self.conflict_digest = None
        if cfg.conflict_bank.strip():
            from drl_maca.rl.demos import files_digest
            from drl_maca.sim.conflicts import ConflictGenerator

            self.conflict_digest = files_digest(cfg.conflict_bank)
            gens = [g for g in self.generators if isinstance(g, ConflictGenerator)]
            n = len(gens[0]) if gens else 0  # every train_conflicts group reads the same banks
            self._say(f"{len(gens)} train_conflicts group(s) draw from {n} conflict layouts of {cfg.conflict_bank}")
        # Stage-1 density curriculum (PPOConfig.curriculum_side): the square of random_open
        # generators starts large and shrinks to the scenario's own side as success rises.
        self._curriculum = [g for g in self.generators
                            if getattr(g, "name", None) == "random_open" and "side" in g.params]
        self._curriculum_final = {id(g): float(g.params["side"]) for g in self._curriculum}
        self.curriculum_side = None
        if self._curriculum and cfg.curriculum_side > 0:
            self._set_curriculum_side(max(cfg.curriculum_side,
                                          max(self._curriculum_final.values())))
        self.init_model = str(init_model) if init_model else None
        self.init_value = str(init_value) if init_value else None
        if init_value and not init_model:
            raise ValueError("--init-value needs --init (it replaces the --init model's critic)")
        if cfg.anchor_kl > 0 and not init_model and saved is None:
            raise ValueError("PPOConfig.anchor_kl keeps the policy near the one the run starts from: "
                             "give that model with --init (or set anchor_kl 0)")
        #: the frozen policy of PPOConfig.anchor_kl (the --init policy), else None
        self.anchor = None
        if init_model and saved is None:
            from drl_maca.rl.model_io import load_model

            def fit(net, source):  # PPOConfig.frames: older frames enter with zero weights
                if net.num_beams != sc.num_beams or net.frames > sc.frames:
                    raise ValueError(f"{source} takes {net.frames} x {net.num_beams} scans, the "
                                     f"simulator gives {sc.frames} x {sc.num_beams} (a model can "
                                     f"only be widened to more frames: PPOConfig.frames)")
                return widen_frames(net, sc.frames) if net.frames < sc.frames else net

            loaded = load_model(init_model)
            if loaded.policy.frames < sc.frames:
                self._say(f"widening --init model {init_model} from {loaded.policy.frames} to "
                          f"{sc.frames} scan frames (added frames start with zero weights)")
            pol = fit(loaded.policy, f"--init model {init_model}")
            if (pol.v_max, pol.w_max) != (sc.v_max, sc.w_max):
                raise ValueError(f"--init model {init_model} has action bounds "
                                 f"({pol.v_max}, {pol.w_max}), the simulator ({sc.v_max}, "
                                 f"{sc.w_max})")
            if pol.v_gain != cfg.v_gain:
                self._say(f"--init model {init_model} has v_gain {pol.v_gain:g}; this run trains "
                          f"it with PPOConfig.v_gain {cfg.v_gain:g}")
                pol.v_gain = float(cfg.v_gain)
            if cfg.anchor_kl > 0:  # the --init policy, with this run's v_gain
                self.anchor = _frozen_copy(pol)
            self.policy = pol.train()
            for p in self.policy.parameters():
                p.requires_grad_(True)
            if cfg.init_std_scale != 1.0:
                before = torch.exp(self.policy.log_std.detach()).tolist()
                with torch.no_grad():
                    self.policy.log_std.add_(math.log(cfg.init_std_scale))
                after = torch.exp(self.policy.log_std.detach()).tolist()
                # a model that was itself trained with a scaled std is scaled again: say so
                self._say(f"--init model {init_model}: policy std (v {before[0]:.3g} m/s, w "
                          f"{before[1]:.3g} rad/s) x init_std_scale {cfg.init_std_scale:g} -> "
                          f"(v {after[0]:.3g}, w {after[1]:.3g})")
            critic, source = loaded.value, f"--init model {init_model}"
            if init_value:  # the critic of another run (e.g. for a shipped, critic-less model)
                critic, source = load_model(init_value).value, f"--init-value model {init_value}"
                if critic is None:
                    raise ValueError(f"{source} has no value network")
            if critic is not None:
                self.value = fit(critic, source).train()
                for p in self.value.parameters():
                    p.requires_grad_(True)
            else:
                self.value = ValueNet(sc.num_beams, sc.frames, seed=seeds["value"], inverse=pol.inverse)
            loaded.normalizer = loaded.normalizer.with_frames(sc.frames)
            self.normalizer = loaded.normalizer
            self.normalizer.frozen = False
            self.init_meta = loaded.meta
        else:
            # a resumed run of a model with inverse-range channels (drl-maca distill) has them
            floor = json.loads(saved["meta_json"]).get("inverse_floor") if saved is not None else None
            self.policy = PolicyNet(sc.num_beams, sc.frames, sc.v_max, sc.w_max,
                                    seed=seeds["policy"], v_gain=cfg.v_gain, inverse=floor is not None)
            self.value = ValueNet(sc.num_beams, sc.frames, seed=seeds["value"], inverse=floor is not None)
            self.normalizer = ObsNormalizer(sc.num_beams, sc.frames, inverse_floor=floor)
            self.init_meta = None
        self.action_rng = np.random.default_rng(seeds["actions"])
        self.minibatch_rng = np.random.default_rng(seeds["minibatch"])
        #: draws of the laser mount per iteration (PPOConfig.laser_offset_jitter)
        self.mount_rng = np.random.default_rng([int(cfg.seed), 0x1A5E])
        self.collector = RolloutCollector(self.sim, self.policy, self.normalizer, self.action_rng,
                                          backend=cfg.rollout_backend, threads=cfg.threads,
                                          shield_labels=cfg.shield_imitation > 0)
        if saved is not None and cfg.anchor_kl > 0:
            if saved.get("anchor") is None:
                raise ValueError(f"{self.ckpt_path}: the run was started without anchor_kl (its "
                                 "checkpoint holds no anchor policy); resume it with anchor_kl 0")
            self.anchor = _frozen_copy(self.policy)
            self.anchor.load_state_dict(saved["anchor"])
        #: PPOConfig.teacher_imitation's teachers (loaded from their directories, also on
        #: resume): the teacher of teacher_groups, then teacher_others's, each with its groups
        self.teachers = []
        #: fraction of the last batch labelled by teacher_clear_view
        self.clear_labelled = 0.0
        if cfg.teacher_imitation > 0:
            from drl_maca.rl.teacher import Teacher, parse_groups

            groups, free = parse_groups(cfg.teacher_groups), parse_groups(cfg.teacher_free)
            if cfg.teacher_model.strip():
                self.teachers.append(Teacher(cfg.teacher_model, sc, self.sim.group_names, groups, free=free))
            if cfg.teacher_others.strip():
                self.teachers.append(Teacher(cfg.teacher_others, sc, self.sim.group_names, groups,
                                             others=True, free=free))
            if cfg.teacher_clear_view > sc.range_max:
                raise ValueError(f"teacher_clear_view {cfg.teacher_clear_view} m is beyond the laser's "
                                 f"range_max {sc.range_max} m: no scan could read that far")
            if cfg.teacher_clear_view > 0:
                self._say(f"samples with nothing in view within {cfg.teacher_clear_view:g} m are labelled "
                          f"straight to the goal (teacher_clear_view)")
            for t in self.teachers:
                which = ("every group" if not t.groups else
                         ("every group but " if t.others else "") + ", ".join(t.groups))
                which += f" (never {', '.join(free)})" if free else ""
                self._say(f"teacher {t.model_dir} labels {which} (teacher_imitation "
                          f"{cfg.teacher_imitation:g})")
        #: PPOConfig.demo_imitation's demonstrations (a DemoSet, raw observations) and the
        #: SHA-256 of their files
        self.demos, self.demo_digest = None, None
        if cfg.demo_imitation > 0:
            from drl_maca.rl.demos import load_for_run

            self.demos, self.demo_digest = load_for_run(cfg, sc)
            d = self.demos
            self._demo_tensors = tuple(torch.from_numpy(x) for x in (d.scans, d.goal, d.vel, d.action))
            self._say(f"{len(self.demos)} demonstrations from {cfg.demo_path} (demo_imitation "
                      f"{cfg.demo_imitation:g}, {cfg.demo_batch} per minibatch)")
        self.learner = PPOLearner(self.policy, self.value, cfg, stage=self.stage, anchor=self.anchor)
        self.iteration = 0
        self.robot_steps = 0
        self.wall_time_s = 0.0
        self.history: List[dict] = []
        self.resumed_exactly: Optional[bool] = None
        if saved is not None:
            self._restore(saved)
        names = list(dict.fromkeys(self.sim.group_names))
        self.scenario_names = names
        self._csv_fields = None
        self._tb = None
        self._tb_enabled = bool(tensorboard)
        self._git = git_commit()

    def _set_curriculum_side(self, side: float) -> None:
        """Set the square side [m] of every stage-1 generator (never below its own side)."""
        self.curriculum_side = float(side)
        for g in self._curriculum:
            g.params["side"] = max(float(side), self._curriculum_final[id(g)])

    def _advance_curriculum(self, success: float) -> None:
        if self.curriculum_side is None or not (success >= self.cfg.curriculum_success):
            return
        final = max(self._curriculum_final.values())
        self._set_curriculum_side(max(final, self.curriculum_side * self.cfg.curriculum_shrink))

    # ------------------------------------------------------------------ checkpoint
    @staticmethod
    def saved_config(out_dir) -> Optional[PPOConfig]:
        """The config of the run checkpointed in ``out_dir``, or None if there is none.

        A resumed run should start from it (then apply deliberate overrides): the Trainer uses
        the config it is given."""
        path = Path(out_dir) / ckpt.CHECKPOINT_FILE
        if not path.is_file():
            return None
        meta = json.loads(ckpt.load_checkpoint(path)["meta_json"])
        saved = dict(meta["config"])
        # runs checkpointed before the field existed had their laser 0.08 m ahead of the centre
        saved.setdefault("laser_offset", 0.08)
        return PPOConfig.from_dict(saved)

    def checkpoint_payload(self) -> dict:
        sim_state = ckpt.sim_state(self.sim)
        meta = {
            "stage": self.stage,
            "inverse_floor": self.normalizer.inverse_floor,
            "iteration": self.iteration,
            "robot_steps": self.robot_steps,
            "wall_time_s": self.wall_time_s,
            "config": self.cfg.to_dict(),
            "action_rng": ckpt.rng_state(self.action_rng),
            "minibatch_rng": ckpt.rng_state(self.minibatch_rng),
            "mount_rng": ckpt.rng_state(self.mount_rng),
            "sim_laser_offset": float(self.sim.config.laser_offset),
            "sim_rng": ckpt.rng_state(self.sim.rng),
            "sim_exact": sim_state is not None,
            "init_model": self.init_model,
            "init_value": self.init_value,
            "group_names": list(self.sim.group_names),
            "curriculum_side": self.curriculum_side,
            "demo_digest": self.demo_digest,
            "conflict_digest": self.conflict_digest,
        }
        return {
            "meta_json": json.dumps(meta),
            "policy": self.policy.state_dict(),
            "value": self.value.state_dict(),
            "learner": self.learner.state_dict(),
            "normalizer": ckpt.array_dict_to_tensors(self.normalizer.state_dict()),
            "collector": ckpt.encode(self.collector.state_dict(), "collector"),
            "sim": sim_state,
            "torch_rng": torch.get_rng_state(),
            "anchor": None if self.anchor is None else self.anchor.state_dict(),
        }

    def save_checkpoint(self) -> None:
        ckpt.save_checkpoint(self.ckpt_path, self.checkpoint_payload())

    def _restore(self, saved: dict) -> None:
        meta = json.loads(saved["meta_json"])
        if self.conflict_digest is not None and meta.get("conflict_digest") not in (None, self.conflict_digest):
            raise ValueError(f"{self.ckpt_path}: the conflict banks {self.cfg.conflict_bank!r} changed since the "
                             "run was checkpointed (their SHA-256 differs): restore them, or start a new run "
                             "(--init from this run's model) with the new banks")
        if self.demo_digest is not None and meta.get("demo_digest") not in (None, self.demo_digest):
            raise ValueError(f"{self.ckpt_path}: the demonstration files {self.cfg.demo_path!r} changed since "
                             "the run was checkpointed (their SHA-256 differs): restore them, or start a new "
                             "run (--init from this run's model) with the new files")
        self.policy.load_state_dict(saved["policy"])
        self.value.load_state_dict(saved["value"])
        self.learner.load_state_dict(saved["learner"])
        self.normalizer.load_state_dict(ckpt.tensor_dict_to_arrays(saved["normalizer"]))
        ckpt.set_rng_state(self.action_rng, meta["action_rng"])
        ckpt.set_rng_state(self.minibatch_rng, meta["minibatch_rng"])
        if "mount_rng" in meta:  # checkpoints from before laser_offset_jitter have none
            ckpt.set_rng_state(self.mount_rng, meta["mount_rng"])
            self.sim.config = dataclasses.replace(self.sim.config, laser_offset=float(meta["sim_laser_offset"]))
        torch.set_rng_state(saved["torch_rng"])
        self.iteration = int(meta["iteration"])
        self.robot_steps = int(meta["robot_steps"])
        self.wall_time_s = float(meta["wall_time_s"])
        self.init_model = meta.get("init_model")
        self.init_value = meta.get("init_value")
        if meta.get("curriculum_side") is not None and self._curriculum:
            self._set_curriculum_side(float(meta["curriculum_side"]))
        if saved.get("sim") is not None:
            ckpt.restore_sim_state(self.sim, saved["sim"])
            self.collector.load_state_dict(ckpt.decode(saved["collector"]))
            self.resumed_exactly = True
        else:  # no simulator snapshot: new episodes drawn from the restored simulator rng
            ckpt.set_rng_state(self.sim.rng, meta["sim_rng"])
            self.collector.restart_episodes()
            self.resumed_exactly = False

    # ------------------------------------------------------------------ model
    def model_meta(self) -> dict:
        sc = self.sim_config
        return {
            "config": self.cfg.to_dict(),
            "stage": self.stage,
            "update_mode": self.cfg.mode,
            "iterations": self.iteration,
            "robot_steps": self.robot_steps,
            "wall_time_s": round(self.wall_time_s, 3),
            "git_commit": self._git,
            "machine": machine(),
            "scenarios": list(self.sim.group_names),
            "num_robots": int(self.sim.num_robots),
            "init_model": self.init_model,
            "init_value": self.init_value,
            "demos": None if self.demos is None else {"path": self.cfg.demo_path, "sha256": self.demo_digest,
                                                      "samples": len(self.demos)},
            "conflict_bank": None if self.conflict_digest is None else {"path": self.cfg.conflict_bank,
                                                                        "sha256": self.conflict_digest},
            "sim_config": sc.to_dict() if hasattr(sc, "to_dict") else None,
            "laser": {"beams": int(sc.num_beams), "fov_rad": float(sc.fov),
                      "range_max": float(sc.range_max), "offset": float(sc.laser_offset),
                      "angle_min": -0.5 * float(sc.fov),
                      "angle_increment": float(sc.fov) / max(int(sc.num_beams) - 1, 1)},
        }

    def save_model(self, directory=None) -> Path:
        from drl_maca.rl.model_io import save_model

        d = Path(directory) if directory is not None else self.out / MODEL_SUBDIR
        meta = self.model_meta()
        save_model(d, self.policy, self.value, self.normalizer, meta, laser=meta["laser"])
        return d

    # ------------------------------------------------------------------ logging
    def _open_logs(self) -> None:
        path = self.out / PROGRESS_CSV
        if path.is_file():  # keep rows up to the checkpointed iteration (resume / kill -9)
            with open(path, newline="", encoding="utf-8") as f:
                rows = [r for r in csv.DictReader(f) if r.get("iteration", "").isdigit()
                        and int(r["iteration"]) <= self.iteration]
            if rows:
                fields = list(rows[0].keys())
                with open(path, "w", newline="", encoding="utf-8") as f:
                    w = csv.DictWriter(f, fieldnames=fields)
                    w.writeheader()
                    w.writerows(rows)
                self._csv_fields = fields
            else:
                path.unlink()
        if self._tb_enabled and self._tb is None:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError as exc:  # tensorboard missing: CSV only
                self._say(f"tensorboard unavailable ({exc}); logging to {PROGRESS_CSV} only")
                self._tb_enabled = False
            else:
                self._tb = SummaryWriter(str(self.out / TB_SUBDIR), purge_step=self.iteration + 1)

    def _write_logs(self, row: dict) -> None:
        path = self.out / PROGRESS_CSV
        if self._csv_fields is None:
            self._csv_fields = list(row.keys())
            with open(path, "w", newline="", encoding="utf-8") as f:
                csv.DictWriter(f, fieldnames=self._csv_fields).writeheader()
        with open(path, "a", newline="", encoding="utf-8") as f:
            csv.DictWriter(f, fieldnames=self._csv_fields, extrasaction="ignore").writerow(row)
            f.flush()
        if self._tb is not None:
            it = row["iteration"]
            for k, v in row.items():
                if k in ("iteration",) or not isinstance(v, (int, float)) or \
                        (isinstance(v, float) and math.isnan(v)):
                    continue
                self._tb.add_scalar(k, v, it)
            if not math.isnan(row["mean_episode_reward"]):
                # Paper Fig. 8: average reward against wall time (x axis = seconds).
                self._tb.add_scalar("reward_vs_wall_time_s/mean_episode_reward",
                                    row["mean_episode_reward"], int(round(row["wall_time_s"])))
            self._tb.flush()

    def _say(self, text: str) -> None:
        if self.stream is not None:
            print(text, file=self.stream, flush=True)

    def progress_line(self, row: dict) -> str:
        return (f"it {row['iteration']:4d} | {row['robot_steps_per_s']:6.0f} steps/s "
                f"| R {_fmt(row['mean_episode_reward'], '7.2f')} "
                f"| succ {_fmt(row['success'], '.2f')} coll {_fmt(row['collision'], '.2f')} "
                f"tout {_fmt(row['timeout'], '.2f')} ({row['episodes']} ep) "
                f"| KL {row['kl']:.2e} beta {row['beta']:.3g} ep {row['policy_epochs']:.1f} "
                f"| EV {_fmt(row['explained_variance'], '.2f')} | {row['wall_time_s']:7.1f} s")

    def label_rollout(self, ro) -> None:
        """Set ``ro.teacher_target`` / ``teacher_mask`` from the teachers
        (``PPOConfig.teacher_imitation``; their groups are disjoint) and, where nothing is in
        view, from :func:`~drl_maca.rl.teacher.clear_view_labels` (``teacher_clear_view``, which
        wins); a run without ``teacher_imitation`` leaves the rollout unlabelled."""
        if self.cfg.teacher_imitation <= 0:
            return
        labels = [t.labels(ro.scans, ro.goal, ro.vel, ro.group) for t in self.teachers]
        m = len(ro.scans)
        ro.teacher_target = sum((tgt for tgt, _ in labels), np.zeros((m, 2), np.float32))
        ro.teacher_mask = np.logical_or.reduce([msk for _, msk in labels] + [np.zeros(m, dtype=bool)])
        if self.cfg.teacher_clear_view > 0:
            from drl_maca.rl.teacher import clear_view_labels

            sc = self.sim.config
            tgt, clear = clear_view_labels(ro.scans, ro.goal, self.cfg.teacher_clear_view, sc.v_max, sc.w_max)
            ro.teacher_target[clear] = tgt[clear]
            ro.teacher_mask = ro.teacher_mask | clear
            self.clear_labelled = float(clear.mean()) if len(clear) else 0.0

    # ------------------------------------------------------------------ training
    def iterate(self) -> dict:
        """Run one iteration (collect, update, checkpoint, log); returns its log row."""
        t0 = time.perf_counter()
        if self.cfg.laser_offset_jitter > 0:  # this iteration's laser mount
            j = self.cfg.laser_offset_jitter
            mount = self.cfg.laser_offset + float(self.mount_rng.uniform(-j, j))
            self.sim.config = dataclasses.replace(self.sim.config, laser_offset=mount)
        ro = self.collector.collect(self.cfg.t_max)
        self.label_rollout(ro)
        batch = self.collector.make_batch(ro, self.value, self.cfg)
        if self.demos is not None:  # raw; each draw normalised as the batch (the normaliser just updated)
            batch.demo_scans, batch.demo_goal, batch.demo_vel, batch.demo_action = self._demo_tensors
            batch.demo_normalizer = self.normalizer
        t1 = time.perf_counter()
        stats = self.learner.update(batch, self.minibatch_rng,
                                    update_policy=self.iteration >= self.cfg.value_warmup)
        t2 = time.perf_counter()
        self.iteration += 1
        self.robot_steps += ro.num_samples
        row = self._row(ro, stats, collect_s=ro.collect_s, batch_s=t1 - t0 - ro.collect_s,
                        update_s=t2 - t1, elapsed=t2 - t0)
        if self.cfg.laser_offset_jitter > 0:
            row["laser_offset"] = self.sim.config.laser_offset  # this batch's mount
        if self.curriculum_side is not None:
            row["curriculum_side"] = self.curriculum_side  # the side this batch was drawn in
            self._advance_curriculum(row["success"])
        self.wall_time_s = row["wall_time_s"]
        # Logs first, then the checkpoint: a kill between the two leaves a CSV row beyond the
        # checkpoint, which --resume drops and recomputes (never a missing row).
        self.history.append(row)
        self._write_logs(row)
        self.save_checkpoint()
        self._say(self.progress_line(row))
        self._check_kl_starvation(row)
        return row

    def _check_kl_starvation(self, row: dict) -> None:
        """Warn once per run when the KL bound has ended the policy update after at most one
        optimiser step in each of the last :data:`KL_STARVED_ITERATIONS` iterations: the policy
        then moves by one minibatch's gradient per batch, noise more than signal
        (docs/experiments.md, session 24: every continuation of the ninth release with its own
        recipe did that)."""
        starved = row["early_stop"] == 1.0 and row["policy_steps"] <= 1
        self._kl_starved = self._kl_starved + 1 if starved else 0
        if self._kl_starved == KL_STARVED_ITERATIONS:
            bound = (f"fast_kl_stop {self.cfg.fast_kl_stop:g}" if self.cfg.mode == "fast"
                     else f"4 x kl_target {4 * self.cfg.kl_target:g}")
            msg = (f"the KL bound ({bound}) stopped the policy update after at most one step in "
                   f"each of the last {KL_STARVED_ITERATIONS} iterations (iteration "
                   f"{row['iteration']}): each batch moves the policy by one minibatch's gradient. "
                   f"Lower the policy's learning rate (lr_policy / lr_policy_stage2) or raise the "
                   f"bound; the KL of a step grows with 1/std^2 (std now v {row['std_v']:.3g}, "
                   f"w {row['std_w']:.3g}; see init_std_scale)")
            self._say("warning: " + msg)
            warnings.warn(msg, RuntimeWarning, stacklevel=2)

    def _row(self, ro, stats: Dict[str, float], collect_s, batch_s, update_s, elapsed) -> dict:
        es = ro.stats
        rates = es.rates()
        row = {
            "iteration": self.iteration,
            "wall_time_s": round(self.wall_time_s + elapsed, 3),
            "robot_steps": self.robot_steps,
            "samples": ro.num_samples,
            "robot_steps_per_s": ro.num_samples / max(elapsed, 1e-9),
            "rollout_steps_per_s": ro.num_samples / max(collect_s, 1e-9),
            "collect_s": collect_s,
            "batch_s": batch_s,
            "update_s": update_s,
            "episodes": es.episodes,
            "mean_episode_reward": es.mean_return(),
            "mean_step_reward": (float(ro.rewards[ro.valid].mean()) if ro.num_samples
                                 else float("nan")),
            "mean_episode_length": float(np.mean(es.lengths)) if es.lengths else float("nan"),
            "success": rates["success"],
            "collision": rates["collision"],
            "timeout": rates["timeout"],
        }
        for term, total in (ro.term_sums or {}).items():  # mean per sample of each reward term
            row[f"reward/{term}"] = total / ro.num_samples if ro.num_samples else float("nan")
        for k in ("policy_loss", "value_loss", "kl", "beta", "entropy", "std_v", "std_w",
                  "explained_variance", "policy_epochs", "policy_steps", "value_epochs",
                  "clip_fraction", "early_stop"):
            row[k] = float(stats[k])
        if self.anchor is not None:  # (absent in the value warm-up's rows)
            row["anchor_kl"] = float(stats.get("anchor_kl", float("nan")))
        if self.cfg.shield_imitation > 0:  # the labelled fraction and the term before its weight
            row["shield_labelled"] = float(stats["shield_labelled"])
            row["shield_imitation"] = float(stats["shield_imitation"])
        if self.cfg.teacher_imitation > 0:  # the same for the teacher's term
            row["teacher_labelled"] = float(stats["teacher_labelled"])
            row["teacher_imitation"] = float(stats["teacher_imitation"])
        if self.cfg.teacher_clear_view > 0:  # of them, the fraction labelled straight to the goal
            row["clear_labelled"] = self.clear_labelled
        if self.cfg.demo_imitation > 0:  # the demonstrations' term before its weight
            row["demo_imitation"] = float(stats["demo_imitation"])
        names = list(self.sim.group_names)
        for name in dict.fromkeys(names):
            gs = [g for g, n in enumerate(names) if n == name]
            c = es.counts[gs].sum(axis=0)
            n = float(c.sum())
            rets = [r for g in gs for r in es.group_returns[g]]
            row[f"{name}/episodes"] = int(n)
            row[f"{name}/success"] = c[0] / n if n else float("nan")
            row[f"{name}/collision"] = (c[1] + c[2]) / n if n else float("nan")
            row[f"{name}/timeout"] = c[3] / n if n else float("nan")
            row[f"{name}/mean_episode_reward"] = float(np.mean(rets)) if rets else float("nan")
        return row

    def request_stop(self) -> None:
        """Ask :meth:`train` to stop after the iteration in progress (checkpoint, log row and
        model all of that iteration); safe to call from a signal handler. ``drl-maca train``
        calls it on SIGTERM."""
        self.stop_requested = True

    def train(self, iterations: int,
              on_iteration: Optional[Callable[[dict], None]] = None) -> List[dict]:
        """Iterate until ``iterations`` in total (counting resumed ones); save the model."""
        self._open_logs()
        if self.iteration == 0 or self.resumed_exactly is not None:
            how = ("" if self.resumed_exactly is None else
                   f" (resumed at iteration {self.iteration}"
                   + ("" if self.resumed_exactly else ", new episodes: no simulator snapshot")
                   + ")")
            self._say(f"drl-maca train: stage {self.stage}, {self.sim.num_robots} robots in "
                      f"{len(self.sim.group_names)} groups ({', '.join(self.scenario_names)}), "
                      f"mode {self.cfg.mode}, t_max {self.cfg.t_max}, lr_theta "
                      f"{self.cfg.policy_lr(self.stage):g}, {self.cfg.threads} threads, "
                      f"out {self.out}{how}")
        try:
            while self.iteration < iterations:
                row = self.iterate()
                if on_iteration is not None:
                    on_iteration(row)
                if self.iteration % self.cfg.checkpoint_every == 0:
                    self.save_model()
                if self.snapshot_every and self.iteration % self.snapshot_every == 0:
                    self.save_model(self.out / SNAPSHOT_SUBDIR / f"it{self.iteration:06d}")
                if self.stop_requested:  # request_stop(): end at this iteration boundary
                    self.save_model()
                    self._say(f"stopped at iteration {self.iteration}: model saved to "
                              f"{self.out / MODEL_SUBDIR}; continue with --resume")
                    return self.history
        except KeyboardInterrupt:
            self.save_model()
            self._say(f"interrupted: model of iteration {self.iteration} saved to "
                      f"{self.out / MODEL_SUBDIR}; continue with --resume")
            raise
        finally:
            if self._tb is not None:
                self._tb.close()
                self._tb = None
        self.save_model()
        return self.history
