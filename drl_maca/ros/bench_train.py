"""``drl-maca bench ros-train``: training throughput over ROS topics next to the in-process
trainer (a benchmark, not a test).

    drl-maca bench ros-train [--robots 20] [--sims 1,2] [--t-max 2000] [--iterations 3] [--json]

For each simulator count S of ``--sims``: starts S ``sim_node`` processes (``sim_mode:=train``,
lockstep, ``random_open`` with ``--robots`` robots each, own namespaces) and trains
``--iterations`` PPO iterations through topics (:mod:`drl_maca.ros.trainer_node`'s trainer, in
this process); then the in-process :class:`~drl_maca.rl.trainer.Trainer` on the same scenario
groups (S x ``random_open(--robots)``). Reported per configuration, from the iterations after
the first (which pays for start-up: ONNX export, numba compilation, DDS discovery):

``rollout_robot_steps_per_s``
    valid robot-steps per second of collection (simulation, observation transport, batched
    inference, commands);
``train_robot_steps_per_s``
    robot-steps per second of whole iterations (collection + GAE + PPO update), what the
    progress line prints.

Same config for all (``config/ppo_fast.yaml`` with ``t_max`` = ``--t-max``), ``machine`` and
the load average say on what it ran.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional, Sequence


def _summary(rows) -> dict:
    use = rows[1:] if len(rows) > 1 else rows
    samples = sum(r["samples"] for r in use)
    return {
        "iterations_timed": len(use), "samples": int(samples),
        "rollout_robot_steps_per_s": samples / sum(r["collect_s"] for r in use),
        "train_robot_steps_per_s": samples / sum(r["collect_s"] + r["batch_s"] + r["update_s"]
                                                 for r in use),
    }


def bench_topics(sims: int, robots: int, cfg, iterations: int, work: Path) -> dict:
    import rclpy

    from . import make_executor
    from .fleet import child_env
    from .topic_rollout import SimLink, TopicCollector
    from .trainer_node import _topic_trainer_class

    procs, logs = [], []
    for k in range(sims):
        log = open(work / f"sim{k}.log", "wb")
        logs.append(log)
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "drl_maca.ros.sim_node", "--ros-args", "-r", f"__ns:=/bench{k}",
             "-p", "mode:=lockstep", "-p", "sim_mode:=train", "-p", "scenario:=random_open",
             "-p", f"num_robots:={robots}", "-p", f"seed:={k}", "-p", "marker_rate_hz:=0.0",
             "-p", "publish_tf:=false"], stdout=log, stderr=subprocess.STDOUT, env=child_env()))
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("ros_train_bench", context=ctx)
    ex = make_executor("events", context=ctx)
    ex.add_node(node)
    try:
        links = [SimLink(node, f"/bench{k}") for k in range(sims)]
        end = time.monotonic() + 120
        while time.monotonic() < end and not all(lk.info is not None for lk in links):
            ex.spin_once(timeout_sec=0.05)
        if not all(lk.info is not None for lk in links):
            raise RuntimeError("sim_node did not start; logs in " + str(work))

        def make_collector(policy, normalizer, rng):
            return TopicCollector(node, ex, links, policy, normalizer, rng,
                                  backend=cfg.rollout_backend, threads=cfg.threads)

        tr = _topic_trainer_class()(cfg, 1, work / f"topics{sims}", make_collector,
                                    tensorboard=False, stream=None)
        rows = tr.train(iterations)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        for p in procs:
            p.send_signal(2)
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        for log in logs:
            log.close()
    return {"sims": sims, "robots": sims * robots, **_summary(rows)}


def bench_in_process(sims: int, robots: int, cfg, iterations: int, work: Path) -> dict:
    from drl_maca.rl.trainer import Trainer
    from drl_maca.sim.scenarios import get_generator

    tr = Trainer(cfg, 1, work / f"inproc{sims}",
                 generators=[get_generator("random_open", robots) for _ in range(sims)],
                 tensorboard=False, stream=None)
    rows = tr.train(iterations)
    return {"groups": sims, "robots": sims * robots, **_summary(rows)}


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="drl-maca bench ros-train", description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, default=20, help="robots per sim_node (default 20)")
    ap.add_argument("--sims", default="1,2", help="sim_node counts to measure (default 1,2)")
    ap.add_argument("--t-max", type=int, default=2000, help="samples per iteration (default 2000)")
    ap.add_argument("--iterations", type=int, default=3,
                    help="iterations per configuration; the first is not timed (default 3)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)

    from drl_maca.rl.config import PPOConfig
    from drl_maca.rl.train_cli import resolve_config_path

    cfg = PPOConfig.for_stage(1).with_yaml(str(resolve_config_path("fast")))
    cfg = cfg.replace(t_max=int(args.t_max), checkpoint_every=10 ** 6)
    # like for like: the in-process stage-1 extras (per-robot respawn, density curriculum) off,
    # as over topics (group re-draws, the scenario's own square)
    extras = {k: v for k, v in (("respawn", False), ("curriculum_side", 0.0)) if hasattr(cfg, k)}
    cfg = cfg.replace(**extras)
    counts = [int(s) for s in args.sims.split(",") if s.strip()]
    result = {"config": {"mode": cfg.mode, "t_max": cfg.t_max, "threads": cfg.threads,
                         "robots_per_sim": args.robots, "iterations": args.iterations},
              "topics": [], "in_process": []}
    with tempfile.TemporaryDirectory(prefix="drl_maca_rostrain_") as tmp:
        work = Path(tmp)
        for s in counts:
            result["topics"].append(bench_topics(s, args.robots, cfg, args.iterations, work))
            result["in_process"].append(bench_in_process(s, args.robots, cfg, args.iterations,
                                                         work))
    try:
        from drl_maca.bench import machine_info

        result["machine"] = machine_info()
    except Exception:  # noqa: BLE001
        result["machine"] = None
    result["loadavg_1m"] = os.getloadavg()[0]
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"training throughput, fast mode, t_max {cfg.t_max}, {args.robots} robots per "
          f"simulator (random_open), {cfg.threads} threads, load average "
          f"{result['loadavg_1m']:.1f}:")
    for t, p in zip(result["topics"], result["in_process"]):
        print(f"  {t['sims']} sim_node(s), {t['robots']:3d} robots: over topics "
              f"{t['rollout_robot_steps_per_s']:7,.0f} rollout / {t['train_robot_steps_per_s']:7,.0f} "
              f"training robot-steps/s | in-process {p['rollout_robot_steps_per_s']:7,.0f} / "
              f"{p['train_robot_steps_per_s']:7,.0f}")
    m = result["machine"] or {}
    print(f"machine: {m.get('cpu_model')}, {m.get('cpus_usable')} CPUs usable, "
          f"python {m.get('python')}, torch {m.get('torch')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
