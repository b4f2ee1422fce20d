"""Drawing scenarios and trajectories with matplotlib (headless: figures are rendered with Agg).

* :func:`draw_scenario` -- obstacles (black), robots as their true footprints rotated by their
  heading with a heading tick, goals as crosses in the robot's colour with a dashed start ->
  goal line; non-cooperative robots are hatched.
* :func:`draw_trajectories` -- the paths of a run ``(T, N, 3)`` coloured per robot, footprints
  at the start (faint) and at the end (solid), collisions marked with a red star.
* :func:`main` -- ``drl-maca show SCENARIO [--robots N] [--seed S] [--index K] --out file.png``;
  SCENARIO is a registry name, a YAML scenario file, ``stage1`` or ``stage2`` (all training
  scenarios of that stage in a grid).

Only ``matplotlib.figure.Figure`` is used (never pyplot), so no GUI backend is ever touched.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from drl_maca.sim.scenario import RobotSpec, Scenario

#: Outcome codes of the simulator (info["outcome"]) that are collisions.
_COLLISION_OUTCOMES = (2, 3)
_OUTCOME_LABELS = {0: "running", 1: "arrived", 2: "robot collision", 3: "obstacle collision", 4: "timeout"}


def _colors(n: int):
    from matplotlib import colormaps

    cmap = colormaps["tab10"] if n <= 10 else colormaps["tab20"] if n <= 20 else colormaps["hsv"]
    if n <= 20:
        return [cmap(i % cmap.N) for i in range(n)]
    return [cmap(i / n) for i in range(n)]


def _new_axes(ax, figsize=(6, 6)):
    if ax is not None:
        return ax
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    return fig.add_subplot(1, 1, 1)


def _footprint_patch(robot: RobotSpec, x: float, y: float, theta: float, color, alpha=1.0, fill_alpha=0.35):
    """A matplotlib patch of the robot's footprint at pose (x, y, theta)."""
    from matplotlib.patches import Circle, Polygon

    face = (*color[:3], fill_alpha * alpha)
    edge = (*color[:3], alpha)
    hatch = "////" if robot.noncooperative else None
    poly = robot.polygon()
    if poly is None:
        return Circle((x, y), robot.radius, facecolor=face, edgecolor=edge, lw=1.2, hatch=hatch)
    c, s = math.cos(theta), math.sin(theta)
    world = np.stack([x + c * poly[:, 0] - s * poly[:, 1], y + s * poly[:, 0] + c * poly[:, 1]], axis=1)
    return Polygon(world, closed=True, facecolor=face, edgecolor=edge, lw=1.2, hatch=hatch)


def _draw_robot(ax, robot: RobotSpec, pose, color, alpha=1.0):
    x, y, th = (float(v) for v in pose)
    ax.add_patch(_footprint_patch(robot, x, y, th, color, alpha=alpha))
    tick = 1.4 * robot.bounding_radius()
    ax.plot([x, x + tick * math.cos(th)], [y, y + tick * math.sin(th)], color=color, lw=1.4, alpha=alpha,
            solid_capstyle="round")


def _draw_obstacles(ax, scenario: Scenario):
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle, Polygon

    if len(scenario.segments):
        segs = scenario.segments.reshape(-1, 2, 2)
        ax.add_collection(LineCollection(segs, colors="black", linewidths=2.0, capstyle="round"))
    for x, y, r in scenario.circles:
        ax.add_patch(Circle((x, y), r, facecolor="black", edgecolor="black"))
    for poly in scenario.polygons:
        ax.add_patch(Polygon(poly, closed=True, facecolor="black", edgecolor="black"))


def _extent(scenario: Scenario, extra_xy: Optional[np.ndarray] = None):
    pts = [np.array([r.start[:2] for r in scenario.robots]), np.array([r.goal for r in scenario.robots])]
    if len(scenario.segments):
        pts.append(scenario.segments.reshape(-1, 2))
    if len(scenario.circles):
        c = scenario.circles
        pts += [c[:, :2] - c[:, 2:3], c[:, :2] + c[:, 2:3]]
    pts += list(scenario.polygons)
    if extra_xy is not None and extra_xy.size:
        pts.append(extra_xy[np.all(np.isfinite(extra_xy), axis=1)])
    allp = np.concatenate([p.reshape(-1, 2) for p in pts if len(p)], axis=0)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.05 * float(max(hi - lo)) + 0.4
    return lo - pad, hi + pad


