"""``drl-maca replay BAG --out DIR [--gif]``: score and draw a recorded run (MCAP bag).

Reads a bag written by :mod:`drl_maca.ros.recorder` (or ``ros2 bag record -s mcap`` of the same
topics) with ``mcap-ros2-support`` and, per episode in ``/episode_summary``:

* trajectories from ``robot_<i>/odom`` (sim_node's odometry is ground truth: every robot's
  ``odom`` frame coincides with the scenario frame), goals from ``robot_<i>/goal_pose``;
* outcomes and travel times from the episode records (``/episode_summary``, else
  ``robot_<i>/episode``), path lengths re-computed from the odometry (chords between poses);
* the paper's metrics (:func:`drl_maca.eval.metrics.episode_metrics`) -> ``DIR/metrics.json``;
* ``DIR/trajectories.png`` (``drl_maca.sim.render.draw_trajectories``), and with ``--gif`` an
  animation ``DIR/trajectories.gif`` (matplotlib + pillow).

``drl-maca replay --recover BAG [--out FILE]`` rewrites a bag whose recorder was killed
(SIGKILL, power cut: no summary / index) into a valid indexed file (default ``BAG`` with
``.recovered.mcap``), keeping every message before the last complete chunk.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Optional


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="drl-maca replay",
                                 description="Recompute the paper's metrics from an MCAP bag and draw the trajectories.")
    ap.add_argument("bag", help="the .mcap file")
    ap.add_argument("--out", default=None, help="output directory (replay) or file (--recover)")
    ap.add_argument("--gif", action="store_true", help="also write trajectories.gif (an animation)")
    ap.add_argument("--recover", action="store_true",
                    help="rewrite a truncated bag (recorder killed) into a valid indexed file")
    return ap


def _quat_yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _stamp(h) -> float:
    return h.stamp.sec + h.stamp.nanosec * 1e-9


def read_bag(path) -> dict:
    """Decoded content of a bag: odometry per robot [(t, x, y, yaw)], goals per robot
    [(t, x, y)], episode summaries (dicts), per-robot episode records, message counts per topic."""
    import re

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    odom, goals, summaries, records, counts = {}, {}, [], {}, {}
    pat = re.compile(r"^/?robot_(\d+)/(odom|goal_pose|episode)$")
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, msg in reader.iter_decoded_messages():
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            if topic.endswith("episode_summary"):
                summaries.append(json.loads(msg.data))
                continue
            m = pat.match(topic)
            if not m:
                continue
            i, kind = int(m.group(1)), m.group(2)
            if kind == "odom":
                p = msg.pose.pose
                odom.setdefault(i, []).append((_stamp(msg.header), p.position.x, p.position.y,
                                               _quat_yaw(p.orientation)))
            elif kind == "goal_pose":
                goals.setdefault(i, []).append((_stamp(msg.header), msg.pose.position.x, msg.pose.position.y))
            else:
                records.setdefault(i, []).append(json.loads(msg.data))
    return {"odom": odom, "goals": goals, "summaries": summaries, "records": records, "counts": counts}


def episode_from_bag(data: dict, summary: dict):
    """(traj (T, N, 3) NaN-padded, records, goals (N, 2), t0) of one episode of a bag."""
    import numpy as np

    n = int(summary["num_robots"])
    recs = {r["robot"]: r for r in summary["robots"]}
    dt = float(summary.get("dt", 0.1))
    # the episode's goals are published (stamped) at its first step
    t0 = None
    goal = np.full((n, 2), np.nan)
    for i in range(n):
        gs = data["goals"].get(i, [])
        rec_goal = recs.get(i, {}).get("goal")
        pick = None
        for g in gs:
            if rec_goal is None or math.hypot(g[1] - rec_goal[0], g[2] - rec_goal[1]) < 1e-6:
                pick = g
        if pick is not None:
            goal[i] = pick[1:]
            t0 = pick[0] if t0 is None else min(t0, pick[0])
        elif rec_goal is not None:
            goal[i] = rec_goal
    t_end = (t0 if t0 is not None else 0.0) + float(summary["steps"]) * dt
    lo = (t0 if t0 is not None else -math.inf) - 1e-6
    steps = int(summary["steps"]) + 1
    traj = np.full((steps, n, 3), np.nan)
    for i in range(n):
        for (t, x, y, yaw) in data["odom"].get(i, []):
            if lo <= t <= t_end + 1e-6:
                k = int(round((t - (t0 or 0.0)) / dt))
                if 0 <= k < steps:
                    traj[k, i] = (x, y, yaw)
        r = recs.get(i)
        if r is not None and not np.all(np.isfinite(traj[0, i])):
            s = r["start"]
            traj[0, i] = (s[0], s[1], s[2] if len(s) > 2 else 0.0)
    return traj, recs, goal, t0


def episode_metrics_from_bag(data: dict, summary: dict) -> dict:
    """The paper's metrics of one episode, from odometry + outcomes + goals of a bag."""
    import numpy as np

    from drl_maca.eval.metrics import episode_metrics

    traj, recs, goal, _t0 = episode_from_bag(data, summary)
    idx = [i for i in sorted(recs) if recs[i].get("controlled", True)]
    # a robot that ended is frozen: its path ends at its last step
    length = np.zeros(len(idx))
    for j, i in enumerate(idx):
        steps = int(recs[i]["steps"])
        p = traj[: steps + 1, i, :2]
        p = p[np.all(np.isfinite(p), axis=1)]
        length[j] = float(np.sum(np.hypot(*np.diff(p, axis=0).T))) if len(p) > 1 else 0.0
    outcome = np.array([recs[i]["outcome_code"] for i in idx])
    t = np.array([recs[i]["time_s"] for i in idx], dtype=float)
    start = np.array([traj[0, i, :2] for i in idx])
    m = episode_metrics(outcome, t, length, start, goal[idx], v_max=float(summary.get("v_max", 1.0)),
                        arrival_radius=float(summary.get("arrival_radius", 0.1)))
    m["path_length_odom_m"] = [float(v) for v in length]
    m["path_length_sim_m"] = [float(recs[i]["path_length_m"]) for i in idx]
    return m


