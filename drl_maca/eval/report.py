"""Markdown reports of evaluation results, and the paper's own Table II for comparison.

Tables follow the paper's Table II layout: one block of rows per metric, one row per method in
each block, one column per case (robot count for the circle suite), cells ``mean / std`` (the
success rate as its mean, as in the paper). The best of *our* methods per column is bold
(highest success rate and speed, lowest extra time and distance). The paper's numbers, where
shown, are separate rows marked ``(paper)`` and never take part in the bold.
"""
from __future__ import annotations

import math
from typing import Dict, Mapping, Optional, Sequence

#: Table II of Long et al. (ICRA 2018), copied from the paper's tex: circle scenarios,
#: metric -> method -> robot count -> (mean, std) (success rate: (value, None); '-' = None).
PAPER_TABLE2: Dict[str, Dict[str, Dict[int, Optional[tuple]]]] = {
    "success_rate": {
        "SL-policy": {4: (0.6, None), 6: (0.7167, None), 8: (0.6125, None), 10: (0.71, None),
                      12: (0.6333, None), 15: None, 20: None},
        "NH-ORCA": {4: (1.0, None), 6: (0.9667, None), 8: (0.9250, None), 10: (0.8900, None),
                    12: (0.9000, None), 15: (0.8067, None), 20: (0.7800, None)},
        "Our policy": {4: (1.0, None), 6: (1.0, None), 8: (1.0, None), 10: (1.0, None),
                       12: (1.0, None), 15: (1.0, None), 20: (0.9650, None)},
    },
    "extra_time": {
        "SL-policy": {4: (9.254, 2.592), 6: (9.566, 3.559), 8: (12.085, 2.007), 10: (13.588, 1.206),
                      12: (19.157, 2.657), 15: None, 20: None},
        "NH-ORCA": {4: (0.622, 0.080), 6: (0.773, 0.207), 8: (1.067, 0.215), 10: (0.877, 0.434),
                    12: (0.771, 0.606), 15: (1.750, 0.654), 20: (1.800, 0.647)},
        "Our policy": {4: (0.148, 0.004), 6: (0.193, 0.006), 8: (0.227, 0.005), 10: (0.211, 0.007),
                       12: (0.271, 0.005), 15: (0.350, 0.014), 20: (0.506, 0.016)},
    },
    "extra_distance": {
        "SL-policy": {4: (0.358, 0.205), 6: (0.181, 0.146), 8: (0.138, 0.079), 10: (0.127, 0.047),
                      12: (0.141, 0.027), 15: None, 20: None},
        "NH-ORCA": {4: (0.017, 0.004), 6: (0.025, 0.005), 8: (0.041, 0.034), 10: (0.034, 0.009),
                    12: (0.062, 0.024), 15: (0.049, 0.019), 20: (0.056, 0.018)},
        "Our policy": {4: (0.017, 0.007), 6: (0.045, 0.002), 8: (0.040, 0.001), 10: (0.051, 0.001),
                       12: (0.056, 0.002), 15: (0.062, 0.003), 20: (0.095, 0.007)},
    },
    "avg_speed": {
        "SL-policy": {4: (0.326, 0.072), 6: (0.381, 0.087), 8: (0.354, 0.042), 10: (0.355, 0.022),
                      12: (0.308, 0.028), 15: None, 20: None},
        "NH-ORCA": {4: (0.859, 0.012), 6: (0.867, 0.026), 8: (0.839, 0.032), 10: (0.876, 0.045),
                    12: (0.875, 0.054), 15: (0.820, 0.052), 20: (0.831, 0.042)},
        "Our policy": {4: (0.956, 0.006), 6: (0.929, 0.002), 8: (0.932, 0.001), 10: (0.928, 0.002),
                       12: (0.921, 0.002), 15: (0.912, 0.003), 20: (0.880, 0.006)},
    },
}
PAPER_CIRCLE_COUNTS = (4, 6, 8, 10, 12, 15, 20)

METRIC_TITLES = {
    "success_rate": "Success Rate",
    "extra_time": "Extra Time [s]",
    "extra_distance": "Extra Distance [m]",
    "avg_speed": "Average Speed [m/s]",
}
#: +1: higher is better, -1: lower is better.
METRIC_SENSE = {"success_rate": 1, "extra_time": -1, "extra_distance": -1, "avg_speed": 1}


