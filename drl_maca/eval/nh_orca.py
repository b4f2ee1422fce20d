"""NH-ORCA (Alonso-Mora et al., 2013) for differential-drive robots, on top of RVO2 (pyrvo).

The paper compares against NH-ORCA as implemented in the collvoid ROS package (Hennes et al.
2012, Claes et al. 2012). This module rebuilds that method on ``pyrvo==0.4.3`` (RVO2 2.0.3):
pyrvo constructs the ORCA half-planes (``get_agent_orca_line``); the non-holonomic layer and the
linear program are ours.

Per robot and control step:

1. **Tracking error ε.** A differential-drive robot tracks a holonomic velocity ``V_H`` at angle
   ``θ_H`` from its heading by turning at ``ω = θ_H / T`` while driving at
   ``v* = V_H θ_H sin θ_H / (2 (1 - cos θ_H))`` (-> ``V_H`` as ``θ_H -> 0``), and straight after
   ``T``; the largest deviation from the holonomic path is ``ε = V_H T |sin(θ_H / 2)|``.
   ε adapts with the free space around the robot (collvoid's rule, on the surface gap ``d`` to
   the nearest robot or obstacle): ``ε = ε_min + (ε_max - ε_min) min(1, (d / 2R)²)``, low-pass
   filtered ``ε_t = ε_{t-1} / 3 + 2 ε / 3``.
2. **Radius inflation.** Every driving robot's ORCA radius is ``R + ε + margin`` (its bounding
   radius, its tracking error, and a small safety margin for the 0.1 s time discretisation);
   robots that track nothing (non-cooperative, or ended and standing still) get ``R + margin``.
3. **Allowed holonomic velocities.** For ``|θ| ≤ T ω_max``: ``V_max(θ) = min(ε / (T |sin(θ/2)|),
   v_max)``; otherwise (turning rate saturated) ``V_max(θ) = min(ε ω_max / |θ|, v_max)``.
   The region is approximated by the convex polygon through ``V_max(θ)`` at ``edges + 1`` angles
   from ``-π/2`` to ``π/2`` (collvoid: 10 edges) and added as hard constraints. When the
   preferred velocity points more than ``π/2`` away from the heading, collvoid's "simple"
   constraints are used instead: two lines parallel to the heading at lateral offsets
   ``+0.95 s`` and ``-s`` with ``s = max(V_max(π/2), 2 ε_min)`` (turn on the spot; the 0.95
   factor breaks the left/right tie).
4. **Linear program.** RVO2's ``linearProgram2`` (incremental 2-D LP inside the ``v_max``
   circle, closest point to the preferred velocity) over [hard constraints, obstacle ORCA lines,
   agent ORCA lines], with ``linearProgram3`` (minimise the largest violation of the agent lines
   while keeping the hard ones) when it is infeasible. Re-implemented here (numba) exactly as in
   RVO2's ``Agent.cc``.
5. **Conversion** of the chosen holonomic velocity to ``(v, ω)``: ``ω = sign(θ_H) min(|θ_H|/T,
   ω_max)``, ``v = clip(v*(|V_H|, θ_H), 0, v_max)``; for ``|θ_H| > 3π/4`` the robot keeps the
   turning direction it had (collvoid's hysteresis against flip-flopping).

Responsibility: ORCA gives each robot half of the avoidance effort. For neighbours that will
not reciprocate (non-cooperative robots, robots that have already arrived or collided and stand
still) the agent line is moved to take the full effort (collvoid's ``controlled`` flag):
``point' = v + u`` instead of ``v + u/2``.

Deviations from collvoid, all deliberate: no acceleration constraints (our simulator has
none); ``v* = |V_H|`` (not ``v_max``) when ``θ_H ≈ 0`` (collvoid's literal code drives at full
speed then, overshooting goals); ε adapts on the surface gap (collvoid compares centre distance
with ``2R``, which only triggers in collision); both robots' radii are inflated (pyrvo sums the two
radii, collvoid inflates only its own).

Symmetry breaking (ORCA deadlocks in perfectly symmetric configurations): the scenario's start
jitter plus, optionally, a fixed rotation of every preferred velocity by ``pref_rotation`` rad
(clockwise for positive values, i.e. "keep right") and/or a seeded random perturbation of
magnitude up to ``pref_noise`` m/s (RVO2's own examples use 1e-4). The settings are stored with
every evaluation result.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import List, Optional, Sequence

import numpy as np
from numba import njit

#: RVO2's epsilon (RVO_EPSILON in Vector2.cc).
RVO_EPSILON = 1e-5


# --------------------------------------------------------------------------------------------
# RVO2's linear program (Agent.cc linearProgram1/2/3), lines as rows [px, py, dx, dy].
# The feasible side of a line is to the left of its direction.
# --------------------------------------------------------------------------------------------


_F = np.float32
_EPS32 = np.float32(RVO_EPSILON)
_HALF = np.float32(0.5)
_ONE = np.float32(1.0)
_ZERO = np.float32(0.0)


@njit(cache=True)
def _lp1(lines, line_no, radius, optx, opty, direction_opt):
    px = lines[line_no, 0]
    py = lines[line_no, 1]
    dx = lines[line_no, 2]
    dy = lines[line_no, 3]
    dot = px * dx + py * dy
    disc = dot * dot + radius * radius - (px * px + py * py)
    if disc < _ZERO:
        return False, _ZERO, _ZERO
    sq = np.sqrt(disc)
    t_left = -dot - sq
    t_right = -dot + sq
    for i in range(line_no):
        ix = lines[i, 0]
        iy = lines[i, 1]
        idx = lines[i, 2]
        idy = lines[i, 3]
        denom = dx * idy - dy * idx
        numer = idx * (py - iy) - idy * (px - ix)
        if abs(denom) <= _EPS32:
            if numer < _ZERO:
                return False, _ZERO, _ZERO
            continue
        t = numer / denom
        if denom >= _ZERO:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return False, _ZERO, _ZERO
    if direction_opt:
        if optx * dx + opty * dy > _ZERO:
            t = t_right
        else:
            t = t_left
    else:
        t = dx * (optx - px) + dy * (opty - py)
        if t < t_left:
            t = t_left
        elif t > t_right:
            t = t_right
    return True, px + t * dx, py + t * dy


@njit(cache=True)
def _lp2(lines, radius, optx, opty, direction_opt):
    """Returns (index of the first line that made it infeasible or len(lines), rx, ry)."""
    if direction_opt:
        rx = optx * radius
        ry = opty * radius
    elif optx * optx + opty * opty > radius * radius:
        inv = _ONE / np.sqrt(optx * optx + opty * opty)
        rx = optx * inv * radius
        ry = opty * inv * radius
    else:
        rx = optx
        ry = opty
    for i in range(lines.shape[0]):
        if lines[i, 2] * (lines[i, 1] - ry) - lines[i, 3] * (lines[i, 0] - rx) > _ZERO:
            ok, nx, ny = _lp1(lines, i, radius, optx, opty, direction_opt)
            if not ok:
                return i, rx, ry
            rx = nx
            ry = ny
    return lines.shape[0], rx, ry


@njit(cache=True)
def _lp3(lines, num_obst_lines, begin_line, radius, rx, ry):
    distance = _ZERO
    n = lines.shape[0]
    proj = np.empty((n, 4), dtype=np.float32)
    for i in range(begin_line, n):
        ipx = lines[i, 0]
        ipy = lines[i, 1]
        idx = lines[i, 2]
        idy = lines[i, 3]
        if idx * (ipy - ry) - idy * (ipx - rx) > distance:
            m = 0
            for j in range(num_obst_lines):
                proj[m, :] = lines[j, :]
                m += 1
            for j in range(num_obst_lines, i):
                jpx = lines[j, 0]
                jpy = lines[j, 1]
                jdx = lines[j, 2]
                jdy = lines[j, 3]
                determinant = idx * jdy - idy * jdx
                if abs(determinant) <= _EPS32:
                    if idx * jdx + idy * jdy > _ZERO:
                        continue
                    lpx = _HALF * (ipx + jpx)
                    lpy = _HALF * (ipy + jpy)
                else:
                    s = (jdx * (ipy - jpy) - jdy * (ipx - jpx)) / determinant
                    lpx = ipx + s * idx
                    lpy = ipy + s * idy
                ddx = jdx - idx
                ddy = jdy - idy
                inv = _ONE / np.sqrt(ddx * ddx + ddy * ddy)
                proj[m, 0] = lpx
                proj[m, 1] = lpy
                proj[m, 2] = ddx * inv
                proj[m, 3] = ddy * inv
                m += 1
            fail, nx, ny = _lp2(proj[:m], radius, -idy, idx, True)
            if fail >= m:
                rx = nx
                ry = ny
            # else: floating point trouble; keep the current result (as RVO2 does).
            distance = idx * (ipy - ry) - idy * (ipx - rx)
    return rx, ry


@njit(cache=True)
def _solve32(lines, num_hard, radius, pref_x, pref_y):
    fail, rx, ry = _lp2(lines, radius, pref_x, pref_y, False)
    if fail < lines.shape[0]:
        rx, ry = _lp3(lines, num_hard, fail, radius, rx, ry)
        return rx, ry, False
    return rx, ry, True


def solve_velocity(lines, num_hard: int, radius: float, pref_x: float, pref_y: float):
    """RVO2's velocity selection (Agent.cc linearProgram2 + linearProgram3, in float32 like RVO2).

    The velocity closest to ``pref`` inside the ``radius`` circle that satisfies every line; if
    there is none, the one that minimises the largest violation of lines ``num_hard..`` while
    satisfying lines ``0..num_hard-1`` (hard constraints: NH limits and obstacle lines).
    ``lines`` is (L, 4) ``[px, py, dx, dy]`` with unit directions; the feasible side of a line
    is to the left of its direction. Returns ``(vx, vy, feasible)`` as Python floats.
    """
    arr = np.ascontiguousarray(lines, dtype=np.float32).reshape(-1, 4)
    vx, vy, ok = _solve32(arr, int(num_hard), np.float32(radius), np.float32(pref_x), np.float32(pref_y))
    return float(vx), float(vy), bool(ok)


# --------------------------------------------------------------------------------------------
# Non-holonomic layer
# --------------------------------------------------------------------------------------------


def max_track_speed(theta, T: float, eps: float, v_max: float, w_max: float):
    """Largest holonomic speed at angle ``theta`` [rad] from the heading that a differential-drive
    robot tracks within error ``eps`` [m] (see module doc); array-friendly."""
    th = np.abs(np.asarray(theta, dtype=np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        unsat = eps / (T * np.abs(np.sin(0.5 * th)))
        sat = eps * w_max / th
    out = np.where(th / T <= w_max, unsat, sat)
    out = np.where(th <= 1e-9, v_max, out)
    return np.minimum(out, v_max)


def calc_vstar(v_h, theta):
    """Arc speed tracking a holonomic velocity of speed ``v_h`` at angle ``theta`` (-> v_h at 0)."""
    v_h = np.asarray(v_h, dtype=np.float64)
    th = np.asarray(theta, dtype=np.float64)
    small = np.abs(th) < 1e-6
    ts = np.where(small, 1.0, th)
    with np.errstate(divide="ignore", invalid="ignore"):
        f = ts * np.sin(ts) / (2.0 * (1.0 - np.cos(ts)))
    return v_h * np.where(small, 1.0, f)


def nh_constraint_lines(heading: float, pref_angle: float, eps: float, T: float, v_max: float,
                        w_max: float, edges: int = 10, min_error: float = 0.01) -> np.ndarray:
    """Hard constraints (K, 4) on the holonomic velocity of one robot (world frame).

    ``pref_angle``: angle of the preferred velocity relative to the heading; if it exceeds
    ``π/2`` in magnitude collvoid's two-line "turn on the spot" constraints are returned, else the
    ``edges``-edge polygon through ``max_track_speed`` from ``-π/2`` to ``π/2``.
    """
    c, s = math.cos(heading), math.sin(heading)
    if abs(pref_angle) > 0.5 * math.pi:
        sp = float(max_track_speed(0.5 * math.pi, T, eps, v_max, w_max))
        sp = max(sp, 2.0 * min_error)
        left = (-s, c)
        return np.array(
            [
                [0.95 * sp * left[0], 0.95 * sp * left[1], -c, -s],
                [-sp * left[0], -sp * left[1], c, s],
            ]
        )
    angles = np.linspace(-0.5 * math.pi, 0.5 * math.pi, edges + 1)
    speeds = max_track_speed(angles, T, eps, v_max, w_max)
    pts = np.stack([speeds * np.cos(heading + angles), speeds * np.sin(heading + angles)], axis=1)
    d = pts[1:] - pts[:-1]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.concatenate([pts[:-1], d], axis=1)


def wrap_angle(a):
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def holonomic_to_unicycle(vel_h: np.ndarray, heading: np.ndarray, T: float, v_max: float,
                          w_max: float, last_w: Optional[np.ndarray] = None):
    """Holonomic velocities (N, 2) world frame -> actions (N, 2) ``(v, ω)`` within the bounds."""
    vel_h = np.asarray(vel_h, dtype=np.float64).reshape(-1, 2)
    speed = np.hypot(vel_h[:, 0], vel_h[:, 1])
    dif = wrap_angle(np.arctan2(vel_h[:, 1], vel_h[:, 0]) - np.asarray(heading, dtype=np.float64))
    w = np.sign(dif) * np.minimum(np.abs(dif) / T, w_max)
    if last_w is not None:
        keep = (np.abs(dif) > 0.75 * math.pi) & (np.asarray(last_w) != 0.0)
        w = np.where(keep, np.sign(last_w) * np.minimum(np.abs(dif) / T, w_max), w)
    v = calc_vstar(speed, dif)
    still = speed < 1e-9
    v = np.where(still, 0.0, v)
    w = np.where(still, 0.0, w)
    act = np.stack([np.clip(v, 0.0, v_max), np.clip(w, -w_max, w_max)], axis=1)
    return act


# --------------------------------------------------------------------------------------------
# Obstacles for pyrvo
# --------------------------------------------------------------------------------------------


def circle_polygon(x: float, y: float, r: float, sides: int = 16) -> np.ndarray:
    """Counter-clockwise polygon circumscribing a circle (so the circle is inside it)."""
    R = r / math.cos(math.pi / sides)
    a = 2.0 * math.pi * np.arange(sides) / sides
    return np.stack([x + R * np.cos(a), y + R * np.sin(a)], axis=1)


def ccw(poly: np.ndarray) -> np.ndarray:
    """The polygon with counter-clockwise vertex order (RVO2's convention for solid obstacles)."""
    p = np.asarray(poly, dtype=np.float64)
    area2 = float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))
    return p if area2 > 0 else p[::-1].copy()


