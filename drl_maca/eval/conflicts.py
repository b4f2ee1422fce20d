"""``drl-maca conflicts``: mine a conflict bank for ``PPOConfig.conflict_bank``.

Runs evaluation episodes of a controller (normally a model, deterministic as it is evaluated;
:func:`~drl_maca.eval.runner.run_episode`, the seeds rule of ``drl-maca eval``) and, for every
collision of a robot it drives, cuts the episode ``lead`` steps before it
(:func:`~drl_maca.sim.conflicts.snapshot_scenario`): the robots still driving then start there,
the others stand as obstacles. Collisions within ``merge`` steps of each other give one cut.
The bank (:mod:`drl_maca.sim.conflicts`, JSON) is what the stage-2 group ``train_conflicts:N``
draws its episodes from. Not in the paper (session 37).

Mine training scenarios with seeds of your own, never the evaluation's: the evaluation's
layouts and seeds judge what the training taught. Example::

    drl-maca conflicts --policy models/stage2 --scenario train_random_dense:15 \\
        --scenario train_group_swap:12 --repeats 100 --seed 30000 --out runs/conflicts/c1.json
"""
from __future__ import annotations

import argparse
import sys
import time
from typing import List, Optional, Sequence, Tuple

import numpy as np

from .metrics import OUTCOME_OBSTACLE_COLLISION, OUTCOME_ROBOT_COLLISION

_COLLISIONS = (OUTCOME_ROBOT_COLLISION, OUTCOME_OBSTACLE_COLLISION)


def _tally(out: dict, outcomes: str) -> int:
    """Add one episode's outcome digits (``EpisodeResult.metrics["outcomes"]``) to ``out``'s
    ``collided`` / ``robots`` / ``timeouts`` / ``arrived`` counts; returns its collided robots."""
    hit = sum(c in "23" for c in outcomes)
    out["collided"] += hit
    out["robots"] += sum(c != "." for c in outcomes)
    out["timeouts"] += outcomes.count("4")
    out["arrived"] += outcomes.count("1")
    return hit


def conflict_steps(end_step: np.ndarray, outcome: np.ndarray, controlled: np.ndarray, merge: int) -> List[int]:
    """The steps of the episode's collision events: the end step of every policy-driven robot
    that collided, those within ``merge`` steps of the event's first one joined to it (a
    robot-robot collision ends both robots at the same step). Sorted."""
    hits = sorted(int(e) for e, o, c in zip(end_step, outcome, controlled) if c and int(o) in _COLLISIONS)
    events: List[int] = []
    for e in hits:
        if not events or e - events[-1] > merge:
            events.append(e)
    return events


def cut_episode(res, dt: float, leads: Sequence[int], merge: int, name: str) -> Tuple[list, list, int]:
    """``(scenarios, sources, rejected)``: the cuts of one recorded episode (an
    :class:`~drl_maca.eval.runner.EpisodeResult` with ``traj`` and ``scenario``), ``lead`` steps
    before each collision event for every lead (at the episode's start where it is shorter);
    ``rejected`` counts cuts that were no valid layout (:func:`snapshot_scenario` raised)."""
    from drl_maca.sim.conflicts import snapshot_scenario
    from drl_maca.sim.scenario import ScenarioError

    end = np.rint(np.asarray(res.travel_time, dtype=np.float64) / float(dt)).astype(np.int64)
    events = conflict_steps(end, res.outcome, res.controlled, int(merge))
    scenarios, sources, rejected, seen = [], [], 0, set()
    for e in events:
        for lead in leads:
            s = max(0, e - int(lead))
            if s in seen:
                continue
            seen.add(s)
            try:
                sc = snapshot_scenario(res.scenario, res.traj[s], end > s, name=name)
            except ScenarioError:
                rejected += 1
                continue
            if sc is None:
                continue
            scenarios.append(sc)
            sources.append({"scenario": res.scenario_name, "seed": int(res.seed), "step": int(s),
                            "collision_step": int(e), "lead": int(lead)})
    return scenarios, sources, rejected


def _task(task):
    from .runner import _controller_for, episode_config, run_episode

    factory, spec, seed, leads, merge = task
    ctrl = _controller_for(factory)
    config = episode_config(ctrl)
    res = run_episode(ctrl, spec.generator(), seed, config=config, record=True)
    cut = cut_episode(res, config.dt, leads, merge, "train_conflicts")
    return cut, res.metrics["outcomes"]


