"""``drl-maca results``: every evaluation suite of the paper, learned model and NH-ORCA side by side.

Runs ``drl-maca eval`` once per suite and method (the learned model alone, the same model as
``policy_node`` drives it by default, with the safety shield of :mod:`drl_maca.rl.shield` and the
stall recovery of :mod:`drl_maca.rl.recovery`, unless ``--no-shield`` (``--no-recovery``: the
shield alone), and the baseline; the same seeds for every method), then writes one Markdown
page with all tables, the paper's own numbers (marked as the paper's) and the trajectory
figures, ready to be linked from the README::

    drl-maca results --model models/stage2 --out docs/results          # 50 repeats, ~15 min
    drl-maca results --model runs/stage2/model --out /tmp/r --repeats 5 --suite circle

Outputs in ``--out``: ``README.md`` (the page), ``<suite>/<method>/`` (each evaluation's
results.json, results.md, table.md, plots/) and ``figures/`` (the trajectory figures of the
cases in :data:`FIGURE_CASES`, linked from the page). An evaluation already in
``<suite>/<method>/`` with the same policy, repeats and seed is reused (so an interrupted page
resumes, and the baseline runs once).
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

#: Suites in the order of the page, with the heading and what the paper reports for them.
SUITES = (
    ("circle", "Circle scenarios (paper Table II layout)",
     "Paper, Table II: success 1.0 up to 15 robots and 0.965 at 20 (their policy); their "
     "NH-ORCA 1.0 / 0.967 / 0.925 / 0.89 / 0.90 / 0.807 / 0.78."),
    ("random", "Random scenarios (5 fixed layouts x 15 robots)",
     "Paper Fig. 9: random scenarios, success and extra time reported only as curves."),
    ("group_swap", "Group swap", "Paper Fig. 9 (curves only)."),
    ("group_crossing", "Group crossing", "Paper Fig. 9 (curves only)."),
    ("corridor", "Corridor (two groups swap through a corridor)",
     "Paper Sec. V-C: their policy solves it, NH-ORCA deadlocks."),
    ("heterogeneous", "Generalization: heterogeneous robots (never trained on)",
     "Paper Sec. V-D (qualitative)."),
    ("noncooperative", "Generalization: non-cooperative agents (never trained on)",
     "Paper Sec. V-D (qualitative)."),
    ("circle100", "Generalization: 100-robot circle (never trained on)",
     "Paper Sec. V-D (qualitative, Fig. 10)."),
)
#: Trajectory figures kept on the page (case label of ``drl-maca eval``; for the circle suite
#: the largest circle evaluated is kept too).
FIGURE_CASES = ("circle_20", "random_eval_0", "group_swap", "group_crossing", "corridor",
                "heterogeneous", "noncooperative", "circle100")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="drl-maca results", description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default=None,
                   help="learned model directory (default: the shipped models/stage2)")
    p.add_argument("--baseline", default="nh-orca", help="baseline policy (default nh-orca)")
    p.add_argument("--out", required=True, help="output directory of the page")
    p.add_argument("--repeats", type=int, default=50, help="repeats per case (default 50)")
    p.add_argument("--circle-repeats", type=int, default=None,
                   help="repeats of the circle suite (default: --repeats)")
    p.add_argument("--circle100-repeats", type=int, default=10,
                   help="repeats of the 100-robot circle (default 10; it is slow)")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--robots", default=None, metavar="4,6,8",
                   help="circle suite only: these robot counts (default 4,6,8,10,12,15,20)")
    p.add_argument("--suite", action="append", default=None, choices=[s for s, _, _ in SUITES],
                   help="only these suites (repeatable; default all)")
    p.add_argument("--no-shield", action="store_true",
                   help="leave out the model as policy_node drives it by default (the safety shield, "
                        "drl_maca.rl.shield, and the stall recovery, drl_maca.rl.recovery): only the "
                        "model alone and the baseline")
    p.add_argument("--no-recovery", action="store_true",
                   help="the model with the safety shield alone, without the stall recovery")
    return p


def _suite_args(suite: str, policy: str, out: Path, repeats: int, seed: int, workers: int,
                robots: Optional[str] = None, shield: bool = False, recovery: bool = False) -> list:
    extra = ["--robots", robots] if robots and suite == "circle" else []
    return ["--policy", policy, "--suite", suite, "--repeats", str(repeats), "--seed", str(seed),
            "--workers", str(workers)] + extra + (["--shield"] if shield else []) \
        + (["--recovery"] if recovery else []) + ["--out", str(out)]


def _cached(sub: Path, policy: str, repeats: int, seed: int,
            robots: Optional[str] = None, shield: Optional[dict] = None,
            recovery: Optional[dict] = None) -> Optional[dict]:
    """A finished evaluation in ``sub`` of the same policy, repeats, seed, shield and recovery
    settings (``shield`` / ``recovery``: ShieldConfig / RecoveryConfig .to_dict() or None; a
    model must also be unchanged: its model.json is compared), or None. Lets an interrupted
    page resume and the baseline be run once for several models' pages."""
    try:
        res = json.loads((sub / "results.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    st = res.get("settings", {})
    if st.get("policies") != [policy] or st.get("repeats") != repeats or st.get("seed") != seed:
        return None
    methods = list((st.get("methods") or {}).values())
    if [m.get("shield") for m in methods] != [shield] or [m.get("recovery") for m in methods] != [recovery]:
        return None
    if robots is not None and [c.get("num_robots") for c in st.get("cases", [])] != \
            [int(x) for x in robots.split(",")]:
        return None
    model_json = Path(policy) / "model.json"
    if model_json.is_file():
        stamp = sub / "model.json"
        if not stamp.is_file() or stamp.read_bytes() != model_json.read_bytes():
            return None
    return res


def run(args) -> Path:
    from drl_maca.eval import cli as eval_cli
    from drl_maca.bench import describe_machine
    from drl_maca.eval.report import failures_table, main_table, systematic_failures
    from drl_maca.paths import default_model_dir

    model = args.model or str(default_model_dir())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    chosen = args.suite or [s for s, _, _ in SUITES]
    meta, laser, arch = {}, {}, {}
    try:
        info = json.loads((Path(model) / "model.json").read_text(encoding="utf-8"))
        meta, laser, arch = info.get("training", {}), info.get("laser") or {}, info.get("architecture") or {}
    except (OSError, ValueError, AttributeError):
        pass
    from drl_maca.rl.recovery import RecoveryConfig
    from drl_maca.rl.shield import ShieldConfig

    #: (policy, shield, recovery) of each method, in the order of the tables
    deployed = (model, ShieldConfig(), None if args.no_recovery else RecoveryConfig())
    runs = [(model, None, None)] + ([] if args.no_shield else [deployed]) + [(args.baseline, None, None)]
    deployed_name = eval_cli._method_names([model], shielded=True, recovering=deployed[2] is not None)[0]
    sections = []
    machines: dict = {}  # machine description -> the methods evaluated there (per suite)
    total_eval = 0.0
    t0 = time.time()
    for suite, title, paper in SUITES:
        if suite not in chosen:
            continue
        reps = args.circle100_repeats if suite == "circle100" else args.repeats
        if suite == "circle" and args.circle_repeats is not None:
            reps = args.circle_repeats
        parts, cmds = [], []
        for policy, shield, recovery in runs:
            name = eval_cli._method_names([policy], shielded=shield is not None, recovering=recovery is not None)[0]
            sub = out / suite / eval_cli._safe(name if shield is not None else (Path(policy).name or policy))
            ev = _suite_args(suite, policy, sub, reps, args.seed, args.workers, args.robots, shield is not None,
                             recovery is not None)
            cmds.append("drl-maca eval " + " ".join(ev))
            cached = _cached(sub, policy, reps, args.seed, args.robots if suite == "circle" else None,
                             None if shield is None else shield.to_dict(),
                             None if recovery is None else recovery.to_dict())
            if cached is None:
                cached = eval_cli.run(eval_cli.build_parser().parse_args(ev))
                if (Path(policy) / "model.json").is_file():
                    shutil.copy2(Path(policy) / "model.json", sub / "model.json")
            parts.append(cached)
            machines.setdefault(describe_machine(cached["settings"].get("machine")), []).append(
                f"{name} ({suite})")
        results = {"suite": suite, "records": [r for part in parts for r in part["records"]],
                   "settings": parts[0]["settings"]}
        elapsed = sum(float(part.get("elapsed_s") or 0.0) for part in parts)
        records = results["records"]
        methods = list(dict.fromkeys(r["policy"] for r in records))
        cases = list(dict.fromkeys(r["scenario"] for r in records))
        sec = [f"## {title}", "", f"{reps} repeats per case, {elapsed:.0f} s of evaluation:", ""]
        sec += [f"    {c}" for c in cmds]
        sec += ["", main_table(results), "", "Failures (summed over repeats):", "",
                failures_table(records, methods, cases, cases), "", *systematic_failures(records),
                f"*{paper}* (the paper's numbers, not ours)", ""]
        keep = set(FIGURE_CASES) | ({cases[-1]} if suite == "circle" and cases else set())
        for part_dir in sorted((out / suite).iterdir()):
            plots = part_dir / "plots"
            if not plots.is_dir():
                continue
            for case in cases:
                if case not in keep:
                    continue
                for png in sorted(plots.glob(f"{eval_cli._safe(case)}__*.png")):
                    shutil.copy2(png, figs / png.name)
        for case in cases:
            if case in keep:
                for png in sorted(figs.glob(f"{eval_cli._safe(case)}__*.png")):
                    sec.append(f"![{png.stem}](figures/{png.name})")
        sections.append("\n".join(sec) + "\n")
        total_eval += elapsed
    head = [
        "# Results: the shipped model against NH-ORCA",
        "",
        f"Generated by `drl-maca results --model {model}"
        + (f" --baseline {args.baseline}" if args.baseline != "nh-orca" else "")
        + f" --out {out} --repeats {args.repeats}"
        + (f" --circle-repeats {args.circle_repeats}" if args.circle_repeats is not None else "")
        + f" --circle100-repeats {args.circle100_repeats} --seed {args.seed}"
        + (f" --robots {args.robots}" if args.robots else "")
        + "".join(f" --suite {x}" for x in (args.suite or []))
        + (" --no-shield" if args.no_shield else "")
        + (" --no-recovery" if args.no_recovery and not args.no_shield else "")
        + "`; the evaluations "
        f"took {total_eval:.0f} s in all, this page {time.time() - t0:.0f} s (an evaluation already "
        "in the output folder with the same policy, repeats and seed is reused). "
        "Deterministic policy (action = mean), the same seeds for every method, metrics of the "
        "paper Sec. V-B (time, distance and speed over the successful robots; failures counted "
        "separately). Cells: mean / std over repeats. Rows marked *(paper)* are the paper's own "
        "numbers, copied from its Table II, not measured here.",
        "",
        _machines_text(machines),
        "",
        f"Model: `{model}`: stage {meta.get('stage')}, {meta.get('iterations')} iterations, "
        f"{meta.get('robot_steps')} robot-steps, {meta.get('wall_time_s')} s of training "
        f"(from its model.json)" + _lineage_text(meta) + "." + _distill_text(meta) + _laser_text(laser, meta)
        + _v_gain_text(arch),
        "",
    ] + ([] if args.no_shield else [
        f"`{deployed_name}`: the same model with its actions "
        "passed through the safety shield (`drl_maca.rl.shield`, the `ShieldConfig` defaults "
        f"{ShieldConfig().to_dict()}; `policy_node`'s default, not in the paper): it never "
        "drives into what the robot's newest scan sees and turns away where that holds it"
        + ("." if deployed[2] is None else
           "; before the shield the stall recovery (`drl_maca.rl.recovery`, the `RecoveryConfig` "
           f"defaults {RecoveryConfig().to_dict()}; `policy_node`'s default too): a robot without "
           "progress for `stall_time` spins towards open space and drives out.")
        + " The paper's comparison and the training issue's targets are the model alone.",
        ""])
    page = "\n".join(head) + "\n" + "\n".join(sections)
    (out / "README.md").write_text(page, encoding="utf-8")
    return out / "README.md"


def _machines_text(machines: dict) -> str:
    """'Evaluated on ...' naming every machine and, where there are several, its evaluations:
    chaotic cases (NH-ORCA's random layouts) can differ in the last robots between machines."""
    if len(machines) == 1:
        return f"Evaluated on {next(iter(machines))}."
    return "Evaluated on several machines: " + "; ".join(
        f"{line}: {', '.join(names)}" for line, names in machines.items()) + "."


def _lineage_text(meta: dict) -> str:
    """'; from scratch: R robot-steps, W s in K runs (stage s: i it., ...)' or ''."""
    total, links = meta.get("lineage_total"), meta.get("lineage") or []
    if not total or len(links) < 2:
        return ""
    runs = ", ".join(f"stage {x.get('stage')} {x.get('iterations')} it." for x in reversed(links))
    return (f"; from scratch, with the runs it was initialised from: {total['robot_steps']} "
            f"robot-steps, {total['wall_time_s']:.0f} s of training in {total['runs']} runs "
            f"({runs})")


def _distill_text(meta: dict) -> str:
    """' Made by drl-maca distill from M: ...' for a distilled model (``training.distill``), else ''."""
    d = meta.get("distill")
    if not isinstance(d, dict):
        return ""
    st = d.get("settings") or {}
    go = st.get("go_speed")
    labels_text = ""
    if st.get("teach_goal") is not None:
        near = st.get("teach_near")
        view = f", a return within {near} m" if near is not None else ""
        clear = f", nothing within {st.get('teach_clear')} m" if st.get("teach_clear") else ""
        labels_text += (f", and where the privileged teacher recorded with the states gave an action, the goal was "
                        f"farther than {st['teach_goal']} m{view}{clear}, "
                        + ("turning as it would at the model's own speed" if st.get("teach_turn") else "driving as it would")
                        + " (teach labels)")
    labels_text += (f", and where it stalled beside a surface with the way ahead clear, driving on at {go} m/s "
                    "as far as the shield lets it (go labels)") if go is not None else ""
    cruise = st.get("cruise_clear")
    if cruise is not None:
        cone = st.get("cruise_cone")
        where = f" within {cone} rad of straight ahead" if cone is not None else ""
        labels_text += (f", and where nothing was within {cruise} m{where} and the goal within "
                        f"{st.get('cruise_bearing')} rad of straight ahead, driving at top speed (cruise labels)")
    pace = st.get("pace_near")
    if pace is not None:
        labels_text += (f", and where a return was within {pace} m, no static obstacle within "
                        f"{st.get('pace_clearance')} m and the goal farther than {st.get('pace_goal')} m, "
                        "driving as fast as NH-ORCA would there on the ground truth, where it is faster, with "
                        "its own turn (pace labels)")
    if st.get("arrive_goal") is not None:
        labels_text += (f", and standing to turn to a goal within {st['arrive_goal']} m and more than "
                        f"{st.get('arrive_bearing')} rad off the heading (arrive labels)")
    if st.get("anchor_goal") is not None:
        labels_text += f", its own actions held within {st['anchor_goal']} m of the goal"
    bf16 = " under bfloat16 autocast" if st.get("bf16") else ""
    return (f" Made by `drl-maca distill` from `{meta.get('init_model')}` (no PPO iteration): the safety "
            f"shield's corrections of its actions on {d.get('samples')} recorded robot-steps{labels_text} folded "
            f"into its network by regression ({st.get('epochs')} epochs{bf16}, weight {st.get('weight')}, "
            f"inverse-range channels with floor {st.get('inverse_floor')} m; `training.distill`).")


def _laser_text(laser: dict, meta: dict) -> str:
    """' Its laser is simulated X m ahead of the robot centre (...)' or '' (no offset given)."""
    off = laser.get("offset") if isinstance(laser, dict) else None
    if off is None:
        return ""
    text = f" Its laser is simulated {float(off):g} m ahead of the robot centre (model.json `laser.offset`"
    moved = meta.get("laser_moved")
    if isinstance(moved, dict) and moved.get("trained_offset") is not None:
        text += f"; trained with it {float(moved['trained_offset']):g} m ahead, `training.laser_moved`"
    return text + ")."


def _v_gain_text(arch: dict) -> str:
    """' Its mean speed is sigmoid(x) x G x v_max (...)' for a v_gain G other than 1, else ''."""
    gain = arch.get("v_gain") if isinstance(arch, dict) else None
    if not isinstance(gain, (int, float)) or gain == 1:
        return ""
    return (f" Its mean speed is sigmoid(x) × {float(gain):g} × v_max, clipped to v_max "
            "(model.json `architecture.v_gain`; the paper: sigmoid(x) × v_max).")


def main(argv: Optional[Sequence[str]] = None) -> int:
    from .runner import parse_and_run

    page, status = parse_and_run("drl-maca results", build_parser(), run, argv)
    if page is None:
        return status
    print(f"wrote {page}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