def polygon_segments(poly: np.ndarray) -> np.ndarray:
    """Closed polygon (V, 2) -> its edges (V, 4)."""
    p = np.asarray(poly, dtype=np.float64)
    return np.concatenate([p, np.roll(p, -1, axis=0)], axis=1)


def scenario_obstacles(scenario, circle_sides: int = 16) -> List[np.ndarray]:
    """A scenario's static obstacles as pyrvo obstacles: CCW polygons, 2-vertex segments."""
    out = []
    for poly in getattr(scenario, "polygons", []) or []:
        out.append(ccw(poly))
    for seg in np.asarray(getattr(scenario, "segments", np.zeros((0, 4)))).reshape(-1, 4):
        out.append(np.array([[seg[0], seg[1]], [seg[2], seg[3]]], dtype=np.float64))
    for c in np.asarray(getattr(scenario, "circles", np.zeros((0, 3)))).reshape(-1, 3):
        out.append(circle_polygon(c[0], c[1], c[2], circle_sides))
    return out


# --------------------------------------------------------------------------------------------
# Planner over plain arrays (one group = one RVO simulator)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NHORCAParams:
    """Settings of NH-ORCA (defaults: collvoid's turtlebot parameters, adapted to our robot)."""

    time_horizon: float = 1.0
    """ORCA time horizon for other robots [s]. collvoid uses 10 s for 0.5 m/s robots; for our
    1 m/s robots 10 s makes every circle crawl to a symmetric stand-still (measured: 0/4 robots
    arrive on the 4-robot circle), 1 s with the rotation below succeeded on every circle size."""
    time_horizon_obst: float = 10.0
    """ORCA time horizon for static obstacles [s] (collvoid: 10)."""
    neighbor_dist: float = 15.0
    """Robots farther than this are ignored [m] (collvoid: 15)."""
    max_neighbors: int = 10
    """At most this many nearest robots give ORCA lines (collvoid: 10)."""
    tracking_time: float = 0.4
    """T, time to reach the holonomic velocity's direction [s] (collvoid time_to_holo: 0.4)."""
    min_error: float = 0.01
    """Smallest allowed tracking error ε [m] (collvoid min_error_holo)."""
    max_error: float = 0.15
    """Largest allowed tracking error ε [m] (collvoid max_error_holo)."""
    radius_margin: float = 0.01
    """Extra radius [m] added to every robot for the discrete time step."""
    pref_time: float = 0.5
    """Preferred velocity = (goal - p) / pref_time, capped at v_max [s] (collvoid: goal vector
    capped at v_max, i.e. 1 s, which costs ~1.4 s of slow final approach)."""
    pref_rotation: float = 0.2
    """Symmetry breaking: every preferred velocity rotated clockwise by this angle [rad]
    ("keep right"; 0.1 rad left 12-robot circles deadlocked, 0.2 rad resolved all sizes)."""
    rotation_range: float = math.inf
    """The rotation fades in linearly as the surface gap to the nearest other robot drops from
    ``rotation_range`` to 0 [m] (``inf``: always fully rotated)."""
    rotation_goal_fade: float = 1.0
    """The rotation fades out linearly over the last ``rotation_goal_fade`` metres to the goal
    (so that robots do not spiral around their goals; 0: no fade)."""
    pref_noise: float = 0.0
    """Symmetry breaking: seeded random perturbation of the preferred velocity [m/s] (uniform
    direction, magnitude uniform in [0, pref_noise])."""
    constraint_edges: int = 10
    """Edges of the polygon approximating the allowed holonomic velocities (collvoid: 10)."""
    holonomic: bool = False
    """True: plain holonomic ORCA (no ε, no NH constraints, pyrvo's own velocity), converted to
    (v, ω) by a heading controller ω = clip(θ/T), v = |V| max(cos θ, 0)."""

    def __post_init__(self):
        for name in ("time_horizon", "time_horizon_obst", "neighbor_dist", "tracking_time", "pref_time"):
            if not getattr(self, name) > 0:
                raise ValueError(f"NHORCAParams.{name}: must be > 0, got {getattr(self, name)!r}")
        if not (0 <= self.min_error <= self.max_error):
            raise ValueError(
                f"NHORCAParams: need 0 <= min_error <= max_error, got {self.min_error}, {self.max_error}")
        if self.radius_margin < 0 or self.pref_noise < 0:
            raise ValueError("NHORCAParams: radius_margin and pref_noise must be >= 0")
        if not self.rotation_goal_fade >= 0:
            raise ValueError(f"NHORCAParams.rotation_goal_fade: must be >= 0 m, got {self.rotation_goal_fade!r}")
        if not self.rotation_range > 0:
            raise ValueError(f"NHORCAParams.rotation_range: must be > 0 m (inf = always), got {self.rotation_range!r}")
        if not (isinstance(self.max_neighbors, int) and self.max_neighbors >= 1):
            raise ValueError(f"NHORCAParams.max_neighbors: must be an int >= 1, got {self.max_neighbors!r}")
        if not (isinstance(self.constraint_edges, int) and self.constraint_edges >= 2):
            raise ValueError(f"NHORCAParams.constraint_edges: must be an int >= 2, got {self.constraint_edges!r}")

    def to_dict(self) -> dict:
        return asdict(self)