def _scenario_for(summary: dict, traj):
    """The run's scenario (obstacles included) when it can be re-drawn from name + seed and its
    starts match the bag; else one built from the recorded starts and goals (no obstacles)."""
    import numpy as np

    from drl_maca.sim.scenario import RobotSpec, Scenario

    recs = sorted(summary["robots"], key=lambda r: r["robot"])
    try:
        from drl_maca.sim.scenario_io import resolve_scenario

        sc = resolve_scenario(summary["scenario"], int(summary["num_robots"]))(
            np.random.default_rng(int(summary.get("seed", 0))))
        ok = sc.num_robots == len(recs) and all(
            math.hypot(r.goal[0] - rec["goal"][0], r.goal[1] - rec["goal"][1]) < 1e-3
            for r, rec in zip(sc.robots, recs))
        if ok:
            return sc
    except Exception:  # noqa: BLE001 -- unknown scenario file etc.: draw without obstacles
        pass
    robots = [RobotSpec(start=tuple(r["start"][:3]) if len(r["start"]) > 2 else (r["start"][0], r["start"][1], 0.0),
                        goal=tuple(r["goal"]), radius=float(r.get("radius", 0.2)),
                        noncooperative=not r.get("controlled", True)) for r in recs]
    return Scenario(name=summary["scenario"], robots=robots)


def _write_gif(scenario, traj, outcome, path: Path, fps: int = 10) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.animation import FuncAnimation, PillowWriter

    from drl_maca.sim.render import draw_trajectories

    ax = draw_trajectories(scenario, traj, outcome=outcome)
    fig = ax.figure
    for line in list(ax.lines):
        line.set_alpha(0.25)
    dots = ax.plot(traj[0, :, 0], traj[0, :, 1], "o", color="k", ms=4)[0]
    stride = max(1, len(traj) // 150)
    frames = list(range(0, len(traj), stride))

    def upd(k):
        p = traj[k, :, :2]
        dots.set_data(p[:, 0], p[:, 1])
        return (dots,)

    FuncAnimation(fig, upd, frames=frames, blit=True).save(str(path), writer=PillowWriter(fps=fps))
    plt.close(fig)


def main(argv: Optional[list] = None) -> int:
    args = build_parser().parse_args(argv)
    bag = Path(args.bag)
    if not bag.is_file():
        print(f"drl-maca replay: no file {bag}", file=sys.stderr)
        return 2
    if args.recover:
        from drl_maca.ros.recorder import recover

        out = Path(args.out) if args.out else bag.with_suffix(".recovered.mcap")
        res = recover(bag, out)
        print(f"[replay] recovered {res['messages']} messages on {res['channels']} topics into {out}")
        print(f"[replay] score it with: drl-maca replay {out} --out DIR")
        return 0
    if not args.out:
        print("drl-maca replay: --out DIR is required", file=sys.stderr)
        return 2
    try:
        data = read_bag(bag)
    except Exception as exc:  # noqa: BLE001 -- unreadable / truncated bag
        print(f"drl-maca replay: cannot read {bag}: {type(exc).__name__}: {exc}\n"
              f"  a bag whose recorder was killed can be repaired: drl-maca replay --recover {bag}",
              file=sys.stderr)
        return 1
    summaries = data["summaries"]
    if not summaries and data["records"]:  # no summary: rebuild one from the per-robot records
        print("drl-maca replay: no /episode_summary in the bag", file=sys.stderr)
        return 1
    if not summaries:
        print(f"drl-maca replay: {bag} holds no episode result (/episode_summary); topics: "
              f"{sorted(data['counts'])}", file=sys.stderr)
        return 1
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from drl_maca.eval.metrics import finite_or_none

    episodes = []
    for s in summaries:
        m = episode_metrics_from_bag(data, s)
        episodes.append({"episode": s.get("episode"), "scenario": s.get("scenario"),
                         "metrics": {k: (finite_or_none(v) if isinstance(v, float) else v) for k, v in m.items()}})
    doc = {"bag": str(bag), "topics": data["counts"], "episodes": episodes}
    if len(episodes) == 1:
        doc["metrics"] = episodes[0]["metrics"]
    (out / "metrics.json").write_text(json.dumps(doc, indent=2))
    last = summaries[-1]
    traj, recs, _goal, _ = episode_from_bag(data, last)
    sc = _scenario_for(last, traj)
    outcome = [recs[i]["outcome_code"] if i in recs else 0 for i in range(traj.shape[1])]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from drl_maca.sim.render import draw_trajectories

    ax = draw_trajectories(sc, traj, outcome=outcome)
    ax.figure.savefig(out / "trajectories.png", dpi=100)
    plt.close(ax.figure)
    if args.gif:
        _write_gif(sc, traj, outcome, out / "trajectories.gif")
    for e in episodes:
        m = e["metrics"]
        fmt = lambda v: "n/a" if v is None else f"{v:.3f}"  # noqa: E731
        print(f"[replay] episode {e['episode']} ({e['scenario']}): success rate {m['success_rate']:.3f}, "
              f"extra time {fmt(m['extra_time'])} s, extra distance {fmt(m['extra_distance'])} m, "
              f"average speed {fmt(m['avg_speed'])} m/s")
    print(f"[replay] wrote {out / 'metrics.json'}, {out / 'trajectories.png'}"
          + (f", {out / 'trajectories.gif'}" if args.gif else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
