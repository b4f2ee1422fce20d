"""``trainer_node``: PPO training of the shared policy through ROS topics, from one or several
``sim_node`` processes.

Run it (each simulator in its own namespace, lockstep, train mode)::

    ros2 run drl_maca sim_node --ros-args -r __ns:=/sim0 -p mode:=lockstep -p sim_mode:=train \\
        -p scenario:=random_open -p num_robots:=20
    ros2 run drl_maca sim_node --ros-args -r __ns:=/sim1 -p mode:=lockstep -p sim_mode:=train \\
        -p scenario:=random_open -p num_robots:=20 -p seed:=1
    ros2 run drl_maca trainer_node --ros-args -p namespaces:="[/sim0, /sim1]" -p out:=runs/ros1

The node collects rollouts over the simulators' topics (:mod:`drl_maca.ros.topic_rollout`:
every robot of every simulator acts on each step, one batched call of the stochastic policy)
and runs the in-process trainer's iteration (:class:`drl_maca.rl.trainer.Trainer`: the same
PPO update, GAE, normaliser, logs and files): ``out/progress.csv``, ``out/tb``,
``out/checkpoint.pt`` after every iteration and ``out/model`` every ``checkpoint_every``
iterations and at the end. ``resume:=true`` continues the run checkpointed in ``out`` (after a
crash or ``kill -9``): networks, optimisers, beta, normaliser, counters and random states come
back; the simulators' episodes in progress are driven on but recorded only from each robot's
next episode (the simulators run in other processes and are not checkpointed).

A simulator that stops answering for ``sim_timeout`` seconds is dropped (its unanswered step is
discarded and its episodes are cut and bootstrapped, see :mod:`~drl_maca.ros.topic_rollout`);
training goes on with the others, and takes it back if it answers again. The node stops after
``iterations`` iterations (exit status 0), on SIGINT / SIGTERM (the model is saved first; exit
status 0), with status 1 if no simulator is left, 2 for an invalid configuration.
"""
from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path
from typing import Optional

import numpy as np
from rclpy.node import Node

from . import EXECUTORS, declare, exit_now, make_executor
from .topic_rollout import COMPAT_KEYS, SimLink, TopicCollector, normalize_namespace


def check_topic_config(cfg) -> None:
    """Raise ValueError for a PPOConfig the topic trainer cannot run: its simulator is sim_node,
    which renders the paper's observation and reward and its own scanner."""
    from drl_maca.sim import SimConfig

    paper = SimConfig()
    if (cfg.frames != paper.frames or cfg.proximity_weight != 0 or cfg.collision_reward != paper.r_collision
            or cfg.progress != paper.progress or cfg.keep_right_weight != 0):
        raise ValueError("the topic trainer runs the paper's observation and reward "
                         "(PPOConfig.frames 3, proximity_weight 0, keep_right_weight 0, collision_reward "
                         "-15, progress euclidean): train other "
                         "settings with `drl-maca train`")
    if cfg.scan_noise != 0 or cfg.scan_dropout != 0:
        raise ValueError("the topic trainer's scans come from sim_node: set its "
                         "scan_noise / scan_dropout parameters instead of PPOConfig's "
                         "(or train with `drl-maca train`)")
    if cfg.shield_imitation != 0:
        raise ValueError("PPOConfig.shield_imitation labels the in-process simulator's rollouts "
                         "only: set it to 0 (or train with `drl-maca train`)")
    if cfg.teacher_imitation != 0:
        raise ValueError("PPOConfig.teacher_imitation labels the in-process simulator's rollouts "
                         "only: set it to 0 (or train with `drl-maca train`)")
    if cfg.demo_imitation != 0:
        raise ValueError("PPOConfig.demo_imitation joins the in-process trainer's update only: set it "
                         "to 0 (or train with `drl-maca train`)")
    if cfg.conflict_bank.strip():
        raise ValueError("PPOConfig.conflict_bank feeds a train_conflicts group of the in-process simulator; "
                         "sim_node draws its own scenario: clear it (or train with `drl-maca train`)")
    if cfg.anchor_kl != 0:
        raise ValueError("the topic trainer starts from scratch (no --init model), so it has no "
                         "anchor for PPOConfig.anchor_kl: set it to 0 (or train with `drl-maca "
                         "train --init`)")