class ORCAGroup:
    """One pyrvo simulator for one group of robots (groups never interact) and its obstacles."""

    def __init__(self, num_agents: int, obstacles: Sequence[np.ndarray], params: NHORCAParams,
                 dt: float, v_max: float):
        import pyrvo

        self.params = params
        self.n = int(num_agents)
        self.v_max = float(v_max)
        p = params
        self.sim = pyrvo.RVOSimulator(float(dt), p.neighbor_dist, p.max_neighbors, p.time_horizon,
                                      p.time_horizon_obst, 0.1, self.v_max)
        for _ in range(self.n):
            self.sim.add_agent((0.0, 0.0))
        for ob in obstacles:
            self.sim.add_obstacle([tuple(map(float, v)) for v in np.asarray(ob)])
        if len(obstacles):
            self.sim.process_obstacles()

    def step(self, pos, vel, radius, pref, max_speed=None):
        """Set the state, let RVO2 compute ORCA lines; returns its new velocities (n, 2)."""
        s = self.sim
        for i in range(self.n):
            s.set_agent_position(i, (float(pos[i, 0]), float(pos[i, 1])))
            s.set_agent_velocity(i, (float(vel[i, 0]), float(vel[i, 1])))
            s.set_agent_radius(i, float(radius[i]))
            s.set_agent_pref_velocity(i, (float(pref[i, 0]), float(pref[i, 1])))
            s.set_agent_max_speed(i, float(self.v_max if max_speed is None else max_speed[i]))
        s.do_step()
        out = np.empty((self.n, 2))
        for i in range(self.n):
            v = s.get_agent_velocity(i)
            out[i] = (v.x, v.y)
        return out

    def lines(self, i: int):
        """ORCA lines of agent i from the last step: (lines (L, 4), num_obstacle_lines, neighbour ids)."""
        s = self.sim
        nl = s.get_agent_num_orca_lines(i)
        na = s.get_agent_num_agent_neighbors(i)
        arr = np.empty((nl, 4))
        for k in range(nl):
            (dx, dy), (px, py) = s.get_agent_orca_line(i, k)
            arr[k] = (px, py, dx, dy)
        nbr = np.array([s.get_agent_agent_neighbor(i, k) for k in range(na)], dtype=np.int64)
        return arr, nl - na, nbr


