"""``drl-maca bench policy``: batched policy inference latency per backend.

Times :meth:`drl_maca.rl.policy.LearnedPolicy.act` end to end (input checks, normalisation,
network, clipping) for one batch of ``--robots`` observations, for each backend: torch eager,
TorchScript (traced + frozen), ONNX Runtime (LearnedPolicy's default session options) and
ONNX Runtime with spinning worker threads (``onnx_spin``). The backends are run round-robin
in blocks of 50 calls so that load from other processes on a shared machine affects all of
them alike; ``onnx_spin`` is timed alone afterwards, because its spinning workers keep a core
busy between calls and would slow the others.
Weights do not change the speed: without ``--model`` a randomly initialised network with a
non-trivial normaliser is used. The JSON records the 1-minute load average before and after:
timings are only meaningful on an otherwise idle machine.

The safety shield that ``policy_node`` runs after the policy by default
(:func:`drl_maca.rl.shield.shield_actions` on the newest frame, the training robot's disc) is
timed on the same batch (``shield`` in the JSON), and so is the stall recovery it runs before
the shield (:class:`drl_maca.rl.recovery.StallRecovery`, ``recovery`` in the JSON; the goals
stand still, so from the 51st call on every robot is recovering): add both to a backend's time
for ``policy_node``'s command.

The paper reports 3 ms on an i7-7700 CPU for ten robots.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Optional

ALL = ("torch", "torchscript", "onnx", "onnx_spin")
PAPER_CPU_MS_10_ROBOTS = 3.0
#: Timed calls per backend and block, and untimed calls at the start of each block.
BLOCK = 50
BLOCK_WARMUP = 5


def _machine() -> dict:
    try:
        from drl_maca.bench import machine_info

        return machine_info()
    except Exception:  # dispatcher module missing: minimal description
        import os
        import platform

        model = None
        try:
            with open("/proc/cpuinfo", encoding="utf-8") as f:
                for line in f:
                    if line.startswith("model name"):
                        model = line.split(":", 1)[1].strip()
                        break
        except OSError:
            pass
        return {"cpu_model": model or platform.processor(), "cpu_count": os.cpu_count(),
                "python": platform.python_version()}


def _loadavg() -> Optional[float]:
    try:
        import os

        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return None


def _time_round_robin(policies: dict, scans, goal, vel, repeats: int, warmup: int) -> dict:
    """Per-call latencies [ms] of each policy's ``act``, in blocks of BLOCK calls, round-robin
    (load changes from other processes hit every backend alike)."""
    for pol in policies.values():
        for _ in range(warmup):
            pol.act(scans, goal, vel)
    times = {name: [] for name in policies}
    clock = time.perf_counter
    done = 0
    while done < repeats:
        k = min(BLOCK, repeats - done)
        for name, pol in policies.items():
            for _ in range(BLOCK_WARMUP):
                pol.act(scans, goal, vel)
            for _ in range(k):
                t0 = clock()
                pol.act(scans, goal, vel)
                times[name].append((clock() - t0) * 1e3)
        done += k
    return times


def _percentile(sorted_ms: list, q: float) -> float:
    import numpy as np

    return float(np.percentile(np.asarray(sorted_ms), q))


def _time_calls(call, n: int, repeats: int, warmup: int) -> dict:
    """Per-call latency [ms] of ``call()`` on a batch of ``n`` robots."""
    import numpy as np

    for _ in range(warmup):
        call()
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        call()
        t.append((time.perf_counter() - t0) * 1e3)
    t.sort()
    return {"median_ms": float(np.median(t)), "p90_ms": _percentile(t, 90), "p99_ms": _percentile(t, 99),
            "min_ms": t[0], "per_robot_us": float(np.median(t)) * 1e3 / n}


def _beam_angles(beams: int):
    """The paper's laser: 180 deg, right to left."""
    import numpy as np

    return -0.5 * np.pi + (np.pi / (beams - 1)) * np.arange(beams)


def _time_shield(ranges, actions, beams: int, repeats: int, warmup: int) -> dict:
    """Per-call latency [ms] of the safety shield on ``ranges`` (N, beams) and ``actions``."""
    from drl_maca.rl.shield import Footprint, shield_actions

    # the paper's laser (180 deg, 4 m) 0.04 m ahead of the centre, the training robot's disc
    angles = _beam_angles(beams)
    fp = Footprint(radius=0.12)

    def call():
        shield_actions(ranges, actions, angles, laser_offset=0.04, range_max=4.0, footprint=fp,
                       dt=0.1, w_max=1.0)

    return _time_calls(call, len(ranges), repeats, warmup)