def mine(controller_factory, scenarios, repeats: int, seed: int = 0, leads: Sequence[int] = (30,),
         merge: int = 10, workers: int = 1, progress=None) -> dict:
    """Run ``repeats`` episodes of every :class:`~drl_maca.eval.runner.ScenarioSpec` (repeat
    ``k``: seed ``repeat_seed(seed, k)``) and cut each collision event (:func:`cut_episode`);
    returns ``scenarios``, ``sources``, ``rejected``, ``episodes``, ``collided`` (robots),
    ``robots`` (policy-driven robot-episodes), ``timeouts`` and ``arrived``, in task order
    whatever ``workers``."""
    from .runner import check_count, map_tasks, repeat_seed

    check_count("repeats", repeats)
    check_count("workers", workers)
    check_count("merge", merge)
    if not leads:
        raise ValueError("give at least one lead (steps before a collision)")
    for lead in leads:
        check_count("lead", lead)
    tasks = [(controller_factory, sc, repeat_seed(seed, k), tuple(int(x) for x in leads), int(merge))
             for sc in scenarios for k in range(int(repeats))]
    out = {"scenarios": [], "sources": [], "rejected": 0, "episodes": len(tasks), "collided": 0, "robots": 0,
           "timeouts": 0, "arrived": 0}
    for (scs, srcs, rej), outcomes in map_tasks(_task, tasks, int(workers), progress):
        out["scenarios"] += scs
        out["sources"] += srcs
        out["rejected"] += rej
        _tally(out, outcomes)
    return out


def _replay_task(task):
    from .runner import _controller_for, episode_config, run_episode

    factory, scenario, seed = task
    ctrl = _controller_for(factory)
    return run_episode(ctrl, scenario, seed, config=episode_config(ctrl), record=False).metrics["outcomes"]


def replay(controller_factory, banks, seed: int = 0, workers: int = 1, progress=None) -> dict:
    """Run the controller once on every cut of the conflict banks ``banks`` (each cut exactly as
    stored, its own time limit, simulator seed ``seed``): how often a model meets the collision
    again where the banked one collided. Returns ``cuts``, ``cuts_collided`` (cuts with at least
    one collision), ``robots`` (policy-driven), ``collided``, ``timeouts`` and ``arrived``."""
    from drl_maca.sim.conflicts import load_bank, split_banks

    from .runner import check_count, map_tasks

    check_count("workers", workers)
    scenarios = [sc for path in split_banks(banks) for sc in load_bank(path)[0]]
    if not scenarios:
        raise ValueError("give at least one conflict bank to replay")
    out = {"cuts": len(scenarios), "cuts_collided": 0, "robots": 0, "collided": 0, "timeouts": 0, "arrived": 0}
    for outcomes in map_tasks(_replay_task, [(controller_factory, sc, int(seed)) for sc in scenarios],
                              int(workers), progress):
        out["cuts_collided"] += _tally(out, outcomes) > 0
    return out


def build_parser() -> argparse.ArgumentParser:
    from .policies import add_shield_arguments

    p = argparse.ArgumentParser(
        prog="drl-maca conflicts",
        description="Mine a conflict bank (PPOConfig.conflict_bank): the layouts of a controller's episodes a "
                    "few seconds before each of its collisions, for the stage-2 group train_conflicts:N.")
    p.add_argument("--policy", required=True, metavar="P", help="a model directory (or any --policy of drl-maca eval)")
    p.add_argument("--replay", default=None, metavar="BANK.json[,...]",
                   help="instead of mining: run the policy on every cut of these banks and print how many end in a "
                        "collision again (a bank the policy was not trained on measures its hardest situations)")
    p.add_argument("--scenario", action="append", default=[], metavar="NAME[:N]",
                   help="a registered training scenario generator, N robots (default: its own count); repeatable")
    p.add_argument("--repeats", type=int, default=50, help="episodes per scenario (default 50)")
    p.add_argument("--seed", type=int, default=0,
                   help="base seed; repeat k uses repeat_seed(seed, k) (use seeds of your own, not the evaluation's)")
    p.add_argument("--lead", default="30", metavar="STEPS[,STEPS...]",
                   help="cut this many steps (0.1 s each) before each collision; several: one cut each (default 30)")
    p.add_argument("--merge", type=int, default=10,
                   help="collisions within this many steps of an event's first one are the same event (default 10)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--stochastic", action="store_true", help="a learned policy samples its actions")
    p.add_argument("--out", default=None, metavar="FILE.json", help="the conflict bank to write (mining)")
    add_shield_arguments(p)
    return p