def preferred_velocity(pos, goal, params: NHORCAParams, v_max: float, rng=None, robot_gap=None):
    """(goal - pos) / pref_time capped at v_max, rotated and perturbed for symmetry breaking.

    ``robot_gap`` (n,): surface gap to the nearest other robot [m] for the rotation fade-in."""
    d = np.asarray(goal, dtype=np.float64) - np.asarray(pos, dtype=np.float64)
    pref = d / params.pref_time
    n = np.hypot(pref[:, 0], pref[:, 1])
    scale = np.where(n > v_max, v_max / np.maximum(n, 1e-12), 1.0)
    pref = pref * scale[:, None]
    if params.pref_rotation != 0.0:
        ang = np.full(len(pref), -params.pref_rotation)
        if math.isfinite(params.rotation_range) and robot_gap is not None:
            ang = ang * np.clip(1.0 - np.asarray(robot_gap) / params.rotation_range, 0.0, 1.0)
        if params.rotation_goal_fade > 0:
            ang = ang * np.clip(np.hypot(d[:, 0], d[:, 1]) / params.rotation_goal_fade, 0.0, 1.0)
        c, s = np.cos(ang), np.sin(ang)
        pref = np.stack([c * pref[:, 0] - s * pref[:, 1], s * pref[:, 0] + c * pref[:, 1]], axis=1)
    if params.pref_noise > 0.0 and rng is not None:
        a = rng.uniform(0.0, 2.0 * math.pi, len(pref))
        m = rng.uniform(0.0, params.pref_noise, len(pref))
        pref = pref + np.stack([m * np.cos(a), m * np.sin(a)], axis=1)
    return pref


