"""``drl-maca demos``: record a controller's demonstrations for ``PPOConfig.demo_path``.

Runs evaluation episodes (:func:`~drl_maca.eval.runner.run_episode`, the same seeds rule as
``drl-maca eval``) and keeps, at every step, each robot's observation and action wherever the
controller says the action is a demonstration (:meth:`Controller.demonstrated
<drl_maca.eval.policies.Controller.demonstrated>`): for the privileged look-ahead planner
(``--policy planner:DIR``, or the conflict planner ``yield:DIR``) the steps its plans drove,
for any other controller every step of every robot it drives. The file is a
:class:`~drl_maca.rl.demos.DemoSet`.

Record on training scenarios (``--scenario train_lane_block:4``...) and seeds of your own, not
on the evaluation's: the evaluation seeds and scenarios judge what the demonstrations taught.
Example (the corridor family, the planner around the shipped model)::

    drl-maca demos --policy planner:models/stage2 --scenario train_lane_block:4 \\
        --scenario train_blocked_corridor:6 --repeats 25 --seed 21000 --out runs/demos/corridor.npz
"""
from __future__ import annotations

import argparse
import sys
import time
from typing import List, Optional, Sequence

import numpy as np


#: the privileged teachers ``drl-maca demos --teacher`` can label the states with
TEACHERS = ("nh-orca", "swirl", "swirl-replan", "swirl-orca")


def obstacle_clearance(scenario, pos) -> np.ndarray:
    """(N,) distance [m] from each of ``pos`` (N, 2) to the nearest static obstacle of
    ``scenario`` (its wall segments, polygon edges and discs' surfaces; float64), ``inf`` where
    it has none."""
    pos = np.asarray(pos, dtype=np.float64).reshape(-1, 2)
    d = np.full(len(pos), np.inf)
    segs = scenario.all_segments().reshape(-1, 4)
    if len(segs) and len(pos):
        a, b, p = segs[:, None, :2], segs[:, None, 2:], pos[None]
        ab = b - a
        t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
        d = np.minimum(d, np.linalg.norm(p - (a + t[..., None] * ab), axis=-1).min(0))
    discs = np.asarray(scenario.circles).reshape(-1, 3)
    if len(discs) and len(pos):
        d = np.minimum(d, (np.linalg.norm(pos[None] - discs[:, None, :2], axis=-1) - discs[:, None, 2]).min(0))
    return d


class _Labelled:
    """A controller that drives as ``inner`` and keeps, at every step, the action ``teacher``
    (a :class:`~drl_maca.eval.policies.Controller` on the same ground truth) would take (NaN
    where the teacher says it does not apply: ``teacher.applies`` False after its reset)."""

    def __init__(self, inner, teacher):
        self.inner, self.teacher, self.label = inner, teacher, None

    def __getattr__(self, name):  # frames, sim_laser, demonstrated, settings: the driver's
        return getattr(self.inner, name)

    def reset(self, sim, seed: int = 0) -> None:
        self.inner.reset(sim, seed)
        self.teacher.reset(sim, seed)

    def act(self, obs, state):
        if getattr(self.teacher, "applies", True):
            self.label = np.asarray(self.teacher.act(obs, state), dtype=np.float64)
        else:  # a teacher with no advice here (the swirl outside an antipodal circle): no label
            self.label = np.full((len(state.pos), 2), np.nan)
        return self.inner.act(obs, state)


