"""``drl-maca demo``: robots on a circle swap sides in the simulator, driven by the best policy.

Policy choice (``--policy auto``, the README's main job): when the shipped model
(``drl_maca.paths.default_model_dir()``, ``models/stage2``) exists, the real ROS 2 fleet runs:
``drl-maca fleet`` with sim_node and one policy_node process per robot over Fast DDS. Without a
shipped model it runs the in-process simulator with the NH-ORCA baseline (ground-truth
positions of all robots, as in the paper) and says so. ``--policy learned`` runs a model in the
in-process simulator; ``--policy goal`` is a proportional go-to-goal controller
(v = min(1, distance), w = clip(2 * angle, -1, 1)) that ignores the laser.

Prints per-outcome counts and the success rate and writes a trajectory plot (PNG).
Optional parts that are missing are reported in one line each instead of failing the demo.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Callable, Optional, Tuple

OUTCOMES = {1: "arrived", 2: "robot collision", 3: "obstacle collision", 4: "timeout"}


def _say(msg: str) -> None:
    print(f"[demo] {msg}", flush=True)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="drl-maca demo",
        description="Circle-crossing demo in the simulator with the best available policy.",
    )
    p.add_argument("--robots", type=int, default=10, help="number of robots on the circle (default 10)")
    p.add_argument("--seed", type=int, default=0, help="seed of the scenario and simulator (default 0)")
    p.add_argument(
        "--policy",
        choices=("auto", "fleet", "learned", "nh-orca", "goal"),
        default="auto",
        help="auto: ROS fleet with the shipped model if there is one, else NH-ORCA in-process; "
        "fleet: ROS fleet (needs a model); learned: model in-process; nh-orca; "
        "goal: proportional go-to-goal controller",
    )
    p.add_argument("--model", type=Path, default=None, help="model directory (default: models/stage2)")
    p.add_argument(
        "--out",
        type=Path,
        default=Path("out") / "demo_trajectories.png",
        help="trajectory plot to write (default out/demo_trajectories.png)",
    )
    p.add_argument("--no-plot", action="store_true", help="do not write the trajectory plot")
    return p


def goal_controller(obs):
    """Proportional go-to-goal: v = min(1, d), w = clip(2 * angle, -1, 1); ignores the laser."""
    import numpy as np

    goal = np.asarray(obs.goal, dtype=np.float64)
    v = np.minimum(1.0, goal[:, 0])
    w = np.clip(2.0 * goal[:, 1], -1.0, 1.0)
    return np.stack([v, w], axis=1).astype(np.float32)


def load_learned_policy(model_dir: Path, cfg) -> Tuple[Callable, object]:
    """``(obs -> actions (N, 2), cfg)`` from ``drl_maca.rl.policy.LearnedPolicy``
    (deterministic); the returned ``cfg`` is the given ``SimConfig`` with the model's own
    number of stacked scans (3 in the paper; ``PPOConfig.frames``).

    Raises FileNotFoundError / ImportError / others with the reason when it cannot be used.
    """
    if not (model_dir / "model.json").is_file():
        raise FileNotFoundError(f"no trained model in {model_dir} (model.json missing)")
    from dataclasses import replace

    from drl_maca.rl.policy import LearnedPolicy

    policy = LearnedPolicy(model_dir, deterministic=True)
    if policy.num_beams != cfg.num_beams:
        raise ValueError(f"the model expects scans of {policy.num_beams} beams, the simulator "
                         f"produces {cfg.num_beams}")

    def run(obs):
        return policy.act(obs.scans, obs.goal, obs.vel)

    return run, replace(cfg, frames=int(policy.frames))


def _robot_poses(sim):
    """(N, 3) ground-truth poses x, y, theta, or None if the simulator does not expose them."""
    import numpy as np

    state = getattr(sim, "robot_state", None)
    if not callable(state):
        return None
    st = state()
    return np.concatenate([np.asarray(st["pos"])[:, :2], np.asarray(st["theta"])[:, None]], axis=1)


def _plot_fallback(scenario, traj, outcome, path: Path) -> None:
    """Minimal matplotlib plot used when drl_maca.sim.render is not available."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 7))
    colors = {0: "0.5", 1: "tab:green", 2: "tab:red", 3: "tab:orange", 4: "tab:blue"}
    for s in scenario.all_segments():
        ax.plot([s[0], s[2]], [s[1], s[3]], "k-", lw=2)
    for c in scenario.circles:
        ax.add_patch(plt.Circle(c[:2], c[2], color="k"))
    for i, robot in enumerate(scenario.robots):
        ax.plot(traj[:, i, 0], traj[:, i, 1], "-", color=colors.get(int(outcome[i]), "k"), lw=1)
        ax.plot(*robot.start[:2], "o", color="k", ms=3)
        ax.plot(*robot.goal, "x", color="k", ms=5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{scenario.name}: green arrived, red/orange collided, blue timeout")
    ax.grid(True, alpha=0.3)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def write_plot(scenario, traj, outcome, path: Path, title: str) -> None:
    """Trajectory PNG via ``drl_maca.sim.render.draw_trajectories`` (plain plot if missing)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        from drl_maca.sim.render import draw_trajectories
    except ImportError as exc:
        _say(f"drl_maca.sim.render.draw_trajectories not available ({exc}); using a plain plot")
        _plot_fallback(scenario, traj, outcome, path)
    else:
        ax = draw_trajectories(scenario, traj, outcome=outcome, title=title)
        ax.figure.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(ax.figure)
    _say(f"trajectories written to {path}")


def main(argv: Optional[list] = None) -> int:
    args = build_parser().parse_args(argv)
    if args.robots < 1:
        print("drl-maca demo: --robots must be >= 1", file=sys.stderr)
        return 2
    try:
        import numpy as np

        from drl_maca.sim import MultiRobotSim, SimConfig
        from drl_maca.sim.scenarios import get_generator
    except ImportError as exc:
        print(f"drl-maca demo: the simulator is not available yet: {exc}", file=sys.stderr)
        return 1

    from drl_maca import paths

    model_dir = args.model if args.model is not None else paths.default_model_dir()
    if args.policy == "fleet" or (args.policy == "auto" and (model_dir / "model.json").is_file()):
        from drl_maca.ros import fleet

        _say(f"ROS 2 fleet: sim_node + {args.robots} policy_node processes, model {model_dir}")
        return fleet.main(["--scenario", "circle", "--robots", str(args.robots), "--seed", str(args.seed),
                           "--model", str(model_dir)])
    if args.policy == "auto":
        _say(f"no shipped model in {model_dir} yet: running the NH-ORCA baseline in the in-process simulator")
        args.policy = "nh-orca"

    cfg = SimConfig()
    scenario = get_generator("circle", num_robots=args.robots)(np.random.default_rng(args.seed))
    n = scenario.num_robots
    _say(f"scenario {scenario.name!r}: {n} robots, time limit {scenario.time_limit:g} s")

    policy = None
    policy_name = short_name = "go-to-goal controller"
    nh = None
    if args.policy == "nh-orca":
        from drl_maca.eval.policies import GroundTruth, make_controller

        nh = make_controller("nh-orca")
        policy_name = short_name = "NH-ORCA baseline"
    if args.policy == "learned":
        try:
            policy, cfg = load_learned_policy(model_dir, cfg)
            policy_name = f"learned policy {model_dir} (deterministic)"
            short_name = f"learned policy {model_dir.name}"
        except Exception as exc:  # any reason the model cannot be used: say it, then fall back
            if args.policy == "learned":
                print(f"drl-maca demo: cannot use the learned policy: {exc}", file=sys.stderr)
                return 1
            _say(f"no learned policy ({type(exc).__name__}: {exc})")
    if policy is None and nh is None:
        policy = goal_controller
        _say(
            "using the proportional go-to-goal controller (v = min(1, d), w = clip(2*angle, -1, 1)); "
            "it ignores the laser, so collisions are expected"
        )
    _say(f"policy: {policy_name}")

    _say("building the simulator (the first run compiles its numba kernels, please wait)")
    t0 = time.perf_counter()
    sim = MultiRobotSim([scenario], seed=args.seed, mode="eval", config=cfg)
    obs = sim.reset()
    if nh is not None:
        nh.reset(sim, seed=args.seed)
        policy = lambda o: nh.act(o, GroundTruth.from_sim(sim))  # noqa: E731
    outcome = np.zeros(n, dtype=np.int8)
    poses = _robot_poses(sim)
    traj = [poses] if poses is not None else None
    max_steps = int(math.ceil(scenario.time_limit / cfg.dt)) + 10
    steps = 0
    while sim.active.any() and steps < max_steps:
        actions = policy(obs)
        obs, _reward, _term, _trunc, info = sim.step(actions)
        steps += 1
        ended = (outcome == 0) & (np.asarray(info["outcome"]) != 0)
        outcome[ended] = np.asarray(info["outcome"])[ended]
        if traj is not None:
            traj.append(_robot_poses(sim))
    wall = time.perf_counter() - t0

    controlled = np.asarray(sim.controlled, dtype=bool)
    total = int(controlled.sum())
    print(f"\nDemo: {n} robots, {steps} steps ({steps * cfg.dt:.1f} s simulated, {wall:.1f} s wall), "
          f"policy: {policy_name}")
    for code, name in OUTCOMES.items():
        print(f"  {name:<20s} {int(np.sum(outcome[controlled] == code)):4d}")
    still = int(np.sum(outcome[controlled] == 0))
    if still:
        print(f"  {'not ended':<20s} {still:4d}")
    arrived = int(np.sum(outcome[controlled] == 1))
    rate = arrived / total if total else float("nan")
    print(f"  success rate         {rate:.1%} ({arrived}/{total})")

    if not args.no_plot:
        if traj is None:
            _say("the simulator exposes no robot poses (sim.robot_state()); no trajectory plot")
        else:
            try:
                title = f"{scenario.name}, {n} robots, {short_name}: {arrived}/{total} arrived"
                write_plot(scenario, np.stack(traj), outcome, args.out, title)
            except Exception as exc:  # plotting is optional
                _say(f"could not write the trajectory plot: {type(exc).__name__}: {exc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