@dataclass
class NHORCAState:
    """Per-robot memory of the planner across steps."""

    eps: np.ndarray
    """Filtered tracking error ε per robot [m]."""
    last_w: np.ndarray
    """Last commanded ω per robot [rad/s] (turning hysteresis)."""


def surface_gaps(pos, radius, obstacles_segments: np.ndarray) -> np.ndarray:
    """Distance [m] from each robot's footprint to the nearest other footprint or obstacle edge."""
    pos = np.asarray(pos, dtype=np.float64)
    n = len(pos)
    gap = np.full(n, np.inf)
    if n > 1:
        d = np.hypot(pos[:, None, 0] - pos[None, :, 0], pos[:, None, 1] - pos[None, :, 1])
        d = d - radius[:, None] - radius[None, :]
        np.fill_diagonal(d, np.inf)
        gap = d.min(axis=1)
    segs = np.asarray(obstacles_segments, dtype=np.float64).reshape(-1, 4)
    if len(segs):
        a = segs[None, :, :2]
        b = segs[None, :, 2:]
        ab = b - a
        p = pos[:, None, :]
        den = np.maximum(np.sum(ab * ab, axis=2), 1e-12)
        t = np.clip(np.sum((p - a) * ab, axis=2) / den, 0.0, 1.0)
        q = a + t[..., None] * ab
        dseg = np.hypot(q[..., 0] - p[..., 0], q[..., 1] - p[..., 1]) - radius[:, None]
        gap = np.minimum(gap, dseg.min(axis=1))
    return gap