def collect_episode(controller, generator, seed: int, all_steps: bool = False, teacher=None) -> tuple:
    """One episode; returns ``(arrays, info)``: the demonstrated steps' ``scans`` / ``goal`` /
    ``vel`` / ``action`` arrays (``all_steps``: every step of every robot the controller drives,
    whatever :meth:`~drl_maca.eval.policies.Controller.demonstrated` says), and ``info`` (``laser``: :func:`~drl_maca.rl.demos.laser_meta` of
    the episode's simulator, ``outcomes``, ``steps``, ``demonstrated`` robot-steps).

    ``teacher`` (a controller, e.g. NH-ORCA's): also ``teacher``, its action in each recorded
    state on the ground truth (it never drives), and ``clearance``, the robot's distance to the
    nearest static obstacle (:func:`obstacle_clearance`, :data:`~drl_maca.rl.demos.FAR` for
    none)."""
    from drl_maca.rl.demos import FAR, laser_meta

    from .runner import episode_config, run_episode

    config = episode_config(controller)
    parts = {"scans": [], "goal": [], "vel": [], "action": []}
    if teacher is not None:
        controller = _Labelled(controller, teacher)
        parts.update(teacher=[], clearance=[])

    def hook(obs, actions, state):
        rows = np.flatnonzero(state.active & state.controlled if all_steps else controller.demonstrated(state))
        if rows.size:
            parts["scans"].append(obs.scans[rows].copy())
            parts["goal"].append(obs.goal[rows].copy())
            parts["vel"].append(obs.vel[rows].copy())
            parts["action"].append(np.asarray(actions, dtype=np.float32)[rows])
            if teacher is not None:
                parts["teacher"].append(controller.label[rows].astype(np.float32))
                clear = obstacle_clearance(state.scenarios[0], state.pos[rows])  # run_episode: one group
                parts["clearance"].append(np.minimum(clear, FAR).astype(np.float32))

    res = run_episode(controller, generator, seed, config=config, record=False, step_hook=hook)
    shapes = {"scans": (0, config.frames, config.num_beams), "goal": (0, 2), "vel": (0, 2), "action": (0, 2),
              "teacher": (0, 2), "clearance": (0,)}
    arrays = {k: (np.concatenate(v) if v else np.zeros(shapes[k], np.float32)) for k, v in parts.items()}
    info = {"laser": laser_meta(config), "outcomes": res.metrics["outcomes"], "steps": res.steps,
            "demonstrated": int(arrays["action"].shape[0]), "scenario": res.scenario_name, "seed": int(seed)}
    return arrays, info


def _task(task):
    from .policies import make_controller
    from .runner import _controller_for

    factory, scenario, seed, all_steps, teacher = task
    return collect_episode(_controller_for(factory), scenario.generator(), seed, all_steps,
                           None if teacher is None else make_controller(teacher))


