"""The paper's four performance metrics (Long et al. 2018, Sec. V-B) and their aggregation.

Per episode (one repeat of one scenario with one method), over its ``N`` policy-driven robots
(non-cooperative robots are not counted), with ``S`` the set of *successful* robots (reached the
goal within the time limit without any collision), ``t_i`` the travel time of robot ``i`` (steps
until arrival x dt), ``l_i`` its path length (sum of the per-step displacements), and
``d_i = max(||g_i - p_i^0|| - r_arr, 0)`` its straight-line distance from the start to the
arrival disc (radius ``r_arr`` = 0.1 m around the goal, where the episode of a robot ends)::

    success rate      = |S| / N
    extra time        t_e = mean_{i in S} t_i - mean_{i in S} d_i / v_max
    extra distance    d_e = mean_{i in S} l_i - mean_{i in S} d_i
    average speed     v   = mean_{i in S} l_i / t_i

Decisions (the paper is silent on them):

* Time, distance and speed are averaged over the successful robots only: a robot that collided
  or timed out has no travel time, and the paper's numbers (NH-ORCA: success 0.78 with 1.8 s
  extra time) rule out counting time-outs at the time limit. Failures are never dropped
  silently: every result also carries the counts of robot collisions, obstacle collisions and
  timeouts. An episode in which no robot succeeded has no time / distance / speed value
  (NaN); aggregates then average over the episodes that have one (``repeats_with_success``).
* The lower bounds use the distance to the arrival disc, not to the goal point, so that a robot
  driving straight at full speed scores 0 (up to the last step's overshoot) instead of
  ``-r_arr``. ``arrival_radius=0`` gives the literal start-to-goal distance.
* Aggregates are ``mean / std`` over the repeats (population std, ``ddof=0``), as in the
  paper's Table II; the success rate's mean over repeats equals the pooled rate (every repeat
  has the same robots).
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from drl_maca.sim.scenario import nearest_points_on_segments

OUTCOME_ARRIVED = 1
OUTCOME_ROBOT_COLLISION = 2
OUTCOME_OBSTACLE_COLLISION = 3
OUTCOME_TIMEOUT = 4

#: Names of the failure outcomes (the simulator's codes 2-4), as :func:`failures_by_robot` counts them.
FAILURE_NAMES = {OUTCOME_ROBOT_COLLISION: "robot_collision", OUTCOME_OBSTACLE_COLLISION: "obstacle_collision",
                 OUTCOME_TIMEOUT: "timeout"}

#: Episode-level metric names that are aggregated as mean / std.
METRICS = ("success_rate", "extra_time", "extra_distance", "avg_speed")
#: Episode-level counts that are summed over repeats.
COUNTS = ("robots", "arrived", "robot_collisions", "obstacle_collisions", "timeouts")


def path_lengths(traj: np.ndarray) -> np.ndarray:
    """Path length [m] of every robot of a trajectory (T, N, >=2): sum of per-step chords.

    Non-finite rows (a robot recorded as NaN after it ended) contribute nothing."""
    xy = np.asarray(traj, dtype=np.float64)[:, :, :2]
    if xy.ndim != 3 or xy.shape[0] < 1:
        raise ValueError(f"traj: expected shape (T, N, 2 or 3) with T >= 1, got {np.shape(traj)}")
    step = np.hypot(np.diff(xy[:, :, 0], axis=0), np.diff(xy[:, :, 1], axis=0))
    step[~np.isfinite(step)] = 0.0
    return step.sum(axis=0)


def episode_metrics(outcome, travel_time, path_length, start, goal, v_max: float = 1.0,
                    arrival_radius: float = 0.1) -> dict:
    """Metrics of one episode (formulas in the module doc).

    Args:
        outcome: (N,) simulator outcome codes of the policy-driven robots (1 arrived, 2 robot
            collision, 3 obstacle collision, 4 timeout; 0 = still driving, counted as timeout).
        travel_time: (N,) time [s] each robot drove until it ended.
        path_length: (N,) travelled distance [m].
        start, goal: (N, 2) start and goal positions [m].
        v_max: top speed [m/s] of the lower bound.
        arrival_radius: radius [m] of the arrival disc (see module doc).
    Returns a dict with ``success_rate``, ``extra_time``, ``extra_distance``, ``avg_speed``
    (NaN when no robot succeeded) and the counts ``robots``, ``arrived``, ``robot_collisions``,
    ``obstacle_collisions``, ``timeouts``.
    """
    outcome = np.asarray(outcome).reshape(-1)
    n = len(outcome)
    t = np.asarray(travel_time, dtype=np.float64).reshape(-1)
    length = np.asarray(path_length, dtype=np.float64).reshape(-1)
    start = np.asarray(start, dtype=np.float64).reshape(-1, 2)
    goal = np.asarray(goal, dtype=np.float64).reshape(-1, 2)
    if not (len(t) == len(length) == len(start) == len(goal) == n):
        raise ValueError(f"episode_metrics: outcome, travel_time, path_length, start, goal need the same "
                         f"number of robots, got {n}, {len(t)}, {len(length)}, {len(start)}, {len(goal)}")
    if n == 0:
        raise ValueError("episode_metrics: no robots to evaluate")
    if not v_max > 0 or arrival_radius < 0:
        raise ValueError(f"episode_metrics: need v_max > 0 and arrival_radius >= 0, got {v_max}, {arrival_radius}")
    ok = outcome == OUTCOME_ARRIVED
    straight = np.maximum(np.hypot(*(goal - start).T) - arrival_radius, 0.0)
    res = {
        "robots": int(n),
        "arrived": int(ok.sum()),
        "robot_collisions": int(np.sum(outcome == OUTCOME_ROBOT_COLLISION)),
        "obstacle_collisions": int(np.sum(outcome == OUTCOME_OBSTACLE_COLLISION)),
        "timeouts": int(np.sum((outcome == OUTCOME_TIMEOUT) | (outcome == 0))),
        "success_rate": float(ok.mean()),
    }
    if ok.any():
        ts, ls, ds = t[ok], length[ok], straight[ok]
        if np.any(ts <= 0):
            raise ValueError("episode_metrics: an arrived robot has travel time <= 0")
        res["extra_time"] = float(ts.mean() - ds.mean() / v_max)
        res["extra_distance"] = float(ls.mean() - ds.mean())
        res["avg_speed"] = float(np.mean(ls / ts))
    else:
        res["extra_time"] = res["extra_distance"] = res["avg_speed"] = float("nan")
    return res


def aggregate(episodes: Sequence[Mapping]) -> dict:
    """Mean / std over repeats of :func:`episode_metrics` results, plus summed counts.

    Returns ``{metric}_mean``, ``{metric}_std`` for every metric (NaN-valued episodes left out;
    NaN if none remain), ``success_rate`` (= its mean), the summed counts under the names of
    :data:`COUNTS` (``collisions`` = robot + obstacle collisions), ``repeats`` and
    ``repeats_with_success``; where the episodes list their collisions (``impacts``, as
    :func:`~drl_maca.eval.runner.run_episode` does), also :func:`impact_summary` of all of them.
    """
    episodes = list(episodes)
    if not episodes:
        raise ValueError("aggregate: no episodes")
    out = {"repeats": len(episodes)}
    for m in METRICS:
        vals = np.array([float(e[m]) for e in episodes], dtype=np.float64)
        vals = vals[np.isfinite(vals)]
        out[f"{m}_mean"] = float(vals.mean()) if len(vals) else float("nan")
        out[f"{m}_std"] = float(vals.std()) if len(vals) else float("nan")
    out["success_rate"] = out["success_rate_mean"]
    out["repeats_with_success"] = int(sum(1 for e in episodes if e["arrived"] > 0))
    for c in COUNTS:
        out[c] = int(sum(int(e[c]) for e in episodes))
    out["collisions"] = out["robot_collisions"] + out["obstacle_collisions"]
    if any("impacts" in e for e in episodes):
        out.update(impact_summary([m for e in episodes for m in e.get("impacts", ())]))
    if all("outcomes" in e for e in episodes):
        out["failures_by_robot"] = failures_by_robot(episodes)
    return out


def failures_by_robot(episodes: Sequence[Mapping]) -> dict:
    """How often each robot failed, and how: ``{robot: {failure: episodes}}`` over the episodes'
    ``outcomes`` (every robot's outcome code in the scenario's order, one digit each, ``.`` for
    a robot the method does not drive, as :func:`~drl_maca.eval.runner.run_episode` writes
    them, e.g. ``"113311"``), for the robots that failed at least once; robot keys are the
    scenario's indices as strings (JSON), failures :data:`FAILURE_NAMES`. In a fixed layout
    (circle, group swap, corridor, ...) robot ``i`` is the same robot in every repeat, so a
    robot that fails in most repeats is a systematic failure of the method there; in a layout
    drawn anew every repeat the index names a different robot each time.

    Raises:
        ValueError: episodes with different numbers of robots, or an outcome that is not one of
            the simulator's codes 1-4 (every robot must have ended).
    """
    rows = [str(e["outcomes"]) for e in episodes]
    if len({len(r) for r in rows}) > 1:
        raise ValueError("failures_by_robot: the episodes have different numbers of robots")
    out: dict = {}
    for r in rows:
        for i, ch in enumerate(r):
            if ch == "." or ch == str(OUTCOME_ARRIVED):
                continue
            code = int(ch) if ch.isdigit() else None
            if code not in FAILURE_NAMES:
                raise ValueError(f"failures_by_robot: robot {i} has outcome {ch!r}, not one of "
                                 "1-4 (arrived, robot / obstacle collision, timeout) or '.'")
            counts = out.setdefault(str(i), {})
            counts[FAILURE_NAMES[code]] = counts.get(FAILURE_NAMES[code], 0) + 1
    return dict(sorted(out.items(), key=lambda kv: int(kv[0])))


#: Sectors of a collision's contact bearing (:func:`collision_impact`), as upper bounds of
#: ``|bearing|`` [deg]: ahead of the robot, beside it (the edges of a 180-degree scan), behind it.
IMPACT_SECTORS = (("front", 45.0), ("side", 135.0), ("rear", 180.0))
#: An impact below this speed [m/s] counts as ``slow`` (a robot creeping into contact).
IMPACT_SLOW_SPEED = 0.1
#: A robot that hit another robot heading within this angle [deg] of its own heading counts as
#: ``along`` (side by side in one flow, not meeting it).
IMPACT_ALONG_HEADING = 45.0
#: The keys of :func:`impact_summary`.
IMPACT_KEYS = tuple(f"impacts_{name}" for name, _ in IMPACT_SECTORS) + (
    "impacts_slow", "impacts_along", "impact_speed_mean", "impact_speed_median")


def nearest_obstacle_point(p, segments, circles):
    """The point of the static obstacles nearest to ``p`` (2,): wall segments (M, 4) ``x0, y0,
    x1, y1`` (polygon edges included) and circles (K, 3) ``x, y, r``; None if there are none."""
    p = np.asarray(p, dtype=np.float64).reshape(2)
    segments = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    circles = np.asarray(circles, dtype=np.float64).reshape(-1, 3)
    cands = []
    if len(segments):
        cands.append(nearest_points_on_segments(p, segments))
    if len(circles):
        c, r = circles[:, :2], circles[:, 2]
        d = p - c
        norm = np.hypot(d[:, 0], d[:, 1])
        unit = np.where(norm[:, None] > 0, d / np.where(norm > 0, norm, 1.0)[:, None], [1.0, 0.0])
        cands.append(c + r[:, None] * unit)
    if not cands:
        return None
    q = np.concatenate(cands, axis=0)
    return q[int(np.argmin(np.hypot(q[:, 0] - p[0], q[:, 1] - p[1])))]


def collision_impact(i: int, kind: str, pos, theta, radius, speed: float, segments=(), circles=()) -> dict:
    """How robot ``i`` collided: ``{"kind", "speed", "bearing_deg", "heading_deg"}``.

    ``kind`` is ``"robot"`` or ``"obstacle"``; ``speed`` [m/s] is the forward speed it was
    commanded in the step of the contact; ``bearing_deg`` is the direction of what it hit in its
    own frame (0 = straight ahead, left positive, in (-180, 180]): the centre of the robot
    nearest to its footprint (``pos`` (N, 2), ``radius`` (N,): centre distance minus both radii)
    or the nearest point of the obstacles (:func:`nearest_obstacle_point`); ``heading_deg`` is
    the heading of the robot it hit relative to its own (0 = the same way, 180 = head-on; NaN for
    an obstacle)."""
    pos = np.asarray(pos, dtype=np.float64).reshape(-1, 2)
    p = pos[i]
    q, heading = None, float("nan")
    if kind == "robot":
        gap = np.hypot(*(pos - p).T) - np.asarray(radius, dtype=np.float64) - float(radius[i])
        gap[i] = np.inf
        if len(pos) > 1:
            j = int(np.argmin(gap))
            q, d = pos[j], float(theta[j]) - float(theta[i])
            heading = math.degrees(math.atan2(math.sin(d), math.cos(d)))
    elif kind == "obstacle":
        q = nearest_obstacle_point(p, segments, circles)
    else:
        raise ValueError(f"collision_impact: kind must be 'robot' or 'obstacle', got {kind!r}")
    bearing = float("nan")
    if q is not None:  # the direction of q - p rotated into the robot's frame
        c, s = math.cos(float(theta[i])), math.sin(float(theta[i]))
        dx, dy = q[0] - p[0], q[1] - p[1]
        bearing = math.degrees(math.atan2(c * dy - s * dx, c * dx + s * dy))
    return {"kind": kind, "speed": float(speed), "bearing_deg": bearing, "heading_deg": heading}


def impact_summary(impacts: Sequence[Mapping]) -> dict:
    """Counts of collision impacts (:func:`collision_impact`) by sector of the bearing
    (``impacts_front`` / ``impacts_side`` / ``impacts_rear``, :data:`IMPACT_SECTORS`), the slow
    ones (speed < :data:`IMPACT_SLOW_SPEED`: ``impacts_slow``), the robots that hit a robot
    heading their way (``impacts_along``: within :data:`IMPACT_ALONG_HEADING`; impacts without a
    ``heading_deg`` do not count) and the mean and median speed (``impact_speed_mean`` /
    ``impact_speed_median``, NaN without impacts)."""
    speeds = np.array([float(m["speed"]) for m in impacts], dtype=np.float64)
    bear = np.abs(np.array([float(m["bearing_deg"]) for m in impacts], dtype=np.float64))
    out, lo = {}, -1.0
    for name, hi in IMPACT_SECTORS:
        out[f"impacts_{name}"] = int(np.sum((bear > lo) & (bear <= hi)))
        lo = hi
    out["impacts_slow"] = int(np.sum(speeds < IMPACT_SLOW_SPEED))
    heading = np.abs(np.array([float(m.get("heading_deg", math.nan)) for m in impacts], dtype=np.float64))
    out["impacts_along"] = int(np.sum(heading <= IMPACT_ALONG_HEADING))
    out["impact_speed_mean"] = float(speeds.mean()) if len(speeds) else float("nan")
    out["impact_speed_median"] = float(np.median(speeds)) if len(speeds) else float("nan")
    return out


def finite_or_none(x):
    """JSON-friendly float: NaN / inf -> None."""
    try:
        f = float(x)
    except (TypeError, ValueError):
        return x
    return f if math.isfinite(f) else None