def nh_orca_step(group: ORCAGroup, params: NHORCAParams, state: NHORCAState, pos, heading, vel,
                 radius, goal, cooperative, controlled, obstacle_segments, v_max: float,
                 w_max: float, rng=None, pref=None):
    """One NH-ORCA decision for the robots of one group.

    Args (n robots of the group): pos (n,2); heading (n,); vel (n,2) world-frame velocity of
    every robot as the others see it; radius (n,) bounding radii; goal (n,2); cooperative (n,)
    bool: robot runs ORCA too (reciprocates); controlled (n,) bool: compute an action for it;
    obstacle_segments (M,4) for the ε adaptation; pref (n,2) world-frame preferred velocities
    [m/s] in place of :func:`preferred_velocity`'s (None: those).
    Returns actions (n, 2) (zeros for robots not controlled) and the holonomic velocities (n,2).
    """
    n = len(pos)
    if pref is None:
        robot_gaps = surface_gaps(pos, radius, np.zeros((0, 4)))
        pref = preferred_velocity(pos, goal, params, v_max, rng, robot_gaps)
    else:
        pref = np.asarray(pref, dtype=np.float64)
        if pref.shape != (n, 2) or not np.isfinite(pref).all():
            raise ValueError(f"nh_orca_step: pref must be finite ({n}, 2) velocities [m/s], got shape {pref.shape}")
    gaps = surface_gaps(pos, radius, obstacle_segments)
    if params.holonomic:
        eps = np.zeros(n)
    else:
        two_r = 2.0 * np.asarray(radius, dtype=np.float64)
        frac = np.minimum(1.0, (np.maximum(gaps, 0.0) / two_r) ** 2)
        target = params.min_error + (params.max_error - params.min_error) * frac
        eps = state.eps / 3.0 + 2.0 * target / 3.0
        state.eps = np.where(controlled, eps, state.eps)
        eps = state.eps
    # Only robots that track a holonomic velocity have a tracking error; static and
    # non-cooperative robots keep their own radius (+ margin).
    r_eff = np.asarray(radius, dtype=np.float64) + np.where(controlled, eps, 0.0) + params.radius_margin
    pref_for_rvo = np.where(cooperative[:, None], pref, 0.0)
    rvo_vel = group.step(pos, vel, r_eff, pref_for_rvo)
    vel32 = vel.astype(np.float32).astype(np.float64)
    vh = np.zeros((n, 2))
    for i in range(n):
        if not controlled[i]:
            continue
        if params.holonomic:
            vh[i] = rvo_vel[i]
            continue
        lines, n_obst, nbr = group.lines(i)
        # Full responsibility towards robots that do not run ORCA.
        for k, j in enumerate(nbr):
            if not cooperative[j]:
                row = n_obst + k
                lines[row, 0] = 2.0 * lines[row, 0] - vel32[i, 0]
                lines[row, 1] = 2.0 * lines[row, 1] - vel32[i, 1]
        pref_angle = float(wrap_angle(math.atan2(pref[i, 1], pref[i, 0]) - heading[i]))
        if np.hypot(pref[i, 0], pref[i, 1]) < 1e-9:
            pref_angle = 0.0
        hard = nh_constraint_lines(float(heading[i]), pref_angle, float(eps[i]), params.tracking_time,
                                   v_max, w_max, params.constraint_edges, params.min_error)
        all_lines = np.concatenate([hard, lines], axis=0)
        vx, vy, _ = solve_velocity(all_lines, len(hard) + n_obst, float(v_max), float(pref[i, 0]),
                                   float(pref[i, 1]))
        vh[i] = (vx, vy)
    if params.holonomic:
        dif = wrap_angle(np.arctan2(vh[:, 1], vh[:, 0]) - heading)
        sp = np.hypot(vh[:, 0], vh[:, 1])
        w = np.clip(dif / params.tracking_time, -w_max, w_max)
        v = np.clip(sp * np.maximum(np.cos(dif), 0.0), 0.0, v_max)
        act = np.stack([v, np.where(sp < 1e-9, 0.0, w)], axis=1)
    else:
        act = holonomic_to_unicycle(vh, heading, params.tracking_time, v_max, w_max, state.last_w)
    act[~controlled] = 0.0
    state.last_w = np.where(controlled, act[:, 1], state.last_w)
    return act, vh


def unicycle_world_velocity(theta, v, w, dt: float):
    """collvoid's estimate of a differential-drive robot's velocity: speed v along the heading
    advanced by half a step of rotation (theta + w dt / 2)."""
    a = np.asarray(theta) + 0.5 * dt * np.asarray(w)
    return np.stack([v * np.cos(a), v * np.sin(a)], axis=-1)
