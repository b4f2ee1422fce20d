"""``drl-maca eval``: compare methods on the paper's evaluation scenarios (Sec. V).

Example::

    drl-maca eval --policy models/stage2 --policy nh-orca --suite circle --repeats 50 --out out/circle

writes ``out/circle/results.json`` (one record per method x case plus all settings and seeds),
``results.md`` (tables in the layout of the paper's Table II, failure counts, the paper's
numbers), ``table.md`` (the main table alone) and ``plots/<case>__<method>.png`` (trajectories
of the first repeat).
"""
from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from pathlib import Path
from typing import List, Optional, Sequence

#: suite -> (scenario name, default robot counts or None = the layout's own count).
SUITES = {
    "circle": ("circle", (4, 6, 8, 10, 12, 15, 20)),
    "random": ("random_eval", None),
    "group_swap": ("group_swap", None),
    "group_crossing": ("group_crossing", None),
    "corridor": ("corridor", None),
    "heterogeneous": ("heterogeneous", None),
    "noncooperative": ("noncooperative", None),
    "circle100": ("circle100", None),
}
RANDOM_CASES = 5
EXIT_USAGE = 2


def build_parser() -> argparse.ArgumentParser:
    from .policies import add_scan_error_arguments, add_scanner_arguments, add_shield_arguments

    p = argparse.ArgumentParser(
        prog="drl-maca eval",
        description="Evaluate policies on the paper's scenarios with the paper's metrics (Sec. V-B).",
    )
    p.add_argument("--policy", action="append", required=True, metavar="P",
                   help="a model directory, nh-orca, orca, straight, swirl (every robot on an arc to its "
                   "goal, all turning the same way: privileged, avoids nobody; a reference for the circles) or "
                   "swirl-replan (the same arc re-planned at every step from where the robot is), "
                   "swirl-orca (NH-ORCA with the re-planned swirl as every robot's preferred velocity: it "
                   "gives way to whoever does not swirl); "
                   "repeat to compare several; "
                   "planner:DIR drives the model through a privileged lookahead planner for the corridor "
                   "family, yield:DIR through one for conflicts of any kind (drl_maca.eval.planner: true "
                   "states and copies of the simulator, not deployable)")
    p.add_argument("--suite", choices=sorted(SUITES), default=None,
                   help="circle (4..20 robots), random (5 layouts x 15 robots), group_swap, group_crossing, "
                        "corridor, heterogeneous, noncooperative, circle100")
    p.add_argument("--scenario-file", action="append", default=[], metavar="F.yaml",
                   help="evaluate a scenario file (the simulator's YAML format); repeatable; "
                        "alone or in addition to --suite")
    p.add_argument("--scenario", action="append", default=[], metavar="NAME[:N]",
                   help="evaluate a registered scenario generator (drl_maca.sim.scenarios.SCENARIOS, "
                        "e.g. a training group: train_converge:12), N robots (default: its own count); "
                        "a randomized one draws a new layout for every repeat's seed; repeatable")
    p.add_argument("--robots", default=None, metavar="4,6,8",
                   help="comma-separated robot counts (circle: default 4,6,8,10,12,15,20; other suites: "
                        "their layout's count)")
    p.add_argument("--repeats", type=int, default=50, help="repeats per case (default 50, as in the paper)")
    p.add_argument("--seed", type=int, default=0, help="base seed; repeat k uses repeat_seed(seed, k)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--jitter", type=float, default=None,
                   help="start-pose noise std [m, rad] of the scenarios (default: the scenario's, 0.01)")
    p.add_argument("--stochastic", action="store_true",
                   help="learned policies sample their actions instead of taking the mean")
    p.add_argument("--nh", action="append", default=[], metavar="KEY=VALUE",
                   help="override an NH-ORCA / ORCA / swirl-orca setting (drl_maca.eval.nh_orca.NHORCAParams), "
                        "e.g. --nh pref_rotation=0.2; with any --nh the others are NHORCAParams' defaults "
                        "(swirl-orca's own max_error 0.08 included: give it again)")
    add_scanner_arguments(p, "the learned policies re-project its scans to their model's laser "
                             "origin, as policy_node does with scanner_x (the baselines use ground "
                             "truth and are unaffected)")
    add_scan_error_arguments(p)
    add_shield_arguments(p)
    p.add_argument("--no-plots", action="store_true", help="skip the trajectory PNGs")
    p.add_argument("--out", required=True, help="output directory")
    return p