def _topic_trainer_class():
    import torch

    from drl_maca.rl import checkpoint as ckpt
    from drl_maca.rl.trainer import Trainer, _seeds, open_run_dir

    class TopicTrainer(Trainer):
        """:class:`~drl_maca.rl.trainer.Trainer` whose samples come from a
        :class:`~drl_maca.ros.topic_rollout.TopicCollector` instead of an in-process simulator.

        Everything but the simulator is the Trainer's own: :meth:`iterate` (collect, batch,
        PPO update, logs, checkpoint), the model directory, ``progress.csv`` and TensorBoard.
        ``self.sim`` is the collector (it provides ``num_robots`` and ``group_names``). Not
        supported here: ``init_model`` (start a topic run from scratch or resume one).
        """

        def __init__(self, cfg, stage: int, out_dir, make_collector, resume: bool = False,
                     tensorboard: bool = True, stream=sys.stdout):
            from drl_maca.rl.network import PolicyNet, ValueNet
            from drl_maca.rl.normalizer import ObsNormalizer
            from drl_maca.rl.ppo import PPOLearner

            check_topic_config(cfg)
            self.out, self.ckpt_path, saved = open_run_dir(
                out_dir, stage, resume, stage_opt="stage", out_opt="out",
                resume_how="set resume:=true")
            self.stream = stream
            self.cfg = cfg
            self.stage = int(stage)
            torch.set_num_threads(cfg.threads)
            torch.manual_seed(cfg.seed)
            seeds = _seeds(cfg.seed)
            self.sim_config = sc = cfg.sim_config()  # the paper's, with the run's laser_offset
            self.generators = []
            self.init_model = None
            self.init_meta = None
            self.anchor = None  # (PPOConfig.anchor_kl is refused: no --init model)
            self.teachers = []  # (PPOConfig.teacher_imitation is refused: see check_topic_config)
            self.demos, self.demo_digest = None, None  # (PPOConfig.demo_imitation is refused, too)
            self.policy = PolicyNet(sc.num_beams, sc.frames, sc.v_max, sc.w_max,
                                    seed=seeds["policy"], v_gain=cfg.v_gain)
            self.value = ValueNet(sc.num_beams, sc.frames, seed=seeds["value"])
            self.normalizer = ObsNormalizer(sc.num_beams, sc.frames)
            self.action_rng = np.random.default_rng(seeds["actions"])
            self.minibatch_rng = np.random.default_rng(seeds["minibatch"])
            self.collector = make_collector(self.policy, self.normalizer, self.action_rng)
            self.sim = self.collector
            self.learner = PPOLearner(self.policy, self.value, cfg, stage=self.stage)
            self.iteration = 0
            self.robot_steps = 0
            self.wall_time_s = 0.0
            self.history = []
            self.resumed_exactly = None
            self.curriculum_side = None  # (the in-process stage-1 curriculum does not apply)
            if saved is not None:
                self._restore(saved)
            self.scenario_names = list(dict.fromkeys(self.sim.group_names))
            self._csv_fields = None
            self._tb = None
            self._tb_enabled = bool(tensorboard)
            from drl_maca.rl.trainer import git_commit

            self._git = git_commit()

        def checkpoint_payload(self) -> dict:
            meta = {
                "stage": self.stage, "iteration": self.iteration,
                "robot_steps": self.robot_steps, "wall_time_s": self.wall_time_s,
                "config": self.cfg.to_dict(),
                "action_rng": ckpt.rng_state(self.action_rng),
                "minibatch_rng": ckpt.rng_state(self.minibatch_rng),
                "sim_exact": False, "init_model": None,
                "group_names": list(self.sim.group_names),
                "transport": "ros", "namespaces": [lk.name for lk in self.collector.links],
            }
            return {
                "meta_json": json.dumps(meta),
                "policy": self.policy.state_dict(),
                "value": self.value.state_dict(),
                "learner": self.learner.state_dict(),
                "normalizer": ckpt.array_dict_to_tensors(self.normalizer.state_dict()),
                "sim": None,
                "torch_rng": torch.get_rng_state(),
            }

        def _restore(self, saved: dict) -> None:
            meta = json.loads(saved["meta_json"])
            self.policy.load_state_dict(saved["policy"])
            self.value.load_state_dict(saved["value"])
            self.learner.load_state_dict(saved["learner"])
            self.normalizer.load_state_dict(ckpt.tensor_dict_to_arrays(saved["normalizer"]))
            ckpt.set_rng_state(self.action_rng, meta["action_rng"])
            ckpt.set_rng_state(self.minibatch_rng, meta["minibatch_rng"])
            torch.set_rng_state(saved["torch_rng"])
            self.iteration = int(meta["iteration"])
            self.robot_steps = int(meta["robot_steps"])
            self.wall_time_s = float(meta["wall_time_s"])
            self.collector.restart_episodes()
            self.resumed_exactly = False

        def model_meta(self) -> dict:
            meta = super().model_meta()
            meta["transport"] = {"kind": "ros", "namespaces": [lk.name for lk in
                                                              self.collector.links]}
            return meta

    return TopicTrainer