def _time_recovery(ranges, actions, goal, beams: int, repeats: int, warmup: int) -> dict:
    """Per-call latency [ms] of the stall recovery (its defaults) on ``ranges`` (N, beams),
    ``actions`` and ``goal`` (standing still: every robot stalls after 50 calls of 0.1 s)."""
    from drl_maca.rl.recovery import StallRecovery

    rec = StallRecovery(len(ranges), _beam_angles(beams))
    clock = [0.0]

    def call():
        rec.step(actions, goal, ranges, clock[0])
        clock[0] += 0.1

    return _time_calls(call, len(ranges), repeats, warmup)


def main(argv: Optional[list] = None) -> int:
    parser = argparse.ArgumentParser(
        prog="drl-maca bench policy",
        description="Latency of batched policy inference (LearnedPolicy.act) per backend.")
    parser.add_argument("--robots", type=int, default=10, help="batch size (default 10)")
    parser.add_argument("--repeats", type=int, default=1000,
                        help="timed calls per backend (default 1000)")
    parser.add_argument("--warmup", type=int, default=50, help="untimed calls first (default 50)")
    parser.add_argument("--backend", default="all", choices=("all", "auto") + ALL,
                        help="backend(s) to time (default all; auto = what LearnedPolicy picks)")
    parser.add_argument("--threads", type=int, default=None,
                        help="intra-op threads (default: each backend's default)")
    parser.add_argument("--model", default=None,
                        help="model directory (default: random initial weights)")
    parser.add_argument("--stochastic", action="store_true", help="time sampled actions")
    parser.add_argument("--json", action="store_true", help="print one JSON object only")
    args = parser.parse_args(argv)
    if args.robots < 1 or args.repeats < 1 or args.warmup < 0:
        parser.error("--robots and --repeats must be >= 1, --warmup >= 0")
    if args.threads is not None and args.threads < 1:
        parser.error("--threads must be >= 1")

    import numpy as np
    import torch

    from drl_maca.rl.policy import LearnedPolicy

    if args.model is None:
        from drl_maca.rl.network import PolicyNet
        from drl_maca.rl.normalizer import ObsNormalizer

        rng = np.random.default_rng(0)
        policy = PolicyNet(seed=0)
        norm = ObsNormalizer(policy.num_beams, policy.frames)
        norm.update(rng.uniform(0.0, 4.0, (64, policy.frames, policy.num_beams)),
                    rng.normal(size=(64, 2)), rng.normal(size=(64, 2)))

        def make(backend):
            return LearnedPolicy.from_modules(policy, norm, deterministic=not args.stochastic,
                                              backend=backend.replace("_spin", ""),
                                              threads=args.threads, spin="_spin" in backend)
    else:
        def make(backend):
            return LearnedPolicy(args.model, deterministic=not args.stochastic,
                                 backend=backend.replace("_spin", ""), threads=args.threads,
                                 spin="_spin" in backend)

    load_before = _loadavg()
    names = ALL if args.backend == "all" else (args.backend,)
    rng = np.random.default_rng(1)
    n = args.robots
    results = {}
    ref = None
    # Spinning ONNX Runtime workers keep a core busy between calls, which would slow every
    # other backend timed in the same process: the spinning variant runs alone, last.
    groups = [[x for x in names if not x.endswith("_spin")],
              [x for x in names if x.endswith("_spin")]]
    for group in groups:
        policies, init_s = {}, {}
        for name in group:
            t0 = time.perf_counter()
            try:
                policies[name] = make(name)
            except RuntimeError as e:
                print(f"drl-maca bench policy: backend {name} unavailable: {e}", file=sys.stderr)
                continue
            init_s[name] = time.perf_counter() - t0
        if not policies:
            continue
        any_pol = next(iter(policies.values()))
        if ref is None:
            f, b = any_pol.frames, any_pol.num_beams
            scans = rng.uniform(0.0, 4.0, (n, f, b)).astype(np.float32)
            goal = np.stack([rng.uniform(0, 10, n), rng.uniform(-np.pi, np.pi, n)], 1)
            vel = np.stack([rng.uniform(0, 1, n), rng.uniform(-1, 1, n)], 1)
            goal, vel = goal.astype(np.float32), vel.astype(np.float32)
            ref = any_pol  # reference for the action check: torch when it is timed
            if "torch" in policies:
                ref = policies["torch"]
            ref_act = ref.act(scans, goal, vel) if not args.stochastic else None
        times = _time_round_robin(policies, scans, goal, vel, args.repeats, args.warmup)
        for name, pol in policies.items():
            t = sorted(times[name])
            r = {"backend": pol.backend + ("_spin" if pol.spin else ""),
                 "median_ms": float(np.median(t)),
                 "p90_ms": _percentile(t, 90), "p99_ms": _percentile(t, 99), "min_ms": t[0],
                 "mean_ms": float(np.mean(t)), "init_s": init_s[name],
                 "per_robot_us": float(np.median(t)) * 1e3 / n}
            if ref_act is not None:
                r[f"max_abs_diff_vs_{ref.backend}"] = float(
                    np.max(np.abs(pol.act(scans, goal, vel) - ref_act)))
            results[name] = r
        del policies, any_pol  # stop this group's worker threads before the next group
    if not results:
        return 1
    acts = np.stack([rng.uniform(0, 1, n), rng.uniform(-1, 1, n)], 1)
    shield = _time_shield(scans[:, -1], acts, ref.num_beams, args.repeats, args.warmup)
    recovery = _time_recovery(scans[:, -1], acts, goal, ref.num_beams, args.repeats, args.warmup)
    if "torch" in results:
        base = results["torch"]["median_ms"]
        for r in results.values():
            r["speedup_vs_torch_eager"] = base / r["median_ms"]

    if args.backend == "all":
        auto_backend = make("auto").backend
        chosen = auto_backend if auto_backend in results else next(iter(results))
    else:
        chosen = next(iter(results))
    try:
        import onnxruntime

        ort_version = onnxruntime.__version__
    except Exception:
        ort_version = None
    report = {
        "benchmark": "policy",
        "robots": n,
        "backend": results[chosen]["backend"],
        "median_ms": results[chosen]["median_ms"],
        "p90_ms": results[chosen]["p90_ms"],
        "results": results,
        "shield": shield,
        "recovery": recovery,
        "repeats": args.repeats,
        "warmup": args.warmup,
        "threads": args.threads,
        "torch_threads": torch.get_num_threads(),
        "deterministic": not args.stochastic,
        "model": args.model or "random-init",
        "onnxruntime": ort_version,
        "paper_cpu_ms_10_robots": PAPER_CPU_MS_10_ROBOTS,
        "load_avg_1min": {"before": load_before, "after": _loadavg()},
        "machine": _machine(),
    }
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"policy inference, {n} robots, {args.repeats} repeats, threads={args.threads}")
    print(f"{'backend':<12} {'median ms':>10} {'p90 ms':>8} {'p99 ms':>8} {'min ms':>8} "
          f"{'vs eager':>9}")
    for name, r in results.items():
        sp = r.get("speedup_vs_torch_eager")
        print(f"{name:<12} {r['median_ms']:>10.3f} {r['p90_ms']:>8.3f} {r['p99_ms']:>8.3f} "
              f"{r['min_ms']:>8.3f} {(f'{sp:.2f}x' if sp else '-'):>9}")
    print(f"{'shield':<12} {shield['median_ms']:>10.3f} {shield['p90_ms']:>8.3f} {shield['p99_ms']:>8.3f} "
          f"{shield['min_ms']:>8.3f} {'(after)':>9}")
    print(f"{'recovery':<12} {recovery['median_ms']:>10.3f} {recovery['p90_ms']:>8.3f} {recovery['p99_ms']:>8.3f} "
          f"{recovery['min_ms']:>8.3f} {'(before)':>9}")
    lb, la = report["load_avg_1min"]["before"], report["load_avg_1min"]["after"]
    if lb is not None:
        print(f"1-min load average {lb:.2f} -> {la:.2f} on {report['machine'].get('cpu_count')} "
              "CPUs (timings are only comparable on an otherwise idle machine)")
    print(f"auto backend: {report['backend']} ({report['median_ms']:.3f} ms median); "
          f"paper: {PAPER_CPU_MS_10_ROBOTS} ms on an i7-7700 CPU for 10 robots")
    return 0


if __name__ == "__main__":
    sys.exit(main())