def _finite(x) -> bool:
    return x is not None and isinstance(x, (int, float)) and math.isfinite(x)


def _cell(metric: str, rec: Optional[Mapping]) -> tuple:
    """(text, sort value) of one cell for a results record."""
    if rec is None:
        return "-", None
    if metric == "success_rate":
        v = rec.get("success_rate")
        return (f"{v:.4f}" if _finite(v) else "-"), (v if _finite(v) else None)
    m, s = rec.get(f"{metric}_mean"), rec.get(f"{metric}_std")
    if not _finite(m):
        return "n/a", None
    return f"{m:.3f} / {s:.3f}", m


def _paper_cell(metric: str, val: Optional[tuple]) -> str:
    if val is None:
        return "-"
    m, s = val
    return f"{m:.4f}" if s is None else f"{m:.3f} / {s:.3f}"


def metric_table(records: Sequence[Mapping], columns: Sequence[str], column_titles: Sequence[str],
                 methods: Sequence[str], column_key: str = "scenario",
                 paper_counts: Optional[Sequence[int]] = None) -> str:
    """A Table-II-style markdown table.

    Args:
        records: result records (``policy``, ``scenario``, ``robots``, metric fields).
        columns: values of ``record[column_key]`` that make the columns, in order.
        column_titles: header text of each column.
        methods: method names (``record["policy"]``) in row order.
        paper_counts: if given, the robot count of each column; the paper's Table II rows are
            added to every metric block (marked "(paper)").
    """
    index = {(r["policy"], r[column_key]): r for r in records}
    head = "| Metrics | Method | " + " | ".join(map(str, column_titles)) + " |"
    sep = "|---|---|" + "---|" * len(columns)
    lines = [head, sep]
    for metric, title in METRIC_TITLES.items():
        cells = {m: [_cell(metric, index.get((m, c))) for c in columns] for m in methods}
        best = []
        for j in range(len(columns)):
            vals = [cells[m][j][1] for m in methods if cells[m][j][1] is not None]
            if not vals:
                best.append(None)
            else:
                best.append(max(vals) if METRIC_SENSE[metric] > 0 else min(vals))
        for k, m in enumerate(methods):
            row = []
            for j in range(len(columns)):
                text, val = cells[m][j]
                if val is not None and len(methods) > 1 and best[j] is not None and abs(val - best[j]) <= 1e-12:
                    text = f"**{text}**"
                row.append(text)
            lines.append(f"| {title if k == 0 else ''} | {m} | " + " | ".join(row) + " |")
        if paper_counts is not None:
            for pm, vals in PAPER_TABLE2[metric].items():
                row = [_paper_cell(metric, vals.get(int(n))) if n is not None else "-" for n in paper_counts]
                lines.append(f"| | *{pm} (paper)* | " + " | ".join(f"*{c}*" for c in row) + " |")
    return "\n".join(lines)


def failures_table(records: Sequence[Mapping], methods: Sequence[str], columns: Sequence[str],
                   column_titles: Sequence[str], column_key: str = "scenario") -> str:
    """Counts of robot collisions, obstacle collisions and timeouts (summed over repeats), and
    how the robots collided (:func:`~drl_maca.eval.metrics.impact_summary`: what they hit ahead /
    beside / behind them, how many crept into it, how many hit a robot heading their way, their
    median speed; "-" in records without)."""
    index = {(r["policy"], r[column_key]): r for r in records}
    lines = ["| Method | Case | Robots x repeats | Arrived | Robot collisions | Obstacle collisions "
             "| Timeouts | Hit ahead / beside / behind | Hit below 0.1 m/s | Hit a robot heading the "
             "same way | Impact speed, median [m/s] | Time [s] |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for m in methods:
        for c, t in zip(columns, column_titles):
            r = index.get((m, c))
            if r is None:
                continue
            if "impacts_front" in r:
                sectors = f"{r['impacts_front']} / {r['impacts_side']} / {r['impacts_rear']}"
                slow = str(r["impacts_slow"])
                along = str(r["impacts_along"]) if "impacts_along" in r else "-"
                speed = f"{r['impact_speed_median']:.2f}" if _finite(r.get("impact_speed_median")) else "-"
            else:
                sectors = slow = along = speed = "-"
            lines.append(f"| {m} | {t} | {r['robots']} x {r['repeats']} | {r['arrived']} | {r['robot_collisions']} | "
                         f"{r['obstacle_collisions']} | {r['timeouts']} | {sectors} | {slow} | {along} | {speed} | "
                         f"{r.get('elapsed_s', float('nan')):.1f} |")
    return "\n".join(lines)


#: The heading of :func:`systematic_failures`'s lines.
SYSTEMATIC_HEADER = ("Robots that failed in at least half the repeats (robot = index in the scenario's "
                     "robot list; in a fixed layout the same robot in every repeat):")


def systematic_failures(records: Sequence[Mapping], share: float = 0.5) -> list:
    """Markdown lines, :data:`SYSTEMATIC_HEADER` and one bullet per record, naming the robots
    that failed in at least ``share`` of its repeats and how (its ``failures_by_robot``): in a
    fixed layout the same robot every repeat, e.g. the corridor's two outer robots that meet a
    block first. [] where none did, or the records predate ``failures_by_robot``."""
    lines = []
    for r in records:
        reps = int(r.get("repeats") or 0)
        found = []
        for robot, counts in (r.get("failures_by_robot") or {}).items():
            n = sum(counts.values())
            if reps and n >= share * reps:
                how = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in sorted(counts.items()))
                found.append(f"robot {robot} in {n} of {reps} ({how})")
        if found:
            lines.append(f"- {r['policy']}, {r['scenario']}: " + "; ".join(found))
    return [SYSTEMATIC_HEADER, "", *lines, ""] if lines else []