def _parse_leads(text: str) -> List[int]:
    try:
        leads = [int(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--lead must be step counts separated by commas, got {text!r}") from None
    if not leads or any(x < 1 for x in leads):
        raise ValueError(f"--lead must be step counts >= 1, got {text!r}")
    return leads


def run(args) -> dict:
    from drl_maca.sim.conflicts import save_bank

    from .cli import _cases
    from .policies import make_controller, recovery_from_args, shield_from_args
    from .runner import ControllerSpec

    policy = str(args.policy).strip()
    make_controller(policy)  # fail early on a bad spec or a missing model (its own message)
    shield = shield_from_args(args)
    recovery = recovery_from_args(args, shield)
    spec = ControllerSpec(policy, deterministic=not args.stochastic, shield=shield, recovery=recovery)
    if args.replay is not None:
        if args.scenario or args.out:
            raise ValueError("--replay runs a bank's cuts: give neither --scenario nor --out with it")
        t0 = time.perf_counter()
        got = replay(spec, args.replay, int(args.seed), int(args.workers))
        return {"replay": str(args.replay), "policy": policy, "shield": shield is not None,
                "recovery": recovery is not None,
                "elapsed_s": time.perf_counter() - t0, **got}
    if args.out is None or not str(args.out).endswith(".json"):
        raise ValueError(f"--out must be a .json file, got {args.out!r}")
    if not args.scenario:
        raise ValueError("give --scenario NAME[:N] (training scenarios, seeds of your own)")
    if shield is not None or recovery is not None:
        raise ValueError("--shield / --recovery only with --replay (a bank is mined from the policy's own "
                         "collisions)")
    leads = _parse_leads(args.lead)
    ns = argparse.Namespace(suite=None, scenario=args.scenario, scenario_file=[], jitter=None)
    cases = _cases(ns, None)
    for c in cases:  # fail early on a bad scenario
        c.generator()
    t0 = time.perf_counter()

    def progress(done, total):
        print(f"\r  {done}/{total} episodes", end="", file=sys.stderr, flush=True)

    got = mine(spec, cases, int(args.repeats), int(args.seed), leads, int(args.merge), int(args.workers), progress)
    print(file=sys.stderr)
    if not got["scenarios"]:
        raise ValueError(f"no collision in {got['episodes']} episodes: nothing to write (more --repeats, "
                         "or scenarios where the policy fails)")
    elapsed = time.perf_counter() - t0
    meta = {"policy": policy, "deterministic": not args.stochastic,
            "scenarios": [{"spec": str(c.spec), "robots": c.num_robots} for c in cases],
            "repeats": int(args.repeats), "seed": int(args.seed), "leads": leads, "merge": int(args.merge),
            "episodes": got["episodes"], "robots": got["robots"], "collided": got["collided"],
            "rejected": got["rejected"], "elapsed_s": round(elapsed, 1)}
    path = save_bank(args.out, got["scenarios"], got["sources"], meta)
    sizes = [sc.num_robots for sc in got["scenarios"]]
    return {"path": str(path), "layouts": len(sizes), "max_robots": max(sizes), "elapsed_s": elapsed, **meta}


def main(argv: Optional[Sequence[str]] = None) -> int:
    from .runner import parse_and_run

    out, status = parse_and_run("drl-maca conflicts", build_parser(), run, argv)
    if out is None:
        return status
    if "replay" in out:
        r = out
        name = r["policy"] + (" + shield" if r["shield"] else "") + (" + recovery" if r["recovery"] else "")
        print(f"{name} on {r['cuts']} cuts of {r['replay']}: {r['cuts_collided']} end in a collision "
              f"({r['cuts_collided'] / r['cuts']:.3f}); robots {r['collided']} collided, {r['timeouts']} timed out, "
              f"{r['arrived']} arrived of {r['robots']} ({r['elapsed_s']:.1f} s)")
        return 0
    print(f"wrote {out['path']}: {out['layouts']} conflict layouts (up to {out['max_robots']} robots) from "
          f"{out['collided']} collided of {out['robots']} robots in {out['episodes']} episodes "
          f"({out['rejected']} cuts no valid layout; {out['elapsed_s']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
