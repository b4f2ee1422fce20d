"""``drl-maca bench train``: PPO rollout and update throughput (JSON with ``--json``).

Measures, on the stage-2 simulator (58 robots in the 7 training scenarios):

``rollout_robot_steps_per_s``
    :meth:`drl_maca.rl.rollout.RolloutCollector.collect` -- simulator steps, batched policy
    inference over every active robot, Gaussian sampling and storage -- in valid robot-steps
    per second (median of ``--repeats`` collections after a warm-up one).
``sample_updates_per_s``
    per update mode (``paper``: full-batch KL-penalty epochs; ``fast``: minibatch PPO-clip
    epochs) and precision (fp32, bf16 autocast): samples x (policy epochs + value epochs) per
    second of :meth:`drl_maca.rl.ppo.PPOLearner.update`, i.e. forward + backward + Adam of one
    sample through one network. The update's extra no-grad passes (pi_old, final KL) are in the
    time, not in the count.
``bf16_check``
    whether bf16 autocast stays correct: cosine similarity and relative error of the bf16
    policy-gradient against fp32 on the same batch, and the largest difference of the action
    means.

Every number also comes with its parts (simulator-only steps, inference-only latency) so a
regression can be located. ``machine`` describes the machine (compare only like with like).
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from typing import Optional, Sequence


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def bench_rollout(steps: int, repeats: int, seed: int = 0, threads: int = 2, frames: int = 3) -> dict:
    import numpy as np
    import torch

    from drl_maca.rl.network import PolicyNet
    from drl_maca.rl.normalizer import ObsNormalizer
    from drl_maca.rl.rollout import RolloutCollector
    from drl_maca.sim import MultiRobotSim, SimConfig
    from drl_maca.sim.scenarios import stage2_generators

    sim = MultiRobotSim(stage2_generators(), seed=seed, mode="train",
                        config=SimConfig(frames=int(frames)))
    policy = PolicyNet(sim.config.num_beams, sim.config.frames, sim.config.v_max,
                       sim.config.w_max, seed=seed)
    norm = ObsNormalizer(sim.config.num_beams, sim.config.frames)
    col = RolloutCollector(sim, policy, norm, np.random.default_rng(seed), threads=threads)
    n = sim.num_robots
    t_max = steps * n
    warm = col.collect(2 * n)  # numba compilation, first scenario draws
    norm.update(warm.scans, warm.goal, warm.vel)
    rates, labelled = [], []
    for _ in range(repeats):
        ro = col.collect(t_max)
        rates.append(ro.num_samples / ro.collect_s)
    col.shield_labels = True  # PPOConfig.shield_imitation: the shield labels every sample
    for _ in range(repeats):
        ro = col.collect(t_max)
        labelled.append(ro.num_samples / ro.collect_s)
    col.shield_labels = False
    # parts: simulator alone (random actions) and one batched inference of all robots
    rng = np.random.default_rng(seed)
    acts = rng.uniform([0.0, -1.0], [1.0, 1.0], (steps, n, 2))

    def sim_only():
        for k in range(steps):
            sim.step(acts[k])

    sim_s = _median_time(sim_only, max(1, repeats // 2))
    obs = col.obs
    col._prepare_actor()  # the backend the rollout uses (ONNX Runtime or torch)

    def infer():
        col._policy_mean(obs.scans, obs.goal, obs.vel)

    for _ in range(5):
        infer()
    inf_s = _median_time(infer, 50)
    s, g, v = (torch.from_numpy(a) for a in norm.normalize(obs.scans, obs.goal, obs.vel))

    def infer_torch():
        with torch.inference_mode():
            policy(s, g, v)

    for _ in range(5):
        infer_torch()
    torch_s = _median_time(infer_torch, 50)
    return {
        "rollout_robot_steps_per_s": statistics.median(rates),
        "rollout_robot_steps_per_s_shield_labels": statistics.median(labelled),
        "rollout_robots": n,
        "rollout_backend": col.backend_used,
        "rollout_steps_per_collect": steps,
        "sim_only_robot_steps_per_s": steps * n / sim_s,
        "policy_inference_ms_all_robots": inf_s * 1e3,
        "policy_inference_ms_all_robots_torch_eager": torch_s * 1e3,
    }


def _batch(m: int, seed: int = 0, frames: int = 3):
    """A PPO batch of m real stage-2 observations (``frames`` stacked scans) with synthetic
    advantages / targets."""
    import numpy as np
    import torch

    from drl_maca.rl.network import PolicyNet, ValueNet
    from drl_maca.rl.normalizer import ObsNormalizer
    from drl_maca.rl.ppo import Batch
    from drl_maca.rl.rollout import RolloutCollector
    from drl_maca.sim import MultiRobotSim, SimConfig
    from drl_maca.sim.scenarios import stage2_generators

    sim = MultiRobotSim(stage2_generators(), seed=seed, mode="train",
                        config=SimConfig(frames=int(frames)))
    c = sim.config
    policy = PolicyNet(c.num_beams, c.frames, c.v_max, c.w_max, seed=seed)
    value = ValueNet(c.num_beams, c.frames, seed=seed + 1)
    norm = ObsNormalizer(c.num_beams, c.frames)
    col = RolloutCollector(sim, policy, norm, np.random.default_rng(seed))
    ro = col.collect(m)
    norm.update(ro.scans, ro.goal, ro.vel)
    s, g, v = norm.normalize(ro.scans[:m], ro.goal[:m], ro.vel[:m])
    rng = np.random.default_rng(seed)
    batch = Batch(torch.from_numpy(s), torch.from_numpy(g), torch.from_numpy(v),
                  torch.from_numpy(ro.actions[:m]),
                  torch.from_numpy(rng.standard_normal(m).astype(np.float32)),
                  torch.from_numpy(rng.standard_normal(m).astype(np.float32) * 5),
                  torch.zeros(m))
    return batch, policy, value


def bench_update(samples: int, epochs: int, repeats: int, minibatch: int, frames: int = 3) -> dict:
    import copy

    import numpy as np

    from drl_maca.rl.config import PPOConfig
    from drl_maca.rl.ppo import PPOLearner

    batch, policy0, value0 = _batch(samples, frames=frames)
    out = {}
    for mode in ("paper", "fast"):
        for bf16 in (False, True):
            # kl_target / fast_kl_stop huge: measure all epochs, no early stop
            cfg = PPOConfig(mode=mode, bf16=bf16, epochs_policy=epochs, epochs_value=epochs,
                            minibatch_size=minibatch, kl_target=1e6, fast_kl_stop=1e6)
            rates = []
            for r in range(repeats + 1):
                pol, val = copy.deepcopy(policy0), copy.deepcopy(value0)
                learner = PPOLearner(pol, val, cfg)
                t = time.perf_counter()
                st = learner.update(batch, np.random.default_rng(r))
                dt = time.perf_counter() - t
                if r:  # first run: warm-up (allocator, oneDNN kernel selection)
                    rates.append(samples * (st["policy_epochs"] + st["value_epochs"]) / dt)
            out[f"{mode}_{'bf16' if bf16 else 'fp32'}"] = statistics.median(rates)
    return out


def bf16_check(samples: int = 512) -> dict:
    import torch

    from drl_maca.rl.ppo import gaussian_log_prob

    batch, policy, _ = _batch(samples, seed=1)

    def grad(bf16: bool):
        policy.zero_grad(set_to_none=True)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            mean = policy(batch.scans, batch.goal, batch.vel)
        mean = mean.float()
        loss = -(gaussian_log_prob(batch.actions, mean, policy.log_std) * batch.advantages).mean()
        loss.backward()
        return torch.cat([p.grad.flatten() for p in policy.parameters()]), mean.detach()

    g32, m32 = grad(False)
    g16, m16 = grad(True)
    return {
        "grad_cosine": float(torch.nn.functional.cosine_similarity(g32, g16, dim=0)),
        "grad_rel_error": float((g32 - g16).norm() / g32.norm()),
        "mean_max_abs_diff": float((m32 - m16).abs().max()),
    }


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="drl-maca bench train", description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    ap.add_argument("--steps", type=int, default=200, help="simulator steps per collection")
    ap.add_argument("--samples", type=int, default=4096, help="samples of the update batch")
    ap.add_argument("--epochs", type=int, default=2, help="policy and value epochs timed")
    ap.add_argument("--minibatch", type=int, default=256, help="fast-mode minibatch size")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats (median)")
    ap.add_argument("--frames", type=int, default=3,
                    help="scan frames of the observations and networks (default 3, the paper; "
                         "PPOConfig.frames)")
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke test)")
    args = ap.parse_args(list(argv) if argv is not None else None)
    import torch

    torch.set_num_threads(args.threads)
    if args.quick:
        args.steps, args.samples, args.epochs, args.repeats = 20, 512, 1, 1
    t0 = time.perf_counter()
    result = {"benchmark": "train", "threads": args.threads, "frames": args.frames}
    if args.frames < 1:
        ap.error(f"--frames must be >= 1, got {args.frames}")
    result.update(bench_rollout(args.steps, args.repeats, threads=args.threads, frames=args.frames))
    upd = bench_update(args.samples, args.epochs, args.repeats, args.minibatch, args.frames)
    result["sample_updates_per_s"] = upd
    result["update_batch_samples"] = args.samples
    result["fast_minibatch_size"] = args.minibatch
    result["bf16_speedup"] = {m: upd[f"{m}_bf16"] / upd[f"{m}_fp32"] for m in ("paper", "fast")}
    result["bf16_check"] = bf16_check()
    try:
        from drl_maca.bench import machine_info

        result["machine"] = machine_info()
    except Exception:  # pragma: no cover - bench package always there in this repo
        result["machine"] = None
    result["bench_wall_s"] = time.perf_counter() - t0
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"rollout (58 robots, stage 2): {result['rollout_robot_steps_per_s']:,.0f} "
              f"robot-steps/s (simulator alone {result['sim_only_robot_steps_per_s']:,.0f}; "
              f"inference {result['policy_inference_ms_all_robots']:.2f} ms per call with "
              f"{result['rollout_backend']}, torch eager "
              f"{result['policy_inference_ms_all_robots_torch_eager']:.2f} ms)")
        print(f"rollout with the shield's imitation labels (PPOConfig.shield_imitation): "
              f"{result['rollout_robot_steps_per_s_shield_labels']:,.0f} robot-steps/s")
        for k, v in upd.items():
            print(f"update {k}: {v:,.0f} sample-updates/s")
        print(f"bf16 check: {result['bf16_check']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
