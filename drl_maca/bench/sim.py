"""``drl-maca bench sim``: simulator step throughput, fast kernels vs the plain-numpy reference.

Times the full :meth:`MultiRobotSim.step` (commands, kinematics, contacts, rewards, dones,
raycast, observation stack, auto-resets) in training mode, driven by a noisy go-to-goal controller
so that robots keep moving (its cost is not counted). The reference figure times the same kind
of step built from :mod:`drl_maca.sim.reference` (unicycle, world-frame raycast without culling,
contact tests) on the same scene.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np


def _scenarios(name: str, robots: int):
    from drl_maca.sim import scenarios as S

    if name == "auto":
        name = "stage2" if robots == 58 else "random_open"
    if name == "stage2":
        gens = S.stage2_generators()
        return name, gens
    return name, [S.get_generator(name, num_robots=robots)]


def _controller(obs, rng):
    dist, ang = obs.goal[:, 0], obs.goal[:, 1]
    v = np.clip(dist, 0.0, 1.0) * (np.abs(ang) < 1.2)
    w = np.clip(1.5 * ang, -1.0, 1.0)
    return np.stack([v, w], axis=1) + rng.normal(0.0, 0.2, (len(dist), 2))


def reference_step_seconds(sim, steps: int, rng) -> float:
    """Seconds per step of a plain-numpy step (reference kernels) on the sim's current scene."""
    from drl_maca.sim import reference

    from drl_maca.sim.world import Observation  # noqa: F401  (same observation layout)

    st, cfg = sim.state, sim.config
    pos, theta = st.pos.copy(), st.theta.copy()
    total = 0.0
    for _ in range(steps):
        t0 = time.perf_counter()
        a = np.clip(rng.uniform(0, 1, (sim.num_robots, 2)), 0, 1)
        x, y, theta = reference.unicycle_step(pos[:, 0], pos[:, 1], theta, a[:, 0], a[:, 1], cfg.dt)
        pos = np.stack([x, y], axis=1)
        robots = []
        for i in range(sim.num_robots):
            g = int(sim.group[i])
            if st.shape[i] == 0:
                robots.append((g, "disc", (pos[i, 0], pos[i, 1], st.radius[i])))
            else:
                robots.append((g, "poly", reference.footprint_world(1, st.radius[i], st.poly_local[i],
                                                                    st.nverts[i], pos[i], theta[i])))
        segs = [(int(np.searchsorted(st.seg_start, k, side="right") - 1), st.segments[k]) for k in range(len(st.segments))]
        circs = [(int(np.searchsorted(st.circ_start, k, side="right") - 1), st.circles[k]) for k in range(len(st.circles))]
        reference.contacts_reference(robots, segs, circs)
        d = st.goal - pos
        np.hypot(d[:, 0], d[:, 1])
        origin = pos + cfg.laser_offset * np.stack([np.cos(theta), np.sin(theta)], axis=1)
        reference.raycast_reference(origin, theta, robots, segs, circs, sim.beam_angles, cfg.range_max)
        total += time.perf_counter() - t0
    return total / steps


def run(robots: int = 58, steps: int = 2000, scenario: str = "auto", seed: int = 0,
        threads: int | None = None, reference_steps: int = 3, scan_noise: float = 0.0,
        scan_dropout: float = 0.0) -> dict:
    import numba

    from drl_maca.bench import machine_info
    from drl_maca.sim import MultiRobotSim, SimConfig

    if threads:
        numba.set_num_threads(threads)
    name, gens = _scenarios(scenario, robots)
    cfg = SimConfig(scan_noise=scan_noise, scan_dropout=scan_dropout)
    sim = MultiRobotSim(gens, seed=seed, mode="train", config=cfg)
    rng = np.random.default_rng(seed)
    obs = sim.reset()
    for _ in range(20):  # JIT warm-up
        obs, *_ = sim.step(_controller(obs, rng))
    elapsed, valid, resets = 0.0, 0, 0
    for _ in range(steps):
        a = _controller(obs, rng)
        t0 = time.perf_counter()
        obs, r, term, trunc, info = sim.step(a)
        elapsed += time.perf_counter() - t0
        valid += int(info["valid"].sum())
        resets += len(info["reset_groups"])
    ref_s = reference_step_seconds(sim, reference_steps, rng)
    n = sim.num_robots
    fast = n * steps / elapsed
    refv = n / ref_s
    return {
        "benchmark": "sim",
        "scenario": name,
        "robots": n,
        "steps": steps,
        "scan_noise": cfg.scan_noise,
        "scan_dropout": cfg.scan_dropout,
        "robot_steps_per_s": round(fast, 1),
        "valid_robot_steps_per_s": round(valid / elapsed, 1),
        "step_ms": round(1e3 * elapsed / steps, 4),
        "group_resets": resets,
        "reference_robot_steps_per_s": round(refv, 1),
        "speedup_vs_reference": round(fast / refv, 1),
        "numba_threads": numba.get_num_threads(),
        "numba_threading_layer": _layer(),
        "machine": machine_info(),
    }


def _layer() -> str:
    import numba

    try:
        return numba.threading_layer()
    except Exception:  # not initialised or unavailable
        return "unknown"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="drl-maca bench sim", description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=58, help="robots (58 = the paper's stage-2 world)")
    p.add_argument("--steps", type=int, default=2000, help="timed steps")
    p.add_argument("--scenario", default="auto", help="'auto' (stage2 for 58 robots, else random_open), 'stage2' or a scenario name")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="numba threads (default: all cores)")
    p.add_argument("--reference-steps", type=int, default=3, help="steps timed for the reference")
    p.add_argument("--scan-noise", type=float, default=0.0, metavar="M",
                   help="SimConfig.scan_noise: range noise std of every return [m] (default 0)")
    p.add_argument("--scan-dropout", type=float, default=0.0, metavar="P",
                   help="SimConfig.scan_dropout: probability of a missing return (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    a = p.parse_args(argv)
    if a.robots < 1 or a.steps < 1:
        p.error("--robots and --steps must be >= 1")
    try:
        res = run(a.robots, a.steps, a.scenario, a.seed, a.threads, a.reference_steps,
                  a.scan_noise, a.scan_dropout)
    except ValueError as exc:  # SimConfig says which value is wrong
        p.error(str(exc))
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:>28}: {v}")
    return 0