def _finish(ax, scenario, title, extra_xy=None):
    lo, hi = _extent(scenario, extra_xy)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="box")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title if title is not None else f"{scenario.name} ({scenario.num_robots} robots, {scenario.time_limit:g} s)")


def draw_scenario(scenario: Scenario, ax=None, title: Optional[str] = None):
    """Draw ``scenario`` on ``ax`` (a new Agg figure if None); returns the axes.

    Obstacles black; each robot's footprint at its start pose in its colour with a heading tick;
    its goal as a cross plus a circle of the robot's size; a dashed start -> goal line.
    """
    ax = _new_axes(ax, figsize=_figsize(scenario))
    _draw_obstacles(ax, scenario)
    colors = _colors(scenario.num_robots)
    for r, col in zip(scenario.robots, colors):  # robots first, goals on top (a goal is often
        sx, sy, _ = r.start                      # another robot's start)
        gx, gy = r.goal
        ax.plot([sx, gx], [sy, gy], ls="--", lw=0.8, color=col, alpha=0.7)
        _draw_robot(ax, r, r.start, col)
    for r, col in zip(scenario.robots, colors):
        gx, gy = r.goal
        ax.add_patch(_goal_ring(r, gx, gy, col))
        ax.plot([gx], [gy], marker="x", ms=6, mew=1.6, color=col, zorder=4)
    _finish(ax, scenario, title)
    return ax


def _figsize(scenario: Scenario, extra_xy=None, width: float = 7.0):
    lo, hi = _extent(scenario, extra_xy)
    ratio = float((hi[1] - lo[1]) / max(hi[0] - lo[0], 1e-9))
    return (width, min(max(width * ratio + 0.6, 3.0), 10.0))


def _goal_ring(robot, gx, gy, color):
    from matplotlib.patches import Circle

    return Circle((gx, gy), robot.inner_radius(), fill=False, edgecolor=color, lw=0.8, ls=":")


def draw_trajectories(scenario: Scenario, traj_xy_theta: np.ndarray, ax=None, outcome=None, title: Optional[str] = None):
    """Draw a run: per-robot paths, footprints at the first and last pose, collisions marked.

    Args:
        scenario: the scenario the run started from (footprints, goals, obstacles).
        traj_xy_theta: (T, N, 3) poses x, y [m], theta [rad] per step; rows of a robot after it
            ended may be NaN (its last finite pose is its end pose).
        outcome: optional (N,) simulator outcome codes (0 none, 1 arrived, 2 robot collision,
            3 obstacle collision, 4 timeout); collided robots get a red star at their end pose.
    Returns the axes.
    """
    traj = np.asarray(traj_xy_theta, dtype=np.float64)
    if traj.ndim != 3 or traj.shape[2] != 3 or traj.shape[1] != scenario.num_robots or traj.shape[0] < 1:
        raise ValueError(
            f"traj_xy_theta: expected shape (T, {scenario.num_robots}, 3) with T >= 1, got {traj.shape}"
        )
    if outcome is not None:
        outcome = np.asarray(outcome).reshape(-1)
        if outcome.shape[0] != scenario.num_robots:
            raise ValueError(f"outcome: expected {scenario.num_robots} codes, got {outcome.shape[0]}")
    ax = _new_axes(ax, figsize=_figsize(scenario, traj[:, :, :2].reshape(-1, 2)))
    _draw_obstacles(ax, scenario)
    colors = _colors(scenario.num_robots)
    n_coll = 0
    for i, (r, col) in enumerate(zip(scenario.robots, colors)):
        path = traj[:, i, :]
        ok = np.all(np.isfinite(path), axis=1)
        if not ok.any():
            continue
        p = path[ok]
        ax.plot(p[:, 0], p[:, 1], color=col, lw=1.3)
        gx, gy = r.goal
        ax.plot([gx], [gy], marker="x", ms=6, mew=1.6, color=col)
        _draw_robot(ax, r, p[0], col, alpha=0.35)
        _draw_robot(ax, r, p[-1], col, alpha=1.0)
        if outcome is not None and int(outcome[i]) in _COLLISION_OUTCOMES:
            n_coll += 1
            ax.plot([p[-1, 0]], [p[-1, 1]], marker="*", ms=14, color="red", mec="darkred", zorder=5)
    if title is None:
        title = f"{scenario.name}: {traj.shape[0]} steps"
        if outcome is not None:
            arrived = int(np.sum(outcome == 1))
            title += f", {arrived}/{scenario.num_robots} arrived, {n_coll} collided"
    _finish(ax, scenario, title, extra_xy=traj[:, :, :2].reshape(-1, 2))
    return ax