class TrainerNode(Node):
    """PPO over ROS topics (see module doc); :meth:`run` trains and returns the exit status."""

    def __init__(self, node_name: str = "trainer_node"):
        super().__init__(node_name)
        p = self._params = {}
        p["namespaces"] = declare(self, "namespaces", ["/"],
                                  "namespaces of the sim_node processes to train with (list, "
                                  "e.g. [/sim0, /sim1]; / = the root namespace)")
        p["out"] = declare(self, "out", "", "run directory (required): checkpoint.pt, model/, "
                           "progress.csv, tb/")
        p["resume"] = declare(self, "resume", False,
                              "continue the run checkpointed in out (a new run if there is none)")
        p["stage"] = declare(self, "stage", 1, "curriculum stage (1 or 2: selects lr_theta)")
        p["config"] = declare(self, "config", "fast",
                              "PPO config: a YAML path or a shipped name (stage1, stage2, fast); "
                              "a resumed run keeps its checkpointed config")
        p["overrides"] = declare(self, "overrides", "",
                                 "PPOConfig overrides 'key=value' separated by spaces or commas, "
                                 "e.g. 't_max=2000 epochs_policy=10'")
        p["seed"] = declare(self, "seed", -1, "seed of the networks, noise and minibatches "
                            "(-1: the config's)")
        p["iterations"] = declare(self, "iterations", 0,
                                  "total iterations of the run, resumed ones included (count; 0: "
                                  "200 for stage 1, 400 for stage 2)")
        p["sim_timeout"] = declare(self, "sim_timeout", 10.0,
                                   "drop a simulator that sent nothing for this long while its "
                                   "step results were due [s]")
        p["discovery_timeout"] = declare(self, "discovery_timeout", 60.0,
                                         "wait this long at start for every simulator's sim_info; "
                                         "then train with the ones found [s]")
        p["sync_window"] = declare(self, "sync_window", 2.0,
                                   "joining a running simulator: wait this long for the scans of "
                                   "all its active robots [s]")
        p["tensorboard"] = declare(self, "tensorboard", True, "write TensorBoard scalars to out/tb")
        p["executor"] = declare(self, "executor", "events",
                                "rclpy executor: events (EventsExecutor) or single")
        if p["executor"] not in EXECUTORS:
            raise ValueError(f"executor must be one of {EXECUTORS}, got {p['executor']!r}")
        if not p["out"]:
            raise ValueError("parameter out (the run directory) is required")
        if p["stage"] not in (1, 2):
            raise ValueError(f"stage must be 1 or 2, got {p['stage']!r}")
        for key in ("sim_timeout", "discovery_timeout", "sync_window"):
            if not (isinstance(p[key], (int, float)) and p[key] > 0):
                raise ValueError(f"parameter {key} must be a positive number [s], got {p[key]!r}")
        if not isinstance(p["iterations"], int) or p["iterations"] < 0:
            raise ValueError(f"parameter iterations must be an integer >= 0, got {p['iterations']!r}")
        names = [normalize_namespace(ns) for ns in p["namespaces"]]
        if len(set(names)) != len(names):
            raise ValueError(f"namespaces must be distinct, got {p['namespaces']!r}")
        self.cfg = self._config()
        self.stop_requested = False
        self.spin_executor = make_executor(p["executor"])
        self.spin_executor.add_node(self)
        self.links = [SimLink(self, ns) for ns in names]
        self.trainer = None

    def _config(self):
        from drl_maca.rl.config import PPOConfig
        from drl_maca.rl.train_cli import resolve_config_path
        from drl_maca.rl.trainer import Trainer

        p = self._params
        # a resumed run keeps its checkpointed config (then the overrides), as drl-maca train
        cfg = Trainer.saved_config(p["out"]) if p["resume"] else None
        self.resuming = cfg is not None
        if cfg is None:
            cfg = PPOConfig.for_stage(p["stage"])
            if p["config"]:
                cfg = cfg.with_yaml(str(resolve_config_path(p["config"])))
        cfg = cfg.with_overrides([t for t in p["overrides"].replace(",", " ").split() if t])
        if p["seed"] >= 0:
            cfg = cfg.replace(seed=int(p["seed"]))
        # simulator-side choices of the in-process trainer that sim_node does not make: off, so
        # that the run's recorded config says what happened
        extras = {k: v for k, v in (("respawn", False), ("curriculum_side", 0.0)) if hasattr(cfg, k)}
        cfg = cfg.replace(**extras)
        check_topic_config(cfg)  # before waiting for the simulators
        return cfg

    def _discover(self) -> list:
        """Spin until every simulator's sim_info came (or the discovery time-out)."""
        p = self._params
        end = time.monotonic() + p["discovery_timeout"]
        while time.monotonic() < end and not all(lk.info is not None for lk in self.links):
            if self.stop_requested:
                raise KeyboardInterrupt
            self.spin_executor.spin_once(timeout_sec=0.05)
        first = next((lk for lk in self.links if lk.info is not None), None)
        mount = (first.info.get("laser") or {}).get("offset") if first is not None else None
        if mount is not None and not self.resuming and float(mount) != self.cfg.laser_offset:
            # where the laser sits is the simulator's to say (sim_node's laser_offset); a new
            # run trains there and records it (a resumed run keeps its own and refuses others)
            self.get_logger().info(f"laser {float(mount):g} m ahead of the centre, as {first.name}'s "
                                   f"sim_node has it (the config said {self.cfg.laser_offset:g} m)")
            self.cfg = self.cfg.replace(laser_offset=float(mount))
        sc = self.cfg.sim_config()
        want = {"dt": sc.dt, "v_max": sc.v_max, "w_max": sc.w_max, "frames": sc.frames}
        found = []
        for lk in self.links:
            if lk.info is None:
                self.get_logger().warning(f"{lk.name}: no sim_node (sim_mode train, lockstep) "
                                          f"answered within {p['discovery_timeout']:g} s: "
                                          "training without it")
                continue
            bad = [k for k in COMPAT_KEYS if abs(float(lk.info[k]) - float(want[k])) > 1e-9]
            laser = lk.info.get("laser", {})
            if int(laser.get("beams", sc.num_beams)) != sc.num_beams or \
                    abs(float(laser.get("fov_rad", sc.fov)) - sc.fov) > 1e-9 or \
                    abs(float(laser.get("range_max", sc.range_max)) - sc.range_max) > 1e-9 or \
                    abs(float(laser.get("offset", sc.laser_offset)) - sc.laser_offset) > 1e-9:
                bad.append("laser")
            if bad:
                self.get_logger().error(f"{lk.name}: simulator constants {bad} differ from the "
                                        "trainer's: training without it")
                continue
            found.append(lk)
        if not found:
            raise RuntimeError(f"no simulator found in {[lk.name for lk in self.links]}")
        return found

    def run(self) -> int:
        from drl_maca.rl.trainer import DEFAULT_ITERATIONS

        p = self._params
        links = self._discover()
        cfg = self.cfg

        def make_collector(policy, normalizer, rng):
            return TopicCollector(self, self.spin_executor, links, policy, normalizer, rng,
                                  backend=cfg.rollout_backend, threads=cfg.threads,
                                  sim_timeout=p["sim_timeout"], sync_window=p["sync_window"],
                                  should_stop=lambda: self.stop_requested)

        self.trainer = _topic_trainer_class()(cfg, p["stage"], p["out"], make_collector,
                                              resume=bool(p["resume"]),
                                              tensorboard=bool(p["tensorboard"]))
        col = self.trainer.collector
        self.get_logger().info(
            f"training with {len(col.links)} simulator(s) "
            f"({', '.join(f'{lk.name}: {lk.n} robots' for lk in col.links)}), out {p['out']}")
        iterations = p["iterations"] or DEFAULT_ITERATIONS[p["stage"]]
        self.trainer.train(iterations)
        self.get_logger().info(
            f"done: {self.trainer.iteration} iterations, {self.trainer.robot_steps} robot-steps, "
            f"{col.dropped} simulator drop(s); model in {Path(p['out']) / 'model'}")
        return 0