def collect_demos(controller_factory, scenarios, repeats: int, seed: int = 0, workers: int = 1,
                  progress=None, all_steps: bool = False, teacher: Optional[str] = None):
    """Record ``repeats`` episodes of every :class:`~drl_maca.eval.runner.ScenarioSpec` in
    ``scenarios`` (repeat ``k``: seed ``repeat_seed(seed, k)``) with ``controller_factory``'s
    controller (``all_steps``: see :func:`collect_episode`; ``teacher``: one of
    :data:`TEACHERS`, whose actions label every recorded state); returns ``(DemoSet, episodes)``, ``episodes`` the per-episode ``info`` of
    :func:`collect_episode` (in task order, independent of ``workers``)."""
    from drl_maca.rl.demos import stack

    from .runner import check_count, map_tasks, repeat_seed

    check_count("repeats", repeats)
    check_count("workers", workers)
    if teacher is not None and teacher not in TEACHERS:
        raise ValueError(f"teacher {teacher!r}: choose one of {TEACHERS}")
    tasks = [(controller_factory, sc, repeat_seed(seed, k), bool(all_steps), teacher)
             for sc in scenarios for k in range(int(repeats))]
    results = map_tasks(_task, tasks, int(workers), progress)
    episodes = [info for _, info in results]
    lasers = {tuple(sorted(info["laser"].items())) for info in episodes}
    if len(lasers) != 1:  # one controller: cannot differ, but never mix lasers silently
        raise RuntimeError(f"the episodes ran with different lasers: {lasers}")
    meta = dict(episodes[0]["laser"])
    meta["source"] = {"policy": getattr(controller_factory, "policy", repr(controller_factory)),
                      "scenarios": [{"spec": str(sc.spec), "robots": sc.num_robots, "options": dict(sc.options)}
                                    for sc in scenarios],
                      "repeats": int(repeats), "seed": int(seed), "all_steps": bool(all_steps)}
    if teacher is not None:
        meta["teacher"] = str(teacher)
        meta["source"]["teacher"] = str(teacher)
    return stack([a for a, _ in results], meta), episodes


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="drl-maca demos",
        description="Record a controller's demonstrations (observation, action) for PPOConfig.demo_path: "
                    "the planned steps of planner:DIR / yield:DIR, every step of any other controller.")
    p.add_argument("--policy", required=True, metavar="P",
                   help="planner:DIR or yield:DIR (the privileged corridor / conflict planner around a model: "
                        "its plans' steps), a model directory, nh-orca, orca, straight, swirl, swirl-replan or swirl-orca "
                        "(every step)")
    p.add_argument("--scenario", action="append", default=[], metavar="NAME[:N]",
                   help="a registered scenario generator, N robots (default: its own count); repeatable")
    p.add_argument("--scenario-file", action="append", default=[], metavar="F.yaml",
                   help="a scenario file (the simulator's YAML format); repeatable")
    p.add_argument("--repeats", type=int, default=20, help="episodes per scenario (default 20)")
    p.add_argument("--seed", type=int, default=0,
                   help="base seed; repeat k uses repeat_seed(seed, k) (use seeds of your own, not the evaluation's)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--jitter", type=float, default=None,
                   help="start-pose noise std [m, rad] of the scenarios (default: the scenario's)")
    p.add_argument("--stochastic", action="store_true", help="a learned policy samples its actions")
    p.add_argument("--all-steps", action="store_true",
                   help="record every step of every robot the controller drives (for the planner: its plans' "
                        "steps and the model's own around them, the whole behaviour of its episodes)")
    p.add_argument("--teacher", choices=TEACHERS, default=None,
                   help="also label every recorded state with this privileged controller's action on the ground "
                        "truth (it never drives) and the robot's distance to the nearest static obstacle: the "
                        "pace labels of drl-maca distill --pace-near (nh-orca), the teach labels of --teach-goal "
                        "(swirl, swirl-replan with its arc re-planned at every step, or swirl-orca, NH-ORCA around "
                        "the re-planned swirl: on antipodal circles only, NaN elsewhere) (default: none)")
    p.add_argument("--out", required=True, metavar="FILE.npz", help="the demonstration file to write")
    return p


def run(args) -> dict:
    from .cli import _cases
    from .policies import make_controller
    from .runner import ControllerSpec

    if not str(args.out).endswith(".npz"):
        raise ValueError(f"--out must be a .npz file, got {args.out!r}")
    if not args.scenario and not args.scenario_file:
        raise ValueError("give --scenario NAME[:N] and/or --scenario-file F.yaml")
    policy = str(args.policy).strip()
    make_controller(policy)  # fail early on a bad spec or a missing model (its own message)
    ns = argparse.Namespace(suite=None, scenario=args.scenario, scenario_file=args.scenario_file,
                            jitter=args.jitter)
    cases: List = _cases(ns, None)
    for c in cases:  # fail early on a bad scenario
        c.generator()
    spec = ControllerSpec(policy, deterministic=not args.stochastic)
    t0 = time.perf_counter()

    def progress(done, total):
        print(f"\r  {done}/{total} episodes", end="", file=sys.stderr, flush=True)

    demos, episodes = collect_demos(spec, cases, int(args.repeats), int(args.seed), int(args.workers), progress,
                                    all_steps=args.all_steps, teacher=args.teacher)
    print(file=sys.stderr)
    path = demos.save(args.out)
    return {"path": str(path), "samples": len(demos), "episodes": len(episodes),
            "elapsed_s": time.perf_counter() - t0, **demos.summary()}


def main(argv: Optional[Sequence[str]] = None) -> int:
    from .runner import parse_and_run

    out, status = parse_and_run("drl-maca demos", build_parser(), run, argv)
    if out is None:
        return status
    print(f"wrote {out['path']}: {out['samples']} demonstrated robot-steps from {out['episodes']} episodes "
          f"({out['elapsed_s']:.1f} s; mean v {out['v_mean']:.2f} m/s, standing {out['standing']:.0%})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