def _parse_robots(text: Optional[str]) -> Optional[List[int]]:
    if text is None:
        return None
    try:
        vals = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--robots: expected comma-separated integers such as 4,6,8, got {text!r}")
    if not vals or any(v < 1 for v in vals):
        raise ValueError(f"--robots: robot counts must be >= 1, got {text!r}")
    return vals


def _parse_nh(items: Sequence[str]):
    """``--nh KEY=VALUE`` items -> NHORCAParams, or None without any (each controller's own
    defaults: swirl-orca's differ from NH-ORCA's)."""
    import dataclasses

    from .nh_orca import NHORCAParams

    base = NHORCAParams()
    kw = {}
    names = {f.name: f for f in dataclasses.fields(NHORCAParams)}
    for it in items:
        if "=" not in it:
            raise ValueError(f"--nh: expected KEY=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        k = k.strip().replace("-", "_")
        if k not in names:
            raise ValueError(f"--nh: unknown setting {k!r}; choose from {', '.join(names)}")
        typ = type(getattr(base, k))
        if typ is bool:
            kw[k] = v.strip().lower() in ("1", "true", "yes", "on")
        else:
            kw[k] = typ(float(v)) if typ is int else typ(v)
    return NHORCAParams(**kw) if items else None


def _cases(args, robots):
    """The list of ScenarioSpec to evaluate."""
    from .runner import ScenarioSpec

    opts = () if args.jitter is None else (("jitter", float(args.jitter)),)
    cases = []
    if args.suite is not None:
        name, default_counts = SUITES[args.suite]
        if args.suite == "circle":
            for n in robots or default_counts:
                cases.append(ScenarioSpec(name, n, opts, f"circle_{n}"))
        elif args.suite == "random":
            for n in robots or [None]:
                for i in range(RANDOM_CASES):
                    label = f"random_eval_{i}" + ("" if n is None else f"_n{n}")
                    cases.append(ScenarioSpec(name, n, opts + (("index", i),), label))
        else:
            for n in robots or [None]:
                label = args.suite + ("" if n is None else f"_{n}")
                cases.append(ScenarioSpec(name, n, opts, label))
    for f in args.scenario_file:
        cases.append(ScenarioSpec(str(f), None, opts, Path(f).stem))
    for text in args.scenario:
        name, n = _parse_scenario(text)
        cases.append(ScenarioSpec(name, n, opts, name if n is None else f"{name}_{n}"))
    return cases


def _parse_scenario(text: str):
    """``NAME`` or ``NAME:N`` (``--scenario``) -> (registered name, robot count or None)."""
    from drl_maca.sim.scenarios import SCENARIOS

    name, sep, count = str(text).partition(":")
    name = name.strip()
    if name not in SCENARIOS:
        raise ValueError(f"--scenario {text!r}: unknown scenario {name!r}; registered: {', '.join(SCENARIOS)} "
                         "(a .yaml file goes to --scenario-file)")
    if not sep:
        return name, None
    if not (count.isascii() and count.isdigit()) or int(count) < 1:  # as stage2_mix_entries reads counts
        raise ValueError(f"--scenario {text!r}: the robot count after ':' must be an integer >= 1, got {count!r}")
    return name, int(count)


def _method_names(policies: Sequence[str], shielded: bool = False, recovering: bool = False) -> List[str]:
    """Report names: NH-ORCA / ORCA / Straight, a model by its folder's name (+shield where the
    learned policies drive through the shield, +recovery with the stall recovery, +planner /
    +yield for ``planner:DIR`` / ``yield:DIR``), the full path where two names collide."""
    from .planner import planner_kind, planner_model
    from .policies import BASELINE_NAMES as fixed

    names = []
    for p in policies:
        tail = "" if p.lower() in fixed else ("+shield" if shielded else "") + ("+recovery" if recovering else "")
        inner = planner_model(p)
        if inner is not None:
            n = (Path(inner).name or inner) + tail + "+" + planner_kind(p)
        else:
            n = fixed.get(p.lower()) or ((Path(p).name or str(p)) + tail)
        if n in names:
            n = str(p) + tail
        names.append(n)
    return names


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "x"


class _Progress:
    def __init__(self, label: str):
        self.label = label
        self.t0 = time.time()
        self.tty = sys.stderr.isatty()

    def __call__(self, done: int, total: int):
        if self.tty or done == total:
            width = 20
            fill = int(width * done / total)
            end = "\n" if done == total else ""
            sys.stderr.write(f"\r[eval] {self.label:40s} [{'#' * fill}{'.' * (width - fill)}] "
                             f"{done}/{total} {time.time() - self.t0:6.1f}s{end}")
            sys.stderr.flush()


def _json_safe(x):
    """NaN (no value) -> null; +-inf (a setting such as rotation_range) -> "inf" / "-inf"."""
    if isinstance(x, float):
        if math.isnan(x):
            return None
        return x if math.isfinite(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    return x


def run(args) -> dict:
    from dataclasses import asdict

    from drl_maca.bench import machine_info
    from drl_maca.sim import SimConfig
    from drl_maca.sim.scenarios import DEFAULT_JITTER

    from .metrics import IMPACT_KEYS
    from .planner import PlannerParams, YieldParams, planner_kind, planner_model
    from .policies import (BASELINES, make_controller, recovery_from_args, scan_errors_from_args,
                           scanner_from_args, shield_from_args)
    from .runner import ControllerSpec, evaluate, make_pool

    robots = _parse_robots(args.robots)
    nh_params = _parse_nh(args.nh)
    if args.repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {args.repeats}")
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    if args.suite is None and not args.scenario_file and not args.scenario:
        raise ValueError("give --suite NAME, --scenario NAME[:N] and/or --scenario-file F.yaml")
    cases = _cases(args, robots)
    for c in cases:  # fail early on a bad scenario (unknown name, bad file, wrong robot count)
        c.generator()
    scanner = scanner_from_args(args)
    errors = scan_errors_from_args(args)
    shield = shield_from_args(args)
    recovery = recovery_from_args(args, shield)
    names = _method_names(args.policy, shielded=shield is not None, recovering=recovery is not None)
    specs = [ControllerSpec(p, deterministic=not args.stochastic, nh_params=nh_params, scanner=scanner,
                            shield=shield, recovery=recovery, **errors) for p in args.policy]
    settings_by_method = {}
    for name, p in zip(names, args.policy):  # fail early on a missing model
        if p.lower() in BASELINES:
            settings_by_method[name] = make_controller(p, nh_params=nh_params).settings()
        else:
            from drl_maca.rl.model_io import model_exists

            inner = planner_model(p)
            if not model_exists(p if inner is None else inner):
                raise FileNotFoundError(
                    f"--policy {p!r}: not {', '.join(BASELINES)}, and not a model directory "
                    "(it must hold the model.json and weights written by the trainer, e.g. models/stage2; "
                    "planner:DIR / yield:DIR for a privileged planner around it)")
            settings_by_method[name] = {"name": name, "model_dir": p if inner is None else inner,
                                        "deterministic": not args.stochastic,
                                        "scanner": None if scanner is None else asdict(scanner),
                                        **errors, "shield": None if shield is None else shield.to_dict(),
                                        "recovery": None if recovery is None else recovery.to_dict()}
            if inner is not None:
                params = YieldParams() if planner_kind(p) == "yield" else PlannerParams()
                settings_by_method[name][planner_kind(p)] = params.to_dict()

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    records, firsts = [], []
    pool = make_pool(min(args.workers, args.repeats)) if args.workers > 1 and args.repeats > 1 else None
    try:
        for name, spec in zip(names, specs):
            for case in cases:
                t0 = time.time()
                res = evaluate(spec, case, repeats=args.repeats, seed=args.seed, workers=1,
                               progress=_Progress(f"{name} {case.name}"), pool=pool)
                agg = res["aggregate"]
                first = res["first"]
                rec = {
                    "policy": name,
                    "policy_spec": spec.policy,
                    "suite": args.suite or "file",
                    "scenario": case.name,
                    "scenario_name": first.scenario_name,
                    "robots": int(agg["robots"] // agg["repeats"]),
                    "repeats": agg["repeats"],
                    "success_rate": agg["success_rate"],
                    "success_rate_std": agg["success_rate_std"],
                    "extra_time_mean": agg["extra_time_mean"],
                    "extra_time_std": agg["extra_time_std"],
                    "extra_distance_mean": agg["extra_distance_mean"],
                    "extra_distance_std": agg["extra_distance_std"],
                    "avg_speed_mean": agg["avg_speed_mean"],
                    "avg_speed_std": agg["avg_speed_std"],
                    "arrived": agg["arrived"],
                    "collisions": agg["collisions"],
                    "robot_collisions": agg["robot_collisions"],
                    "obstacle_collisions": agg["obstacle_collisions"],
                    "timeouts": agg["timeouts"],
                    "repeats_with_success": agg["repeats_with_success"],
                    **{k: agg[k] for k in IMPACT_KEYS if k in agg},
                    "failures_by_robot": agg.get("failures_by_robot", {}),
                    "seeds": res["seeds"],
                    "episodes": res["episodes"],
                    "elapsed_s": time.time() - t0,
                }
                records.append(rec)
                firsts.append((name, case.name, first))
    finally:
        if pool is not None:
            pool.close()
            pool.join()

    jitter = DEFAULT_JITTER if args.jitter is None else float(args.jitter)
    sym_methods = {n: {k: s[k] for k in ("pref_rotation", "rotation_range", "pref_noise") if k in s}
                   for n, s in settings_by_method.items() if "pref_rotation" in s}
    results = {
        "format": "drl_maca.eval/1",
        "suite": args.suite or "file",
        "settings": {
            "policies": list(args.policy),
            "methods": settings_by_method,
            "cases": [{"label": c.name, "spec": c.spec, "num_robots": c.num_robots, "options": dict(c.options)}
                      for c in cases],
            "repeats": args.repeats,
            "seed": args.seed,
            "seed_rule": "repeat k: numpy SeedSequence([seed, k]).generate_state(1, uint32)[0], same for every method",
            "workers": args.workers,
            "stochastic": bool(args.stochastic),
            "sim_config": asdict(SimConfig()),
            "sim_config_frames": "a learned method's simulator stacks its model's own frames "
                                 "(methods[m].frames); the baselines use sim_config.frames",
            "symmetry_breaking": {"start_jitter": jitter, "methods": sym_methods},
            "metrics": "paper Sec. V-B; time/distance/speed over successful robots; lower bound to the arrival disc",
            "machine": machine_info(),
        },
        "records": records,
        "elapsed_s": time.time() - t_start,
    }
    results = _json_safe(results)
    (out / "results.json").write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
    from .report import main_table, markdown_report

    (out / "results.md").write_text(markdown_report(results) + "\n", encoding="utf-8")
    (out / "table.md").write_text(main_table(results) + "\n", encoding="utf-8")
    if not args.no_plots:
        _plots(out / "plots", firsts)
    return results


def _plots(directory: Path, firsts) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from drl_maca.sim.render import draw_trajectories

    directory.mkdir(parents=True, exist_ok=True)
    for method, case, ep in firsts:
        if ep.traj is None or ep.scenario is None:
            continue
        ax = draw_trajectories(ep.scenario, ep.traj, outcome=ep.outcome)
        m = ep.metrics
        ax.set_title(f"{method} - {case}: {m['arrived']}/{m['robots']} arrived, "
                     f"{m['robot_collisions'] + m['obstacle_collisions']} collided, {m['timeouts']} timeouts",
                     fontsize=9)
        fig = ax.figure
        fig.savefig(directory / f"{_safe(case)}__{_safe(method)}.png", dpi=110, bbox_inches="tight")
        plt.close(fig)


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(list(argv) if argv is not None else None)
    try:
        results = run(args)
    except (ValueError, FileNotFoundError) as exc:  # ScenarioError is a ValueError
        print(f"drl-maca eval: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"wrote {Path(args.out) / 'results.json'} ({len(results['records'])} records, "
          f"{results['elapsed_s']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