def paper_table() -> str:
    """The paper's Table II on its own (markdown)."""
    cols = PAPER_CIRCLE_COUNTS
    lines = ["| Metrics | Method | " + " | ".join(map(str, cols)) + " |", "|---|---|" + "---|" * len(cols)]
    for metric, title in METRIC_TITLES.items():
        for k, (pm, vals) in enumerate(PAPER_TABLE2[metric].items()):
            cells = " | ".join(_paper_cell(metric, vals.get(n)) for n in cols)
            lines.append(f"| {title if k == 0 else ''} | {pm} | {cells} |")
    return "\n".join(lines)


def main_table(results: Mapping) -> str:
    """The Table-II-style table of a results.json document (circle suite: paper rows added)."""
    records = results["records"]
    methods = list(dict.fromkeys(r["policy"] for r in records))
    cases = list(dict.fromkeys(r["scenario"] for r in records))
    by_case = {r["scenario"]: r for r in records}
    if results.get("suite") == "circle":
        titles = [str(by_case[c]["robots"]) for c in cases]
        counts = [by_case[c]["robots"] if by_case[c]["robots"] in PAPER_CIRCLE_COUNTS else None for c in cases]
        return metric_table(records, cases, titles, methods, paper_counts=counts)
    return metric_table(records, cases, cases, methods)


def markdown_report(results: Mapping) -> str:
    """Full results.md: settings, the main table, failure counts, the paper's Table II."""
    records = results["records"]
    methods = list(dict.fromkeys(r["policy"] for r in records))
    cases = list(dict.fromkeys(r["scenario"] for r in records))
    st = results.get("settings", {})
    out = [f"# Evaluation: suite `{results.get('suite')}`", ""]
    out.append(f"- repeats per case: {st.get('repeats')}, base seed: {st.get('seed')} "
               f"(repeat k uses seed `repeat_seed(seed, k)`, the same for every method), workers: {st.get('workers')}")
    sym = st.get("symmetry_breaking", {})
    if sym:
        out.append(f"- symmetry breaking: start jitter std {sym.get('start_jitter')} (m, rad)"
                   + "".join(f"; {m}: pref. velocity rotation {v.get('pref_rotation')} rad"
                             f" (fade-in range {v.get('rotation_range')} m), pref. noise {v.get('pref_noise')} m/s"
                             for m, v in sym.get("methods", {}).items()))
    out.append("- metrics (paper Sec. V-B): time, distance and speed over the successful robots only; "
               "failures counted in the second table. Cells: mean / std over repeats.")
    if results.get("elapsed_s") is not None:
        out.append(f"- wall time: {results['elapsed_s']:.1f} s")
    out += ["", "## Results", "", main_table(results), "", "## Failures and timing", "",
            failures_table(records, methods, cases, cases), ""]
    out += systematic_failures(records)
    if results.get("suite") == "circle":
        out += ["## Paper, Table II (reported numbers, for reference)", "", paper_table(), ""]
    return "\n".join(out)