def draw_grid(scenarios: Sequence[Scenario], titles: Optional[Sequence[str]] = None, cols: int = 4, cell: float = 4.0):
    """A Figure with one panel per scenario (row-major, ``cols`` per row); returns the Figure."""
    from matplotlib.figure import Figure

    n = len(scenarios)
    cols = max(1, min(cols, n))
    rows = int(math.ceil(n / cols))
    fig = Figure(figsize=(cell * cols, cell * rows + 0.3), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    for k, ax in enumerate(axes.flat):
        if k < n:
            draw_scenario(scenarios[k], ax=ax, title=None if titles is None else titles[k])
        else:
            ax.set_axis_off()
    return fig


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="drl-maca show",
        description="Draw a scenario (registry name or YAML file), or all training scenarios of a stage, to a PNG.",
    )
    p.add_argument("scenario", help="registry name (see config/scenarios/README.md), a .yaml scenario file, 'stage1' or 'stage2'")
    p.add_argument("--robots", type=int, default=None, help="number of robots (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the scenario draw (default 0)")
    p.add_argument("--index", type=int, default=None, help="layout index of random_eval (0..4)")
    p.add_argument("--jitter", type=float, default=None, help="start noise of fixed layouts (default: the scenario's; 0 = nominal)")
    p.add_argument("--out", default=None, help="output PNG (default: <scenario>.png)")
    p.add_argument("--dpi", type=int, default=110, help="image resolution (default 110)")
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``drl-maca show``: draw a scenario to a PNG and print the path written."""
    args = _build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    from drl_maca.sim.scenario import ScenarioError
    from drl_maca.sim import scenarios as reg
    from drl_maca.sim.scenario_io import resolve_scenario

    rng = np.random.default_rng(args.seed)
    spec = args.scenario
    out = Path(args.out) if args.out else Path(f"{Path(spec).stem}.png")
    try:
        if spec in ("stage1", "stage2"):
            if args.robots is not None or args.index is not None:
                print(f"drl-maca show: --robots/--index do not apply to {spec}", file=sys.stderr)
                return 2
            table = reg.STAGE1 if spec == "stage1" else reg.STAGE2
            scs = [reg.get_generator(name, n)(rng) for name, n in table]
            titles = [f"{k + 1}. {sc.name} ({sc.num_robots} robots, {sc.time_limit:g} s)" for k, sc in enumerate(scs)]
            fig = draw_grid(scs, titles, cols=4 if len(scs) > 1 else 1)
            fig.suptitle(f"{spec}: {sum(sc.num_robots for sc in scs)} robots, seed {args.seed}")
        else:
            kw = {}
            if args.index is not None:
                kw["index"] = args.index
            if args.jitter is not None:
                kw["jitter"] = args.jitter
            sc = resolve_scenario(spec, num_robots=args.robots, **kw)(rng)
            ax = draw_scenario(sc)
            fig = ax.figure
            fig.set_layout_engine("constrained")
    except (ValueError, ScenarioError, OSError) as exc:
        print(f"drl-maca show: {exc}", file=sys.stderr)
        return 2
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=args.dpi)
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