def main(args=None) -> int:
    """Entry point (``ros2 run drl_maca trainer_node``); ends the process (see :func:`exit_now`)."""
    exit_now(train_main(args))


def train_main(args=None) -> int:
    """rclpy start-up, :meth:`TrainerNode.run`, shutdown; returns the exit status."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from drl_maca.rl.checkpoint import CheckpointError
    from drl_maca.rl.config import ConfigError

    argv = list(sys.argv if args is None else args)
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node: Optional[TrainerNode] = None
    status = 0

    def on_signal(signum, _frame):
        if node is not None:
            node.stop_requested = True
        else:
            raise KeyboardInterrupt

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            node = TrainerNode()
        except (ValueError, ConfigError, CheckpointError) as exc:
            print(f"trainer_node: invalid configuration: {exc}", file=sys.stderr, flush=True)
            status = 2
        if node is not None:
            try:
                status = node.run()
            except KeyboardInterrupt:
                print("trainer_node: interrupted (model and checkpoint saved)", flush=True)
                status = 0
            except (ConfigError, CheckpointError) as exc:
                print(f"trainer_node: invalid configuration: {exc}", file=sys.stderr, flush=True)
                status = 2
            except RuntimeError as exc:
                print(f"trainer_node: {exc}", file=sys.stderr, flush=True)
                status = 1
    finally:
        if node is not None:
            try:
                node.executor.remove_node(node)
                node.executor.shutdown()
            except Exception:  # noqa: BLE001 -- shutting down anyway
                pass
            node.destroy_node()
        rclpy.try_shutdown()
        for s, h in previous.items():
            signal.signal(s, h)
    return status


if __name__ == "__main__":
    main()
